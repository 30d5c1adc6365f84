//! One GP at one hyperparameter vector, factorized and ready to predict in batches.

use super::{Factorization, OutputTransform};
use crate::hyper::HyperLayout;
use crate::kernel::{CrossKernel, CrossScratch, NoiseIntegral, PointSet, PredictionKernel, TrainingKernel};
use crate::EngineError;
use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::{Mat, MatRef, Par};

/// Query points are processed in blocks of this many columns, which bounds the workspace
/// (n × 256 values) whatever the batch size.
const BLOCK: usize = 256;

/// The leave-one-out predictive of one observation: what the GP, conditioned on every other
/// observation at the same hyperparameters, says of it. Dataset units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaveOneOut {
    /// y_i − E[y_i | y_−i].
    pub residual: f64,
    /// Var[y_i | y_−i]: the latent variance plus the observation noise (and any jitter).
    pub variance: f64,
}

/// A GP conditioned on one dataset at one hyperparameter vector.
#[derive(Debug, Clone)]
pub struct FactorizedGp {
    cross: CrossKernel,
    /// What predictions are of: f (`cross` itself) or the noise-integrated g.
    prediction: PredictionKernel,
    hyper: Vec<f64>,
    /// Cholesky factor L of K (lower triangle).
    chol: Mat<f64>,
    /// α = K⁻¹(y − m), model units.
    alpha: Vec<f64>,
    transform: OutputTransform,
    noise_variance: f64,
    jitter: f64,
    log_marginal_likelihood: f64,
}

/// Reusable buffers for batched predictions of one [`FactorizedGp`] (or any GP of the same
/// ensemble: they share n).
#[derive(Debug, Clone)]
pub struct PredictWorkspace {
    /// k(X, x_q) for a block of queries, one column per query (n × BLOCK), then L⁻¹ of it.
    cross: Mat<f64>,
    self_covariance: Vec<f64>,
    point: Vec<f64>,
    scratch: CrossScratch,
}

impl PredictWorkspace {
    /// Buffers for GPs with the training set of `gp`.
    pub fn new(gp: &FactorizedGp) -> Self {
        let n = gp.n_observations();
        Self {
            // The triangular solve runs over this block: no uninitialized padding (see
            // `zeroed_matrix`).
            cross: super::zeroed_matrix(n, BLOCK),
            self_covariance: vec![0.0; BLOCK],
            point: vec![0.0; gp.dim()],
            scratch: gp.prediction.scratch(),
        }
    }
}

impl FactorizedGp {
    /// Factorizes K at `hyper` for the training set of `kernel` (whose θ is set to the
    /// kernel part of `hyper`), with residuals `residual` = y − m in model units. With
    /// `integrated_noise` (input-noise standard deviations, unit-cube units) every
    /// prediction is of g(x) = E f(x + ε) in closed form ([`NoiseIntegral`]; the
    /// squared-exponential kernel only) instead of f(x).
    pub fn fit(
        kernel: &mut TrainingKernel,
        layout: &HyperLayout,
        hyper: &[f64],
        residual: &[f64],
        transform: OutputTransform,
        integrated_noise: Option<&[f64]>,
    ) -> Result<Self, EngineError> {
        let n_kernel = layout.n_kernel();
        kernel.set_theta(&hyper[..n_kernel]);
        let noise_variance = layout.noise_variance(hyper);
        if !noise_variance.is_finite() || noise_variance < 0.0 {
            return Err(EngineError::Numerical(format!(
                "observation noise variance {noise_variance} is invalid"
            )));
        }
        let mut factorization = Factorization::new(kernel.n());
        let jitter = factorization
            .factor(noise_variance, residual, |matrix, diag_add| kernel.assemble(diag_add, matrix))
            .ok_or(EngineError::NotPositiveDefinite {
                jitter: super::JITTER_LADDER[super::JITTER_LADDER.len() - 1] * (1.0 + noise_variance),
            })?;
        let log_marginal_likelihood = factorization.log_marginal_likelihood();
        let mut alpha = vec![0.0; kernel.n()];
        factorization.alpha_into(&mut alpha);
        if !log_marginal_likelihood.is_finite() || alpha.iter().any(|a| !a.is_finite()) {
            return Err(EngineError::Numerical("GP factorization produced non-finite values".into()));
        }
        let cross = CrossKernel::new(kernel.spec().clone(), kernel.points().clone(), &hyper[..n_kernel]);
        let prediction = match integrated_noise {
            Some(noise) => PredictionKernel::Integrated(NoiseIntegral::new(&cross, noise)?),
            None => PredictionKernel::Latent(cross.clone()),
        };
        Ok(Self {
            cross,
            prediction,
            hyper: hyper.to_vec(),
            chol: factorization.chol_to_owned(),
            alpha,
            transform,
            noise_variance,
            jitter,
            log_marginal_likelihood,
        })
    }

    /// The training points (the model points of the dataset, in its order).
    pub fn training_points(&self) -> &PointSet {
        self.cross.points()
    }

    /// The kernel k(x, X) at this GP's θ: between f at a new point and the training points
    /// (what bordering K with a new observation needs).
    pub fn cross_kernel(&self) -> &CrossKernel {
        &self.cross
    }

    /// What this GP's predictions are of, f or the integrated g: their covariance with the
    /// training points and with each other.
    pub fn prediction_kernel(&self) -> &PredictionKernel {
        &self.prediction
    }

    /// The Cholesky factor L of K (lower triangle).
    pub fn chol_factor(&self) -> MatRef<'_, f64> {
        self.chol.as_ref()
    }

    /// α = K⁻¹(y − m), model units, dataset order.
    pub fn alpha(&self) -> &[f64] {
        &self.alpha
    }

    /// Number of training points n.
    pub fn n_observations(&self) -> usize {
        self.alpha.len()
    }

    /// Input dimension d.
    pub fn dim(&self) -> usize {
        self.cross.points().dim()
    }

    /// The training points.
    pub fn points(&self) -> &PointSet {
        self.cross.points()
    }

    /// The full hyperparameter vector.
    pub fn hyperparameters(&self) -> &[f64] {
        &self.hyper
    }

    /// σ_n², relative to the signal variance.
    pub fn noise_variance(&self) -> f64 {
        self.noise_variance
    }

    /// Jitter added to K's diagonal to factorize it (0 almost always).
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// log N(y; m, K) in model units.
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.log_marginal_likelihood
    }

    /// The output transform (shared by the ensemble).
    pub fn transform(&self) -> OutputTransform {
        self.transform
    }

    /// Every observation's leave-one-out predictive, in dataset order: how well calibrated
    /// the model is where it has data (a model that interpolates lucky draws shows residuals
    /// far outside their predicted spread). Closed form from one factorization (Rasmussen &
    /// Williams 2006, eq. 5.12): y_i − μ_−i = α_i / [K⁻¹]_ii and σ²_−i = 1 / [K⁻¹]_ii, with
    /// [K⁻¹]_ii = ‖L⁻¹ e_i‖². O(n³) for L⁻¹: a diagnostic, not a per-Suggest call.
    pub fn leave_one_out(&self) -> Vec<LeaveOneOut> {
        let n = self.n_observations();
        let mut inverse = super::zeroed_matrix(n, n);
        for i in 0..n {
            inverse[(i, i)] = 1.0;
        }
        solve_lower_triangular_in_place(self.chol.as_ref(), inverse.as_mut(), Par::Seq);
        (0..n)
            .map(|i| {
                let precision: f64 = inverse.col_as_slice(i).iter().map(|v| v * v).sum();
                LeaveOneOut {
                    residual: self.transform.scale * self.alpha[i] / precision,
                    variance: self.transform.variance_to_data(1.0 / precision),
                }
            })
            .collect()
    }

    /// Latent (or, integrated, g's) mean and variance, in dataset units, at the rows of `xs` (`m × d`): writes
    /// `mean[..m]` and `variance[..m]` (variances clamped at 0). One kernel evaluation per
    /// (query, training point) and one triangular solve per block of 256 queries; no
    /// allocation.
    pub fn predict_into(
        &self,
        xs: MatRef<'_, f64>,
        mean: &mut [f64],
        variance: &mut [f64],
        ws: &mut PredictWorkspace,
    ) {
        self.predict_impl(xs, &self.alpha, mean, Some(variance), ws);
    }

    /// Latent mean only (no triangular solve), in dataset units, at the rows of `xs`.
    pub fn mean_into(&self, xs: MatRef<'_, f64>, mean: &mut [f64], ws: &mut PredictWorkspace) {
        self.predict_impl(xs, &self.alpha, mean, None, ws);
    }

    /// The mean, in dataset units, at the rows of `xs` had observation `left_out` (dataset
    /// order) not been in the data, at the same hyperparameters: k(x, X)ᵀα₋ᵢ with
    /// α₋ᵢ = α − K⁻¹eᵢ·αᵢ/[K⁻¹]ᵢᵢ, which is 0 at i and conditions on the others (the block
    /// inverse of K; Rasmussen & Williams 2006, §5.4.2, there at x = xᵢ). O(n²) for K⁻¹eᵢ.
    /// How far a prediction moves without one observation is how much it rests on it.
    /// `false` (and `mean` untouched) for an index out of range.
    pub fn mean_without_into(
        &self,
        xs: MatRef<'_, f64>,
        left_out: usize,
        mean: &mut [f64],
        ws: &mut PredictWorkspace,
    ) -> bool {
        let n = self.n_observations();
        if left_out >= n {
            return false;
        }
        let mut column = super::zeroed_matrix(n, 1);
        column[(left_out, 0)] = 1.0;
        solve_lower_triangular_in_place(self.chol.as_ref(), column.as_mut(), Par::Seq);
        solve_upper_triangular_in_place(self.chol.transpose(), column.as_mut(), Par::Seq);
        let precision = column[(left_out, 0)];
        let ratio = self.alpha[left_out] / precision;
        let alpha: Vec<f64> = (0..n).map(|j| self.alpha[j] - column[(j, 0)] * ratio).collect();
        self.predict_impl(xs, &alpha, mean, None, ws);
        true
    }

    /// Joint latent posterior of the rows of `xs` (`m × d`, m ≤ 256): means into `mean[..m]`
    /// and the covariance into `covariance[..m·m]` (row-major), both in dataset units. The
    /// variance of a weighted sum Σ w_k f(X_k), such as the integrated outcome over sigma
    /// points, needs the off-diagonal terms that [`Self::predict_into`] drops.
    pub fn predict_joint_into(
        &self,
        xs: MatRef<'_, f64>,
        mean: &mut [f64],
        covariance: &mut [f64],
        ws: &mut PredictWorkspace,
    ) {
        let n = self.n_observations();
        let m = xs.nrows().min(mean.len()).min(BLOCK);
        let dim = self.dim();
        let transform = self.transform;
        let mut rows: Vec<Vec<f64>> = Vec::with_capacity(m);
        for q in 0..m {
            for (i, slot) in ws.point.iter_mut().enumerate().take(dim) {
                *slot = xs[(q, i)];
            }
            rows.push(ws.point.clone());
            let column = ws.cross.col_as_slice_mut(q);
            ws.self_covariance[q] = self.prediction.column_into(&ws.point, column, &mut ws.scratch);
            let dot = crate::kernel::training::dot(column, &self.alpha);
            mean[q] = transform.mean_to_data(transform.prior_mean + dot);
        }
        let block_view = ws.cross.submatrix_mut(0, 0, n, m);
        solve_lower_triangular_in_place(self.chol.as_ref(), block_view, Par::Seq);
        for a in 0..m {
            for b in a..m {
                let prior =
                    if a == b { ws.self_covariance[a] } else { self.prediction.between(&rows[a], &rows[b]) };
                let reduction: f64 =
                    ws.cross.col_as_slice(a).iter().zip(ws.cross.col_as_slice(b)).map(|(u, v)| u * v).sum();
                let mut latent = prior - reduction;
                if a == b {
                    latent = latent.max(0.0);
                }
                let value = transform.variance_to_data(latent);
                covariance[a * m + b] = value;
                covariance[b * m + a] = value;
            }
        }
    }

    fn predict_impl(
        &self,
        xs: MatRef<'_, f64>,
        alpha: &[f64],
        mean: &mut [f64],
        mut variance: Option<&mut [f64]>,
        ws: &mut PredictWorkspace,
    ) {
        let n = self.n_observations();
        let m = xs.nrows().min(mean.len());
        let dim = self.dim();
        let transform = self.transform;
        let mut start = 0;
        while start < m {
            let block = (m - start).min(BLOCK);
            for q in 0..block {
                for (i, slot) in ws.point.iter_mut().enumerate().take(dim) {
                    *slot = xs[(start + q, i)];
                }
                let column = ws.cross.col_as_slice_mut(q);
                ws.self_covariance[q] = self.prediction.column_into(&ws.point, column, &mut ws.scratch);
                // Eight accumulators (vectorized), not one sequential sum: the sum's rounding
                // order differs from the textbook loop's, by an ulp or so.
                let dot = crate::kernel::training::dot(column, alpha);
                mean[start + q] = transform.mean_to_data(transform.prior_mean + dot);
            }
            if let Some(variance) = variance.as_deref_mut() {
                let block_view = ws.cross.submatrix_mut(0, 0, n, block);
                solve_lower_triangular_in_place(self.chol.as_ref(), block_view, Par::Seq);
                for q in 0..block {
                    let v_sq: f64 = ws.cross.col_as_slice(q).iter().map(|v| v * v).sum();
                    let latent = (ws.self_covariance[q] - v_sq).max(0.0);
                    if let Some(slot) = variance.get_mut(start + q) {
                        *slot = transform.variance_to_data(latent);
                    }
                }
            }
            start += block;
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::{AlgorithmSettings, StrategyKind};
    use crate::gp::{GpEnsemble, ModelSettings};
    use crate::space::UnitPoint;
    use crate::strategy::{Dataset, Observation};

    /// Solves A x = b with faer's partial-pivoting LU: a reference that shares nothing with
    /// the Cholesky code under test.
    fn solve(a: Vec<Vec<f64>>, b: Vec<f64>) -> Vec<f64> {
        let n = b.len();
        let lu = faer::Mat::from_fn(n, n, |r, c| a[r][c]).partial_piv_lu();
        let x = faer::linalg::solvers::Solve::solve(&lu, faer::Mat::from_fn(n, 1, |r, _| b[r]));
        (0..n).map(|r| x[(r, 0)]).collect()
    }

    /// The closed form against the definition: condition on the other n − 1 observations by
    /// solving with K without row and column i, at the same hyperparameters.
    #[test]
    fn leave_one_out_and_the_mean_without_one_match_solving_without_each_observation() {
        let dim = 2;
        let observations: Vec<Observation> = (0..12)
            .map(|i| {
                let (u, v) = ((i as f64 * 0.618_034) % 1.0, (i as f64 * 0.414_214 + 0.1) % 1.0);
                Observation {
                    x: UnitPoint(vec![u, v]),
                    y: (6.0 * u).sin() + v * v + 0.3 * (i % 3) as f64,
                    executed: None,
                }
            })
            .collect();
        let data = Dataset { observations };
        let settings =
            ModelSettings::from_algorithm(&AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, dim));
        let layout = settings.layout(dim);
        let mut hyper = layout.prior().means;
        let noise = hyper.len() - 1;
        hyper[noise] = -3.0;
        let ensemble = GpEnsemble::from_samples(&data, dim, &settings, vec![hyper]).expect("fit");
        let gp = &ensemble.members()[0];
        let n = gp.n_observations();
        // K = L Lᵀ and the residuals r = K α, in model units, from the factorization.
        let l = gp.chol_factor();
        let k = |i: usize, j: usize| (0..=i.min(j)).map(|m| l[(i, m)] * l[(j, m)]).sum::<f64>();
        let r: Vec<f64> = (0..n).map(|i| (0..n).map(|j| k(i, j) * gp.alpha()[j]).sum()).collect();
        let scale = gp.transform().scale;
        let loo = gp.leave_one_out();
        assert_eq!(loo.len(), n);
        for i in 0..n {
            let others: Vec<usize> = (0..n).filter(|&j| j != i).collect();
            let k_others: Vec<Vec<f64>> =
                others.iter().map(|&a| others.iter().map(|&b| k(a, b)).collect()).collect();
            let k_i: Vec<f64> = others.iter().map(|&a| k(a, i)).collect();
            let weights = solve(k_others, k_i.clone());
            let mean: f64 = weights.iter().zip(&others).map(|(w, &j)| w * r[j]).sum();
            let variance = k(i, i) - weights.iter().zip(&k_i).map(|(w, c)| w * c).sum::<f64>();
            approx::assert_relative_eq!(
                loo[i].residual,
                scale * (r[i] - mean),
                max_relative = 1e-8,
                epsilon = 1e-10
            );
            approx::assert_relative_eq!(loo[i].variance, scale * scale * variance, max_relative = 1e-8);
            assert!(loo[i].variance > gp.noise_variance() * scale * scale * 0.999, "at least the noise");
        }
        // The mean without observation i at other points, against the same solve.
        let queries = [[0.31, 0.72], [0.9, 0.05], [0.5, 0.5]];
        let xs = faer::Mat::from_fn(3, dim, |r, c| queries[r][c]);
        let mut ws = super::PredictWorkspace::new(gp);
        let mut scratch = gp.cross_kernel().scratch();
        for i in [0, 5, n - 1] {
            let mut mean = [0.0; 3];
            assert!(gp.mean_without_into(xs.as_ref(), i, &mut mean, &mut ws));
            let others: Vec<usize> = (0..n).filter(|&j| j != i).collect();
            let k_others: Vec<Vec<f64>> =
                others.iter().map(|&a| others.iter().map(|&b| k(a, b)).collect()).collect();
            let weights = solve(k_others, others.iter().map(|&j| r[j]).collect());
            for (q, query) in queries.iter().enumerate() {
                let mut column = vec![0.0; n];
                gp.cross_kernel().column_into(query, &mut column, &mut scratch);
                let dot: f64 = others.iter().zip(&weights).map(|(&j, w)| column[j] * w).sum();
                let expected = gp.transform().mean_to_data(gp.transform().prior_mean + dot);
                approx::assert_relative_eq!(mean[q], expected, max_relative = 1e-8, epsilon = 1e-10);
            }
        }
        assert!(!gp.mean_without_into(xs.as_ref(), n, &mut [0.0; 3], &mut ws), "out of range");
    }
}
