//! The squared-exponential correlation k(r) = e^(−r²/2), evaluated from the squared scaled
//! distance r² = Σ_i (x_i − x′_i)²/ℓ_i² like the Matérn one ([`super::matern`]), with the same
//! batch forms and the same flush of negligible values.
//!
//! Why a second base function: a Gaussian input perturbation integrates a squared-exponential
//! kernel in closed form (a Gaussian convolved with a Gaussian), so a GP with this kernel
//! gives the integrated outcome g(x) = E f(x + ε) and its posterior variance exactly, with no
//! sigma points ([`super::NoiseIntegral`]). Matérn kernels have no such closed form.

use super::matern::{clamp_sq, exp_neg_with, fma, multiversion, NEGLIGIBLE_CORRELATION};

/// Squared-exponential correlation from the squared scaled distance `r_sq` (k(0) = 1).
/// Negative inputs (rounding) are read as 0.
#[inline]
pub fn squared_exponential_from_sq(r_sq: f64) -> f64 {
    (-0.5 * clamp_sq(r_sq)).exp()
}

/// ∂k/∂(r²) = −k/2, from the kernel value `k`.
#[inline(always)]
pub fn squared_exponential_dk_dsq_from_value(k: f64) -> f64 {
    -0.5 * k
}

#[inline(always)]
fn scalar_inline<const FUSED: bool>(r_sq: f64) -> f64 {
    let k = exp_neg_with::<FUSED>(0.5 * clamp_sq(r_sq));
    // Flush negligible correlations to 0 (see `NEGLIGIBLE_CORRELATION`); NaN stays NaN.
    if k < NEGLIGIBLE_CORRELATION {
        0.0
    } else {
        k
    }
}

multiversion! {
    /// `out[p] = squared_exponential_from_sq(r_sq[p])` for every p, up to the flush of
    /// [`NEGLIGIBLE_CORRELATION`].
    fn squared_exponential_batch / squared_exponential_batch_portable(r_sq: &[f64], out: &mut [f64]) {
        for (o, &r2) in out.iter_mut().zip(r_sq) {
            *o = scalar_inline::<FUSED>(r2);
        }
    }
}

multiversion! {
    /// `values[p] ← squared_exponential_from_sq(values[p])` in place, up to the flush.
    fn squared_exponential_batch_in_place / squared_exponential_batch_in_place_portable(values: &mut [f64]) {
        for value in values.iter_mut() {
            *value = scalar_inline::<FUSED>(*value);
        }
    }
}

multiversion! {
    /// One lengthscale changed: `k_out[p]` is the value at r² = `scaled[p] + delta·sq_diff[p]`.
    fn squared_exponential_update_batch / squared_exponential_update_batch_portable(scaled: &[f64], sq_diff: &[f64], delta: f64, k_out: &mut [f64]) {
        for ((out_k, &committed), &diff) in k_out.iter_mut().zip(scaled).zip(sq_diff) {
            *out_k = scalar_inline::<FUSED>(fma::<FUSED>(delta, diff, committed));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn values_and_derivative_match_the_definition() {
        assert_eq!(squared_exponential_from_sq(0.0), 1.0);
        assert_relative_eq!(squared_exponential_from_sq(2.0), (-1.0_f64).exp(), max_relative = 1e-15);
        for &r_sq in &[0.01, 0.3, 1.0, 4.0, 25.0] {
            let h = 1e-6 * r_sq;
            let numeric =
                (squared_exponential_from_sq(r_sq + h) - squared_exponential_from_sq(r_sq - h)) / (2.0 * h);
            let k = squared_exponential_from_sq(r_sq);
            assert_relative_eq!(squared_exponential_dk_dsq_from_value(k), numeric, max_relative = 1e-7);
        }
    }

    #[test]
    fn every_batch_version_matches_the_scalar_formula() {
        let r_sq: Vec<f64> =
            (0..997).map(|i| (i as f64 * 0.031).powi(2)).chain([0.0, -1e-18, 9e4, f64::NAN]).collect();
        let diffs: Vec<f64> = (0..r_sq.len()).map(|i| (i % 7) as f64 * 0.01).collect();
        let close = |a: f64, b: f64| a.is_nan() && b.is_nan() || (a - b).abs() <= 1e-14 * b.abs() + 1e-300;
        let (mut fast, mut slow) = (vec![0.0; r_sq.len()], vec![0.0; r_sq.len()]);
        squared_exponential_batch(&r_sq, &mut fast);
        squared_exponential_batch_portable(&r_sq, &mut slow);
        for ((&a, &b), &r2) in fast.iter().zip(&slow).zip(&r_sq) {
            assert!(close(a, b), "{a} vs {b}");
            let want = squared_exponential_from_sq(r2);
            assert!(close(a, if want < NEGLIGIBLE_CORRELATION { 0.0 } else { want }), "{a} vs {want}");
        }
        let (mut fast_k, mut slow_k) = (vec![0.0; r_sq.len()], vec![0.0; r_sq.len()]);
        squared_exponential_update_batch(&r_sq, &diffs, 0.3, &mut fast_k);
        squared_exponential_update_batch_portable(&r_sq, &diffs, 0.3, &mut slow_k);
        let (mut in_place, mut in_place_slow) = (r_sq.clone(), r_sq.clone());
        squared_exponential_batch_in_place(&mut in_place);
        squared_exponential_batch_in_place_portable(&mut in_place_slow);
        let pairs = fast_k
            .iter()
            .zip(&slow_k)
            .chain(in_place.iter().zip(&in_place_slow))
            .chain(in_place.iter().zip(&fast));
        for (a, b) in pairs {
            assert!(close(*a, *b), "{a} vs {b}");
        }
    }
}
