//! Spartan weights λ_j(x) = sqrt(ω_j(x) / Σ_p ω_p(x)) over M local kernels and one global
//! kernel (docs/design.md §4.2), with ω_j(x) = Π_i φ((x_i − c_j,i)/s_j).
//!
//! Departure from the paper (docs/design.md §7, Q4): by default ω_j is the authors' code's
//! *un-normalized* bump, with no 1/s_j factor, so every ω_j peaks at φ(0)^d; the paper's
//! literal normalized densities are [`WeightForm::NormalizedDensity`]. The weights are
//! computed in log space and normalized by the largest log weight, so they stay finite and
//! sum (squared) to 1 for any finite x, even far outside the cube where every ω underflows.

/// Weights below this are set to 0. A product λ_j(a)λ_j(b) below 1e−100 contributes nothing
/// a Cholesky factor of a matrix with unit diagonal can resolve, but such products, and
/// the products of them that elimination forms, would be subnormal numbers, on which x86
/// arithmetic is about a hundred times slower.
pub const NEGLIGIBLE_WEIGHT: f64 = 1e-50;

/// Whether the Spartan weighting functions are bumps or densities.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WeightForm {
    /// ω_j(x) = Π_i φ((x_i − c_j,i)/s_j): the authors' code, the default.
    #[default]
    Unnormalized,
    /// ω_j(x) = Π_i φ((x_i − c_j,i)/s_j)/s_j: the paper's N(c_j, s_j² I) densities.
    NormalizedDensity,
}

/// The fixed structure of a Spartan kernel. The local kernels share one learned centre θ_p;
/// each has its own window width (the "funnel" of docs/design.md §4.2 when M > 1).
#[derive(Debug, Clone, PartialEq)]
pub struct SpartanSpec {
    /// Bump or density weights.
    pub weight_form: WeightForm,
    /// Window standard deviation s_l of each local kernel, the same in every dimension
    /// (unit-cube units). One entry per local kernel, M ≥ 1.
    pub local_widths: Vec<f64>,
    /// Centre ψ of the global window, the same in every dimension.
    pub global_centre: f64,
    /// Standard deviation s_g of the global window, the same in every dimension.
    pub global_width: f64,
}

impl Default for SpartanSpec {
    /// The paper's and the authors' experiments: M = 1, s_l = 0.05, ψ = 0.5, s_g = 10.
    fn default() -> Self {
        Self {
            weight_form: WeightForm::Unnormalized,
            local_widths: vec![0.05],
            global_centre: 0.5,
            global_width: 10.0,
        }
    }
}

impl SpartanSpec {
    /// Number of local kernels M.
    pub fn n_local(&self) -> usize {
        self.local_widths.len()
    }

    /// Window width of component `component` (locals first, the global last).
    fn width(&self, component: usize) -> f64 {
        self.local_widths.get(component).copied().unwrap_or(self.global_width)
    }

    /// Writes λ_j(x) for j = local_1, …, local_M, global into `lambda[..M + 1]`, given the
    /// local centre `centre` (θ_p, d values) and the point `x` (d values).
    pub fn weights(&self, centre: &[f64], x: &[f64], lambda: &mut [f64]) {
        let n_local = self.n_local();
        let local_sq: f64 = x.iter().zip(centre).map(|(xi, ci)| (xi - ci) * (xi - ci)).sum();
        let global_sq: f64 = x.iter().map(|xi| (xi - self.global_centre) * (xi - self.global_centre)).sum();
        let dim = x.len() as f64;
        let log_norm = |width: f64| match self.weight_form {
            WeightForm::Unnormalized => 0.0,
            WeightForm::NormalizedDensity => -dim * width.ln(),
        };
        let mut max_log = f64::NEG_INFINITY;
        for (component, slot) in lambda.iter_mut().enumerate().take(n_local + 1) {
            let width = self.width(component);
            let sq = if component < n_local { local_sq } else { global_sq };
            let log_omega = -0.5 * sq / (width * width) + log_norm(width);
            *slot = log_omega;
            max_log = max_log.max(log_omega);
        }
        let mut total = 0.0;
        for slot in lambda.iter_mut().take(n_local + 1) {
            *slot = (*slot - max_log).exp();
            total += *slot;
        }
        for slot in lambda.iter_mut().take(n_local + 1) {
            let weight = (*slot / total).sqrt();
            *slot = if weight < NEGLIGIBLE_WEIGHT { 0.0 } else { weight };
        }
    }

    /// ∂ log ω_j(x)/∂c_i for the local component `component` at coordinate value `x_i` and
    /// centre value `c_i`: (x_i − c_i)/s_j². Zero for the global component, whose centre is
    /// fixed.
    pub fn log_weight_centre_slope(&self, component: usize, x_i: f64, c_i: f64) -> f64 {
        if component < self.n_local() {
            let width = self.local_widths[component];
            (x_i - c_i) / (width * width)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn code_weights_match_the_spec_test_vectors() {
        let spec = SpartanSpec::default();
        let mut lambda = [0.0; 2];
        spec.weights(&[0.5], &[0.5], &mut lambda);
        // docs/design.md §8's 0.70711 is 1/√2: equal weights at the centre.
        assert_relative_eq!(lambda[0], std::f64::consts::FRAC_1_SQRT_2, epsilon = 1e-12);
        assert_relative_eq!(lambda[1], std::f64::consts::FRAC_1_SQRT_2, epsilon = 1e-12);
        spec.weights(&[0.5], &[0.6], &mut lambda);
        assert_relative_eq!(lambda[0], 0.34527, epsilon = 1e-5);
        assert_relative_eq!(lambda[1], 0.93851, epsilon = 1e-5);
    }

    #[test]
    fn density_weights_match_the_spec_test_vectors() {
        let spec = SpartanSpec { weight_form: WeightForm::NormalizedDensity, ..SpartanSpec::default() };
        let mut lambda = [0.0; 2];
        spec.weights(&[0.5], &[0.5], &mut lambda);
        assert_relative_eq!(lambda[0], 0.99751, epsilon = 1e-5);
        assert_relative_eq!(lambda[1], 0.07053, epsilon = 1e-5);
    }

    #[test]
    fn weights_stay_normalized_far_outside_the_cube() {
        let spec = SpartanSpec { local_widths: vec![0.05, 0.2], ..SpartanSpec::default() };
        let mut lambda = [0.0; 3];
        for x in [-1e4, -3.0, 0.0, 0.45, 1.0, 7.0, 1e4] {
            spec.weights(&[0.4, 0.6], &[x, 0.5], &mut lambda);
            let total: f64 = lambda.iter().map(|l| l * l).sum();
            assert_relative_eq!(total, 1.0, epsilon = 1e-14);
        }
    }
}
