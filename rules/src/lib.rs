//! The rules a study spec follows, written once.
//!
//! The engine checks a search space when it builds one, the server checks every spec that
//! arrives, the client checks what people type before it connects, and the socket evaluator
//! checks the space a peer describes. All four call these functions, so they cannot drift
//! apart; every message says what would be accepted. The crate has no dependencies, so the
//! engine (pure math) and the thin client can both use it.
//!
//! Checks return [`FieldViolation`]s naming the offending field by its proto path
//! (`parameters[2].double.min`): the server sends them as `google.rpc.BadRequest` details,
//! so a client in any language can point at the field.

use std::collections::HashSet;
use std::fmt;

/// One field of a request that breaks a rule: the shape of `google.rpc.BadRequest`'s
/// `FieldViolation`, so the server can send it as is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldViolation {
    /// Path of the offending field in the request's proto message, e.g.
    /// `parameters[2].double.min` (relative to the `StudySpec`).
    pub field: String,
    /// What is wrong and what would be accepted.
    pub description: String,
}

impl FieldViolation {
    /// A violation of `field`, described by `description`.
    pub fn new(field: impl Into<String>, description: impl Into<String>) -> Self {
        Self { field: field.into(), description: description.into() }
    }
}

impl fmt::Display for FieldViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.field, self.description)
    }
}

/// Joins violations into one readable line, `field: what; field: what`.
pub fn describe(violations: &[FieldViolation]) -> String {
    violations.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
}

/// The parameter name rule, as quoted in messages and in `optimizer.proto`.
pub const PARAMETER_NAME_PATTERN: &str = "[A-Za-z_][A-Za-z0-9_.-]{0,63}";
/// The study name rule, as quoted in messages and in `optimizer.proto`.
pub const STUDY_NAME_PATTERN: &str = "[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}";
/// Most unit-cube axes a study may have — one per numeric parameter, one per value of a
/// categorical one: the Sobol design every strategy starts with is defined up to this
/// dimension (the engine asserts that its table covers it).
pub const MAX_PARAMETERS: usize = 1000;
/// Most values a categorical parameter may have (each is an axis of the model).
pub const MAX_CATEGORIES: usize = 64;
/// Longest categorical value, in bytes.
pub const MAX_CATEGORY_BYTES: usize = 128;
/// Largest magnitude an integer bound may have: beyond 2⁵³ not every integer is a double,
/// and trial parameters travel as doubles.
pub const MAX_EXACT_INTEGER: f64 = 9_007_199_254_740_992.0;
/// Most slice-sampling sweeps a warm-started refit may burn in (a sweep is a few
/// milliseconds at n = 100, d = 4; beyond this one refit would take minutes).
pub const MAX_WARM_BURN_IN_SWEEPS: u32 = 1_000;
/// Most slice-sampling sweeps per kept hyperparameter sample a spec may ask for.
pub const MAX_MCMC_THINNING: u32 = 100;

/// The widest slice bracket a study may ask for, in standard deviations of the previous
/// fit's samples (wider than 100 only costs evaluations; the fixed width caps it anyway).
pub const MAX_SLICE_WIDTH_SDS: f64 = 100.0;
/// Lease of a suggested trial when the spec gives none, in seconds (one hour).
pub const DEFAULT_LEASE_SECONDS: u32 = 3600;
/// Longest lease a study may ask for (30 days).
pub const MAX_LEASE_SECONDS: u32 = 30 * 24 * 3600;

/// Whether `name` is a valid parameter name ([`PARAMETER_NAME_PATTERN`]): a letter or `_`,
/// then letters, digits, `_`, `.` or `-`, at most 64 characters in all. Names travel as map
/// keys, CLI `k=v` pairs and CSV headers, so nothing that needs quoting.
pub fn parameter_name(name: &str) -> Result<(), String> {
    let mut chars = name.chars();
    let first_ok = chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_');
    let rest_ok = chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'));
    if first_ok && rest_ok && name.len() <= 64 {
        Ok(())
    } else {
        Err(format!(
            "parameter name {name:?} must match {PARAMETER_NAME_PATTERN}: a letter or '_', then letters, digits, \
             '_', '.' or '-', at most 64 characters"
        ))
    }
}

/// Whether `name` is a valid study name ([`STUDY_NAME_PATTERN`]): a letter, digit or `_`,
/// then letters, digits, `_`, `.` or `-`, at most 128 characters in all.
pub fn study_name(name: &str) -> Result<(), String> {
    let mut chars = name.chars();
    let first_ok = chars.next().is_some_and(|c| c.is_ascii_alphanumeric() || c == '_');
    let rest_ok = chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'));
    if name.is_empty() {
        Err(format!("a study needs a name matching {STUDY_NAME_PATTERN}"))
    } else if first_ok && rest_ok && name.len() <= 128 {
        Ok(())
    } else {
        Err(format!(
            "study name {name:?} must match {STUDY_NAME_PATTERN}: a letter, digit or '_', then letters, digits, \
             '_', '.' or '-', at most 128 characters"
        ))
    }
}

/// A parameter's kind and bounds as every layer sees them, borrowed from its own type
/// (the proto message, the engine's parameter, a socket peer's description).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KindView<'a> {
    /// A continuous parameter in `[min, max]`, mapped on a log scale when `log`.
    Double {
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
        /// Log scale (needs `min > 0`).
        log: bool,
    },
    /// An integer parameter in `[min, max]`, both included; bounds as doubles, the way they
    /// travel on the wire.
    Integer {
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// One of a few named values.
    Categorical {
        /// The values, in spec order.
        values: &'a [String],
    },
}

impl KindView<'_> {
    /// How many unit-cube axes the model gives this kind: one, or one per categorical value
    /// (one-hot).
    pub fn unit_axes(&self) -> usize {
        match self {
            KindView::Categorical { values } => values.len().max(1),
            _ => 1,
        }
    }
}

/// One parameter as the rules see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterView<'a> {
    /// The parameter's name.
    pub name: &'a str,
    /// Its kind and bounds; `None` when the request left the kind unset.
    pub kind: Option<KindView<'a>>,
}

/// Checks a kind's bounds: doubles finite with `min < max` and `min > 0` on a log scale;
/// integers whole numbers within ±2⁵³ with `min <= max`; categorical values 1 to
/// [`MAX_CATEGORIES`] distinct non-empty strings of at most [`MAX_CATEGORY_BYTES`]. On
/// failure, the field suffix (`.double`, `.double.min`, `.integer`, `.categorical.values`)
/// and what to fix.
pub fn bounds(kind: &KindView) -> Result<(), (&'static str, String)> {
    match *kind {
        KindView::Categorical { values } => {
            let field = ".categorical.values";
            if values.is_empty() || values.len() > MAX_CATEGORIES {
                return Err((field, format!("give 1 to {MAX_CATEGORIES} values, got {}", values.len())));
            }
            if let Some(bad) = values.iter().find(|v| v.is_empty() || v.len() > MAX_CATEGORY_BYTES) {
                return Err((field, format!("values must be 1 to {MAX_CATEGORY_BYTES} bytes, got {bad:?}")));
            }
            let mut seen = HashSet::new();
            if let Some(twice) = values.iter().find(|v| !seen.insert(v.as_str())) {
                return Err((field, format!("value {twice:?} is listed twice; values must be distinct")));
            }
            Ok(())
        }
        KindView::Double { min, max, log } => {
            if !min.is_finite() || !max.is_finite() {
                Err((".double", format!("bounds must be finite, got [{min}, {max}]")))
            } else if min >= max {
                Err((".double", format!("min must be less than max, got [{min}, {max}]")))
            } else if log && min <= 0.0 {
                Err((".double.min", format!("a LOG scale needs min > 0, got {min}")))
            } else {
                Ok(())
            }
        }
        KindView::Integer { min, max } => {
            let whole = |v: f64| v.is_finite() && v.fract() == 0.0 && v.abs() <= MAX_EXACT_INTEGER;
            if !whole(min) || !whole(max) {
                Err((".integer", format!("bounds must be whole numbers within ±2^53, got [{min}, {max}]")))
            } else if min > max {
                Err((".integer", format!("min must not exceed max, got [{min}, {max}]")))
            } else {
                Ok(())
            }
        }
    }
}

/// Every violation of a list of parameters: at least one and at most [`MAX_PARAMETERS`],
/// valid unique names, a kind for each, valid bounds. Fields are named
/// `parameters[i].name`, `parameters[i].double`, … in list order.
pub fn parameters<'a>(parameters: impl IntoIterator<Item = ParameterView<'a>>) -> Vec<FieldViolation> {
    let mut violations = Vec::new();
    let mut seen = HashSet::new();
    let (mut count, mut axes) = (0, 0);
    for (idx, parameter) in parameters.into_iter().enumerate() {
        count += 1;
        axes += parameter.kind.map_or(1, |kind| kind.unit_axes());
        let field = |suffix: &str| format!("parameters[{idx}]{suffix}");
        if let Err(reason) = parameter_name(parameter.name) {
            violations.push(FieldViolation::new(field(".name"), reason));
        } else if !seen.insert(parameter.name) {
            violations.push(FieldViolation::new(
                field(".name"),
                format!("parameter {:?} is defined twice; names must be unique", parameter.name),
            ));
        }
        match &parameter.kind {
            None => violations
                .push(FieldViolation::new(field(""), "set its kind: `double`, `integer` or `categorical`")),
            Some(kind) => {
                if let Err((suffix, reason)) = bounds(kind) {
                    violations.push(FieldViolation::new(field(suffix), reason));
                }
            }
        }
    }
    if count == 0 {
        violations.push(FieldViolation::new("parameters", "a study needs at least one parameter"));
    } else if axes > MAX_PARAMETERS {
        violations.push(FieldViolation::new(
            "parameters",
            format!(
                "a study has at most {MAX_PARAMETERS} parameters (each categorical value counts as one), got {axes}"
            ),
        ));
    }
    violations
}

/// Every violation of a study's input noise: one value for all parameters or one per
/// parameter (`categorical[i]` says whether parameter i is categorical), each in [0, 1]
/// (unit-cube units: a fraction of the parameter's range), and 0 for categorical ones, which
/// noise never moves (a single value applies to the numeric parameters only). An empty list
/// means no input noise.
pub fn input_noise(noise: &[f64], categorical: &[bool]) -> Vec<FieldViolation> {
    let dim = categorical.len();
    let mut violations = Vec::new();
    if noise.len() > 1 && noise.len() != dim {
        violations.push(FieldViolation::new(
            "algorithm.input_noise",
            format!("give one value for every parameter or one per parameter ({dim}), got {}", noise.len()),
        ));
    }
    for (idx, &sigma) in noise.iter().enumerate() {
        if !(sigma.is_finite() && (0.0..=1.0).contains(&sigma)) {
            violations.push(FieldViolation::new(
                format!("algorithm.input_noise[{idx}]"),
                format!("must be in [0, 1] (a fraction of the parameter's range), got {sigma}"),
            ));
        } else if noise.len() == dim && dim > 1 && categorical[idx] && sigma != 0.0 {
            violations.push(FieldViolation::new(
                format!("algorithm.input_noise[{idx}]"),
                format!("parameter {idx} is categorical, which input noise never moves: give 0, got {sigma}"),
            ));
        }
    }
    violations
}

/// Whether a lease length is allowed: 1 s to [`MAX_LEASE_SECONDS`].
pub fn lease_seconds(seconds: u32) -> Result<(), String> {
    if (1..=MAX_LEASE_SECONDS).contains(&seconds) {
        Ok(())
    } else {
        Err(format!("must be in [1, {MAX_LEASE_SECONDS}] seconds, got {seconds}"))
    }
}

/// Whether a warm-started refit's burn-in is allowed: 0 (continue the previous chain) to
/// [`MAX_WARM_BURN_IN_SWEEPS`].
pub fn warm_burn_in_sweeps(sweeps: u32) -> Result<(), String> {
    if sweeps <= MAX_WARM_BURN_IN_SWEEPS {
        Ok(())
    } else {
        Err(format!("must be at most {MAX_WARM_BURN_IN_SWEEPS} sweeps, got {sweeps}"))
    }
}

/// Whether a thinning of the hyperparameter chain is allowed: 1 (consecutive sweeps) to
/// [`MAX_MCMC_THINNING`].
pub fn mcmc_thinning(sweeps: u32) -> Result<(), String> {
    if (1..=MAX_MCMC_THINNING).contains(&sweeps) {
        Ok(())
    } else {
        Err(format!("must be in [1, {MAX_MCMC_THINNING}] sweeps per kept sample, got {sweeps}"))
    }
}

/// Whether a slice bracket in standard deviations of the previous fit's samples is allowed:
/// 0 (the authors' fixed width) to [`MAX_SLICE_WIDTH_SDS`].
pub fn slice_width_sds(sds: f64) -> Result<(), String> {
    if sds.is_finite() && (0.0..=MAX_SLICE_WIDTH_SDS).contains(&sds) {
        Ok(())
    } else {
        Err(format!(
            "must be in [0, {MAX_SLICE_WIDTH_SDS}] standard deviations (0: fixed width 6), got {sds}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn double(name: &str, min: f64, max: f64) -> ParameterView<'_> {
        ParameterView { name, kind: Some(KindView::Double { min, max, log: false }) }
    }

    fn fields(violations: &[FieldViolation]) -> Vec<&str> {
        violations.iter().map(|v| v.field.as_str()).collect()
    }

    #[test]
    fn parameter_names_follow_the_pattern() {
        for good in ["x", "_a.b-c9", &"a".repeat(64)] {
            assert!(parameter_name(good).is_ok(), "{good}");
        }
        for bad in ["", "9x", "a b", "é", &"a".repeat(65)] {
            let reason = parameter_name(bad).unwrap_err();
            assert!(reason.contains(PARAMETER_NAME_PATTERN), "{reason}");
        }
    }

    #[test]
    fn study_names_may_start_with_a_digit_but_not_be_empty() {
        assert!(study_name("9lives").is_ok());
        assert!(study_name(&"s".repeat(128)).is_ok());
        assert!(study_name("").unwrap_err().contains("needs a name"));
        assert!(study_name("a/b").unwrap_err().contains(STUDY_NAME_PATTERN));
        assert!(study_name(&"s".repeat(129)).is_err());
    }

    #[test]
    fn bounds_name_the_subfield_to_fix() {
        let check = |kind| bounds(&kind).unwrap_err();
        assert_eq!(check(KindView::Double { min: 1.0, max: 0.0, log: false }).0, ".double");
        assert_eq!(check(KindView::Double { min: 0.0, max: f64::INFINITY, log: false }).0, ".double");
        assert_eq!(check(KindView::Double { min: 0.0, max: 1.0, log: true }).0, ".double.min");
        assert!(bounds(&KindView::Double { min: 1e-5, max: 1.0, log: true }).is_ok());
        assert!(check(KindView::Integer { min: 0.5, max: 3.0 }).1.contains("whole numbers"));
        assert!(check(KindView::Integer { min: 0.0, max: 1e300 }).1.contains("whole numbers"));
        assert!(check(KindView::Integer { min: 5.0, max: 4.0 }).1.contains("must not exceed"));
        assert!(bounds(&KindView::Integer { min: -3.0, max: -3.0 }).is_ok());
    }

    #[test]
    fn categorical_values_are_few_distinct_and_short() {
        let strings = |values: &[&str]| values.iter().map(|v| v.to_string()).collect::<Vec<_>>();
        let check = |values: &[String]| bounds(&KindView::Categorical { values });
        assert!(check(&strings(&["red", "green"])).is_ok());
        assert!(check(&strings(&["only"])).is_ok());
        for bad in [strings(&[]), strings(&["a", "a"]), strings(&["a", ""]), vec!["x".repeat(129)]] {
            let (field, reason) = check(&bad).unwrap_err();
            assert_eq!(field, ".categorical.values", "{reason}");
        }
        let many: Vec<String> = (0..=MAX_CATEGORIES).map(|i| i.to_string()).collect();
        assert!(check(&many).unwrap_err().1.contains("1 to 64"));
        // Each value is an axis of the model, and axes are what the limit counts.
        let wide: Vec<String> = (0..60).map(|i| i.to_string()).collect();
        let names: Vec<String> = (0..17).map(|i| format!("c{i}")).collect();
        let views = names
            .iter()
            .map(|name| ParameterView { name, kind: Some(KindView::Categorical { values: &wide }) });
        assert!(parameters(views)[0].description.contains("got 1020"));
    }

    #[test]
    fn every_parameter_violation_is_listed_with_its_path() {
        let list = [
            double("a", 0.0, 1.0),
            double("a", 0.0, 1.0),
            double("9", 2.0, 1.0),
            ParameterView { name: "k", kind: None },
        ];
        let violations = parameters(list);
        assert_eq!(
            fields(&violations),
            ["parameters[1].name", "parameters[2].name", "parameters[2].double", "parameters[3]"]
        );
        assert!(violations[0].description.contains("defined twice"));
        assert_eq!(fields(&parameters([])), ["parameters"]);
        let many: Vec<String> = (0..=MAX_PARAMETERS).map(|i| format!("x{i}")).collect();
        let too_many = parameters(many.iter().map(|name| double(name, 0.0, 1.0)));
        assert_eq!(fields(&too_many), ["parameters"]);
        assert!(too_many[0].description.contains("at most 1000"));
    }

    #[test]
    fn input_noise_is_one_value_or_one_per_parameter_in_the_unit_range() {
        let numeric = [false; 3];
        assert!(input_noise(&[], &numeric).is_empty());
        assert!(input_noise(&[0.02], &numeric).is_empty());
        assert!(input_noise(&[0.0, 0.5, 1.0], &numeric).is_empty());
        assert_eq!(fields(&input_noise(&[0.1, 0.1], &numeric)), ["algorithm.input_noise"]);
        assert_eq!(
            fields(&input_noise(&[-0.1, 1.5, f64::NAN], &numeric)),
            ["algorithm.input_noise[0]", "algorithm.input_noise[1]", "algorithm.input_noise[2]"]
        );
        // A categorical parameter takes no noise: a single value skips it, a list must say 0.
        let mixed = [false, true];
        assert!(input_noise(&[0.02], &mixed).is_empty());
        assert!(input_noise(&[0.02, 0.0], &mixed).is_empty());
        let violations = input_noise(&[0.02, 0.1], &mixed);
        assert_eq!(fields(&violations), ["algorithm.input_noise[1]"]);
        assert!(violations[0].description.contains("categorical"));
    }

    #[test]
    fn leases_run_from_a_second_to_thirty_days_and_burn_ins_to_a_thousand_sweeps() {
        assert!(lease_seconds(1).is_ok());
        assert!(lease_seconds(MAX_LEASE_SECONDS).is_ok());
        assert!(lease_seconds(0).is_err());
        assert!(lease_seconds(MAX_LEASE_SECONDS + 1).is_err());
        assert!(warm_burn_in_sweeps(0).is_ok() && warm_burn_in_sweeps(MAX_WARM_BURN_IN_SWEEPS).is_ok());
        assert!(warm_burn_in_sweeps(MAX_WARM_BURN_IN_SWEEPS + 1).unwrap_err().contains("at most 1000"));
        assert!(mcmc_thinning(1).is_ok() && mcmc_thinning(MAX_MCMC_THINNING).is_ok());
        assert!(mcmc_thinning(0).is_err() && mcmc_thinning(MAX_MCMC_THINNING + 1).is_err());
        assert!(slice_width_sds(0.0).is_ok() && slice_width_sds(MAX_SLICE_WIDTH_SDS).is_ok());
        for bad in [-0.5, MAX_SLICE_WIDTH_SDS + 1.0, f64::NAN, f64::INFINITY] {
            assert!(slice_width_sds(bad).unwrap_err().contains("standard deviations"), "{bad}");
        }
    }

    #[test]
    fn violations_read_as_one_line() {
        let line = describe(&[FieldViolation::new("a", "x"), FieldViolation::new("b", "y")]);
        assert_eq!(line, "a: x; b: y");
    }
}
