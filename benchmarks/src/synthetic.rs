//! The paper's synthetic test functions (docs/design.md §5.3–5.5): the 1-D
//! RKHS function ([`Rkhs`]), the 2-D Gaussian mixture in the RA-L runner's variant B
//! ([`GaussianMixture::variant_b`], registered as `gm`) and Nogueira's variant A
//! ([`GaussianMixture::variant_a`], `gm-a`), and 4-D Michalewicz ([`Michalewicz4`]).
//!
//! All return the original function's value with no runner scaling: the RA-L runner's ×100
//! (gm) and ×5 (michalewicz4) are hand scalings the service's output standardization replaces.

use crate::evaluator::{check_point, finite_value, EvalError, Evaluator, Goal, Parameter};
use std::f64::consts::PI;

/// RKHS function of Assael, Wang & de Freitas (2014), `x ∈ [0, 1]`, maximized:
/// f(x) = Σ_i a_i exp(−(x−s_i)²/(2·0.1²)) + Σ_j b_j exp(−(x−t_j)²/(2·0.01²)).
/// Global max f(0.89236) = 5.738394; its narrow peaks make the robust optimum (x ≈ 0.077 for
/// σ = 0.02) differ from the global one.
#[derive(Debug)]
pub struct Rkhs {
    parameters: Vec<Parameter>,
}

/// Centres and weights of the broad (width 0.1) bumps of [`Rkhs`].
const RKHS_BROAD: [(f64, f64); 5] = [(0.1, 4.0), (0.15, -1.0), (0.08, 2.0), (0.3, -2.0), (0.4, 1.0)];
/// Centres and weights of the narrow (width 0.01) bumps of [`Rkhs`].
const RKHS_NARROW: [(f64, f64); 14] = [
    (0.8, 3.0),
    (0.85, 4.0),
    (0.9, 2.0),
    (0.95, 1.0),
    (0.92, -1.0),
    (0.74, 2.0),
    (0.91, 2.0),
    (0.89, 3.0),
    (0.79, 3.0),
    (0.88, 2.0),
    (0.86, -1.0),
    (0.96, -2.0),
    (0.99, 4.0),
    (0.82, -3.0),
];

impl Rkhs {
    /// The function on its original domain `[0, 1]`, parameter `x`.
    pub fn new() -> Rkhs {
        Rkhs { parameters: vec![Parameter::new("x", 0.0, 1.0)] }
    }

    /// f(x) for a scalar, the formula of the type's doc.
    pub fn value(x: f64) -> f64 {
        let broad: f64 =
            RKHS_BROAD.iter().map(|&(s, a)| a * (-(x - s).powi(2) / (2.0 * 0.1 * 0.1)).exp()).sum();
        let narrow: f64 =
            RKHS_NARROW.iter().map(|&(t, b)| b * (-(x - t).powi(2) / (2.0 * 0.01 * 0.01)).exp()).sum();
        broad + narrow
    }
}

impl Default for Rkhs {
    fn default() -> Self {
        Rkhs::new()
    }
}

impl Evaluator for Rkhs {
    fn name(&self) -> &str {
        "rkhs"
    }
    fn description(&self) -> &str {
        "RKHS function (Assael et al. 2014) on [0,1]; maximize; values in about [-2.3, 5.74], global max 5.738394 at 0.89236"
    }
    fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn goal(&self) -> Goal {
        Goal::Maximize
    }
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError> {
        check_point(self.name(), 1, x)?;
        finite_value(self.name(), Rkhs::value(x[0]))
    }
}

/// One weighted bivariate normal component of [`GaussianMixture`]: mean, covariance
/// `[[a, b], [b, c]]` (the lower triangle of the table in docs/design.md §5.4, as Cholesky and
/// scipy read it) and weight.
#[derive(Debug, Clone, Copy)]
struct Component {
    mean: [f64; 2],
    covariance: [f64; 3],
    weight: f64,
}

/// The six components of Nogueira et al.'s mixture (docs/design.md §5.4). Σ₃ is written
/// `[[2, −0.5], [0.5, 4]]`; only its lower triangle (b = 0.5) is used.
const MIXTURE: [Component; 6] = [
    Component { mean: [1.5, 0.0], covariance: [1.0, 0.0, 1.0], weight: 0.2 },
    Component { mean: [3.0, 3.0], covariance: [5.0, 0.0, 1.0], weight: 0.5 },
    Component { mean: [4.0, -1.0], covariance: [2.0, 0.5, 4.0], weight: 0.5 },
    Component { mean: [0.0, -2.0], covariance: [0.3, 0.0, 0.3], weight: 0.1 },
    Component { mean: [2.0, 2.0], covariance: [10.0, 0.0, 10.0], weight: 0.5 },
    Component { mean: [2.0, -1.0], covariance: [5.0, 0.0, 5.0], weight: 0.5 },
];

/// Which of the two published codings of the mixture to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MixtureVariant {
    /// Nogueira's C++: u = (7x₁ − 1, 8x₂ − 4), normalizer π instead of 2π (twice the pdf).
    A,
    /// The RA-L runner: x₁' = 1 − x₁ − 0.07, x₂' = x₂ + 0.03, then the same map, true pdf.
    B,
}

/// 2-D Gaussian mixture of Nogueira et al. (2016) on `[0, 1]²`, maximized: a narrow high
/// peak beside broad lower ones, the paper's example of a non-robust optimum.
///
/// Variant B (`gm`, the RA-L runner): true pdf, max 0.067829 at (0.78071, 0.22444) (the runner
/// hands BayesOpt −100·h; we return h). Variant A (`gm-a`, Nogueira's C++): twice the pdf,
/// max 0.13566 at (0.1487, 0.2550).
#[derive(Debug)]
pub struct GaussianMixture {
    variant: MixtureVariant,
    parameters: Vec<Parameter>,
}

impl GaussianMixture {
    /// The RA-L runner's coding (mirrored, shifted, true pdf), registered as `gm`.
    pub fn variant_b() -> GaussianMixture {
        GaussianMixture { variant: MixtureVariant::B, parameters: unit_square() }
    }

    /// Nogueira's C++ coding (normalizer π, so twice the pdf), registered as `gm-a`.
    pub fn variant_a() -> GaussianMixture {
        GaussianMixture { variant: MixtureVariant::A, parameters: unit_square() }
    }

    /// h at a unit-square point: Σ_k p_k N(u; μ_k, Σ_k) with the variant's input map and
    /// normalizer.
    fn value(&self, x1: f64, x2: f64) -> f64 {
        let (x1, x2, normalizer) = match self.variant {
            MixtureVariant::A => (x1, x2, PI),
            MixtureVariant::B => (1.0 - x1 - 0.07, x2 + 0.03, 2.0 * PI),
        };
        let u = [7.0 * x1 - 1.0, 8.0 * x2 - 4.0];
        MIXTURE
            .iter()
            .map(|component| {
                let [a, b, c] = component.covariance;
                let determinant = a * c - b * b;
                let d1 = u[0] - component.mean[0];
                let d2 = u[1] - component.mean[1];
                // dᵀΣ⁻¹d with Σ⁻¹ = [[c, −b], [−b, a]] / det.
                let mahalanobis = (c * d1 * d1 - 2.0 * b * d1 * d2 + a * d2 * d2) / determinant;
                component.weight * (-0.5 * mahalanobis).exp() / (normalizer * determinant.sqrt())
            })
            .sum()
    }
}

/// Parameters `x1, x2` on the unit square.
fn unit_square() -> Vec<Parameter> {
    vec![Parameter::new("x1", 0.0, 1.0), Parameter::new("x2", 0.0, 1.0)]
}

impl Evaluator for GaussianMixture {
    fn name(&self) -> &str {
        match self.variant {
            MixtureVariant::A => "gm-a",
            MixtureVariant::B => "gm",
        }
    }
    fn description(&self) -> &str {
        match self.variant {
            MixtureVariant::A => {
                "2-D Gaussian mixture, Nogueira's C++ coding (2x the pdf) on [0,1]^2; maximize; values in [0, 0.136]"
            }
            MixtureVariant::B => {
                "2-D Gaussian mixture, RA-L runner coding (mirrored, shifted, true pdf, no x100) on [0,1]^2; maximize; max 0.067829"
            }
        }
    }
    fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn goal(&self) -> Goal {
        Goal::Maximize
    }
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError> {
        check_point(self.name(), 2, x)?;
        finite_value(self.name(), self.value(x[0], x[1]))
    }
}

/// Michalewicz function, d = 4, m = 10, on its original domain `z ∈ [0, π]⁴`, minimized:
/// f(z) = −Σ_{i=1}^{4} sin(z_i)·sin(i·z_i²/π)^20. Global min −3.698857 at
/// z* = (2.202906, 1.570796, 1.284992, 1.923058). BayesOpt's unit cube is z/π, so the service's
/// unit cube for this study is the paper's (the runner's ×5 is left out).
#[derive(Debug)]
pub struct Michalewicz4 {
    parameters: Vec<Parameter>,
}

impl Michalewicz4 {
    /// The function on `[0, π]⁴`, parameters `z1..z4`.
    pub fn new() -> Michalewicz4 {
        Michalewicz4 { parameters: (1..=4).map(|i| Parameter::new(format!("z{i}"), 0.0, PI)).collect() }
    }
}

impl Default for Michalewicz4 {
    fn default() -> Self {
        Michalewicz4::new()
    }
}

impl Evaluator for Michalewicz4 {
    fn name(&self) -> &str {
        "michalewicz4"
    }
    fn description(&self) -> &str {
        "Michalewicz (d=4, m=10) on [0,pi]^4; minimize; values in [-3.698857, 0], without the runner's x5"
    }
    fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn goal(&self) -> Goal {
        Goal::Minimize
    }
    fn evaluate(&self, z: &[f64]) -> Result<f64, EvalError> {
        check_point(self.name(), 4, z)?;
        let sum: f64 = z
            .iter()
            .enumerate()
            .map(|(index, &zi)| zi.sin() * ((index as f64 + 1.0) * zi * zi / PI).sin().powi(20))
            .sum();
        finite_value(self.name(), -sum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn rkhs_matches_the_test_vectors_of_algorithm_md_14() {
        let rkhs = Rkhs::new();
        assert_relative_eq!(rkhs.evaluate(&[0.5]).unwrap(), 0.335309949, epsilon = 1e-9);
        assert_relative_eq!(rkhs.evaluate(&[0.077]).unwrap(), 4.967609764, epsilon = 1e-9);
    }

    #[test]
    fn rkhs_global_maximum_is_where_the_spec_says() {
        assert_relative_eq!(Rkhs::value(0.89236), 5.738394, epsilon = 1e-6);
        // It is a local maximum: a finer grid around it finds nothing higher than 1e-6 above.
        let best = (0..=2000).map(|i| Rkhs::value(0.8913 + i as f64 * 1e-6)).fold(f64::MIN, f64::max);
        assert_relative_eq!(best, 5.738394, epsilon = 1e-6);
        // And it is the global one: a 0.0001 grid on [0, 1] finds nothing higher.
        let grid_best = (0..=10_000).map(|i| Rkhs::value(i as f64 * 1e-4)).fold(f64::MIN, f64::max);
        assert!(grid_best <= 5.738394 + 1e-6, "grid found {grid_best}");
        // The other maxima listed in docs/design.md §5.3.
        assert_relative_eq!(Rkhs::value(0.79429), 5.1753, epsilon = 1e-4);
        assert_relative_eq!(Rkhs::value(0.07773), 4.96777, epsilon = 1e-5);
        assert_relative_eq!(Rkhs::value(0.99016), 3.97863, epsilon = 1e-5);
    }

    #[test]
    fn gm_variant_b_matches_the_test_vector_and_its_maximum() {
        let gm = GaussianMixture::variant_b();
        assert_eq!(gm.name(), "gm");
        assert_relative_eq!(gm.evaluate(&[0.5, 0.5]).unwrap(), 0.05552880, epsilon = 1e-8);
        assert_relative_eq!(gm.evaluate(&[0.78071, 0.22444]).unwrap(), 0.067829, epsilon = 1e-6);
        let grid_best = (0..=200)
            .flat_map(|i| (0..=200).map(move |j| [i as f64 / 200.0, j as f64 / 200.0]))
            .map(|x| gm.evaluate(&x).unwrap())
            .fold(f64::MIN, f64::max);
        assert!(grid_best <= 0.067829 + 1e-6, "grid found {grid_best}");
    }

    #[test]
    fn gm_variant_a_matches_the_test_vector_and_is_twice_the_pdf_at_its_peak() {
        let gm = GaussianMixture::variant_a();
        assert_eq!(gm.name(), "gm-a");
        assert_relative_eq!(gm.evaluate(&[0.5, 0.5]).unwrap(), 0.10586651, epsilon = 1e-8);
        // Spec minima are in true-pdf values; the C++ scale is twice them.
        assert_relative_eq!(gm.evaluate(&[0.1487, 0.2550]).unwrap() / 2.0, 0.06783, epsilon = 1e-5);
        assert_relative_eq!(gm.evaluate(&[0.3962, 0.4888]).unwrap() / 2.0, 0.05802, epsilon = 1e-5);
        assert_relative_eq!(gm.evaluate(&[0.5775, 0.8513]).unwrap() / 2.0, 0.04851, epsilon = 1e-5);
    }

    #[test]
    fn gm_variant_b_is_variant_a_mirrored_shifted_and_halved() {
        let (a, b) = (GaussianMixture::variant_a(), GaussianMixture::variant_b());
        for (x1, x2) in [(0.1, 0.2), (0.5, 0.5), (0.9, 0.7)] {
            let mirrored = [1.0 - x1 - 0.07, x2 + 0.03];
            assert_relative_eq!(
                b.evaluate(&[x1, x2]).unwrap(),
                a.evaluate(&mirrored).unwrap() / 2.0,
                max_relative = 1e-12
            );
        }
    }

    #[test]
    fn michalewicz4_matches_the_test_vector_and_its_known_minimum() {
        let micha = Michalewicz4::new();
        assert_relative_eq!(micha.evaluate(&[PI / 2.0; 4]).unwrap(), -1.001953125, epsilon = 1e-12);
        // docs/design.md §5.5 quotes z*₂ as 1.570796; it is π/2.
        let z_star = [2.202906, std::f64::consts::FRAC_PI_2, 1.284992, 1.923058];
        assert_relative_eq!(micha.evaluate(&z_star).unwrap(), -3.698857, epsilon = 1e-6);
        // The unit-cube x* of docs/design.md §5.5 maps to the same point.
        let x_star = [0.70121, 0.5, 0.40903, 0.61213];
        let from_unit: Vec<f64> = x_star.iter().map(|x| x * PI).collect();
        assert_relative_eq!(micha.evaluate(&from_unit).unwrap(), -3.698857, epsilon = 1e-4);
        // z* is a minimum along every coordinate (f is separable).
        for i in 0..4 {
            for step in [-1e-3, 1e-3] {
                let mut z = z_star;
                z[i] += step;
                assert!(micha.evaluate(&z).unwrap() > -3.698857, "coordinate {i} step {step}");
            }
        }
    }

    #[test]
    fn synthetic_functions_reject_bad_points() {
        assert!(matches!(Rkhs::new().evaluate(&[]), Err(EvalError::DimensionMismatch { .. })));
        assert!(matches!(
            GaussianMixture::variant_b().evaluate(&[f64::NAN, 0.0]),
            Err(EvalError::NonFinite { .. })
        ));
        assert!(matches!(
            Michalewicz4::new().evaluate(&[0.0; 5]),
            Err(EvalError::DimensionMismatch { expected: 4, got: 5, .. })
        ));
    }
}
