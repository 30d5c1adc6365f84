//! The posterior over GP hyperparameters and the two ways the engine estimates them.
//!
//! - [`HyperLayout`]: the full hyperparameter vector, the kernel's θ (see
//!   [`crate::kernel::KernelSpec`]) followed, when the noise is learned, by log σ_n², and its
//!   independent Gaussian prior ([`GaussianPrior`]).
//! - [`HyperTarget`]: log p(θ | D) = log N(y; m, K_θ) + log p(θ), evaluated into reused
//!   buffers. It implements the slice sampler's [`crate::mcmc::CoordinateTarget`] with
//!   cheap one-coordinate updates, and gives value and analytic gradient for MAP.
//! - [`map`]: multi-start L-BFGS ([`lbfgs`]) on the same log posterior.

pub mod lbfgs;
pub mod map;
mod target;

pub use map::{maximize_posterior, MapSettings};
pub use target::HyperTarget;

use crate::kernel::KernelSpec;
use crate::rng::EngineRng;
use rand_distr::{Distribution, StandardNormal};

/// Prior mean of log σ_n² when the noise is learned: σ_n² = 0.01 of the signal variance (a
/// noise standard deviation of 10% of the output's), a typical level for noisy robot
/// objectives, and the chain's starting point.
pub const LOG_NOISE_PRIOR_MEAN: f64 = -4.605_170_185_988_091; // ln 0.01
/// Prior standard deviation of log σ_n²: weak; ±2 sd spans σ_n² ∈ [6e−8, 1.6e3].
pub const LOG_NOISE_PRIOR_STD: f64 = 3.0;

/// How the observation-noise variance σ_n² (relative to the signal variance) is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NoiseModel {
    /// A fixed σ_n² (the paper: 1e−4).
    Fixed(f64),
    /// log σ_n² is the last hyperparameter, with prior N([`LOG_NOISE_PRIOR_MEAN`],
    /// [`LOG_NOISE_PRIOR_STD`]²).
    Learned,
}

/// Independent Gaussian priors, one per coordinate.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianPrior {
    /// Means.
    pub means: Vec<f64>,
    /// Standard deviations (> 0).
    pub stds: Vec<f64>,
}

impl GaussianPrior {
    /// Σ_i log N(x_i; μ_i, s_i²), normalizing constants included.
    pub fn log_density(&self, x: &[f64]) -> f64 {
        const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;
        x.iter()
            .zip(self.means.iter().zip(&self.stds))
            .map(|(&xi, (&mean, &std))| {
                let z = (xi - mean) / std;
                -0.5 * z * z - std.ln() - HALF_LN_2PI
            })
            .sum()
    }

    /// Adds ∂ log p/∂x_i = −(x_i − μ_i)/s_i² to `grad[i]`.
    pub fn add_gradient(&self, x: &[f64], grad: &mut [f64]) {
        for (g, (&xi, (&mean, &std))) in grad.iter_mut().zip(x.iter().zip(self.means.iter().zip(&self.stds)))
        {
            *g -= (xi - mean) / (std * std);
        }
    }

    /// One independent draw from the prior.
    pub fn sample(&self, rng: &mut EngineRng) -> Vec<f64> {
        self.means
            .iter()
            .zip(&self.stds)
            .map(|(&mean, &std)| {
                let z: f64 = StandardNormal.sample(rng);
                mean + std * z
            })
            .collect()
    }
}

/// The layout of the full hyperparameter vector: kernel θ first, then log σ_n² if learned.
#[derive(Debug, Clone, PartialEq)]
pub struct HyperLayout {
    /// The kernel structure.
    pub kernel: KernelSpec,
    /// Input dimension d.
    pub dim: usize,
    /// Fixed or learned noise.
    pub noise: NoiseModel,
}

impl HyperLayout {
    /// Number of kernel hyperparameters.
    pub fn n_kernel(&self) -> usize {
        self.kernel.n_hyperparameters(self.dim)
    }

    /// Length of the full vector.
    pub fn len(&self) -> usize {
        self.n_kernel() + usize::from(matches!(self.noise, NoiseModel::Learned))
    }

    /// Whether the vector is empty (never, for d ≥ 1).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The prior of the full vector.
    pub fn prior(&self) -> GaussianPrior {
        let mut means = self.kernel.prior_means(self.dim);
        let mut stds = self.kernel.prior_stds(self.dim);
        if matches!(self.noise, NoiseModel::Learned) {
            means.push(LOG_NOISE_PRIOR_MEAN);
            stds.push(LOG_NOISE_PRIOR_STD);
        }
        GaussianPrior { means, stds }
    }

    /// σ_n² under `hyper` (a full vector).
    pub fn noise_variance(&self, hyper: &[f64]) -> f64 {
        match self.noise {
            NoiseModel::Fixed(variance) => variance,
            NoiseModel::Learned => hyper[self.n_kernel()].exp(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn prior_density_and_gradient_agree_with_the_gaussian_formula() {
        let prior = GaussianPrior { means: vec![0.5, 1.0], stds: vec![0.2, 5.0] };
        let x = [0.7, -2.0];
        let expected = -0.5 * (1.0_f64 + 0.36) - (0.2_f64 * 5.0).ln() - (2.0 * std::f64::consts::PI).ln();
        assert_relative_eq!(prior.log_density(&x), expected, epsilon = 1e-12);
        let mut grad = [0.0; 2];
        prior.add_gradient(&x, &mut grad);
        assert_relative_eq!(grad[0], -0.2 / 0.04, epsilon = 1e-12);
        assert_relative_eq!(grad[1], 3.0 / 25.0, epsilon = 1e-12);
    }

    #[test]
    fn learned_noise_appends_one_coordinate() {
        let layout = HyperLayout { kernel: KernelSpec::Matern52Ard, dim: 2, noise: NoiseModel::Learned };
        assert_eq!(layout.len(), 3);
        let prior = layout.prior();
        assert_eq!(prior.means, vec![1.0, 1.0, LOG_NOISE_PRIOR_MEAN]);
        assert_relative_eq!(layout.noise_variance(&[0.0, 0.0, 0.01_f64.ln()]), 0.01, epsilon = 1e-15);
        let fixed = HyperLayout { noise: NoiseModel::Fixed(1e-4), ..layout };
        assert_eq!(fixed.len(), 2);
        assert_eq!(fixed.noise_variance(&[0.0, 0.0]), 1e-4);
    }
}
