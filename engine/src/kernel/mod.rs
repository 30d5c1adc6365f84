//! Covariance functions on the unit cube: Matérn-5/2 ARD, squared-exponential ARD and the
//! Spartan kernel of the paper (docs/design.md §4.2).
//!
//! - [`KernelSpec`] is the fixed structure of a kernel (which kind, Spartan windows) and
//!   knows the layout and prior of its hyperparameter vector θ.
//! - [`PointSet`] holds training points dimension-major, the layout every batched loop here
//!   wants.
//! - [`TrainingKernel`] is the kernel matrix k(X, X) of one training set under a changing θ:
//!   it caches the pairwise squared differences per dimension and each base kernel's matrix,
//!   so that changing one coordinate of θ (what the slice sampler does ~10⁴ times per fit)
//!   recomputes only the base kernel or the weights that coordinate touches.
//! - [`CrossKernel`] evaluates k(x, X) for new points x against a training set at a fixed θ,
//!   for predictions.
//!
//! Every kernel has unit amplitude (k(x, x) = 1): the signal variance lives in the GP.
//!
//! Numerical note: Matérn values below [`matern::NEGLIGIBLE_CORRELATION`] (1e−100), Spartan
//! weights below [`spartan::NEGLIGIBLE_WEIGHT`] (1e−50) and assembled off-diagonal entries
//! below [`training::NEGLIGIBLE_ENTRY`] (1e−100) are stored as 0. They are invisible to any
//! factorization of a matrix with unit diagonal (the log-likelihood changes by < 1e−90),
//! but left in they produce subnormal numbers in the Cholesky elimination, which made a
//! slice-sampling fit 1.5× slower (measured).

pub mod matern;
pub mod spartan;
pub mod squared_exponential;

mod cross;
pub mod training;

pub use cross::{CrossKernel, CrossScratch, NoiseIntegral, PredictionKernel};
pub use spartan::{SpartanSpec, WeightForm};
pub use training::TrainingKernel;

use crate::config::KernelKind;
use crate::EngineError;
use faer::MatRef;
use std::sync::Arc;

/// Prior mean of each coordinate of the Spartan local centre θ_p (docs/design.md §4.2).
pub const CENTRE_PRIOR_MEAN: f64 = 0.5;
/// Prior standard deviation of each coordinate of θ_p.
pub const CENTRE_PRIOR_STD: f64 = 0.2;
/// Prior mean of every log-lengthscale: log ℓ ~ N(1, 5²), so ℓ starts at e.
pub const LOG_LENGTHSCALE_PRIOR_MEAN: f64 = 1.0;
/// Prior standard deviation of every log-lengthscale.
pub const LOG_LENGTHSCALE_PRIOR_STD: f64 = 5.0;
/// Prior mean of the logit of the additive share w of [`KernelSpec::Additive`]: w = ½, no
/// preference between the inner kernel and the additive one.
pub const ADDITIVE_SHARE_PRIOR_MEAN: f64 = 0.0;
/// Prior standard deviation of the logit of w: w within 0.05–0.95 at two standard deviations,
/// so the data, not the prior, decide how additive the function is.
pub const ADDITIVE_SHARE_PRIOR_STD: f64 = 1.5;

/// The structure of a covariance function; its hyperparameters θ are passed separately.
///
/// θ layout (docs/design.md §4.2), for input dimension d:
/// - Matérn-5/2 ARD and squared-exponential ARD: `[log ℓ (d)]`.
/// - Spartan with M local kernels: `[θ_p (d, raw), log ℓ_local_1 (d), …, log ℓ_local_M (d),
///   log ℓ_global (d)]`, i.e. (M + 2)·d values; 3d for the default M = 1.
/// - Additive over an inner kernel: `[inner θ, log ℓ_additive (d), logit w]`.
#[derive(Debug, Clone, PartialEq)]
pub enum KernelSpec {
    /// One Matérn-5/2 ARD kernel.
    Matern52Ard,
    /// One squared-exponential ARD kernel, e^(−r²/2): smoother than Matérn-5/2, and the one
    /// kernel whose integral over Gaussian input noise has a closed form.
    SquaredExponentialArd,
    /// Σ_j λ_j(x)λ_j(x′)k_j(x, x′) over M local and one global Matérn-5/2 ARD kernel.
    Spartan(SpartanSpec),
    /// (1 − w)·k_inner(x, x′) + w·(1/d)·Σ_i k(|x_i − x′_i|/ℓ_i), with w learned: the inner
    /// kernel mixed with a first-order additive kernel of the same base function (Duvenaud
    /// et al. 2011). Where f is (nearly) a sum of one-dimensional terms, every observation
    /// informs each term along its own axis, so the model can predict a ridge along an axis
    /// at combinations it has not tried; where it is not, the likelihood sends w to 0. The
    /// additive components follow the inner ones (component C_in + i acts on axis i only),
    /// and each is weighted √(w/d) at every point, the inner weights by √(1 − w).
    Additive(Box<KernelSpec>),
}

/// The correlation of one base kernel as a function of the squared scaled distance r².
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaseFunction {
    /// (1 + √5 r + 5r²/3)·e^(−√5 r) (every Spartan component, and Matérn-5/2 ARD).
    Matern52,
    /// e^(−r²/2).
    SquaredExponential,
}

impl BaseFunction {
    /// k at squared scaled distance `r_sq`.
    #[inline]
    pub fn from_sq(self, r_sq: f64) -> f64 {
        match self {
            Self::Matern52 => matern::matern52_from_sq(r_sq),
            Self::SquaredExponential => squared_exponential::squared_exponential_from_sq(r_sq),
        }
    }

    /// ∂k/∂(r²) from the value `k` already computed at `r_sq`.
    #[inline(always)]
    pub fn dk_dsq_from_value(self, r_sq: f64, k: f64) -> f64 {
        match self {
            Self::Matern52 => matern::matern52_dk_dsq_from_value(r_sq, k),
            Self::SquaredExponential => squared_exponential::squared_exponential_dk_dsq_from_value(k),
        }
    }

    /// `out[p] = k(r_sq[p])`, vectorized, negligible values flushed to 0.
    pub fn batch(self, r_sq: &[f64], out: &mut [f64]) {
        match self {
            Self::Matern52 => matern::matern52_batch(r_sq, out),
            Self::SquaredExponential => squared_exponential::squared_exponential_batch(r_sq, out),
        }
    }

    /// `values[p] ← k(values[p])` in place.
    pub fn batch_in_place(self, values: &mut [f64]) {
        match self {
            Self::Matern52 => matern::matern52_batch_in_place(values),
            Self::SquaredExponential => squared_exponential::squared_exponential_batch_in_place(values),
        }
    }

    /// `k_out[p] = k(scaled[p] + delta·sq_diff[p])`: one lengthscale changed.
    pub fn update_batch(self, scaled: &[f64], sq_diff: &[f64], delta: f64, k_out: &mut [f64]) {
        match self {
            Self::Matern52 => matern::matern52_update_batch(scaled, sq_diff, delta, k_out),
            Self::SquaredExponential => {
                squared_exponential::squared_exponential_update_batch(scaled, sq_diff, delta, k_out)
            }
        }
    }
}

/// What one coordinate of θ controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoordinateRole {
    /// Coordinate `dim` of the shared Spartan local centre θ_p.
    Centre {
        /// Input dimension.
        dim: usize,
    },
    /// The log-lengthscale of base kernel `component` along input dimension `dim`.
    LogLengthscale {
        /// Base kernel index (Spartan: locals first, the global last; Matérn: 0; additive
        /// components after the inner kernel's).
        component: usize,
        /// Input dimension.
        dim: usize,
    },
    /// The logit of the additive share w of [`KernelSpec::Additive`].
    AdditiveShare,
}

impl KernelSpec {
    /// The kernel a study's setting names, with the paper's fixed constants.
    pub fn from_kind(kind: KernelKind) -> Self {
        match kind {
            KernelKind::Spartan => Self::Spartan(SpartanSpec::default()),
            KernelKind::Matern52Ard => Self::Matern52Ard,
            KernelKind::SquaredExponentialArd => Self::SquaredExponentialArd,
        }
    }

    /// [`from_kind`](Self::from_kind), mixed with an additive kernel when `additive`.
    pub fn from_settings(kind: KernelKind, additive: bool) -> Self {
        let inner = Self::from_kind(kind);
        if additive {
            Self::Additive(Box::new(inner))
        } else {
            inner
        }
    }

    /// The correlation function of every base kernel.
    pub fn base(&self) -> BaseFunction {
        match self {
            Self::SquaredExponentialArd => BaseFunction::SquaredExponential,
            Self::Matern52Ard | Self::Spartan(_) => BaseFunction::Matern52,
            Self::Additive(inner) => inner.base(),
        }
    }

    /// The Spartan structure, if the kernel (or its inner kernel) is one.
    pub fn spartan(&self) -> Option<&SpartanSpec> {
        match self {
            Self::Spartan(spartan) => Some(spartan),
            Self::Additive(inner) => inner.spartan(),
            Self::Matern52Ard | Self::SquaredExponentialArd => None,
        }
    }

    /// Whether the base kernels carry per-point weights λ_j(x) (Spartan windows, the
    /// additive share), rather than a single base kernel of weight 1.
    pub fn has_weights(&self) -> bool {
        matches!(self, Self::Spartan(_) | Self::Additive(_))
    }

    /// Number of base kernels for input dimension `dim` (1, M + 1 for Spartan, and d more
    /// for the additive mix).
    pub fn n_components(&self, dim: usize) -> usize {
        match self {
            Self::Matern52Ard | Self::SquaredExponentialArd => 1,
            Self::Spartan(spartan) => spartan.n_local() + 1,
            Self::Additive(inner) => inner.n_components(dim) + dim,
        }
    }

    /// Length of θ for input dimension `dim`.
    pub fn n_hyperparameters(&self, dim: usize) -> usize {
        match self {
            Self::Matern52Ard | Self::SquaredExponentialArd => dim,
            Self::Spartan(_) => dim * (self.n_components(dim) + 1),
            Self::Additive(inner) => inner.n_hyperparameters(dim) + dim + 1,
        }
    }

    /// Index in θ of the log-lengthscale of base kernel `component` along `axis`, or `None`
    /// when that kernel ignores the axis (an additive component, along any other axis).
    pub fn lengthscale_index(&self, dim: usize, component: usize, axis: usize) -> Option<usize> {
        match self {
            Self::Matern52Ard | Self::SquaredExponentialArd => Some(axis),
            Self::Spartan(_) => Some(dim * (component + 1) + axis),
            Self::Additive(inner) => {
                let n_inner = inner.n_components(dim);
                if component < n_inner {
                    inner.lengthscale_index(dim, component, axis)
                } else {
                    (component - n_inner == axis).then(|| inner.n_hyperparameters(dim) + axis)
                }
            }
        }
    }

    /// The axes base kernel `component` measures distance along: every axis, or one for
    /// an additive component.
    pub fn component_axes(&self, dim: usize, component: usize) -> std::ops::Range<usize> {
        match self {
            Self::Additive(inner) if component >= inner.n_components(dim) => {
                let axis = component - inner.n_components(dim);
                axis..axis + 1
            }
            _ => 0..dim,
        }
    }

    /// The additive share w ∈ (0, 1) in `theta`, or `None` for a kernel without one.
    pub fn additive_share(&self, dim: usize, theta: &[f64]) -> Option<f64> {
        match self {
            Self::Additive(_) => {
                let logit = theta[self.n_hyperparameters(dim) - 1];
                Some(1.0 / (1.0 + (-logit).exp()))
            }
            _ => None,
        }
    }

    /// What coordinate `coord` of θ controls (`coord < n_hyperparameters(dim)`).
    pub fn role(&self, dim: usize, coord: usize) -> CoordinateRole {
        let dim = dim.max(1);
        match self {
            Self::Matern52Ard | Self::SquaredExponentialArd => {
                CoordinateRole::LogLengthscale { component: 0, dim: coord }
            }
            Self::Spartan(_) if coord < dim => CoordinateRole::Centre { dim: coord },
            Self::Spartan(_) => {
                CoordinateRole::LogLengthscale { component: coord / dim - 1, dim: coord % dim }
            }
            Self::Additive(inner) => {
                let n_inner = inner.n_hyperparameters(dim);
                if coord < n_inner {
                    inner.role(dim, coord)
                } else if coord < n_inner + dim {
                    let axis = coord - n_inner;
                    CoordinateRole::LogLengthscale { component: inner.n_components(dim) + axis, dim: axis }
                } else {
                    CoordinateRole::AdditiveShare
                }
            }
        }
    }

    /// Prior means of θ, which are also the initial values of a chain with no warm start.
    pub fn prior_means(&self, dim: usize) -> Vec<f64> {
        (0..self.n_hyperparameters(dim))
            .map(|coord| match self.role(dim, coord) {
                CoordinateRole::Centre { .. } => CENTRE_PRIOR_MEAN,
                CoordinateRole::LogLengthscale { .. } => LOG_LENGTHSCALE_PRIOR_MEAN,
                CoordinateRole::AdditiveShare => ADDITIVE_SHARE_PRIOR_MEAN,
            })
            .collect()
    }

    /// Prior standard deviations of θ (independent Gaussians).
    pub fn prior_stds(&self, dim: usize) -> Vec<f64> {
        (0..self.n_hyperparameters(dim))
            .map(|coord| match self.role(dim, coord) {
                CoordinateRole::Centre { .. } => CENTRE_PRIOR_STD,
                CoordinateRole::LogLengthscale { .. } => LOG_LENGTHSCALE_PRIOR_STD,
                CoordinateRole::AdditiveShare => ADDITIVE_SHARE_PRIOR_STD,
            })
            .collect()
    }

    /// Checks the fixed constants (window widths positive and finite, centre finite).
    pub fn validate(&self) -> Result<(), EngineError> {
        if let Self::Additive(inner) = self {
            if matches!(**inner, Self::Additive(_)) {
                return Err(EngineError::InvalidSetting(
                    "an additive kernel mixes one inner kernel; it cannot nest another additive one".into(),
                ));
            }
            return inner.validate();
        }
        if let Self::Spartan(spartan) = self {
            if spartan.local_widths.is_empty() {
                return Err(EngineError::InvalidSetting(
                    "a Spartan kernel needs at least one local kernel".into(),
                ));
            }
            let widths_ok = spartan
                .local_widths
                .iter()
                .chain([&spartan.global_width])
                .all(|width| width.is_finite() && *width > 0.0);
            if !widths_ok || !spartan.global_centre.is_finite() {
                return Err(EngineError::InvalidSetting(format!(
                    "Spartan window widths must be positive and finite and the global centre finite; got \
                     local widths {:?}, global width {}, global centre {}",
                    spartan.local_widths, spartan.global_width, spartan.global_centre
                )));
            }
        }
        Ok(())
    }

    /// Writes the weights λ_j(x) of every base kernel into `lambda[..n_components]` for the
    /// point `x` under `theta` (one, for the single-kernel specs). Σ_j λ_j(x)² = 1.
    pub fn weights(&self, theta: &[f64], x: &[f64], lambda: &mut [f64]) {
        match self {
            Self::Matern52Ard | Self::SquaredExponentialArd => lambda[0] = 1.0,
            Self::Spartan(spartan) => spartan.weights(&theta[..x.len()], x, lambda),
            Self::Additive(inner) => {
                let dim = x.len();
                let n_inner = inner.n_components(dim);
                inner.weights(theta, x, &mut lambda[..n_inner]);
                // √(1 − w) and √(w/d) from the logit u without cancellation: 1 − w = 1/(1 + eᵘ).
                let logit = theta[self.n_hyperparameters(dim) - 1];
                let inner_scale = (1.0 / (1.0 + logit.exp())).sqrt();
                let additive_weight = (1.0 / ((1.0 + (-logit).exp()) * dim as f64)).sqrt();
                lambda[..n_inner].iter_mut().for_each(|weight| *weight *= inner_scale);
                lambda[n_inner..n_inner + dim].fill(additive_weight);
            }
        }
    }

    /// The kernel matrix k(A, B) (`m × n`) between the rows of `a` (`m × d`) and the rows of
    /// `b` (`n × d`) under `theta`, one unit-cube point per row (points outside the cube are
    /// fine). Allocates the result and one scratch buffer, nothing per element.
    pub fn cross_matrix(&self, theta: &[f64], a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> faer::Mat<f64> {
        let cross = CrossKernel::new(self.clone(), PointSet::from_mat(b), theta);
        let mut scratch = cross.scratch();
        let (m, n, dim) = (a.nrows(), b.nrows(), b.ncols());
        // Columns of kᵀ are contiguous: fill k(B, A) (n × m) column by column, then transpose.
        let mut transposed = faer::Mat::<f64>::zeros(n, m);
        let mut point = vec![0.0; dim];
        for q in 0..m {
            for (i, slot) in point.iter_mut().enumerate() {
                *slot = a[(q, i)];
            }
            cross.column_into(&point, transposed.col_as_slice_mut(q), &mut scratch);
        }
        transposed.transpose().to_owned()
    }

    /// k(x, x′) for two single points, straight from the definition. The matrix types
    /// below are the fast paths; this is their reference and the test vectors' entry point.
    pub fn eval(&self, theta: &[f64], x: &[f64], x_prime: &[f64]) -> f64 {
        let dim = x.len();
        let n_components = self.n_components(dim);
        let base = self.base();
        let mut lambda = vec![0.0; n_components];
        let mut lambda_prime = vec![0.0; n_components];
        self.weights(theta, x, &mut lambda);
        self.weights(theta, x_prime, &mut lambda_prime);
        (0..n_components)
            .map(|component| {
                // Only the component's own axes have a lengthscale (an additive component
                // has one): the same terms in the same order as over every axis.
                let r_sq: f64 = self
                    .component_axes(dim, component)
                    .filter_map(|i| {
                        let index = self.lengthscale_index(dim, component, i)?;
                        let scaled = (x[i] - x_prime[i]) / theta[index].exp();
                        Some(scaled * scaled)
                    })
                    .sum();
                lambda[component] * lambda_prime[component] * base.from_sq(r_sq)
            })
            .sum()
    }
}

/// A set of points stored dimension-major (coordinate `i` of point `a` at `i·n + a`), so that
/// loops over points for one dimension are contiguous. Cheap to clone (shared storage).
#[derive(Debug, Clone, PartialEq)]
pub struct PointSet {
    n: usize,
    dim: usize,
    coords: Arc<[f64]>,
}

impl PointSet {
    /// Points from rows, each of length `dim`. Rows of another length are a
    /// [`EngineError::DimensionMismatch`].
    pub fn from_rows<'a>(
        dim: usize,
        rows: impl ExactSizeIterator<Item = &'a [f64]>,
    ) -> Result<Self, EngineError> {
        let n = rows.len();
        let mut coords = vec![0.0; n * dim];
        for (a, row) in rows.enumerate() {
            if row.len() != dim {
                return Err(EngineError::DimensionMismatch { expected: dim, got: row.len() });
            }
            for (i, &value) in row.iter().enumerate() {
                coords[i * n + a] = value;
            }
        }
        Ok(Self { n, dim, coords: coords.into() })
    }

    /// Points from the rows of an `n × d` matrix.
    pub fn from_mat(points: MatRef<'_, f64>) -> Self {
        let (n, dim) = (points.nrows(), points.ncols());
        let mut coords = vec![0.0; n * dim];
        for i in 0..dim {
            for a in 0..n {
                coords[i * n + a] = points[(a, i)];
            }
        }
        Self { n, dim, coords: coords.into() }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Input dimension d.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Coordinate `i` of every point (length n).
    pub fn dimension(&self, i: usize) -> &[f64] {
        &self.coords[i * self.n..(i + 1) * self.n]
    }

    /// Copies point `a` into `out[..d]`.
    pub fn point_into(&self, a: usize, out: &mut [f64]) {
        for (i, slot) in out.iter_mut().enumerate().take(self.dim) {
            *slot = self.coords[i * self.n + a];
        }
    }

    /// Point `a` as a new vector.
    pub fn point(&self, a: usize) -> Vec<f64> {
        let mut out = vec![0.0; self.dim];
        self.point_into(a, &mut out);
        out
    }
}

/// Number of pairs (a, b) with a > b among `n` points: the length of one packed strictly
/// lower triangle.
pub(crate) fn n_pairs(n: usize) -> usize {
    n * n.saturating_sub(1) / 2
}

/// Index in a packed strictly lower triangle (column by column: b outer, a > b inner) of the
/// first pair of column `b`, i.e. of (b + 1, b).
pub(crate) fn column_offset(n: usize, b: usize) -> usize {
    b * (n - 1) - b * b.saturating_sub(1) / 2
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn spartan_matches_the_one_dimensional_test_vectors() {
        let spec = KernelSpec::Spartan(SpartanSpec::default());
        // θ = [θ_p, log ℓ_local, log ℓ_global] with θ_p = 0.5, ℓ_l = 0.1, ℓ_g = e.
        let theta = [0.5, 0.1_f64.ln(), 1.0];
        assert_relative_eq!(spec.eval(&theta, &[0.4], &[0.55]), 0.798_642_095, epsilon = 1e-9);
        assert_relative_eq!(spec.eval(&theta, &[0.48], &[0.52]), 0.944_006_653, epsilon = 1e-9);
        let density = KernelSpec::Spartan(SpartanSpec {
            weight_form: WeightForm::NormalizedDensity,
            ..SpartanSpec::default()
        });
        assert_relative_eq!(density.eval(&theta, &[0.4], &[0.55]), 0.293_958_375, epsilon = 1e-9);
        assert_relative_eq!(density.eval(&theta, &[0.48], &[0.52]), 0.884_171_727, epsilon = 1e-9);
    }

    #[test]
    fn spartan_matches_the_two_dimensional_test_vectors() {
        let theta = [0.4, 0.6, 0.2_f64.ln(), 0.3_f64.ln(), 0.0, 2.0_f64.ln()];
        let code = KernelSpec::Spartan(SpartanSpec::default());
        assert_relative_eq!(code.eval(&theta, &[0.3, 0.7], &[0.35, 0.6]), 0.850_676_453, epsilon = 1e-9);
        let density = KernelSpec::Spartan(SpartanSpec {
            weight_form: WeightForm::NormalizedDensity,
            ..SpartanSpec::default()
        });
        assert_relative_eq!(density.eval(&theta, &[0.3, 0.7], &[0.35, 0.6]), 0.874_459_929, epsilon = 1e-9);
    }

    #[test]
    fn matern_ard_scales_each_dimension_by_its_lengthscale() {
        let spec = KernelSpec::Matern52Ard;
        // r = ‖(0.3/0.3, 0.8/2)‖ = √(1 + 0.16).
        let theta = [0.3_f64.ln(), 2.0_f64.ln()];
        let expected = matern::matern52(1.16_f64.sqrt());
        assert_relative_eq!(spec.eval(&theta, &[0.1, 0.9], &[0.4, 0.1]), expected, epsilon = 1e-14);
        assert_relative_eq!(spec.eval(&[0.0], &[0.0], &[1.0]), 0.523_994_108_8, epsilon = 1e-10);
    }

    #[test]
    fn additive_mix_is_the_share_weighted_sum_of_the_inner_and_one_dimensional_kernels() {
        let spec = KernelSpec::Additive(Box::new(KernelSpec::Matern52Ard));
        // θ = [log ℓ (2), log ℓ_additive (2), logit w] with w = σ(0.8).
        let theta = [0.3_f64.ln(), 2.0_f64.ln(), 0.1_f64.ln(), 0.5_f64.ln(), 0.8];
        let w = 1.0 / (1.0 + (-0.8_f64).exp());
        let (x, x_prime) = ([0.1, 0.9], [0.4, 0.1]);
        let inner = matern::matern52(1.16_f64.sqrt());
        let one_dimensional = 0.5 * (matern::matern52(0.3 / 0.1) + matern::matern52(0.8 / 0.5));
        let expected = (1.0 - w) * inner + w * one_dimensional;
        assert_relative_eq!(spec.eval(&theta, &x, &x_prime), expected, epsilon = 1e-14);
        assert_relative_eq!(spec.eval(&theta, &x, &x), 1.0, epsilon = 1e-14);
        assert_eq!(spec.n_hyperparameters(2), 5);
        assert_eq!(spec.n_components(2), 3);
        assert_eq!(spec.role(2, 4), CoordinateRole::AdditiveShare);
        assert_eq!(spec.role(2, 3), CoordinateRole::LogLengthscale { component: 2, dim: 1 });
        assert_eq!(spec.lengthscale_index(2, 2, 0), None);
        assert_eq!(spec.lengthscale_index(2, 2, 1), Some(3));
        assert_eq!(spec.prior_means(2), vec![1.0, 1.0, 1.0, 1.0, ADDITIVE_SHARE_PRIOR_MEAN]);
        let spartan = KernelSpec::Additive(Box::new(KernelSpec::Spartan(SpartanSpec::default())));
        assert_eq!(spartan.n_hyperparameters(4), 17);
        assert_eq!(spartan.spartan(), Some(&SpartanSpec::default()));
        let nested = KernelSpec::Additive(Box::new(spec));
        assert!(nested.validate().is_err());
    }

    #[test]
    fn cross_matrix_matches_the_pointwise_definition() {
        let spec = KernelSpec::Spartan(SpartanSpec::default());
        let theta = [0.4, 0.6, 0.2_f64.ln(), 0.3_f64.ln(), 0.0, 2.0_f64.ln()];
        let a = faer::Mat::from_fn(3, 2, |r, c| 0.1 + 0.3 * r as f64 + 0.2 * c as f64);
        let b = faer::Mat::from_fn(4, 2, |r, c| 0.9 - 0.25 * r as f64 + 0.05 * c as f64);
        let k = spec.cross_matrix(&theta, a.as_ref(), b.as_ref());
        assert_eq!((k.nrows(), k.ncols()), (3, 4));
        for r in 0..3 {
            for c in 0..4 {
                let expected = spec.eval(&theta, &[a[(r, 0)], a[(r, 1)]], &[b[(c, 0)], b[(c, 1)]]);
                assert_relative_eq!(k[(r, c)], expected, max_relative = 1e-13);
            }
        }
    }

    #[test]
    fn layout_and_priors_follow_algorithm_md() {
        let spartan = KernelSpec::Spartan(SpartanSpec::default());
        assert_eq!(spartan.n_hyperparameters(4), 12);
        assert_eq!(spartan.prior_means(2), vec![0.5, 0.5, 1.0, 1.0, 1.0, 1.0]);
        assert_eq!(spartan.prior_stds(2), vec![0.2, 0.2, 5.0, 5.0, 5.0, 5.0]);
        assert_eq!(spartan.role(2, 3), CoordinateRole::LogLengthscale { component: 0, dim: 1 });
        assert_eq!(spartan.role(2, 4), CoordinateRole::LogLengthscale { component: 1, dim: 0 });
        let funnel =
            KernelSpec::Spartan(SpartanSpec { local_widths: vec![0.05, 0.2], ..SpartanSpec::default() });
        assert_eq!(funnel.n_hyperparameters(3), 12);
        assert_eq!(funnel.lengthscale_index(3, 2, 0), Some(9));
        assert_eq!(KernelSpec::Matern52Ard.prior_means(3), vec![1.0; 3]);
    }

    #[test]
    fn packed_offsets_enumerate_the_strict_lower_triangle_in_order() {
        let n = 6;
        let mut expected = 0;
        for b in 0..n {
            assert_eq!(column_offset(n, b), expected);
            expected += n - 1 - b;
        }
        assert_eq!(expected, n_pairs(n));
    }
}
