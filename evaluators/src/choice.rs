//! [`resolve`] turns what a command line names (a native evaluator of
//! `robopt_benchmarks::registry`, or `socket` with an address) into an evaluator, for every
//! binary the same way.

use crate::socket::{SocketEvaluator, SocketOptions, SocketSpace};
use robopt_benchmarks::{get, EvalError, Evaluator};
use std::sync::Arc;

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
}
