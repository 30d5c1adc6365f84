//! The recommendation off the trials: the untried point next to the best trial that the
//! model of g is pessimistically surest of.
//!
//! The robust incumbent is the trial with the least ĝ + κ·s. Trials are where the search
//! happened to look, not where the robust optimum is: a trial on the flank of a ridge leaves
//! the model's better point a fraction of the noise ball away untried. This searches the
//! incumbent's noise ball (±[`MODEL_OPTIMUM_RADIUS_SDS`]·σ per axis, bounded Nelder–Mead on
//! the same rule) and answers with the point it finds when that point beats the incumbent,
//! and so every trial, by the rule. The ball is what keeps the answer where the trial's own
//! evaluations support the model: searched over the whole cube, the pessimism κ·s alone did
//! not, because s is not trustworthy far from the data (docs/quality.md). κ = 0 would let
//! the mean alone move the answer, so the search needs κ > 0.

use super::{nelder_mead, LogTarget};
use crate::acquisition::{
    quadrature_gap, support_gap, unscented_outcome, unscented_spread, AcquisitionWorkspace,
    UnscentedTransform,
};
use crate::posterior::Posterior;
use crate::EngineError;

/// Half-width of the box the search stays in, per axis, in standard deviations of that
/// axis's input noise: the trial's own noise ball, where the trial's evaluations support the
/// model. Measured on the quick suite (docs/quality.md): unbounded, the search improved the
/// final answers but early in a study it moved 3–50σ away onto cliffs the model had not
/// seen (push4 g 0.4 → 10.9 at 40 evaluations); every move of more than 2σ scored worse on
/// average there.
pub const MODEL_OPTIMUM_RADIUS_SDS: f64 = 2.0;

/// Edge of the search's first simplex, as a share of the box's width.
pub const MODEL_OPTIMUM_STEP: f64 = 0.25;

/// Rule evaluations per input dimension the search may spend. Each costs one ĝ and s_g (a
/// joint prediction at every sigma point for every hyperparameter sample). The server
/// computes the answer once per fit, and a SYNCHRONOUS Suggest waits for its fit's; with
/// 15·d the whole recommendation costs 0.7–0.9× a refit at n = 100, d = 4 (engine bench,
/// docs/performance.md), against 1.2–1.4× with 25·d.
pub const MODEL_OPTIMUM_EVALUATIONS_PER_DIM: usize = 15;

/// The most rule evaluations the search spends at any d: 15·d up to d = 16, so every
/// problem of the quality suite (d ≤ 4) searches as before. Each evaluation scores 2d + 1
/// sigma points and their joint covariance, so 15·d of them grow about as d⁴: at d = 60 the
/// uncapped search cost 127 s of CPU per fit, the capped one 32 s, and on the bench's data
/// neither found a point that beat the incumbent (docs/performance.md).
pub const MODEL_OPTIMUM_MAX_EVALUATIONS: usize = 240;

/// The search's budget of rule evaluations at dimension `dim`.
pub fn model_optimum_budget(dim: usize) -> usize {
    (MODEL_OPTIMUM_EVALUATIONS_PER_DIM * dim).min(MODEL_OPTIMUM_MAX_EVALUATIONS)
}

/// The recommendation's rule ĝ + κ·s, s = s_g, with the quadrature error e_q
/// ([`quadrature_gap`]) and the support error e_s ([`support_gap`]) in quadrature when on.
#[derive(Debug, Clone, Copy)]
pub struct RobustRule<'a> {
    /// The study's sigma-point rule, which gives ĝ and s_g.
    pub transform: &'a UnscentedTransform,
    /// The more accurate rule whose gap to `transform` is e_q, if the error term is on.
    pub reference: Option<&'a UnscentedTransform>,
    /// The trial (fitted dataset index) whose observation the support error e_s leaves out,
    /// if that term is on ([`support_gap`]).
    pub support_of: Option<usize>,
    /// κ ≥ 0.
    pub kappa: f64,
}

impl RobustRule<'_> {
    /// ĝ and s at each row of `points` (`m × d`, row-major).
    pub fn terms(
        &self,
        posterior: &dyn Posterior,
        points: &[f64],
        value: &mut [f64],
        spread: &mut [f64],
        workspace: &mut AcquisitionWorkspace,
    ) -> Result<(), EngineError> {
        unscented_outcome(posterior, self.transform, points, value, workspace)?;
        unscented_spread(posterior, self.transform, points, spread)?;
        if let Some(reference) = self.reference {
            let mut gap = vec![0.0; value.len()];
            quadrature_gap(posterior, self.transform, reference, points, &mut gap)?;
            for (s, e) in spread.iter_mut().zip(&gap) {
                *s = s.hypot(*e);
            }
        }
        if let Some(trial) = self.support_of {
            let dim = self.transform.dim();
            for ((s, point), g) in spread.iter_mut().zip(points.chunks_exact(dim)).zip(value.iter()) {
                *s = s.hypot(support_gap(posterior, self.transform, point, trial, *g)?);
            }
        }
        Ok(())
    }
}

/// An untried point and the rule's terms there.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelOptimum {
    /// The point, in the unit cube.
    pub point: Vec<f64>,
    /// ĝ there.
    pub value: f64,
    /// s there: s_g, with the quadrature error if the rule has it.
    pub std_dev: f64,
}

/// The minimizer of `rule` within `start`'s noise ball (a box of ±[`MODEL_OPTIMUM_RADIUS_SDS`]
/// σ_i per axis, `input_noise` = σ, clipped to the cube) found by a local search from
/// `start` (the trial the rule prefers, whose rule value is `start_score`), if it scores
/// strictly below `start_score`; `None` when the search found nothing better, when κ ≤ 0
/// (see the module doc) or when there is no input noise (no ball).
pub fn robust_model_optimum(
    posterior: &dyn Posterior,
    rule: &RobustRule<'_>,
    input_noise: &[f64],
    start: &[f64],
    start_score: f64,
) -> Result<Option<ModelOptimum>, EngineError> {
    let dim = start.len();
    if input_noise.len() != dim {
        return Err(EngineError::DimensionMismatch { expected: dim, got: input_noise.len() });
    }
    if !(rule.kappa > 0.0 && start_score.is_finite() && input_noise.iter().any(|s| *s > 0.0)) {
        return Ok(None);
    }
    // The search runs on u ∈ [0, 1]^d, mapped affinely onto the box (the polish clamps to
    // the unit cube); an axis without noise has a zero-width box and stays at the trial.
    let lower: Vec<f64> =
        start.iter().zip(input_noise).map(|(x, s)| (x - MODEL_OPTIMUM_RADIUS_SDS * s).max(0.0)).collect();
    let upper: Vec<f64> =
        start.iter().zip(input_noise).map(|(x, s)| (x + MODEL_OPTIMUM_RADIUS_SDS * s).min(1.0)).collect();
    let box_ = SearchBox { lower, upper };
    let start_u: Vec<f64> = (0..dim).map(|i| box_.share_of(i, start[i])).collect();
    // The search holds e_q at the trial's value: it changes little within one noise ball,
    // and the degree-5 cubature's 2d² + 1 points at every step would triple the search's
    // cost. The point found is then scored with its own e_q, and must win by that.
    // The support error e_s is held the same way (it needs a solve with K per step).
    let held_quadrature = match rule.reference {
        Some(reference) => {
            let mut gap = [0.0];
            quadrature_gap(posterior, rule.transform, reference, start, &mut gap)?;
            gap[0]
        }
        None => 0.0,
    };
    let held_support = match rule.support_of {
        Some(trial) => {
            let mut value = [0.0];
            unscented_outcome(
                posterior,
                rule.transform,
                start,
                &mut value,
                &mut AcquisitionWorkspace::default(),
            )?;
            support_gap(posterior, rule.transform, start, trial, value[0])?
        }
        None => 0.0,
    };
    let held_gap = held_quadrature.hypot(held_support);
    let mut target = RuleTarget {
        posterior,
        rule: RobustRule { reference: None, support_of: None, ..*rule },
        held_gap,
        box_: &box_,
        error: None,
        workspace: Default::default(),
    };
    let polished = nelder_mead::maximize(
        &mut target,
        &start_u,
        -start_score,
        MODEL_OPTIMUM_STEP,
        model_optimum_budget(dim),
    );
    if let Some(error) = target.error {
        return Err(error);
    }
    let point: Vec<f64> = polished.point.iter().enumerate().map(|(i, u)| box_.point_at(i, *u)).collect();
    let (mut value, mut std_dev) = ([0.0], [0.0]);
    rule.terms(posterior, &point, &mut value, &mut std_dev, &mut AcquisitionWorkspace::default())?;
    // A NaN score (nothing finite found) fails this too.
    let score = value[0] + rule.kappa * std_dev[0];
    if score.partial_cmp(&start_score) != Some(std::cmp::Ordering::Less) {
        return Ok(None);
    }
    Ok(Some(ModelOptimum { point, value: value[0], std_dev: std_dev[0] }))
}

/// The search box, per axis.
struct SearchBox {
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl SearchBox {
    fn share_of(&self, axis: usize, x: f64) -> f64 {
        let width = self.upper[axis] - self.lower[axis];
        if width > 0.0 {
            ((x - self.lower[axis]) / width).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    fn point_at(&self, axis: usize, u: f64) -> f64 {
        self.lower[axis] + u * (self.upper[axis] - self.lower[axis])
    }
}

/// −(ĝ + κ·s) as a log target on the box's unit coordinates, so that the maximizer
/// minimizes the rule.
struct RuleTarget<'a> {
    posterior: &'a dyn Posterior,
    rule: RobustRule<'a>,
    /// The quadrature and support errors held fixed over the search, added to s_g in
    /// quadrature.
    held_gap: f64,
    box_: &'a SearchBox,
    /// The first error of a rule evaluation (the point then scores −∞).
    error: Option<EngineError>,
    workspace: AcquisitionWorkspace,
}

impl LogTarget for RuleTarget<'_> {
    fn dim(&self) -> usize {
        self.rule.transform.dim()
    }

    fn log_values(&mut self, points: &[f64], out: &mut [f64]) {
        let dim = self.dim();
        let mapped: Vec<f64> = points
            .chunks_exact(dim)
            .flat_map(|u| u.iter().enumerate().map(|(i, v)| self.box_.point_at(i, *v)))
            .collect();
        let mut spread = vec![0.0; out.len()];
        match self.rule.terms(self.posterior, &mapped, out, &mut spread, &mut self.workspace) {
            Ok(()) => {
                for (slot, s) in out.iter_mut().zip(&spread) {
                    let score = *slot + self.rule.kappa * s.hypot(self.held_gap);
                    *slot = if score.is_finite() { -score } else { f64::NEG_INFINITY };
                }
            }
            Err(error) => {
                out.fill(f64::NEG_INFINITY);
                self.error.get_or_insert(error);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acquisition::testing::QuadraticPosterior;
    use crate::config::UnscentedVariant;

    /// μ_s(x) = offset_s + slope·x + c·|x|² with a constant variance: s_g is the same
    /// everywhere, so the rule's minimizer is ĝ's, and on a quadratic the 9-point rule's ĝ is
    /// μ at the centre plus a constant (c·Σ_i σ_i², exact to degree 3): the bowl's bottom
    /// −slope/(2c), known in closed form.
    fn bowl() -> QuadraticPosterior {
        QuadraticPosterior {
            dim: 2,
            offsets: vec![0.0, 0.3],
            slope: vec![-0.9, -1.3],
            curvature: 1.0,
            variances: vec![0.04, 0.09],
        }
    }

    const NOISE: [f64; 2] = [0.02, 0.02];

    fn transform() -> UnscentedTransform {
        UnscentedTransform::new(&[0.02, 0.02], 1.0, 0.0, UnscentedVariant::Paper).expect("transform")
    }

    fn rule(transform: &UnscentedTransform, kappa: f64) -> RobustRule<'_> {
        RobustRule { transform, reference: None, support_of: None, kappa }
    }

    /// The search from `start` with κ and per-axis noise, scored from the start's own rule value.
    fn search(
        posterior: &QuadraticPosterior,
        kappa: f64,
        noise: &[f64],
        start: &[f64],
    ) -> Result<Option<ModelOptimum>, EngineError> {
        robust_model_optimum(posterior, &rule(&transform(), kappa), noise, start, score(posterior, start))
    }

    fn score(posterior: &QuadraticPosterior, x: &[f64]) -> f64 {
        let (mut value, mut spread) = ([0.0], [0.0]);
        unscented_outcome(posterior, &transform(), x, &mut value, &mut AcquisitionWorkspace::default())
            .expect("ĝ");
        unscented_spread(posterior, &transform(), x, &mut spread).expect("s_g");
        value[0] + spread[0]
    }

    #[test]
    fn the_search_finds_the_bowls_bottom_next_to_the_incumbent() {
        let posterior = bowl();
        let start = [0.43, 0.68];
        let found =
            search(&posterior, 1.0, &NOISE, &start).expect("searched").expect("the bottom beats the start");
        let bottom = [0.45, 0.65];
        for (x, b) in found.point.iter().zip(bottom) {
            assert!((x - b).abs() < 2e-3, "found {:?}, bottom {bottom:?}", found.point);
        }
        // ĝ and s_g reported are the rule's terms at the point, in closed form: the mean of
        // the two samples' means at the centre plus c·Σσ², and the mixture's spread (the
        // fake's sigma points are uncorrelated, so each sample's Var G is v_s·Σw²).
        let mean_at = |x: &[f64]| (posterior.mean(0, x) + posterior.mean(1, x)) / 2.0;
        assert!((found.value - (mean_at(&found.point) + 2.0 * 0.02f64.powi(2))).abs() < 1e-9);
        let sum_sq: f64 = transform().point_weights().iter().map(|w| w * w).sum();
        let expected_spread = (0.5 * (0.04 + 0.09) * sum_sq + 0.15f64.powi(2)).sqrt();
        assert!((found.std_dev - expected_spread).abs() < 1e-9, "{} vs {expected_spread}", found.std_dev);
        assert!(found.value + found.std_dev < score(&posterior, &start));
    }

    #[test]
    fn nothing_is_recommended_off_the_trials_at_the_optimum_or_without_pessimism() {
        let posterior = bowl();
        let bottom = [0.45, 0.65];
        let at_bottom = search(&posterior, 1.0, &NOISE, &bottom).expect("searched");
        assert_eq!(at_bottom, None, "the incumbent is already the optimum");
        let start = [0.2, 0.2];
        let without = search(&posterior, 0.0, &NOISE, &start).expect("searched");
        assert_eq!(without, None, "κ = 0 must not search");
        let noiseless = search(&posterior, 1.0, &[0.0, 0.0], &start).expect("searched");
        assert_eq!(noiseless, None, "no input noise, no ball to search");
    }

    #[test]
    fn the_budget_is_fifteen_per_dimension_up_to_its_cap() {
        assert_eq!(model_optimum_budget(4), 60, "the quality suite's problems search as before");
        assert_eq!(model_optimum_budget(16), MODEL_OPTIMUM_MAX_EVALUATIONS);
        assert_eq!(model_optimum_budget(60), MODEL_OPTIMUM_MAX_EVALUATIONS, "capped at high d");
    }

    #[test]
    fn the_search_stays_in_the_trials_noise_ball() {
        // From (0.2, 0.2) the bottom (0.45, 0.65) is far outside ±2σ = ±0.04: the answer is
        // the ball's corner nearest to it, (0.24, 0.24), and no further.
        let posterior = bowl();
        let start = [0.2, 0.2];
        let found =
            search(&posterior, 1.0, &NOISE, &start).expect("searched").expect("the corner beats the start");
        for x in &found.point {
            assert!((x - 0.24).abs() < 1e-3, "found {:?}", found.point);
        }
    }
}
