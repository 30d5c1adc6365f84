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

    /// The observations a model of this data is fitted to, as indices in trial order: all of
    /// them up to [`MODEL_MAX_OBSERVATIONS`]. Beyond it, the data is cut into epochs of
    /// [`MODEL_SUBSET_SLACK`] trials: at each epoch's start the first n₀ observations are
    /// reduced to [`MODEL_SUBSET_BASE`] by [`Dataset::model_subset`], and every later
    /// observation joins until the next epoch. So the model sees 200–299 points whatever n,
    /// and within an epoch new data only joins, which keeps conditioning a fitted model on a
    /// report, and carrying its moments forward, as cheap as for a small study.
    ///
    /// Why a subset and not all points: a GP costs O(n³) per hyperparameter sample to fit and
    /// O(n²) per prediction, and robopt keeps moments of n × (candidates × sigma points); at
    /// n = 1 000 a slice-sampled refit takes minutes and a study's moments a gigabyte.
    pub fn model_observations(&self) -> Vec<usize> {
        let n = self.observations.len();
        if n < MODEL_MAX_OBSERVATIONS {
            return (0..n).collect();
        }
        let epoch_start =
            MODEL_MAX_OBSERVATIONS + (n - MODEL_MAX_OBSERVATIONS) / MODEL_SUBSET_SLACK * MODEL_SUBSET_SLACK;
        let mut kept = subset(&self.observations[..epoch_start], MODEL_SUBSET_BASE);
        kept.extend(epoch_start..n);
        kept
    }

    /// `max` of the observations, as indices in trial order: the best half of `max` by value
    /// (where the incumbent, the recommendation and the acquisition's interest lie) and the
    /// other half spread over the rest of the domain by farthest-point selection (so the model
    /// still knows where it is bad). Deterministic: the same data gives the same subset.
    pub fn model_subset(&self, max: usize) -> Vec<usize> {
        subset(&self.observations, max)
    }
}

/// [`Dataset::model_subset`] of a slice of observations (no copy of them).
fn subset(observations: &[Observation], max: usize) -> Vec<usize> {
    let n = observations.len();
    if n <= max {
        return (0..n).collect();
    }
    let mut by_value: Vec<usize> = (0..n).collect();
    by_value.sort_by(|&a, &b| observations[a].y.total_cmp(&observations[b].y).then(a.cmp(&b)));
    let best = max / 2;
    let mut chosen = vec![false; n];
    let mut nearest = vec![f64::INFINITY; n];
    let take = |index: usize, chosen: &mut [bool], nearest: &mut [f64]| {
        chosen[index] = true;
        let centre = &observations[index].x.0;
        for (other, distance) in nearest.iter_mut().enumerate() {
            let d2: f64 = observations[other].x.0.iter().zip(centre).map(|(a, b)| (a - b) * (a - b)).sum();
            *distance = distance.min(d2);
        }
    };
    for &index in &by_value[..best] {
        take(index, &mut chosen, &mut nearest);
    }
    for _ in best..max {
        // The unchosen point farthest from everything chosen (ties: the earlier trial).
        let far =
            (0..n).filter(|&i| !chosen[i]).max_by(|&a, &b| nearest[a].total_cmp(&nearest[b]).then(b.cmp(&a)));
        // There is always one: fewer than n are chosen.
        let Some(far) = far else { break };
        take(far, &mut chosen, &mut nearest);
    }
    (0..n).filter(|&i| chosen[i]).collect()
}

/// Studies with fewer completed trials are modelled whole; larger ones by
/// [`Dataset::model_observations`], which never gives the model this many. 300 (d = 4, this
/// repository's 2-core machine): a slice-sampled refit on ≤ 300 points takes seconds in the
/// background and a Suggest stays near its n = 200 cost; chosen by the latency measurements
/// in docs/performance.md, not by quality on any benchmark.
pub const MODEL_MAX_OBSERVATIONS: usize = 300;
/// What a large study's data is reduced to at the start of each epoch.
pub const MODEL_SUBSET_BASE: usize = 200;
/// Trials per epoch: observations that join the subset before it is chosen again.
pub const MODEL_SUBSET_SLACK: usize = MODEL_MAX_OBSERVATIONS - MODEL_SUBSET_BASE;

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
    /// An untried point: the local minimizer of ĝ + κ·s_g next to the robust incumbent,
    /// better than every trial by that rule (`recommend_model_optimum`).
    RobustModelOptimum,
}

impl RecommendationMethod {
    /// The name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Self::RobustIncumbent => "robust_incumbent",
            Self::UnscentedIncumbent => "unscented_incumbent",
            Self::BestObserved => "best_observed",
            Self::RobustModelOptimum => "robust_model_optimum",
        }
    }
}

/// The model's current answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Recommendation {
    /// Index into the fitted [`Dataset`]'s observations: the recommended trial, or for a
    /// [`RecommendationMethod::RobustModelOptimum`] the trial whose neighbourhood it refines.
    pub index: usize,
    /// The recommended point when no trial has tried it (`RobustModelOptimum`), else `None`:
    /// the trial's own point is the answer.
    pub point: Option<UnitPoint>,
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
    /// Observations the previous fit saw (0: unknown, taken as one report before this fit),
    /// so a refit after a burst of reports burns in for each of them.
    pub fitted_observations: usize,
    /// The seed of the previous fit's lazily built state (candidate set, answer search), so
    /// [`Strategy::adopt`] rebuilds that fit exactly, proposals and all (`None`: unknown).
    pub model_seed: Option<u64>,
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

    /// The model of a previous fit rebuilt on `data` from its `warm` state, with no sampling
    /// (a factorization per hyperparameter sample, no MCMC): after a restart, the fit a
    /// stopped process left in its store. On the data that fit saw, and with its
    /// `model_seed`, it is that fit, proposals and answer included; on newer data it is that
    /// fit conditioned on them. `None` when there is nothing to rebuild (a model-free
    /// strategy, no data, or samples that do not fit this strategy's settings): fit instead.
    fn adopt(
        &self,
        _data: &Dataset,
        _warm: &WarmStart,
        _rng: &mut EngineRng,
    ) -> Result<Option<Arc<dyn FittedModel>>, EngineError> {
        Ok(None)
    }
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
            // An untried recommendation must be a point that can run as scored: integers would
            // be rounded away from it, and categorical vertices have no neighbourhood.
            let continuous = space
                .parameters()
                .iter()
                .all(|p| matches!(p.kind, crate::space::ParameterKind::Double { .. }));
            let settings = AlgorithmSettings {
                categorical_blocks: space.categorical_blocks(),
                recommend_model_optimum: settings.recommend_model_optimum && continuous,
                ..settings.clone()
            };
            Ok(Arc::new(ModelStrategy::new(&settings, dim)?))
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
            point: None,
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

    fn dataset(points: &[(Vec<f64>, f64)]) -> Dataset {
        Dataset {
            observations: points
                .iter()
                .map(|(x, y)| Observation { x: UnitPoint(x.clone()), y: *y, executed: None })
                .collect(),
        }
    }

    #[test]
    fn a_small_study_is_modelled_whole_and_a_large_one_by_its_best_and_a_spread() {
        let small = dataset(&[(vec![0.1], 3.0), (vec![0.5], 1.0)]);
        assert_eq!(small.model_subset(2), [0, 1]);
        // 500 good points packed near 0.2, then 10 poor ones spread over the rest.
        let mut points: Vec<(Vec<f64>, f64)> =
            (0..500).map(|i| (vec![0.2 + 1e-4 * i as f64, 0.2], -(i as f64))).collect();
        points.extend((0..10).map(|k| (vec![0.5 + 0.05 * k as f64, 0.9 - 0.08 * k as f64], 10.0 + k as f64)));
        let data = dataset(&points);
        let subset = data.model_subset(40);
        assert_eq!(subset.len(), 40);
        assert!(subset.windows(2).all(|w| w[0] < w[1]), "trial order, no repeats");
        // The best 20 by value (the last 20 of the cluster) are all in.
        assert!((480..500).all(|i| subset.contains(&i)));
        // Farthest-point selection finds every far point before more of the cluster.
        assert!((500..510).all(|i| subset.contains(&i)), "{subset:?}");
        assert_eq!(data.model_subset(40), subset, "deterministic");
    }

    #[test]
    fn a_large_study_is_reduced_once_per_epoch_and_new_data_only_joins_within_one() {
        let points: Vec<(Vec<f64>, f64)> = crate::sobol::points(2, 0, 700)
            .into_iter()
            .map(|p| {
                let y = (p.0[0] - 0.3).powi(2) + (p.0[1] - 0.6).powi(2);
                (p.0, y)
            })
            .collect();
        let data = dataset(&points);
        let upto = |n: usize| Dataset { observations: data.observations[..n].to_vec() }.model_observations();
        assert_eq!(upto(MODEL_MAX_OBSERVATIONS - 1), (0..MODEL_MAX_OBSERVATIONS - 1).collect::<Vec<_>>());
        let mut previous = upto(MODEL_MAX_OBSERVATIONS);
        assert_eq!(previous.len(), MODEL_SUBSET_BASE);
        for n in MODEL_MAX_OBSERVATIONS + 1..=700 {
            let kept = upto(n);
            assert!(
                (MODEL_SUBSET_BASE..MODEL_MAX_OBSERVATIONS).contains(&kept.len()),
                "n = {n}: {}",
                kept.len()
            );
            assert!(kept.windows(2).all(|w| w[0] < w[1]));
            let new_epoch = (n - MODEL_MAX_OBSERVATIONS).is_multiple_of(MODEL_SUBSET_SLACK);
            if !new_epoch {
                assert_eq!(
                    &kept[..previous.len()],
                    &previous[..],
                    "n = {n}: within an epoch data only joins"
                );
                assert_eq!(kept.last(), Some(&(n - 1)), "and the newest observation is in");
            }
            previous = kept;
        }
    }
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
