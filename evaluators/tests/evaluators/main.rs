//! Integration tests of robopt-evaluators, compiled as one binary: every native
//! evaluator against the reference values of its original code, and the `robopt-worker`
//! command line.

mod cli;
mod reference;
