//! Building a [`StudySpec`] from what people type: `--param` strings, `k=v` lists and JSON
//! spec files, with messages that say what to fix.
//!
//! [`validate`] runs the server's own checks (`robopt_proto::validate`, on the shared rules
//! of robopt-rules), so a typo is reported before any connection is made, all at once and
//! in the words the server would use.
//!
//! Parameter syntax (one dimension of the search space):
//! ```text
//! NAME=double:MIN:MAX          continuous, linear scale
//! NAME=double:MIN:MAX:log      continuous, log scale (MIN > 0)
//! NAME=int:MIN:MAX             integer, both bounds included
//! NAME=cat:A,B,C               categorical: one of the listed values
//! ```

use std::collections::HashMap;

use robopt_proto::v1::{
    parameter_spec, CategoricalSpec, CreateStudyRequest, DoubleRange, IntegerRange, ParameterSpec, Scale,
    StudySpec,
};

use crate::json::{self, JsonError};

/// The `--param` grammar, quoted in error messages.
pub const PARAMETER_SYNTAX: &str = "NAME=double:MIN:MAX[:log], NAME=int:MIN:MAX or NAME=cat:A,B,C";

/// What is wrong with a spec or a typed value. Every variant keeps the offending text.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpecError {
    /// A `--param` string does not parse or describes an impossible range.
    #[error("parameter {input:?}: {reason}")]
    Parameter {
        /// The text as typed.
        input: String,
        /// What to fix.
        reason: String,
    },
    /// A `k=v,k=v` list does not parse.
    #[error("{input:?}: {reason}")]
    Assignment {
        /// The text as typed.
        input: String,
        /// What to fix.
        reason: String,
    },
    /// A JSON spec does not parse as a `StudySpec` (or a `CreateStudyRequest`).
    #[error("not a valid StudySpec in proto3 JSON")]
    Json(#[source] JsonError),
    /// The spec parses but breaks the rules of `optimizer.proto`; every violation is listed
    /// with the field to fix.
    #[error("invalid study spec: {}", robopt_rules::describe(.0))]
    Invalid(Vec<robopt_rules::FieldViolation>),
}

/// Parses one parameter in the `--param` syntax ([`PARAMETER_SYNTAX`]) and checks its range.
pub fn parse_parameter(input: &str) -> Result<ParameterSpec, SpecError> {
    let fail = |reason: String| SpecError::Parameter { input: input.to_string(), reason };
    let (name, definition) =
        input.split_once('=').ok_or_else(|| fail(format!("expected {PARAMETER_SYNTAX}")))?;
    let name = name.trim();
    robopt_rules::parameter_name(name).map_err(fail)?;
    if let Some((kind, list)) = definition.split_once(':') {
        if is_categorical(kind.trim()) {
            let values: Vec<String> = list.split(',').map(|v| v.trim().to_string()).collect();
            let parameter = ParameterSpec {
                name: name.to_string(),
                kind: Some(parameter_spec::Kind::Categorical(CategoricalSpec { values })),
            };
            check_parameter_range(&parameter).map_err(fail)?;
            return Ok(parameter);
        }
    }
    let fields: Vec<&str> = definition.split(':').map(str::trim).collect();
    let kind = match fields.as_slice() {
        [kind, min, max, rest @ ..] if is_double(kind) => {
            let scale = match rest {
                [] => Scale::Linear,
                [scale] if scale.eq_ignore_ascii_case("linear") => Scale::Linear,
                [scale] if scale.eq_ignore_ascii_case("log") => Scale::Log,
                [scale] => return Err(fail(format!("unknown scale {scale:?}; use linear or log"))),
                _ => return Err(fail(format!("too many ':' fields; expected {PARAMETER_SYNTAX}"))),
            };
            let range = DoubleRange {
                min: parse_bound("min", min).map_err(fail)?,
                max: parse_bound("max", max).map_err(fail)?,
                scale: scale as i32,
            };
            parameter_spec::Kind::Double(range)
        }
        [kind, min, max] if is_integer(kind) => parameter_spec::Kind::Integer(IntegerRange {
            min: parse_bound("min", min).map_err(fail)?,
            max: parse_bound("max", max).map_err(fail)?,
        }),
        [kind, _, _, _, ..] if is_integer(kind) => {
            return Err(fail("int parameters take no scale; expected NAME=int:MIN:MAX".to_string()));
        }
        [kind, ..] if !is_double(kind) && !is_integer(kind) => {
            return Err(fail(format!("unknown kind {kind:?}; use double, int or cat ({PARAMETER_SYNTAX})")));
        }
        _ => return Err(fail(format!("expected {PARAMETER_SYNTAX}"))),
    };
    let parameter = ParameterSpec { name: name.to_string(), kind: Some(kind) };
    check_parameter_range(&parameter).map_err(fail)?;
    Ok(parameter)
}

fn is_double(kind: &str) -> bool {
    kind.eq_ignore_ascii_case("double") || kind.eq_ignore_ascii_case("float")
}

fn is_categorical(kind: &str) -> bool {
    kind.eq_ignore_ascii_case("cat") || kind.eq_ignore_ascii_case("categorical")
}

fn is_integer(kind: &str) -> bool {
    kind.eq_ignore_ascii_case("int") || kind.eq_ignore_ascii_case("integer")
}

fn parse_bound(which: &str, text: &str) -> Result<f64, String> {
    let value: f64 = text.parse().map_err(|_| format!("{which} {text:?} is not a number"))?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err(format!("{which} must be finite (got {text})"))
    }
}

/// Checks a parameter's kind and bounds by the shared rules.
fn check_parameter_range(parameter: &ParameterSpec) -> Result<(), String> {
    let kind = robopt_proto::validate::parameter_view(parameter)
        .kind
        .ok_or_else(|| "set its kind: double, int or cat".to_string())?;
    robopt_rules::bounds(&kind).map_err(|(_, reason)| reason)
}

/// Checks `spec` by the server's own rules (`robopt_proto::validate::study_spec`) and lists
/// every violation with the field to fix.
pub fn validate(spec: &StudySpec) -> Result<(), SpecError> {
    let violations = robopt_proto::validate::study_spec(spec);
    if violations.is_empty() {
        Ok(())
    } else {
        Err(SpecError::Invalid(violations))
    }
}

/// Parses a JSON spec in proto3 JSON naming: either a bare `StudySpec`
/// (`{"name": "demo", "parameters": [...]}`) or a `CreateStudyRequest` wrapping one
/// (`{"spec": {...}}`, the body grpcurl sends), so the same file works for both tools.
/// Only the syntax is checked here; call [`validate`] once any overrides are applied.
pub fn study_spec_from_json(text: &str) -> Result<StudySpec, SpecError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|error| SpecError::Json(error.into()))?;
    let is_request = value.as_object().is_some_and(|object| object.len() == 1 && object.contains_key("spec"));
    if is_request {
        // Parse the text itself rather than `value`, so errors keep their line and column.
        let request: CreateStudyRequest = json::from_str(text).map_err(SpecError::Json)?;
        Ok(request.spec.unwrap_or_default())
    } else {
        json::from_str(text).map_err(SpecError::Json)
    }
}

/// Parses `k=v,k=v` into a map of numbers (the `--executed` flag: the parameters the robot
/// really ran). Whitespace around names and values is ignored; names must be unique.
pub fn parse_assignments(input: &str) -> Result<HashMap<String, f64>, SpecError> {
    let fail = |reason: String| SpecError::Assignment { input: input.to_string(), reason };
    let mut values = HashMap::new();
    for item in input.split(',').map(str::trim).filter(|item| !item.is_empty()) {
        let (name, value) =
            item.split_once('=').ok_or_else(|| fail(format!("{item:?} is not NAME=VALUE")))?;
        let (name, value) = (name.trim(), value.trim());
        robopt_rules::parameter_name(name).map_err(fail)?;
        let number: f64 =
            value.parse().map_err(|_| fail(format!("value {value:?} of {name:?} is not a number")))?;
        if !number.is_finite() {
            return Err(fail(format!("value of {name:?} must be finite (got {value})")));
        }
        if values.insert(name.to_string(), number).is_some() {
            return Err(fail(format!("{name:?} is given twice")));
        }
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use robopt_proto::v1::{AlgorithmConfig, Goal, Strategy};

    fn double(name: &str, min: f64, max: f64, scale: Scale) -> ParameterSpec {
        ParameterSpec {
            name: name.into(),
            kind: Some(parameter_spec::Kind::Double(DoubleRange { min, max, scale: scale as i32 })),
        }
    }

    fn integer(name: &str, min: f64, max: f64) -> ParameterSpec {
        ParameterSpec {
            name: name.into(),
            kind: Some(parameter_spec::Kind::Integer(IntegerRange { min, max })),
        }
    }

    fn reason_of(input: &str) -> String {
        match parse_parameter(input) {
            Err(SpecError::Parameter { reason, .. }) => reason,
            other => panic!("{input:?} should be rejected, got {other:?}"),
        }
    }

    #[test]
    fn double_parameters_parse_with_linear_scale_by_default() {
        assert_eq!(parse_parameter("x=double:-1:2.5").unwrap(), double("x", -1.0, 2.5, Scale::Linear));
        assert_eq!(
            parse_parameter(" x = double : 0 : 1 : linear").unwrap(),
            double("x", 0.0, 1.0, Scale::Linear)
        );
        assert_eq!(parse_parameter("lr=double:1e-5:1e-1:log").unwrap(), double("lr", 1e-5, 0.1, Scale::Log));
        assert!(parse_parameter("kp=FLOAT:0:10:LOG").unwrap_err().to_string().contains("LOG scale"));
        assert_eq!(parse_parameter("kp=FLOAT:0.5:10:LOG").unwrap(), double("kp", 0.5, 10.0, Scale::Log));
    }

    #[test]
    fn categorical_parameters_parse_their_values() {
        let parameter = parse_parameter("color=cat: red, green ,blue").unwrap();
        let Some(parameter_spec::Kind::Categorical(spec)) = parameter.kind else { panic!("{parameter:?}") };
        assert_eq!(spec.values, ["red", "green", "blue"]);
        assert!(parse_parameter("gait=categorical:walk").is_ok());
        assert!(reason_of("c=cat:a,a").contains("listed twice"));
        assert!(reason_of("c=cat:a,,b").contains("1 to 128 bytes"));
    }

    #[test]
    fn integer_parameters_parse_and_accept_equal_bounds() {
        assert_eq!(parse_parameter("steps=int:1:10").unwrap(), integer("steps", 1.0, 10.0));
        assert_eq!(parse_parameter("k=integer:-3:-3").unwrap(), integer("k", -3.0, -3.0));
    }

    #[test]
    fn malformed_parameters_say_what_to_fix() {
        assert!(reason_of("x").contains(PARAMETER_SYNTAX));
        assert!(reason_of("x=double:0").contains(PARAMETER_SYNTAX));
        assert!(reason_of("x=double:0:1:log:extra").contains("too many"));
        assert!(reason_of("x=double:0:1:lg").contains("unknown scale \"lg\""));
        assert!(reason_of("x=float32:0:1").contains("unknown kind \"float32\""));
        assert!(reason_of("x=int:0:5:log").contains("int parameters take no scale"));
        assert!(reason_of("x=double:a:1").contains("min \"a\" is not a number"));
        assert!(reason_of("x=double:0:inf").contains("finite"));
        assert!(reason_of("x=double:NaN:1").contains("finite"));
    }

    #[test]
    fn impossible_ranges_are_rejected() {
        assert!(reason_of("x=double:1:0").contains("min must be less than max, got [1, 0]"));
        assert!(reason_of("x=double:1:1").contains("less than"));
        assert!(reason_of("x=double:0:1:log").contains("LOG scale needs min > 0"));
        assert!(reason_of("n=int:5:4").contains("must not exceed"));
        assert!(reason_of("n=int:0.5:4").contains("whole numbers"));
        assert!(reason_of("n=int:0:1e300").contains("whole numbers"));
    }

    #[test]
    fn parameter_names_follow_the_proto_rule() {
        assert!(parse_parameter("_a.b-c9=double:0:1").is_ok());
        assert!(reason_of("9x=double:0:1").contains("a letter or '_'"));
        assert!(reason_of("=double:0:1").contains("a letter or '_'"));
        assert!(reason_of("a b=double:0:1").contains("a letter or '_'"));
        let long = format!("{}=double:0:1", "a".repeat(65));
        assert!(reason_of(&long).contains("at most 64"));
        assert!(parse_parameter(&format!("{}=double:0:1", "a".repeat(64))).is_ok());
    }

    #[test]
    fn the_error_message_quotes_the_input() {
        let message = parse_parameter("x=double:1:0").unwrap_err().to_string();
        assert_eq!(message, "parameter \"x=double:1:0\": min must be less than max, got [1, 0]");
    }

    fn valid_spec() -> StudySpec {
        StudySpec {
            name: "arm-gains".into(),
            parameters: vec![double("kp", 0.1, 10.0, Scale::Log), integer("steps", 1.0, 5.0)],
            goal: Goal::Minimize as i32,
            algorithm: Some(AlgorithmConfig { input_noise: vec![0.02, 0.01], ..Default::default() }),
            lease_seconds: None,
        }
    }

    #[test]
    fn a_valid_spec_passes_validation() {
        validate(&valid_spec()).unwrap();
    }

    #[test]
    fn validation_lists_every_violation() {
        let mut spec = valid_spec();
        spec.name = "bad name".into();
        spec.parameters.push(double("kp", 1.0, 0.0, Scale::Linear));
        spec.algorithm = Some(AlgorithmConfig { input_noise: vec![0.1, 0.1], ..Default::default() });
        let Err(SpecError::Invalid(violations)) = validate(&spec) else { panic!("spec should be invalid") };
        let fields: Vec<&str> = violations.iter().map(|v| v.field.as_str()).collect();
        assert_eq!(fields, ["name", "parameters[2].name", "parameters[2].double", "algorithm.input_noise"]);
        assert!(violations[0].description.contains("study name \"bad name\""));
        assert!(violations[1].description.contains("\"kp\" is defined twice"));
        assert!(violations[2].description.contains("min must be less than max, got [1, 0]"));
        assert!(violations[3].description.contains("one per parameter (3), got 2"));
    }

    #[test]
    fn validation_requires_a_name_and_a_parameter_and_sane_noise() {
        let spec = StudySpec {
            algorithm: Some(AlgorithmConfig { input_noise: vec![-0.1], ..Default::default() }),
            ..Default::default()
        };
        let Err(SpecError::Invalid(violations)) = validate(&spec) else { panic!("spec should be invalid") };
        let fields: Vec<&str> = violations.iter().map(|v| v.field.as_str()).collect();
        assert_eq!(fields, ["name", "parameters", "algorithm.input_noise[0]"]);
        assert!(violations[0].description.contains("needs a name"));
        // The server's limit: noise is a fraction of the range, so at most 1.
        let too_noisy = StudySpec {
            algorithm: Some(AlgorithmConfig { input_noise: vec![1.5], ..Default::default() }),
            ..valid_spec()
        };
        assert!(validate(&too_noisy).unwrap_err().to_string().contains("must be in [0, 1]"));
        let no_kind = StudySpec {
            name: "s".into(),
            parameters: vec![ParameterSpec { name: "x".into(), kind: None }],
            ..Default::default()
        };
        assert!(validate(&no_kind).unwrap_err().to_string().contains("set its kind"));
    }

    const SPEC_JSON: &str = r#"{
        "name": "arm-gains",
        "parameters": [
            {"name": "kp", "double": {"min": 0.1, "max": 10, "scale": "LOG"}},
            {"name": "steps", "integer": {"min": 1, "max": 5}}
        ],
        "goal": "MINIMIZE",
        "algorithm": {"inputNoise": [0.02, 0.01]}
    }"#;

    #[test]
    fn json_specs_parse_bare_or_wrapped_in_a_create_request() {
        assert_eq!(study_spec_from_json(SPEC_JSON).unwrap(), valid_spec());
        let wrapped = format!("{{\"spec\": {SPEC_JSON}}}");
        assert_eq!(study_spec_from_json(&wrapped).unwrap(), valid_spec());
    }

    #[test]
    fn json_spec_with_strategy_and_optional_fields() {
        let spec = study_spec_from_json(
            r#"{"name": "s", "parameters": [{"name": "x", "double": {"min": 0, "max": 1}}],
                "algorithm": {"strategy": "SOBOL", "initialTrials": 0, "seed": 9}, "leaseSeconds": 120}"#,
        )
        .unwrap();
        let algorithm = spec.algorithm.unwrap();
        assert_eq!(algorithm.strategy, Strategy::Sobol as i32);
        // proto3 `optional`: an explicit 0 is kept, distinct from "not set".
        assert_eq!(algorithm.initial_trials, Some(0));
        assert_eq!(algorithm.seed, Some(9));
        assert_eq!(spec.lease_seconds, Some(120));
    }

    #[test]
    fn bad_json_specs_point_at_the_problem() {
        let syntax = study_spec_from_json("{\"name\": \"s\",\n \"parameters\": [}").unwrap_err();
        let detail = std::error::Error::source(&syntax).unwrap().to_string();
        assert!(detail.contains("line 2 column 17"), "{detail}");
        let typo = study_spec_from_json(r#"{"name": "s", "paramters": []}"#).unwrap_err();
        assert!(std::error::Error::source(&typo).unwrap().to_string().contains("paramters"));
        let wrong_type =
            study_spec_from_json(r#"{"name": "s", "parameters": [{"name": "x", "double": {"min": "low"}}]}"#);
        assert!(wrong_type.is_err());
        assert!(study_spec_from_json("[1, 2]").is_err());
    }

    #[test]
    fn assignments_parse_into_a_map() {
        let values = parse_assignments("x=0.5, y = -2e-3,").unwrap();
        assert_eq!(values, HashMap::from([("x".to_string(), 0.5), ("y".to_string(), -0.002)]));
        assert!(parse_assignments("").unwrap().is_empty());
    }

    #[test]
    fn bad_assignments_say_what_to_fix() {
        let message = |input: &str| parse_assignments(input).unwrap_err().to_string();
        assert!(message("x").contains("\"x\" is not NAME=VALUE"));
        assert!(message("x=abc").contains("value \"abc\" of \"x\" is not a number"));
        assert!(message("x=1,x=2").contains("given twice"));
        assert!(message("x=NaN").contains("finite"));
        assert!(message("1x=3").contains("a letter or '_'"));
    }
}
