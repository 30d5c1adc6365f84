//! Integration tests of robopt-evaluators, compiled as one binary (STYLE §1.4): every native
//! evaluator against the reference values of its original code, and the `robopt-worker`
//! command line.

mod cli;
mod reference;
