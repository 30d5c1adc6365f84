//! Boltzmann selection: draws from p(x) ∝ exp(ln p(x)) on [0, 1]^d (docs/design.md §4.9).
//!
//! Two samplers of the same density:
//! - [`metropolis_hastings_draw`], the paper's sampler exactly: one chain started at the
//!   greedy maximizer, proposals an equal five-way mixture of U[0, 1]^d and Gaussian steps of
//!   std 0.3, 0.1, 0.01 and 0.001, out-of-cube proposals rejected, 1000·d steps, the last
//!   state is the draw. Accurate but sequential: 4000 acquisition evaluations per draw at
//!   d = 4, each of them 9 sigma points × 10 GP samples.
//! - [`ImportanceResampler`], the default: sampling–importance–resampling over a weighted
//!   candidate set built once per fitted model, followed by a few steps of the same
//!   Metropolis–Hastings kernel. The candidates come from two stages, each an exact
//!   importance sample of p: a randomly shifted Sobol set (proposal U([0, 1]^d)) and draws from a
//!   defensive mixture q = δ·U([0, 1]^d) + (1 − δ)·(Gaussians around a mode estimate — the best
//!   stage-1 point or caller's centre, polished by Nelder–Mead —, the caller's centres (good
//!   observed points) and stage-1 points resampled ∝ p, at several widths). Weights are
//!   p/q per stage (never larger than p/δ, which bounds their variance). A draw picks a
//!   candidate with probability ∝ its weight and then moves it with
//!   [`ResamplerSettings::move_steps`] kernel steps, which leave p invariant, remove the
//!   discreteness of the candidate set, and make k draws from one set distinct.
//!
//! Both run on log densities, so acquisitions far below 1e-300 neither underflow nor stall
//! the chain. `tests::*_matches_the_exact_density*` / `*_marginals_in_4d` show by
//! chi-square against exact bin probabilities (1-D, 2-D, and the 4-D marginals) that both
//! samplers draw from p, and `the_chi_square_check_rejects_a_wrong_density` that the check
//! has power (draws from p² fail it).

use super::{in_unit_cube, LogTarget};
use crate::rng::EngineRng;
use crate::EngineError;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Standard deviations of the paper's Gaussian proposal components (the fifth component is
/// an independent uniform draw).
pub const PAPER_STEP_SIZES: [f64; 4] = [0.3, 0.1, 0.01, 0.001];

/// Steps per dimension of the paper's chain (the RA-L runner's `burnout_mcmc_parallel`).
pub const PAPER_STEPS_PER_DIM: usize = 1000;

/// One step of the paper's Metropolis–Hastings kernel, in place. `log_value` is ln p at
/// `state`; `scratch` has length d. Accepts with probability min(1, p(x′)/p(x)), and always
/// when p(x) = 0 (the authors' `a = 1 if A(x) = 0`); out-of-cube proposals are rejected.
/// The proposal is symmetric (the uniform component is an independence proposal with equal
/// density everywhere), so no Hastings correction is needed.
pub fn kernel_step(
    target: &mut dyn LogTarget,
    state: &mut [f64],
    log_value: &mut f64,
    scratch: &mut [f64],
    rng: &mut EngineRng,
) {
    let component = rng.random_range(0..=PAPER_STEP_SIZES.len());
    if component == PAPER_STEP_SIZES.len() {
        for slot in scratch.iter_mut() {
            *slot = rng.random::<f64>();
        }
    } else {
        let step = PAPER_STEP_SIZES[component];
        for (slot, &v) in scratch.iter_mut().zip(state.iter()) {
            let noise: f64 = StandardNormal.sample(rng);
            *slot = v + step * noise;
        }
    }
    // The uniform is drawn even for rejected proposals, so the RNG stream does not depend on
    // whether a proposal left the cube.
    let u: f64 = rng.random();
    if !in_unit_cube(scratch) {
        return;
    }
    let mut proposed = [0.0];
    target.log_values(scratch, &mut proposed);
    let accept = *log_value == f64::NEG_INFINITY || u.ln() < proposed[0] - *log_value;
    if accept {
        state.copy_from_slice(scratch);
        *log_value = proposed[0];
    }
}

/// The paper's sampler: `n_steps` kernel steps from `start` (the greedy maximizer); the last
/// state is the draw. The RA-L setting is `n_steps` = 1000·d ([`PAPER_STEPS_PER_DIM`]).
pub fn metropolis_hastings_draw(
    target: &mut dyn LogTarget,
    start: &[f64],
    n_steps: usize,
    rng: &mut EngineRng,
) -> Vec<f64> {
    let mut state: Vec<f64> = start.iter().map(|v| v.clamp(0.0, 1.0)).collect();
    let mut log_value = [0.0];
    target.log_values(&state, &mut log_value);
    let mut log_value = log_value[0];
    let mut scratch = vec![0.0; state.len()];
    for _ in 0..n_steps {
        kernel_step(target, &mut state, &mut log_value, &mut scratch, rng);
    }
    state
}

/// Sizes and shape of the importance-resampling sampler. Set sizes are
/// max(minimum, per_dim·d).
#[derive(Debug, Clone, PartialEq)]
pub struct ResamplerSettings {
    /// Stage-1 (uniform, shifted Sobol) candidates per dimension.
    pub uniform_per_dim: usize,
    /// At least this many stage-1 candidates.
    pub min_uniform: usize,
    /// Stage-2 (mixture) candidates per dimension.
    pub mixture_per_dim: usize,
    /// At least this many stage-2 candidates.
    pub min_mixture: usize,
    /// Nelder–Mead evaluations per dimension spent polishing the best stage-1 point or
    /// centre into the mode estimate that anchors the mixture.
    pub polish_per_dim: usize,
    /// Share δ of the uniform component in the stage-2 mixture (bounds weights by p/δ).
    pub defensive_share: f64,
    /// Standard deviations of the Gaussian components, each used around every centre.
    pub widths: Vec<f64>,
    /// Stage-1 candidates resampled (∝ weight) as extra centres.
    pub resampled_centres: usize,
    /// Kernel steps applied to each draw.
    pub move_steps: usize,
}

impl Default for ResamplerSettings {
    /// Sizes chosen so that at n = 100, d = 4 (10 GP samples × 9 sigma points per
    /// candidate) the set costs about 390 acquisition evaluations; the chi-square tests in
    /// this module pass with these values.
    fn default() -> Self {
        Self {
            uniform_per_dim: 32,
            min_uniform: 64,
            mixture_per_dim: 48,
            min_mixture: 128,
            polish_per_dim: 16,
            defensive_share: 0.2,
            widths: vec![0.1, 0.03, 0.01],
            resampled_centres: 8,
            move_steps: 10,
        }
    }
}

/// A weighted candidate set representing p, built once per fitted model and shared by every
/// draw from it.
#[derive(Debug, Clone)]
pub struct ImportanceResampler {
    dim: usize,
    /// Candidates (`n × d`, row-major), all inside the cube.
    candidates: Vec<f64>,
    /// ln p at each candidate (the move steps start from it).
    log_values: Vec<f64>,
    /// ln q, the density of the proposal each candidate was drawn from (0 for stage 1).
    log_proposal: Vec<f64>,
    /// How many leading candidates are stage-1 (uniform) points.
    n_uniform: usize,
    /// Cumulative normalized weights, last entry 1.
    cumulative: Vec<f64>,
    /// The best point seen while building (polished): an estimate of the mode of p.
    mode: Vec<f64>,
    /// Effective sample size (Σw)²/Σw² of the set, a diagnostic.
    effective_size: f64,
    /// The effective sample size when the set was built (kept through reweighting).
    built_effective_size: f64,
    move_steps: usize,
}

impl ImportanceResampler {
    /// Builds the weighted set for `target`. `centres` are points where p is believed to be
    /// large (the best observed points, the incumbent). The best of them and of the stage-1
    /// points is polished by Nelder–Mead into a mode estimate ([`Self::mode`]), which centres
    /// the mixture too. Fails if p is zero at every candidate.
    pub fn build(
        target: &mut dyn LogTarget,
        centres: &[Vec<f64>],
        settings: &ResamplerSettings,
        rng: &mut EngineRng,
    ) -> Result<Self, EngineError> {
        let dim = target.dim();
        let n_uniform = (settings.uniform_per_dim * dim).max(settings.min_uniform).max(1);
        let n_mixture = (settings.mixture_per_dim * dim).max(settings.min_mixture);
        let delta = settings.defensive_share.clamp(1e-3, 1.0);

        // Stage 1: proposal U[0,1]^d (density 1), so the weight is p itself.
        let uniform = super::greedy::shifted_sobol(dim, n_uniform, rng);
        let mut uniform_logs = vec![0.0; n_uniform];
        target.log_values(&uniform, &mut uniform_logs);

        // The mode estimate: the best stage-1 point or centre, polished.
        let mut mixture_centres: Vec<Vec<f64>> = centres
            .iter()
            .filter(|c| c.len() == dim)
            .map(|c| c.iter().map(|v| v.clamp(0.0, 1.0)).collect())
            .collect();
        let flat_centres: Vec<f64> = mixture_centres.iter().flatten().copied().collect();
        let mut centre_logs = vec![0.0; mixture_centres.len()];
        target.log_values(&flat_centres, &mut centre_logs);
        let (mut mode, mut mode_log) = (uniform[..dim].to_vec(), uniform_logs[0]);
        let seen = uniform.chunks_exact(dim).zip(&uniform_logs);
        for (point, &log_value) in seen.chain(mixture_centres.iter().map(Vec::as_slice).zip(&centre_logs)) {
            if log_value > mode_log {
                mode = point.to_vec();
                mode_log = log_value;
            }
        }
        let polish_budget = settings.polish_per_dim * dim;
        if mode_log > f64::NEG_INFINITY && polish_budget > dim + 2 {
            let polished = super::nelder_mead::maximize(target, &mode, mode_log, 0.02, polish_budget);
            if polished.log_value > mode_log {
                mode = polished.point;
            }
        }

        // Stage 2 centres: the mode, the caller's centres, and stage-1 points resampled ∝ p.
        mixture_centres.insert(0, mode.clone());
        if let Some(cumulative) = cumulative_weights(&uniform_logs) {
            for _ in 0..settings.resampled_centres {
                let idx = pick(&cumulative, rng);
                mixture_centres.push(uniform[idx * dim..(idx + 1) * dim].to_vec());
            }
        }
        let components: Vec<(usize, f64)> = (0..mixture_centres.len())
            .flat_map(|c| settings.widths.iter().map(move |&w| (c, w)))
            .filter(|(_, w)| *w > 0.0)
            .collect();

        let mut mixture = Vec::with_capacity(n_mixture * dim);
        let mut mixture_log_q = Vec::with_capacity(n_mixture);
        let mut point = vec![0.0; dim];
        for _ in 0..n_mixture {
            if components.is_empty() || rng.random::<f64>() < delta {
                for slot in point.iter_mut() {
                    *slot = rng.random::<f64>();
                }
            } else {
                let (centre, width) = components[rng.random_range(0..components.len())];
                for (slot, &c) in point.iter_mut().zip(&mixture_centres[centre]) {
                    let noise: f64 = StandardNormal.sample(rng);
                    *slot = c + width * noise;
                }
            }
            // Draws outside the cube have p = 0: they count as draws (the weights stay
            // unbiased) but are dropped instead of evaluated.
            if in_unit_cube(&point) {
                mixture_log_q.push(log_mixture_density(&point, delta, &mixture_centres, &components));
                mixture.extend_from_slice(&point);
            }
        }
        let mut mixture_logs = vec![0.0; mixture_log_q.len()];
        target.log_values(&mixture, &mut mixture_logs);

        // Each stage is an unbiased importance sample of p (E_q[p/q] = Z); pooling them with
        // their own weights stays a consistent weighted sample of p.
        let mut candidates = uniform;
        candidates.extend_from_slice(&mixture);
        let mut log_values = uniform_logs.clone();
        log_values.extend_from_slice(&mixture_logs);
        let mut log_proposal = vec![0.0; n_uniform];
        log_proposal.extend_from_slice(&mixture_log_q);
        let mut built =
            Self::weighted(dim, candidates, log_values, log_proposal, n_uniform, mode, settings.move_steps)?;
        built.built_effective_size = built.effective_size;
        Ok(built)
    }

    /// The set with weights p/q from its candidates' target and proposal log densities.
    fn weighted(
        dim: usize,
        candidates: Vec<f64>,
        log_values: Vec<f64>,
        log_proposal: Vec<f64>,
        n_uniform: usize,
        mode: Vec<f64>,
        move_steps: usize,
    ) -> Result<Self, EngineError> {
        let log_weights: Vec<f64> = log_values.iter().zip(&log_proposal).map(|(lp, lq)| lp - lq).collect();
        let cumulative = cumulative_weights(&log_weights).ok_or_else(|| {
            EngineError::Numerical("the Boltzmann density is zero at every candidate".into())
        })?;
        let max = log_weights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (sum, sum_sq) =
            log_weights.iter().map(|lw| (lw - max).exp()).fold((0.0, 0.0), |(s, s2), w| (s + w, s2 + w * w));
        Ok(Self {
            dim,
            candidates,
            log_values,
            log_proposal,
            n_uniform,
            cumulative,
            mode,
            effective_size: sum * sum / sum_sq,
            built_effective_size: f64::NAN,
            move_steps,
        })
    }

    /// The same candidates weighted for another target p′ whose ln p′ at each candidate is
    /// `log_values`: still an importance sample of p′, because the weights p′/q use the
    /// proposal each candidate was actually drawn from (the uniform component keeps them
    /// bounded). This is how a model conditioned on one more report re-scores its parent's
    /// set instead of building one. The mode estimate becomes the best candidate.
    pub fn reweighted(&self, log_values: Vec<f64>) -> Result<Self, EngineError> {
        if log_values.len() != self.len() {
            return Err(EngineError::DimensionMismatch { expected: self.len(), got: log_values.len() });
        }
        let best = log_values.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i);
        let mode = self.candidates[best * self.dim..(best + 1) * self.dim].to_vec();
        let mut reweighted = Self::weighted(
            self.dim,
            self.candidates.clone(),
            log_values,
            self.log_proposal.clone(),
            self.n_uniform,
            mode,
            self.move_steps,
        )?;
        reweighted.built_effective_size = self.built_effective_size;
        Ok(reweighted)
    }

    /// The effective sample size the set had for the density it was built for.
    pub fn built_effective_size(&self) -> f64 {
        self.built_effective_size
    }

    /// The candidates (`len × d`, row-major); the first [`Self::n_uniform`] are uniform.
    pub fn candidates(&self) -> &[f64] {
        &self.candidates
    }

    /// ln p at each candidate.
    pub fn log_values(&self) -> &[f64] {
        &self.log_values
    }

    /// How many leading candidates are the uniform stage-1 points.
    pub fn n_uniform(&self) -> usize {
        self.n_uniform
    }

    /// Number of candidates in the set.
    pub fn len(&self) -> usize {
        self.log_values.len()
    }

    /// Whether the set is empty (never, once built).
    pub fn is_empty(&self) -> bool {
        self.log_values.is_empty()
    }

    /// The polished best point seen while building: an estimate of the mode of p.
    pub fn mode(&self) -> &[f64] {
        &self.mode
    }

    /// Effective sample size (Σw)²/Σw² of the weighted set.
    pub fn effective_size(&self) -> f64 {
        self.effective_size
    }

    /// One draw from p restricted to outside the boxes of half-widths `radii` around
    /// `centres` (`k × d`): a candidate outside them picked ∝ weight, then moved by kernel
    /// steps of `target`, which the caller wraps in [`super::Excluding`] so moves into a box
    /// are rejected. If p is zero at every candidate outside them, an unrestricted draw.
    pub fn draw_excluding(
        &self,
        target: &mut dyn LogTarget,
        centres: &[f64],
        radii: &[f64],
        rng: &mut EngineRng,
    ) -> Vec<f64> {
        if centres.is_empty() {
            return self.draw(target, rng);
        }
        // Weights renormalized over the candidates outside the boxes from their log weights,
        // not from the set's normalized ones: under a sharp density those are exactly zero
        // beyond the few candidates near its mode, and when the boxes hold the mode (the
        // earlier draws went there) the restricted density would look empty and the draw
        // would land inside a box.
        let log_weights: Vec<f64> = self
            .log_values
            .iter()
            .zip(&self.log_proposal)
            .zip(self.candidates.chunks_exact(self.dim))
            .map(
                |((lp, lq), point)| {
                    if super::excluded(centres, radii, point) {
                        f64::NEG_INFINITY
                    } else {
                        lp - lq
                    }
                },
            )
            .collect();
        match cumulative_weights(&log_weights) {
            Some(restricted) => self.move_from(pick(&restricted, rng), target, rng),
            // p is zero at every candidate outside the boxes.
            None => self.draw(target, rng),
        }
    }

    /// One draw from p: a candidate picked ∝ weight, then moved by the kernel steps.
    /// Repeated calls give independent draws given the set.
    pub fn draw(&self, target: &mut dyn LogTarget, rng: &mut EngineRng) -> Vec<f64> {
        let idx = pick(&self.cumulative, rng);
        self.move_from(idx, target, rng)
    }

    fn move_from(&self, idx: usize, target: &mut dyn LogTarget, rng: &mut EngineRng) -> Vec<f64> {
        let mut state = self.candidates[idx * self.dim..(idx + 1) * self.dim].to_vec();
        let mut log_value = self.log_values[idx];
        let mut scratch = vec![0.0; self.dim];
        for _ in 0..self.move_steps {
            kernel_step(target, &mut state, &mut log_value, &mut scratch, rng);
        }
        state
    }
}

/// ln q(x) of the stage-2 mixture δ·U + (1 − δ)/J·Σ_j N(c_j, w_j² I) (untruncated Gaussians:
/// draws outside the cube are discarded after being counted, which keeps p/q exact).
fn log_mixture_density(point: &[f64], delta: f64, centres: &[Vec<f64>], components: &[(usize, f64)]) -> f64 {
    if components.is_empty() {
        return 0.0;
    }
    let dim = point.len() as f64;
    let mut terms: Vec<f64> = Vec::with_capacity(components.len() + 1);
    terms.push(delta.ln());
    let log_share = (1.0 - delta).ln() - (components.len() as f64).ln();
    for &(centre, width) in components {
        let d2: f64 = point.iter().zip(&centres[centre]).map(|(a, b)| (a - b) * (a - b)).sum();
        terms.push(
            log_share
                - 0.5 * d2 / (width * width)
                - dim * (width.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln()),
        );
    }
    let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    max + terms.iter().map(|t| (t - max).exp()).sum::<f64>().ln()
}

/// Effective sample size (Σw)²/Σw² of weights w_i = exp(β·ℓ_i) (−∞ and NaN count as 0).
pub fn tempered_effective_size(log_values: &[f64], beta: f64) -> f64 {
    let max = log_values.iter().copied().filter(|v| !v.is_nan()).fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return 0.0;
    }
    let (sum, sum_sq) = log_values
        .iter()
        .filter(|v| !v.is_nan())
        .map(|l| (beta * (l - max)).exp())
        .fold((0.0, 0.0), |(s, s2), w| (s + w, s2 + w * w));
    sum * sum / sum_sq
}

/// The smallest β ≥ `min_beta` at which the weights exp(β·ℓ_i) over the candidates, whose
/// log acquisitions are `log_values`, have an effective sample size of at most
/// `share`·m (m = `log_values.len()`). The ESS of a tempered distribution falls
/// monotonically with β (it is exp of its Rényi-2 entropy, 2F(β) − F(2β) with F the convex
/// log partition function), so bisection on ln β finds it. Capped at `min_beta`·10⁶ (ties at
/// the top can keep the ESS above any target); `min_beta` if no value is finite.
pub fn adaptive_beta(log_values: &[f64], share: f64, min_beta: f64) -> f64 {
    let target = (share * log_values.len() as f64).max(1.0);
    if tempered_effective_size(log_values, min_beta) <= target {
        return min_beta;
    }
    let (mut lo, mut hi) = (min_beta.ln(), min_beta.ln() + 6.0 * std::f64::consts::LN_10);
    if tempered_effective_size(log_values, hi.exp()) > target {
        return hi.exp();
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if tempered_effective_size(log_values, mid.exp()) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    hi.exp()
}

/// Normalized cumulative weights from log weights, or `None` if every weight is zero.
fn cumulative_weights(log_weights: &[f64]) -> Option<Vec<f64>> {
    let max = log_weights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return None;
    }
    let mut running = 0.0;
    let mut cumulative: Vec<f64> = log_weights
        .iter()
        .map(|lw| {
            running += if lw.is_nan() { 0.0 } else { (lw - max).exp() };
            running
        })
        .collect();
    let total = running;
    for c in cumulative.iter_mut() {
        *c /= total;
    }
    Some(cumulative)
}

/// An index drawn with probability ∝ its weight, by binary search in `cumulative`.
fn pick(cumulative: &[f64], rng: &mut EngineRng) -> usize {
    let u: f64 = rng.random();
    cumulative.partition_point(|&c| c <= u).min(cumulative.len() - 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::selection::greedy::{self, GreedySettings};
    use crate::selection::{Excluding, FnTarget};
    use rand::SeedableRng;

    #[test]
    fn the_tempered_effective_size_has_its_closed_form_and_falls_with_beta() {
        // k candidates at ℓ = 0 and m − k at ℓ = −1: ESS(β) = (k + (m−k)e^{−β})² / (k + (m−k)e^{−2β}).
        let (m, k) = (128usize, 4usize);
        let logs: Vec<f64> = (0..m).map(|i| if i < k { 0.0 } else { -1.0 }).collect();
        let closed = |beta: f64| {
            let (kf, rest) = (k as f64, (m - k) as f64);
            (kf + rest * (-beta).exp()).powi(2) / (kf + rest * (-2.0 * beta).exp())
        };
        let mut previous = f64::INFINITY;
        for beta in [0.0, 0.5, 1.0, 2.0, 5.0, 20.0] {
            let ess = tempered_effective_size(&logs, beta);
            assert!((ess - closed(beta)).abs() < 1e-9 * closed(beta), "β = {beta}");
            assert!(ess <= previous);
            previous = ess;
        }
        assert!((tempered_effective_size(&logs, 0.0) - m as f64).abs() < 1e-9);
        // −∞ entries carry no weight; all −∞ means nothing to sample.
        assert!((tempered_effective_size(&[0.0, f64::NEG_INFINITY], 1.0) - 1.0).abs() < 1e-12);
        assert_eq!(tempered_effective_size(&[f64::NEG_INFINITY; 3], 1.0), 0.0);
    }

    #[test]
    fn adaptive_beta_hits_the_target_share_and_never_goes_below_its_floor() {
        let (m, k) = (128usize, 4usize);
        let logs: Vec<f64> = (0..m).map(|i| if i < k { 0.0 } else { -1.0 }).collect();
        // At β = 1 the ESS is ≈ 89 of 128: far more than 5%; the answer sits at 6.4.
        let beta = adaptive_beta(&logs, 0.05, 1.0);
        let ess = tempered_effective_size(&logs, beta);
        assert!(beta > 1.0 && (ess - 6.4).abs() < 1e-6, "β = {beta}, ESS = {ess}");
        // A landscape already sharper than the target keeps the floor.
        let sharp: Vec<f64> = (0..m).map(|i| if i == 0 { 0.0 } else { -30.0 }).collect();
        assert_eq!(adaptive_beta(&sharp, 0.05, 1.0), 1.0);
        // Ties at the top (k = 10 > 6.4) cannot be split: the cap is returned.
        let tied: Vec<f64> = (0..m).map(|i| if i < 10 { 0.0 } else { -1.0 }).collect();
        assert!((adaptive_beta(&tied, 0.05, 1.0) - 1e6).abs() < 1e-3);
    }

    /// An EI-like landscape on [0, 1]: a narrow peak, a broad bump and a small floor.
    fn acquisition_1d(x: f64) -> f64 {
        1.5 * (-(x - 0.3).powi(2) / (2.0 * 0.02f64.powi(2))).exp()
            + 0.5 * (-(x - 0.75).powi(2) / (2.0 * 0.1f64.powi(2))).exp()
            + 0.02
    }

    /// A 2-D landscape: a narrow elongated peak and a broad bump.
    fn acquisition_2d(x: &[f64]) -> f64 {
        let narrow = (-(x[0] - 0.2).powi(2) / (2.0 * 0.03f64.powi(2))
            - (x[1] - 0.7).powi(2) / (2.0 * 0.06f64.powi(2)))
        .exp();
        let broad = 0.3 * (-((x[0] - 0.7).powi(2) + (x[1] - 0.3).powi(2)) / (2.0 * 0.15f64.powi(2))).exp();
        narrow + broad + 0.01
    }

    /// Exact probabilities of `bins` equal bins per axis under p ∝ density, by a fine
    /// midpoint rule (independent of both samplers).
    fn exact_bin_probabilities(dim: usize, bins: usize, density: &dyn Fn(&[f64]) -> f64) -> Vec<f64> {
        let fine: usize = if dim == 1 { 20_000 } else { 400 };
        let mut mass = vec![0.0; bins.pow(dim as u32)];
        let mut point = vec![0.0; dim];
        for cell in 0..fine.pow(dim as u32) {
            let mut rest = cell;
            let mut bin = 0;
            for coordinate in point.iter_mut() {
                let i = rest % fine;
                rest /= fine;
                *coordinate = (i as f64 + 0.5) / fine as f64;
                bin = bin * bins + i * bins / fine;
            }
            mass[bin] += density(&point);
        }
        let total: f64 = mass.iter().sum();
        mass.iter().map(|m| m / total).collect()
    }

    fn bin_of(point: &[f64], bins: usize) -> usize {
        point.iter().fold(0, |bin, &v| bin * bins + ((v * bins as f64) as usize).min(bins - 1))
    }

    /// Pearson's chi-square statistic of `draws` against `probabilities`.
    fn chi_square(draws: &[Vec<f64>], bins: usize, probabilities: &[f64]) -> f64 {
        let mut counts = vec![0usize; probabilities.len()];
        for draw in draws {
            counts[bin_of(draw, bins)] += 1;
        }
        let n = draws.len() as f64;
        counts.iter().zip(probabilities).map(|(&c, &p)| (c as f64 - n * p).powi(2) / (n * p)).sum()
    }

    // Critical values of the chi-square distribution at p = 0.001 (tables): 19 dof and 63
    // dof (an 8 × 8 grid).
    const CHI2_19_DOF_999: f64 = 43.82;
    const CHI2_63_DOF_999: f64 = 103.44;

    fn greedy_start(target: &mut dyn LogTarget, rng: &mut EngineRng) -> Vec<f64> {
        let settings = GreedySettings { evaluations_per_dim: 300, ..GreedySettings::default() };
        greedy::maximize(target, &[], &settings, rng).unwrap().point
    }

    fn paper_draws(dim: usize, density: fn(&[f64]) -> f64, n_draws: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut target = FnTarget::new(dim, |x: &[f64]| density(x).ln());
        let mut rng = EngineRng::seed_from_u64(seed);
        let start = greedy_start(&mut target, &mut rng);
        (0..n_draws)
            .map(|_| metropolis_hastings_draw(&mut target, &start, PAPER_STEPS_PER_DIM * dim, &mut rng))
            .collect()
    }

    /// One draw per freshly built set: the marginal law of a draw, which is what each
    /// Suggest after a refit sees.
    fn resampler_draws(dim: usize, density: fn(&[f64]) -> f64, n_draws: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut target = FnTarget::new(dim, |x: &[f64]| density(x).ln());
        let mut rng = EngineRng::seed_from_u64(seed);
        let start = greedy_start(&mut target, &mut rng);
        let settings = ResamplerSettings::default();
        (0..n_draws)
            .map(|_| {
                let set = ImportanceResampler::build(
                    &mut target,
                    std::slice::from_ref(&start),
                    &settings,
                    &mut rng,
                )
                .unwrap();
                set.draw(&mut target, &mut rng)
            })
            .collect()
    }

    fn density_1d(x: &[f64]) -> f64 {
        acquisition_1d(x[0])
    }

    #[test]
    #[cfg_attr(debug_assertions, ignore = "2M density evaluations; run with --release")]
    fn paper_sampler_matches_the_exact_density_in_1d() {
        let probabilities = exact_bin_probabilities(1, 20, &density_1d);
        let draws = paper_draws(1, density_1d, 3000, 1);
        let statistic = chi_square(&draws, 20, &probabilities);
        eprintln!("chi-square {statistic:.1}");
        assert!(statistic < CHI2_19_DOF_999, "chi-square {statistic}");
    }

    #[test]
    fn resampler_matches_the_exact_density_in_1d() {
        let probabilities = exact_bin_probabilities(1, 20, &density_1d);
        let draws = resampler_draws(1, density_1d, 3000, 2);
        let statistic = chi_square(&draws, 20, &probabilities);
        eprintln!("chi-square {statistic:.1}");
        assert!(statistic < CHI2_19_DOF_999, "chi-square {statistic}");
    }

    #[test]
    #[cfg_attr(debug_assertions, ignore = "6M density evaluations; run with --release")]
    fn paper_sampler_matches_the_exact_density_in_2d() {
        let probabilities = exact_bin_probabilities(2, 8, &acquisition_2d);
        let draws = paper_draws(2, acquisition_2d, 3000, 3);
        let statistic = chi_square(&draws, 8, &probabilities);
        eprintln!("chi-square {statistic:.1}");
        assert!(statistic < CHI2_63_DOF_999, "chi-square {statistic}");
    }

    #[test]
    fn resampler_matches_the_exact_density_in_2d() {
        let probabilities = exact_bin_probabilities(2, 8, &acquisition_2d);
        let draws = resampler_draws(2, acquisition_2d, 3000, 4);
        let statistic = chi_square(&draws, 8, &probabilities);
        eprintln!("chi-square {statistic:.1}");
        assert!(statistic < CHI2_63_DOF_999, "chi-square {statistic}");
    }

    /// A 4-D landscape whose marginals have closed forms: two axis-aligned Gaussian bumps
    /// (a narrow one and a broad one) on a uniform floor.
    const BUMPS_4D: [(f64, [f64; 4], f64); 2] =
        [(1.0, [0.2, 0.7, 0.4, 0.85], 0.03), (0.3, [0.65, 0.3, 0.5, 0.2], 0.12)];
    const FLOOR_4D: f64 = 0.02;

    fn acquisition_4d(x: &[f64]) -> f64 {
        BUMPS_4D
            .iter()
            .map(|(height, centre, width)| {
                height
                    * x.iter()
                        .zip(centre)
                        .map(|(v, c)| (-(v - c).powi(2) / (2.0 * width * width)).exp())
                        .product::<f64>()
            })
            .sum::<f64>()
            + FLOOR_4D
    }

    /// ∫₀¹ exp(−(v − c)²/(2w²)) dv.
    fn bump_mass(c: f64, w: f64) -> f64 {
        let cdf = |t: f64| 0.5 * libm::erfc(-(t - c) / (w * std::f64::consts::SQRT_2));
        w * (2.0 * std::f64::consts::PI).sqrt() * (cdf(1.0) - cdf(0.0))
    }

    /// Exact probabilities of `bins` equal bins of coordinate `axis` under p ∝ acquisition_4d:
    /// the other coordinates integrate out in closed form, the kept one by a fine midpoint rule.
    fn exact_marginal_4d(axis: usize, bins: usize) -> Vec<f64> {
        let fine = 20_000;
        let mut mass = vec![0.0; bins];
        for i in 0..fine {
            let t = (i as f64 + 0.5) / fine as f64;
            let density: f64 = BUMPS_4D
                .iter()
                .map(|(height, centre, width)| {
                    let others: f64 =
                        (0..4).filter(|&j| j != axis).map(|j| bump_mass(centre[j], *width)).product();
                    height * (-(t - centre[axis]).powi(2) / (2.0 * width * width)).exp() * others
                })
                .sum::<f64>()
                + FLOOR_4D;
            mass[i * bins / fine] += density;
        }
        let total: f64 = mass.iter().sum();
        mass.iter().map(|m| m / total).collect()
    }

    #[test]
    #[cfg_attr(debug_assertions, ignore = "1.5M density evaluations; run with --release")]
    fn resampler_matches_the_exact_marginals_in_4d() {
        // At d = 4 the set sizes are set by the per-dimension counts, not the minimums.
        let draws = resampler_draws(4, acquisition_4d, 3000, 10);
        for axis in 0..4 {
            let marginal: Vec<Vec<f64>> = draws.iter().map(|d| vec![d[axis]]).collect();
            let statistic = chi_square(&marginal, 10, &exact_marginal_4d(axis, 10));
            eprintln!("axis {axis}: chi-square {statistic:.1}");
            // 9 dof at p = 0.001 / 4 (Bonferroni over the four axes): 30.4.
            assert!(statistic < 30.4, "axis {axis}: chi-square {statistic}");
        }
    }

    #[test]
    fn the_chi_square_check_rejects_a_wrong_density() {
        // Draws from p² instead of p must fail the same test, or the tests above prove
        // nothing.
        fn squared(x: &[f64]) -> f64 {
            acquisition_1d(x[0]).powi(2)
        }
        let probabilities = exact_bin_probabilities(1, 20, &density_1d);
        let draws = resampler_draws(1, squared, 3000, 5);
        assert!(chi_square(&draws, 20, &probabilities) > CHI2_19_DOF_999);
    }

    #[test]
    fn draws_from_one_set_are_distinct_and_inside_the_cube() {
        let mut target = FnTarget::new(2, |x: &[f64]| acquisition_2d(x).ln());
        let mut rng = EngineRng::seed_from_u64(6);
        let set = ImportanceResampler::build(
            &mut target,
            &[vec![0.2, 0.7]],
            &ResamplerSettings::default(),
            &mut rng,
        )
        .unwrap();
        assert!(set.effective_size() > 20.0, "effective size {}", set.effective_size());
        let draws: Vec<Vec<f64>> = (0..8).map(|_| set.draw(&mut target, &mut rng)).collect();
        for (i, a) in draws.iter().enumerate() {
            assert!(in_unit_cube(a));
            for b in &draws[..i] {
                assert_ne!(a, b);
            }
        }
    }

    #[test]
    fn tiny_log_densities_do_not_stall_the_chain() {
        // p ∝ e^{-2000·(x − 0.6)²}·1e-400: every value underflows in linear space.
        let mut target = FnTarget::new(1, |x: &[f64]| -2000.0 * (x[0] - 0.6).powi(2) - 921.0);
        let mut rng = EngineRng::seed_from_u64(7);
        let draws: Vec<f64> =
            (0..200).map(|_| metropolis_hastings_draw(&mut target, &[0.1], 1000, &mut rng)[0]).collect();
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean - 0.6).abs() < 0.01, "mean {mean}");
    }

    #[test]
    fn restricted_draws_stay_outside_the_boxes_when_the_weight_outside_underflows() {
        // So sharp that every candidate outside the box has weight exp(−4000) or less next
        // to those at the mode: normalized over the whole set it is exactly zero.
        let log_density = |x: &[f64]| -1e7 * (x[0] - 0.3).powi(2);
        let mut target = FnTarget::new(1, log_density);
        let mut rng = EngineRng::seed_from_u64(11);
        let set =
            ImportanceResampler::build(&mut target, &[vec![0.3]], &ResamplerSettings::default(), &mut rng)
                .unwrap();
        let (centres, radii) = (vec![0.3], vec![0.02]);
        for _ in 0..20 {
            let mut restricted = FnTarget::new(1, log_density);
            let mut excluding = Excluding::with_radii(&mut restricted, centres.clone(), radii.clone());
            let draw = set.draw_excluding(&mut excluding, &centres, &radii, &mut rng);
            assert!((draw[0] - 0.3).abs() >= 0.02, "a draw inside the box: {draw:?}");
        }
    }

    #[test]
    fn a_density_that_is_zero_everywhere_is_an_error() {
        let mut target = FnTarget::new(1, |_: &[f64]| f64::NEG_INFINITY);
        let mut rng = EngineRng::seed_from_u64(8);
        assert!(
            ImportanceResampler::build(&mut target, &[], &ResamplerSettings::default(), &mut rng).is_err()
        );
    }
}
