//! Maximum a posteriori hyperparameters: multi-start L-BFGS on log p(θ | D), the cheap
//! alternative to slice sampling (docs/design.md §4.4).
//!
//! Budget (the defaults): with no warm start, the prior mean and
//! [`MapSettings::n_random_starts`] = 2 random starts; with a warm start (the previous fit's
//! answer, which after one new observation is almost always next to the new optimum), the
//! warm start, the prior mean and [`MapSettings::n_random_starts_when_warm`] = 0 random
//! starts. Each start runs at most [`MapSettings::max_iterations`] = 50 L-BFGS iterations
//! (about 1.2 evaluations per iteration, each a Cholesky, an inverse and an O(n²·#θ)
//! gradient contraction: ≈ 0.1 ms at n = 100, d = 4). The best end point wins.
//!
//! Random starts are *not* drawn from the prior itself: N(1, 5²) on a log-lengthscale puts
//! most of its mass on ℓ < 0.01 or ℓ > 100, where the likelihood is flat and a local
//! optimizer stalls. They draw θ_p from its prior, log ℓ uniformly on [ln 0.05, ln 2] (the
//! lengthscales that matter on the unit cube) and log σ_n² from N(prior mean, 1).

use super::lbfgs::{self, LbfgsSettings};
use super::HyperTarget;
use crate::kernel::CoordinateRole;
use crate::rng::EngineRng;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// The MAP search budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapSettings {
    /// Random starts besides the prior mean when there is no warm start.
    pub n_random_starts: usize,
    /// Random starts besides the warm start and the prior mean when there is one.
    pub n_random_starts_when_warm: usize,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// Stop a start when ‖∇ log p‖_∞ is below this.
    pub gradient_tolerance: f64,
}

impl Default for MapSettings {
    fn default() -> Self {
        Self {
            n_random_starts: 2,
            n_random_starts_when_warm: 0,
            max_iterations: 50,
            gradient_tolerance: 1e-4,
        }
    }
}

/// Returns the best hyperparameter vector found, and leaves it committed in `target`.
/// `warm_start`, if given, must have the target's length (it is ignored otherwise).
pub fn maximize_posterior(
    target: &mut HyperTarget,
    warm_start: Option<&[f64]>,
    settings: &MapSettings,
    rng: &mut EngineRng,
) -> Vec<f64> {
    let layout = target.layout().clone();
    let prior = target.prior().clone();
    let n = layout.len();
    let mut starts: Vec<Vec<f64>> = Vec::with_capacity(settings.n_random_starts + 2);
    let warm_start = warm_start.filter(|w| w.len() == n && w.iter().all(|v| v.is_finite()));
    let n_random = match warm_start {
        Some(warm) => {
            starts.push(warm.to_vec());
            settings.n_random_starts_when_warm
        }
        None => settings.n_random_starts,
    };
    starts.push(prior.means.clone());
    for _ in 0..n_random {
        let start = (0..n)
            .map(|k| {
                if k >= layout.n_kernel() {
                    let z: f64 = StandardNormal.sample(rng);
                    return prior.means[k] + z;
                }
                match layout.kernel.role(layout.dim, k) {
                    CoordinateRole::Centre { .. } => {
                        let z: f64 = StandardNormal.sample(rng);
                        prior.means[k] + prior.stds[k] * z
                    }
                    CoordinateRole::LogLengthscale { .. } => rng.random_range(0.05_f64.ln()..2.0_f64.ln()),
                    CoordinateRole::AdditiveShare => {
                        let z: f64 = StandardNormal.sample(rng);
                        prior.means[k] + prior.stds[k] * z
                    }
                }
            })
            .collect();
        starts.push(start);
    }
    let lbfgs_settings = LbfgsSettings {
        max_iterations: settings.max_iterations,
        gradient_tolerance: settings.gradient_tolerance,
        ..LbfgsSettings::default()
    };
    let mut best: Option<(f64, Vec<f64>)> = None;
    for start in &starts {
        let result = lbfgs::minimize(
            |x, grad| {
                let value = target.value_and_gradient(x, grad);
                grad.iter_mut().for_each(|g| *g = -*g);
                -value
            },
            start,
            &lbfgs_settings,
        );
        let log_posterior = -result.value;
        if log_posterior.is_finite() && best.as_ref().is_none_or(|(value, _)| log_posterior > *value) {
            best = Some((log_posterior, result.x));
        }
    }
    let best = best.map_or_else(|| prior.means.clone(), |(_, x)| x);
    target.set_state(&best);
    best
}
