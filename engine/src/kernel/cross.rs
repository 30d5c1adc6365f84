//! k(x, X) between new points and a training set at a fixed θ: the prediction-side kernel.

use super::{matern, KernelSpec, PointSet};
use crate::EngineError;
use std::sync::atomic::{AtomicU64, Ordering};

/// How many recent coordinates each one-axis component keeps its kernel values for. The
/// sigma points of one centre move one axis at a time (the scaled unscented transform's
/// 2d + 1 points), so a component that measures one axis, such as an additive term, sees
/// three values of it over them: the centre's, +h and −h. The other 2d − 2 of its columns
/// are the centre's again and need no kernel evaluation.
const AXIS_MEMO_SLOTS: usize = 3;

/// Source of [`CrossKernel`] identities, which tell a [`CrossScratch`] whose kernel values it
/// holds. 0 is never issued: it marks an empty memo.
static NEXT_CROSS_KERNEL_ID: AtomicU64 = AtomicU64::new(1);

/// The kernel between arbitrary query points and one training set at one fixed θ, with
/// everything that depends only on θ and the training set precomputed (inverse squared
/// lengthscales, the training points' Spartan weights).
#[derive(Debug, Clone)]
pub struct CrossKernel {
    spec: KernelSpec,
    points: PointSet,
    theta: Vec<f64>,
    /// 1/ℓ_ji², component-major (C × d); 0 along an axis the component ignores.
    inv_sq_len: Vec<f64>,
    /// The axes each component measures distance along (all, or one for an additive one).
    axes: Vec<std::ops::Range<usize>>,
    /// λ_j(x_b) of the training points, component-major (C × n). Empty for a single kernel.
    train_lambda: Vec<f64>,
    /// For each component that measures one axis, its index among those components (its
    /// place in a scratch's memo); `None` for a component over several axes.
    memo_index: Vec<Option<usize>>,
    /// Identity of this kernel's spec, points and θ (shared by clones, which are equal): a
    /// memo filled by one kernel is never read by another.
    id: u64,
}

/// Reusable buffers for [`CrossKernel::column_into`], sized once per batch.
#[derive(Debug, Clone)]
pub struct CrossScratch {
    /// One scaled squared distance (then kernel value) per training point.
    distances: Vec<f64>,
    /// λ_j(x) of the query point.
    weights: Vec<f64>,
    /// The one-axis components' kernel values at recent coordinates.
    memo: AxisMemo,
}

/// Kernel columns of one-axis components at their last few coordinates, for the one kernel
/// `owner`. A column depends on nothing but the kernel and the one coordinate, so a hit
/// returns exactly the values a recomputation would.
#[derive(Debug, Clone, Default)]
struct AxisMemo {
    /// The [`CrossKernel`] the entries belong to (0: none).
    owner: u64,
    /// Training points per column.
    n: usize,
    /// Per memoized component, the coordinate each slot holds (NaN: empty, never equal).
    keys: Vec<[f64; AXIS_MEMO_SLOTS]>,
    /// Per memoized component, the slot the next miss overwrites (round robin).
    next: Vec<usize>,
    /// Columns, `((component · SLOTS) + slot) · n` onwards.
    columns: Vec<f64>,
}

impl AxisMemo {
    /// Empties the memo and gives it to kernel `owner` with `components` memoized
    /// components over `n` training points.
    fn reset(&mut self, owner: u64, components: usize, n: usize) {
        self.owner = owner;
        self.n = n;
        self.keys.clear();
        self.keys.resize(components, [f64::NAN; AXIS_MEMO_SLOTS]);
        self.next.clear();
        self.next.resize(components, 0);
        self.columns.resize(components * AXIS_MEMO_SLOTS * n, 0.0);
    }

    /// The column of `component` at coordinate `key`, computed by `fill` (which gets a buffer
    /// of n values) on a miss.
    fn column(&mut self, component: usize, key: f64, fill: impl FnOnce(&mut [f64])) -> &[f64] {
        let n = self.n;
        let start = |slot: usize| (component * AXIS_MEMO_SLOTS + slot) * n;
        if let Some(slot) = self.keys[component].iter().position(|&held| held == key) {
            return &self.columns[start(slot)..start(slot) + n];
        }
        let slot = self.next[component];
        self.next[component] = (slot + 1) % AXIS_MEMO_SLOTS;
        self.keys[component][slot] = key;
        let column = &mut self.columns[start(slot)..start(slot) + n];
        fill(column);
        column
    }
}

impl CrossKernel {
    /// Precomputes the θ-dependent parts for `points` under `spec` at `theta`.
    pub fn new(spec: KernelSpec, points: PointSet, theta: &[f64]) -> Self {
        let dim = points.dim();
        let n = points.len();
        let n_components = spec.n_components(dim);
        let mut inv_sq_len = vec![0.0; n_components * dim];
        for component in 0..n_components {
            for i in 0..dim {
                inv_sq_len[component * dim + i] =
                    spec.lengthscale_index(dim, component, i).map_or(0.0, |k| (-2.0 * theta[k]).exp());
            }
        }
        let axes: Vec<std::ops::Range<usize>> =
            (0..n_components).map(|component| spec.component_axes(dim, component)).collect();
        let mut train_lambda = Vec::new();
        if spec.has_weights() {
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
        let mut memoized = 0;
        let memo_index = axes
            .iter()
            .map(|axes| {
                (axes.len() == 1).then(|| {
                    memoized += 1;
                    memoized - 1
                })
            })
            .collect();
        let id = NEXT_CROSS_KERNEL_ID.fetch_add(1, Ordering::Relaxed);
        Self { spec, points, theta: theta.to_vec(), inv_sq_len, axes, train_lambda, memo_index, id }
    }

    /// The same kernel (spec and θ) against another point set: e.g. a fixed set of query
    /// points, to evaluate k(queries, x) for new training points x.
    pub fn with_points(&self, points: PointSet) -> Self {
        Self::new(self.spec.clone(), points, &self.theta)
    }

    /// Buffers sized for this kernel.
    pub fn scratch(&self) -> CrossScratch {
        CrossScratch {
            distances: vec![0.0; self.points.len()],
            weights: vec![0.0; self.spec.n_components(self.points.dim())],
            memo: AxisMemo::default(),
        }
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
        let weighted = !self.train_lambda.is_empty();
        if weighted {
            self.spec.weights(&self.theta, x, &mut scratch.weights);
        }
        if scratch.memo.owner != self.id || scratch.memo.n != n {
            let memoized = self.memo_index.iter().flatten().count();
            scratch.memo.reset(self.id, memoized, n);
        }
        let base = self.spec.base();
        let mut self_covariance = 0.0;
        for (component, axes) in self.axes.iter().enumerate() {
            let inv_sq_len = &self.inv_sq_len[component * dim..(component + 1) * dim];
            let fill = |distances: &mut [f64]| {
                if axes.is_empty() {
                    distances.fill(0.0);
                }
                for i in axes.clone() {
                    add_scaled_sq_diff(
                        distances,
                        self.points.dimension(i),
                        x[i],
                        inv_sq_len[i],
                        i == axes.start,
                    );
                }
                base.batch_in_place(distances);
            };
            let values: &[f64] = match self.memo_index[component] {
                Some(memoized) => scratch.memo.column(memoized, x[axes.start], fill),
                None => {
                    let distances = &mut scratch.distances[..n];
                    fill(distances);
                    distances
                }
            };
            if weighted {
                let weight_x = scratch.weights[component];
                self_covariance += weight_x * weight_x;
                let train = &self.train_lambda[component * n..(component + 1) * n];
                weigh_into(out, values, train, weight_x, component > 0);
            } else {
                out.copy_from_slice(values);
                self_covariance = 1.0;
            }
        }
        self_covariance
    }
}

/// Covariances of the integrated outcome g(x) = E_ε f(x + ε), ε ~ N(0, diag σ²), for a
/// GP f with a squared-exponential ARD kernel of unit amplitude and lengthscales ℓ: a
/// Gaussian convolved with a Gaussian is a Gaussian, so (Girard et al. 2003; Dallaire et al.
/// 2011)
///
/// - Cov(f(x′), g(x)) = c₁·exp(−½ Σ_i Δ_i²/(ℓ_i² + σ_i²)), c₁ = Π_i (1 + σ_i²/ℓ_i²)^(−½);
/// - Cov(g(x), g(x′)) = c₂·exp(−½ Σ_i Δ_i²/(ℓ_i² + 2σ_i²)), c₂ = Π_i (1 + 2σ_i²/ℓ_i²)^(−½).
///
/// Both are squared-exponential kernels with widened lengthscales, scaled: the batched
/// [`CrossKernel`] evaluates them unchanged. Conditioning on observations of f at the
/// training points then gives ĝ and s_g exactly, with no sigma points and no quadrature
/// error.
#[derive(Debug, Clone)]
pub struct NoiseIntegral {
    /// exp(−½ Σ Δ²/(ℓ² + σ²)) against the training points.
    single: CrossKernel,
    /// c₁.
    single_scale: f64,
    /// log √(ℓ² + 2σ²) per dimension.
    double_theta: Vec<f64>,
    /// c₂.
    double_scale: f64,
}

impl NoiseIntegral {
    /// The integral of `kernel` (its training points and θ) over input noise with standard
    /// deviations `input_noise` (unit-cube units, one per dimension, 0 for none). Only a
    /// squared-exponential kernel has one.
    pub fn new(kernel: &CrossKernel, input_noise: &[f64]) -> Result<Self, EngineError> {
        if kernel.spec != KernelSpec::SquaredExponentialArd {
            return Err(EngineError::InvalidSetting(format!(
                "the exact noise integral needs the squared-exponential kernel, not {:?}",
                kernel.spec
            )));
        }
        let dim = kernel.points.dim();
        if input_noise.len() != dim {
            return Err(EngineError::DimensionMismatch { expected: dim, got: input_noise.len() });
        }
        let (mut single_theta, mut double_theta) = (vec![0.0; dim], vec![0.0; dim]);
        let (mut single_scale, mut double_scale) = (1.0, 1.0);
        for i in 0..dim {
            let length_sq = (2.0 * kernel.theta[i]).exp();
            let noise_sq = input_noise[i] * input_noise[i];
            single_theta[i] = 0.5 * (length_sq + noise_sq).ln();
            double_theta[i] = 0.5 * (length_sq + 2.0 * noise_sq).ln();
            single_scale /= (1.0 + noise_sq / length_sq).sqrt();
            double_scale /= (1.0 + 2.0 * noise_sq / length_sq).sqrt();
        }
        Ok(Self {
            single: CrossKernel::new(KernelSpec::SquaredExponentialArd, kernel.points.clone(), &single_theta),
            single_scale,
            double_theta,
            double_scale,
        })
    }

    /// Writes Cov(f(x_b), g(x)) for every training point b into `out[..n]` and returns
    /// Var g(x) = c₂ before conditioning.
    pub fn column_into(&self, x: &[f64], out: &mut [f64], scratch: &mut CrossScratch) -> f64 {
        self.single.column_into(x, out, scratch);
        let n = self.single.points.len();
        out[..n].iter_mut().for_each(|value| *value *= self.single_scale);
        self.double_scale
    }

    /// Cov(g(x), g(x′)) before conditioning.
    pub fn between(&self, x: &[f64], x_prime: &[f64]) -> f64 {
        self.double_scale * KernelSpec::SquaredExponentialArd.eval(&self.double_theta, x, x_prime)
    }

    /// The same integral against another point set (Cov(f(point), g(x)) for its points).
    pub fn with_points(&self, points: PointSet) -> Self {
        Self { single: self.single.with_points(points), ..self.clone() }
    }
}

/// What a GP predicts at a query point: the latent f itself, or the integrated outcome g.
#[derive(Debug, Clone)]
pub enum PredictionKernel {
    /// Cov(f(x_b), f(x)): the training kernel.
    Latent(CrossKernel),
    /// Cov(f(x_b), g(x)) in closed form.
    Integrated(NoiseIntegral),
}

impl PredictionKernel {
    /// Writes the covariance between each training point's f and the prediction at `x` into
    /// `out[..n]`; returns the prediction's prior variance.
    pub fn column_into(&self, x: &[f64], out: &mut [f64], scratch: &mut CrossScratch) -> f64 {
        match self {
            Self::Latent(kernel) => kernel.column_into(x, out, scratch),
            Self::Integrated(integral) => integral.column_into(x, out, scratch),
        }
    }

    /// The prior covariance between the predictions at two query points.
    pub fn between(&self, x: &[f64], x_prime: &[f64]) -> f64 {
        match self {
            Self::Latent(kernel) => kernel.between(x, x_prime),
            Self::Integrated(integral) => integral.between(x, x_prime),
        }
    }

    /// The same prediction against another point set.
    pub fn with_points(&self, points: PointSet) -> Self {
        match self {
            Self::Latent(kernel) => Self::Latent(kernel.with_points(points)),
            Self::Integrated(integral) => Self::Integrated(integral.with_points(points)),
        }
    }

    /// Buffers for [`Self::column_into`].
    pub fn scratch(&self) -> CrossScratch {
        match self {
            Self::Latent(kernel) => kernel.scratch(),
            Self::Integrated(integral) => integral.single.scratch(),
        }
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
            (KernelSpec::SquaredExponentialArd, vec![-1.0, 0.5]),
            (KernelSpec::Spartan(SpartanSpec::default()), vec![0.45, 0.5, -2.0, -1.5, 0.0, 0.3]),
            (
                KernelSpec::Spartan(SpartanSpec {
                    weight_form: WeightForm::NormalizedDensity,
                    local_widths: vec![0.05, 0.2],
                    ..SpartanSpec::default()
                }),
                vec![0.45, 0.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.3],
            ),
            (KernelSpec::Additive(Box::new(KernelSpec::Matern52Ard)), vec![-1.0, 0.5, -2.0, -0.7, 0.8]),
            (
                KernelSpec::Additive(Box::new(KernelSpec::Spartan(SpartanSpec::default()))),
                vec![0.45, 0.5, -2.0, -1.5, 0.0, 0.3, -1.2, -2.5, -1.1],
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
    fn remembered_one_axis_columns_equal_recomputed_ones_across_kernels_sharing_a_scratch() {
        // Sigma-point-like queries (a centre, then ±h along each axis) for two kernels of the
        // same structure and training points but different θ, and the first kernel against
        // other points, interleaved on one scratch: every column must equal the one from a
        // fresh scratch bit for bit, and the definition. A memo read across kernels would
        // return the other kernel's values at the same coordinate.
        let rows = [[0.1, 0.9, 0.3], [0.5, 0.5, 0.5], [0.45, 0.55, 0.7], [0.95, 0.05, 0.2], [0.3, 0.2, 0.8]];
        let points = PointSet::from_rows(3, rows.iter().map(|r| r.as_slice())).expect("3-D rows");
        let other_rows = [[0.7, 0.1, 0.4], [0.2, 0.6, 0.9]];
        let other_points = PointSet::from_rows(3, other_rows.iter().map(|r| r.as_slice())).expect("3-D rows");
        let spec = KernelSpec::Additive(Box::new(KernelSpec::Spartan(SpartanSpec::default())));
        let theta_a = [0.45, 0.5, 0.4, -2.0, -1.5, -1.8, 0.0, 0.3, -0.2, -1.2, -2.5, -1.1, 0.4];
        let theta_b = [0.45, 0.5, 0.4, -1.0, -1.5, -0.8, 0.2, 0.3, -0.2, -0.4, -0.9, -2.1, -0.6];
        let kernels = [
            (CrossKernel::new(spec.clone(), points.clone(), &theta_a), &theta_a, &rows[..]),
            (CrossKernel::new(spec.clone(), points.clone(), &theta_b), &theta_b, &rows[..]),
            (CrossKernel::new(spec.clone(), other_points, &theta_a), &theta_a, &other_rows[..]),
        ];
        let mut shared = kernels[0].0.scratch();
        let mut queries = Vec::new();
        for centre in [[0.4, 0.5, 0.6], [0.41, 0.5, 0.6], [0.9, 0.05, 0.5]] {
            queries.push(centre);
            for axis in 0..3 {
                for step in [0.03, -0.03] {
                    let mut point = centre;
                    point[axis] += step;
                    queries.push(point);
                }
            }
        }
        let (mut remembered, mut fresh) = (vec![0.0; 5], vec![0.0; 5]);
        for x in &queries {
            for (kernel, theta, rows) in &kernels {
                let n = rows.len();
                let self_cov = kernel.column_into(x, &mut remembered, &mut shared);
                let fresh_self_cov = kernel.column_into(x, &mut fresh, &mut kernel.scratch());
                assert_eq!(self_cov.to_bits(), fresh_self_cov.to_bits());
                assert_eq!(remembered[..n], fresh[..n]);
                for (b, row) in rows.iter().enumerate() {
                    assert_relative_eq!(remembered[b], spec.eval(&theta[..], x, row), max_relative = 1e-13);
                }
            }
        }
        // The same kernel over the 7 sigma points of one centre: every axis's term takes
        // its three values there (centre, +h, −h), and each fills one of its three slots.
        let mut own = kernels[0].0.scratch();
        for x in &queries[..7] {
            kernels[0].0.column_into(x, &mut remembered, &mut own);
        }
        assert!(own.memo.keys.iter().all(|keys| keys.iter().all(|key| !key.is_nan())));
    }

    /// ∫ h(ε) N(ε; 0, σ²) dε by the trapezoid rule on ±10σ (spectrally accurate for smooth h
    /// decaying like the Gaussian): an independent reference for the closed forms.
    fn gaussian_average(sigma: f64, mut h: impl FnMut(f64) -> f64) -> f64 {
        let steps = 2000;
        let step = 20.0 * sigma / steps as f64;
        let norm = 1.0 / (sigma * (2.0 * std::f64::consts::PI).sqrt());
        (0..=steps)
            .map(|k| {
                let e = -10.0 * sigma + k as f64 * step;
                let end = if k == 0 || k == steps { 0.5 } else { 1.0 };
                end * step * norm * (-0.5 * (e / sigma).powi(2)).exp() * h(e)
            })
            .sum()
    }

    #[test]
    fn the_noise_integral_of_the_squared_exponential_kernel_matches_quadrature() {
        // Separable: kernel and noise are products over dimensions, so per-dimension 1-D
        // (single) and 2-D (double) quadratures give the reference.
        let rows = [[0.2, 0.7, 0.5], [0.55, 0.35, 0.5], [0.9, 0.1, 0.45]];
        let points = PointSet::from_rows(3, rows.iter().map(|r| r.as_slice())).expect("3-D rows");
        let theta = [0.15_f64.ln(), 0.4_f64.ln(), 0.08_f64.ln()];
        let noise = [0.05, 0.12, 0.0];
        let kernel = CrossKernel::new(KernelSpec::SquaredExponentialArd, points, &theta);
        let integral = NoiseIntegral::new(&kernel, &noise).expect("SE kernel");
        let factor = |i: usize, delta: f64| (-0.5 * (delta / theta[i].exp()).powi(2)).exp();
        let single = |i: usize, delta: f64| {
            if noise[i] == 0.0 {
                factor(i, delta)
            } else {
                gaussian_average(noise[i], |e| factor(i, delta + e))
            }
        };
        let double = |i: usize, delta: f64| {
            if noise[i] == 0.0 {
                factor(i, delta)
            } else {
                gaussian_average(noise[i], |e| gaussian_average(noise[i], |e2| factor(i, delta + e - e2)))
            }
        };
        let x = [0.4, 0.5, 0.47];
        let mut column = vec![0.0; 3];
        let mut scratch = kernel.scratch();
        let prior = integral.column_into(&x, &mut column, &mut scratch);
        assert_relative_eq!(prior, (0..3).map(|i| double(i, 0.0)).product::<f64>(), max_relative = 1e-9);
        for (b, row) in rows.iter().enumerate() {
            let expected: f64 = (0..3).map(|i| single(i, x[i] - row[i])).product();
            assert_relative_eq!(column[b], expected, max_relative = 1e-9);
        }
        let other = [0.3, 0.65, 0.5];
        let expected: f64 = (0..3).map(|i| double(i, x[i] - other[i])).product();
        assert_relative_eq!(integral.between(&x, &other), expected, max_relative = 1e-9);
        // Without noise it is the kernel itself.
        let none = NoiseIntegral::new(&kernel, &[0.0; 3]).expect("SE kernel");
        let mut plain = vec![0.0; 3];
        assert_eq!(none.column_into(&x, &mut column, &mut scratch), 1.0);
        kernel.column_into(&x, &mut plain, &mut scratch);
        for (a, b) in column.iter().zip(&plain) {
            assert_relative_eq!(a, b, max_relative = 1e-14);
        }
        // Only the squared-exponential kernel has a closed form.
        let matern = CrossKernel::new(KernelSpec::Matern52Ard, kernel.points().clone(), &theta);
        assert!(NoiseIntegral::new(&matern, &noise).is_err());
        assert!(NoiseIntegral::new(&kernel, &noise[..2]).is_err());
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
