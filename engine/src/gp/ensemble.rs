//! The fitted model the strategies use: one factorized GP per hyperparameter sample.
//!
//! [`fit_ensemble`] standardizes (or not) the outputs, builds the log posterior of the
//! hyperparameters, and either slice-samples it (burn-in sweeps from the previous fit's last
//! sample — 100 as the paper does, or the robust preset's 10 — or 100 from the prior means when
//! there is none, then 10 kept sweeps, consecutive as the paper keeps them or every 5th under
//! the robust preset: docs/design.md §4.4) or finds its MAP, then factorizes one GP per kept
//! vector. Predictions are per sample, in the dataset's units; acquisitions average over
//! samples ([`GpEnsemble::mean_all`] does it for the mean).

use super::{FactorizedGp, OutputTransform, PredictWorkspace};
use crate::config::{AlgorithmSettings, HyperparameterMethod, OutputScaling, StrategyKind, UnscentedVariant};
use crate::hyper::{maximize_posterior, HyperLayout, HyperTarget, MapSettings, NoiseModel};
use crate::kernel::{KernelSpec, PointSet, TrainingKernel};
use crate::mcmc::{run_chain_within, Brackets, CoordinateTarget, SliceSettings};
use crate::posterior::Posterior;
use crate::rng::EngineRng;
use crate::strategy::{Dataset, WarmStart};
use crate::EngineError;
use faer::MatRef;

/// Burn-in of a fit with no usable previous sample: the authors' 100 sweeps from the prior
/// means (docs/design.md §4.4), under every preset.
pub const COLD_BURN_IN_SWEEPS: usize = crate::config::PAPER_BURN_IN_SWEEPS;

/// Everything that shapes the GP model, resolved from a study's [`AlgorithmSettings`].
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSettings {
    /// The covariance function (Spartan with the paper's constants by default).
    pub kernel: KernelSpec,
    /// Slice sampling (default) or MAP.
    pub hyperparameters: HyperparameterMethod,
    /// Standardized (default) or raw outputs.
    pub output_scaling: OutputScaling,
    /// Fixed σ_n² relative to the signal variance, used unless the noise is learned.
    pub observation_noise: f64,
    /// Learn log σ_n² as one more hyperparameter (prior in [`crate::hyper`]).
    pub learn_observation_noise: bool,
    /// Fit the GP at the executed points of observations that have one (a model of f);
    /// otherwise every observation sits at its intended point.
    pub use_executed_points: bool,
    /// Input-noise standard deviations (unit-cube units) over which every prediction is
    /// integrated in closed form: the ensemble's posterior is then of g(x) = E f(x + ε),
    /// not of f ([`crate::kernel::NoiseIntegral`], squared-exponential kernel only). `None`:
    /// predictions of f, integrated (if at all) by a sigma-point rule outside.
    pub integrated_input_noise: Option<Vec<f64>>,
    /// Slice-sampling sweeps discarded by a fit that starts from the prior means (100).
    pub burn_in_sweeps: usize,
    /// Slice-sampling sweeps discarded by a fit that starts from the previous fit's last
    /// sample, per report since that fit ([`warm_burn_in`]): that point is already a draw
    /// from a posterior a few reports away, so the chain only has to follow the change (the
    /// paper: 100, the same as a cold start; the robust preset:
    /// [`crate::config::ROBUST_WARM_BURN_IN_SWEEPS`]).
    pub warm_burn_in_sweeps: usize,
    /// Slice-sampling sweeps kept, one GP each (10). MAP always gives one GP.
    pub n_samples: usize,
    /// Slice-sampler constants (width 6, ≤ 10 step-out steps per side, adaptive widths for
    /// warm refits under the robust preset).
    pub slice: SliceSettings,
    /// MAP search budget.
    pub map: MapSettings,
}

impl ModelSettings {
    /// The model a study's settings ask for, with the paper's sampler budget.
    pub fn from_algorithm(settings: &AlgorithmSettings) -> Self {
        Self {
            kernel: KernelSpec::from_settings(settings.kernel, settings.additive_kernel),
            hyperparameters: settings.hyperparameters,
            output_scaling: settings.output_scaling,
            observation_noise: settings.observation_noise,
            learn_observation_noise: settings.learn_observation_noise,
            use_executed_points: settings.use_executed_parameters,
            integrated_input_noise: (settings.unscented_variant == UnscentedVariant::Exact
                && settings.strategy != StrategyKind::Bo
                && settings.has_input_noise())
            .then(|| settings.input_noise.clone()),
            burn_in_sweeps: COLD_BURN_IN_SWEEPS,
            warm_burn_in_sweeps: settings.warm_burn_in_sweeps,
            n_samples: 10,
            slice: SliceSettings {
                sweeps_per_sample: settings.mcmc_thinning,
                adaptive_width_per_sd: Some(settings.slice_width_sds).filter(|k| *k > 0.0),
                ..SliceSettings::default()
            },
            map: MapSettings::default(),
        }
    }

    /// The hyperparameter layout for input dimension `dim`.
    pub fn layout(&self, dim: usize) -> HyperLayout {
        HyperLayout {
            kernel: self.kernel.clone(),
            dim,
            noise: if self.learn_observation_noise {
                NoiseModel::Learned
            } else {
                NoiseModel::Fixed(self.observation_noise)
            },
        }
    }

    /// Checks the settings for a `dim`-dimensional study.
    pub(crate) fn validate(&self, dim: usize) -> Result<(), EngineError> {
        if dim == 0 {
            return Err(EngineError::InvalidSetting("the model needs at least one input dimension".into()));
        }
        self.kernel.validate()?;
        if let Some(noise) = &self.integrated_input_noise {
            if self.kernel != KernelSpec::SquaredExponentialArd {
                return Err(EngineError::InvalidSetting(
                    "the EXACT noise integral needs kernel SQUARED_EXPONENTIAL_ARD without additive_kernel (no \
                     other kernel has a closed form here); choose that kernel or another unscented variant"
                        .into(),
                ));
            }
            if noise.len() != dim || noise.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
                return Err(EngineError::InvalidSetting(format!(
                    "the integrated input noise needs {dim} finite standard deviations ≥ 0, got {noise:?}"
                )));
            }
        }
        let noise_ok = self.observation_noise.is_finite() && self.observation_noise >= 0.0;
        if !self.learn_observation_noise && !noise_ok {
            return Err(EngineError::InvalidSetting(format!(
                "observation_noise must be finite and ≥ 0, got {}",
                self.observation_noise
            )));
        }
        if self.hyperparameters == HyperparameterMethod::Mcmc && self.n_samples == 0 {
            return Err(EngineError::InvalidSetting("n_samples must be at least 1".into()));
        }
        let slice = &self.slice;
        if !(slice.width.is_finite() && slice.width > 0.0) {
            return Err(EngineError::InvalidSetting(format!(
                "slice width must be positive, got {}",
                slice.width
            )));
        }
        Ok(())
    }
}

/// One factorized GP per hyperparameter sample, on one dataset.
#[derive(Debug, Clone)]
pub struct GpEnsemble {
    settings: ModelSettings,
    layout: HyperLayout,
    samples: Vec<Vec<f64>>,
    members: Vec<FactorizedGp>,
    transform: OutputTransform,
    /// Observations the hyperparameters were sampled on (a conditioned ensemble keeps its
    /// fit's), handed to the next fit's warm start.
    sampled_observations: usize,
    /// Log-posterior evaluations the fit made (0 after [`GpEnsemble::condition_on`]), and how
    /// many needed no factorization.
    evaluations: usize,
    cached_evaluations: usize,
}

/// The dataset as points, model-unit residuals and transform, after validation.
fn prepare(
    data: &Dataset,
    dim: usize,
    settings: &ModelSettings,
) -> Result<(PointSet, Vec<f64>, OutputTransform), EngineError> {
    let scaling = settings.output_scaling;
    let place = |o: &'_ crate::strategy::Observation| {
        if settings.use_executed_points {
            o.model_point().0.clone()
        } else {
            o.x.0.clone()
        }
    };
    if data.observations.is_empty() {
        return Err(EngineError::InvalidSetting("a GP needs at least one observation".into()));
    }
    // Executed points, where reported, are where f was observed (see `Observation`).
    let placed: Vec<Vec<f64>> = data.observations.iter().map(place).collect();
    let points = PointSet::from_rows(dim, placed.iter().map(Vec::as_slice))?;
    if let Some(bad) = data
        .observations
        .iter()
        .zip(&placed)
        .position(|(o, p)| !o.y.is_finite() || p.iter().any(|v| !v.is_finite()))
    {
        return Err(EngineError::Numerical(format!(
            "observation {bad} has a non-finite coordinate or value"
        )));
    }
    let ys: Vec<f64> = data.observations.iter().map(|o| o.y).collect();
    let transform = OutputTransform::fit(scaling, &ys);
    let residual = ys.iter().map(|&y| transform.to_model(y) - transform.prior_mean).collect();
    Ok((points, residual, transform))
}

/// Factorizes one GP per sample on the given training set.
fn factorize_members(
    settings: &ModelSettings,
    layout: &HyperLayout,
    points: PointSet,
    residual: &[f64],
    transform: OutputTransform,
    samples: &[Vec<f64>],
) -> Result<Vec<FactorizedGp>, EngineError> {
    let Some(first) = samples.first() else {
        return Err(EngineError::InvalidSetting(
            "an ensemble needs at least one hyperparameter sample".into(),
        ));
    };
    let mut kernel = TrainingKernel::new(layout.kernel.clone(), points, &first[..layout.n_kernel()]);
    let integrated = settings.integrated_input_noise.as_deref();
    samples
        .iter()
        .map(|hyper| FactorizedGp::fit(&mut kernel, layout, hyper, residual, transform, integrated))
        .collect()
}

/// The burn-in of a warm-started chain on `observations` points whose start was fitted on
/// `warm`'s: [`ModelSettings::warm_burn_in_sweeps`] per report since (one for a refit on
/// the same data or an unknown count), never more than a cold start's (unless the warm
/// budget itself is larger). A dataset smaller than the warm start's was replaced (a large
/// study's subset moved to a new epoch), so it gets the cold start's count.
///
/// Why per report: a BACKGROUND study refits once per burst of reports, and with instant
/// evaluators a burst is several reports, each moving the posterior. 10 sweeps after 4
/// reports left push4 with four workers resolved worse than one worker (+0.219 ± 0.186 on the
/// full protocol); 50 sweeps made it level (+0.007 ± 0.172) — docs/quality.md. A refit one
/// report after the last (every SYNCHRONOUS one-worker refit) keeps exactly the old budget.
pub fn warm_burn_in(settings: &ModelSettings, warm: &WarmStart, observations: usize) -> usize {
    let reports = match warm.fitted_observations {
        0 => 1,
        fitted if observations >= fitted => (observations - fitted).max(1),
        _ => usize::MAX,
    };
    let cap = settings.burn_in_sweeps.max(settings.warm_burn_in_sweeps);
    settings.warm_burn_in_sweeps.saturating_mul(reports).min(cap)
}

/// Fits the GP model to `data` (≥ 1 observation, points with `dim` coordinates, finite
/// values). `warm_start` is the previous fit's [`GpEnsemble::warm_start`]; its last sample
/// starts the chain (or the MAP search) when it has the right length and a finite posterior
/// density on this data, and the chain then burns in
/// [`ModelSettings::warm_burn_in_sweeps`]; otherwise the prior means start it and it burns
/// in [`ModelSettings::burn_in_sweeps`]. All randomness comes from `rng`.
pub fn fit_ensemble(
    data: &Dataset,
    dim: usize,
    settings: &ModelSettings,
    warm_start: Option<&WarmStart>,
    rng: &mut EngineRng,
) -> Result<GpEnsemble, EngineError> {
    settings.validate(dim)?;
    let (points, residual, transform) = prepare(data, dim, settings)?;
    let layout = settings.layout(dim);
    let prior_means = layout.prior().means;
    let warm = warm_start
        .and_then(|w| w.hyperparameter_samples.last())
        .filter(|last| last.len() == layout.len() && last.iter().all(|v| v.is_finite()));
    let initial = warm.unwrap_or(&prior_means);
    let mut target = HyperTarget::new(layout.clone(), points.clone(), residual.clone(), initial);
    let (mut burn_in, mut brackets) = match (warm, warm_start) {
        (Some(_), Some(start)) => (
            warm_burn_in(settings, start, data.observations.len()),
            Brackets::from_samples(&start.hyperparameter_samples, layout.len(), &settings.slice),
        ),
        _ => (settings.burn_in_sweeps, Brackets::fixed(layout.len(), &settings.slice)),
    };
    if !target.log_density().is_finite() {
        target.set_state(&prior_means);
        burn_in = settings.burn_in_sweeps;
        brackets = Brackets::fixed(layout.len(), &settings.slice);
    }
    let samples = match settings.hyperparameters {
        HyperparameterMethod::Mcmc => {
            run_chain_within(&mut target, &settings.slice, &brackets, burn_in, settings.n_samples, rng)
        }
        HyperparameterMethod::Map => {
            vec![maximize_posterior(&mut target, warm.map(Vec::as_slice), &settings.map, rng)]
        }
    };
    let members = factorize_members(settings, &layout, points, &residual, transform, &samples)?;
    Ok(GpEnsemble {
        settings: settings.clone(),
        layout,
        samples,
        members,
        transform,
        sampled_observations: data.observations.len(),
        evaluations: target.evaluations(),
        cached_evaluations: target.cached_evaluations(),
    })
}

impl GpEnsemble {
    /// An ensemble at given hyperparameter vectors (each of the layout's length), with no
    /// fitting: for replaying a stored fit, and for tests against closed forms.
    pub fn from_samples(
        data: &Dataset,
        dim: usize,
        settings: &ModelSettings,
        samples: Vec<Vec<f64>>,
    ) -> Result<GpEnsemble, EngineError> {
        settings.validate(dim)?;
        let layout = settings.layout(dim);
        if let Some(bad) =
            samples.iter().find(|s| s.len() != layout.len() || s.iter().any(|v| !v.is_finite()))
        {
            return Err(EngineError::InvalidSetting(format!(
                "hyperparameter sample {bad:?} must have {} finite values",
                layout.len()
            )));
        }
        let (points, residual, transform) = prepare(data, dim, settings)?;
        let members = factorize_members(settings, &layout, points, &residual, transform, &samples)?;
        Ok(GpEnsemble {
            settings: settings.clone(),
            layout,
            samples,
            members,
            transform,
            sampled_observations: data.observations.len(),
            evaluations: 0,
            cached_evaluations: 0,
        })
    }

    /// The ensemble of a previous fit rebuilt on `data` from its warm start, with no
    /// sampling: [`GpEnsemble::from_samples`] at `warm`'s samples, remembering how many
    /// observations they were sampled on, so the next fit from it burns in for every report
    /// since. `None` when `warm` has no samples or they do not fit `settings` (another
    /// layout after an upgrade, say): the caller fits instead.
    pub fn from_warm_start(
        data: &Dataset,
        dim: usize,
        settings: &ModelSettings,
        warm: &WarmStart,
    ) -> Result<Option<GpEnsemble>, EngineError> {
        settings.validate(dim)?;
        let n_values = settings.layout(dim).len();
        let samples = &warm.hyperparameter_samples;
        if samples.is_empty()
            || samples.iter().any(|s| s.len() != n_values || s.iter().any(|v| !v.is_finite()))
        {
            return Ok(None);
        }
        let mut ensemble = Self::from_samples(data, dim, settings, samples.clone())?;
        if warm.fitted_observations > 0 {
            ensemble.sampled_observations = warm.fitted_observations;
        }
        Ok(Some(ensemble))
    }

    /// The state that warm-starts the next fit: every kept sample, last sample last.
    pub fn warm_start(&self) -> WarmStart {
        WarmStart {
            hyperparameter_samples: self.samples.clone(),
            fitted_observations: self.sampled_observations,
            model_seed: None,
        }
    }

    /// The same hyperparameters conditioned on new data (≥ 1 observation): for a stale fit
    /// that must serve a Suggest after more reports arrived, and for Kriging-believer
    /// fantasies. Outputs are re-standardized on the new data; no sampling happens.
    pub fn condition_on(&self, data: &Dataset) -> Result<GpEnsemble, EngineError> {
        let (points, residual, transform) = prepare(data, self.dim(), &self.settings)?;
        let members =
            factorize_members(&self.settings, &self.layout, points, &residual, transform, &self.samples)?;
        Ok(GpEnsemble {
            settings: self.settings.clone(),
            layout: self.layout.clone(),
            samples: self.samples.clone(),
            members,
            transform,
            sampled_observations: self.sampled_observations,
            evaluations: 0,
            cached_evaluations: 0,
        })
    }

    /// Writes into `out[..m]` the latent mean averaged over all samples at the rows of `xs`
    /// (`m × d`), in dataset units: the μ of the unscented outcome ĝ. Allocates one
    /// workspace per call, not per point. Writes NaN if `xs` does not have d columns.
    pub fn mean_all(&self, xs: MatRef<'_, f64>, out: &mut [f64]) {
        let m = xs.nrows().min(out.len());
        if xs.ncols() != self.layout.dim {
            out[..m].iter_mut().for_each(|value| *value = f64::NAN);
            return;
        }
        out[..m].iter_mut().for_each(|value| *value = 0.0);
        let mut ws = PredictWorkspace::new(&self.members[0]);
        let mut member_mean = vec![0.0; m];
        for member in &self.members {
            member.mean_into(xs, &mut member_mean, &mut ws);
            out[..m].iter_mut().zip(&member_mean).for_each(|(total, value)| *total += value);
        }
        let scale = 1.0 / self.members.len() as f64;
        out[..m].iter_mut().for_each(|value| *value *= scale);
    }

    /// The hyperparameter vectors, one per GP (layout in [`crate::hyper::HyperLayout`]).
    pub fn hyperparameter_samples(&self) -> &[Vec<f64>] {
        &self.samples
    }

    /// The factorized GPs, one per sample.
    pub fn members(&self) -> &[FactorizedGp] {
        &self.members
    }

    /// A workspace for [`GpEnsemble::predict_sample_with`] (reuse it across batches).
    pub fn workspace(&self) -> PredictWorkspace {
        PredictWorkspace::new(&self.members[0])
    }

    /// As [`Posterior::predict_sample`] with a caller-owned workspace, for hot loops that
    /// should not allocate per batch. Writes NaN if `sample` is out of range or `xs` does not
    /// have d columns.
    pub fn predict_sample_with(
        &self,
        sample: usize,
        xs: MatRef<'_, f64>,
        mean: &mut [f64],
        variance: &mut [f64],
        ws: &mut PredictWorkspace,
    ) {
        match self.members.get(sample) {
            Some(member) if xs.ncols() == self.dim() => member.predict_into(xs, mean, variance, ws),
            _ => mean.iter_mut().chain(variance.iter_mut()).for_each(|value| *value = f64::NAN),
        }
    }

    /// The model settings the ensemble was fitted with.
    pub fn settings(&self) -> &ModelSettings {
        &self.settings
    }

    /// The hyperparameter layout.
    pub fn layout(&self) -> &HyperLayout {
        &self.layout
    }

    /// The output transform (dataset units ↔ model units).
    pub fn transform(&self) -> OutputTransform {
        self.transform
    }

    /// Number of observations the ensemble is conditioned on.
    pub fn n_observations(&self) -> usize {
        self.members[0].n_observations()
    }

    /// Log-posterior evaluations the hyperparameter fit made (a cost measure; 0 for an
    /// ensemble made by [`GpEnsemble::condition_on`]).
    pub fn evaluations(&self) -> usize {
        self.evaluations
    }

    /// How many of [`GpEnsemble::evaluations`] were answered without a factorization (the
    /// Spartan centre far from all data).
    pub fn cached_evaluations(&self) -> usize {
        self.cached_evaluations
    }
}

impl Posterior for GpEnsemble {
    fn dim(&self) -> usize {
        self.layout.dim
    }

    fn n_samples(&self) -> usize {
        self.members.len()
    }

    fn predict_sample(&self, sample: usize, xs: MatRef<'_, f64>, mean: &mut [f64], variance: &mut [f64]) {
        let mut ws = self.workspace();
        self.predict_sample_with(sample, xs, mean, variance, &mut ws);
    }

    fn predict_mean_without(
        &self,
        sample: usize,
        xs: MatRef<'_, f64>,
        left_out: usize,
        mean: &mut [f64],
    ) -> bool {
        match self.members.get(sample) {
            Some(member) if xs.ncols() == self.dim() => {
                member.mean_without_into(xs, left_out, mean, &mut self.workspace())
            }
            _ => false,
        }
    }

    fn predict_sample_joint(
        &self,
        sample: usize,
        xs: MatRef<'_, f64>,
        mean: &mut [f64],
        covariance: &mut [f64],
    ) {
        match self.members.get(sample) {
            Some(member) if xs.ncols() == self.dim() => {
                member.predict_joint_into(xs, mean, covariance, &mut self.workspace());
            }
            _ => mean.iter_mut().chain(covariance.iter_mut()).for_each(|value| *value = f64::NAN),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{KernelKind, StrategyKind};
    use crate::kernel::matern::matern52;
    use crate::space::UnitPoint;
    use crate::strategy::Observation;
    use approx::assert_relative_eq;
    use faer::Mat;
    use rand::{Rng, SeedableRng};

    fn rng(seed: u64) -> EngineRng {
        EngineRng::seed_from_u64(seed)
    }

    fn settings(kernel: KernelKind, method: HyperparameterMethod) -> ModelSettings {
        let mut algorithm = AlgorithmSettings::paper_defaults(StrategyKind::UboBoltz, 2);
        algorithm.kernel = kernel;
        algorithm.hyperparameters = method;
        ModelSettings::from_algorithm(&algorithm)
    }

    /// f(x) = Σ_i sin(3 x_i) + 2 (x_0 − 0.3)², at `n` random points.
    fn known_function_data(n: usize, dim: usize, seed: u64) -> Dataset {
        let mut rng = rng(seed);
        let observations = (0..n)
            .map(|_| {
                let x: Vec<f64> = (0..dim).map(|_| rng.random::<f64>()).collect();
                let y = x.iter().map(|v| (3.0 * v).sin()).sum::<f64>() + 2.0 * (x[0] - 0.3).powi(2);
                Observation { x: UnitPoint(x), y, executed: None }
            })
            .collect();
        Dataset { observations }
    }

    /// The same function on the first `n` Sobol points (a space-filling design, as the
    /// strategies' initial designs are).
    fn sobol_function_data(n: usize, dim: usize) -> Dataset {
        let observations = crate::sobol::points(dim, 0, n)
            .into_iter()
            .map(|x| {
                let y = x.0.iter().map(|v| (3.0 * v).sin()).sum::<f64>() + 2.0 * (x.0[0] - 0.3).powi(2);
                Observation { x, y, executed: None }
            })
            .collect();
        Dataset { observations }
    }

    fn rows(points: &[&[f64]]) -> Mat<f64> {
        Mat::from_fn(points.len(), points[0].len(), |r, c| points[r][c])
    }

    fn predict(ensemble: &GpEnsemble, sample: usize, xs: &Mat<f64>) -> (Vec<f64>, Vec<f64>) {
        let mut mean = vec![0.0; xs.nrows()];
        let mut variance = vec![0.0; xs.nrows()];
        ensemble.predict_sample(sample, xs.as_ref(), &mut mean, &mut variance);
        (mean, variance)
    }

    /// The closed-form integral against the latent GP integrated by a dense rule: a 15 × 15
    /// tensor trapezoid over ±6σ of the Gaussian noise, spectrally accurate for a posterior
    /// that is smooth at the scale of σ. ĝ = Σ w_k μ(X_k), Var g = wᵀ C w, and the covariance
    /// of g at two centres from the joint posterior of both grids.
    #[test]
    fn the_integrated_posterior_matches_the_latent_posterior_integrated_by_a_dense_rule() {
        let dim = 2;
        let noise = [0.04, 0.06];
        let data = known_function_data(14, dim, 5);
        let mut algorithm = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, dim);
        algorithm.kernel = KernelKind::SquaredExponentialArd;
        algorithm.additive_kernel = false;
        let latent_settings = ModelSettings::from_algorithm(&algorithm);
        assert!(latent_settings.integrated_input_noise.is_none());
        algorithm.unscented_variant = crate::config::UnscentedVariant::Exact;
        algorithm.input_noise = noise.to_vec();
        let integrated_settings = ModelSettings::from_algorithm(&algorithm);
        assert_eq!(integrated_settings.integrated_input_noise.as_deref(), Some(&noise[..]));
        let samples = vec![vec![0.3_f64.ln(), 0.2_f64.ln(), -4.0], vec![0.2_f64.ln(), 0.35_f64.ln(), -3.0]];
        let latent = GpEnsemble::from_samples(&data, dim, &latent_settings, samples.clone()).expect("latent");
        let integrated =
            GpEnsemble::from_samples(&data, dim, &integrated_settings, samples).expect("integrated");

        // Σ w_k h(σ ∘ u_k) over a `nodes` × `nodes` tensor trapezoid on ±6 standard units.
        let trapezoid = |nodes: usize| {
            let step = 12.0 / (nodes - 1) as f64;
            let mut rule: Vec<([f64; 2], f64)> = Vec::new();
            for a in 0..nodes {
                for b in 0..nodes {
                    let (u, v) = (-6.0 + a as f64 * step, -6.0 + b as f64 * step);
                    let end = |k: usize| if k == 0 || k == nodes - 1 { 0.5 } else { 1.0 };
                    let weight = end(a) * end(b) * (-0.5 * (u * u + v * v)).exp();
                    rule.push(([u * noise[0], v * noise[1]], weight));
                }
            }
            let total: f64 = rule.iter().map(|(_, w)| w).sum();
            rule.iter_mut().for_each(|(_, w)| *w /= total);
            rule
        };
        let rule = trapezoid(15);
        let centres = [[0.4, 0.55], [0.47, 0.5]];
        for sample in 0..2 {
            for centre in &centres {
                let xs = Mat::from_fn(rule.len(), dim, |r, c| centre[c] + rule[r].0[c]);
                let mut mean = vec![0.0; rule.len()];
                let mut covariance = vec![0.0; rule.len() * rule.len()];
                latent.predict_sample_joint(sample, xs.as_ref(), &mut mean, &mut covariance);
                let g: f64 = rule.iter().zip(&mean).map(|((_, w), m)| w * m).sum();
                let mut variance = 0.0;
                for (a, (_, wa)) in rule.iter().enumerate() {
                    for (b, (_, wb)) in rule.iter().enumerate() {
                        variance += wa * wb * covariance[a * rule.len() + b];
                    }
                }
                let (exact_mean, exact_variance) = predict(&integrated, sample, &rows(&[centre]));
                approx::assert_relative_eq!(exact_mean[0], g, max_relative = 1e-9, epsilon = 1e-9);
                approx::assert_relative_eq!(
                    exact_variance[0],
                    variance,
                    max_relative = 1e-6,
                    epsilon = 1e-12
                );
            }
            // The joint posterior of g at both centres: its off-diagonal against the rule.
            let mut joint_mean = [0.0; 2];
            let mut joint = [0.0; 4];
            let both = rows(&[&centres[0], &centres[1]]);
            integrated.predict_sample_joint(sample, both.as_ref(), &mut joint_mean, &mut joint);
            // Both centres' grids in one joint posterior (at most 256 rows: 11 × 11 each).
            let coarse = trapezoid(11);
            let m = coarse.len();
            let xs = Mat::from_fn(2 * m, dim, |r, c| centres[r / m][c] + coarse[r % m].0[c]);
            let mut mean = vec![0.0; 2 * m];
            let mut covariance = vec![0.0; 4 * m * m];
            latent.predict_sample_joint(sample, xs.as_ref(), &mut mean, &mut covariance);
            let mut cross = 0.0;
            for (a, (_, wa)) in coarse.iter().enumerate() {
                for (b, (_, wb)) in coarse.iter().enumerate() {
                    cross += wa * wb * covariance[a * 2 * m + m + b];
                }
            }
            // The 11-point rule's spacing (1.2σ) leaves ~1e-5 of trapezoid error (9 points:
            // 1e-2, so the check can fail).
            approx::assert_relative_eq!(joint[1], cross, max_relative = 1e-4, epsilon = 1e-12);
            approx::assert_relative_eq!(joint[1], joint[2]);
        }
        // EXACT with another kernel is refused.
        algorithm.kernel = KernelKind::Spartan;
        let spartan = ModelSettings::from_algorithm(&algorithm);
        let message = spartan.validate(dim).expect_err("Spartan has no closed form").to_string();
        assert!(message.contains("SQUARED_EXPONENTIAL_ARD"), "{message}");
    }

    #[test]
    fn two_point_posterior_matches_the_closed_form() {
        // 1-D Matérn, ℓ = 0.5, raw outputs (prior mean 1), σ_n² = 0.01, data y(0.2) = 1,
        // y(0.6) = −1. At x = 0.4, k* = (c, c) with c = k(0.2/ℓ), and with a = 1 + σ_n²,
        // k = k(0.4/ℓ): μ = 1 − 2c/(a + k), σ² = 1 − 2c²/(a + k).
        let mut model = settings(KernelKind::Matern52Ard, HyperparameterMethod::Map);
        model.output_scaling = OutputScaling::None;
        model.observation_noise = 0.01;
        let data = Dataset {
            observations: vec![
                Observation { x: UnitPoint(vec![0.2]), y: 1.0, executed: None },
                Observation { x: UnitPoint(vec![0.6]), y: -1.0, executed: None },
            ],
        };
        let ensemble = GpEnsemble::from_samples(&data, 1, &model, vec![vec![0.5_f64.ln()]]).expect("fit");
        let (a, k, c) = (1.01, matern52(0.8), matern52(0.4));
        let (mean, variance) = predict(&ensemble, 0, &rows(&[&[0.4], &[0.2]]));
        assert_relative_eq!(mean[0], 1.0 - 2.0 * c / (a + k), epsilon = 1e-12);
        assert_relative_eq!(variance[0], 1.0 - 2.0 * c * c / (a + k), epsilon = 1e-12);
        // At a training point: μ = 1 + [1, k] K⁻¹ r with r = (0, −2), K⁻¹ r = (2k, −2a)/det.
        let det = a * a - k * k;
        assert_relative_eq!(mean[1], 1.0 + (2.0 * k - 2.0 * a * k) / det, epsilon = 1e-12);
        // K⁻¹k* = (a − k², k(a − 1))/det, so k*ᵀK⁻¹k* = (a − 2k² + a k²)/det.
        assert_relative_eq!(variance[1], 1.0 - (a - 2.0 * k * k + a * k * k) / det, epsilon = 1e-12);
    }

    /// Solves with and takes the determinant of a small dense matrix by Gauss–Jordan
    /// elimination with partial pivoting: an independent O(n³) reference.
    fn dense_inverse_and_det(matrix: &[Vec<f64>]) -> (Vec<Vec<f64>>, f64) {
        let n = matrix.len();
        let mut a: Vec<Vec<f64>> = matrix.to_vec();
        let mut inv: Vec<Vec<f64>> =
            (0..n).map(|r| (0..n).map(|c| f64::from(u8::from(r == c))).collect()).collect();
        let mut det = 1.0;
        for col in 0..n {
            let pivot = (col..n).max_by(|&p, &q| a[p][col].abs().total_cmp(&a[q][col].abs())).expect("rows");
            if pivot != col {
                a.swap(pivot, col);
                inv.swap(pivot, col);
                det = -det;
            }
            let p = a[col][col];
            det *= p;
            for c in 0..n {
                a[col][c] /= p;
                inv[col][c] /= p;
            }
            for r in 0..n {
                if r != col {
                    let factor = a[r][col];
                    for c in 0..n {
                        a[r][c] -= factor * a[col][c];
                        inv[r][c] -= factor * inv[col][c];
                    }
                }
            }
        }
        (inv, det)
    }

    /// K + σ_n²I at the training points, straight from the kernel's definition (σ_n² = 1e-4,
    /// the settings' fixed nugget).
    fn dense_training_matrix(model: &ModelSettings, hyper: &[f64], xs: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let n = xs.len();
        (0..n)
            .map(|a| {
                (0..n)
                    .map(|b| model.kernel.eval(hyper, &xs[a], &xs[b]) + if a == b { 1e-4 } else { 0.0 })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn the_joint_posterior_covariance_matches_a_dense_computation() {
        // Spartan (λ-weighted, so k(x, x′) between queries exercises `CrossKernel::between`).
        let model = settings(KernelKind::Spartan, HyperparameterMethod::Mcmc);
        let data = known_function_data(9, 2, 12);
        let hyper = vec![0.35, 0.6, -1.2, -0.8, -0.3, 0.2];
        let ensemble = GpEnsemble::from_samples(&data, 2, &model, vec![hyper.clone()]).expect("fit");
        let t = ensemble.transform();
        let xs: Vec<Vec<f64>> = data.observations.iter().map(|o| o.x.0.clone()).collect();
        let n = xs.len();
        let k = dense_training_matrix(&model, &hyper, &xs);
        let (inv, _) = dense_inverse_and_det(&k);
        let queries = [[0.5, 0.5], [0.52, 0.49], [0.05, 0.93], [xs[3][0], xs[3][1]]];
        let m = queries.len();
        let mut mean = vec![0.0; m];
        let mut covariance = vec![0.0; m * m];
        let q = rows(&[&queries[0], &queries[1], &queries[2], &queries[3]]);
        ensemble.predict_sample_joint(0, q.as_ref(), &mut mean, &mut covariance);
        let (marginal_mean, marginal_variance) = predict(&ensemble, 0, &q);
        for a in 0..m {
            assert_relative_eq!(mean[a], marginal_mean[a], max_relative = 1e-12);
            assert_relative_eq!(
                covariance[a * m + a],
                marginal_variance[a],
                max_relative = 1e-9,
                epsilon = 1e-12
            );
            let ka: Vec<f64> = xs.iter().map(|xb| model.kernel.eval(&hyper, &queries[a], xb)).collect();
            for b in 0..m {
                let kb: Vec<f64> = xs.iter().map(|xb| model.kernel.eval(&hyper, &queries[b], xb)).collect();
                let reduction: f64 = (0..n)
                    .flat_map(|i| (0..n).map(move |j| (i, j)))
                    .map(|(i, j)| ka[i] * inv[i][j] * kb[j])
                    .sum();
                let mut expected = model.kernel.eval(&hyper, &queries[a], &queries[b]) - reduction;
                if a == b {
                    expected = expected.max(0.0);
                }
                assert_relative_eq!(
                    covariance[a * m + b],
                    t.variance_to_data(expected),
                    max_relative = 1e-8,
                    epsilon = 1e-10
                );
                assert_eq!(covariance[a * m + b], covariance[b * m + a]);
            }
        }
        // Nearby queries are strongly correlated: the off-diagonal term is not negligible.
        let rho = covariance[1] / (covariance[0] * covariance[m + 1]).sqrt();
        assert!(rho > 0.9, "correlation of neighbouring queries {rho}");
    }

    #[test]
    fn likelihood_and_predictions_match_a_dense_computation() {
        let model = settings(KernelKind::Spartan, HyperparameterMethod::Mcmc);
        let data = known_function_data(7, 2, 11);
        let hyper = vec![0.35, 0.6, -1.2, -0.8, -0.3, 0.2];
        let ensemble = GpEnsemble::from_samples(&data, 2, &model, vec![hyper.clone()]).expect("fit");
        let t = ensemble.transform();
        let xs: Vec<Vec<f64>> = data.observations.iter().map(|o| o.x.0.clone()).collect();
        let r: Vec<f64> = data.observations.iter().map(|o| t.to_model(o.y) - t.prior_mean).collect();
        let n = xs.len();
        let k = dense_training_matrix(&model, &hyper, &xs);
        let (inv, det) = dense_inverse_and_det(&k);
        let quad: f64 =
            (0..n).flat_map(|a| (0..n).map(move |b| (a, b))).map(|(a, b)| r[a] * inv[a][b] * r[b]).sum();
        let expected = -0.5 * quad - 0.5 * det.ln() - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
        assert_relative_eq!(ensemble.members()[0].log_marginal_likelihood(), expected, max_relative = 1e-9);
        let queries = [[0.5, 0.5], [0.05, 0.93], [1.1, -0.2]];
        let (mean, variance) = predict(&ensemble, 0, &rows(&[&queries[0], &queries[1], &queries[2]]));
        for (q, x) in queries.iter().enumerate() {
            let k_star: Vec<f64> = xs.iter().map(|xb| model.kernel.eval(&hyper, x, xb)).collect();
            let weights: Vec<f64> = (0..n).map(|a| (0..n).map(|b| inv[a][b] * k_star[b]).sum()).collect();
            let mu: f64 = t.prior_mean + (0..n).map(|a| weights[a] * r[a]).sum::<f64>();
            let var = model.kernel.eval(&hyper, x, x) - (0..n).map(|a| weights[a] * k_star[a]).sum::<f64>();
            assert_relative_eq!(mean[q], t.mean_to_data(mu), max_relative = 1e-9, epsilon = 1e-10);
            assert_relative_eq!(
                variance[q],
                t.variance_to_data(var.max(0.0)),
                max_relative = 1e-8,
                epsilon = 1e-10
            );
        }
    }

    #[test]
    fn standardized_predictions_are_equivariant_under_affine_output_changes() {
        let model = settings(KernelKind::Spartan, HyperparameterMethod::Mcmc);
        let data = known_function_data(9, 2, 12);
        let mut scaled = data.clone();
        scaled.observations.iter_mut().for_each(|o| o.y = 50.0 + 1000.0 * o.y);
        let hyper = vec![vec![0.4, 0.5, -1.0, -1.0, 0.0, 0.0]];
        let plain = GpEnsemble::from_samples(&data, 2, &model, hyper.clone()).expect("fit");
        let big = GpEnsemble::from_samples(&scaled, 2, &model, hyper).expect("fit");
        let xs = rows(&[&[0.3, 0.3], &[0.9, 0.1], &data.observations[0].x.0]);
        let (mean, variance) = predict(&plain, 0, &xs);
        let (mean_big, variance_big) = predict(&big, 0, &xs);
        for q in 0..3 {
            assert_relative_eq!(mean_big[q], 50.0 + 1000.0 * mean[q], max_relative = 1e-10);
            assert_relative_eq!(variance_big[q], 1e6 * variance[q], max_relative = 1e-9, epsilon = 1e-12);
        }
        // With σ_n² = 1e−4 the mean interpolates the data (to ~σ_n² relative).
        assert_relative_eq!(mean_big[2], scaled.observations[0].y, max_relative = 1e-3);
    }

    #[test]
    fn duplicated_inputs_without_noise_fall_back_to_jitter_and_predict_finite_values() {
        let mut model = settings(KernelKind::Spartan, HyperparameterMethod::Map);
        model.observation_noise = 0.0;
        let mut data = known_function_data(6, 2, 13);
        let duplicate = data.observations[2].clone();
        data.observations.push(Observation { y: duplicate.y + 0.5, ..duplicate.clone() });
        data.observations.push(duplicate);
        let hyper = model.layout(2).prior().means;
        let ensemble =
            GpEnsemble::from_samples(&data, 2, &model, vec![hyper]).expect("jitter rescues the fit");
        assert!(ensemble.members()[0].jitter() > 0.0);
        let fitted = fit_ensemble(&data, 2, &model, None, &mut rng(1)).expect("MAP fit with duplicates");
        for ensemble in [&ensemble, &fitted] {
            let (mean, variance) = predict(ensemble, 0, &rows(&[&data.observations[2].x.0, &[0.5, 0.5]]));
            assert!(mean.iter().chain(&variance).all(|v| v.is_finite()), "{mean:?} {variance:?}");
            assert!(variance.iter().all(|&v| v >= 0.0));
        }
    }

    #[test]
    fn out_of_range_samples_and_wrong_widths_give_nan_not_a_panic() {
        let model = small_mcmc(KernelKind::Spartan);
        let data = known_function_data(5, 2, 22);
        let ensemble =
            GpEnsemble::from_samples(&data, 2, &model, vec![model.layout(2).prior().means]).expect("fit");
        let (mean, variance) = predict(&ensemble, 3, &rows(&[&[0.5, 0.5]]));
        assert!(mean[0].is_nan() && variance[0].is_nan());
        let (mean, _) = predict(&ensemble, 0, &rows(&[&[0.5, 0.5, 0.5]]));
        assert!(mean[0].is_nan());
        let mut out = [0.0];
        ensemble.mean_all(rows(&[&[0.5]]).as_ref(), &mut out);
        assert!(out[0].is_nan());
        assert!(GpEnsemble::from_samples(&data, 2, &model, vec![vec![0.5; 3]]).is_err());
        assert!(GpEnsemble::from_samples(&data, 2, &model, vec![]).is_err());
    }

    #[test]
    fn a_single_observation_is_enough_for_both_methods() {
        let data = Dataset {
            observations: vec![Observation { x: UnitPoint(vec![0.3, 0.7]), y: 4.0, executed: None }],
        };
        for method in [HyperparameterMethod::Mcmc, HyperparameterMethod::Map] {
            let model = settings(KernelKind::Spartan, method);
            let ensemble = fit_ensemble(&data, 2, &model, None, &mut rng(2)).expect("fit");
            let (mean, variance) = predict(&ensemble, 0, &rows(&[&[0.3, 0.7], &[0.9, 0.1]]));
            assert_relative_eq!(mean[0], 4.0, epsilon = 1e-9);
            assert!(variance[0] < 1e-3 && variance[1].is_finite() && mean[1].is_finite());
        }
        let empty = fit_ensemble(
            &Dataset::default(),
            2,
            &settings(KernelKind::Spartan, HyperparameterMethod::Mcmc),
            None,
            &mut rng(0),
        );
        assert!(matches!(empty, Err(EngineError::InvalidSetting(_))));
        let wrong_dim = fit_ensemble(
            &data,
            3,
            &settings(KernelKind::Spartan, HyperparameterMethod::Mcmc),
            None,
            &mut rng(0),
        );
        assert!(matches!(wrong_dim, Err(EngineError::DimensionMismatch { expected: 3, got: 2 })));
    }

    fn small_mcmc(kernel: KernelKind) -> ModelSettings {
        ModelSettings { burn_in_sweeps: 20, n_samples: 4, ..settings(kernel, HyperparameterMethod::Mcmc) }
    }

    #[test]
    fn fits_are_deterministic_for_a_seed_and_use_a_matching_warm_start() {
        let data = known_function_data(10, 2, 14);
        let model = small_mcmc(KernelKind::Spartan);
        let fit = |seed, warm: Option<&WarmStart>| {
            fit_ensemble(&data, 2, &model, warm, &mut rng(seed))
                .expect("fit")
                .hyperparameter_samples()
                .to_vec()
        };
        assert_eq!(fit(3, None), fit(3, None));
        assert_ne!(fit(3, None), fit(4, None));
        assert_eq!(fit(3, None).len(), 4);
        let warm = WarmStart {
            hyperparameter_samples: vec![vec![0.9, 0.1, -3.0, -3.0, 2.0, 2.0]],
            ..Default::default()
        };
        assert_ne!(fit(3, Some(&warm)), fit(3, None));
        let wrong_length = WarmStart { hyperparameter_samples: vec![vec![0.5; 4]], ..Default::default() };
        assert_eq!(fit(3, Some(&wrong_length)), fit(3, None));
        let ensemble = fit_ensemble(&data, 2, &model, None, &mut rng(3)).expect("fit");
        assert_eq!(ensemble.warm_start().hyperparameter_samples, ensemble.hyperparameter_samples());
    }

    #[test]
    fn a_warm_start_burns_in_the_warm_sweeps_and_an_impossible_one_the_cold() {
        let data = known_function_data(10, 2, 14);
        let model = ModelSettings {
            burn_in_sweeps: 30,
            warm_burn_in_sweeps: 0,
            n_samples: 2,
            ..small_mcmc(KernelKind::Spartan)
        };
        let cold = fit_ensemble(&data, 2, &model, None, &mut rng(3)).expect("cold");
        let warm = fit_ensemble(&data, 2, &model, Some(&cold.warm_start()), &mut rng(3)).expect("warm");
        // 32 sweeps against 2: the evaluation counts say which burn-in ran.
        assert!(
            warm.evaluations() * 5 < cold.evaluations(),
            "{} vs {}",
            warm.evaluations(),
            cold.evaluations()
        );
        // A start with zero posterior density on this data is no warm start: the chain restarts
        // from the prior means with the cold burn-in, exactly as with no warm start at all.
        let impossible = WarmStart {
            hyperparameter_samples: vec![vec![1e300; cold.layout().len()]],
            ..Default::default()
        };
        let restarted = fit_ensemble(&data, 2, &model, Some(&impossible), &mut rng(3)).expect("restart");
        assert_eq!(restarted.hyperparameter_samples(), cold.hyperparameter_samples());
    }

    #[test]
    fn a_warm_burn_in_covers_every_report_since_the_warm_fit_up_to_a_cold_one() {
        let model =
            ModelSettings { burn_in_sweeps: 100, warm_burn_in_sweeps: 10, ..small_mcmc(KernelKind::Spartan) };
        let after = |fitted_observations, observations| {
            let warm = WarmStart { hyperparameter_samples: vec![], fitted_observations, model_seed: None };
            warm_burn_in(&model, &warm, observations)
        };
        assert_eq!(after(40, 41), 10, "one report: the configured budget, as before");
        assert_eq!(after(40, 40), 10, "the same data (a refit after eviction)");
        assert_eq!(after(0, 41), 10, "an unknown count is taken as one report");
        assert_eq!(after(40, 44), 40, "a burst of four reports");
        assert_eq!(after(40, 90), 100, "never more than a cold start");
        assert_eq!(after(250, 200), 100, "a replaced (smaller) dataset gets the cold count");
        let paper = ModelSettings { warm_burn_in_sweeps: 100, ..model.clone() };
        let warm = WarmStart { hyperparameter_samples: vec![], fitted_observations: 40, model_seed: None };
        assert_eq!(warm_burn_in(&paper, &warm, 45), 100, "the paper's budget is unchanged");
        let long = ModelSettings { warm_burn_in_sweeps: 300, ..model };
        assert_eq!(warm_burn_in(&long, &warm, 41), 300, "a warm budget above the cold one stands");
        // The fit itself: a warm start four reports old burns in four times as long.
        let data = known_function_data(24, 2, 5);
        let fewer = Dataset { observations: data.observations[..20].to_vec() };
        let settings = ModelSettings {
            burn_in_sweeps: 60,
            warm_burn_in_sweeps: 4,
            n_samples: 2,
            ..small_mcmc(KernelKind::Spartan)
        };
        let start = fit_ensemble(&fewer, 2, &settings, None, &mut rng(1)).expect("fit on 20").warm_start();
        assert_eq!(start.fitted_observations, 20);
        let one_back = Dataset { observations: data.observations[..21].to_vec() };
        let short = fit_ensemble(&one_back, 2, &settings, Some(&start), &mut rng(2)).expect("one report");
        let long = fit_ensemble(&data, 2, &settings, Some(&start), &mut rng(2)).expect("four reports");
        assert!(
            long.evaluations() > short.evaluations() * 2,
            "{} vs {}",
            long.evaluations(),
            short.evaluations()
        );
        // A conditioned ensemble hands on its fit's count, not its new data's.
        assert_eq!(short.condition_on(&data).expect("condition").warm_start().fitted_observations, 21);
    }

    /// Per-coordinate two-sample Kolmogorov–Smirnov distances.
    fn ks_distances(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<f64> {
        (0..a[0].len())
            .map(|c| {
                let sorted = |set: &[Vec<f64>]| {
                    let mut v: Vec<f64> = set.iter().map(|s| s[c]).collect();
                    v.sort_by(f64::total_cmp);
                    v
                };
                let (a, b) = (sorted(a), sorted(b));
                let (mut i, mut j, mut worst) = (0, 0, 0.0f64);
                while i < a.len() && j < b.len() {
                    if a[i] <= b[j] {
                        i += 1;
                    } else {
                        j += 1;
                    }
                    worst = worst.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
                }
                worst
            })
            .collect()
    }

    /// The robust preset's short warm burn-in samples the same posterior: a study's sequence of
    /// warm-started refits (n = 14 → 24, one report at a time, the preset's burn-in and thinning) ends with kept
    /// samples distributed as a long chain's on the final data, per hyperparameter by the
    /// Kolmogorov–Smirnov distance. The bound 0.25 is the 99.9% point for the pooled 200
    /// samples (about 80 independent ones, the kept sweeps being correlated) against 2 000,
    /// with room for the 8 coordinates tested; a chain that does not burn in from a poor
    /// start is far above it (the test's power, checked at the end).
    #[test]
    fn short_warm_burn_ins_track_the_posterior_of_a_growing_dataset() {
        let algorithm = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, 2);
        let model = ModelSettings::from_algorithm(&algorithm);
        assert_eq!(model.warm_burn_in_sweeps, crate::config::ROBUST_WARM_BURN_IN_SWEEPS);
        let (first, last) = (14, 24);
        let data = known_function_data(last, 2, 31);
        let long = ModelSettings {
            n_samples: 1_000,
            slice: SliceSettings { sweeps_per_sample: 1, ..model.slice },
            ..model.clone()
        };
        let reference: Vec<Vec<f64>> = (0..2)
            .flat_map(|chain| {
                fit_ensemble(&data, 2, &long, None, &mut rng(50 + chain)).expect("reference").samples
            })
            .collect();
        let mut pooled = Vec::new();
        for rep in 0..20 {
            let mut rng = rng(200 + rep);
            let prefix = |n: usize| Dataset { observations: data.observations[..n].to_vec() };
            let mut warm =
                fit_ensemble(&prefix(first), 2, &model, None, &mut rng).expect("first").warm_start();
            for n in first + 1..=last {
                let fit = fit_ensemble(&prefix(n), 2, &model, Some(&warm), &mut rng).expect("refit");
                warm = fit.warm_start();
                if n == last {
                    pooled.extend(fit.samples);
                }
            }
        }
        let distances = ks_distances(&reference, &pooled);
        assert!(distances.iter().all(|&d| d < 0.25), "KS distances {distances:?}");

        // Power: the same check on chains started far out (every hyperparameter 2.5 prior
        // standard deviations above its prior mean) that keep their first 10 consecutive sweeps
        // fails clearly.
        let unburnt = ModelSettings {
            warm_burn_in_sweeps: 0,
            slice: SliceSettings { sweeps_per_sample: 1, ..model.slice },
            ..model.clone()
        };
        let prior = model.layout(2).prior();
        let poor_start = prior.means.iter().zip(&prior.stds).map(|(m, s)| m + 2.5 * s).collect();
        let start = WarmStart { hyperparameter_samples: vec![poor_start], ..Default::default() };
        let stuck: Vec<Vec<f64>> = (0..20)
            .flat_map(|rep| {
                fit_ensemble(&data, 2, &unburnt, Some(&start), &mut rng(300 + rep)).expect("fit").samples
            })
            .collect();
        let worst = ks_distances(&reference, &stuck).into_iter().fold(0.0, f64::max);
        assert!(worst > 0.4, "the check should see an unburnt chain: {worst}");
    }

    #[test]
    fn map_beats_the_prior_mean_and_the_mcmc_mean() {
        let data = known_function_data(20, 2, 15);
        let map_model = settings(KernelKind::Spartan, HyperparameterMethod::Map);
        let mcmc_model = ModelSettings { burn_in_sweeps: 50, n_samples: 10, ..map_model.clone() };
        let mcmc_model = ModelSettings { hyperparameters: HyperparameterMethod::Mcmc, ..mcmc_model };
        let map = fit_ensemble(&data, 2, &map_model, None, &mut rng(5)).expect("map");
        let mcmc = fit_ensemble(&data, 2, &mcmc_model, None, &mut rng(5)).expect("mcmc");
        let (points, residual, _) = prepare(&data, 2, &map_model).expect("data");
        let layout = map_model.layout(2);
        let prior_mean = layout.prior().means;
        let mut target = HyperTarget::new(layout.clone(), points, residual, &prior_mean);
        let at_prior_mean = target.log_density();
        let samples = mcmc.hyperparameter_samples();
        let sample_mean: Vec<f64> = (0..layout.len())
            .map(|k| samples.iter().map(|s| s[k]).sum::<f64>() / samples.len() as f64)
            .collect();
        let at_sample_mean = target.log_posterior_at(&sample_mean);
        let at_map = target.log_posterior_at(&map.hyperparameter_samples()[0]);
        assert!(
            at_map >= at_prior_mean && at_map >= at_sample_mean,
            "{at_map} vs {at_prior_mean}, {at_sample_mean}"
        );
        // And MAP is a stationary point: the gradient is small there.
        let mut grad = vec![0.0; layout.len()];
        target.value_and_gradient(&map.hyperparameter_samples()[0], &mut grad);
        let worst = grad.iter().fold(0.0_f64, |m, g| m.max(g.abs()));
        assert!(worst < 1e-2, "gradient at MAP {grad:?}");
    }

    #[test]
    fn the_fitted_model_predicts_the_known_function() {
        for (kernel, method) in [
            (KernelKind::Spartan, HyperparameterMethod::Mcmc),
            (KernelKind::Matern52Ard, HyperparameterMethod::Map),
            (KernelKind::Matern52Ard, HyperparameterMethod::Mcmc),
            (KernelKind::Spartan, HyperparameterMethod::Map),
        ] {
            let data = sobol_function_data(30, 2);
            let model = ModelSettings { burn_in_sweeps: 40, ..settings(kernel, method) };
            let ensemble = fit_ensemble(&data, 2, &model, None, &mut rng(6)).expect("fit");
            let test = known_function_data(50, 2, 17);
            let xs = Mat::from_fn(50, 2, |r, c| test.observations[r].x.0[c]);
            let mut mean = vec![0.0; 50];
            ensemble.mean_all(xs.as_ref(), &mut mean);
            let rmse = (test.observations.iter().zip(&mean).map(|(o, m)| (o.y - m).powi(2)).sum::<f64>()
                / 50.0)
                .sqrt();
            let spread = test.observations.iter().map(|o| o.y).fold(f64::NEG_INFINITY, f64::max)
                - test.observations.iter().map(|o| o.y).fold(f64::INFINITY, f64::min);
            // Observed: ≈ 1.2% of the range for all four; a GP with broken predictions or
            // collapsed lengthscales (ℓ = e⁻², RMSE ≈ 13% here) fails this by far.
            assert!(rmse < 0.025 * spread, "{kernel:?} {method:?}: RMSE {rmse} of range {spread}");
        }
    }

    #[test]
    fn mean_all_averages_the_members_and_condition_on_matches_a_fresh_ensemble() {
        let data = known_function_data(12, 2, 18);
        let model = small_mcmc(KernelKind::Spartan);
        let ensemble = fit_ensemble(&data, 2, &model, None, &mut rng(7)).expect("fit");
        let xs = rows(&[&[0.2, 0.4], &[0.8, 0.6]]);
        let mut averaged = vec![0.0; 2];
        ensemble.mean_all(xs.as_ref(), &mut averaged);
        let mut by_hand = [0.0; 2];
        for sample in 0..ensemble.n_samples() {
            let (mean, _) = predict(&ensemble, sample, &xs);
            by_hand.iter_mut().zip(&mean).for_each(|(t, m)| *t += m / ensemble.n_samples() as f64);
        }
        assert_relative_eq!(averaged[0], by_hand[0], epsilon = 1e-12);
        assert_relative_eq!(averaged[1], by_hand[1], epsilon = 1e-12);
        // A Kriging-believer fantasy: one more observation at the predicted mean.
        let mut more = data.clone();
        more.observations.push(Observation { x: UnitPoint(vec![0.2, 0.4]), y: averaged[0], executed: None });
        let conditioned = ensemble.condition_on(&more).expect("condition");
        let fresh = GpEnsemble::from_samples(&more, 2, &model, ensemble.hyperparameter_samples().to_vec())
            .expect("fresh");
        assert_eq!(conditioned.n_observations(), 13);
        for sample in 0..ensemble.n_samples() {
            assert_eq!(predict(&conditioned, sample, &xs), predict(&fresh, sample, &xs));
            // Conditioning on a point shrinks the variance there.
            assert!(predict(&conditioned, sample, &xs).1[0] < predict(&ensemble, sample, &xs).1[0]);
        }
    }

    #[test]
    fn the_additive_share_follows_the_structure_of_the_data() {
        // 4-D, 48 Sobol points, learned noise, the robust preset's sampler. A sum of narrow
        // one-dimensional bumps (Michalewicz-like ridges) is what the additive kernel is for:
        // its share must come out high and its held-out error well below the plain kernel's.
        // A product of bumps along the diagonal has no additive structure at this scale: the
        // share must come out lower, and the mix must predict about as well as the kernel alone.
        let dim = 4;
        let separable = |x: &[f64]| x.iter().map(|v| (-((v - 0.3) / 0.12).powi(2)).exp()).sum::<f64>();
        let interacting = |x: &[f64]| (-x.iter().map(|v| ((v - 0.5) / 0.3).powi(2)).sum::<f64>()).exp();
        let data_of = |f: &dyn Fn(&[f64]) -> f64, points: &[UnitPoint]| Dataset {
            observations: points
                .iter()
                .map(|x| Observation { x: x.clone(), y: f(&x.0), executed: None })
                .collect(),
        };
        let train = crate::sobol::points(dim, 0, 48);
        let test = crate::sobol::points(dim, 200, 100);
        let mut algorithm = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, dim);
        algorithm.additive_kernel = false;
        let fit = |algorithm: &AlgorithmSettings, f: &dyn Fn(&[f64]) -> f64| {
            let model = ModelSettings { burn_in_sweeps: 60, ..ModelSettings::from_algorithm(algorithm) };
            let ensemble = fit_ensemble(&data_of(f, &train), dim, &model, None, &mut rng(21)).expect("fit");
            let xs = Mat::from_fn(test.len(), dim, |r, c| test[r].0[c]);
            let mut mean = vec![0.0; test.len()];
            ensemble.mean_all(xs.as_ref(), &mut mean);
            let rmse = (test.iter().zip(&mean).map(|(x, m)| (f(&x.0) - m).powi(2)).sum::<f64>()
                / test.len() as f64)
                .sqrt();
            let mut shares: Vec<f64> = ensemble
                .hyperparameter_samples()
                .iter()
                .filter_map(|h| model.kernel.additive_share(dim, &h[..model.layout(dim).n_kernel()]))
                .collect();
            shares.sort_by(f64::total_cmp);
            (rmse, shares.get(shares.len() / 2).copied())
        };
        let (plain_separable, none) = fit(&algorithm, &separable);
        let (plain_interacting, _) = fit(&algorithm, &interacting);
        assert_eq!(none, None);
        algorithm.additive_kernel = true;
        let (additive_separable, share_separable) = fit(&algorithm, &separable);
        let (additive_interacting, share_interacting) = fit(&algorithm, &interacting);
        let (share_separable, share_interacting) =
            (share_separable.expect("a share"), share_interacting.expect("a share"));
        eprintln!(
            "separable: RMSE {plain_separable:.4} → {additive_separable:.4}, share {share_separable:.3}; \
             interacting: RMSE {plain_interacting:.4} → {additive_interacting:.4}, share {share_interacting:.3}"
        );
        // Observed on an AVX-512 machine: RMSE 0.473 → 0.047 with share 0.86 (separable),
        // 0.187 → 0.120 with share 0.26 (interacting); the bounds leave room for other CPUs'
        // rounding, which moves a chain.
        assert!(share_separable > 0.7, "share {share_separable} on a sum of one-dimensional bumps");
        assert!(share_interacting < share_separable, "{share_interacting} vs {share_separable}");
        assert!(additive_separable < 0.5 * plain_separable, "{additive_separable} vs {plain_separable}");
        assert!(
            additive_interacting < 1.25 * plain_interacting,
            "{additive_interacting} vs {plain_interacting}"
        );
    }

    #[test]
    fn learned_noise_grows_with_the_noise_in_the_data() {
        let clean = known_function_data(40, 1, 19);
        let mut noisy = clean.clone();
        let mut noise_rng = rng(20);
        noisy
            .observations
            .iter_mut()
            .for_each(|o| o.y += 0.4 * (noise_rng.random::<f64>() - 0.5) * 12f64.sqrt());
        let model = ModelSettings { learn_observation_noise: true, ..small_mcmc(KernelKind::Matern52Ard) };
        let median_noise = |data: &Dataset| {
            let ensemble = fit_ensemble(data, 1, &model, None, &mut rng(8)).expect("fit");
            let mut noise: Vec<f64> = ensemble.members().iter().map(FactorizedGp::noise_variance).collect();
            noise.sort_by(f64::total_cmp);
            noise[noise.len() / 2]
        };
        let (clean_noise, noisy_noise) = (median_noise(&clean), median_noise(&noisy));
        // The noisy data has noise sd 0.4 against an output sd of about 0.8 (σ_n² ≈ 0.25 in
        // standardized units); the clean data is smooth and nearly interpolated.
        assert!(noisy_noise > 0.05 && noisy_noise > 20.0 * clean_noise, "{clean_noise} vs {noisy_noise}");
    }
}
