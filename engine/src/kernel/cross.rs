//! k(x, X) between new points and a training set at a fixed θ: the prediction-side kernel.

use super::{matern, KernelSpec, PointSet};

/// The kernel between arbitrary query points and one training set at one fixed θ, with
/// everything that depends only on θ and the training set precomputed (inverse squared
/// lengthscales, the training points' Spartan weights).
#[derive(Debug, Clone)]
pub struct CrossKernel {
    spec: KernelSpec,
    points: PointSet,
    theta: Vec<f64>,
    /// 1/ℓ_ji², component-major (C × d).
    inv_sq_len: Vec<f64>,
    /// λ_j(x_b) of the training points, component-major (C × n). Empty for Matérn.
    train_lambda: Vec<f64>,
}

/// Reusable buffers for [`CrossKernel::column_into`], sized once per batch.
#[derive(Debug, Clone)]
pub struct CrossScratch {
    /// One scaled squared distance (then kernel value) per training point.
    distances: Vec<f64>,
    /// λ_j(x) of the query point.
    weights: Vec<f64>,
}

impl CrossKernel {
    /// Precomputes the θ-dependent parts for `points` under `spec` at `theta`.
    pub fn new(spec: KernelSpec, points: PointSet, theta: &[f64]) -> Self {
        let dim = points.dim();
        let n = points.len();
        let n_components = spec.n_components();
        let mut inv_sq_len = vec![0.0; n_components * dim];
        for component in 0..n_components {
            let offset = spec.lengthscale_offset(dim, component);
            for i in 0..dim {
                inv_sq_len[component * dim + i] = (-2.0 * theta[offset + i]).exp();
            }
        }
        let mut train_lambda = Vec::new();
        if matches!(spec, KernelSpec::Spartan(_)) {
            train_lambda = vec![0.0; n_components * n];
            let mut point = vec![0.0; dim];
            let mut weights = vec![0.0; n_components];
            for b in 0..n {
                points.point_into(b, &mut point);
                spec.weights(theta, &point, &mut weights);
                for (component, &weight) in weights.iter().enumerate() {
                    train_lambda[component * n + b] = weight;
                }
            }
        }
        Self { spec, points, theta: theta.to_vec(), inv_sq_len, train_lambda }
    }

    /// The same kernel (spec and θ) against another point set: e.g. a fixed set of query
    /// points, to evaluate k(queries, x) for new training points x.
    pub fn with_points(&self, points: PointSet) -> Self {
        Self::new(self.spec.clone(), points, &self.theta)
    }

    /// Buffers sized for this kernel.
    pub fn scratch(&self) -> CrossScratch {
        CrossScratch { distances: vec![0.0; self.points.len()], weights: vec![0.0; self.spec.n_components()] }
    }

    /// The training points.
    pub fn points(&self) -> &PointSet {
        &self.points
    }

    /// k(x, x′) between two query points at this θ: the off-diagonal of a joint posterior
    /// covariance (a few per point, so the definition's speed is enough).
    pub fn between(&self, x: &[f64], x_prime: &[f64]) -> f64 {
        self.spec.eval(&self.theta, x, x_prime)
    }

    /// Writes k(x, x_b) for every training point b into `out[..n]` and returns k(x, x)
    /// (1 up to rounding: Σ_j λ_j(x)² for Spartan). `x` has d coordinates and may lie outside
    /// the cube. Does not allocate.
    pub fn column_into(&self, x: &[f64], out: &mut [f64], scratch: &mut CrossScratch) -> f64 {
        let dim = self.points.dim();
        let n = self.points.len();
        let out = &mut out[..n];
        let spartan = !self.train_lambda.is_empty();
        if spartan {
            self.spec.weights(&self.theta, x, &mut scratch.weights);
        }
        let mut self_covariance = 0.0;
        for component in 0..self.spec.n_components() {
            let distances = &mut scratch.distances[..n];
            if dim == 0 {
                distances.fill(0.0);
            }
            for (i, &x_i) in x.iter().enumerate().take(dim) {
                let inv = self.inv_sq_len[component * dim + i];
                add_scaled_sq_diff(distances, self.points.dimension(i), x_i, inv, i == 0);
            }
            matern::matern52_batch_in_place(distances);
            if spartan {
                let weight_x = scratch.weights[component];
                self_covariance += weight_x * weight_x;
                let train = &self.train_lambda[component * n..(component + 1) * n];
                weigh_into(out, distances, train, weight_x, component > 0);
            } else {
                out.copy_from_slice(distances);
                self_covariance = 1.0;
            }
        }
        self_covariance
    }
}

matern::multiversion! {
    /// `distances[b] += inv·(x_i − coords[b])²` for every b (`=` for the `first` dimension,
    /// which is the same as adding to 0 and saves clearing the buffer): one dimension's
    /// share of the scaled squared distances. Every version performs the same operations in
    /// the same order, so all give identical results.
    fn add_scaled_sq_diff / add_scaled_sq_diff_portable(distances: &mut [f64], coords: &[f64], x_i: f64, inv: f64, first: bool) {
        if first {
            for (value, &coord) in distances.iter_mut().zip(coords) {
                let diff = x_i - coord;
                *value = inv * diff * diff;
            }
        } else {
            for (value, &coord) in distances.iter_mut().zip(coords) {
                let diff = x_i - coord;
                *value += inv * diff * diff;
            }
        }
    }
}

matern::multiversion! {
    /// `out[b] (+)= weight_x·train[b]·k[b]`: one Spartan component's weighted contribution,
    /// written (`accumulate = false`) or added.
    fn weigh_into / weigh_into_portable(out: &mut [f64], k: &[f64], train: &[f64], weight_x: f64, accumulate: bool) {
        if accumulate {
            for ((slot, &k), &weight_b) in out.iter_mut().zip(k).zip(train) {
                *slot += weight_x * weight_b * k;
            }
        } else {
            for ((slot, &k), &weight_b) in out.iter_mut().zip(k).zip(train) {
                *slot = weight_x * weight_b * k;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{SpartanSpec, WeightForm};
    use approx::assert_relative_eq;

    #[test]
    fn columns_match_the_pointwise_definition_inside_and_outside_the_cube() {
        let rows = [[0.1, 0.9], [0.5, 0.5], [0.45, 0.55], [0.95, 0.05]];
        let points = PointSet::from_rows(2, rows.iter().map(|r| r.as_slice())).expect("2-D rows");
        let specs = [
            (KernelSpec::Matern52Ard, vec![-1.0, 0.5]),
            (KernelSpec::Spartan(SpartanSpec::default()), vec![0.45, 0.5, -2.0, -1.5, 0.0, 0.3]),
            (
                KernelSpec::Spartan(SpartanSpec {
                    weight_form: WeightForm::NormalizedDensity,
                    local_widths: vec![0.05, 0.2],
                    ..SpartanSpec::default()
                }),
                vec![0.45, 0.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.3],
            ),
        ];
        for (spec, theta) in specs {
            let cross = CrossKernel::new(spec.clone(), points.clone(), &theta);
            let mut scratch = cross.scratch();
            let mut column = vec![0.0; 4];
            for x in [[0.5, 0.52], [0.0, 1.0], [-0.1, 1.2], [0.95, 0.05]] {
                let self_cov = cross.column_into(&x, &mut column, &mut scratch);
                assert_relative_eq!(self_cov, 1.0, epsilon = 1e-14);
                for (b, row) in rows.iter().enumerate() {
                    assert_relative_eq!(
                        column[b],
                        spec.eval(&theta, &x, row),
                        max_relative = 1e-13,
                        epsilon = 1e-15
                    );
                }
            }
        }
    }

    #[test]
    fn every_simd_version_of_the_column_loops_matches_the_baseline_version_bit_for_bit() {
        let coords: Vec<f64> = (0..37).map(|i| ((i * 53) % 37) as f64 / 37.0).collect();
        let k: Vec<f64> = (0..37).map(|i| 1.0 / (1.0 + i as f64)).collect();
        let start: Vec<f64> = (0..37).map(|i| 0.1 * i as f64).collect();
        for first in [false, true] {
            let (mut fast, mut portable) = (start.clone(), start.clone());
            add_scaled_sq_diff(&mut fast, &coords, 0.37, 12.5, first);
            add_scaled_sq_diff_portable(&mut portable, &coords, 0.37, 12.5, first);
            assert_eq!(fast, portable);
            // Writing the first dimension is adding it to zeros.
            let mut from_zero = vec![0.0; coords.len()];
            add_scaled_sq_diff_portable(&mut from_zero, &coords, 0.37, 12.5, false);
            let mut written = start.clone();
            add_scaled_sq_diff(&mut written, &coords, 0.37, 12.5, true);
            assert_eq!(from_zero, written);
        }
        for accumulate in [false, true] {
            let (mut fast, mut portable) = (start.clone(), start.clone());
            weigh_into(&mut fast, &k, &coords, 0.3, accumulate);
            weigh_into_portable(&mut portable, &k, &coords, 0.3, accumulate);
            assert_eq!(fast, portable);
        }
    }
}
