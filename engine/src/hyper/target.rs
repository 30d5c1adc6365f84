//! log p(θ | D) for the GP hyperparameters, evaluated into buffers allocated once.
//!
//! One evaluation at n points: (re)build the part of K the change touches (see
//! [`TrainingKernel`]), assemble K (n²/2 multiply-adds per base kernel), Cholesky (n³/3),
//! one triangular solve (n²). Nothing is allocated after [`HyperTarget::new`].

use super::{GaussianPrior, HyperLayout};
use crate::gp::Factorization;
use crate::kernel::{KernelSpec, PointSet, TrainingKernel};
use crate::mcmc::CoordinateTarget;
use faer::Mat;

/// The log posterior of the full hyperparameter vector for one dataset (points and
/// residuals y − m in model units).
#[derive(Debug)]
pub struct HyperTarget {
    layout: HyperLayout,
    prior: GaussianPrior,
    kernel: TrainingKernel,
    residual: Vec<f64>,
    factorization: Factorization,
    /// The committed full vector and its log posterior.
    state: Vec<f64>,
    state_log_posterior: f64,
    /// Log prior of the committed state.
    state_log_prior: f64,
    /// The last proposal (coordinate, value), its log prior and its log posterior.
    proposal: Option<(usize, f64)>,
    proposal_log_prior: f64,
    proposal_log_posterior: f64,
    /// Log marginal likelihood of the global-only Spartan kernel (every local weight flushed
    /// to 0), keyed by the kernel's global version and the noise variance's bits.
    global_only: Option<(u64, u64, f64)>,
    /// Gradient buffers (K⁻¹, then W = ααᵀ − K⁻¹), allocated on first use.
    gradient_matrix: Option<Mat<f64>>,
    alpha: Vec<f64>,
    /// Number of log-posterior evaluations so far (for budgets and reports), and how many
    /// of them the global-only cache answered without a factorization.
    evaluations: usize,
    cached_evaluations: usize,
}

impl HyperTarget {
    /// The target for `points` with residuals `residual` (same length), committed at
    /// `initial` (a full vector of `layout.len()` values).
    pub fn new(layout: HyperLayout, points: PointSet, residual: Vec<f64>, initial: &[f64]) -> Self {
        let n = points.len();
        let n_kernel = layout.n_kernel();
        let kernel = TrainingKernel::new(layout.kernel.clone(), points, &initial[..n_kernel]);
        let prior = layout.prior();
        let mut target = Self {
            layout,
            prior,
            kernel,
            residual,
            factorization: Factorization::new(n),
            state: initial.to_vec(),
            state_log_posterior: f64::NEG_INFINITY,
            state_log_prior: f64::NEG_INFINITY,
            proposal: None,
            proposal_log_prior: f64::NEG_INFINITY,
            proposal_log_posterior: f64::NEG_INFINITY,
            global_only: None,
            gradient_matrix: None,
            alpha: vec![0.0; n],
            evaluations: 0,
            cached_evaluations: 0,
        };
        target.state_log_posterior = target.evaluate(false);
        target
    }

    /// The layout of the hyperparameter vector.
    pub fn layout(&self) -> &HyperLayout {
        &self.layout
    }

    /// The prior.
    pub fn prior(&self) -> &GaussianPrior {
        &self.prior
    }

    /// The kernel structure.
    pub fn kernel_spec(&self) -> &KernelSpec {
        self.kernel.spec()
    }

    /// Number of log-posterior evaluations made so far.
    pub fn evaluations(&self) -> usize {
        self.evaluations
    }

    /// How many of [`evaluations`](Self::evaluations) were answered from the global-only
    /// cache (no factorization).
    pub fn cached_evaluations(&self) -> usize {
        self.cached_evaluations
    }

    /// Commits `hyper` (a full vector) and returns its log posterior (−∞ if K cannot be
    /// factorized even with jitter).
    pub fn set_state(&mut self, hyper: &[f64]) -> f64 {
        self.state.copy_from_slice(hyper);
        self.kernel.set_theta(&hyper[..self.layout.n_kernel()]);
        self.proposal = None;
        self.state_log_posterior = self.evaluate(false);
        self.state_log_posterior
    }

    /// Log posterior at `hyper`, without changing the committed state's meaning (it is
    /// committed, as with [`set_state`](Self::set_state)).
    pub fn log_posterior_at(&mut self, hyper: &[f64]) -> f64 {
        self.set_state(hyper)
    }

    /// Commits `hyper` and returns its log posterior with the gradient written to `grad`
    /// (analytic: ∂/∂θ_k log N(y; m, K) = ½ tr((ααᵀ − K⁻¹) ∂K/∂θ_k), plus the prior's).
    /// Returns −∞ (and a zero gradient) where K cannot be factorized.
    pub fn value_and_gradient(&mut self, hyper: &[f64], grad: &mut [f64]) -> f64 {
        let value = self.set_state(hyper);
        grad.iter_mut().for_each(|g| *g = 0.0);
        if !value.is_finite() {
            return f64::NEG_INFINITY;
        }
        let n = self.kernel.n();
        self.factorization.alpha_into(&mut self.alpha);
        let w = self.gradient_matrix.get_or_insert_with(|| crate::gp::zeroed_matrix(n, n));
        self.factorization.inverse_into(w);
        // W = ααᵀ − K⁻¹ on the lower triangle.
        for b in 0..n {
            let alpha_b = self.alpha[b];
            let column = &mut w.col_as_slice_mut(b)[b..];
            for (slot, &alpha_a) in column.iter_mut().zip(&self.alpha[b..]) {
                *slot = alpha_a * alpha_b - *slot;
            }
        }
        self.kernel.accumulate_gradient(w, grad);
        if matches!(self.layout.noise, super::NoiseModel::Learned) {
            // ∂K/∂ log σ_n² = σ_n² I (the jitter, if any, is held constant).
            let noise = self.layout.noise_variance(hyper);
            let trace: f64 = (0..n).map(|a| w[(a, a)]).sum();
            grad[self.layout.n_kernel()] += 0.5 * noise * trace;
        }
        self.prior.add_gradient(hyper, grad);
        value
    }

    /// Log posterior of the committed state (`staged = false`) or of the kernel's staged
    /// candidate with noise from `self.proposal`.
    fn evaluate(&mut self, staged: bool) -> f64 {
        self.evaluations += 1;
        let n_kernel = self.layout.n_kernel();
        let noise = match self.proposal {
            Some((coord, value)) if staged && coord == n_kernel => value.exp(),
            _ => self.layout.noise_variance(&self.state),
        };
        let log_prior = match self.proposal {
            Some((coord, value)) if staged => {
                // Only one coordinate differs: adjust the committed prior term.
                let (mean, std) = (self.prior.means[coord], self.prior.stds[coord]);
                let old = (self.state[coord] - mean) / std;
                let new = (value - mean) / std;
                let log_prior = self.state_log_prior - 0.5 * (new * new - old * old);
                self.proposal_log_prior = log_prior;
                log_prior
            }
            _ => {
                self.state_log_prior = self.prior.log_density(&self.state);
                self.state_log_prior
            }
        };
        if !log_prior.is_finite() || !noise.is_finite() {
            return f64::NEG_INFINITY;
        }
        // A proposal of the noise coordinate leaves the kernel at its committed θ (whatever
        // an earlier, rejected kernel proposal may have staged).
        let staged_kernel = staged && matches!(self.proposal, Some((coord, _)) if coord < n_kernel);
        let global_only_key = (staged_kernel && self.kernel.staged_locals_vanish())
            .then(|| (self.kernel.global_version(), noise.to_bits()));
        if let (Some(key), Some((version, noise_bits, log_likelihood))) = (global_only_key, self.global_only)
        {
            if key == (version, noise_bits) {
                self.cached_evaluations += 1;
                return log_likelihood + log_prior;
            }
        }
        let kernel = &mut self.kernel;
        let factored = self.factorization.factor(noise, &self.residual, |matrix, diag_add| {
            if staged_kernel {
                kernel.assemble_staged(diag_add, matrix);
            } else {
                kernel.assemble(diag_add, matrix);
            }
        });
        if factored.is_none() {
            return f64::NEG_INFINITY;
        }
        let log_likelihood = self.factorization.log_marginal_likelihood();
        if let Some((version, noise_bits)) = global_only_key {
            self.global_only = Some((version, noise_bits, log_likelihood));
        }
        let value = log_likelihood + log_prior;
        if value.is_finite() {
            value
        } else {
            f64::NEG_INFINITY
        }
    }
}

impl CoordinateTarget for HyperTarget {
    fn dim(&self) -> usize {
        self.state.len()
    }

    fn state(&self) -> &[f64] {
        &self.state
    }

    fn log_density(&self) -> f64 {
        self.state_log_posterior
    }

    fn propose(&mut self, coord: usize, value: f64) -> f64 {
        if coord < self.layout.n_kernel() {
            self.kernel.stage(coord, value);
        }
        self.proposal = Some((coord, value));
        self.proposal_log_posterior = self.evaluate(true);
        self.proposal_log_posterior
    }

    fn accept(&mut self) {
        if let Some((coord, value)) = self.proposal.take() {
            if coord < self.layout.n_kernel() {
                self.kernel.commit_staged();
            }
            self.state[coord] = value;
            self.state_log_prior = self.proposal_log_prior;
            self.state_log_posterior = self.proposal_log_posterior;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hyper::NoiseModel;
    use crate::kernel::SpartanSpec;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};

    fn dataset(n: usize, dim: usize, seed: u64) -> (PointSet, Vec<f64>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let rows: Vec<Vec<f64>> = (0..n).map(|_| (0..dim).map(|_| rng.random::<f64>()).collect()).collect();
        let ys = rows.iter().map(|x| (6.0 * x[0]).sin() + x.iter().sum::<f64>() - 1.0).collect();
        (PointSet::from_rows(dim, rows.iter().map(Vec::as_slice)).expect("rows"), ys)
    }

    fn layouts(dim: usize) -> Vec<HyperLayout> {
        vec![
            HyperLayout { kernel: KernelSpec::Matern52Ard, dim, noise: NoiseModel::Fixed(1e-3) },
            HyperLayout {
                kernel: KernelSpec::Spartan(SpartanSpec::default()),
                dim,
                noise: NoiseModel::Fixed(1e-4),
            },
            HyperLayout {
                kernel: KernelSpec::Spartan(SpartanSpec::default()),
                dim,
                noise: NoiseModel::Learned,
            },
            HyperLayout {
                kernel: KernelSpec::Additive(Box::new(KernelSpec::Spartan(SpartanSpec::default()))),
                dim,
                noise: NoiseModel::Learned,
            },
        ]
    }

    fn interesting_point(layout: &HyperLayout) -> Vec<f64> {
        // Away from the prior mean, with lengthscales of the data's scale.
        let mut hyper = layout.prior().means;
        for (k, value) in hyper.iter_mut().enumerate() {
            *value += match layout.kernel.role(layout.dim, k.min(layout.n_kernel().saturating_sub(1))) {
                _ if k >= layout.n_kernel() => -1.0,
                crate::kernel::CoordinateRole::Centre { .. } => -0.1 + 0.05 * k as f64,
                crate::kernel::CoordinateRole::LogLengthscale { .. } => -2.0 + 0.3 * k as f64,
                crate::kernel::CoordinateRole::AdditiveShare => 0.7,
            };
        }
        hyper
    }

    #[test]
    fn proposals_agree_with_fresh_evaluations_and_rejections_leave_no_trace() {
        let (points, residual) = dataset(12, 2, 1);
        for layout in layouts(2) {
            let start = interesting_point(&layout);
            let mut target = HyperTarget::new(layout.clone(), points.clone(), residual.clone(), &start);
            let mut committed = start.clone();
            for coord in 0..layout.len() {
                for (step, delta) in [0.37, -0.6].into_iter().enumerate() {
                    let value = committed[coord] + delta;
                    let proposed = target.propose(coord, value);
                    let mut candidate = committed.clone();
                    candidate[coord] = value;
                    let fresh =
                        HyperTarget::new(layout.clone(), points.clone(), residual.clone(), &candidate)
                            .log_density();
                    assert_relative_eq!(proposed, fresh, max_relative = 1e-10);
                    if step == 1 {
                        target.accept();
                        committed = candidate;
                    }
                    let fresh_committed =
                        HyperTarget::new(layout.clone(), points.clone(), residual.clone(), &committed)
                            .log_density();
                    assert_relative_eq!(target.log_density(), fresh_committed, max_relative = 1e-10);
                }
            }
        }
    }

    #[test]
    fn far_centre_proposals_reuse_the_global_only_likelihood_exactly() {
        let (points, residual) = dataset(12, 2, 3);
        let layout = layouts(2).swap_remove(1);
        let start = interesting_point(&layout);
        let mut target = HyperTarget::new(layout.clone(), points.clone(), residual.clone(), &start);
        let fresh = |hyper: &[f64]| {
            HyperTarget::new(layout.clone(), points.clone(), residual.clone(), hyper).log_density()
        };
        let mut committed = start.clone();
        for value in [3.5, -2.6, 4.1] {
            // Centre coordinate 0 far outside the cube: every local weight vanishes.
            let proposed = target.propose(0, value);
            let mut candidate = committed.clone();
            candidate[0] = value;
            assert_relative_eq!(proposed, fresh(&candidate), max_relative = 1e-12);
        }
        // A global lengthscale changes: the cached value must not be reused.
        target.propose(4, committed[4] + 0.5);
        target.accept();
        committed[4] += 0.5;
        let proposed = target.propose(1, -3.0);
        let mut candidate = committed.clone();
        candidate[1] = -3.0;
        assert_relative_eq!(proposed, fresh(&candidate), max_relative = 1e-12);
    }

    #[test]
    fn far_centre_proposals_see_changes_of_the_additive_share_and_lengthscales() {
        // K with every local weight 0 is (1 − w)·global + w·additive: a change of w or of an
        // additive lengthscale must invalidate the cached likelihood, and a proposal of w
        // itself must not be read from it.
        let (points, residual) = dataset(12, 2, 5);
        let layout = layouts(2).swap_remove(3);
        let mut target =
            HyperTarget::new(layout.clone(), points.clone(), residual.clone(), &interesting_point(&layout));
        let fresh = |hyper: &[f64]| {
            HyperTarget::new(layout.clone(), points.clone(), residual.clone(), hyper).log_density()
        };
        let mut committed = interesting_point(&layout);
        committed[0] = 3.5;
        target.propose(0, 3.5);
        target.accept();
        let share = layout.n_kernel() - 1;
        for (coord, delta) in [(share, 0.8), (share - 1, -0.4), (share, -1.5)] {
            let proposed = target.propose(1, -3.0);
            let mut candidate = committed.clone();
            candidate[1] = -3.0;
            assert_relative_eq!(proposed, fresh(&candidate), max_relative = 1e-12);
            let proposed = target.propose(coord, committed[coord] + delta);
            let mut candidate = committed.clone();
            candidate[coord] += delta;
            assert_relative_eq!(proposed, fresh(&candidate), max_relative = 1e-12);
            target.accept();
            committed = candidate;
        }
        let proposed = target.propose(1, 4.0);
        let mut candidate = committed.clone();
        candidate[1] = 4.0;
        assert_relative_eq!(proposed, fresh(&candidate), max_relative = 1e-12);
    }

    #[test]
    fn analytic_gradient_matches_central_differences() {
        let (points, residual) = dataset(10, 2, 2);
        for layout in layouts(2) {
            let hyper = interesting_point(&layout);
            let mut target = HyperTarget::new(layout.clone(), points.clone(), residual.clone(), &hyper);
            let mut grad = vec![0.0; layout.len()];
            let value = target.value_and_gradient(&hyper, &mut grad);
            assert!(value.is_finite());
            for coord in 0..layout.len() {
                let h = 1e-5;
                let mut plus = hyper.clone();
                plus[coord] += h;
                let mut minus = hyper.clone();
                minus[coord] -= h;
                let numeric = (target.log_posterior_at(&plus) - target.log_posterior_at(&minus)) / (2.0 * h);
                assert_relative_eq!(grad[coord], numeric, max_relative = 1e-5, epsilon = 1e-6);
            }
        }
    }
}
