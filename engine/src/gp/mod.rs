//! The GP surrogate (docs/design.md §4.3).
//!
//! - [`Factorization`]: K = k(X, X) + σ_n² I, its Cholesky factor with the jitter fallback,
//!   the log marginal likelihood and α = K⁻¹(y − m). [`zeroed_matrix`] makes every matrix
//!   faer works on, with its alignment padding zeroed (uninitialized padding holding
//!   subnormal garbage made refits up to 5× slower).
//! - [`OutputTransform`]: standardized or raw outputs, and the map back to dataset units.
//! - [`FactorizedGp`]: one GP at one hyperparameter vector, ready to predict in batches:
//!   μ(x) = m + k*ᵀα and σ²(x) = σ_s²(k(x, x) − ‖L⁻¹k*‖²) (latent, no noise; σ_s² = 1 in
//!   model units).
//! - [`GpEnsemble`]: one factorized GP per hyperparameter sample (10 slice-sampled, or 1
//!   MAP), fitted by [`fit_ensemble`] under [`ModelSettings`]; it implements
//!   [`crate::posterior::Posterior`].
//! - [`QueryMoments`]: an ensemble's moments at fixed query points, carried forward in
//!   O(n·|Q|) per observation when the ensemble is conditioned on more data.

pub mod cholesky;
mod ensemble;
mod factor;
mod fitted;
mod moments;
mod scaling;

pub use ensemble::{fit_ensemble, warm_burn_in, GpEnsemble, ModelSettings};
pub use factor::{zeroed_matrix, Factorization, JITTER_LADDER};
pub use fitted::{FactorizedGp, LeaveOneOut, PredictWorkspace};
pub use moments::{MomentSet, QueryMoments};
pub use scaling::OutputTransform;
