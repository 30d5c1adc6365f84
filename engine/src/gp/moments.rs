//! Posterior moments of every GP of an ensemble at a fixed set of query points, carried
//! forward when the ensemble is conditioned on more observations with its hyperparameters
//! fixed.
//!
//! For one GP with Cholesky factor L of K and V = L⁻¹ k(X, Q) at the queries Q, the latent
//! moments are μ(q) = m + V_qᵀ w with w = L⁻¹ r = Lᵀ α, and σ²(q) = k(q, q) − ‖V_q‖².
//! Appending an observation x borders L with l = L⁻¹ k(X, x) and d = √(k(x, x) + σ_n² + jitter
//! − ‖l‖²), and V with the row (k(x, Q) − lᵀ V)/d: O(n·|Q|) per new observation instead of
//! O(n²·|Q|) for predicting afresh. A Boltzmann sampler's candidate set (a few thousand
//! sigma points) is thereby re-scored after a report in milliseconds.
//!
//! The same holds for a GP that predicts the integrated outcome g (`kernel::NoiseIntegral`):
//! k(X, Q) and k(x, Q) are then Cov(f, g) and k(q, q) is Var g(q), while the bordering of L
//! still uses f's own kernel.
//!
//! The rows are kept in the order observations arrived here, which need not be the dataset's
//! (a trial that completes late sits earlier in the dataset); the posterior does not depend
//! on the order, and `order` maps each row to its dataset index.

use super::GpEnsemble;
use crate::kernel::{PointSet, PredictionKernel};
use crate::posterior::Posterior;
use std::sync::Arc;

/// Moments of one GP (see the module docs), rows in arrival order.
#[derive(Debug, Clone)]
struct MemberMoments {
    /// Rows of the bordered Cholesky factor (row i has i + 1 entries).
    chol_rows: Vec<Arc<[f64]>>,
    /// Rows of V (each |Q| long).
    v_rows: Vec<Arc<[f64]>>,
    /// k(q, q) per query.
    prior_variance: Arc<[f64]>,
    /// ‖V_q‖² per query.
    reduction: Vec<f64>,
    /// σ_n² + jitter of the factorization this was built from.
    diagonal_add: f64,
    /// The GP's hyperparameter vector: carrying forward needs exactly the same.
    hyper: Arc<[f64]>,
    /// The covariance between f at any point and the prediction at each query (the
    /// queries as its point set), at this GP's θ.
    query_kernel: Arc<PredictionKernel>,
}

/// Moments of an ensemble at fixed queries (see the module docs).
#[derive(Debug, Clone)]
pub struct QueryMoments {
    dim: usize,
    n_queries: usize,
    /// The training points in arrival order (`n × d`, row-major).
    points: Vec<f64>,
    /// Dataset index of each row.
    order: Vec<usize>,
    members: Vec<MemberMoments>,
}

/// Per-GP means and variances at the queries, in dataset units.
#[derive(Debug, Clone)]
pub struct MomentSet {
    /// `means[s][q]`: GP s at query q.
    pub means: Vec<Vec<f64>>,
    /// `variances[s][q]`, clamped at 0.
    pub variances: Vec<Vec<f64>>,
}

fn training_rows(ensemble: &GpEnsemble) -> Vec<f64> {
    let points = ensemble.members()[0].training_points();
    let mut rows = vec![0.0; points.len() * points.dim()];
    for (a, row) in rows.chunks_exact_mut(points.dim().max(1)).enumerate().take(points.len()) {
        points.point_into(a, row);
    }
    rows
}

impl QueryMoments {
    /// The moments of `ensemble` at the rows of `queries` (`|Q| × d`, row-major), computed
    /// afresh: O(n²·|Q|) per GP. `None` for an empty ensemble or mismatched dimensions.
    pub fn build(ensemble: &GpEnsemble, queries: &[f64]) -> Option<Self> {
        let dim = ensemble.dim();
        let first = ensemble.members().first()?;
        if dim == 0 || !queries.len().is_multiple_of(dim) {
            return None;
        }
        let n_queries = queries.len() / dim;
        let n = first.n_observations();
        let query_points = PointSet::from_rows(dim, queries.chunks_exact(dim)).ok()?;
        let mut members = Vec::with_capacity(ensemble.members().len());
        for gp in ensemble.members() {
            // k(X, Q) one query column at a time, then V = L⁻¹ k(X, Q) in one blocked solve.
            let mut cross = super::zeroed_matrix(n, n_queries);
            let mut prior_variance = vec![0.0; n_queries];
            let prediction = gp.prediction_kernel();
            let mut scratch = prediction.scratch();
            for (q, point) in queries.chunks_exact(dim).enumerate() {
                prior_variance[q] = prediction.column_into(point, cross.col_as_slice_mut(q), &mut scratch);
            }
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                gp.chol_factor(),
                cross.as_mut(),
                faer::Par::Seq,
            );
            let v_rows: Vec<Arc<[f64]>> =
                (0..n).map(|i| (0..n_queries).map(|q| cross[(i, q)]).collect::<Vec<f64>>().into()).collect();
            let mut reduction = vec![0.0; n_queries];
            for row in &v_rows {
                reduction.iter_mut().zip(row.iter()).for_each(|(total, v)| *total += v * v);
            }
            let chol = gp.chol_factor();
            let chol_rows =
                (0..n).map(|i| (0..=i).map(|j| chol[(i, j)]).collect::<Vec<f64>>().into()).collect();
            members.push(MemberMoments {
                chol_rows,
                v_rows,
                prior_variance: prior_variance.into(),
                reduction,
                diagonal_add: gp.noise_variance() + gp.jitter(),
                hyper: gp.hyperparameters().into(),
                query_kernel: Arc::new(prediction.with_points(query_points.clone())),
            });
        }
        Some(Self { dim, n_queries, points: training_rows(ensemble), order: (0..n).collect(), members })
    }

    /// Number of query points.
    pub fn n_queries(&self) -> usize {
        self.n_queries
    }

    /// These moments carried forward to `ensemble`: the ensemble these were built from (or
    /// carried to), conditioned on more observations with the same hyperparameters. `None`
    /// when that does not hold (other hyperparameters or jitter, an observation gone or
    /// moved), or a bordered pivot is not positive: the caller then builds afresh.
    pub fn extended(&self, ensemble: &GpEnsemble) -> Option<Self> {
        let dim = self.dim;
        if ensemble.dim() != dim || ensemble.members().len() != self.members.len() {
            return None;
        }
        let new_points = training_rows(ensemble);
        let n_new = new_points.len() / dim;
        // Match the rows to the new dataset: every old observation must still be there, in
        // the same relative order (observations only ever join); the rest are new.
        let mut old_by_dataset: Vec<(usize, usize)> =
            self.order.iter().copied().enumerate().map(|(r, d)| (d, r)).collect();
        old_by_dataset.sort_unstable();
        let mut order = vec![usize::MAX; self.order.len()];
        let mut appended = Vec::new();
        let mut next_old = 0;
        for k in 0..n_new {
            let point = &new_points[k * dim..(k + 1) * dim];
            match old_by_dataset.get(next_old) {
                Some(&(_, row)) if self.points[row * dim..(row + 1) * dim] == *point => {
                    order[row] = k;
                    next_old += 1;
                }
                _ => appended.push(k),
            }
        }
        if next_old != old_by_dataset.len() {
            return None;
        }
        let mut members = Vec::with_capacity(self.members.len());
        for (old, gp) in self.members.iter().zip(ensemble.members()) {
            let same_hyper = gp.hyperparameters().len() == old.hyper.len()
                && gp.hyperparameters().iter().zip(old.hyper.iter()).all(|(a, b)| a.to_bits() == b.to_bits());
            if !same_hyper || (gp.noise_variance() + gp.jitter()).to_bits() != old.diagonal_add.to_bits() {
                return None;
            }
            let mut member = old.clone();
            let mut kernel_column = vec![0.0; n_new];
            let mut scratch = gp.cross_kernel().scratch();
            let mut query_column = vec![0.0; self.n_queries];
            let mut query_scratch = member.query_kernel.scratch();
            let mut row_order = order.clone();
            for &k in &appended {
                let point = &new_points[k * dim..(k + 1) * dim];
                let self_covariance = gp.cross_kernel().column_into(point, &mut kernel_column, &mut scratch);
                // l = L⁻¹ k(X, x) by forward substitution over the bordered rows.
                let rows = member.chol_rows.len();
                let mut l = vec![0.0; rows];
                for i in 0..rows {
                    let row = &member.chol_rows[i];
                    let partial: f64 = row[..i].iter().zip(&l[..i]).map(|(a, b)| a * b).sum();
                    l[i] = (kernel_column[row_order[i]] - partial) / row[i];
                }
                let pivot_sq = self_covariance + member.diagonal_add - l.iter().map(|v| v * v).sum::<f64>();
                if pivot_sq.is_nan() || pivot_sq <= 0.0 {
                    return None;
                }
                let pivot = pivot_sq.sqrt();
                member.query_kernel.column_into(point, &mut query_column, &mut query_scratch);
                let mut v_row = query_column.clone();
                for (coefficient, row) in l.iter().zip(&member.v_rows) {
                    v_row.iter_mut().zip(row.iter()).for_each(|(value, v)| *value -= coefficient * v);
                }
                v_row.iter_mut().for_each(|value| *value /= pivot);
                member.reduction.iter_mut().zip(&v_row).for_each(|(total, v)| *total += v * v);
                l.push(pivot);
                member.chol_rows.push(l.into());
                member.v_rows.push(v_row.into());
                row_order.push(k);
            }
            members.push(member);
        }
        let mut points = self.points.clone();
        for &k in &appended {
            points.extend_from_slice(&new_points[k * dim..(k + 1) * dim]);
        }
        order.extend_from_slice(&appended);
        Some(Self { dim, n_queries: self.n_queries, points, order, members })
    }

    /// Means and variances of every GP of `ensemble` (the one these moments were built or
    /// carried to) at the queries: O(n·|Q|) per GP.
    pub fn moments(&self, ensemble: &GpEnsemble) -> MomentSet {
        let mut means = Vec::with_capacity(self.members.len());
        let mut variances = Vec::with_capacity(self.members.len());
        for (member, gp) in self.members.iter().zip(ensemble.members()) {
            let transform = gp.transform();
            let alpha = gp.alpha();
            // w = Lᵀ α in arrival order.
            let rows = member.chol_rows.len();
            let mut w = vec![0.0; rows];
            for (i, row) in member.chol_rows.iter().enumerate() {
                for (j, &value) in row.iter().enumerate() {
                    w[j] += value * alpha[self.order[i]];
                }
            }
            let mut mean = vec![0.0; self.n_queries];
            for (weight, row) in w.iter().zip(&member.v_rows) {
                mean.iter_mut().zip(row.iter()).for_each(|(total, v)| *total += weight * v);
            }
            mean.iter_mut().for_each(|value| *value = transform.mean_to_data(transform.prior_mean + *value));
            let variance = member
                .prior_variance
                .iter()
                .zip(&member.reduction)
                .map(|(prior, reduction)| transform.variance_to_data((prior - reduction).max(0.0)))
                .collect();
            means.push(mean);
            variances.push(variance);
        }
        MomentSet { means, variances }
    }

    /// Approximate heap bytes held.
    pub fn memory_bytes(&self) -> usize {
        let per_member = |m: &MemberMoments| {
            (m.v_rows.len() * self.n_queries + m.chol_rows.len() * m.chol_rows.len() / 2 + 2 * self.n_queries)
                * std::mem::size_of::<f64>()
        };
        self.members.iter().map(per_member).sum::<usize>() + self.points.len() * std::mem::size_of::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{
        AlgorithmSettings, HyperparameterMethod, KernelKind, StrategyKind, UnscentedVariant,
    };
    use crate::gp::{fit_ensemble, ModelSettings};
    use crate::rng::EngineRng;
    use crate::space::UnitPoint;
    use crate::strategy::{Dataset, Observation};
    use faer::MatRef;
    use rand::{Rng, SeedableRng};

    fn observation(rng: &mut EngineRng, dim: usize) -> Observation {
        let x: Vec<f64> = (0..dim).map(|_| rng.random::<f64>()).collect();
        let y = x.iter().map(|v| (5.0 * v).sin()).sum::<f64>() + 2.0 * (x[0] - 0.3).powi(2);
        Observation { x: UnitPoint(x), y, executed: None }
    }

    /// Fresh predictions of `ensemble` at `queries`, per GP.
    fn fresh(ensemble: &GpEnsemble, queries: &[f64], dim: usize) -> MomentSet {
        let m = queries.len() / dim;
        let xs = MatRef::from_row_major_slice(queries, m, dim);
        let (mut means, mut variances) = (Vec::new(), Vec::new());
        for sample in 0..ensemble.n_samples() {
            let (mut mean, mut variance) = (vec![0.0; m], vec![0.0; m]);
            ensemble.predict_sample(sample, xs, &mut mean, &mut variance);
            means.push(mean);
            variances.push(variance);
        }
        MomentSet { means, variances }
    }

    fn assert_close(carried: &MomentSet, fresh: &MomentSet) {
        for (a, b) in carried.means.iter().flatten().zip(fresh.means.iter().flatten()) {
            assert!((a - b).abs() <= 1e-8 * (1.0 + b.abs()), "mean {a} vs fresh {b}");
        }
        for (a, b) in carried.variances.iter().flatten().zip(fresh.variances.iter().flatten()) {
            assert!((a - b).abs() <= 1e-8 * (1.0 + b.abs()), "variance {a} vs fresh {b}");
        }
    }

    #[test]
    fn moments_carried_through_appended_and_inserted_observations_match_fresh_predictions() {
        let dim = 3;
        let variants = [
            (HyperparameterMethod::Map, false),
            (HyperparameterMethod::Mcmc, false),
            (HyperparameterMethod::Mcmc, true),
        ];
        for (method, exact) in variants {
            let mut algorithm = AlgorithmSettings::paper_defaults(StrategyKind::UboBoltz, dim);
            algorithm.hyperparameters = method;
            algorithm.learn_observation_noise = true;
            if exact {
                // Moments of the integrated g: Cov(f, g) columns, f's own bordering.
                algorithm.kernel = KernelKind::SquaredExponentialArd;
                algorithm.unscented_variant = UnscentedVariant::Exact;
                algorithm.input_noise = vec![0.04, 0.0, 0.07];
            }
            let mut model = ModelSettings::from_algorithm(&algorithm);
            model.burn_in_sweeps = 5;
            model.n_samples = 3;
            let mut rng = EngineRng::seed_from_u64(11);
            let base: Vec<Observation> = (0..25).map(|_| observation(&mut rng, dim)).collect();
            let data = Dataset { observations: base.clone() };
            let fitted = fit_ensemble(&data, dim, &model, None, &mut rng).expect("fit");
            let queries: Vec<f64> = (0..40 * dim).map(|_| rng.random::<f64>() * 1.1 - 0.05).collect();
            let moments = QueryMoments::build(&fitted, &queries).expect("build");
            assert_close(&moments.moments(&fitted), &fresh(&fitted, &queries, dim));

            // Two reports at the end, then one that completed late (earlier in the dataset).
            let mut grown = base.clone();
            grown.push(observation(&mut rng, dim));
            grown.push(observation(&mut rng, dim));
            let step1 = Dataset { observations: grown.clone() };
            let conditioned1 = fitted.condition_on(&step1).expect("condition");
            let carried1 = moments.extended(&conditioned1).expect("carried");
            assert_close(&carried1.moments(&conditioned1), &fresh(&conditioned1, &queries, dim));

            grown.insert(10, observation(&mut rng, dim));
            let step2 = Dataset { observations: grown };
            let conditioned2 = fitted.condition_on(&step2).expect("condition");
            let carried2 = carried1.extended(&conditioned2).expect("carried");
            assert_close(&carried2.moments(&conditioned2), &fresh(&conditioned2, &queries, dim));

            // An observation that vanished, or other hyperparameters: no carrying.
            let shrunk = Dataset { observations: base[1..].to_vec() };
            assert!(moments.extended(&fitted.condition_on(&shrunk).expect("condition")).is_none());
            let refitted =
                fit_ensemble(&step1, dim, &model, None, &mut EngineRng::seed_from_u64(99)).expect("fit");
            assert_ne!(refitted.hyperparameter_samples(), fitted.hyperparameter_samples());
            assert!(moments.extended(&refitted).is_none(), "moments carried to other hyperparameters");
        }
    }
}
