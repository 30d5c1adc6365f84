//! Validation at the edge: a raw `StudySpec` from the wire becomes a resolved spec (every
//! default filled in, stored as the study's spec) or one `INVALID_ARGUMENT` listing every
//! violation. Stored specs convert back to the engine's types; the engine never re-checks.

use robopt_engine::config::{
    default_initial_trials, AcquisitionPolish, AlgorithmSettings, BoltzmannForm, BoltzmannSampler,
    HyperparameterMethod, KernelKind, OutputScaling, Preset, StrategyKind, UnscentedVariant,
    DEFAULT_BOLTZMANN_BETA, DEFAULT_TEMPERATURE, PAPER_BURN_IN_SWEEPS, ROBUST_ESS_SHARE_PER_AXIS,
};
use robopt_engine::space::{Parameter, ParameterKind, Scale, SearchSpace};
use robopt_proto::v1 as pb;
use robopt_proto::validate::{self, FieldViolation};

pub use robopt_rules::DEFAULT_LEASE_SECONDS;

/// The engine's search space of a spec that passed [`validate::study_spec`]; `Err` names
/// what broke only if a stored spec does not (a corrupted store or a rule made stricter).
fn engine_space(parameters: &[pb::ParameterSpec]) -> Result<SearchSpace, String> {
    let mut engine_parameters = Vec::with_capacity(parameters.len());
    for (idx, parameter) in parameters.iter().enumerate() {
        let kind = match &parameter.kind {
            Some(pb::parameter_spec::Kind::Double(range)) => {
                let scale = if range.scale == pb::Scale::Log as i32 { Scale::Log } else { Scale::Linear };
                ParameterKind::Double { min: range.min, max: range.max, scale }
            }
            // The rules hold integer bounds to whole numbers within ±2⁵³: exact as i64.
            Some(pb::parameter_spec::Kind::Integer(range)) => {
                ParameterKind::Integer { min: range.min as i64, max: range.max as i64 }
            }
            Some(pb::parameter_spec::Kind::Categorical(categorical)) => {
                ParameterKind::Categorical { values: categorical.values.clone() }
            }
            None => return Err(format!("parameters[{idx}] has no kind")),
        };
        engine_parameters.push(Parameter { name: parameter.name.clone(), kind });
    }
    SearchSpace::new(engine_parameters).map_err(|violations| robopt_rules::describe(&violations))
}

/// Validates a raw spec (every violation at once, by [`validate::study_spec`], the rules the
/// client checks too) and fills in every default. The result is what the study stores and
/// what CreateStudy's idempotency compares.
pub fn resolve(raw: &pb::StudySpec) -> Result<pb::StudySpec, Vec<FieldViolation>> {
    let violations = validate::study_spec(raw);
    if !violations.is_empty() {
        return Err(violations);
    }
    let space =
        engine_space(&raw.parameters).map_err(|reason| vec![FieldViolation::new("parameters", reason)])?;
    let mut algorithm = raw.algorithm.clone().unwrap_or_default();
    let dim = space.dim();
    // One noise level for all: every numeric parameter gets it, categoricals (which noise
    // never moves) 0, so the stored spec passes its own rules again.
    if algorithm.input_noise.len() <= 1 {
        let sigma = algorithm.input_noise.first().copied().unwrap_or(0.0);
        algorithm.input_noise = space
            .parameters()
            .iter()
            .map(|p| if matches!(p.kind, ParameterKind::Categorical { .. }) { 0.0 } else { sigma })
            .collect();
    }

    // Fill every default, so that the stored spec says exactly what runs. They all come
    // from the engine's one definition (`AlgorithmSettings::defaults` and its constants),
    // for the preset the spec asks for.
    if algorithm.strategy == pb::Strategy::Unspecified as i32 {
        algorithm.strategy = pb::Strategy::UboBoltz as i32;
    }
    if algorithm.preset == pb::Preset::Unspecified as i32 {
        algorithm.preset = pb::Preset::Robust as i32;
    }
    let preset = if algorithm.preset == pb::Preset::Paper as i32 { Preset::Paper } else { Preset::Robust };
    let defaults = AlgorithmSettings::defaults(preset, strategy_kind(algorithm.strategy), dim);
    if algorithm.boltzmann_form == pb::BoltzmannForm::Unspecified as i32 {
        algorithm.boltzmann_form = match defaults.boltzmann {
            BoltzmannForm::Adaptive { .. } => pb::BoltzmannForm::Adaptive,
            BoltzmannForm::Tempered { .. } => pb::BoltzmannForm::Tempered,
            BoltzmannForm::Power { .. } => pb::BoltzmannForm::Power,
        } as i32;
    }
    let (beta, ess_share) = match defaults.boltzmann {
        BoltzmannForm::Adaptive { min_beta, ess_share_per_axis } => (min_beta, ess_share_per_axis),
        BoltzmannForm::Power { beta } => (beta, ROBUST_ESS_SHARE_PER_AXIS),
        BoltzmannForm::Tempered { .. } => (DEFAULT_BOLTZMANN_BETA, ROBUST_ESS_SHARE_PER_AXIS),
    };
    if algorithm.boltzmann_sampler == pb::BoltzmannSampler::Unspecified as i32 {
        algorithm.boltzmann_sampler = proto_sampler(defaults.boltzmann_sampler) as i32;
    }
    // The robust preset learns the observation noise unless a fixed level is given.
    if preset == Preset::Robust && algorithm.observation_noise.is_none() {
        algorithm.learn_observation_noise = defaults.learn_observation_noise;
    }
    algorithm.recommendation_kappa.get_or_insert(defaults.recommendation_kappa);
    algorithm.boltzmann_ess_share_per_axis.get_or_insert(ess_share);
    algorithm.separate_draws.get_or_insert(defaults.separate_draws);
    algorithm.use_executed_parameters.get_or_insert(defaults.use_executed_parameters);
    algorithm.warm_burn_in_sweeps.get_or_insert(defaults.warm_burn_in_sweeps as u32);
    algorithm.mcmc_thinning.get_or_insert(defaults.mcmc_thinning as u32);
    algorithm.slice_width_sds.get_or_insert(defaults.slice_width_sds);
    algorithm.recommend_model_optimum.get_or_insert(defaults.recommend_model_optimum);
    algorithm.recommendation_quadrature_error.get_or_insert(defaults.recommendation_quadrature_error);
    algorithm.recommendation_support_error.get_or_insert(defaults.recommendation_support_error);
    algorithm.answer_check_every.get_or_insert(defaults.answer_check_every);
    // The EXACT integral has no closed form for the additive mix: a study that asks for it
    // gets the kernel alone, unless it asks for the mix too (and is told why not).
    let exact = algorithm.unscented_variant == pb::UnscentedVariant::Exact as i32;
    algorithm.additive_kernel.get_or_insert(defaults.additive_kernel && !exact);
    if algorithm.kernel == pb::Kernel::Unspecified as i32 {
        algorithm.kernel = match defaults.kernel {
            KernelKind::Spartan => pb::Kernel::Spartan,
            KernelKind::Matern52Ard => pb::Kernel::Matern52Ard,
            KernelKind::SquaredExponentialArd => pb::Kernel::SquaredExponentialArd,
        } as i32;
    }
    if algorithm.hyperparameters == pb::Hyperparameters::Unspecified as i32 {
        algorithm.hyperparameters = match defaults.hyperparameters {
            HyperparameterMethod::Mcmc => pb::Hyperparameters::Mcmc,
            HyperparameterMethod::Map => pb::Hyperparameters::Map,
        } as i32;
    }
    if algorithm.acquisition_polish == pb::AcquisitionPolish::Unspecified as i32 {
        algorithm.acquisition_polish = match defaults.acquisition_polish {
            AcquisitionPolish::NelderMead => pb::AcquisitionPolish::NelderMead,
            AcquisitionPolish::Lbfgs => pb::AcquisitionPolish::Lbfgs,
        } as i32;
    }
    if algorithm.unscented_variant == pb::UnscentedVariant::Unspecified as i32 {
        algorithm.unscented_variant = match defaults.unscented_variant {
            UnscentedVariant::Paper => pb::UnscentedVariant::Paper,
            UnscentedVariant::VanDerMerwe => pb::UnscentedVariant::VanDerMerwe,
            UnscentedVariant::Cubature5 => pb::UnscentedVariant::Cubature5,
            UnscentedVariant::Exact => pb::UnscentedVariant::Exact,
        } as i32;
    }
    if algorithm.output_scaling == pb::OutputScaling::Unspecified as i32 {
        algorithm.output_scaling = match defaults.output_scaling {
            OutputScaling::Standardize => pb::OutputScaling::Standardize,
            OutputScaling::None => pb::OutputScaling::None,
        } as i32;
    }
    if algorithm.refit_mode == pb::RefitMode::Unspecified as i32 {
        algorithm.refit_mode = pb::RefitMode::Background as i32;
    }
    // The initial design's size counts parameters, not the one-hot axes of categoricals.
    algorithm.initial_trials.get_or_insert(default_initial_trials(space.parameters().len()));
    algorithm.seed.get_or_insert(defaults.seed);
    algorithm.unscented_alpha.get_or_insert(defaults.unscented_alpha);
    algorithm.unscented_kappa.get_or_insert(defaults.unscented_kappa);
    algorithm.boltzmann_beta.get_or_insert(beta);
    algorithm.temperature.get_or_insert(DEFAULT_TEMPERATURE);
    algorithm.observation_noise.get_or_insert(defaults.observation_noise);
    let mut parameters = raw.parameters.clone();
    for parameter in &mut parameters {
        if let Some(pb::parameter_spec::Kind::Double(range)) = &mut parameter.kind {
            if range.scale == pb::Scale::Unspecified as i32 {
                range.scale = pb::Scale::Linear as i32;
            }
        }
    }
    let goal = if raw.goal == pb::Goal::Unspecified as i32 { pb::Goal::Minimize as i32 } else { raw.goal };
    Ok(pb::StudySpec {
        name: raw.name.clone(),
        parameters,
        goal,
        algorithm: Some(algorithm),
        lease_seconds: Some(raw.lease_seconds.unwrap_or(DEFAULT_LEASE_SECONDS)),
    })
}

/// Whether Suggest waits for a full refit on exactly the current data (SYNCHRONOUS) or
/// takes the newest fit conditioned on it while one refit runs in the background (the
/// default, also for specs stored before the option existed). A service concern: the
/// engine only fits and conditions.
pub fn synchronous_refit(spec: &pb::StudySpec) -> bool {
    spec.algorithm.as_ref().is_some_and(|a| a.refit_mode == pb::RefitMode::Synchronous as i32)
}

/// The engine's view of a resolved spec: its search space and algorithm settings.
pub fn engine_view(spec: &pb::StudySpec) -> Result<(SearchSpace, AlgorithmSettings), String> {
    let space = engine_space(&spec.parameters)?;
    let algorithm = spec.algorithm.clone().unwrap_or_default();
    // A spec stored before presets existed has none: it was created with the paper's
    // settings and keeps them.
    let preset = if algorithm.preset == pb::Preset::Robust as i32 { Preset::Robust } else { Preset::Paper };
    let mut settings = AlgorithmSettings::defaults(preset, strategy_kind(algorithm.strategy), space.dim());
    if algorithm.input_noise.len() == space.parameters().len() {
        // The engine's noise is per unit-cube axis (categoricals span several, all 0).
        settings.input_noise = space.unit_noise(&algorithm.input_noise);
    }
    if let Some(n) = algorithm.initial_trials {
        settings.initial_trials = n;
    }
    settings.seed = algorithm.seed.unwrap_or(settings.seed);
    // Unset or unknown values keep the engine's defaults (`settings`), the one definition.
    settings.kernel = match pb::Kernel::try_from(algorithm.kernel) {
        Ok(pb::Kernel::Matern52Ard) => KernelKind::Matern52Ard,
        Ok(pb::Kernel::SquaredExponentialArd) => KernelKind::SquaredExponentialArd,
        Ok(pb::Kernel::Spartan) => KernelKind::Spartan,
        _ => settings.kernel,
    };
    settings.hyperparameters = match pb::Hyperparameters::try_from(algorithm.hyperparameters) {
        Ok(pb::Hyperparameters::Map) => HyperparameterMethod::Map,
        Ok(pb::Hyperparameters::Mcmc) => HyperparameterMethod::Mcmc,
        _ => settings.hyperparameters,
    };
    settings.unscented_alpha = algorithm.unscented_alpha.unwrap_or(settings.unscented_alpha);
    settings.unscented_kappa = algorithm.unscented_kappa.unwrap_or(settings.unscented_kappa);
    settings.acquisition_polish = match pb::AcquisitionPolish::try_from(algorithm.acquisition_polish) {
        Ok(pb::AcquisitionPolish::Lbfgs) => AcquisitionPolish::Lbfgs,
        _ => AcquisitionPolish::NelderMead,
    };
    settings.unscented_variant = match pb::UnscentedVariant::try_from(algorithm.unscented_variant) {
        Ok(pb::UnscentedVariant::VanDerMerwe) => UnscentedVariant::VanDerMerwe,
        Ok(pb::UnscentedVariant::Cubature5) => UnscentedVariant::Cubature5,
        Ok(pb::UnscentedVariant::Exact) => UnscentedVariant::Exact,
        Ok(pb::UnscentedVariant::Paper) => UnscentedVariant::Paper,
        _ => settings.unscented_variant,
    };
    settings.boltzmann = match pb::BoltzmannForm::try_from(algorithm.boltzmann_form) {
        Ok(pb::BoltzmannForm::Tempered) => {
            BoltzmannForm::Tempered { temperature: algorithm.temperature.unwrap_or(DEFAULT_TEMPERATURE) }
        }
        Ok(pb::BoltzmannForm::Power) => {
            BoltzmannForm::Power { beta: algorithm.boltzmann_beta.unwrap_or(DEFAULT_BOLTZMANN_BETA) }
        }
        Ok(pb::BoltzmannForm::Adaptive) => BoltzmannForm::Adaptive {
            min_beta: algorithm.boltzmann_beta.unwrap_or(DEFAULT_BOLTZMANN_BETA),
            ess_share_per_axis: algorithm.boltzmann_ess_share_per_axis.unwrap_or(ROBUST_ESS_SHARE_PER_AXIS),
        },
        _ => settings.boltzmann,
    };
    settings.boltzmann_sampler = match pb::BoltzmannSampler::try_from(algorithm.boltzmann_sampler) {
        Ok(pb::BoltzmannSampler::ImportanceResampling) => BoltzmannSampler::ImportanceResampling,
        Ok(pb::BoltzmannSampler::MetropolisHastings) => BoltzmannSampler::MetropolisHastings,
        // Pre-preset specs ran the importance-resampling sampler, the default of their day.
        _ if algorithm.preset == pb::Preset::Unspecified as i32 => BoltzmannSampler::ImportanceResampling,
        _ => settings.boltzmann_sampler,
    };
    if let Some(kappa) = algorithm.recommendation_kappa {
        settings.recommendation_kappa = kappa;
    }
    if let Some(separate) = algorithm.separate_draws {
        settings.separate_draws = separate;
    }
    if let Some(executed) = algorithm.use_executed_parameters {
        settings.use_executed_parameters = executed;
    }
    // A stored spec from before these options ran the paper's burn-in on every refit and
    // kept consecutive sweeps.
    settings.warm_burn_in_sweeps =
        algorithm.warm_burn_in_sweeps.map_or(PAPER_BURN_IN_SWEEPS, |sweeps| sweeps as usize);
    settings.mcmc_thinning = algorithm.mcmc_thinning.map_or(1, |sweeps| sweeps as usize);
    // ... and used the authors' fixed slice width.
    settings.slice_width_sds = algorithm.slice_width_sds.unwrap_or(0.0);
    // A stored spec from before this option recommended trials only.
    settings.recommend_model_optimum = algorithm.recommend_model_optimum.unwrap_or(false);
    settings.recommendation_quadrature_error = algorithm.recommendation_quadrature_error.unwrap_or(false);
    settings.recommendation_support_error = algorithm.recommendation_support_error.unwrap_or(false);
    // A spec stored before the option existed never re-evaluated its answer.
    settings.answer_check_every = algorithm.answer_check_every.unwrap_or(0);
    // A spec stored before the option existed used the kernel alone.
    settings.additive_kernel = algorithm.additive_kernel.unwrap_or(false);
    settings.glie_schedule = algorithm.glie_schedule;
    settings.output_scaling = match pb::OutputScaling::try_from(algorithm.output_scaling) {
        Ok(pb::OutputScaling::None) => OutputScaling::None,
        Ok(pb::OutputScaling::Standardize) => OutputScaling::Standardize,
        _ => settings.output_scaling,
    };
    settings.learn_observation_noise = algorithm.learn_observation_noise;
    settings.observation_noise = algorithm.observation_noise.unwrap_or(settings.observation_noise);
    Ok((space, settings))
}

/// The engine's strategy for a proto strategy value (unset or unknown: UBO_BOLTZ).
fn strategy_kind(value: i32) -> StrategyKind {
    match pb::Strategy::try_from(value) {
        Ok(pb::Strategy::Ubo) => StrategyKind::Ubo,
        Ok(pb::Strategy::Bo) => StrategyKind::Bo,
        Ok(pb::Strategy::Sobol) => StrategyKind::Sobol,
        Ok(pb::Strategy::Random) => StrategyKind::Random,
        _ => StrategyKind::UboBoltz,
    }
}

fn proto_sampler(sampler: BoltzmannSampler) -> pb::BoltzmannSampler {
    match sampler {
        BoltzmannSampler::ImportanceResampling => pb::BoltzmannSampler::ImportanceResampling,
        BoltzmannSampler::MetropolisHastings => pb::BoltzmannSampler::MetropolisHastings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn double(name: &str, min: f64, max: f64) -> pb::ParameterSpec {
        pb::ParameterSpec {
            name: name.into(),
            kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange { min, max, scale: 0 })),
        }
    }

    #[test]
    fn defaults_are_filled_in_and_the_engine_view_matches() {
        let raw = pb::StudySpec {
            name: "s".into(),
            parameters: vec![double("a", 0.0, 1.0), double("b", -1.0, 1.0)],
            algorithm: Some(pb::AlgorithmConfig { input_noise: vec![0.02], ..Default::default() }),
            ..Default::default()
        };
        let spec = resolve(&raw).expect("valid");
        let algorithm = spec.algorithm.clone().expect("filled");
        assert_eq!(algorithm.strategy, pb::Strategy::UboBoltz as i32);
        assert_eq!(algorithm.input_noise, vec![0.02, 0.02]);
        assert_eq!(algorithm.initial_trials, Some(10));
        assert_eq!(spec.lease_seconds, Some(DEFAULT_LEASE_SECONDS));
        assert_eq!(spec.goal, pb::Goal::Minimize as i32);
        // Resolving twice changes nothing: idempotent CreateStudy compares resolved specs.
        assert_eq!(resolve(&spec).expect("valid"), spec);
        let (space, settings) = engine_view(&spec).expect("valid");
        assert_eq!(space.dim(), 2);
        assert_eq!(settings.input_noise, vec![0.02, 0.02]);
        assert_eq!(settings.strategy, StrategyKind::UboBoltz);
    }

    fn spec_with(algorithm: pb::AlgorithmConfig) -> pb::StudySpec {
        pb::StudySpec {
            name: "s".into(),
            parameters: vec![double("a", 0.0, 1.0), double("b", -1.0, 1.0)],
            algorithm: Some(algorithm),
            ..Default::default()
        }
    }

    #[test]
    fn the_robust_preset_is_the_default_and_its_settings_come_from_the_engine() {
        let spec = resolve(&spec_with(pb::AlgorithmConfig { input_noise: vec![0.02], ..Default::default() }))
            .expect("valid");
        let algorithm = spec.algorithm.clone().expect("filled");
        assert_eq!(algorithm.preset, pb::Preset::Robust as i32);
        assert_eq!(algorithm.boltzmann_form, pb::BoltzmannForm::Adaptive as i32);
        assert_eq!(algorithm.boltzmann_sampler, pb::BoltzmannSampler::ImportanceResampling as i32);
        assert!(algorithm.learn_observation_noise);
        assert_eq!(algorithm.separate_draws, Some(true));
        assert_eq!(algorithm.use_executed_parameters, Some(true));
        assert_eq!(algorithm.additive_kernel, Some(true));
        assert_eq!(algorithm.answer_check_every, Some(5));
        assert_eq!(resolve(&spec).expect("valid"), spec, "resolving is idempotent");
        let (_, settings) = engine_view(&spec).expect("valid");
        let mut expected = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, 2);
        expected.input_noise = vec![0.02, 0.02];
        expected.initial_trials = 10;
        assert_eq!(settings, expected);
        // A robust spec stored before the refit options existed keeps the refits it ran: the
        // paper's 100 burn-in sweeps, consecutive samples, the fixed slice width.
        let mut before = spec.clone();
        let stored = before.algorithm.as_mut().expect("filled");
        (stored.warm_burn_in_sweeps, stored.mcmc_thinning, stored.slice_width_sds) = (None, None, None);
        let (_, settings) = engine_view(&before).expect("valid");
        assert_eq!((settings.warm_burn_in_sweeps, settings.mcmc_thinning), (PAPER_BURN_IN_SWEEPS, 1));
        assert_eq!(
            settings,
            AlgorithmSettings {
                warm_burn_in_sweeps: 100,
                mcmc_thinning: 1,
                slice_width_sds: 0.0,
                ..expected
            }
        );
        // A spec stored with the refit options but before slice widths keeps the fixed width.
        let mut widthless = spec.clone();
        widthless.algorithm.as_mut().expect("filled").slice_width_sds = None;
        assert_eq!(engine_view(&widthless).expect("valid").1.slice_width_sds, 0.0);
        // A fixed noise level given under the robust preset turns learning off.
        let fixed =
            resolve(&spec_with(pb::AlgorithmConfig { observation_noise: Some(1e-3), ..Default::default() }))
                .expect("valid");
        let (_, settings) = engine_view(&fixed).expect("valid");
        assert!(!settings.learn_observation_noise);
        assert_eq!(settings.observation_noise, 1e-3);
        // The EXACT integral asked for under the robust preset gets the kernel alone (it has
        // no closed form for the additive mix); a spec stored before the mix existed too.
        let exact = resolve(&spec_with(pb::AlgorithmConfig {
            kernel: pb::Kernel::SquaredExponentialArd as i32,
            unscented_variant: pb::UnscentedVariant::Exact as i32,
            input_noise: vec![0.02],
            ..Default::default()
        }))
        .expect("valid");
        assert_eq!(exact.algorithm.as_ref().expect("filled").additive_kernel, Some(false));
        assert!(!engine_view(&exact).expect("valid").1.additive_kernel);
        let mut unmixed = spec.clone();
        unmixed.algorithm.as_mut().expect("filled").additive_kernel = None;
        assert!(!engine_view(&unmixed).expect("valid").1.additive_kernel);
    }

    #[test]
    fn the_paper_preset_gives_the_papers_settings_and_old_specs_keep_theirs() {
        let paper = resolve(&spec_with(pb::AlgorithmConfig {
            preset: pb::Preset::Paper as i32,
            input_noise: vec![0.02],
            ..Default::default()
        }))
        .expect("valid");
        let (_, settings) = engine_view(&paper).expect("valid");
        let mut expected = AlgorithmSettings::paper_defaults(StrategyKind::UboBoltz, 2);
        expected.input_noise = vec![0.02, 0.02];
        expected.initial_trials = 10;
        assert_eq!(settings, expected);
        assert_eq!(settings.boltzmann_sampler, BoltzmannSampler::MetropolisHastings);
        // A spec stored before presets existed: paper settings, with the sampler of its day.
        let mut legacy = paper.clone();
        let algorithm = legacy.algorithm.as_mut().expect("filled");
        algorithm.preset = pb::Preset::Unspecified as i32;
        algorithm.boltzmann_sampler = pb::BoltzmannSampler::Unspecified as i32;
        algorithm.recommendation_kappa = None;
        algorithm.separate_draws = None;
        algorithm.use_executed_parameters = None;
        (algorithm.warm_burn_in_sweeps, algorithm.mcmc_thinning, algorithm.slice_width_sds) =
            (None, None, None);
        algorithm.boltzmann_form = pb::BoltzmannForm::Power as i32;
        let (_, settings) = engine_view(&legacy).expect("valid");
        assert_eq!(settings.boltzmann_sampler, BoltzmannSampler::ImportanceResampling);
        assert_eq!(
            settings,
            AlgorithmSettings { boltzmann_sampler: BoltzmannSampler::ImportanceResampling, ..expected }
        );
    }

    #[test]
    fn bad_robust_options_are_named() {
        let error = resolve(&spec_with(pb::AlgorithmConfig {
            recommendation_kappa: Some(-1.0),
            boltzmann_ess_share_per_axis: Some(1.5),
            preset: 9,
            ..Default::default()
        }))
        .map(|_| ())
        .map_err(|violations| robopt_rules::describe(&violations))
        .unwrap_err();
        for field in
            ["algorithm.recommendation_kappa", "algorithm.boltzmann_ess_share_per_axis", "algorithm.preset"]
        {
            assert!(error.contains(field), "{field} missing from {error}");
        }
    }

    #[test]
    fn every_violation_is_named_in_one_message() {
        let raw = pb::StudySpec {
            name: "bad name".into(),
            parameters: vec![double("a", 1.0, 0.0)],
            algorithm: Some(pb::AlgorithmConfig {
                input_noise: vec![0.1, 0.2, 0.3],
                temperature: Some(-1.0),
                ..Default::default()
            }),
            lease_seconds: Some(0),
            ..Default::default()
        };
        let message = robopt_rules::describe(&resolve(&raw).expect_err("invalid"));
        for needle in ["name", "parameters[0].double", "input_noise", "temperature", "lease_seconds"] {
            assert!(message.contains(needle), "{needle} missing from {message}");
        }
    }
}
