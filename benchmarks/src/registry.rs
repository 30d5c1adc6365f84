//! The one list of native evaluators that the worker, the CLI and the experiment runner all
//! use, so a name means the same objective everywhere. (The socket evaluator is not listed: it
//! needs an address; `robopt-evaluators` resolves a command line's choice of either.)

use crate::evaluator::{EvalError, Evaluator};
use crate::push::Push;
use crate::rover::Rover;
use crate::synthetic::{GaussianMixture, Michalewicz4, Rkhs};
use std::sync::{Arc, LazyLock};

/// Every native evaluator, built once (the rover maps are parsed on first use).
static REGISTRY: LazyLock<Vec<Arc<dyn Evaluator>>> = LazyLock::new(build_registry);

/// Builds the list. The rover constructors only fail on a broken embedded data file, which
/// the registry tests catch; such an evaluator would be left out rather than panic.
fn build_registry() -> Vec<Arc<dyn Evaluator>> {
    let mut evaluators: Vec<Arc<dyn Evaluator>> = vec![
        Arc::new(Rkhs::new()),
        Arc::new(GaussianMixture::variant_b()),
        Arc::new(GaussianMixture::variant_a()),
        Arc::new(Michalewicz4::new()),
        Arc::new(Push::push3()),
        Arc::new(Push::push4()),
    ];
    for rover in [Rover::rover4(), Rover::rover4default(), Rover::rover60()] {
        match rover {
            Ok(rover) => evaluators.push(Arc::new(rover)),
            Err(err) => tracing::error!(error = %err, "rover evaluator left out of the registry"),
        }
    }
    evaluators
}

/// All native evaluators, in a fixed order (synthetic, push, rover).
pub fn registry() -> &'static [Arc<dyn Evaluator>] {
    &REGISTRY
}

/// The native evaluator called `name`, or [`EvalError::UnknownEvaluator`] listing the known
/// names (so a typo on the command line gets a useful message).
pub fn get(name: &str) -> Result<Arc<dyn Evaluator>, EvalError> {
    registry().iter().find(|evaluator| evaluator.name() == name).cloned().ok_or_else(|| {
        let known: Vec<&str> = registry().iter().map(|evaluator| evaluator.name()).collect();
        let hint =
            if name == "socket" { " (the socket evaluator needs an address: --socket ADDR)" } else { "" };
        EvalError::UnknownEvaluator { name: format!("{name}{hint}"), known: known.join(", ") }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn registry_holds_every_benchmark_of_the_design_once() {
        let names: Vec<&str> = registry().iter().map(|e| e.name()).collect();
        let expected =
            ["rkhs", "gm", "gm-a", "michalewicz4", "push3", "push4", "rover4", "rover4default", "rover60"];
        assert_eq!(names, expected);
        assert_eq!(names.iter().collect::<HashSet<_>>().len(), names.len());
    }

    #[test]
    fn every_evaluator_has_valid_names_bounds_and_dimension() {
        let name_ok = |name: &str| {
            let mut chars = name.chars();
            chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && chars.all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c))
                && name.len() <= 64
        };
        for evaluator in registry() {
            let parameters = evaluator.parameters();
            assert_eq!(parameters.len(), evaluator.dimension(), "{}", evaluator.name());
            assert!(!evaluator.description().is_empty());
            let unique: HashSet<&str> = parameters.iter().map(|p| p.name.as_str()).collect();
            assert_eq!(unique.len(), parameters.len(), "{} has duplicate names", evaluator.name());
            for parameter in parameters {
                assert!(name_ok(&parameter.name), "{}: bad name {}", evaluator.name(), parameter.name);
                assert!(parameter.lower.is_finite() && parameter.upper.is_finite());
                assert!(parameter.lower < parameter.upper, "{}: {parameter:?}", evaluator.name());
            }
        }
    }

    #[test]
    fn every_evaluator_is_finite_at_the_centre_and_corners_and_rejects_bad_points() {
        for evaluator in registry() {
            let parameters = evaluator.parameters();
            let centre: Vec<f64> = parameters.iter().map(|p| 0.5 * (p.lower + p.upper)).collect();
            let lower: Vec<f64> = parameters.iter().map(|p| p.lower).collect();
            let upper: Vec<f64> = parameters.iter().map(|p| p.upper).collect();
            for x in [&centre, &lower, &upper] {
                let value = evaluator.evaluate(x);
                assert!(
                    value.as_ref().is_ok_and(|v| v.is_finite()),
                    "{} at {x:?}: {value:?}",
                    evaluator.name()
                );
            }
            let mut too_long = centre.clone();
            too_long.push(0.0);
            assert!(matches!(evaluator.evaluate(&too_long), Err(EvalError::DimensionMismatch { .. })));
            let mut nan = centre.clone();
            nan[0] = f64::NAN;
            assert!(matches!(evaluator.evaluate(&nan), Err(EvalError::NonFinite { index: 0, .. })));
            assert!(evaluator.evaluate(&[]).is_err());
        }
    }

    #[test]
    fn get_finds_registered_names_and_explains_unknown_ones() {
        assert_eq!(get("rover60").unwrap().dimension(), 60);
        let err = get("rover5").err().unwrap();
        assert!(err.to_string().contains("rover4default"), "{err}");
        assert!(get("socket").err().unwrap().to_string().contains("--socket"));
    }
}
