//! Every rule a `StudySpec` must follow, checked in one pass, and the `INVALID_ARGUMENT`
//! status that carries the violations to any client as `google.rpc.BadRequest` details.
//!
//! The server validates with [`study_spec`] before it fills in defaults; the Rust client
//! runs the same function before it connects, so a typo is reported at once and in the
//! same words. The per-field rules themselves live in robopt-rules, shared with the engine
//! and the evaluators.

use crate::v1;
pub use robopt_rules::FieldViolation;
use robopt_rules::{KindView, ParameterView};
use tonic_types::StatusExt;

/// Pushes a violation when `value` is not a known value of the prost enum `$ty`, listing
/// the names that are (the enum's own, so the list cannot go stale).
macro_rules! check_enum {
    ($violations:expr, $ty:ty, $value:expr, $field:expr) => {
        if <$ty>::try_from($value).is_err() {
            let known: Vec<&str> =
                (1..64).filter_map(|v| <$ty>::try_from(v).ok()).map(|e| e.as_str_name()).collect();
            $violations.push(FieldViolation::new(
                $field,
                format!("unknown value {}; use one of {}", $value, known.join(", ")),
            ));
        }
    };
}

/// Every violation of `spec`, with fields named by their path in `StudySpec`
/// (`name`, `parameters[0].double`, `algorithm.input_noise[1]`, …). Empty when valid.
/// Unset fields are fine: they mean "the default".
pub fn study_spec(spec: &v1::StudySpec) -> Vec<FieldViolation> {
    let mut violations = Vec::new();
    if let Err(reason) = robopt_rules::study_name(&spec.name) {
        violations.push(FieldViolation::new("name", reason));
    }
    for (idx, parameter) in spec.parameters.iter().enumerate() {
        if let Some(v1::parameter_spec::Kind::Double(range)) = &parameter.kind {
            check_enum!(violations, v1::Scale, range.scale, format!("parameters[{idx}].double.scale"));
        }
    }
    violations.extend(robopt_rules::parameters(spec.parameters.iter().map(parameter_view)));
    check_enum!(violations, v1::Goal, spec.goal, "goal");
    if let Some(algorithm) = &spec.algorithm {
        let categorical: Vec<bool> = spec
            .parameters
            .iter()
            .map(|p| matches!(p.kind, Some(v1::parameter_spec::Kind::Categorical(_))))
            .collect();
        algorithm_config(algorithm, &categorical, &mut violations);
    }
    if let Some(seconds) = spec.lease_seconds {
        if let Err(reason) = robopt_rules::lease_seconds(seconds) {
            violations.push(FieldViolation::new("lease_seconds", reason));
        }
    }
    violations
}

/// A proto parameter as the shared rules see it.
pub fn parameter_view(parameter: &v1::ParameterSpec) -> ParameterView<'_> {
    let kind = parameter.kind.as_ref().map(|kind| match kind {
        v1::parameter_spec::Kind::Double(range) => {
            KindView::Double { min: range.min, max: range.max, log: range.scale == v1::Scale::Log as i32 }
        }
        v1::parameter_spec::Kind::Integer(range) => KindView::Integer { min: range.min, max: range.max },
        v1::parameter_spec::Kind::Categorical(categorical) => {
            KindView::Categorical { values: &categorical.values }
        }
    });
    ParameterView { name: &parameter.name, kind }
}

fn algorithm_config(
    algorithm: &v1::AlgorithmConfig,
    categorical: &[bool],
    violations: &mut Vec<FieldViolation>,
) {
    check_enum!(violations, v1::Strategy, algorithm.strategy, "algorithm.strategy");
    check_enum!(violations, v1::Kernel, algorithm.kernel, "algorithm.kernel");
    check_enum!(violations, v1::Hyperparameters, algorithm.hyperparameters, "algorithm.hyperparameters");
    check_enum!(violations, v1::UnscentedVariant, algorithm.unscented_variant, "algorithm.unscented_variant");
    check_enum!(
        violations,
        v1::AcquisitionPolish,
        algorithm.acquisition_polish,
        "algorithm.acquisition_polish"
    );
    check_enum!(violations, v1::BoltzmannForm, algorithm.boltzmann_form, "algorithm.boltzmann_form");
    check_enum!(violations, v1::OutputScaling, algorithm.output_scaling, "algorithm.output_scaling");
    check_enum!(violations, v1::Preset, algorithm.preset, "algorithm.preset");
    check_enum!(violations, v1::BoltzmannSampler, algorithm.boltzmann_sampler, "algorithm.boltzmann_sampler");
    check_enum!(violations, v1::RefitMode, algorithm.refit_mode, "algorithm.refit_mode");
    violations.extend(robopt_rules::input_noise(&algorithm.input_noise, categorical));
    if algorithm.initial_trials == Some(0) {
        violations.push(FieldViolation::new(
            "algorithm.initial_trials",
            "must be at least 1 (omit it for the default max(5, 5·d))",
        ));
    }
    let positive = [
        ("algorithm.unscented_alpha", algorithm.unscented_alpha),
        ("algorithm.boltzmann_beta", algorithm.boltzmann_beta),
        ("algorithm.temperature", algorithm.temperature),
        ("algorithm.observation_noise", algorithm.observation_noise),
    ];
    for (field, value) in positive {
        if let Some(v) = value.filter(|v| !(v.is_finite() && *v > 0.0)) {
            violations.push(FieldViolation::new(field, format!("must be a positive finite number, got {v}")));
        }
    }
    if let Some(kappa) = algorithm.unscented_kappa.filter(|k| !k.is_finite()) {
        violations
            .push(FieldViolation::new("algorithm.unscented_kappa", format!("must be finite, got {kappa}")));
    }
    if let Some(kappa) = algorithm.recommendation_kappa.filter(|k| !(k.is_finite() && *k >= 0.0)) {
        violations.push(FieldViolation::new(
            "algorithm.recommendation_kappa",
            format!("must be finite and ≥ 0, got {kappa}"),
        ));
    }
    if let Some(Err(why)) = algorithm.warm_burn_in_sweeps.map(robopt_rules::warm_burn_in_sweeps) {
        violations.push(FieldViolation::new("algorithm.warm_burn_in_sweeps", why));
    }
    if let Some(Err(why)) = algorithm.mcmc_thinning.map(robopt_rules::mcmc_thinning) {
        violations.push(FieldViolation::new("algorithm.mcmc_thinning", why));
    }
    if let Some(Err(why)) = algorithm.slice_width_sds.map(robopt_rules::slice_width_sds) {
        violations.push(FieldViolation::new("algorithm.slice_width_sds", why));
    }
    if let Some(share) =
        algorithm.boltzmann_ess_share_per_axis.filter(|s| !(s.is_finite() && *s > 0.0 && *s <= 1.0))
    {
        violations.push(FieldViolation::new(
            "algorithm.boltzmann_ess_share_per_axis",
            format!("must be in (0, 1], got {share}"),
        ));
    }
}

/// An `INVALID_ARGUMENT` status for `violations`: the message lists them all
/// (`{summary}: field: what; …`), and `google.rpc.BadRequest` details carry each field
/// path prefixed by `prefix` (the request field holding the checked message, e.g. `spec`),
/// so clients in any language can point at the field.
pub fn invalid_argument(summary: &str, prefix: &str, violations: &[FieldViolation]) -> tonic::Status {
    let path = |field: &str| if prefix.is_empty() { field.to_string() } else { format!("{prefix}.{field}") };
    let prefixed: Vec<FieldViolation> =
        violations.iter().map(|v| FieldViolation::new(path(&v.field), v.description.clone())).collect();
    let details = tonic_types::ErrorDetails::with_bad_request(
        prefixed
            .iter()
            .map(|v| tonic_types::FieldViolation::new(v.field.clone(), v.description.clone()))
            .collect::<Vec<_>>(),
    );
    tonic::Status::with_error_details(
        tonic::Code::InvalidArgument,
        format!("{summary}: {}", robopt_rules::describe(&prefixed)),
        details,
    )
}

/// The field violations a status carries as `google.rpc.BadRequest` details (empty when it
/// has none), so a client can name the fields to fix.
pub fn field_violations(status: &tonic::Status) -> Vec<FieldViolation> {
    status
        .get_details_bad_request()
        .map(|bad| {
            bad.field_violations.into_iter().map(|v| FieldViolation::new(v.field, v.description)).collect()
        })
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn double(name: &str, min: f64, max: f64) -> v1::ParameterSpec {
        v1::ParameterSpec {
            name: name.into(),
            kind: Some(v1::parameter_spec::Kind::Double(v1::DoubleRange { min, max, scale: 0 })),
        }
    }

    fn fields(violations: &[FieldViolation]) -> Vec<&str> {
        violations.iter().map(|v| v.field.as_str()).collect()
    }

    #[test]
    fn a_minimal_spec_is_valid() {
        let spec =
            v1::StudySpec { name: "s".into(), parameters: vec![double("x", 0.0, 1.0)], ..Default::default() };
        assert_eq!(study_spec(&spec), []);
    }

    #[test]
    fn every_violation_is_named_by_its_path() {
        let spec = v1::StudySpec {
            name: "bad name".into(),
            parameters: vec![
                double("a", 1.0, 0.0),
                v1::ParameterSpec {
                    name: "b".into(),
                    kind: Some(v1::parameter_spec::Kind::Double(v1::DoubleRange {
                        min: 0.0,
                        max: 1.0,
                        scale: 7,
                    })),
                },
            ],
            goal: 9,
            algorithm: Some(v1::AlgorithmConfig {
                input_noise: vec![0.1, 0.2, 0.3],
                temperature: Some(-1.0),
                initial_trials: Some(0),
                recommendation_kappa: Some(-1.0),
                boltzmann_ess_share_per_axis: Some(1.5),
                warm_burn_in_sweeps: Some(1_001),
                mcmc_thinning: Some(0),
                slice_width_sds: Some(-1.0),
                preset: 9,
                ..Default::default()
            }),
            lease_seconds: Some(0),
        };
        let violations = study_spec(&spec);
        assert_eq!(
            fields(&violations),
            [
                "name",
                "parameters[1].double.scale",
                "parameters[0].double",
                "goal",
                "algorithm.preset",
                "algorithm.input_noise",
                "algorithm.initial_trials",
                "algorithm.temperature",
                "algorithm.recommendation_kappa",
                "algorithm.warm_burn_in_sweeps",
                "algorithm.mcmc_thinning",
                "algorithm.slice_width_sds",
                "algorithm.boltzmann_ess_share_per_axis",
                "lease_seconds",
            ]
        );
        let preset = &violations[4].description;
        assert!(preset.contains("PRESET_ROBUST, PRESET_PAPER"), "{preset}");
        assert!(violations[1].description.contains("LINEAR, LOG"), "{}", violations[1].description);
    }

    #[test]
    fn violations_travel_as_bad_request_details() {
        let violations = [FieldViolation::new("name", "needs one"), FieldViolation::new("goal", "unknown")];
        let status = invalid_argument("invalid study spec", "spec", &violations);
        assert_eq!(status.code(), tonic::Code::InvalidArgument);
        assert_eq!(status.message(), "invalid study spec: spec.name: needs one; spec.goal: unknown");
        // Through the wire format: the details are bytes in the status, decoded again.
        let decoded =
            tonic::Status::with_details(status.code(), status.message(), status.details().to_vec().into());
        let back = field_violations(&decoded);
        assert_eq!(fields(&back), ["spec.name", "spec.goal"]);
        assert_eq!(back[0].description, "needs one");
        assert!(field_violations(&tonic::Status::invalid_argument("plain")).is_empty());
    }
}
