//! The [`Evaluator`] trait every objective implements (native benchmarks and the socket
//! client), with the types that describe its search space ([`Parameter`], [`Goal`]) and its one
//! error type ([`EvalError`]).
//!
//! An evaluator works in its *original units*: the bounds a user would type into a study spec
//! (e.g. push's `t_r ∈ [1, 30]` seconds), never the optimizer's unit cube. It returns the
//! original function's value with no hand scaling; the service standardizes outputs.

use std::fmt;

/// Whether lower or higher values of an objective are better, so a study created for an
/// evaluator gets the right goal (the engine minimizes internally either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Goal {
    /// Lower is better (costs, distances).
    Minimize,
    /// Higher is better (rewards, densities).
    Maximize,
}

impl Goal {
    /// The lowercase word used on the wire (`"minimize"`/`"maximize"`) and in listings.
    pub fn as_str(self) -> &'static str {
        match self {
            Goal::Minimize => "minimize",
            Goal::Maximize => "maximize",
        }
    }

    /// Parses `"minimize"`/`"maximize"` (any case; `min`/`max` accepted), as sent by a socket
    /// server's `describe` reply.
    pub fn parse(word: &str) -> Option<Goal> {
        match word.to_ascii_lowercase().as_str() {
            "minimize" | "min" | "minimise" => Some(Goal::Minimize),
            "maximize" | "max" | "maximise" => Some(Goal::Maximize),
            _ => None,
        }
    }
}

impl fmt::Display for Goal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One input of an evaluator: its name (valid as a robopt parameter name) and its bounds in
/// original units, so the worker can map trial parameters by name and scale input noise by the
/// range.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// Name as used in study specs, e.g. `t_r`.
    pub name: String,
    /// Lower bound, original units.
    pub lower: f64,
    /// Upper bound, original units, greater than `lower`.
    pub upper: f64,
}

impl Parameter {
    /// A parameter named `name` on `[lower, upper]`.
    pub fn new(name: impl Into<String>, lower: f64, upper: f64) -> Parameter {
        Parameter { name: name.into(), lower, upper }
    }

    /// `upper − lower`: one unit-cube unit in original units (input noise is given in
    /// unit-cube units).
    pub fn range(&self) -> f64 {
        self.upper - self.lower
    }
}

/// Why an evaluation produced no value. The worker reports it as the trial's
/// `Failure{reason}`, so every variant's message says what went wrong in words.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The point has the wrong number of coordinates for this evaluator.
    #[error("point has {got} coordinates; evaluator `{evaluator}` takes {expected}")]
    DimensionMismatch {
        /// Evaluator name.
        evaluator: String,
        /// Its dimension.
        expected: usize,
        /// Coordinates given.
        got: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("coordinate {index} is {value}, not a finite number")]
    NonFinite {
        /// Zero-based position of the bad coordinate.
        index: usize,
        /// The bad value.
        value: f64,
    },
    /// No evaluator of that name is registered.
    #[error("no evaluator named `{name}` (known: {known})")]
    UnknownEvaluator {
        /// The name asked for.
        name: String,
        /// Comma-separated registered names.
        known: String,
    },
    /// The objective itself could not produce a finite value at this point.
    #[error("evaluator `{evaluator}` produced no finite value: {reason}")]
    Undefined {
        /// Evaluator name.
        evaluator: String,
        /// What happened.
        reason: String,
    },
    /// The socket peer could not be reached or the connection broke.
    #[error("socket evaluator at {address}: {reason}")]
    Connection {
        /// Address of the peer.
        address: String,
        /// What went wrong.
        reason: String,
    },
    /// The socket peer did not answer in time.
    #[error("socket evaluator at {address}: no reply within {seconds:.1} s")]
    Timeout {
        /// Address of the peer.
        address: String,
        /// The timeout that expired.
        seconds: f64,
    },
    /// The socket peer answered with something that is not a valid reply.
    #[error("socket evaluator at {address}: malformed reply: {reason}")]
    Protocol {
        /// Address of the peer.
        address: String,
        /// What was wrong with the reply.
        reason: String,
    },
    /// The socket peer replied with an error for this point.
    #[error("socket evaluator at {address} reported an error: {message}")]
    Remote {
        /// Address of the peer.
        address: String,
        /// The peer's message.
        message: String,
    },
    /// The evaluator's configuration (e.g. a socket spec or `describe` reply) is unusable.
    #[error("invalid evaluator configuration: {0}")]
    Config(String),
}

/// A black-box objective in original units. Implementations are cheap to share (`Send +
/// Sync`) so K worker loops can call one instance from blocking threads.
///
/// `evaluate` is noise-free and deterministic. Objectives whose original code is stochastic
/// (push's commanded-velocity noise, the rover's parameter jitter) also offer
/// [`Evaluator::evaluate_noisy`], which draws that noise from the caller's RNG so a seeded run
/// is reproducible.
pub trait Evaluator: Send + Sync {
    /// Registry name, e.g. `rover4`.
    fn name(&self) -> &str;

    /// One line on what the value means: its definition's source, scale and goal.
    fn description(&self) -> &str;

    /// The inputs in order, with bounds in original units.
    fn parameters(&self) -> &[Parameter];

    /// Number of inputs.
    fn dimension(&self) -> usize {
        self.parameters().len()
    }

    /// Whether lower or higher values are better.
    fn goal(&self) -> Goal;

    /// The original function's noise-free value at `x` (original units). Wrong length or a
    /// non-finite coordinate is an error, never a panic; a returned `Ok` value is finite.
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError>;

    /// Whether the original objective is stochastic, i.e. [`Evaluator::evaluate_noisy`]
    /// differs from [`Evaluator::evaluate`].
    fn is_stochastic(&self) -> bool {
        false
    }

    /// The value with the original code's own randomness drawn from `rng` (for deterministic
    /// objectives, the same as [`Evaluator::evaluate`]).
    fn evaluate_noisy(&self, x: &[f64], rng: &mut dyn rand::RngCore) -> Result<f64, EvalError> {
        let _ = rng;
        self.evaluate(x)
    }

    /// Noise-free values at many points, one result per point in order. Remote evaluators
    /// override it to send one batched request; local ones just loop.
    fn evaluate_batch(&self, points: &[Vec<f64>]) -> Vec<Result<f64, EvalError>> {
        points.iter().map(|x| self.evaluate(x)).collect()
    }
}

/// Checks `x` against the evaluator's dimension and for non-finite coordinates: the one
/// validation every evaluator runs before it touches the numbers.
pub fn check_point(evaluator_name: &str, dimension: usize, x: &[f64]) -> Result<(), EvalError> {
    if x.len() != dimension {
        return Err(EvalError::DimensionMismatch {
            evaluator: evaluator_name.to_string(),
            expected: dimension,
            got: x.len(),
        });
    }
    match x.iter().position(|value| !value.is_finite()) {
        Some(index) => Err(EvalError::NonFinite { index, value: x[index] }),
        None => Ok(()),
    }
}

/// Turns a computed value into the evaluator's result: finite values pass, anything else is
/// [`EvalError::Undefined`] so no NaN ever leaves an evaluator.
pub fn finite_value(evaluator_name: &str, value: f64) -> Result<f64, EvalError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(EvalError::Undefined {
            evaluator: evaluator_name.to_string(),
            reason: format!("value is {value}"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_point_rejects_wrong_length_and_names_the_sizes() {
        let err = check_point("rkhs", 1, &[0.1, 0.2]).unwrap_err();
        assert_eq!(err, EvalError::DimensionMismatch { evaluator: "rkhs".into(), expected: 1, got: 2 });
        assert!(err.to_string().contains("takes 1"), "{err}");
    }

    #[test]
    fn check_point_rejects_nan_and_infinity_with_their_index() {
        assert!(matches!(check_point("gm", 2, &[0.1, f64::NAN]), Err(EvalError::NonFinite { index: 1, .. })));
        assert!(matches!(
            check_point("gm", 2, &[f64::NEG_INFINITY, 0.0]),
            Err(EvalError::NonFinite { index: 0, .. })
        ));
        assert_eq!(check_point("gm", 2, &[0.1, 0.2]), Ok(()));
    }

    #[test]
    fn goal_round_trips_through_its_wire_word() {
        for goal in [Goal::Minimize, Goal::Maximize] {
            assert_eq!(Goal::parse(goal.as_str()), Some(goal));
        }
        assert_eq!(Goal::parse("MAX"), Some(Goal::Maximize));
        assert_eq!(Goal::parse("sideways"), None);
    }
}
