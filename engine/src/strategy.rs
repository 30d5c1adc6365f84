//! The engine's API boundary: strategies, fitted models, and what they exchange.
//!
//! As in Vizier's `Designer`, fitting and proposing are separate. [`Strategy::fit`] turns a
//! [`Dataset`] into a [`FittedModel`] (the expensive part: hyperparameters, Cholesky
//! factors); [`FittedModel::propose`] and [`FittedModel::recommend`] only read it. The
//! server therefore fits once per new data and lets every concurrent Suggest draw its own
//! proposal from the same shared model.
//!
//! Values in a [`Dataset`] are oriented for **minimization**: the server negates the values
//! of MAXIMIZE studies before they reach the engine, and negates robust values back.

mod model_based;

pub use crate::config::BoltzmannSampler;
pub use model_based::{ModelStrategy, SelectionSettings};

use crate::config::{AlgorithmSettings, StrategyKind};
use crate::rng::EngineRng;
use crate::space::{SearchSpace, UnitPoint};
use crate::{sobol, EngineError};
use rand::Rng;
use std::sync::Arc;

/// One completed evaluation: the intended point (unit cube), its value (minimized), and
/// where it actually ran if the worker said so.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Where the trial was meant to be evaluated, in the unit cube.
    pub x: UnitPoint,
    /// The observed value, oriented for minimization.
    pub y: f64,
    /// Where it was executed (unit cube), when the worker reported it. Then y = f(executed)
    /// and the GP models f there, integrating the input noise itself; without it y is a
    /// noisy sample of g(x) = E f(x + ε) and the GP is fitted at x.
    pub executed: Option<UnitPoint>,
}

impl Observation {
    /// Where the model places this observation: the executed point if known, else x.
    pub fn model_point(&self) -> &UnitPoint {
        self.executed.as_ref().filter(|e| e.0.len() == self.x.0.len()).unwrap_or(&self.x)
    }
}

/// The completed history a model is fitted to, in trial order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    /// Completed observations, oldest first.
    pub observations: Vec<Observation>,
}

impl Dataset {
    /// Index of the lowest observed value, if any.
    pub fn best_index(&self) -> Option<usize> {
        self.observations.iter().enumerate().min_by(|a, b| a.1.y.total_cmp(&b.1.y)).map(|(idx, _)| idx)
    }
}

/// What a proposal must know beyond the fitted data.
#[derive(Debug, Clone, Copy)]
pub struct ProposalContext<'a> {
    /// How many trials the study already has (all states). The first proposal of this
    /// call becomes trial number `next_trial_index` (0-based), which places it in the
    /// initial design or after it.
    pub next_trial_index: u64,
    /// Points of trials that are leased but not yet reported. Greedy strategies must not
    /// propose them again.
    pub pending: &'a [UnitPoint],
}

/// How the recommendation was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecommendationMethod {
    /// The observed point with the best ĝ + κ·s_g, κ > 0 (UBO strategies, robust preset).
    RobustIncumbent,
    /// The observed point with the best unscented outcome ĝ (UBO strategies, paper).
    UnscentedIncumbent,
    /// The observed point with the best value.
    BestObserved,
}

impl RecommendationMethod {
    /// The name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Self::RobustIncumbent => "robust_incumbent",
            Self::UnscentedIncumbent => "unscented_incumbent",
            Self::BestObserved => "best_observed",
        }
    }
}

/// The model's current answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Recommendation {
    /// Index into the fitted [`Dataset`]'s observations.
    pub index: usize,
    /// The model's robust estimate ĝ at that point (minimization-oriented, in the units
    /// of the dataset's values), if a model backs the answer.
    pub robust_value: Option<f64>,
    /// The posterior standard deviation s_g of that estimate, if a model backs the answer.
    pub robust_std_dev: Option<f64>,
    /// How the point was chosen.
    pub method: RecommendationMethod,
}

/// Opaque state carried from one fit to the next (e.g. the last MCMC sample) so that a
/// refit warm-starts instead of starting from the prior.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WarmStart {
    /// Hyperparameter vectors of the previous fit, last sample last.
    pub hyperparameter_samples: Vec<Vec<f64>>,
}

/// A way of choosing trials. Stateless: everything it needs is in its arguments.
pub trait Strategy: Send + Sync {
    /// Which strategy this is.
    fn kind(&self) -> StrategyKind;

    /// Fits a model to `data`. Cheap for model-free strategies. `warm_start` comes from the
    /// previous fit of the same study, if the caller kept it.
    fn fit(
        &self,
        data: &Dataset,
        warm_start: Option<&WarmStart>,
        rng: &mut EngineRng,
    ) -> Result<Arc<dyn FittedModel>, EngineError>;
}

/// A model fitted to one dataset. Proposing and recommending never change it, so one
/// fitted model may serve many concurrent calls.
pub trait FittedModel: Send + Sync {
    /// Number of observations the model was fitted to.
    fn n_observations(&self) -> usize;

    /// Proposes `count` points (unit cube) for new trials.
    fn propose(
        &self,
        ctx: &ProposalContext<'_>,
        count: usize,
        rng: &mut EngineRng,
    ) -> Result<Vec<UnitPoint>, EngineError>;

    /// The current answer, or `None` when there are no observations.
    fn recommend(&self) -> Option<Recommendation>;

    /// State to warm-start the next fit with.
    fn warm_start(&self) -> Option<WarmStart> {
        None
    }

    /// Computes now the state every proposal of this model shares (incumbent, sampler
    /// candidate set, and for UBO_BOLTZ the moments at the candidates that models
    /// conditioned on it inherit), so a caller can pay for it off the request path.
    /// This model's proposals are the same whether or not it was called; models conditioned
    /// on it afterwards re-score its candidate set instead of building their own.
    fn prepare(&self) {}

    /// Whether proposals starting at trial number `next_trial_index` are independent draws
    /// given the model, so that concurrent callers may propose at the same time without
    /// seeing each other's points (UBO_BOLTZ past its initial design). Greedy and design
    /// proposals are not: they depend on every pending point, and two callers with the same
    /// view would propose the same point.
    fn independent_proposals(&self, _next_trial_index: u64) -> bool {
        false
    }

    /// Approximate heap bytes the model holds (its factorizations dominate), so a cache can
    /// bound its memory.
    fn memory_bytes(&self) -> usize {
        std::mem::size_of_val(self)
    }

    /// The same model (hyperparameters fixed) conditioned on `data`, a superset of the data
    /// it was fitted to. The server uses it when reports arrive while a fit is in flight:
    /// docs/design.md §4.14 allows a stale fit to serve a Suggest only once conditioned on all
    /// data.
    fn condition_on(&self, data: &Dataset) -> Result<Arc<dyn FittedModel>, EngineError>;
}

/// Builds the strategy a study asked for. BO, UBO and UBO_BOLTZ are [`ModelStrategy`]s;
/// invalid unscented or Boltzmann settings are [`EngineError::InvalidSetting`].
pub fn build_strategy(
    settings: &AlgorithmSettings,
    space: &SearchSpace,
) -> Result<Arc<dyn Strategy>, EngineError> {
    let dim = space.dim();
    if settings.input_noise.len() != dim {
        return Err(EngineError::DimensionMismatch { expected: dim, got: settings.input_noise.len() });
    }
    match settings.strategy {
        StrategyKind::Sobol => Ok(Arc::new(SobolStrategy { dim })),
        StrategyKind::Random => Ok(Arc::new(RandomStrategy { dim })),
        StrategyKind::UboBoltz | StrategyKind::Ubo | StrategyKind::Bo => {
            Ok(Arc::new(ModelStrategy::new(settings, dim)?))
        }
    }
}

/// The unscrambled Sobol sequence: trial number i gets Sobol point i (zero point skipped),
/// so the design is the same whatever the concurrency.
#[derive(Debug, Clone)]
pub struct SobolStrategy {
    dim: usize,
}

/// Independent uniform draws from the unit cube.
#[derive(Debug, Clone)]
pub struct RandomStrategy {
    dim: usize,
}

/// The fitted "model" of a model-free strategy: it only remembers the best observation.
struct ModelFree {
    kind: StrategyKind,
    dim: usize,
    n_observations: usize,
    best: Option<usize>,
}

impl Strategy for SobolStrategy {
    fn kind(&self) -> StrategyKind {
        StrategyKind::Sobol
    }

    fn fit(
        &self,
        data: &Dataset,
        _: Option<&WarmStart>,
        _: &mut EngineRng,
    ) -> Result<Arc<dyn FittedModel>, EngineError> {
        Ok(Arc::new(ModelFree::new(StrategyKind::Sobol, self.dim, data)))
    }
}

impl Strategy for RandomStrategy {
    fn kind(&self) -> StrategyKind {
        StrategyKind::Random
    }

    fn fit(
        &self,
        data: &Dataset,
        _: Option<&WarmStart>,
        _: &mut EngineRng,
    ) -> Result<Arc<dyn FittedModel>, EngineError> {
        Ok(Arc::new(ModelFree::new(StrategyKind::Random, self.dim, data)))
    }
}

impl ModelFree {
    fn new(kind: StrategyKind, dim: usize, data: &Dataset) -> Self {
        Self { kind, dim, n_observations: data.observations.len(), best: data.best_index() }
    }
}

impl FittedModel for ModelFree {
    fn n_observations(&self) -> usize {
        self.n_observations
    }

    fn propose(
        &self,
        ctx: &ProposalContext<'_>,
        count: usize,
        rng: &mut EngineRng,
    ) -> Result<Vec<UnitPoint>, EngineError> {
        Ok(match self.kind {
            StrategyKind::Sobol => sobol::points(self.dim, ctx.next_trial_index, count),
            _ => (0..count).map(|_| uniform_point(self.dim, rng)).collect(),
        })
    }

    fn recommend(&self) -> Option<Recommendation> {
        self.best.map(|index| Recommendation {
            index,
            robust_value: None,
            robust_std_dev: None,
            method: RecommendationMethod::BestObserved,
        })
    }

    fn condition_on(&self, data: &Dataset) -> Result<Arc<dyn FittedModel>, EngineError> {
        Ok(Arc::new(ModelFree::new(self.kind, self.dim, data)))
    }
}

/// A uniform draw from [0, 1)^dim.
pub fn uniform_point(dim: usize, rng: &mut EngineRng) -> UnitPoint {
    UnitPoint((0..dim).map(|_| rng.random::<f64>()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{stage_rng, Stage};
    use crate::space::{Parameter, ParameterKind, Scale};

    fn space(dim: usize) -> SearchSpace {
        SearchSpace::new(
            (0..dim)
                .map(|i| Parameter {
                    name: format!("x{i}"),
                    kind: ParameterKind::Double { min: 0.0, max: 1.0, scale: Scale::Linear },
                })
                .collect(),
        )
        .expect("valid space")
    }

    fn data() -> Dataset {
        Dataset {
            observations: vec![
                Observation { x: UnitPoint(vec![0.1, 0.2]), y: 3.0, executed: None },
                Observation { x: UnitPoint(vec![0.3, 0.2]), y: -1.0, executed: None },
                Observation { x: UnitPoint(vec![0.5, 0.2]), y: 2.0, executed: None },
            ],
        }
    }

    #[test]
    fn sobol_proposals_continue_the_sequence_from_the_trial_index() {
        let settings = AlgorithmSettings::paper_defaults(StrategyKind::Sobol, 2);
        let strategy = build_strategy(&settings, &space(2)).expect("sobol is available");
        let mut rng = stage_rng(0, 0, Stage::Fit, 0);
        let model = strategy.fit(&data(), None, &mut rng).expect("fit");
        let ctx = ProposalContext { next_trial_index: 3, pending: &[] };
        let got = model.propose(&ctx, 2, &mut rng).expect("propose");
        assert_eq!(got, sobol::points(2, 3, 2));
        assert_eq!(model.recommend().map(|r| r.index), Some(1));
    }

    #[test]
    fn random_proposals_depend_on_the_rng_only() {
        let settings = AlgorithmSettings::paper_defaults(StrategyKind::Random, 2);
        let strategy = build_strategy(&settings, &space(2)).expect("random is available");
        let model =
            strategy.fit(&Dataset::default(), None, &mut stage_rng(1, 0, Stage::Fit, 0)).expect("fit");
        let ctx = ProposalContext { next_trial_index: 0, pending: &[] };
        let a = model.propose(&ctx, 3, &mut stage_rng(1, 0, Stage::Propose, 0)).expect("propose");
        let b = model.propose(&ctx, 3, &mut stage_rng(1, 0, Stage::Propose, 0)).expect("propose");
        let c = model.propose(&ctx, 3, &mut stage_rng(2, 0, Stage::Propose, 0)).expect("propose");
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(model.recommend().is_none());
    }
}
