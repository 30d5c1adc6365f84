//! The model-based strategies BO, UBO and UBO_BOLTZ (docs/design.md §4.12).
//!
//! All three fit the same GP ensemble ([`fit_ensemble`]) and differ in the acquisition, the
//! incumbent, the selection rule and the recommendation:
//!
//! | strategy  | acquisition          | incumbent ρ              | selection            | recommendation      |
//! |-----------|----------------------|--------------------------|----------------------|---------------------|
//! | BO        | EI_avg (no UT)       | min observed y           | greedy               | best observed       |
//! | UBO       | UEI                  | ρ̃ = ĝ(x̃)                 | greedy               | x̃                   |
//! | UBO_BOLTZ | UEI (EI without noise)| ρ̃ = ĝ(x̃)                | Boltzmann p ∝ A^β    | x̃                   |
//!
//! The first `initial_trials` trials (by trial index) are Sobol points; a call may straddle
//! the boundary. When the initial design is done but no observation has come back yet (all
//! trials still pending or failed), the model has nothing to stand on, so proposals continue
//! the Sobol sequence at the trial index (a documented fallback).
//!
//! Greedy strategies never hand out a point twice: pending points (and points chosen earlier
//! in the same call) are fantasized with the ensemble's mean, hyperparameters fixed
//! (Kriging believer, [`GpEnsemble::condition_on`]), the incumbent is lowered to the best
//! fantasy so EI vanishes at them, and the search excludes a [`MIN_SEPARATION`] box around
//! each of them. Boltzmann draws use no fantasies: k calls (or `count = k`)
//! get k independent draws from one fitted model.
//!
//! Work that every Suggest of one fit shares — the unscented incumbent, and for UBO_BOLTZ
//! the sampler's weighted candidate set and start point — is computed lazily, once, behind a
//! `OnceLock`, from a seed drawn at fit time: which concurrent call gets there first cannot
//! change the result.

use super::{
    Dataset, FittedModel, Observation, ProposalContext, Recommendation, RecommendationMethod, Strategy,
    WarmStart,
};
use crate::acquisition::{
    robust_choice, robust_choice_given, robust_choice_with_error, unscented_outcome, unscented_spread,
    AcquisitionWorkspace, AnswerErrors, EiAcquisition, UnscentedTransform,
};
use crate::config::{
    AcquisitionPolish, AlgorithmSettings, BoltzmannForm, BoltzmannSampler, StrategyKind, UnscentedVariant,
    ANSWER_CHECK_SUPPORT,
};
use crate::gp::{fit_ensemble, GpEnsemble, ModelSettings, QueryMoments};
use crate::rng::EngineRng;
use crate::selection::boltzmann::{self, ImportanceResampler, ResamplerSettings, PAPER_STEPS_PER_DIM};
use crate::selection::greedy::{self, GreedySettings};
use crate::selection::recommendation::{robust_model_optimum, ModelOptimum, RobustRule};
use crate::selection::{excluded, AcquisitionTarget, BoltzmannDensity, Excluding, LogTarget, TargetScale};
use crate::space::UnitPoint;
use crate::{sobol, EngineError};
use faer::MatRef;
use rand::{Rng, SeedableRng};
use std::sync::{Arc, OnceLock};

/// Greedy proposals keep at least this max-norm distance (unit-cube units) from pending
/// points and from each other. The Kriging-believer fantasy already makes EI vanish at a
/// pending point; this stops the search from settling a hair's breadth beside it when the
/// model is confident and the only EI left is a sliver next to its predicted minimum.
pub const MIN_SEPARATION: f64 = 0.005;

/// How the model-based strategies search and sample; defaults follow the paper where it
/// gives a number.
#[derive(Debug, Clone, PartialEq)]
pub struct SelectionSettings {
    /// Greedy maximization of BO and UBO (1200·d evaluations), also the start of the paper
    /// Boltzmann chain.
    pub greedy: GreedySettings,
    /// Steps per dimension of the paper sampler (1000).
    pub paper_steps_per_dim: usize,
    /// Sizes of the importance-resampling sampler.
    pub resampler: ResamplerSettings,
    /// How many of the best observed points anchor the greedy search and centre the
    /// resampler's mixture.
    pub anchors: usize,
    /// The authors' `force_jump` for greedy strategies (docs/design.md §4.8, implemented as
    /// that section recommends rather than as their buggy code): when the greedy pick repeats
    /// each of the last `force_jump` observations, a uniform random point is proposed
    /// instead. With input noise, UEI keeps a floor of w₀·(ρ̃ − μ(x̃)) > 0 at a sharp
    /// incumbent however often it is sampled, so without this the greedy search can replay
    /// one point for the rest of the study. `None` disables it.
    pub force_jump: Option<usize>,
}

impl Default for SelectionSettings {
    fn default() -> Self {
        Self {
            greedy: GreedySettings::default(),
            paper_steps_per_dim: PAPER_STEPS_PER_DIM,
            resampler: ResamplerSettings::default(),
            anchors: 5,
            force_jump: Some(3),
        }
    }
}

/// BO, UBO or UBO_BOLTZ, fully configured for one study.
#[derive(Debug, Clone)]
pub struct ModelStrategy {
    config: Arc<Config>,
}

/// What a strategy and every model it fits share.
#[derive(Debug)]
struct Config {
    kind: StrategyKind,
    dim: usize,
    settings: AlgorithmSettings,
    model: ModelSettings,
    selection: SelectionSettings,
    /// The sigma-point rule of UEI and ĝ (identity for BO and for studies without noise).
    transform: UnscentedTransform,
    /// The degree-5 cubature whose gap to `transform` estimates the recommendation's
    /// quadrature error (`recommendation_quadrature_error`), else `None`.
    reference: Option<UnscentedTransform>,
    /// Whether the recommendation's s includes the support error
    /// (`recommendation_support_error`, UBO strategies with input noise).
    support_error: bool,
    /// `answer_check_every` where it applies (UBO strategies with input noise), else 0.
    answer_check_every: u64,
}

impl ModelStrategy {
    /// The strategy `settings.strategy` (BO, UBO or UBO_BOLTZ) for a `dim`-dimensional study,
    /// with the default [`SelectionSettings`].
    pub fn new(settings: &AlgorithmSettings, dim: usize) -> Result<Self, EngineError> {
        Self::with_selection(settings, dim, SelectionSettings::default())
    }

    /// As [`Self::new`] with explicit search and sampling settings (benchmarks, tests).
    pub fn with_selection(
        settings: &AlgorithmSettings,
        dim: usize,
        selection: SelectionSettings,
    ) -> Result<Self, EngineError> {
        Self::with_model(settings, dim, ModelSettings::from_algorithm(settings), selection)
    }

    /// As [`Self::with_selection`] with explicit model settings (e.g. fewer MCMC sweeps).
    pub fn with_model(
        settings: &AlgorithmSettings,
        dim: usize,
        model: ModelSettings,
        mut selection: SelectionSettings,
    ) -> Result<Self, EngineError> {
        let kind = settings.strategy;
        // The gradient polish as BoTorch's `optimize_acqf` runs it: many restarts, each worth
        // a real share of the budget (10 starts, half the evaluations).
        if settings.acquisition_polish == AcquisitionPolish::Lbfgs {
            selection.greedy = GreedySettings {
                polish: AcquisitionPolish::Lbfgs,
                local_starts: 10,
                local_share: 0.5,
                ..selection.greedy
            };
        }
        if !matches!(kind, StrategyKind::Bo | StrategyKind::Ubo | StrategyKind::UboBoltz) {
            return Err(EngineError::InvalidSetting(format!(
                "{} is not a model-based strategy",
                kind.name()
            )));
        }
        if dim == 0 || dim > sobol::MAX_DIM {
            return Err(EngineError::InvalidSetting(format!(
                "model-based strategies support 1 to {} dimensions, got {dim}",
                sobol::MAX_DIM
            )));
        }
        if settings.input_noise.len() != dim {
            return Err(EngineError::DimensionMismatch { expected: dim, got: settings.input_noise.len() });
        }
        // BO ignores input noise: plain EI, best observed (docs/design.md §6.4, `default`).
        let transform = match kind {
            StrategyKind::Bo => {
                UnscentedTransform::identity(dim).with_categorical_blocks(settings.categorical_blocks.clone())
            }
            _ => UnscentedTransform::from_settings(settings)?,
        };
        // The exact integral has no quadrature error to estimate.
        let reference = match kind {
            StrategyKind::Ubo | StrategyKind::UboBoltz
                if settings.recommendation_quadrature_error
                    && settings.has_input_noise()
                    && settings.unscented_variant != UnscentedVariant::Exact =>
            {
                let cubature =
                    AlgorithmSettings { unscented_variant: UnscentedVariant::Cubature5, ..settings.clone() };
                Some(UnscentedTransform::from_settings(&cubature)?)
            }
            _ => None,
        };
        let support_error = matches!(kind, StrategyKind::Ubo | StrategyKind::UboBoltz)
            && settings.recommendation_support_error
            && settings.has_input_noise();
        let answer_check_every = match kind {
            StrategyKind::Ubo | StrategyKind::UboBoltz if settings.has_input_noise() => {
                u64::from(settings.answer_check_every)
            }
            _ => 0,
        };
        // Validate the model (e.g. EXACT without the squared-exponential kernel) and the
        // Boltzmann form now rather than at the first Suggest.
        model.validate(dim)?;
        BoltzmannDensity::from_settings(settings.boltzmann, settings.glie_schedule, 1, 1.0)?;
        Ok(Self {
            config: Arc::new(Config {
                kind,
                dim,
                settings: settings.clone(),
                model,
                selection,
                transform,
                reference,
                support_error,
                answer_check_every,
            }),
        })
    }
}

impl Strategy for ModelStrategy {
    fn kind(&self) -> StrategyKind {
        self.config.kind
    }

    fn fit(
        &self,
        data: &Dataset,
        warm_start: Option<&WarmStart>,
        rng: &mut EngineRng,
    ) -> Result<Arc<dyn FittedModel>, EngineError> {
        let dim = self.config.dim;
        if let Some(bad) = data.observations.iter().find(|o| o.x.0.len() != dim) {
            return Err(EngineError::DimensionMismatch { expected: dim, got: bad.x.0.len() });
        }
        let ensemble = if data.observations.is_empty() {
            None
        } else {
            Some(fit_ensemble(data, dim, &self.config.model, warm_start, rng)?)
        };
        let lazy_seed = rng.random();
        Ok(Arc::new(ModelFit::new(Arc::clone(&self.config), data.clone(), ensemble, lazy_seed)))
    }

    fn adopt(
        &self,
        data: &Dataset,
        warm: &WarmStart,
        rng: &mut EngineRng,
    ) -> Result<Option<Arc<dyn FittedModel>>, EngineError> {
        let dim = self.config.dim;
        if data.observations.is_empty() {
            return Ok(None);
        }
        if let Some(bad) = data.observations.iter().find(|o| o.x.0.len() != dim) {
            return Err(EngineError::DimensionMismatch { expected: dim, got: bad.x.0.len() });
        }
        let Some(ensemble) = GpEnsemble::from_warm_start(data, dim, &self.config.model, warm)? else {
            return Ok(None);
        };
        let lazy_seed = warm.model_seed.unwrap_or_else(|| rng.random());
        Ok(Some(Arc::new(ModelFit::new(Arc::clone(&self.config), data.clone(), Some(ensemble), lazy_seed))))
    }
}

/// A fitted BO/UBO/UBO_BOLTZ model: the ensemble plus lazily computed shared state.
struct ModelFit {
    config: Arc<Config>,
    data: Dataset,
    /// `None` when the dataset is empty (Sobol fallback).
    ensemble: Option<GpEnsemble>,
    /// Seeds the lazily built shared state, so it does not depend on which call builds it.
    lazy_seed: u64,
    incumbent: OnceLock<Option<Incumbent>>,
    /// The trial the recommendation names, when it differs in rule from the incumbent's.
    answer: OnceLock<Option<Incumbent>>,
    /// The untried point the recommendation may answer with (computed once, on demand).
    model_optimum: OnceLock<Option<ModelOptimum>>,
    /// [`FittedModel::recommend`]'s answer, computed once.
    recommendation: OnceLock<Option<Recommendation>>,
    /// The point of the recommendation of the fit this model was conditioned from (or of an
    /// earlier one), when that one had computed it: what an answer check re-queries until
    /// this model has its own. A BACKGROUND server conditions a fit on each new report right
    /// before the Suggest that uses it, so computing this model's recommendation there would
    /// put the untried-point search on one Suggest's path in every `answer_check_every`.
    inherited_answer: Option<UnitPoint>,
    boltzmann: OnceLock<Result<BoltzmannState, String>>,
    /// The parent's candidate set and its moments, when this model is the parent conditioned
    /// on more data and the parent was prepared (see [`FittedModel::prepare`]).
    inherited: Option<Arc<Inheritance>>,
    /// The ensemble's moments at the sigma points of the observed points, once prepared.
    observed_moments: OnceLock<Option<Arc<QueryMoments>>>,
    /// The inherited observed-point moments carried to this ensemble, which this model's own
    /// children extend by their new observations only.
    carried_observed: OnceLock<Arc<QueryMoments>>,
}

/// The sigma points of every centre of `centres` (`m × d`, row-major), consecutively: the
/// layout [`unscented_outcome`] and [`EiAcquisition::log_values_from_moments`] read.
fn sigma_rows(transform: &UnscentedTransform, centres: &[f64]) -> Vec<f64> {
    let dim = transform.dim();
    let per_centre = transform.n_points() * dim;
    let mut rows = vec![0.0; centres.len() / dim.max(1) * per_centre];
    for (centre, out) in centres.chunks_exact(dim).zip(rows.chunks_exact_mut(per_centre)) {
        transform.write_points(centre, out);
    }
    rows
}

/// A conditioned model re-scores its fit's candidate set only while the set's effective
/// sample size under the new density stays at least this share of what it was under the
/// fit's own; below it the set is rebuilt. One half: a set that has lost more than half its
/// effective candidates no longer represents the density the way a fresh one would. (Chosen
/// by the quick suite's michalewicz4 replays, BACKGROUND refits: always re-scoring was worse
/// than rebuilding there.)
const INHERITED_ESS_FLOOR: f64 = 0.5;

/// What a conditioned model takes from its parent's sampler state: the weighted candidate
/// set, and the GP moments at its sigma points, carried forward by
/// [`QueryMoments::extended`] so re-scoring the set costs O(n·|Q|) instead of a fresh
/// prediction at every sigma point.
struct Inheritance {
    /// The candidate set and the moments at its sigma points.
    candidates: Option<(ImportanceResampler, Arc<QueryMoments>)>,
    /// The parent's observed points and the moments at their sigma points, from which ĝ at
    /// every old observation follows in O(n) per point.
    observed: Option<(Vec<UnitPoint>, Arc<QueryMoments>)>,
}

/// The incumbent ρ and the recommended observation.
#[derive(Debug, Clone, Copy)]
struct Incumbent {
    index: usize,
    /// ρ: min observed y (BO) or ρ̃ = min ĝ over observed points (UBO strategies).
    value: f64,
    /// The model's value at the recommended point: μ̄ (BO) or ĝ (UBO).
    robust_value: f64,
    /// Its posterior standard deviation s_g (σ of the latent for BO).
    robust_std_dev: f64,
}

/// Shared Boltzmann-sampler state of one fit.
struct BoltzmannState {
    density: BoltzmannDensity,
    /// The greedy maximizer of the density (the paper chain's start).
    start: Vec<f64>,
    /// Half-widths of the box around a pending point or earlier draw in which a draw is
    /// redrawn (empty: draws are independent, as in the paper).
    separation: Vec<f64>,
    /// The weighted candidate set (importance resampling only).
    resampler: Option<ImportanceResampler>,
    /// The ensemble's moments at the candidates' sigma points, once someone prepared them
    /// (for conditioned children to inherit).
    moments: OnceLock<Option<Arc<QueryMoments>>>,
}

/// Lazily built state uses its own streams, derived from the fit-time seed.
#[derive(Clone, Copy)]
#[repr(u64)]
enum LazyStream {
    BoltzmannStart = 1,
    Resampler = 2,
    Temperature = 3,
}

impl ModelFit {
    fn new(config: Arc<Config>, data: Dataset, ensemble: Option<GpEnsemble>, lazy_seed: u64) -> Self {
        Self {
            config,
            data,
            ensemble,
            lazy_seed,
            incumbent: OnceLock::new(),
            answer: OnceLock::new(),
            model_optimum: OnceLock::new(),
            recommendation: OnceLock::new(),
            inherited_answer: None,
            boltzmann: OnceLock::new(),
            inherited: None,
            observed_moments: OnceLock::new(),
            carried_observed: OnceLock::new(),
        }
    }

    /// ĝ at every observed point, from the parent's carried moments for the observations
    /// the parent had and afresh for the new ones; `None` when the moments do not carry.
    fn inherited_outcome(&self, ensemble: &GpEnsemble) -> Option<Vec<f64>> {
        let (parent_points, moments) = self.inherited.as_ref()?.observed.as_ref()?;
        let points: Vec<&UnitPoint> = self.data.observations.iter().map(|o| &o.x).collect();
        // The parent's observations in this dataset, in order (observations only join).
        let mut parent_index = vec![None; points.len()];
        let mut next = 0;
        for (k, point) in points.iter().enumerate() {
            if parent_points.get(next) == Some(*point) {
                parent_index[k] = Some(next);
                next += 1;
            }
        }
        if next != parent_points.len() {
            return None;
        }
        let extended = match self.carried_observed.get() {
            Some(extended) => Arc::clone(extended),
            None => {
                let extended = Arc::new(moments.extended(ensemble)?);
                let _ = self.carried_observed.set(Arc::clone(&extended));
                extended
            }
        };
        let carried = extended.moments(ensemble);
        let transform = &self.config.transform;
        let (n_points, weights) = (transform.n_points(), transform.point_weights());
        let n_samples = carried.means.len() as f64;
        let mut outcome = vec![0.0; points.len()];
        let mut fresh = Vec::new();
        for (k, slot) in outcome.iter_mut().enumerate() {
            match parent_index[k] {
                Some(i) => {
                    for mean in &carried.means {
                        for (j, &weight) in weights.iter().enumerate() {
                            *slot += weight * mean[i * n_points + j];
                        }
                    }
                    *slot /= n_samples;
                }
                None => fresh.push(k),
            }
        }
        let flat: Vec<f64> = fresh.iter().flat_map(|&k| points[k].0.iter().copied()).collect();
        let mut values = vec![0.0; fresh.len()];
        unscented_outcome(ensemble, transform, &flat, &mut values, &mut AcquisitionWorkspace::default())
            .ok()?;
        fresh.iter().zip(values).for_each(|(&k, value)| outcome[k] = value);
        Some(outcome)
    }

    /// The sampler state re-scored from the parent's candidate set (see [`Inheritance`]), or
    /// `None` when the parent's moments do not carry to this ensemble.
    fn inherited_state(
        &self,
        inheritance: &Inheritance,
        ensemble: &GpEnsemble,
        acquisition: &EiAcquisition<'_>,
        density: BoltzmannDensity,
        separation: Vec<f64>,
    ) -> Option<BoltzmannState> {
        let (resampler, moments) = inheritance.candidates.as_ref()?;
        let moments = moments.extended(ensemble)?;
        let set = moments.moments(ensemble);
        let mut log_values = vec![0.0; resampler.len()];
        acquisition.log_values_from_moments(&set.means, &set.variances, &mut log_values);
        let density = match (self.config.settings.boltzmann, density) {
            // β from the set's uniform stage: the same kind and size of set the full build
            // draws for it.
            (
                BoltzmannForm::Adaptive { ess_share_per_axis, .. },
                BoltzmannDensity::Power { beta: min_beta },
            ) => {
                let ess_share = crate::config::adaptive_ess_share(ess_share_per_axis, self.dim());
                let uniform = &log_values[..resampler.n_uniform()];
                BoltzmannDensity::Power { beta: boltzmann::adaptive_beta(uniform, ess_share, min_beta) }
            }
            _ => density,
        };
        let log_density: Vec<f64> = log_values.iter().map(|&value| density.log_density(value)).collect();
        let reweighted = resampler.reweighted(log_density).ok()?;
        // The set was drawn around the fit's density; once the data has moved the density
        // away from it, few candidates carry the weight and draws would repeat them. Then
        // build a set for this model instead (its full cost, as without inheritance).
        if reweighted.effective_size() < INHERITED_ESS_FLOOR * resampler.built_effective_size() {
            return None;
        }
        let resampler = reweighted;
        let state = BoltzmannState {
            density,
            start: resampler.mode().to_vec(),
            separation,
            resampler: Some(resampler),
            moments: OnceLock::new(),
        };
        let _ = state.moments.set(Some(Arc::new(moments)));
        Some(state)
    }

    fn lazy_rng(&self, stream: LazyStream) -> EngineRng {
        let mut rng = EngineRng::seed_from_u64(self.lazy_seed);
        rng.set_stream(stream as u64);
        rng
    }

    fn dim(&self) -> usize {
        self.config.dim
    }

    /// The incumbent of the base model (computed once per fit).
    fn incumbent(&self) -> Option<Incumbent> {
        *self.incumbent.get_or_init(|| {
            let ensemble = self.ensemble.as_ref()?;
            match self.config.kind {
                StrategyKind::Bo => {
                    let index = self.data.best_index()?;
                    let x = &self.data.observations[index].x.0;
                    let mut mean = [0.0];
                    ensemble.mean_all(MatRef::from_row_major_slice(x, 1, x.len()), &mut mean);
                    let mut spread = [f64::NAN];
                    unscented_spread(ensemble, &UnscentedTransform::identity(x.len()), x, &mut spread)
                        .ok()?;
                    Some(Incumbent {
                        index,
                        value: self.data.observations[index].y,
                        robust_value: mean[0],
                        robust_std_dev: spread[0],
                    })
                }
                _ => {
                    let points: Vec<UnitPoint> = self.data.observations.iter().map(|o| o.x.clone()).collect();
                    let kappa = self.config.settings.recommendation_kappa;
                    let transform = &self.config.transform;
                    let found = match self.inherited_outcome(ensemble) {
                        Some(outcome) => robust_choice_given(ensemble, transform, &points, kappa, &outcome),
                        None => robust_choice(ensemble, transform, &points, kappa),
                    }
                    .ok()
                    .flatten()?;
                    Some(Incumbent {
                        index: found.index,
                        value: found.min_value,
                        robust_value: found.value,
                        robust_std_dev: found.std_dev,
                    })
                }
            }
        })
    }

    /// The trial the recommendation names: the incumbent, or with error terms the trial with
    /// the least ĝ + κ·√(s_g² + e_q² + e_s²) (computed once). The search's anchors stay the
    /// incumbent's, so the error terms change the answer, not the trials.
    fn answer(&self) -> Option<Incumbent> {
        let errors =
            AnswerErrors { reference: self.config.reference.as_ref(), support: self.config.support_error };
        if errors.reference.is_none() && !errors.support {
            return self.incumbent();
        }
        *self.answer.get_or_init(|| {
            let ensemble = self.ensemble.as_ref()?;
            let incumbent = self.incumbent()?;
            let transform = &self.config.transform;
            let points: Vec<UnitPoint> = self.data.observations.iter().map(|o| o.x.clone()).collect();
            let flat: Vec<f64> = points.iter().flat_map(|p| p.0.iter().copied()).collect();
            let mut outcome = vec![0.0; points.len()];
            unscented_outcome(ensemble, transform, &flat, &mut outcome, &mut AcquisitionWorkspace::default())
                .ok()?;
            let kappa = self.config.settings.recommendation_kappa;
            let found = robust_choice_with_error(ensemble, transform, errors, &points, kappa, &outcome)
                .ok()
                .flatten()?;
            Some(Incumbent {
                index: found.index,
                robust_value: found.value,
                robust_std_dev: found.std_dev,
                ..incumbent
            })
        })
    }

    /// The untried point that beats the robust incumbent by ĝ + κ·s_g, when the settings
    /// allow one (see [`robust_model_optimum`]). Categorical spaces are left to their trials:
    /// a local search between one-hot vertices has no meaning.
    fn model_optimum(&self, incumbent: &Incumbent) -> Option<ModelOptimum> {
        let settings = &self.config.settings;
        let searches = settings.recommend_model_optimum
            && self.config.kind != StrategyKind::Bo
            && settings.recommendation_kappa > 0.0
            && settings.categorical_blocks.is_empty();
        if !searches {
            return None;
        }
        self.model_optimum
            .get_or_init(|| {
                let ensemble = self.ensemble.as_ref()?;
                let kappa = settings.recommendation_kappa;
                let start = &self.data.observations[incumbent.index].x.0;
                let start_score = incumbent.robust_value + kappa * incumbent.robust_std_dev;
                let rule = RobustRule {
                    transform: &self.config.transform,
                    reference: self.config.reference.as_ref(),
                    support_of: self.config.support_error.then_some(incumbent.index),
                    kappa,
                };
                robust_model_optimum(ensemble, &rule, &settings.input_noise, start, start_score)
                    .ok()
                    .flatten()
            })
            .clone()
    }

    /// Up to `anchors` observed points, best first: where the greedy search looks closer.
    fn anchor_points(&self, incumbent: Option<&Incumbent>) -> Vec<Vec<f64>> {
        let mut order: Vec<usize> = (0..self.data.observations.len()).collect();
        order.sort_by(|&a, &b| self.data.observations[a].y.total_cmp(&self.data.observations[b].y));
        let mut anchors: Vec<Vec<f64>> = Vec::with_capacity(self.config.selection.anchors + 1);
        if let Some(incumbent) = incumbent {
            anchors.push(self.data.observations[incumbent.index].x.0.clone());
        }
        for idx in order {
            if anchors.len() >= self.config.selection.anchors.max(1) {
                break;
            }
            let x = &self.data.observations[idx].x.0;
            if !anchors.iter().any(|a| a == x) {
                anchors.push(x.clone());
            }
        }
        anchors
    }

    /// Greedy proposals with Kriging-believer fantasies at `pending` and at earlier picks.
    fn propose_greedy(
        &self,
        ensemble: &GpEnsemble,
        pending: &[UnitPoint],
        count: usize,
        rng: &mut EngineRng,
    ) -> Result<Vec<UnitPoint>, EngineError> {
        let dim = self.dim();
        let Some(incumbent) = self.incumbent() else {
            return Ok((0..count).map(|_| super::uniform_point(dim, rng)).collect());
        };
        let anchors = self.anchor_points(Some(&incumbent));
        let mut fantasies: Vec<UnitPoint> = pending.iter().filter(|p| p.0.len() == dim).cloned().collect();
        let mut proposals = Vec::with_capacity(count);
        for _ in 0..count {
            let conditioned;
            let (model, rho) = if fantasies.is_empty() {
                (ensemble, incumbent.value)
            } else {
                conditioned = self.kriging_believer(ensemble, &fantasies)?;
                let rho = self.fantasy_incumbent(&conditioned, &fantasies, incumbent.value)?;
                (&conditioned, rho)
            };
            let acquisition = EiAcquisition::new(model, self.config.transform.clone(), rho)?;
            let mut acquisition_target = AcquisitionTarget::new(&acquisition, TargetScale::LogAcquisition);
            let excluded: Vec<f64> = fantasies.iter().flat_map(|p| p.0.iter().copied()).collect();
            let mut target = Excluding::new(&mut acquisition_target, excluded, MIN_SEPARATION);
            let point = match greedy::maximize(&mut target, &anchors, &self.config.selection.greedy, rng) {
                Some(found) if !self.is_stuck(&found.point) => UnitPoint(found.point),
                // Stuck on one point (force_jump), or EI zero everywhere: explore.
                _ => super::uniform_point(dim, rng),
            };
            fantasies.push(point.clone());
            proposals.push(point);
        }
        Ok(proposals)
    }

    /// The answer check of a call whose model proposals become trials `first..first + count`:
    /// the slot of the first trial index divisible by `answer_check_every`, and the current
    /// recommendation's point, if fewer than [`ANSWER_CHECK_SUPPORT`] trials (finished or
    /// `pending`) were meant within its noise ball. Decided by trial index and the shared
    /// data, so concurrent workers need no coordination: a pending repeat counts as support.
    fn answer_check(&self, first: u64, count: usize, pending: &[UnitPoint]) -> Option<(usize, UnitPoint)> {
        let every = self.config.answer_check_every;
        if every == 0 {
            return None;
        }
        let slot = (0..count).find(|&i| (first + i as u64).is_multiple_of(every))?;
        let point = match (self.recommendation.get(), &self.inherited_answer) {
            (None, Some(inherited)) => inherited.clone(),
            _ => self.answer_point()?,
        };
        // The same box test as the draws' exclusion of pending trials' noise balls.
        let sigma = &self.config.settings.input_noise;
        let within =
            |other: &UnitPoint| other.0.len() == point.0.len() && excluded(&point.0, sigma, &other.0);
        let support = self.data.observations.iter().filter(|o| within(&o.x)).count()
            + pending.iter().filter(|p| within(p)).count();
        (support < ANSWER_CHECK_SUPPORT).then_some((slot, point))
    }

    /// The point of this model's recommendation (computing it if need be), when it has a
    /// model value: an untried point, or the observed trial it names.
    fn answer_point(&self) -> Option<UnitPoint> {
        let recommendation = self.recommend().filter(|r| r.robust_value.is_some())?;
        match recommendation.point {
            Some(point) => Some(point),
            None => self.data.observations.get(recommendation.index).map(|o| o.x.clone()),
        }
    }

    /// Whether `point` repeats each of the last `force_jump` observations (within
    /// [`MIN_SEPARATION`]): the greedy search is stuck exploiting one point.
    fn is_stuck(&self, point: &[f64]) -> bool {
        let Some(window) = self.config.selection.force_jump else { return false };
        let observations = &self.data.observations;
        window > 0
            && observations.len() >= window
            && observations[observations.len() - window..]
                .iter()
                .all(|o| o.x.0.iter().zip(point).all(|(a, b)| (a - b).abs() < MIN_SEPARATION))
    }

    /// The ensemble conditioned on the real data plus `fantasies` valued at the ensemble's
    /// own mean (hyperparameters fixed).
    fn kriging_believer(
        &self,
        ensemble: &GpEnsemble,
        fantasies: &[UnitPoint],
    ) -> Result<GpEnsemble, EngineError> {
        let dim = self.dim();
        let flat: Vec<f64> = fantasies.iter().flat_map(|p| p.0.iter().copied()).collect();
        let mut means = vec![0.0; fantasies.len()];
        ensemble.mean_all(MatRef::from_row_major_slice(&flat, fantasies.len(), dim), &mut means);
        let mut data = self.data.clone();
        for (x, y) in fantasies.iter().zip(means) {
            if !y.is_finite() {
                return Err(EngineError::Numerical(
                    "the posterior mean at a pending point is not finite".into(),
                ));
            }
            data.observations.push(Observation { x: x.clone(), y, executed: None });
        }
        ensemble.condition_on(&data)
    }

    /// The incumbent with fantasies counted as observations: min over them of the
    /// fantasized value (BO) or of ĝ under the conditioned model (UBO), so EI vanishes there.
    fn fantasy_incumbent(
        &self,
        conditioned: &GpEnsemble,
        fantasies: &[UnitPoint],
        rho: f64,
    ) -> Result<f64, EngineError> {
        let flat: Vec<f64> = fantasies.iter().flat_map(|p| p.0.iter().copied()).collect();
        let mut values = vec![0.0; fantasies.len()];
        let transform = &self.config.transform;
        unscented_outcome(conditioned, transform, &flat, &mut values, &mut AcquisitionWorkspace::default())?;
        Ok(values.iter().copied().filter(|v| v.is_finite()).fold(rho, f64::min))
    }

    /// The Boltzmann density of this fit and its shared sampler state.
    fn boltzmann_state(
        &self,
        ensemble: &GpEnsemble,
        acquisition: &EiAcquisition<'_>,
    ) -> Result<&BoltzmannState, EngineError> {
        self.boltzmann
            .get_or_init(|| {
                let settings = &self.config.settings;
                let (lo, hi) = self
                    .data
                    .observations
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), o| (lo.min(o.y), hi.max(o.y)));
                let density = BoltzmannDensity::from_settings(
                    settings.boltzmann,
                    settings.glie_schedule,
                    ensemble.n_observations(),
                    hi - lo,
                )
                .map_err(|e| e.to_string())?;
                let selection = &self.config.selection;
                let separation: Vec<f64> = if settings.separate_draws {
                    settings.input_noise.iter().map(|&sigma| sigma.max(MIN_SEPARATION)).collect()
                } else {
                    Vec::new()
                };
                if let Some(inheritance) = &self.inherited {
                    if let Some(state) =
                        self.inherited_state(inheritance, ensemble, acquisition, density, separation.clone())
                    {
                        return Ok(state);
                    }
                }
                let density = match settings.boltzmann {
                    BoltzmannForm::Adaptive { ess_share_per_axis, .. } => {
                        let ess_share = crate::config::adaptive_ess_share(ess_share_per_axis, self.dim());
                        let BoltzmannDensity::Power { beta: min_beta } = density else {
                            return Err("the adaptive Boltzmann form is a power density".to_string());
                        };
                        BoltzmannDensity::Power { beta: self.adaptive_beta(acquisition, ess_share, min_beta) }
                    }
                    _ => density,
                };
                let mut target = AcquisitionTarget::new(acquisition, TargetScale::Boltzmann(density));
                let anchors = self.anchor_points(self.incumbent().as_ref());
                let (start, resampler) = match settings.boltzmann_sampler {
                    // The paper starts its chain at the full greedy maximizer.
                    BoltzmannSampler::MetropolisHastings => {
                        let start = greedy::maximize(
                            &mut target,
                            &anchors,
                            &selection.greedy,
                            &mut self.lazy_rng(LazyStream::BoltzmannStart),
                        )
                        .map(|m| m.point)
                        .or_else(|| anchors.first().cloned())
                        .ok_or_else(|| "no start point for the Boltzmann sampler".to_string())?;
                        (start, None)
                    }
                    // The resampler finds its own mode estimate from its uniform stage.
                    BoltzmannSampler::ImportanceResampling => {
                        let resampler = ImportanceResampler::build(
                            &mut target,
                            &anchors,
                            &selection.resampler,
                            &mut self.lazy_rng(LazyStream::Resampler),
                        )
                        .map_err(|e| e.to_string())?;
                        (resampler.mode().to_vec(), Some(resampler))
                    }
                };
                Ok(BoltzmannState { density, start, separation, resampler, moments: OnceLock::new() })
            })
            .as_ref()
            .map_err(|message| EngineError::Numerical(message.clone()))
    }

    /// β of the adaptive density: ln A on a randomly shifted Sobol set of the resampler's
    /// stage-1 size, then [`boltzmann::adaptive_beta`]. Its own stream, so it does not move
    /// the sampler's draws.
    fn adaptive_beta(&self, acquisition: &EiAcquisition<'_>, ess_share: f64, min_beta: f64) -> f64 {
        let dim = self.dim();
        let sizes = &self.config.selection.resampler;
        let n = (sizes.uniform_per_dim * dim).max(sizes.min_uniform).max(1);
        let points = greedy::shifted_sobol(dim, n, &mut self.lazy_rng(LazyStream::Temperature));
        let mut log_values = vec![0.0; n];
        AcquisitionTarget::new(acquisition, TargetScale::LogAcquisition).log_values(&points, &mut log_values);
        boltzmann::adaptive_beta(&log_values, ess_share, min_beta)
    }

    /// `count` Boltzmann draws from p ∝ exp(β ln UEI) (or the tempered form), independent
    /// given the fit; with `separate_draws`, each from p outside the noise balls of the
    /// `pending` points and the earlier draws (two evaluations within one noise ball tell
    /// about g little more than one does).
    fn propose_boltzmann(
        &self,
        ensemble: &GpEnsemble,
        pending: &[UnitPoint],
        count: usize,
        rng: &mut EngineRng,
    ) -> Result<Vec<UnitPoint>, EngineError> {
        let dim = self.dim();
        let Some(incumbent) = self.incumbent() else {
            return Ok((0..count).map(|_| super::uniform_point(dim, rng)).collect());
        };
        let acquisition = EiAcquisition::new(ensemble, self.config.transform.clone(), incumbent.value)?;
        let Ok(state) = self.boltzmann_state(ensemble, &acquisition) else {
            // The density is zero at every candidate (EI exactly 0 everywhere: a degenerate,
            // fully confident model). Every point is then equally (un)promising.
            return Ok((0..count).map(|_| super::uniform_point(dim, rng)).collect());
        };
        let mut target = AcquisitionTarget::new(&acquisition, TargetScale::Boltzmann(state.density));
        let steps = self.config.selection.paper_steps_per_dim * dim;
        let mut taken: Vec<f64> = Vec::new();
        if !state.separation.is_empty() {
            taken.extend(pending.iter().filter(|p| p.0.len() == dim).flat_map(|p| p.0.iter().copied()));
        }
        let mut draws = Vec::with_capacity(count);
        for _ in 0..count {
            // Each draw is from p restricted to outside the noise balls of the pending trials
            // and the earlier draws: candidates inside are not picked, moves into them are
            // rejected (an exact sample of the restricted density).
            let mut excluding = Excluding::with_radii(&mut target, taken.clone(), state.separation.clone());
            let point = match &state.resampler {
                Some(resampler) => resampler.draw_excluding(&mut excluding, &taken, &state.separation, rng),
                None => boltzmann::metropolis_hastings_draw(&mut excluding, &state.start, steps, rng),
            };
            if !state.separation.is_empty() {
                taken.extend_from_slice(&point);
            }
            draws.push(UnitPoint(point));
        }
        Ok(draws)
    }
}

impl FittedModel for ModelFit {
    fn n_observations(&self) -> usize {
        self.data.observations.len()
    }

    fn propose(
        &self,
        ctx: &ProposalContext<'_>,
        count: usize,
        rng: &mut EngineRng,
    ) -> Result<Vec<UnitPoint>, EngineError> {
        let dim = self.dim();
        let first = ctx.next_trial_index;
        let initial = u64::from(self.config.settings.initial_trials);
        let n_design = usize::try_from(initial.saturating_sub(first)).unwrap_or(usize::MAX).min(count);
        let mut proposals = sobol::points(dim, first, n_design);
        let remaining = count - n_design;
        if remaining == 0 {
            return Ok(proposals);
        }
        let Some(ensemble) = self.ensemble.as_ref() else {
            // No completed observation yet: keep filling the space along the Sobol sequence.
            proposals.extend(sobol::points(dim, first + n_design as u64, remaining));
            return Ok(proposals);
        };
        let mut pending: Vec<UnitPoint> = ctx.pending.to_vec();
        pending.extend(proposals.iter().cloned());
        let check = self.answer_check(first + n_design as u64, remaining, &pending);
        if let Some((_, point)) = &check {
            pending.push(point.clone());
        }
        let drawn = remaining - usize::from(check.is_some());
        let mut model_points = match self.config.kind {
            StrategyKind::UboBoltz => self.propose_boltzmann(ensemble, &pending, drawn, rng)?,
            _ => self.propose_greedy(ensemble, &pending, drawn, rng)?,
        };
        if let Some((slot, point)) = check {
            model_points.insert(slot, point);
        }
        proposals.extend(model_points);
        Ok(proposals)
    }

    fn recommend(&self) -> Option<Recommendation> {
        self.recommendation.get_or_init(|| self.compute_recommendation()).clone()
    }

    fn warm_start(&self) -> Option<WarmStart> {
        let warm = self.ensemble.as_ref().map(GpEnsemble::warm_start)?;
        Some(WarmStart { model_seed: Some(self.lazy_seed), ..warm })
    }

    fn prepare(&self) {
        let (Some(ensemble), StrategyKind::UboBoltz) = (self.ensemble.as_ref(), self.config.kind) else {
            return;
        };
        if self.config.settings.boltzmann_sampler != BoltzmannSampler::ImportanceResampling {
            return;
        }
        self.observed_moments.get_or_init(|| {
            let observed: Vec<f64> =
                self.data.observations.iter().flat_map(|o| o.x.0.iter().copied()).collect();
            QueryMoments::build(ensemble, &sigma_rows(&self.config.transform, &observed)).map(Arc::new)
        });
        let Some(incumbent) = self.incumbent() else { return };
        let Ok(acquisition) = EiAcquisition::new(ensemble, self.config.transform.clone(), incumbent.value)
        else {
            return;
        };
        if let Ok(state) = self.boltzmann_state(ensemble, &acquisition) {
            if let Some(resampler) = &state.resampler {
                state.moments.get_or_init(|| {
                    QueryMoments::build(ensemble, &sigma_rows(&self.config.transform, resampler.candidates()))
                        .map(Arc::new)
                });
            }
        }
    }

    fn independent_proposals(&self, next_trial_index: u64) -> bool {
        self.config.kind == StrategyKind::UboBoltz
            && self.ensemble.is_some()
            && next_trial_index >= u64::from(self.config.settings.initial_trials)
    }

    fn memory_bytes(&self) -> usize {
        let f64s = std::mem::size_of::<f64>();
        let n = self.data.observations.len();
        let data = n * (2 * self.dim() + 1) * f64s;
        // Each member keeps its n × n factor, α and its training points; the sampler's
        // candidate set is small beside them.
        let members =
            self.ensemble.as_ref().map_or(0, |e| e.members().len() * (n * n + n * (self.dim() + 1)) * f64s);
        let moments = |state: &BoltzmannState| {
            state.moments.get().and_then(Option::as_ref).map_or(0, |m| m.memory_bytes())
        };
        let own = self.boltzmann.get().and_then(|s| s.as_ref().ok()).map_or(0, moments);
        let inherited = self.inherited.as_ref().map_or(0, |i| {
            i.candidates.as_ref().map_or(0, |(_, m)| m.memory_bytes())
                + i.observed.as_ref().map_or(0, |(_, m)| m.memory_bytes())
        });
        let observed = self.observed_moments.get().and_then(Option::as_ref).map_or(0, |m| m.memory_bytes());
        std::mem::size_of::<Self>() + data + members + own + inherited + observed
    }

    fn condition_on(&self, data: &Dataset) -> Result<Arc<dyn FittedModel>, EngineError> {
        Ok(Arc::new(self.conditioned(data)?))
    }
}

impl ModelFit {
    /// The answer [`FittedModel::recommend`] gives: the untried model optimum when the
    /// settings search for one and it beats the trials, else the trial the rule names.
    fn compute_recommendation(&self) -> Option<Recommendation> {
        let method = match self.config.kind {
            StrategyKind::Bo => RecommendationMethod::BestObserved,
            _ if self.config.settings.recommendation_kappa > 0.0 => RecommendationMethod::RobustIncumbent,
            _ => RecommendationMethod::UnscentedIncumbent,
        };
        let incumbent = self.answer();
        if let Some(optimum) = incumbent.as_ref().and_then(|incumbent| self.model_optimum(incumbent)) {
            return Some(Recommendation {
                index: incumbent.map_or(0, |incumbent| incumbent.index),
                point: Some(UnitPoint(optimum.point)),
                robust_value: Some(optimum.value),
                robust_std_dev: Some(optimum.std_dev).filter(|s| s.is_finite()),
                method: RecommendationMethod::RobustModelOptimum,
            });
        }
        match incumbent {
            Some(incumbent) => Some(Recommendation {
                index: incumbent.index,
                point: None,
                robust_value: Some(incumbent.robust_value),
                robust_std_dev: Some(incumbent.robust_std_dev).filter(|s| s.is_finite()),
                method,
            }),
            // No model (or ĝ nowhere finite): the best observation, without a model value.
            None => self.data.best_index().map(|index| Recommendation {
                index,
                point: None,
                robust_value: None,
                robust_std_dev: None,
                method: RecommendationMethod::BestObserved,
            }),
        }
    }

    /// [`FittedModel::condition_on`], concretely typed.
    fn conditioned(&self, data: &Dataset) -> Result<ModelFit, EngineError> {
        let dim = self.dim();
        if let Some(bad) = data.observations.iter().find(|o| o.x.0.len() != dim) {
            return Err(EngineError::DimensionMismatch { expected: dim, got: bad.x.0.len() });
        }
        let ensemble = match (&self.ensemble, data.observations.is_empty()) {
            (_, true) => None,
            (Some(ensemble), false) => Some(ensemble.condition_on(data)?),
            // Nothing was fitted (no data then): there are no hyperparameters to keep, so fit
            // from the prior means deterministically from this fit's seed.
            (None, false) => {
                let mut rng = EngineRng::seed_from_u64(self.lazy_seed);
                Some(fit_ensemble(data, dim, &self.config.model, None, &mut rng)?)
            }
        };
        let lazy_seed = self.lazy_seed ^ (data.observations.len() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut child = ModelFit::new(Arc::clone(&self.config), data.clone(), ensemble, lazy_seed);
        // A prepared parent hands its candidate set and moments down; otherwise the child
        // builds its own, exactly as before preparation existed.
        let candidates = match self.boltzmann.get() {
            Some(Ok(state)) => match (&state.resampler, state.moments.get()) {
                (Some(resampler), Some(Some(moments))) => Some((resampler.clone(), Arc::clone(moments))),
                _ => None,
            },
            _ => None,
        };
        let observed = match (self.observed_moments.get(), self.carried_observed.get(), &self.inherited) {
            (Some(Some(moments)), ..) => {
                Some((self.data.observations.iter().map(|o| o.x.clone()).collect(), Arc::clone(moments)))
            }
            // Not prepared itself: hand down what it carried (the same query set, already
            // brought up to this model's data).
            (_, Some(carried), Some(inheritance)) => {
                inheritance.observed.as_ref().map(|(points, _)| (points.clone(), Arc::clone(carried)))
            }
            _ => None,
        };
        if candidates.is_some() || observed.is_some() {
            child.inherited = Some(Arc::new(Inheritance { candidates, observed }));
        }
        child.inherited_answer = match self.recommendation.get() {
            Some(_) => self.answer_point(),
            None => self.inherited_answer.clone(),
        };
        Ok(child)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{HyperparameterMethod, KernelKind};
    use crate::rng::{stage_rng, Stage};

    /// A 1-D objective (minimized) with a broad basin at 0.3 and a narrow dip at 0.8.
    fn objective(x: f64) -> f64 {
        -(-(x - 0.3).powi(2) / (2.0 * 0.1f64.powi(2))).exp()
            - 1.3 * (-(x - 0.8).powi(2) / (2.0 * 0.01f64.powi(2))).exp()
    }

    fn dataset(n: usize) -> Dataset {
        Dataset {
            observations: sobol::points(1, 0, n)
                .into_iter()
                .map(|x| Observation { y: objective(x.0[0]), x, executed: None })
                .collect(),
        }
    }

    fn settings(kind: StrategyKind, noise: f64) -> AlgorithmSettings {
        let mut settings = AlgorithmSettings::paper_defaults(kind, 1);
        settings.input_noise = vec![noise];
        settings.initial_trials = 5;
        // The paper's chain is tested on its own below; the cheaper sampler keeps debug
        // builds fast.
        settings.boltzmann_sampler = BoltzmannSampler::ImportanceResampling;
        settings
    }

    /// Fewer sweeps and a smaller search than the paper, to keep debug-build tests fast.
    fn strategy(kind: StrategyKind, noise: f64, method: HyperparameterMethod) -> ModelStrategy {
        let settings = settings(kind, noise);
        let mut model = ModelSettings::from_algorithm(&settings);
        model.hyperparameters = method;
        model.burn_in_sweeps = 10;
        model.n_samples = 3;
        let selection = SelectionSettings {
            greedy: GreedySettings { evaluations_per_dim: 300, ..GreedySettings::default() },
            ..SelectionSettings::default()
        };
        ModelStrategy::with_model(&settings, 1, model, selection).unwrap()
    }

    /// `model` (conditioned on `data` from a prepared ancestor) re-scores the inherited
    /// candidates to exactly its own density, and its incumbent from carried ĝ is the one
    /// computed afresh.
    fn assert_inherits_exactly(model: &ModelFit, data: &Dataset) {
        assert!(model.inherited.is_some(), "an inheritance was handed down");
        let ensemble = model.ensemble.as_ref().unwrap();
        let incumbent = model.incumbent().unwrap();
        let points: Vec<UnitPoint> = data.observations.iter().map(|o| o.x.clone()).collect();
        let kappa = model.config.settings.recommendation_kappa;
        let direct = robust_choice(ensemble, &model.config.transform, &points, kappa).unwrap().unwrap();
        assert!(model.inherited_outcome(ensemble).is_some(), "ĝ carried forward");
        assert_eq!(incumbent.index, direct.index);
        assert!((incumbent.value - direct.min_value).abs() <= 1e-9 * (1.0 + direct.min_value.abs()));
        assert!((incumbent.robust_value - direct.value).abs() <= 1e-9 * (1.0 + direct.value.abs()));
        let acquisition =
            EiAcquisition::new(ensemble, model.config.transform.clone(), incumbent.value).unwrap();
        let state = model.boltzmann_state(ensemble, &acquisition).unwrap();
        let resampler = state.resampler.as_ref().unwrap();
        assert!(matches!(state.moments.get(), Some(Some(_))), "its children can inherit too");
        let mut fresh = vec![0.0; resampler.len()];
        AcquisitionTarget::new(&acquisition, TargetScale::Boltzmann(state.density))
            .log_values(resampler.candidates(), &mut fresh);
        for (carried, direct) in resampler.log_values().iter().zip(&fresh) {
            if direct.is_finite() {
                assert!((carried - direct).abs() <= 1e-7 * (1.0 + direct.abs()), "{carried} vs {direct}");
            } else {
                assert!(!carried.is_finite() || *carried < -700.0, "{carried} vs {direct}");
            }
        }
    }

    /// The model of `strategy` fitted to `data`, concretely typed.
    fn fit_concrete(strategy: &ModelStrategy, data: &Dataset, seed: u64) -> ModelFit {
        let mut rng = stage_rng(seed, data.observations.len() as u64, Stage::Fit, 0);
        let ensemble = fit_ensemble(data, 1, &strategy.config.model, None, &mut rng).unwrap();
        ModelFit::new(Arc::clone(&strategy.config), data.clone(), Some(ensemble), 7)
    }

    /// `kind` under the paper's settings or the robust preset's, σ = 0.02 in 1-D, with a
    /// short MCMC chain (10 burn-in sweeps, 3 samples).
    fn short_chain_strategy(kind: StrategyKind, robust: bool) -> ModelStrategy {
        let mut settings = settings(kind, 0.02);
        if robust {
            settings = AlgorithmSettings::robust_defaults(kind, 1);
            settings.input_noise = vec![0.02];
            settings.initial_trials = 5;
        }
        let mut model = ModelSettings::from_algorithm(&settings);
        (model.burn_in_sweeps, model.n_samples) = (10, 3);
        ModelStrategy::with_model(&settings, 1, model, SelectionSettings::default()).unwrap()
    }

    #[test]
    fn a_child_of_a_prepared_model_rescores_its_parents_candidates_exactly() {
        for kind in [StrategyKind::UboBoltz] {
            for robust in [false, true] {
                let strategy = short_chain_strategy(kind, robust);
                let data = dataset(15);
                let parent = fit_concrete(&strategy, &data, 1);
                let unprepared_child = parent.conditioned(&data).unwrap();
                assert!(unprepared_child.inherited.is_none(), "nothing to inherit before preparing");
                parent.prepare();
                // Two new reports, one of them earlier in trial order than the last old one.
                let mut grown = data.clone();
                grown.observations.push(Observation {
                    x: UnitPoint(vec![0.79]),
                    y: objective(0.79),
                    executed: None,
                });
                grown
                    .observations
                    .insert(4, Observation { x: UnitPoint(vec![0.33]), y: objective(0.33), executed: None });
                let child = parent.conditioned(&grown).unwrap();
                assert_inherits_exactly(&child, &grown);
                // Its child (the server conditions the newest model) carries on from it.
                grown.observations.push(Observation {
                    x: UnitPoint(vec![0.55]),
                    y: objective(0.55),
                    executed: None,
                });
                let grandchild = child.conditioned(&grown).unwrap();
                assert_inherits_exactly(&grandchild, &grown);
                let ctx = ProposalContext { next_trial_index: 20, pending: &[] };
                let points = grandchild.propose(&ctx, 3, &mut stage_rng(3, 20, Stage::Propose, 0)).unwrap();
                assert!(points.iter().all(|p| p.0.len() == 1 && (0.0..=1.0).contains(&p.0[0])));
            }
        }
    }

    fn fit(strategy: &ModelStrategy, data: &Dataset, seed: u64) -> Arc<dyn FittedModel> {
        strategy.fit(data, None, &mut stage_rng(seed, data.observations.len() as u64, Stage::Fit, 0)).unwrap()
    }

    fn propose(
        model: &dyn FittedModel,
        next: u64,
        pending: &[UnitPoint],
        count: usize,
        seed: u64,
    ) -> Vec<UnitPoint> {
        let ctx = ProposalContext { next_trial_index: next, pending };
        model.propose(&ctx, count, &mut stage_rng(seed, next, Stage::Propose, 0)).unwrap()
    }

    #[test]
    fn a_call_may_straddle_the_end_of_the_initial_design() {
        let strategy = strategy(StrategyKind::Ubo, 0.02, HyperparameterMethod::Map);
        let data = dataset(4);
        let model = fit(&strategy, &data, 1);
        let got = propose(model.as_ref(), 4, &[], 3, 1);
        assert_eq!(got[0], sobol::points(1, 4, 1)[0]);
        let sobol_next = sobol::points(1, 5, 2);
        assert_ne!(got[1], sobol_next[0]);
        assert_ne!(got[1], got[2]);
        // Entirely inside the design: only Sobol points, whatever the model.
        assert_eq!(propose(model.as_ref(), 0, &[], 2, 1), sobol::points(1, 0, 2));
    }

    #[test]
    fn without_observations_the_sobol_sequence_continues() {
        for kind in [StrategyKind::Bo, StrategyKind::Ubo, StrategyKind::UboBoltz] {
            let strategy = strategy(kind, 0.02, HyperparameterMethod::Map);
            let model = fit(&strategy, &Dataset::default(), 0);
            assert_eq!(propose(model.as_ref(), 7, &[], 2, 0), sobol::points(1, 7, 2));
            assert!(model.recommend().is_none());
            assert!(model.warm_start().is_none());
        }
    }

    #[test]
    fn proposals_are_deterministic_for_a_seed_and_history() {
        let data = dataset(8);
        for kind in [StrategyKind::Bo, StrategyKind::Ubo, StrategyKind::UboBoltz] {
            let strategy = strategy(kind, 0.02, HyperparameterMethod::Mcmc);
            let a = propose(fit(&strategy, &data, 3).as_ref(), 8, &[], 2, 3);
            let b = propose(fit(&strategy, &data, 3).as_ref(), 8, &[], 2, 3);
            assert_eq!(a, b, "{kind:?}");
            assert!(a.iter().all(|p| p.0.len() == 1 && (0.0..=1.0).contains(&p.0[0])));
        }
    }

    /// Smallest max-norm distance between two of `points`, and from any of them to `others`.
    fn closest(points: &[UnitPoint], others: &[UnitPoint]) -> f64 {
        let distance = |a: &UnitPoint, b: &UnitPoint| {
            a.0.iter().zip(&b.0).map(|(u, v)| (u - v).abs()).fold(0.0, f64::max)
        };
        let mut best = f64::INFINITY;
        for (i, p) in points.iter().enumerate() {
            for q in points[..i].iter().chain(others) {
                best = best.min(distance(p, q));
            }
        }
        best
    }

    #[test]
    fn separated_boltzmann_draws_stay_out_of_each_others_noise_ball() {
        let data = dataset(10);
        let noise = 0.02;
        let build = |separate: bool| {
            let mut settings = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, 1);
            settings.input_noise = vec![noise];
            settings.initial_trials = 5;
            settings.separate_draws = separate;
            let mut model = ModelSettings::from_algorithm(&settings);
            model.hyperparameters = HyperparameterMethod::Map;
            ModelStrategy::with_model(&settings, 1, model, SelectionSettings::default()).unwrap()
        };
        let pending = [UnitPoint(vec![0.8])];
        let (mut together, mut apart) = (f64::INFINITY, f64::INFINITY);
        for seed in 0..6 {
            let free = propose(fit(&build(false), &data, seed).as_ref(), 10, &pending, 6, seed);
            together = together.min(closest(&free, &pending));
            let separated = propose(fit(&build(true), &data, seed).as_ref(), 10, &pending, 6, seed);
            apart = apart.min(closest(&separated, &pending));
        }
        // The adaptive density is sharp here: independent draws crowd one another, separated
        // ones keep a noise radius from each other and from the pending trial.
        assert!(together < noise, "independent draws were {together} apart at the closest");
        assert!(apart >= noise, "separated draws came {apart} close");
    }

    #[test]
    fn boltzmann_draws_differ_between_seeds_and_within_a_batch() {
        let data = dataset(8);
        let strategy = strategy(StrategyKind::UboBoltz, 0.02, HyperparameterMethod::Mcmc);
        let model = fit(&strategy, &data, 4);
        let a = propose(model.as_ref(), 8, &[], 4, 4);
        let b = propose(model.as_ref(), 8, &[], 4, 5);
        assert_ne!(a, b);
        for (i, p) in a.iter().enumerate() {
            assert!(a[..i].iter().all(|q| q != p), "repeated draw in {a:?}");
        }
        // Different study seeds give different fits and draws too.
        let other = propose(fit(&strategy, &data, 5).as_ref(), 8, &[], 4, 5);
        assert_ne!(b, other);
    }

    #[test]
    fn greedy_strategies_do_not_repeat_pending_points() {
        let data = dataset(8);
        for kind in [StrategyKind::Bo, StrategyKind::Ubo] {
            let strategy = strategy(kind, 0.02, HyperparameterMethod::Map);
            let model = fit(&strategy, &data, 6);
            let alone = propose(model.as_ref(), 8, &[], 1, 6);
            let with_pending = propose(model.as_ref(), 9, &alone, 1, 6);
            assert!(
                (alone[0].0[0] - with_pending[0].0[0]).abs() > 1e-3,
                "{kind:?}: {alone:?} then {with_pending:?}"
            );
            let batch = propose(model.as_ref(), 8, &[], 3, 6);
            for (i, p) in batch.iter().enumerate() {
                for q in &batch[..i] {
                    assert!((p.0[0] - q.0[0]).abs() > 1e-3, "{kind:?}: batch {batch:?}");
                }
            }
            assert_eq!(batch[0], alone[0], "the first pick of a batch is the lone pick");
        }
    }

    #[test]
    fn recommendations_follow_the_strategy() {
        let data = dataset(10);
        let bo = fit(&strategy(StrategyKind::Bo, 0.02, HyperparameterMethod::Map), &data, 7);
        let recommendation = bo.recommend().unwrap();
        assert_eq!(recommendation.index, data.best_index().unwrap());
        assert_eq!(recommendation.method, RecommendationMethod::BestObserved);

        let strategy = strategy(StrategyKind::Ubo, 0.05, HyperparameterMethod::Map);
        let ubo = fit(&strategy, &data, 7);
        let recommendation = ubo.recommend().unwrap();
        assert_eq!(recommendation.method, RecommendationMethod::UnscentedIncumbent);
        // Recompute ĝ at every observed point from an ensemble refitted the same way.
        let ensemble =
            fit_ensemble(&data, 1, &strategy.config.model, None, &mut stage_rng(7, 10, Stage::Fit, 0))
                .unwrap();
        let xs: Vec<f64> = data.observations.iter().map(|o| o.x.0[0]).collect();
        let mut g = vec![0.0; xs.len()];
        unscented_outcome(
            &ensemble,
            &strategy.config.transform,
            &xs,
            &mut g,
            &mut AcquisitionWorkspace::default(),
        )
        .unwrap();
        let best = (0..g.len()).min_by(|&a, &b| g[a].total_cmp(&g[b])).unwrap();
        assert_eq!(recommendation.index, best);
        assert_eq!(recommendation.robust_value, Some(g[best]));
    }

    /// Every m-th trial repeats the recommendation until its noise ball holds
    /// [`ANSWER_CHECK_SUPPORT`] trials; pending repeats count, other trials draw as before.
    #[test]
    fn answer_checks_repeat_the_recommendation_until_its_ball_has_support() {
        let data = dataset(10);
        let mut settings = settings(StrategyKind::UboBoltz, 0.02);
        settings.recommendation_kappa = 1.0;
        settings.separate_draws = true;
        let plain = fit(&ModelStrategy::new(&settings, 1).unwrap(), &data, 3);
        settings.answer_check_every = 5;
        let checking = fit(&ModelStrategy::new(&settings, 1).unwrap(), &data, 3);
        let answer = checking.recommend().unwrap();
        let answer = answer.point.unwrap_or_else(|| data.observations[answer.index].x.clone());
        let support = data.observations.iter().filter(|o| (o.x.0[0] - answer.0[0]).abs() <= 0.02).count();
        assert_eq!(support, 1, "only the answer's own trial is in its ball");

        assert_eq!(propose(checking.as_ref(), 15, &[], 1, 1), vec![answer.clone()], "trial 15 checks");
        assert_ne!(propose(plain.as_ref(), 15, &[], 1, 1), vec![answer.clone()], "off: a draw");
        assert_ne!(propose(checking.as_ref(), 16, &[], 1, 1), vec![answer.clone()], "16 is no check");
        let batch = propose(checking.as_ref(), 13, &[], 3, 1);
        assert_eq!(batch[2], answer, "the check takes the slot of trial 15");
        assert!(batch[..2].iter().all(|p| (p.0[0] - answer.0[0]).abs() > 0.02), "draws avoid its ball");
        // One repeat pending makes two in the ball; a second makes three, and checks stop.
        let one = [answer.clone()];
        assert_eq!(propose(checking.as_ref(), 20, &one, 1, 1), vec![answer.clone()]);
        let two = [answer.clone(), answer.clone()];
        assert_ne!(propose(checking.as_ref(), 20, &two, 1, 1), vec![answer.clone()], "supported");
        // BO ignores the option: its answer is the best trial, with no noise ball to fill.
        let bo =
            ModelStrategy::new(&AlgorithmSettings { strategy: StrategyKind::Bo, ..settings }, 1).unwrap();
        assert_eq!(bo.config.answer_check_every, 0);
    }

    #[test]
    fn a_conditioned_model_checks_the_answer_its_parent_computed_without_computing_its_own() {
        let mut settings = settings(StrategyKind::UboBoltz, 0.02);
        settings.recommendation_kappa = 1.0;
        settings.answer_check_every = 5;
        let strategy = ModelStrategy::new(&settings, 1).unwrap();
        let (data, more) = (dataset(10), dataset(11));
        let parent = fit_concrete(&strategy, &data, 3);
        // The parent has not computed its answer: a child computes its own when it checks.
        let unaware = parent.conditioned(&more).unwrap();
        assert_eq!(unaware.inherited_answer, None);
        let own = unaware.answer_point().unwrap();
        assert_eq!(propose(&unaware, 15, &[], 1, 1), vec![own]);

        let answer = parent.answer_point().unwrap();
        let child = parent.conditioned(&more).unwrap();
        assert_eq!(child.inherited_answer, Some(answer.clone()));
        assert_eq!(propose(&child, 15, &[], 1, 1), vec![answer.clone()], "trial 15 re-queries it");
        assert!(child.recommendation.get().is_none(), "the check did not search for the child's own");
        // Handed on while no descendant computes its own; replaced once one does.
        let grandchild = child.conditioned(&dataset(12)).unwrap();
        assert_eq!(grandchild.inherited_answer, Some(answer));
        let childs_own = child.answer_point().unwrap();
        assert_eq!(child.conditioned(&dataset(12)).unwrap().inherited_answer, Some(childs_own.clone()));
        assert_eq!(propose(&child, 20, &[], 1, 1), vec![childs_own], "its own, once computed");
    }

    #[test]
    fn an_untried_recommendation_beats_every_trial_by_the_rule() {
        let data = dataset(10);
        let mut settings = settings(StrategyKind::UboBoltz, 0.02);
        settings.recommendation_kappa = 1.0;
        let trials_only = ModelStrategy::new(&settings, 1).unwrap();
        settings.recommend_model_optimum = true;
        let searching = ModelStrategy::new(&settings, 1).unwrap();
        let (trials_only, searching) =
            (fit_concrete(&trials_only, &data, 3), fit_concrete(&searching, &data, 3));
        let trial = trials_only.recommend().unwrap();
        assert_eq!((trial.method, trial.point.as_ref()), (RecommendationMethod::RobustIncumbent, None));
        let untried = searching.recommend().unwrap();
        assert_eq!(untried.method, RecommendationMethod::RobustModelOptimum);
        assert_eq!(untried.index, trial.index, "it refines the robust incumbent");
        let point = untried.point.clone().unwrap();
        assert!(data.observations.iter().all(|o| o.x != point), "the point is untried");
        let trial_x = &data.observations[trial.index].x.0;
        assert!((point.0[0] - trial_x[0]).abs() <= 2.0 * 0.02 + 1e-12, "inside the trial's noise ball");
        // Recompute the rule at both points from the same ensemble: the answer is better.
        let ensemble = searching.ensemble.as_ref().unwrap();
        let transform = &searching.config.transform;
        let rule = |x: &[f64]| {
            let (mut g, mut s) = ([0.0], [0.0]);
            unscented_outcome(ensemble, transform, x, &mut g, &mut AcquisitionWorkspace::default()).unwrap();
            unscented_spread(ensemble, transform, x, &mut s).unwrap();
            (g[0], s[0])
        };
        let (g, s) = rule(&point.0);
        assert_eq!((untried.robust_value, untried.robust_std_dev), (Some(g), Some(s)));
        let (g_trial, s_trial) = rule(&data.observations[trial.index].x.0);
        assert!(g + s < g_trial + s_trial, "{g} + {s} against the trial's {g_trial} + {s_trial}");
        // Proposals do not depend on it: the search changes the answer, not the trials.
        let ctx = ProposalContext { next_trial_index: 10, pending: &[] };
        let propose =
            |model: &ModelFit| model.propose(&ctx, 2, &mut stage_rng(3, 10, Stage::Propose, 0)).unwrap();
        assert_eq!(propose(&trials_only), propose(&searching));
    }

    /// The EXACT path end to end: no sigma points (identity rule, no quadrature error), the
    /// recommendation's ĝ and s are the integrated posterior's own moments, the answer stays
    /// in the best trial's noise ball, and Boltzmann draws keep out of each other's ball.
    #[test]
    fn the_exact_integral_serves_the_whole_robust_strategy() {
        let data = dataset(10);
        let mut settings = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, 1);
        settings.input_noise = vec![0.02];
        settings.initial_trials = 5;
        settings.kernel = KernelKind::SquaredExponentialArd;
        settings.unscented_variant = UnscentedVariant::Exact;
        let strategy = ModelStrategy::new(&settings, 1).unwrap();
        assert_eq!(strategy.config.transform.n_points(), 1, "no sigma points");
        assert!(strategy.config.reference.is_none(), "no quadrature error to estimate");
        let model = fit_concrete(&strategy, &data, 3);
        let answer = model.recommend().unwrap();
        assert_eq!(answer.method, RecommendationMethod::RobustModelOptimum);
        let point = answer.point.clone().unwrap();
        assert!((point.0[0] - data.observations[answer.index].x.0[0]).abs() <= 2.0 * 0.02 + 1e-12);
        // ĝ and s at the answer: the integrated ensemble's mixture moments, directly.
        use crate::posterior::Posterior;
        let ensemble = model.ensemble.as_ref().unwrap();
        let (mut sum, mut sum_sq, mut within) = (0.0_f64, 0.0_f64, 0.0_f64);
        for sample in 0..ensemble.n_samples() {
            let (mut mean, mut variance) = ([0.0], [0.0]);
            let xs = MatRef::from_row_major_slice(&point.0, 1, 1);
            ensemble.predict_sample(sample, xs, &mut mean, &mut variance);
            (sum, sum_sq, within) = (sum + mean[0], sum_sq + mean[0] * mean[0], within + variance[0]);
        }
        let count = ensemble.n_samples() as f64;
        let spread = (within / count + (sum_sq / count - (sum / count).powi(2)).max(0.0)).sqrt();
        assert!((answer.robust_value.unwrap() - sum / count).abs() < 1e-9);
        assert!((answer.robust_std_dev.unwrap() - spread).abs() < 1e-9);
        let ctx = ProposalContext { next_trial_index: 10, pending: &[] };
        let draws = model.propose(&ctx, 3, &mut stage_rng(3, 10, Stage::Propose, 0)).unwrap();
        assert_eq!(draws.len(), 3);
        assert!(closest(&draws, &[]) >= 0.02, "draws keep out of each other's noise ball");
        // EXACT needs the squared-exponential kernel, and says so at build time.
        settings.kernel = KernelKind::Spartan;
        let message = ModelStrategy::new(&settings, 1).err().unwrap().to_string();
        assert!(message.contains("SQUARED_EXPONENTIAL_ARD"), "{message}");
    }

    /// A lone evaluation far below its neighbours (a lucky draw at a cliff edge): s_g at it is
    /// small, since f was observed right there, but ĝ there rests on that one value. The
    /// support error sees it, and the answer moves to a trial its neighbours confirm.
    #[test]
    fn the_support_error_keeps_a_lone_lucky_trial_from_winning() {
        let mut data = dataset(16);
        let lucky = data.observations.len();
        data.observations.push(Observation { x: UnitPoint(vec![0.62]), y: -2.5, executed: None });
        let build = |support: bool| {
            let mut settings = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, 1);
            settings.input_noise = vec![0.02];
            settings.initial_trials = 5;
            settings.recommend_model_optimum = false;
            settings.recommendation_support_error = support;
            ModelStrategy::new(&settings, 1).unwrap()
        };
        let (plain, supported) =
            (fit_concrete(&build(false), &data, 4), fit_concrete(&build(true), &data, 4));
        let ensemble = supported.ensemble.as_ref().unwrap();
        let transform = &supported.config.transform;
        let gap = |i: usize| {
            let x = &data.observations[i].x.0;
            let mut g = [0.0];
            unscented_outcome(ensemble, transform, x, &mut g, &mut AcquisitionWorkspace::default()).unwrap();
            crate::acquisition::support_gap(ensemble, transform, x, i, g[0]).unwrap()
        };
        let basin = (0..lucky).min_by(|&a, &b| {
            let distance = |i: usize| (data.observations[i].x.0[0] - 0.3).abs();
            distance(a).total_cmp(&distance(b))
        });
        let basin = basin.unwrap();
        assert!(
            gap(lucky) > 1.5 * gap(basin),
            "lone trial {} against the basin's {}",
            gap(lucky),
            gap(basin)
        );
        assert_eq!(plain.recommend().unwrap().index, lucky, "without it the lucky trial wins");
        let answer = supported.recommend().unwrap();
        assert_ne!(answer.index, lucky, "with it the answer has support");
        assert!(answer.robust_std_dev.unwrap() >= gap(answer.index));
    }

    #[test]
    fn warm_start_hands_on_the_hyperparameter_samples() {
        let data = dataset(6);
        let strategy = strategy(StrategyKind::UboBoltz, 0.02, HyperparameterMethod::Mcmc);
        let model = fit(&strategy, &data, 8);
        let warm = model.warm_start().unwrap();
        assert_eq!(warm.hyperparameter_samples.len(), 3);
        let refit = strategy.fit(&data, Some(&warm), &mut stage_rng(8, 6, Stage::Fit, 0)).unwrap();
        assert_eq!(refit.n_observations(), 6);
        let conditioned = model.condition_on(&dataset(7)).unwrap();
        assert_eq!(conditioned.n_observations(), 7);
        let kept = conditioned.warm_start().unwrap();
        assert_eq!(kept.hyperparameter_samples, warm.hyperparameter_samples, "conditioning keeps them");
        assert_eq!(kept.fitted_observations, 6, "and the count they were sampled on");
    }

    #[test]
    fn an_adopted_warm_start_is_its_fit_proposals_and_answer_included() {
        for robust in [false, true] {
            let strategy = short_chain_strategy(StrategyKind::UboBoltz, robust);
            let data = dataset(12);
            let fitted = fit(&strategy, &data, 4);
            let warm = fitted.warm_start().unwrap();
            assert!(warm.model_seed.is_some(), "a fit names the seed of its lazy state");
            let adopt = |warm: &WarmStart, data: &Dataset| {
                strategy.adopt(data, warm, &mut stage_rng(9, 0, Stage::Fit, 0)).unwrap().expect("adopted")
            };
            let adopted = adopt(&warm, &data);
            let pending = [UnitPoint(vec![0.3])];
            assert_eq!(
                propose(adopted.as_ref(), 12, &pending, 3, 5),
                propose(fitted.as_ref(), 12, &pending, 3, 5),
                "robust {robust}: the same proposals"
            );
            assert_eq!(adopted.recommend(), fitted.recommend(), "robust {robust}: the same answer");
            assert_eq!(adopted.warm_start(), Some(warm.clone()));
            // Without the seed the model is the same but its lazy state is drawn anew.
            let unseeded = adopt(&WarmStart { model_seed: None, ..warm.clone() }, &data);
            assert_eq!(unseeded.recommend().map(|r| r.index), fitted.recommend().map(|r| r.index));
            // On newer data it is the fit conditioned on them, and the next fit from it burns
            // in for every report since the samples were drawn.
            let grown = dataset(15);
            let later = adopt(&warm, &grown);
            assert_eq!(later.n_observations(), 15);
            assert_eq!(later.warm_start().unwrap().fitted_observations, 12);
            if !robust {
                // The paper's answer is a function of the ensemble alone (no seeded search).
                let conditioned = fitted.condition_on(&grown).unwrap();
                assert_eq!(later.recommend(), conditioned.recommend());
            }
            // Nothing to rebuild: no samples, samples of another layout, no data.
            let mut rng = stage_rng(9, 0, Stage::Fit, 0);
            let empty = WarmStart { hyperparameter_samples: vec![], ..warm.clone() };
            assert!(strategy.adopt(&data, &empty, &mut rng).unwrap().is_none());
            let other = WarmStart { hyperparameter_samples: vec![vec![0.1; 2]], ..warm.clone() };
            assert!(strategy.adopt(&data, &other, &mut rng).unwrap().is_none());
            assert!(strategy.adopt(&Dataset::default(), &warm, &mut rng).unwrap().is_none());
        }
    }

    #[test]
    fn the_paper_sampler_is_available() {
        let data = dataset(6);
        let mut settings = settings(StrategyKind::UboBoltz, 0.02);
        settings.boltzmann_sampler = BoltzmannSampler::MetropolisHastings;
        let mut model = ModelSettings::from_algorithm(&settings);
        model.hyperparameters = HyperparameterMethod::Map;
        let selection = SelectionSettings {
            greedy: GreedySettings { evaluations_per_dim: 200, ..GreedySettings::default() },
            paper_steps_per_dim: 200,
            ..SelectionSettings::default()
        };
        let strategy = ModelStrategy::with_model(&settings, 1, model, selection).unwrap();
        let fitted = fit(&strategy, &data, 9);
        let draws = propose(fitted.as_ref(), 6, &[], 2, 9);
        assert_ne!(draws[0], draws[1]);
    }

    #[test]
    fn force_jump_detects_a_point_replayed_three_times() {
        let strategy = strategy(StrategyKind::Ubo, 0.02, HyperparameterMethod::Map);
        let mut data = dataset(5);
        for y in [0.1, -0.2, 0.3] {
            data.observations.push(Observation { x: UnitPoint(vec![0.42]), y, executed: None });
        }
        let fit = ModelFit::new(Arc::clone(&strategy.config), data.clone(), None, 0);
        assert!(fit.is_stuck(&[0.4201]));
        assert!(!fit.is_stuck(&[0.43]));
        data.observations.pop();
        let fit = ModelFit::new(Arc::clone(&strategy.config), data, None, 0);
        assert!(!fit.is_stuck(&[0.42]), "only two repeats so far");
    }

    #[test]
    fn bad_settings_are_rejected_at_build_time() {
        let mut settings = settings(StrategyKind::Ubo, 0.02);
        settings.unscented_kappa = -5.0;
        assert!(ModelStrategy::new(&settings, 1).is_err());
        let settings = settings_with_dims(StrategyKind::Bo);
        assert!(ModelStrategy::new(&settings, 1).is_err());
        assert!(ModelStrategy::new(&AlgorithmSettings::paper_defaults(StrategyKind::Sobol, 1), 1).is_err());
    }

    fn settings_with_dims(kind: StrategyKind) -> AlgorithmSettings {
        AlgorithmSettings::paper_defaults(kind, 3)
    }
}
