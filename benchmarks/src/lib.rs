//! The paper's benchmark objectives as pure functions: what a robust optimizer is scored on,
//! usable without a server, a network or an async runtime (the worker runtime that connects
//! them to a study is `robopt-evaluators`).
//!
//! # Layout
//! - [`evaluator`]: the [`Evaluator`] trait (original units, noise-free `evaluate`, seeded
//!   `evaluate_noisy` where the original is stochastic), [`Parameter`], [`Goal`], [`EvalError`].
//! - [`registry()`] / [`get`]: the one list of native evaluators (`rkhs`, `gm`, `gm-a`,
//!   `michalewicz4`, `push3`, `push4`, `rover4`, `rover4default`, `rover60`).
//! - [`synthetic`], [`rover`], [`push`]: the native definitions (docs/design.md §5).
//! - [`integrated`]: the integrated outcome g(x) = E f(x + ε) the experiments score by.
//! - [`info`]: [`EvaluatorInfo`], the one description of an evaluator that `robopt evaluators`
//!   and `robopt-worker list` print (the socket protocol's `describe` shape).

pub mod evaluator;
pub mod info;
pub mod integrated;
pub mod push;
pub mod registry;
pub mod rover;
pub mod synthetic;

pub use evaluator::{EvalError, Evaluator, Goal, Parameter};
pub use info::EvaluatorInfo;
pub use registry::{get, registry};
