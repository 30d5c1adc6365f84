//! Integration tests of robopt-evaluators, compiled as one binary: the `robopt-worker`
//! command line (the native evaluators' reference tests are robopt-benchmarks').

mod cli;
