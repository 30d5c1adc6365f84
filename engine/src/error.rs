//! The engine's one error type; the server maps each variant to a gRPC status.

/// Everything that can go wrong inside the engine.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    /// A point with the wrong number of coordinates reached the engine.
    #[error("point has {got} coordinates; the study has {expected}")]
    DimensionMismatch {
        /// The study's dimension.
        expected: usize,
        /// The point's length.
        got: usize,
    },
    /// A setting is outside the range the algorithm accepts.
    #[error("invalid algorithm setting: {0}")]
    InvalidSetting(String),
    /// The kernel matrix stayed indefinite even with the largest jitter.
    #[error("kernel matrix is not positive definite even with jitter {jitter:e}")]
    NotPositiveDefinite {
        /// The largest jitter tried.
        jitter: f64,
    },
    /// A numerical routine produced a non-finite value it could not recover from.
    #[error("numerical failure: {0}")]
    Numerical(String),
}
