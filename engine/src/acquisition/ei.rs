//! Expected improvement for **minimization** (docs/design.md §4.5) and its logarithm.
//!
//! With incumbent ρ, posterior mean μ and standard deviation σ, z = (ρ − μ)/σ and
//! EI = (ρ − μ)Φ(z) + σφ(z) = σ·h(z), h(z) = φ(z) + zΦ(z). The plain form underflows to 0
//! once z < −38 and loses digits to cancellation well before (φ(z) ≈ |z|Φ(z) there), which
//! flattens every acquisition landscape the optimizer and the Boltzmann sampler see. So the
//! engine works with [`log_expected_improvement`] and only exponentiates at the end.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// Below this standard deviation the posterior is treated as a point mass and
/// EI = max(ρ − μ, 0) (docs/design.md §4.5: the authors' code has no guard and divides by 0).
pub const STD_DEV_FLOOR: f64 = 1e-12;

/// ln √(2π).
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
/// 1/√(2π).
const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;
/// Where the naive log h(z) stops being used (BoTorch's `_log_ei_helper` bound).
const DIRECT_LOG_BOUND: f64 = -1.0;
/// erfcx(x) = erfc(x)·e^{x²} is computed directly below this x and by its asymptotic series
/// above it; erfc(26) ≈ 5.7e-296 is still a normal double.
const ERFCX_SERIES_FROM: f64 = 26.0;
/// Terms of the asymptotic series used for |z| ≥ √2·26: the 12th term is below 1e-22.
const ASYMPTOTIC_TERMS: usize = 12;

/// Standard normal density φ(z).
pub fn normal_pdf(z: f64) -> f64 {
    INV_SQRT_2PI * (-0.5 * z * z).exp()
}

/// Standard normal distribution function Φ(z) = erfc(−z/√2)/2, accurate in relative terms
/// deep into the lower tail (unlike 1 − Q or (1 + erf)/2).
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z * FRAC_1_SQRT_2)
}

/// EI of a Gaussian N(`mean`, `std_dev`²) below `incumbent` (minimization):
/// (ρ − μ)Φ(z) + σφ(z) with z = (ρ − μ)/σ; max(ρ − μ, 0) when σ < [`STD_DEV_FLOOR`].
/// Underflows to 0 for z < −38; use [`log_expected_improvement`] where that matters.
///
/// ```
/// # use robopt_engine::acquisition::ei::expected_improvement;
/// assert!((expected_improvement(0.2, 0.5, 0.0) - 0.115_219_418).abs() < 1e-9);
/// ```
pub fn expected_improvement(mean: f64, std_dev: f64, incumbent: f64) -> f64 {
    let improvement = incumbent - mean;
    if std_dev.is_nan() || std_dev < STD_DEV_FLOOR {
        return improvement.max(0.0);
    }
    let z = improvement / std_dev;
    (std_dev * (normal_pdf(z) + z * normal_cdf(z))).max(0.0)
}

/// ln EI of a Gaussian N(`mean`, `std_dev`²) below `incumbent`, accurate to a few ulps in
/// relative terms for every z = (ρ − μ)/σ ≥ −1.3e154 (below that z² overflows, and so does
/// the true value, which is < −f64::MAX; the result is then −∞). −∞ when σ is below
/// [`STD_DEV_FLOOR`] and μ ≥ ρ.
pub fn log_expected_improvement(mean: f64, std_dev: f64, incumbent: f64) -> f64 {
    let improvement = incumbent - mean;
    if std_dev.is_nan() || std_dev < STD_DEV_FLOOR {
        return if improvement > 0.0 { improvement.ln() } else { f64::NEG_INFINITY };
    }
    std_dev.ln() + log_h(improvement / std_dev)
}

/// ln h(z) = ln(φ(z) + zΦ(z)), EI of a standard normal below z, for all z.
///
/// Three regimes (following BoTorch's `_log_ei_helper`, with an asymptotic series in place
/// of its ε^(−1/2) cut-off):
/// - z > −1: h(z) ≥ 0.083 is computed directly; the cancellation is at most a factor 3.
/// - −36.8 < z ≤ −1: h(z) = φ(z)·(1 − |z|Φ(z)/φ(z)) and |z|Φ(z)/φ(z) = |z|·√(π/2)·erfcx(|z|/√2),
///   so ln h = ln φ(z) + ln(1 − e^w) with w = ln(|z|√(π/2)·erfcx(|z|/√2)) < 0, and
///   ln(1 − e^w) is taken with `expm1`/`ln_1p` as appropriate.
/// - z ≤ −36.8: 1 − |z|Φ(z)/φ(z) = z⁻² − 3z⁻⁴ + 15z⁻⁶ − … (the Mills-ratio asymptotic series), so
///   ln h = ln φ(z) − 2 ln|z| + ln(1 − 3z⁻² + 15z⁻⁴ − …), which has no cancellation at all.
pub fn log_h(z: f64) -> f64 {
    if z.is_nan() {
        return f64::NAN;
    }
    if z > DIRECT_LOG_BOUND {
        return (normal_pdf(z) + z * normal_cdf(z)).ln();
    }
    let log_pdf = -0.5 * z * z - LN_SQRT_2PI;
    let x = -z * FRAC_1_SQRT_2;
    if x < ERFCX_SERIES_FROM {
        let w = (-z * (0.5 * PI).sqrt() * erfcx_moderate(x)).ln();
        log_pdf + log1mexp(w)
    } else {
        // Σ_{n≥1} (−1)^(n+1) (2n−1)!! z^(−2n) = z⁻²·(1 − 3z⁻² + 15z⁻⁴ − …).
        let inv_z2 = 1.0 / (z * z);
        let mut term = 1.0;
        let mut series = 1.0;
        for n in 1..ASYMPTOTIC_TERMS {
            term *= -((2 * n + 1) as f64) * inv_z2;
            series += term;
        }
        log_pdf - 2.0 * (-z).ln() + series.ln()
    }
}

/// erfcx(x) = e^{x²}·erfc(x) for 0 ≤ x < 26. x² is split exactly into hi + lo (with an FMA)
/// so that e^{x²} keeps full relative precision even where x² ≈ 676.
fn erfcx_moderate(x: f64) -> f64 {
    let hi = x * x;
    let lo = x.mul_add(x, -hi);
    libm::erfc(x) * hi.exp() * (1.0 + lo)
}

/// ln(1 − eʷ) for w < 0 without cancellation (Mächler 2012).
fn log1mexp(w: f64) -> f64 {
    if w > -std::f64::consts::LN_2 {
        (-w.exp_m1()).ln()
    } else {
        (-w.exp()).ln_1p()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn ei_matches_the_spec_test_vectors() {
        // docs/design.md §8.
        assert_relative_eq!(expected_improvement(0.2, 0.5, 0.0), 0.115_219_418, epsilon = 1e-9);
        assert_relative_eq!(expected_improvement(-0.1, 0.3, 0.0), 0.176_270_834, epsilon = 1e-9);
        // BoTorch's test_analytic.py: mean −0.5, variance 1, incumbent 0 → φ(0.5) + 0.5Φ(0.5).
        assert_relative_eq!(expected_improvement(-0.5, 1.0, 0.0), 0.697_796_557, epsilon = 1e-9);
    }

    #[test]
    fn ei_of_a_point_mass_is_the_plain_improvement() {
        assert_eq!(expected_improvement(-0.25, 0.0, 0.5), 0.75);
        assert_eq!(expected_improvement(0.75, 1e-13, 0.5), 0.0);
        assert_eq!(log_expected_improvement(0.75, 0.0, 0.5), f64::NEG_INFINITY);
        assert_relative_eq!(log_expected_improvement(-0.25, 0.0, 0.5), 0.75f64.ln());
    }

    #[test]
    fn log_ei_equals_the_log_of_ei_where_plain_ei_is_accurate() {
        // For z ≥ −3 the plain formula loses at most a few ulps.
        for step in 0..=400 {
            let z = -3.0 + step as f64 * 0.1;
            let sigma = 0.37;
            let mean = 1.5 - z * sigma;
            let plain = expected_improvement(mean, sigma, 1.5).ln();
            assert_relative_eq!(log_expected_improvement(mean, sigma, 1.5), plain, max_relative = 1e-12);
        }
    }

    /// h(z) = ∫_{−∞}^{z} Φ(t) dt (h′ = Φ), by composite Simpson on [z − 40/|z|, z]: an
    /// independent reference that uses only erfc, not the Mills-ratio algebra of `log_h`.
    fn h_by_quadrature(z: f64) -> f64 {
        let width = 40.0 / z.abs();
        let n = 20_000;
        let step = width / n as f64;
        let mut sum = normal_cdf(z - width) + normal_cdf(z);
        for i in 1..n {
            let t = z - width + i as f64 * step;
            sum += if i % 2 == 1 { 4.0 } else { 2.0 } * normal_cdf(t);
        }
        sum * step / 3.0
    }

    #[test]
    fn log_ei_is_accurate_in_the_tail_against_quadrature() {
        for z in [-1.5, -3.0, -5.0, -10.0, -20.0, -30.0, -36.0, -37.5] {
            let reference = h_by_quadrature(z).ln();
            assert_relative_eq!(log_h(z), reference, max_relative = 1e-9);
        }
    }

    #[test]
    fn log_ei_is_continuous_at_its_branch_points() {
        let series_start = -ERFCX_SERIES_FROM * std::f64::consts::SQRT_2;
        for bound in [DIRECT_LOG_BOUND, series_start] {
            let below = log_h(bound - 1e-9);
            let above = log_h(bound + 1e-9);
            // The slope of ln h is Φ/h ≈ |z| there, so 2e-9 of z moves it by ≈ 2e-9·|z|.
            assert!((below - above).abs() < 1e-7 * bound.abs(), "jump at {bound}: {below} vs {above}");
            assert!(below < above);
        }
    }

    #[test]
    fn log_ei_stays_finite_and_increasing_far_in_the_tail() {
        let mut previous = f64::NEG_INFINITY;
        let mut z = -1e150;
        while z < 50.0 {
            let value = log_h(z);
            assert!(value.is_finite(), "log h({z}) = {value}");
            assert!(value > previous, "log h not increasing at {z}");
            previous = value;
            z = if z < -1.0 { z * 0.9 } else { z + 0.5 };
        }
        // Leading order far out: ln φ(z) − 2 ln|z|.
        let z = -1e6;
        assert_relative_eq!(log_h(z), -0.5 * z * z - LN_SQRT_2PI - 2.0 * 1e6f64.ln(), max_relative = 1e-15);
        assert_eq!(log_h(-1e160), f64::NEG_INFINITY);
    }

    #[test]
    fn normal_cdf_keeps_relative_accuracy_in_the_lower_tail() {
        // Φ(−10) = 7.619853024160527e-24 (tables).
        assert_relative_eq!(normal_cdf(-10.0), 7.619_853_024_160_527e-24, max_relative = 1e-13);
        assert_relative_eq!(normal_cdf(0.0), 0.5);
    }
}
