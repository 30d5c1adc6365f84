//! Benchmark evaluators.
