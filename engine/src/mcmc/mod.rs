//! Markov chain Monte Carlo for the GP hyperparameters: univariate slice sampling with
//! step-out (Neal 2003), as the authors' code runs it (docs/design.md §4.4).
//!
//! The sampler sees its target through [`CoordinateTarget`]: it only ever changes one
//! coordinate at a time, and the accepted point of each coordinate update is the last point
//! it evaluated, so a target may cache everything about its committed state and keep only
//! one staged candidate (the GP target recomputes one base kernel per evaluation instead of
//! the whole kernel matrix).

mod slice;

pub use slice::{
    run_chain, run_chain_within, sweep, Brackets, CoordinateTarget, FnTarget, SliceSettings,
    MIN_ADAPTIVE_WIDTH,
};
