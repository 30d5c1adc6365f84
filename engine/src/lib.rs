//! The robopt optimizer, as pure math: no I/O, no clock, no global RNG, no async.
//!
//! # Layout
//! - [`space`]: the study's search space and the one mapping between user units and the
//!   unit cube ([`space::UnitPoint`] vs [`space::UserPoint`]).
//! - [`sobol`]: the unscrambled Sobol sequence (initial designs and the SOBOL strategy).
//! - [`config`]: the algorithm settings a study chooses, with the paper's defaults.
//! - [`strategy`]: the engine's API boundary. A [`strategy::Strategy`] is fitted to a
//!   [`strategy::Dataset`] once per new data, and the resulting [`strategy::FittedModel`]
//!   proposes any number of points and recommends an answer without changing state, so the
//!   server can share one fit between concurrent Suggests.
//! - [`gp`]: the GP surrogate: one factorized GP per hyperparameter sample, and the
//!   [`gp::GpEnsemble`] that fits them ([`gp::fit_ensemble`]) and implements
//!   [`posterior::Posterior`].
//! - [`hyper`]: the hyperparameter posterior (priors, log marginal likelihood, gradient)
//!   and its MAP estimate.
//! - [`kernel`]: Matérn-5/2 ARD and Spartan covariance functions, with the cached kernel
//!   matrix that makes one-coordinate hyperparameter changes cheap.
//! - [`mcmc`]: univariate slice sampling for the hyperparameters.
//! - [`rng`]: the named, portable RNG and the per-stage streams that make a study
//!   reproducible from its seed and history.
//! - [`acquisition`]: expected improvement (and its stable log), the scaled unscented
//!   transform, UEI and the unscented incumbent, all seen through a [`posterior::Posterior`].
//! - [`selection`]: greedy maximization and Boltzmann sampling of an acquisition on the cube.
//!
//! **Architecture invariant:** every random draw comes from an `&mut EngineRng` argument.

pub mod acquisition;
pub mod config;
pub mod error;
pub mod gp;
pub mod hyper;
pub mod kernel;
pub mod mcmc;
pub mod posterior;
pub mod rng;
pub mod selection;
pub mod sobol;
pub mod space;
pub mod strategy;

pub use error::EngineError;
