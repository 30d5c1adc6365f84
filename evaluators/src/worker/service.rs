//! [`TrialService`]: the four RPCs a pull loop makes, as a trait so the loop runs against
//! [`robopt_client::Client`] in production and an in-memory fake in tests.

use robopt_client::pb::{ReportRequest, Study, Trial};
use std::future::Future;
use tonic::Status;

/// What a worker needs from the robopt server. Implemented for [`robopt_client::Client`];
/// errors are the server's status, unchanged.
pub trait TrialService: Clone + Send + Sync + 'static {
    /// The study, for its parameter names and `completed_count`.
    fn get_study(&self, name: &str) -> impl Future<Output = Result<Study, Status>> + Send;
    /// Leases up to `count` trials to `worker_id`.
    fn suggest(
        &self,
        study: &str,
        worker_id: &str,
        count: u32,
    ) -> impl Future<Output = Result<Vec<Trial>, Status>> + Send;
    /// Extends the lease of a trial held by `worker_id`.
    fn heartbeat(
        &self,
        study: &str,
        trial_id: u64,
        worker_id: &str,
    ) -> impl Future<Output = Result<Trial, Status>> + Send;
    /// Completes a trial.
    fn report(&self, request: ReportRequest) -> impl Future<Output = Result<Trial, Status>> + Send;
}

impl TrialService for robopt_client::Client {
    fn get_study(&self, name: &str) -> impl Future<Output = Result<Study, Status>> + Send {
        robopt_client::Client::get_study(self, name)
    }
    fn suggest(
        &self,
        study: &str,
        worker_id: &str,
        count: u32,
    ) -> impl Future<Output = Result<Vec<Trial>, Status>> + Send {
        robopt_client::Client::suggest(self, study, worker_id, count)
    }
    fn heartbeat(
        &self,
        study: &str,
        trial_id: u64,
        worker_id: &str,
    ) -> impl Future<Output = Result<Trial, Status>> + Send {
        robopt_client::Client::heartbeat(self, study, trial_id, worker_id)
    }
    fn report(&self, request: ReportRequest) -> impl Future<Output = Result<Trial, Status>> + Send {
        robopt_client::Client::report(self, request)
    }
}
