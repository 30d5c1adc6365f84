//! The service's one error type, mapped to `tonic::Status` in one place so that handlers
//! use `?` and never build a status by hand.

use crate::store::StoreError;
use robopt_engine::EngineError;
use tonic::Status;

/// Everything a handler can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed; the message says what to fix.
    #[error("{0}")]
    InvalidArgument(String),
    /// A study spec breaks the rules; every violation is named, and travels to the client
    /// as `google.rpc.BadRequest` details too.
    #[error("invalid study spec: {}", robopt_rules::describe(.0))]
    InvalidSpec(Vec<robopt_proto::validate::FieldViolation>),
    /// No study of that name.
    #[error("no study named {0:?} (list studies with `robopt study list`)")]
    StudyNotFound(String),
    /// No trial of that id in the study.
    #[error("study {study:?} has no trial {trial_id}")]
    TrialNotFound {
        /// Study name.
        study: String,
        /// Requested trial id.
        trial_id: u64,
    },
    /// A study of that name exists with a different spec.
    #[error("study {0:?} already exists with a different spec; choose another name or delete it first")]
    StudyConflict(String),
    /// The trial already has a different outcome.
    #[error("trial {trial_id} of study {study:?} was already reported as {stored}; a report is final")]
    ConflictingReport {
        /// Study name.
        study: String,
        /// Trial id.
        trial_id: u64,
        /// The stored outcome, e.g. `value 1.5` or `failure "timeout"`.
        stored: String,
    },
    /// The operation is not valid in the trial's or study's current state.
    #[error("{0}")]
    FailedPrecondition(String),
    /// A server limit was hit.
    #[error("{0}")]
    ResourceExhausted(String),
    /// The server is shutting down.
    #[error("server is shutting down; retry against another server or later")]
    ShuttingDown,
    /// Storage failed.
    #[error(transparent)]
    Storage(#[from] StoreError),
    /// An invariant of the stored data is broken (a bug or a corrupted store).
    #[error("internal error: {0}")]
    Internal(String),
    /// The engine failed on valid input (a bug or a numerical breakdown).
    #[error("optimizer error: {0}")]
    Engine(EngineError),
}

impl From<EngineError> for ServiceError {
    fn from(err: EngineError) -> Self {
        ServiceError::Engine(err)
    }
}

impl From<ServiceError> for Status {
    fn from(err: ServiceError) -> Self {
        let message = err.to_string();
        match err {
            ServiceError::InvalidArgument(_) => Status::invalid_argument(message),
            ServiceError::InvalidSpec(violations) => {
                robopt_proto::validate::invalid_argument("invalid study spec", "spec", &violations)
            }
            ServiceError::StudyNotFound(_) | ServiceError::TrialNotFound { .. } => Status::not_found(message),
            ServiceError::StudyConflict(_) | ServiceError::ConflictingReport { .. } => {
                Status::already_exists(message)
            }
            ServiceError::FailedPrecondition(_) => Status::failed_precondition(message),
            ServiceError::ResourceExhausted(_) => Status::resource_exhausted(message),
            ServiceError::ShuttingDown => Status::unavailable(message),
            // A lost compare-and-set: nothing was written, and the same call again reads the
            // new state (ABORTED is gRPC's code for a concurrency conflict to retry).
            ServiceError::Storage(StoreError::Conflict { .. }) => Status::aborted(message),
            // The database is down or out of connections: nothing was acknowledged, and the
            // same call succeeds once it is back (UNAVAILABLE is what clients retry).
            ServiceError::Storage(StoreError::Database(detail)) => {
                tracing::warn!(%detail, "database unavailable");
                Status::unavailable(format!("database unavailable, retry: {detail}"))
            }
            ServiceError::Storage(err) => {
                tracing::error!(error = %err, "storage failure");
                Status::internal("storage error; see the server log")
            }
            ServiceError::Internal(detail) => {
                tracing::error!(%detail, "internal error");
                Status::internal(message)
            }
            ServiceError::Engine(err) => {
                tracing::error!(error = %err, "engine failure");
                Status::internal(format!("optimizer error: {err}"))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_error_maps_to_its_status_code() {
        let cases = [
            (ServiceError::InvalidArgument("count".into()), tonic::Code::InvalidArgument),
            (ServiceError::StudyNotFound("s".into()), tonic::Code::NotFound),
            (ServiceError::TrialNotFound { study: "s".into(), trial_id: 3 }, tonic::Code::NotFound),
            (ServiceError::StudyConflict("s".into()), tonic::Code::AlreadyExists),
            (
                ServiceError::ConflictingReport { study: "s".into(), trial_id: 1, stored: "value 1".into() },
                tonic::Code::AlreadyExists,
            ),
            (ServiceError::FailedPrecondition("stale".into()), tonic::Code::FailedPrecondition),
            (ServiceError::ResourceExhausted("limit".into()), tonic::Code::ResourceExhausted),
            (ServiceError::ShuttingDown, tonic::Code::Unavailable),
            (ServiceError::from(StoreError::Conflict { study: "s".into() }), tonic::Code::Aborted),
            (ServiceError::from(StoreError::Database("connection refused".into())), tonic::Code::Unavailable),
            (ServiceError::from(StoreError::Flush("disk full".into())), tonic::Code::Internal),
            (ServiceError::Internal("bug".into()), tonic::Code::Internal),
            (ServiceError::from(EngineError::Numerical("nan".into())), tonic::Code::Internal),
        ];
        for (err, code) in cases {
            let text = err.to_string();
            let status = Status::from(err);
            assert_eq!(status.code(), code, "{text}");
            assert!(!status.message().is_empty());
        }
    }
}
