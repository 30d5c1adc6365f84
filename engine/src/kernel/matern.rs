//! The Matérn-5/2 correlation, k(r) = (1 + √5 r + 5r²/3)·e^(−√5 r) (docs/design.md
//! §4.2), evaluated from the *squared* scaled distance r² because that is what the
//! ARD kernels cache (r² = Σ_i (x_i − x′_i)²/ℓ_i²).
//!
//! The batch forms ([`matern52_batch`], [`matern52_update_batch`]) are the hot loop of every
//! hyperparameter evaluation: they are written without branches so that the compiler
//! vectorizes them, and on x86-64 they are also compiled for AVX2 + FMA and for AVX-512 and
//! picked at run time (the workspace builds for baseline x86-64, whose two-lane SSE2 would
//! leave most of the machine idle).

/// √5, the Matérn-5/2 scale factor.
pub const SQRT_5: f64 = 2.236_067_977_499_79;

/// Matérn-5/2 correlation at scaled distance `r` ≥ 0 (unit amplitude; k(0) = 1).
#[inline]
pub fn matern52(r: f64) -> f64 {
    let s = SQRT_5 * r;
    (1.0 + s + s * s / 3.0) * (-s).exp()
}

/// Matérn-5/2 correlation from the squared scaled distance `r_sq`. Negative inputs (rounding
/// in an incrementally updated distance) are read as 0.
#[inline]
pub fn matern52_from_sq(r_sq: f64) -> f64 {
    matern52(clamp_sq(r_sq).sqrt())
}

/// ∂k/∂(r²) at squared scaled distance `r_sq`: −(5/6)(1 + √5 r)e^(−√5 r). Finite at r = 0,
/// which is why gradients are taken with respect to r² rather than r.
#[inline]
pub fn matern52_dk_dsq(r_sq: f64) -> f64 {
    let s = SQRT_5 * clamp_sq(r_sq).sqrt();
    -(5.0 / 6.0) * (1.0 + s) * (-s).exp()
}

/// ∂k/∂(r²) recovered from the kernel value `k` already computed at the same `r_sq`, which
/// saves the exponential: (1 + s)e^(−s) = k·(1 + s)/(1 + s + s²/3) with s = √5 r.
#[inline(always)]
pub fn matern52_dk_dsq_from_value(r_sq: f64, k: f64) -> f64 {
    let s = SQRT_5 * clamp_sq(r_sq).sqrt();
    -(5.0 / 6.0) * k * (1.0 + s) / (1.0 + s + s * s / 3.0)
}

/// Batch kernel values below this are returned as 0. Such correlations (r > 115) are far below
/// anything a factorization of a unit-diagonal matrix resolves, but they, and the products
/// that Cholesky elimination forms from them, would be subnormal numbers, on which x86
/// arithmetic is about a hundred times slower.
pub const NEGLIGIBLE_CORRELATION: f64 = 1e-100;

/// `fn name / name_portable(args) body` defines `pub fn name(args)` whose body is compiled three times, for AVX-512, for AVX2 +
/// FMA and for baseline x86-64, and picks the best the CPU supports at run time. The body
/// must only call `#[inline(always)]` helpers so that they inherit the target features; it
/// may read the constant `FUSED` (whether this version has hardware FMA) and pass it on.
macro_rules! multiversion {
    ($(#[$doc:meta])* fn $name:ident / $portable:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        /// The baseline (no SIMD extension, no FMA) version, for tests that check that every
        /// version computes the same thing.
        #[cfg(test)]
        #[allow(dead_code)]
        pub(crate) fn $portable($($arg: $ty),*) $(-> $ret)? {
            const FUSED: bool = false;
            $body
        }

        $(#[$doc])*
        pub fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn with_avx512($($arg: $ty),*) $(-> $ret)? {
                    // The body may pass this to `fma` to get one fused instruction.
                    #[allow(dead_code)]
                    const FUSED: bool = true;
                    $body
                }
                #[target_feature(enable = "avx2,fma")]
                fn with_avx2($($arg: $ty),*) $(-> $ret)? {
                    #[allow(dead_code)]
                    const FUSED: bool = true;
                    $body
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports AVX-512F (and hence AVX2 and FMA), checked
                    // just above; that is the only requirement of `with_avx512`.
                    return unsafe { with_avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports AVX2 and FMA, checked just above; that is the
                    // only requirement of `with_avx2`.
                    return unsafe { with_avx2($($arg),*) };
                }
            }
            // Without hardware FMA, `mul_add` would be a slow library call.
            #[allow(dead_code)]
            const FUSED: bool = false;
            $body
        }
    };
}
pub(crate) use multiversion;

multiversion! {
    /// `out[p] = matern52_from_sq(r_sq[p])` for every p, up to the flush of
    /// [`NEGLIGIBLE_CORRELATION`] (the shorter slice's length wins).
    fn matern52_batch / matern52_batch_portable(r_sq: &[f64], out: &mut [f64]) {
        for (o, &r2) in out.iter_mut().zip(r_sq) {
            *o = matern52_scalar_inline::<FUSED>(r2);
        }
    }
}

multiversion! {
    /// `values[p] ← matern52_from_sq(values[p])` in place, up to the flush of
    /// [`NEGLIGIBLE_CORRELATION`].
    fn matern52_batch_in_place / matern52_batch_in_place_portable(values: &mut [f64]) {
        for value in values.iter_mut() {
            *value = matern52_scalar_inline::<FUSED>(*value);
        }
    }
}

multiversion! {
    /// One lengthscale changed: `k_out[p]` is the Matérn value at the new r² =
    /// `scaled[p] + delta·sq_diff[p]`, in one pass (the new r² itself is not kept: a commit
    /// recomputes it from scratch).
    fn matern52_update_batch / matern52_update_batch_portable(scaled: &[f64], sq_diff: &[f64], delta: f64, k_out: &mut [f64]) {
        for ((out_k, &committed), &diff) in k_out.iter_mut().zip(scaled).zip(sq_diff) {
            *out_k = matern52_scalar_inline::<FUSED>(fma::<FUSED>(delta, diff, committed));
        }
    }
}

/// a·b + c, fused into one instruction (one rounding) when `FUSED`.
#[inline(always)]
pub fn fma<const FUSED: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FUSED {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

#[inline(always)]
fn matern52_scalar_inline<const FUSED: bool>(r_sq: f64) -> f64 {
    let s = SQRT_5 * clamp_sq(r_sq).sqrt();
    let k = fma::<FUSED>(s, fma::<FUSED>(s, 1.0 / 3.0, 1.0), 1.0) * exp_neg_with::<FUSED>(s);
    // Flush negligible correlations to 0 (see `NEGLIGIBLE_CORRELATION`); NaN stays NaN.
    if k < NEGLIGIBLE_CORRELATION {
        0.0
    } else {
        k
    }
}

/// e^(−s) for s ≥ 0, without branches so that loops over it vectorize. Accurate to a few
/// ulp on [0, 708]; returns 0 beyond (where the true value is below 1e−307 and is a kernel
/// entry that no Cholesky can tell from 0). NaN propagates.
///
/// Method: the usual Cody–Waite reduction e^(−s) = 2^k·e^(t) with k = round(−s/ln 2) and
/// |t| ≤ ln 2 / 2, e^t by a degree-13 Taylor polynomial (truncation error < 2e−17 on that
/// interval), and 2^k built from the exponent bits.
#[inline(always)]
pub fn exp_neg(s: f64) -> f64 {
    exp_neg_with::<false>(s)
}

/// [`exp_neg`], with the polynomial's multiply-adds fused when `FUSED`.
#[inline(always)]
pub fn exp_neg_with<const FUSED: bool>(s: f64) -> f64 {
    const LOG2_E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split (fdlibm's constants) into a high part with 21 trailing zero bits, so that
    // k·LN2_HI is exact, and a low correction.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // Adding 1.5·2⁵² rounds to an integer and leaves that integer in the low mantissa bits,
    // which avoids a float-to-int conversion that baseline x86-64 cannot vectorize.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    // Written as a comparison (not `max`) so that NaN propagates instead of being clamped.
    let x = if -s < -708.0 { -708.0 } else { -s };
    let shifted = fma::<FUSED>(x, LOG2_E, SHIFTER);
    let k = shifted - SHIFTER;
    let t = fma::<FUSED>(-k, LN2_LO, fma::<FUSED>(-k, LN2_HI, x));
    // Horner form of Σ_{i ≤ 13} t^i / i!.
    let mut p = 1.0 / 6_227_020_800.0;
    p = fma::<FUSED>(p, t, 1.0 / 479_001_600.0);
    p = fma::<FUSED>(p, t, 1.0 / 39_916_800.0);
    p = fma::<FUSED>(p, t, 1.0 / 3_628_800.0);
    p = fma::<FUSED>(p, t, 1.0 / 362_880.0);
    p = fma::<FUSED>(p, t, 1.0 / 40_320.0);
    p = fma::<FUSED>(p, t, 1.0 / 5_040.0);
    p = fma::<FUSED>(p, t, 1.0 / 720.0);
    p = fma::<FUSED>(p, t, 1.0 / 120.0);
    p = fma::<FUSED>(p, t, 1.0 / 24.0);
    p = fma::<FUSED>(p, t, 1.0 / 6.0);
    p = fma::<FUSED>(p, t, 0.5);
    p = fma::<FUSED>(p, t, 1.0);
    p = fma::<FUSED>(p, t, 1.0);
    // k ∈ [−1021, 0], so 1023 + k is a valid biased exponent; the shift drops the bits of
    // the shifter constant.
    let scale = f64::from_bits(shifted.to_bits().wrapping_add(1023) << 52);
    let value = p * scale;
    // Beyond the clamp the true value underflows; report 0 rather than e^(−708).
    if s > 708.0 {
        0.0
    } else {
        value
    }
}

/// `r_sq` with negative values (rounding in an incrementally updated distance) read as 0,
/// keeping NaN as NaN so that a broken hyperparameter cannot masquerade as distance 0.
#[inline(always)]
pub fn clamp_sq(r_sq: f64) -> f64 {
    if r_sq < 0.0 {
        0.0
    } else {
        r_sq
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn matern_at_unit_distance_matches_the_spec_value() {
        assert_relative_eq!(matern52(1.0), 0.523_994_108_8, epsilon = 1e-10);
        assert_relative_eq!(matern52_from_sq(1.0), 0.523_994_108_8, epsilon = 1e-10);
        assert_eq!(matern52(0.0), 1.0);
    }

    #[test]
    fn exp_neg_agrees_with_std_to_a_few_ulp() {
        let mut worst = 0.0_f64;
        for step in 0..200_000 {
            let s = step as f64 * 0.0035; // [0, 700)
            let want = (-s).exp();
            let got = exp_neg(s);
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        assert_eq!(exp_neg(800.0), 0.0);
        assert!(exp_neg(f64::NAN).is_nan());
    }

    #[test]
    fn batch_matches_the_scalar_formula() {
        let r_sq: Vec<f64> = (0..1001).map(|i| (i as f64 * 0.013).powi(2)).chain([-1e-17, 1e6]).collect();
        let mut out = vec![0.0; r_sq.len()];
        matern52_batch(&r_sq, &mut out);
        for (&r2, &k) in r_sq.iter().zip(&out) {
            assert_relative_eq!(k, matern52_from_sq(r2), max_relative = 1e-14, epsilon = 1e-300);
        }
    }

    #[test]
    fn every_simd_version_matches_the_baseline_version() {
        let r_sq: Vec<f64> =
            (0..997).map(|i| (i as f64 * 0.017).powi(2)).chain([0.0, -1e-18, 9e4, f64::NAN]).collect();
        let diffs: Vec<f64> = (0..r_sq.len()).map(|i| (i % 7) as f64 * 0.01).collect();
        let (mut fast, mut slow) = (vec![0.0; r_sq.len()], vec![0.0; r_sq.len()]);
        matern52_batch(&r_sq, &mut fast);
        matern52_batch_portable(&r_sq, &mut slow);
        let (mut fast_k, mut slow_k) = (vec![0.0; r_sq.len()], vec![0.0; r_sq.len()]);
        matern52_update_batch(&r_sq, &diffs, 0.3, &mut fast_k);
        matern52_update_batch_portable(&r_sq, &diffs, 0.3, &mut slow_k);
        for pairs in [(&fast, &slow), (&fast_k, &slow_k)] {
            for (&a, &b) in pairs.0.iter().zip(pairs.1) {
                assert!(a.is_nan() && b.is_nan() || (a - b).abs() <= 1e-14 * b.abs() + 1e-300, "{a} vs {b}");
            }
        }
        let mut in_place = r_sq.clone();
        matern52_batch_in_place(&mut in_place);
        let mut in_place_slow = r_sq.clone();
        matern52_batch_in_place_portable(&mut in_place_slow);
        for (&a, &b) in in_place.iter().zip(&in_place_slow) {
            assert!(a.is_nan() && b.is_nan() || (a - b).abs() <= 1e-14 * b.abs() + 1e-300, "{a} vs {b}");
        }
    }

    #[test]
    fn derivative_with_respect_to_squared_distance_matches_central_differences() {
        for &r_sq in &[0.01, 0.3, 1.0, 4.0, 25.0] {
            let h = 1e-6 * r_sq;
            let numeric = (matern52_from_sq(r_sq + h) - matern52_from_sq(r_sq - h)) / (2.0 * h);
            assert_relative_eq!(matern52_dk_dsq(r_sq), numeric, max_relative = 1e-7);
            assert_relative_eq!(
                matern52_dk_dsq_from_value(r_sq, matern52_from_sq(r_sq)),
                numeric,
                max_relative = 1e-7
            );
        }
        assert_relative_eq!(matern52_dk_dsq(0.0), -5.0 / 6.0);
    }
}
