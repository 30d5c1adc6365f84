//! The one list of native evaluators that the worker, the CLI and the experiment runner all
//! use, so a name means the same objective everywhere.
//!
//! The socket evaluator is not listed: it needs an address. [`resolve`] turns what a command
//! line names (a native evaluator, or `socket` with an address) into an evaluator, for every
//! binary the same way.

use crate::evaluator::{EvalError, Evaluator};
use crate::push::Push;
use crate::rover::Rover;
use crate::socket::{SocketEvaluator, SocketOptions, SocketSpace};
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

/// The objective a command line names: `name` is a native evaluator, or `socket` together
/// with `socket` (its address). `flag` is the option that carries the name (`--problem`,
/// `--evaluator`), so the messages say which flag to fix.
#[derive(Debug, Clone)]
pub struct EvaluatorChoice<'a> {
    /// The option carrying `name`, for messages.
    pub flag: &'a str,
    /// The evaluator's name, or `socket`.
    pub name: &'a str,
    /// `host:port` of a socket evaluator.
    pub socket: Option<&'a str>,
    /// Seconds to wait for a socket evaluator's reply.
    pub socket_timeout: f64,
    /// The socket evaluator's space, if the caller has it (otherwise it is asked).
    pub socket_space: Option<SocketSpace>,
}

/// The evaluator `choice` names. A wrong combination of flags is [`EvalError::Config`]
/// naming the flag; an unknown name is [`EvalError::UnknownEvaluator`]; a socket evaluator
/// that does not answer fails as [`SocketEvaluator::connect`] does.
pub fn resolve(choice: EvaluatorChoice<'_>) -> Result<Arc<dyn Evaluator>, EvalError> {
    let EvaluatorChoice { flag, name, socket, socket_timeout, socket_space } = choice;
    let address = match (name, socket) {
        ("socket", Some(address)) => address,
        ("socket", None) => return Err(EvalError::Config(format!("{flag} socket needs --socket HOST:PORT"))),
        (name, Some(_)) => {
            return Err(EvalError::Config(format!("--socket is only for {flag} socket (got {flag} {name})")))
        }
        (name, None) => return get(name),
    };
    if !(socket_timeout.is_finite() && socket_timeout > 0.0) {
        return Err(EvalError::Config("--socket-timeout must be a positive number of seconds".to_string()));
    }
    let options = SocketOptions {
        timeout: std::time::Duration::from_secs_f64(socket_timeout),
        ..SocketOptions::default()
    };
    let evaluator = match socket_space {
        Some(space) => SocketEvaluator::with_space(address, space, options),
        None => SocketEvaluator::connect(address, options)?,
    };
    tracing::info!(address, objective = evaluator.remote_name(), dim = evaluator.dimension(), goal = %evaluator.goal(), "socket evaluator ready");
    Ok(Arc::new(evaluator))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolve_names_the_flag_to_fix_and_finds_native_evaluators() {
        let choice = |name, socket, socket_timeout| EvaluatorChoice {
            flag: "--problem",
            name,
            socket,
            socket_timeout,
            socket_space: None,
        };
        assert_eq!(resolve(choice("rkhs", None, 60.0)).unwrap().name(), "rkhs");
        let message = |result: Result<Arc<dyn Evaluator>, EvalError>| match result {
            Err(EvalError::Config(message)) => message,
            Err(other) => panic!("not a flag error: {other}"),
            Ok(evaluator) => panic!("resolved {}", evaluator.name()),
        };
        assert_eq!(
            message(resolve(choice("socket", None, 60.0))),
            "--problem socket needs --socket HOST:PORT"
        );
        assert_eq!(
            message(resolve(choice("rkhs", Some("127.0.0.1:1"), 60.0))),
            "--socket is only for --problem socket (got --problem rkhs)"
        );
        assert!(message(resolve(choice("socket", Some("127.0.0.1:1"), 0.0))).contains("--socket-timeout"));
        assert!(matches!(resolve(choice("nope", None, 60.0)), Err(EvalError::UnknownEvaluator { .. })));
    }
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
