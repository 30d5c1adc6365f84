//! Acquisition functions, seen through a [`Posterior`] only (never a GP), as in BoTorch.
//!
//! - [`ei`]: expected improvement for minimization and its numerically stable logarithm.
//! - [`unscented`]: the scaled unscented transform (sigma points and weights).
//! - [`EiAcquisition`]: UEI(x) = Σ_k w_k EI_avg(X_k), EI averaged over the posterior's
//!   hyperparameter samples and integrated over the sigma points X_k of x (docs/design.md §4.7).
//!   With [`UnscentedTransform::identity`] it is plain EI_avg (BO, or UBO without input noise).
//! - [`unscented_outcome`] and [`unscented_incumbent`]: ĝ(x) = Σ_k w_k μ̄(X_k) and its
//!   minimizer over the observed points, x̃, whose value ρ̃ is the incumbent of UEI and whose
//!   index is the UBO recommendation (docs/design.md §4.7).
//!
//! Evaluation is batched in matrix form: the sigma points of up to [`CANDIDATES_PER_CALL`]
//! candidates go to the posterior in one `predict_sample` call per hyperparameter sample,
//! into buffers of an [`AcquisitionWorkspace`] that is reused across calls.

pub mod ei;
pub mod unscented;

use crate::posterior::Posterior;
use crate::space::UnitPoint;
use crate::EngineError;
use faer::MatRef;
pub use unscented::UnscentedTransform;

/// Candidates per `predict_sample` call: large enough to amortize the call, small enough that
/// the posterior's `(rows × n)` cross-covariance stays in cache-friendly sizes.
pub const CANDIDATES_PER_CALL: usize = 128;

/// Reusable buffers for batched acquisition evaluation; sized on first use, never shrunk.
#[derive(Debug, Default, Clone)]
pub struct AcquisitionWorkspace {
    points: Vec<f64>,
    mean: Vec<f64>,
    variance: Vec<f64>,
    running_max: Vec<f64>,
    running_sum: Vec<f64>,
}

impl AcquisitionWorkspace {
    fn reserve(&mut self, rows: usize, dim: usize, candidates: usize) {
        if self.points.len() < rows * dim {
            self.points.resize(rows * dim, 0.0);
        }
        if self.mean.len() < rows {
            self.mean.resize(rows, 0.0);
            self.variance.resize(rows, 0.0);
        }
        if self.running_max.len() < candidates {
            self.running_max.resize(candidates, 0.0);
            self.running_sum.resize(candidates, 0.0);
        }
    }
}

/// EI averaged over the posterior's samples, integrated over sigma points: UEI with an
/// unscented transform, EI_avg with the identity transform. Always positive where defined;
/// evaluated in log space so that values far below 1e-300 still rank correctly.
pub struct EiAcquisition<'p> {
    posterior: &'p dyn Posterior,
    transform: UnscentedTransform,
    incumbent: f64,
    /// ln(w_k / S) per evaluated point (−∞ for zero weights).
    log_weights: Vec<f64>,
}

impl<'p> EiAcquisition<'p> {
    /// The acquisition of `posterior` with sigma-point rule `transform` and incumbent ρ
    /// (minimization: improvement is ρ − y). Fails if the dimensions disagree, the posterior
    /// has no samples, or ρ is not finite.
    pub fn new(
        posterior: &'p dyn Posterior,
        transform: UnscentedTransform,
        incumbent: f64,
    ) -> Result<Self, EngineError> {
        if posterior.dim() != transform.dim() {
            return Err(EngineError::DimensionMismatch { expected: posterior.dim(), got: transform.dim() });
        }
        if posterior.n_samples() == 0 {
            return Err(EngineError::Numerical("the posterior has no hyperparameter samples".into()));
        }
        if !incumbent.is_finite() {
            return Err(EngineError::Numerical(format!("the EI incumbent is {incumbent}")));
        }
        let log_samples = (posterior.n_samples() as f64).ln();
        let log_weights = transform.point_weights().iter().map(|w| w.ln() - log_samples).collect();
        Ok(Self { posterior, transform, incumbent, log_weights })
    }

    /// Input dimension d.
    pub fn dim(&self) -> usize {
        self.transform.dim()
    }

    /// The incumbent ρ.
    pub fn incumbent(&self) -> f64 {
        self.incumbent
    }

    /// ln A at each candidate: `candidates` is `m × d` row-major, `out` has length m.
    /// A is computed as a log-sum-exp of ln(w_k/S) + ln EI_s(X_k) over points and samples, so
    /// it neither underflows nor loses the ranking of tiny values. With negative sigma-point
    /// weights (α < 1/√2 under the paper rule) the sum is taken in linear space and clamped at
    /// 0. Non-finite posterior outputs count as zero acquisition (−∞), so they never win.
    pub fn log_values(&self, candidates: &[f64], out: &mut [f64], ws: &mut AcquisitionWorkspace) {
        let dim = self.dim();
        let n_candidates = candidates.len() / dim;
        debug_assert_eq!(out.len(), n_candidates);
        let n_points = self.transform.n_points();
        let n_samples = self.posterior.n_samples();
        for chunk_start in (0..n_candidates).step_by(CANDIDATES_PER_CALL) {
            let chunk_len = CANDIDATES_PER_CALL.min(n_candidates - chunk_start);
            let rows = chunk_len * n_points;
            ws.reserve(rows, dim, chunk_len);
            for (i, centre) in
                candidates[chunk_start * dim..(chunk_start + chunk_len) * dim].chunks_exact(dim).enumerate()
            {
                self.transform
                    .write_points(centre, &mut ws.points[i * n_points * dim..(i + 1) * n_points * dim]);
            }
            ws.running_max[..chunk_len].fill(f64::NEG_INFINITY);
            ws.running_sum[..chunk_len].fill(0.0);
            let xs = MatRef::from_row_major_slice(&ws.points[..rows * dim], rows, dim);
            for sample in 0..n_samples {
                self.posterior.predict_sample(sample, xs, &mut ws.mean[..rows], &mut ws.variance[..rows]);
                self.absorb(&ws.mean[..rows], &ws.variance[..rows], &mut ws.running_max, &mut ws.running_sum);
            }
            self.finish(&ws.running_max[..chunk_len], &ws.running_sum[..chunk_len], &mut out[chunk_start..]);
        }
    }

    /// ln A at `n_candidates` candidates from per-sample moments already known at their sigma
    /// points (`means[s][c·P + k]`: sample s, candidate c, sigma point k of P), e.g. carried
    /// forward by [`crate::gp::QueryMoments`]. The same sum as [`Self::log_values`].
    pub fn log_values_from_moments(&self, means: &[Vec<f64>], variances: &[Vec<f64>], out: &mut [f64]) {
        let n_candidates = out.len();
        let rows = n_candidates * self.transform.n_points();
        let mut running_max = vec![f64::NEG_INFINITY; n_candidates];
        let mut running_sum = vec![0.0; n_candidates];
        for (mean, variance) in means.iter().zip(variances) {
            if mean.len() < rows || variance.len() < rows {
                out.fill(f64::NAN);
                return;
            }
            self.absorb(&mean[..rows], &variance[..rows], &mut running_max, &mut running_sum);
        }
        self.finish(&running_max, &running_sum, out);
    }

    /// Adds one sample's EI terms at the sigma points of consecutive candidates (rows
    /// `c·P + k`) to the running sums.
    fn absorb(&self, mean: &[f64], variance: &[f64], running_max: &mut [f64], running_sum: &mut [f64]) {
        let n_points = self.transform.n_points();
        let linear = self.transform.has_negative_weights();
        for (i, (means, variances)) in
            mean.chunks_exact(n_points).zip(variance.chunks_exact(n_points)).enumerate()
        {
            for k in 0..n_points {
                let std_dev = variances[k].max(0.0).sqrt();
                if linear {
                    let value = ei::expected_improvement(means[k], std_dev, self.incumbent);
                    if value.is_finite() {
                        running_sum[i] += self.transform.point_weights()[k] * value;
                    }
                } else {
                    let term =
                        self.log_weights[k] + ei::log_expected_improvement(means[k], std_dev, self.incumbent);
                    accumulate_log_sum(&mut running_max[i], &mut running_sum[i], term);
                }
            }
        }
    }

    /// ln A per candidate from the running sums.
    fn finish(&self, running_max: &[f64], running_sum: &[f64], out: &mut [f64]) {
        let n_samples = self.posterior.n_samples() as f64;
        let linear = self.transform.has_negative_weights();
        for ((slot, &max), &sum) in out.iter_mut().zip(running_max).zip(running_sum) {
            *slot = if linear {
                let value = sum / n_samples;
                if value > 0.0 {
                    value.ln()
                } else {
                    f64::NEG_INFINITY
                }
            } else if max == f64::NEG_INFINITY {
                f64::NEG_INFINITY
            } else {
                max + sum.ln()
            };
        }
    }

    /// A at each candidate (`exp` of [`Self::log_values`]; underflows to 0 far from the action).
    pub fn values(&self, candidates: &[f64], out: &mut [f64], ws: &mut AcquisitionWorkspace) {
        self.log_values(candidates, out, ws);
        for value in out.iter_mut() {
            *value = value.exp();
        }
    }
}

/// One step of an online log-sum-exp: (max, Σ exp(t − max)) absorbs term `t`. Terms that are
/// −∞ or NaN are skipped.
fn accumulate_log_sum(max: &mut f64, sum: &mut f64, term: f64) {
    if term.is_nan() || term == f64::NEG_INFINITY {
        return;
    }
    if term > *max {
        *sum = *sum * (*max - term).exp() + 1.0;
        *max = term;
    } else {
        *sum += (term - *max).exp();
    }
}

/// (d, number of hyperparameter samples), after checking that `posterior` and `transform`
/// agree on d and that there is a sample to average.
fn checked_sizes(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
) -> Result<(usize, usize), EngineError> {
    let dim = transform.dim();
    if posterior.dim() != dim {
        return Err(EngineError::DimensionMismatch { expected: posterior.dim(), got: dim });
    }
    let n_samples = posterior.n_samples();
    if n_samples == 0 {
        return Err(EngineError::Numerical("the posterior has no hyperparameter samples".into()));
    }
    Ok((dim, n_samples))
}

/// Observed points as one row-major `m × d` array, checking that each has d coordinates.
fn flatten_points(transform: &UnscentedTransform, observed: &[UnitPoint]) -> Result<Vec<f64>, EngineError> {
    let dim = transform.dim();
    if let Some(bad) = observed.iter().find(|x| x.0.len() != dim) {
        return Err(EngineError::DimensionMismatch { expected: dim, got: bad.0.len() });
    }
    Ok(observed.iter().flat_map(|x| x.0.iter().copied()).collect())
}

/// The unscented outcome ĝ(x) = Σ_k w_k μ̄(X_k) at each row of `xs` (`m × d` row-major), μ̄ the
/// posterior mean averaged over hyperparameter samples (docs/design.md §4.7 and §4.4: all
/// samples, not the authors' particle 0). With the identity transform it is μ̄ itself.
pub fn unscented_outcome(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    xs: &[f64],
    out: &mut [f64],
    ws: &mut AcquisitionWorkspace,
) -> Result<(), EngineError> {
    let (dim, n_samples) = checked_sizes(posterior, transform)?;
    let n_points = transform.n_points();
    let n_rows = xs.len() / dim;
    for chunk_start in (0..n_rows).step_by(CANDIDATES_PER_CALL) {
        let chunk_len = CANDIDATES_PER_CALL.min(n_rows - chunk_start);
        let rows = chunk_len * n_points;
        ws.reserve(rows, dim, chunk_len);
        for (i, centre) in
            xs[chunk_start * dim..(chunk_start + chunk_len) * dim].chunks_exact(dim).enumerate()
        {
            transform.write_points(centre, &mut ws.points[i * n_points * dim..(i + 1) * n_points * dim]);
        }
        let totals = &mut out[chunk_start..chunk_start + chunk_len];
        totals.fill(0.0);
        let points = MatRef::from_row_major_slice(&ws.points[..rows * dim], rows, dim);
        for sample in 0..n_samples {
            posterior.predict_sample(sample, points, &mut ws.mean[..rows], &mut ws.variance[..rows]);
            for (i, total) in totals.iter_mut().enumerate() {
                for (k, &weight) in transform.point_weights().iter().enumerate() {
                    *total += weight * ws.mean[i * n_points + k];
                }
            }
        }
        for total in totals {
            *total /= n_samples as f64;
        }
    }
    Ok(())
}

/// The posterior standard deviation s_g of the integrated outcome G(x) = Σ_k w_k f(X_k) at
/// each row of `xs` (`m × d`), under the hyperparameter mixture: per sample the variance
/// wᵀ C_s w of the sigma points' joint posterior C_s, then the mixture's
/// `E_s[Var_s] + Var_s[E_s]`. With the identity transform it is the latent posterior std.
pub fn unscented_spread(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    xs: &[f64],
    out: &mut [f64],
) -> Result<(), EngineError> {
    let (dim, n_samples) = checked_sizes(posterior, transform)?;
    let k = transform.n_points();
    let weights = transform.point_weights();
    let mut points = vec![0.0; k * dim];
    let mut mean = vec![0.0; k];
    let mut covariance = vec![0.0; k * k];
    for (centre, slot) in xs.chunks_exact(dim).zip(out.iter_mut()) {
        transform.write_points(centre, &mut points);
        let view = MatRef::from_row_major_slice(&points, k, dim);
        let (mut sum_mean, mut sum_mean_sq, mut sum_variance) = (0.0, 0.0, 0.0);
        for sample in 0..n_samples {
            posterior.predict_sample_joint(sample, view, &mut mean, &mut covariance);
            let g: f64 = weights.iter().zip(&mean).map(|(w, m)| w * m).sum();
            let mut variance = 0.0;
            for a in 0..k {
                for b in 0..k {
                    variance += weights[a] * weights[b] * covariance[a * k + b];
                }
            }
            sum_mean += g;
            sum_mean_sq += g * g;
            sum_variance += variance.max(0.0);
        }
        let s = n_samples as f64;
        let between = (sum_mean_sq / s - (sum_mean / s).powi(2)).max(0.0);
        *slot = (sum_variance / s + between).sqrt();
    }
    Ok(())
}

/// An estimate e_q of the quadrature error of ĝ at each row of `xs` (`m × d` row-major): the
/// gap |ĝ_rule − ĝ_reference| between the study's sigma-point rule and a more accurate
/// `reference` rule (the degree-5 cubature) on the same posterior mean. s_g is the model's
/// uncertainty about f at the sigma points; it vanishes once f is densely observed there,
/// while the rule's own error, where f curves sharply at the scale of the noise, stays. The
/// gap is the usual embedded-rule error estimate (as in adaptive Gauss–Kronrod quadrature).
pub fn quadrature_gap(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    reference: &UnscentedTransform,
    xs: &[f64],
    out: &mut [f64],
) -> Result<(), EngineError> {
    let mut ws = AcquisitionWorkspace::default();
    let mut referenced = vec![0.0; out.len()];
    unscented_outcome(posterior, transform, xs, out, &mut ws)?;
    unscented_outcome(posterior, reference, xs, &mut referenced, &mut ws)?;
    for (gap, r) in out.iter_mut().zip(&referenced) {
        *gap = (*gap - r).abs();
    }
    Ok(())
}

/// The support error e_s of ĝ at `centre` (d coordinates), whose ĝ is `value`:
/// |ĝ(centre) − ĝ₋ᵢ(centre)|, the shift of ĝ had training observation `left_out` not been
/// made, at the same hyperparameters. At a trial whose own observation is `left_out` it says
/// how much ĝ there rests on that one evaluation: little where neighbours confirm it, the
/// whole surprise where a single lucky (or cliff-edge) value carries it — what s_g misses
/// when the kernel is smoother than f. 0 when the posterior cannot leave observations out.
/// Callers have ĝ already (it is what the rule ranks), so only ĝ₋ᵢ is computed: means, no
/// variances.
pub fn support_gap(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    centre: &[f64],
    left_out: usize,
    value: f64,
) -> Result<f64, EngineError> {
    let (dim, n_samples) = checked_sizes(posterior, transform)?;
    if centre.len() != dim {
        return Err(EngineError::DimensionMismatch { expected: dim, got: centre.len() });
    }
    let k = transform.n_points();
    let mut points = vec![0.0; k * dim];
    transform.write_points(centre, &mut points);
    let view = MatRef::from_row_major_slice(&points, k, dim);
    let mut without = vec![0.0; k];
    let mut total = 0.0;
    for sample in 0..n_samples {
        if !posterior.predict_mean_without(sample, view, left_out, &mut without) {
            return Ok(0.0);
        }
        total += transform.point_weights().iter().zip(&without).map(|(w, m)| w * m).sum::<f64>();
    }
    Ok((value - total / n_samples as f64).abs())
}

/// The error terms the recommendation adds to s_g in quadrature: s = √(s_g² + e_q² + e_s²).
#[derive(Debug, Clone, Copy, Default)]
pub struct AnswerErrors<'a> {
    /// e_q ([`quadrature_gap`]): the gap of the study's rule to this more accurate one.
    pub reference: Option<&'a UnscentedTransform>,
    /// e_s ([`support_gap`]): how far ĝ at a trial moves without that trial's own
    /// observation (`observed[i]` must then be the fitted dataset's observation i).
    pub support: bool,
}

/// The robust recommendation among observed points: argmin of ĝ + κ·s_g.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustChoice {
    /// Index into the observed points.
    pub index: usize,
    /// ĝ there.
    pub value: f64,
    /// s_g there.
    pub std_dev: f64,
    /// min over the observed points of ĝ alone: the EI incumbent ρ̃.
    pub min_value: f64,
}

/// argmin over `observed` of ĝ + κ·s_g (κ ≥ 0; κ = 0 is the paper's mean-only incumbent).
/// Points where ĝ or s_g is not finite never win. `None` if none is finite.
pub fn robust_choice(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    observed: &[UnitPoint],
    kappa: f64,
) -> Result<Option<RobustChoice>, EngineError> {
    let flat = flatten_points(transform, observed)?;
    let mut outcome = vec![0.0; observed.len()];
    unscented_outcome(posterior, transform, &flat, &mut outcome, &mut AcquisitionWorkspace::default())?;
    robust_choice_given(posterior, transform, observed, kappa, &outcome)
}

/// [`robust_choice`] when ĝ at every observed point (`outcome`) is already known, e.g.
/// carried forward from a parent model by [`crate::gp::QueryMoments`].
pub fn robust_choice_given(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    observed: &[UnitPoint],
    kappa: f64,
    outcome: &[f64],
) -> Result<Option<RobustChoice>, EngineError> {
    robust_choice_with_error(posterior, transform, AnswerErrors::default(), observed, kappa, outcome)
}

/// [`robust_choice_given`] with the `errors` added to s_g in quadrature: with the quadrature
/// error e_q and the support error e_s the rule is ĝ + κ·√(s_g² + e_q² + e_s²), and
/// [`RobustChoice::std_dev`] is that s. Like s_g, the errors are computed only at points
/// that can still win.
pub fn robust_choice_with_error(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    errors: AnswerErrors<'_>,
    observed: &[UnitPoint],
    kappa: f64,
    outcome: &[f64],
) -> Result<Option<RobustChoice>, EngineError> {
    if outcome.len() != observed.len() {
        return Err(EngineError::DimensionMismatch { expected: observed.len(), got: outcome.len() });
    }
    let flat = flatten_points(transform, observed)?;
    let min_value = outcome.iter().copied().filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min);
    // s_g costs a triangular solve per point and sample: compute it only where the point can
    // still win. The argmin of ĝ scores at most B = ĝ_min + κ·s_g there, and s_g ≥ 0, so a
    // point with ĝ > B never beats it; those are left at +∞ (never chosen). Exact.
    let dim = transform.dim();
    let mut spread = vec![f64::INFINITY; observed.len()];
    let spread_at = |i: usize, out: &mut f64| {
        let point = &flat[i * dim..(i + 1) * dim];
        unscented_spread(posterior, transform, point, std::slice::from_mut(out))?;
        if let Some(reference) = errors.reference {
            let mut gap = [0.0];
            quadrature_gap(posterior, transform, reference, point, &mut gap)?;
            *out = out.hypot(gap[0]);
        }
        if errors.support {
            *out = out.hypot(support_gap(posterior, transform, point, i, outcome[i])?);
        }
        Ok::<(), EngineError>(())
    };
    let bound = match outcome.iter().position(|&v| v == min_value) {
        Some(best) => {
            spread_at(best, &mut spread[best])?;
            min_value + kappa * spread[best]
        }
        None => f64::INFINITY,
    };
    for i in 0..observed.len() {
        let contender =
            !bound.is_finite() || outcome[i].partial_cmp(&bound) != Some(std::cmp::Ordering::Greater);
        if contender && spread[i] == f64::INFINITY {
            spread_at(i, &mut spread[i])?;
        }
    }
    Ok((0..observed.len())
        .filter(|&i| outcome[i].is_finite() && spread[i].is_finite())
        .min_by(|&a, &b| (outcome[a] + kappa * spread[a]).total_cmp(&(outcome[b] + kappa * spread[b])))
        .map(|index| RobustChoice { index, value: outcome[index], std_dev: spread[index], min_value }))
}

/// The unscented optimal incumbent: which observed point minimizes ĝ, and ĝ there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Incumbent {
    /// Index into the observed points.
    pub index: usize,
    /// ĝ at that point (ρ̃), in the dataset's units.
    pub value: f64,
}

/// x̃ = argmin over the *observed* points of ĝ, and ρ̃ = ĝ(x̃) (docs/design.md §4.7: the
/// search covers the observed points only, not the continuum). `None` if there are no points
/// or ĝ is nowhere finite.
pub fn unscented_incumbent(
    posterior: &dyn Posterior,
    transform: &UnscentedTransform,
    observed: &[UnitPoint],
) -> Result<Option<Incumbent>, EngineError> {
    let flat = flatten_points(transform, observed)?;
    let mut outcome = vec![0.0; observed.len()];
    unscented_outcome(posterior, transform, &flat, &mut outcome, &mut AcquisitionWorkspace::default())?;
    Ok(outcome
        .iter()
        .enumerate()
        .filter(|(_, value)| value.is_finite())
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(index, &value)| Incumbent { index, value }))
}

#[cfg(test)]
pub(crate) mod testing {
    //! Closed-form fake posteriors for tests of acquisitions and selection.
    use crate::posterior::Posterior;
    use faer::MatRef;

    /// Each sample s has mean μ_s(x) = offset_s + Σ_i slope_i x_i + curvature·Σ_i x_i² and a
    /// constant variance, so every UEI and ĝ value has a closed form the tests recompute.
    pub struct QuadraticPosterior {
        pub dim: usize,
        pub offsets: Vec<f64>,
        pub slope: Vec<f64>,
        pub curvature: f64,
        pub variances: Vec<f64>,
    }

    impl QuadraticPosterior {
        pub fn mean(&self, sample: usize, x: &[f64]) -> f64 {
            self.offsets[sample]
                + x.iter().zip(&self.slope).map(|(v, s)| v * s).sum::<f64>()
                + self.curvature * x.iter().map(|v| v * v).sum::<f64>()
        }
    }

    /// A posterior seen through its marginals only (the trait's default joint).
    pub struct Diagonal<'a>(pub &'a dyn Posterior);

    impl Posterior for Diagonal<'_> {
        fn dim(&self) -> usize {
            self.0.dim()
        }

        fn n_samples(&self) -> usize {
            self.0.n_samples()
        }

        fn predict_sample(&self, sample: usize, xs: MatRef<'_, f64>, mean: &mut [f64], variance: &mut [f64]) {
            self.0.predict_sample(sample, xs, mean, variance);
        }
    }

    impl Posterior for QuadraticPosterior {
        fn dim(&self) -> usize {
            self.dim
        }

        fn n_samples(&self) -> usize {
            self.offsets.len()
        }

        fn predict_sample(&self, sample: usize, xs: MatRef<'_, f64>, mean: &mut [f64], variance: &mut [f64]) {
            let mut x = vec![0.0; self.dim];
            for row in 0..xs.nrows() {
                for (j, slot) in x.iter_mut().enumerate() {
                    *slot = xs[(row, j)];
                }
                mean[row] = self.mean(sample, &x);
                variance[row] = self.variances[sample];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::QuadraticPosterior;
    use super::*;
    use crate::config::UnscentedVariant;
    use approx::assert_relative_eq;

    fn posterior() -> QuadraticPosterior {
        QuadraticPosterior {
            dim: 2,
            offsets: vec![0.1, -0.2, 0.05],
            slope: vec![0.5, -1.0],
            curvature: 2.0,
            variances: vec![0.04, 0.09, 0.01],
        }
    }

    #[test]
    fn uei_is_the_weighted_average_of_ei_over_points_and_samples() {
        let posterior = posterior();
        let transform = UnscentedTransform::new(&[0.02, 0.05], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        let acquisition = EiAcquisition::new(&posterior, transform.clone(), 0.3).unwrap();
        let candidates = [0.2, 0.7, 0.9, 0.1, 0.5, 0.5];
        let mut got = [0.0; 3];
        acquisition.values(&candidates, &mut got, &mut AcquisitionWorkspace::default());
        for (centre, &value) in candidates.chunks_exact(2).zip(&got) {
            let expected = transform.integrate(centre, |x| {
                (0..3)
                    .map(|s| {
                        ei::expected_improvement(posterior.mean(s, x), posterior.variances[s].sqrt(), 0.3)
                    })
                    .sum::<f64>()
                    / 3.0
            });
            assert_relative_eq!(value, expected, max_relative = 1e-12);
        }
    }

    #[test]
    fn many_candidates_span_several_posterior_calls_with_the_same_result() {
        let posterior = posterior();
        let transform = UnscentedTransform::new(&[0.03, 0.03], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        let acquisition = EiAcquisition::new(&posterior, transform, 0.0).unwrap();
        let candidates: Vec<f64> = (0..2 * 300).map(|i| (i as f64 * 0.618).fract()).collect();
        let mut batched = vec![0.0; 300];
        let mut ws = AcquisitionWorkspace::default();
        acquisition.log_values(&candidates, &mut batched, &mut ws);
        for (i, centre) in candidates.chunks_exact(2).enumerate().step_by(37) {
            let mut single = [0.0];
            acquisition.log_values(centre, &mut single, &mut ws);
            assert_eq!(single[0], batched[i]);
        }
    }

    #[test]
    fn log_values_rank_acquisitions_that_underflow() {
        // Mean far above the incumbent: EI ≈ e^{-1000}, zero in linear space, but the log
        // values stay finite and ordered.
        let far = QuadraticPosterior {
            dim: 1,
            offsets: vec![100.0],
            slope: vec![10.0],
            curvature: 0.0,
            variances: vec![4.0],
        };
        let acquisition = EiAcquisition::new(&far, UnscentedTransform::identity(1), 0.0).unwrap();
        let mut log_values = [0.0; 2];
        acquisition.log_values(&[0.2, 0.1], &mut log_values, &mut AcquisitionWorkspace::default());
        assert!(log_values[0].is_finite() && log_values[1].is_finite());
        assert!(log_values[1] > log_values[0]);
        assert_relative_eq!(
            log_values[0],
            ei::log_expected_improvement(102.0, 2.0, 0.0),
            max_relative = 1e-14
        );
        let mut linear = [1.0; 2];
        acquisition.values(&[0.2, 0.1], &mut linear, &mut AcquisitionWorkspace::default());
        assert_eq!(linear, [0.0, 0.0]);
    }

    #[test]
    fn negative_sigma_point_weights_fall_back_to_a_linear_sum() {
        let posterior = posterior();
        let transform = UnscentedTransform::new(&[0.05, 0.05], 0.6, 0.0, UnscentedVariant::Paper).unwrap();
        assert!(transform.has_negative_weights());
        let acquisition = EiAcquisition::new(&posterior, transform.clone(), 0.3).unwrap();
        let mut got = [0.0];
        acquisition.values(&[0.4, 0.6], &mut got, &mut AcquisitionWorkspace::default());
        let expected = transform.integrate(&[0.4, 0.6], |x| {
            (0..3)
                .map(|s| ei::expected_improvement(posterior.mean(s, x), posterior.variances[s].sqrt(), 0.3))
                .sum::<f64>()
                / 3.0
        });
        assert_relative_eq!(got[0], expected.max(0.0), max_relative = 1e-12);
    }

    #[test]
    fn the_unscented_incumbent_minimizes_the_integrated_mean_over_observed_points() {
        let posterior = posterior();
        let transform = UnscentedTransform::new(&[0.1, 0.1], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        let observed = vec![UnitPoint(vec![0.9, 0.9]), UnitPoint(vec![0.0, 0.5]), UnitPoint(vec![0.1, 0.6])];
        let incumbent = unscented_incumbent(&posterior, &transform, &observed).unwrap().unwrap();
        // ĝ of a quadratic mean under N(x, σ²I) is its mean at x plus curvature·Σσ²,
        // averaged over samples: the unscented rule is exact for quadratics.
        let g = |x: &[f64]| (0..3).map(|s| posterior.mean(s, x)).sum::<f64>() / 3.0 + 2.0 * 0.02;
        let values: Vec<f64> = observed.iter().map(|x| g(&x.0)).collect();
        let best = values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).unwrap();
        assert_eq!(incumbent.index, best.0);
        assert_relative_eq!(incumbent.value, *best.1, max_relative = 1e-12);
        assert!(unscented_incumbent(&posterior, &transform, &[]).unwrap().is_none());
        assert!(unscented_incumbent(&posterior, &transform, &[UnitPoint(vec![0.1])]).is_err());
    }

    #[test]
    fn the_spread_of_g_adds_the_mixture_variance_to_the_weighted_sigma_point_variance() {
        // Independent sigma points (the fake's covariance is diagonal): per sample
        // Var_s = Σ w_k² v_s, and ĝ_s is exact for the quadratic mean.
        let posterior = posterior();
        let sigma = [0.05, 0.02];
        let transform = UnscentedTransform::new(&sigma, 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        let x = [0.3, 0.6];
        let mut got = [0.0];
        unscented_spread(&posterior, &transform, &x, &mut got).unwrap();
        let w_sq: f64 = transform.point_weights().iter().map(|w| w * w).sum();
        let g: Vec<f64> =
            (0..3).map(|s| posterior.mean(s, &x) + 2.0 * (0.05f64.powi(2) + 0.02f64.powi(2))).collect();
        let g_mean = g.iter().sum::<f64>() / 3.0;
        let between = g.iter().map(|v| (v - g_mean).powi(2)).sum::<f64>() / 3.0;
        let within = posterior.variances.iter().map(|v| v * w_sq).sum::<f64>() / 3.0;
        assert_relative_eq!(got[0], (within + between).sqrt(), max_relative = 1e-12);
    }

    #[test]
    fn the_spread_of_g_matches_monte_carlo_over_gp_posterior_draws() {
        use crate::config::{AlgorithmSettings, KernelKind, StrategyKind};
        use crate::gp::{GpEnsemble, ModelSettings};
        use crate::rng::EngineRng;
        use crate::strategy::{Dataset, Observation};
        use rand::{Rng, SeedableRng};
        use rand_distr::{Distribution, StandardNormal};

        let mut algorithm = AlgorithmSettings::paper_defaults(StrategyKind::Ubo, 2);
        algorithm.kernel = KernelKind::Matern52Ard;
        let model = ModelSettings::from_algorithm(&algorithm);
        let observations = crate::sobol::points(2, 0, 12)
            .into_iter()
            .map(|x| Observation { y: (4.0 * x.0[0]).sin() + x.0[1] * x.0[1], x, executed: None })
            .collect();
        let data = Dataset { observations };
        // Two hyperparameter samples, so the mixture term matters too.
        let samples = vec![vec![-1.0, -0.5], vec![-1.6, -1.2]];
        let ensemble = GpEnsemble::from_samples(&data, 2, &model, samples).unwrap();
        let transform = UnscentedTransform::new(&[0.08, 0.08], 1.0, 0.0, UnscentedVariant::Paper).unwrap();
        let x = [0.37, 0.81];
        let mut spread = [0.0];
        unscented_spread(&ensemble, &transform, &x, &mut spread).unwrap();

        // Monte Carlo: pick a sample, draw f at the sigma points from its joint posterior
        // (dense Cholesky here), integrate with the weights.
        let k = transform.n_points();
        let mut points = vec![0.0; k * 2];
        transform.write_points(&x, &mut points);
        let view = MatRef::from_row_major_slice(&points, k, 2);
        let factors: Vec<(Vec<f64>, Vec<f64>)> = (0..2)
            .map(|s| {
                let (mut mean, mut cov) = (vec![0.0; k], vec![0.0; k * k]);
                ensemble.predict_sample_joint(s, view, &mut mean, &mut cov);
                let mut l = vec![0.0; k * k];
                for i in 0..k {
                    for j in 0..=i {
                        let sum: f64 = (0..j).map(|p| l[i * k + p] * l[j * k + p]).sum();
                        l[i * k + j] = if i == j {
                            (cov[i * k + i] + 1e-14 - sum).max(0.0).sqrt()
                        } else if l[j * k + j] > 0.0 {
                            (cov[i * k + j] - sum) / l[j * k + j]
                        } else {
                            0.0
                        };
                    }
                }
                (mean, l)
            })
            .collect();
        let mut rng = EngineRng::seed_from_u64(5);
        let draws = 40_000;
        let (mut sum, mut sum_sq) = (0.0, 0.0);
        let mut z = vec![0.0; k];
        for _ in 0..draws {
            let (mean, l) = &factors[rng.random_range(0..2)];
            z.iter_mut().for_each(|v| *v = StandardNormal.sample(&mut rng));
            let g: f64 = (0..k)
                .map(|i| {
                    transform.point_weights()[i]
                        * (mean[i] + (0..=i).map(|j| l[i * k + j] * z[j]).sum::<f64>())
                })
                .sum();
            sum += g;
            sum_sq += g * g;
        }
        let mc = (sum_sq / draws as f64 - (sum / draws as f64).powi(2)).sqrt();
        // The standard error of a sample std is about σ/√(2N) ≈ 0.4% here.
        assert_relative_eq!(spread[0], mc, max_relative = 0.02);
        // And it is not the naive sum of marginal variances (the sigma points correlate).
        let naive = {
            let mut s = [0.0];
            unscented_spread(&super::testing::Diagonal(&ensemble), &transform, &x, &mut s).unwrap();
            s[0]
        };
        assert!((naive - spread[0]).abs() > 0.05 * spread[0], "{naive} vs {}", spread[0]);
    }

    /// ĝ = −1 with sd 0.5 left of 0.5, ĝ = −0.8 with sd 0.01 right of it (one sample).
    struct TwoRegions;

    impl Posterior for TwoRegions {
        fn dim(&self) -> usize {
            1
        }

        fn n_samples(&self) -> usize {
            1
        }

        fn predict_sample(&self, _: usize, xs: MatRef<'_, f64>, mean: &mut [f64], variance: &mut [f64]) {
            for row in 0..xs.nrows() {
                let left = xs[(row, 0)] < 0.5;
                mean[row] = if left { -1.0 } else { -0.8 };
                variance[row] = if left { 0.25 } else { 1e-4 };
            }
        }
    }

    #[test]
    fn the_robust_choice_trades_the_mean_for_certainty_by_kappa() {
        let transform = UnscentedTransform::identity(1);
        let observed = vec![UnitPoint(vec![0.1]), UnitPoint(vec![0.9])];
        let mean_only = robust_choice(&TwoRegions, &transform, &observed, 0.0).unwrap().unwrap();
        assert_eq!(mean_only.index, 0);
        assert_relative_eq!(mean_only.std_dev, 0.5, max_relative = 1e-12);
        // κ = 1: −1 + 0.5 > −0.8 + 0.01, so the well-supported point wins; ρ̃ stays min ĝ.
        let robust = robust_choice(&TwoRegions, &transform, &observed, 1.0).unwrap().unwrap();
        assert_eq!(robust.index, 1);
        assert_relative_eq!(robust.value, -0.8);
        assert_relative_eq!(robust.min_value, -1.0);
        // Between the two: κ = 0.3 gives −0.85 < −0.797.
        assert_eq!(robust_choice(&TwoRegions, &transform, &observed, 0.3).unwrap().unwrap().index, 0);
    }

    /// A noiseless "posterior" whose mean is a quartic in each coordinate, μ(x) = Σ_i (x_i − c_i)⁴.
    struct Quartic {
        centre: Vec<f64>,
    }

    impl Posterior for Quartic {
        fn dim(&self) -> usize {
            self.centre.len()
        }

        fn n_samples(&self) -> usize {
            1
        }

        fn predict_sample(&self, _: usize, xs: MatRef<'_, f64>, mean: &mut [f64], variance: &mut [f64]) {
            for row in 0..xs.nrows() {
                mean[row] = self.centre.iter().enumerate().map(|(j, c)| (xs[(row, j)] - c).powi(4)).sum();
                variance[row] = 0.0;
            }
        }
    }

    #[test]
    fn the_quadrature_gap_is_the_sigma_point_rules_error_on_a_quartic() {
        // E(x + ε − c)⁴ = Δ⁴ + 6Δ²σ² + 3σ⁴ per axis, Δ = x − c. The paper's 9-point rule
        // (α = 1, κ = 0: points at ±√(2d)·σ, weight 1/(4d) each) gets Δ⁴ + 6Δ²σ² + 2d·σ⁴ per
        // axis; the degree-5 cubature is exact. So the gap is d·|2d − 3|·σ⁴ at any x: 20σ⁴.
        let sigma = 0.05;
        let (rule, reference) = (
            UnscentedTransform::new(&[sigma; 4], 1.0, 0.0, UnscentedVariant::Paper).unwrap(),
            UnscentedTransform::new(&[sigma; 4], 1.0, 0.0, UnscentedVariant::Cubature5).unwrap(),
        );
        let posterior = Quartic { centre: vec![0.3, 0.5, 0.6, 0.4] };
        let xs = [0.3, 0.5, 0.6, 0.4, 0.1, 0.9, 0.45, 0.2];
        let mut gap = [0.0; 2];
        quadrature_gap(&posterior, &rule, &reference, &xs, &mut gap).unwrap();
        for value in gap {
            assert_relative_eq!(value, 20.0 * sigma.powi(4), max_relative = 1e-9);
        }
        // The reference itself is exact: ĝ under the cubature is the closed form.
        let mut exact = [0.0; 2];
        unscented_outcome(&posterior, &reference, &xs, &mut exact, &mut AcquisitionWorkspace::default())
            .unwrap();
        let closed = |x: &[f64]| -> f64 {
            x.iter()
                .zip(&posterior.centre)
                .map(|(v, c)| (v - c).powi(4) + 6.0 * (v - c).powi(2) * sigma * sigma + 3.0 * sigma.powi(4))
                .sum()
        };
        assert_relative_eq!(exact[0], closed(&xs[..4]), max_relative = 1e-9);
        assert_relative_eq!(exact[1], closed(&xs[4..]), max_relative = 1e-9);
        // In the rule, the error joins s_g in quadrature (s_g = 0 here, so s = e_q).
        let observed = vec![UnitPoint(xs[..4].to_vec()), UnitPoint(xs[4..].to_vec())];
        let mut outcome = [0.0; 2];
        unscented_outcome(&posterior, &rule, &xs, &mut outcome, &mut AcquisitionWorkspace::default())
            .unwrap();
        let errors = AnswerErrors { reference: Some(&reference), support: false };
        let choice =
            robust_choice_with_error(&posterior, &rule, errors, &observed, 1.0, &outcome).unwrap().unwrap();
        assert_eq!(choice.index, 0);
        assert_relative_eq!(choice.std_dev, 20.0 * sigma.powi(4), max_relative = 1e-9);
    }

    #[test]
    fn mismatched_dimensions_and_bad_incumbents_are_errors_not_panics() {
        let posterior = posterior();
        assert!(EiAcquisition::new(&posterior, UnscentedTransform::identity(3), 0.0).is_err());
        assert!(EiAcquisition::new(&posterior, UnscentedTransform::identity(2), f64::NAN).is_err());
    }
}
