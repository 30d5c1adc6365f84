//! robopt's evaluators: the paper's benchmark objectives, a client for objectives served over
//! a socket, and the worker pull loop that connects any of them to a robopt server.
//!
//! # Layout
//! - [`evaluator`]: the [`Evaluator`] trait (original units, noise-free `evaluate`, seeded
//!   `evaluate_noisy` where the original is stochastic), [`Parameter`], [`Goal`], [`EvalError`].
//! - [`registry()`] / [`get`]: the one list of native evaluators (`rkhs`, `gm`, `gm-a`,
//!   `michalewicz4`, `push3`, `push4`, `rover4`, `rover4default`, `rover60`).
//! - [`synthetic`], [`rover`], [`push`]: the native definitions (docs/design.md §5).
//! - [`socket`]: [`socket::SocketEvaluator`], newline-delimited JSON over TCP
//!   (docs/design.md §5.2).
//! - [`worker`]: the `robopt-worker run` loop (Suggest → evaluate → Report), with its input
//!   noise, backoff and heartbeat pieces; the binary only parses flags and draws progress.
//!
//! **Architecture invariant:** evaluators reach the server only through `robopt-client`.

pub mod evaluator;
pub mod info;
pub mod integrated;
pub mod push;
pub mod registry;
pub mod rover;
pub mod socket;
pub mod synthetic;
pub mod worker;

pub use evaluator::{EvalError, Evaluator, Goal, Parameter};
pub use info::EvaluatorInfo;
pub use registry::{get, registry, resolve, EvaluatorChoice};
