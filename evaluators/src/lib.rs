//! The worker side of robopt: a client for objectives served over a socket, and the worker
//! pull loop that connects any evaluator to a robopt server. The native benchmark objectives
//! live in `robopt-benchmarks` (pure functions) and are re-exported here, so a worker names
//! them by the same paths.
//!
//! # Layout
//! - [`socket`]: [`socket::SocketEvaluator`], newline-delimited JSON over TCP
//!   (docs/design.md §5.2).
//! - [`resolve`] / [`EvaluatorChoice`]: what a command line names (a native evaluator, or
//!   `socket` with an address) as an evaluator, for every binary the same way.
//! - [`worker`]: the `robopt-worker run` loop (Suggest → evaluate → Report), with its input
//!   noise, backoff and heartbeat pieces; the binary only parses flags and draws progress.
//!
//! **Architecture invariant:** evaluators reach the server only through `robopt-client`.

pub mod choice;
pub mod socket;
pub mod worker;

pub use choice::{resolve, EvaluatorChoice};
pub use robopt_benchmarks::{
    evaluator, get, info, integrated, push, registry, rover, synthetic, EvalError, Evaluator, EvaluatorInfo,
    Goal, Parameter,
};
