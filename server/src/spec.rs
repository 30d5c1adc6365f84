//! Validation at the edge: a raw `StudySpec` from the wire becomes a resolved spec (every
//! default filled in, stored as the study's spec) or one `INVALID_ARGUMENT` listing every
//! violation. Stored specs convert back to the engine's types; the engine never re-checks.

use robopt_engine::config::{
    default_initial_trials, AlgorithmSettings, BoltzmannForm, BoltzmannSampler, HyperparameterMethod,
    KernelKind, OutputScaling, Preset, StrategyKind, UnscentedVariant, ROBUST_ESS_SHARE_PER_AXIS,
};
use robopt_engine::space::{Parameter, ParameterKind, Scale, SearchSpace};
use robopt_proto::v1 as pb;

/// Default lease of a suggested trial, in seconds.
pub const DEFAULT_LEASE_SECONDS: u32 = 3600;
/// Longest lease a study may ask for (30 days).
pub const MAX_LEASE_SECONDS: u32 = 30 * 24 * 3600;

/// Whether `name` is an acceptable study name: `[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}`.
pub fn is_valid_study_name(name: &str) -> bool {
    let mut chars = name.chars();
    let Some(first) = chars.next() else { return false };
    name.len() <= 128
        && (first.is_ascii_alphanumeric() || first == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'))
}

/// A list of field violations, turned into one readable message.
#[derive(Debug, Default)]
pub struct Violations(Vec<String>);

impl Violations {
    fn add(&mut self, field: &str, message: impl std::fmt::Display) {
        self.0.push(format!("{field}: {message}"));
    }

    /// Ok if empty, else the joined message.
    fn into_result(self) -> Result<(), String> {
        if self.0.is_empty() {
            Ok(())
        } else {
            Err(format!("invalid study spec: {}", self.0.join("; ")))
        }
    }
}

fn engine_space(parameters: &[pb::ParameterSpec], violations: &mut Violations) -> Option<SearchSpace> {
    let mut engine_parameters = Vec::with_capacity(parameters.len());
    for (idx, parameter) in parameters.iter().enumerate() {
        let kind = match &parameter.kind {
            Some(pb::parameter_spec::Kind::Double(range)) => {
                let scale = match pb::Scale::try_from(range.scale) {
                    Ok(pb::Scale::Log) => Scale::Log,
                    Ok(pb::Scale::Linear | pb::Scale::Unspecified) => Scale::Linear,
                    Err(_) => {
                        violations.add(
                            &format!("parameters[{idx}].double.scale"),
                            format!("unknown scale {}; use LINEAR or LOG", range.scale),
                        );
                        Scale::Linear
                    }
                };
                ParameterKind::Double { min: range.min, max: range.max, scale }
            }
            Some(pb::parameter_spec::Kind::Integer(range)) => {
                let integral = |v: f64| v.is_finite() && v.fract() == 0.0 && v.abs() < 2f64.powi(53);
                if !integral(range.min) || !integral(range.max) {
                    violations.add(
                        &format!("parameters[{idx}].integer"),
                        format!("bounds must be integral, got [{}, {}]", range.min, range.max),
                    );
                    continue;
                }
                ParameterKind::Integer { min: range.min as i64, max: range.max as i64 }
            }
            None => {
                violations.add(&format!("parameters[{idx}]"), "set `double` or `integer`");
                continue;
            }
        };
        engine_parameters.push(Parameter { name: parameter.name.clone(), kind });
    }
    if parameters.is_empty() {
        violations.add("parameters", "a study needs at least one parameter");
        return None;
    }
    // The Sobol design (every strategy's first trials) is defined up to this dimension.
    if parameters.len() > robopt_engine::sobol::MAX_DIM {
        violations.add(
            "parameters",
            format!(
                "a study has at most {} parameters, got {}",
                robopt_engine::sobol::MAX_DIM,
                parameters.len()
            ),
        );
        return None;
    }
    match SearchSpace::new(engine_parameters) {
        Ok(space) => Some(space),
        Err(space_violations) => {
            for v in space_violations {
                violations.add(&v.field, v.message);
            }
            None
        }
    }
}

fn positive_finite(value: Option<f64>, field: &str, violations: &mut Violations) {
    if let Some(v) = value {
        if !(v.is_finite() && v > 0.0) {
            violations.add(field, format!("must be a positive finite number, got {v}"));
        }
    }
}

fn check_enum<E: TryFrom<i32>>(value: i32, field: &str, allowed: &str, violations: &mut Violations) {
    if E::try_from(value).is_err() {
        violations.add(field, format!("unknown value {value}; use one of {allowed}"));
    }
}

/// Validates a raw spec and fills in every default. The result is what the study stores
/// and what CreateStudy's idempotency compares.
pub fn resolve(raw: &pb::StudySpec) -> Result<pb::StudySpec, String> {
    let mut violations = Violations::default();
    if !is_valid_study_name(&raw.name) {
        violations.add("name", format!("{:?} must match [A-Za-z0-9_][A-Za-z0-9_.-]{{0,127}}", raw.name));
    }
    let space = engine_space(&raw.parameters, &mut violations);
    check_enum::<pb::Goal>(raw.goal, "goal", "MINIMIZE, MAXIMIZE", &mut violations);
    let dim = raw.parameters.len().max(1);
    let mut algorithm = raw.algorithm.clone().unwrap_or_default();
    check_enum::<pb::Strategy>(
        algorithm.strategy,
        "algorithm.strategy",
        "UBO_BOLTZ, UBO, BO, SOBOL, RANDOM",
        &mut violations,
    );
    check_enum::<pb::Kernel>(algorithm.kernel, "algorithm.kernel", "SPARTAN, MATERN52_ARD", &mut violations);
    check_enum::<pb::Hyperparameters>(
        algorithm.hyperparameters,
        "algorithm.hyperparameters",
        "MCMC, MAP",
        &mut violations,
    );
    check_enum::<pb::UnscentedVariant>(
        algorithm.unscented_variant,
        "algorithm.unscented_variant",
        "PAPER, VAN_DER_MERWE, CUBATURE5",
        &mut violations,
    );
    check_enum::<pb::BoltzmannForm>(
        algorithm.boltzmann_form,
        "algorithm.boltzmann_form",
        "POWER, TEMPERED",
        &mut violations,
    );
    check_enum::<pb::OutputScaling>(
        algorithm.output_scaling,
        "algorithm.output_scaling",
        "STANDARDIZE, NONE",
        &mut violations,
    );
    check_enum::<pb::Preset>(
        algorithm.preset,
        "algorithm.preset",
        "PRESET_ROBUST, PRESET_PAPER",
        &mut violations,
    );
    check_enum::<pb::BoltzmannSampler>(
        algorithm.boltzmann_sampler,
        "algorithm.boltzmann_sampler",
        "IMPORTANCE_RESAMPLING, METROPOLIS_HASTINGS",
        &mut violations,
    );
    check_enum::<pb::RefitMode>(
        algorithm.refit_mode,
        "algorithm.refit_mode",
        "BACKGROUND, SYNCHRONOUS",
        &mut violations,
    );
    if let Some(kappa) = algorithm.recommendation_kappa {
        if !(kappa.is_finite() && kappa >= 0.0) {
            violations.add("algorithm.recommendation_kappa", format!("must be finite and ≥ 0, got {kappa}"));
        }
    }
    if let Some(share) = algorithm.boltzmann_ess_share_per_axis {
        if !(share.is_finite() && share > 0.0 && share <= 1.0) {
            violations
                .add("algorithm.boltzmann_ess_share_per_axis", format!("must be in (0, 1], got {share}"));
        }
    }
    match algorithm.input_noise.len() {
        0 => algorithm.input_noise = vec![0.0; dim],
        1 => algorithm.input_noise = vec![algorithm.input_noise[0]; dim],
        n if n == raw.parameters.len() => {}
        n => violations.add(
            "algorithm.input_noise",
            format!("give one value or one per parameter ({}), got {n}", raw.parameters.len()),
        ),
    }
    for (idx, &sigma) in algorithm.input_noise.iter().enumerate() {
        if !(sigma.is_finite() && (0.0..=1.0).contains(&sigma)) {
            violations.add(
                &format!("algorithm.input_noise[{idx}]"),
                format!("must be in [0, 1] (unit-cube units), got {sigma}"),
            );
        }
    }
    if algorithm.initial_trials == Some(0) {
        violations
            .add("algorithm.initial_trials", "must be at least 1 (omit it for the default max(5, 5·d))");
    }
    positive_finite(algorithm.unscented_alpha, "algorithm.unscented_alpha", &mut violations);
    positive_finite(algorithm.boltzmann_beta, "algorithm.boltzmann_beta", &mut violations);
    positive_finite(algorithm.temperature, "algorithm.temperature", &mut violations);
    positive_finite(algorithm.observation_noise, "algorithm.observation_noise", &mut violations);
    if let Some(kappa) = algorithm.unscented_kappa {
        if !kappa.is_finite() {
            violations.add("algorithm.unscented_kappa", format!("must be finite, got {kappa}"));
        }
    }
    let lease_seconds = raw.lease_seconds.unwrap_or(DEFAULT_LEASE_SECONDS);
    if !(1..=MAX_LEASE_SECONDS).contains(&lease_seconds) {
        violations.add("lease_seconds", format!("must be in [1, {MAX_LEASE_SECONDS}], got {lease_seconds}"));
    }
    violations.into_result()?;
    let space = space.ok_or("invalid search space")?;

    // Fill every default, so that the stored spec says exactly what runs: first the preset,
    // whose defaults (engine `AlgorithmSettings::defaults`, the one definition) fill the
    // options it governs.
    if algorithm.strategy == pb::Strategy::Unspecified as i32 {
        algorithm.strategy = pb::Strategy::UboBoltz as i32;
    }
    if algorithm.preset == pb::Preset::Unspecified as i32 {
        algorithm.preset = pb::Preset::Robust as i32;
    }
    let preset = if algorithm.preset == pb::Preset::Paper as i32 { Preset::Paper } else { Preset::Robust };
    let defaults = AlgorithmSettings::defaults(preset, strategy_kind(algorithm.strategy), space.dim());
    if algorithm.boltzmann_form == pb::BoltzmannForm::Unspecified as i32 {
        algorithm.boltzmann_form = match defaults.boltzmann {
            BoltzmannForm::Adaptive { .. } => pb::BoltzmannForm::Adaptive,
            BoltzmannForm::Tempered { .. } => pb::BoltzmannForm::Tempered,
            BoltzmannForm::Power { .. } => pb::BoltzmannForm::Power,
        } as i32;
    }
    if algorithm.boltzmann_sampler == pb::BoltzmannSampler::Unspecified as i32 {
        algorithm.boltzmann_sampler = proto_sampler(defaults.boltzmann_sampler) as i32;
    }
    // The robust preset learns the observation noise unless a fixed level is given.
    if preset == Preset::Robust && algorithm.observation_noise.is_none() {
        algorithm.learn_observation_noise = defaults.learn_observation_noise;
    }
    algorithm.recommendation_kappa.get_or_insert(defaults.recommendation_kappa);
    algorithm.boltzmann_ess_share_per_axis.get_or_insert(ROBUST_ESS_SHARE_PER_AXIS);
    algorithm.separate_draws.get_or_insert(defaults.separate_draws);
    algorithm.use_executed_parameters.get_or_insert(defaults.use_executed_parameters);
    if algorithm.kernel == pb::Kernel::Unspecified as i32 {
        algorithm.kernel = pb::Kernel::Spartan as i32;
    }
    if algorithm.hyperparameters == pb::Hyperparameters::Unspecified as i32 {
        algorithm.hyperparameters = pb::Hyperparameters::Mcmc as i32;
    }
    if algorithm.unscented_variant == pb::UnscentedVariant::Unspecified as i32 {
        algorithm.unscented_variant = pb::UnscentedVariant::Paper as i32;
    }
    if algorithm.output_scaling == pb::OutputScaling::Unspecified as i32 {
        algorithm.output_scaling = pb::OutputScaling::Standardize as i32;
    }
    if algorithm.refit_mode == pb::RefitMode::Unspecified as i32 {
        algorithm.refit_mode = pb::RefitMode::Background as i32;
    }
    algorithm.initial_trials.get_or_insert(default_initial_trials(space.dim()));
    algorithm.seed.get_or_insert(0);
    algorithm.unscented_alpha.get_or_insert(1.0);
    algorithm.unscented_kappa.get_or_insert(0.0);
    algorithm.boltzmann_beta.get_or_insert(1.0);
    algorithm.temperature.get_or_insert(0.4);
    algorithm.observation_noise.get_or_insert(1e-4);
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
        lease_seconds: Some(lease_seconds),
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
    let mut violations = Violations::default();
    let space = engine_space(&spec.parameters, &mut violations);
    violations.into_result()?;
    let space = space.ok_or("invalid search space")?;
    let algorithm = spec.algorithm.clone().unwrap_or_default();
    // A spec stored before presets existed has none: it was created with the paper's
    // settings and keeps them.
    let preset = if algorithm.preset == pb::Preset::Robust as i32 { Preset::Robust } else { Preset::Paper };
    let mut settings = AlgorithmSettings::defaults(preset, strategy_kind(algorithm.strategy), space.dim());
    if algorithm.input_noise.len() == space.dim() {
        settings.input_noise = algorithm.input_noise.clone();
    }
    if let Some(n) = algorithm.initial_trials {
        settings.initial_trials = n;
    }
    settings.seed = algorithm.seed.unwrap_or(0);
    settings.kernel = match pb::Kernel::try_from(algorithm.kernel) {
        Ok(pb::Kernel::Matern52Ard) => KernelKind::Matern52Ard,
        _ => KernelKind::Spartan,
    };
    settings.hyperparameters = match pb::Hyperparameters::try_from(algorithm.hyperparameters) {
        Ok(pb::Hyperparameters::Map) => HyperparameterMethod::Map,
        _ => HyperparameterMethod::Mcmc,
    };
    settings.unscented_alpha = algorithm.unscented_alpha.unwrap_or(1.0);
    settings.unscented_kappa = algorithm.unscented_kappa.unwrap_or(0.0);
    settings.unscented_variant = match pb::UnscentedVariant::try_from(algorithm.unscented_variant) {
        Ok(pb::UnscentedVariant::VanDerMerwe) => UnscentedVariant::VanDerMerwe,
        Ok(pb::UnscentedVariant::Cubature5) => UnscentedVariant::Cubature5,
        _ => UnscentedVariant::Paper,
    };
    settings.boltzmann = match pb::BoltzmannForm::try_from(algorithm.boltzmann_form) {
        Ok(pb::BoltzmannForm::Tempered) => {
            BoltzmannForm::Tempered { temperature: algorithm.temperature.unwrap_or(0.4) }
        }
        Ok(pb::BoltzmannForm::Power) => {
            BoltzmannForm::Power { beta: algorithm.boltzmann_beta.unwrap_or(1.0) }
        }
        Ok(pb::BoltzmannForm::Adaptive) => BoltzmannForm::Adaptive {
            min_beta: algorithm.boltzmann_beta.unwrap_or(1.0),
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
    settings.glie_schedule = algorithm.glie_schedule;
    settings.output_scaling = match pb::OutputScaling::try_from(algorithm.output_scaling) {
        Ok(pb::OutputScaling::None) => OutputScaling::None,
        _ => OutputScaling::Standardize,
    };
    settings.learn_observation_noise = algorithm.learn_observation_noise;
    settings.observation_noise = algorithm.observation_noise.unwrap_or(1e-4);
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
        assert_eq!(resolve(&spec).expect("valid"), spec, "resolving is idempotent");
        let (_, settings) = engine_view(&spec).expect("valid");
        let mut expected = AlgorithmSettings::robust_defaults(StrategyKind::UboBoltz, 2);
        expected.input_noise = vec![0.02, 0.02];
        expected.initial_trials = 10;
        assert_eq!(settings, expected);
        // A fixed noise level given under the robust preset turns learning off.
        let fixed =
            resolve(&spec_with(pb::AlgorithmConfig { observation_noise: Some(1e-3), ..Default::default() }))
                .expect("valid");
        let (_, settings) = engine_view(&fixed).expect("valid");
        assert!(!settings.learn_observation_noise);
        assert_eq!(settings.observation_noise, 1e-3);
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
        let message = resolve(&raw).expect_err("invalid");
        for needle in ["name", "parameters[0].double", "input_noise", "temperature", "lease_seconds"] {
            assert!(message.contains(needle), "{needle} missing from {message}");
        }
    }
}
