//! [`Client`]: one async method per `robopt.v1.Optimizer` RPC.
//!
//! Every method takes `&self` and works on a clone of the underlying tonic client (a clone
//! shares the HTTP/2 connection), so one `Client` can be cloned into many tasks — the worker
//! runs K pull loops over a single connection. Errors are the server's `tonic::Status`
//! unchanged: the code is the contract (docs/design.md §1.6).

use std::collections::HashMap;

use robopt_proto::v1::optimizer_client::OptimizerClient;
use robopt_proto::v1::{
    report_request, AddTrialsRequest, CompletedTrial, CreateStudyRequest, DeleteStudyRequest,
    DeleteStudyResponse, Failure, GetRecommendationRequest, GetStudyRequest, GetTrialRequest,
    HeartbeatRequest, ListRecommendationsRequest, ListStudiesRequest, ListStudiesResponse, ListTrialsRequest,
    ListTrialsResponse, Recommendation, RecommendationSnapshot, ReportRequest, Study, StudySpec,
    SuggestRequest, Trial, TrialState,
};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::Status;

use crate::connect::{self, BearerAuth, ConnectOptions};
use crate::ClientError;

/// Page size the "all pages" methods ask for: the server's maximum, so a study of a few
/// thousand trials takes a handful of round trips.
const FOLLOW_PAGE_SIZE: u32 = 1000;

type Inner = OptimizerClient<InterceptedService<Channel, BearerAuth>>;

/// A connection to a robopt server. Cheap to clone: clones share one HTTP/2 connection,
/// which tonic re-establishes on its own if the server restarts (calls made while it is
/// down fail with `UNAVAILABLE`, which callers may retry).
#[derive(Clone, Debug)]
pub struct Client {
    inner: Inner,
}

impl Client {
    /// Dials the server described by `opts`, retrying with backoff while it is not up, and
    /// returns a client that sends the bearer token (if any) on every call.
    pub async fn connect(opts: ConnectOptions) -> Result<Client, ClientError> {
        let auth = BearerAuth::new(opts.token.as_deref())?;
        let channel = connect::dial(&opts).await?;
        Ok(Client::from_channel(channel, auth))
    }

    /// Wraps a channel built elsewhere (an in-memory transport in tests, a custom
    /// connector), adding `auth` to every call.
    pub fn from_channel(channel: Channel, auth: BearerAuth) -> Client {
        let inner = OptimizerClient::with_interceptor(channel, auth)
            .max_decoding_message_size(connect::max_response_bytes());
        Client { inner }
    }

    /// Creates a study (idempotent by name: the same spec again returns the existing study;
    /// a different spec under that name is `ALREADY_EXISTS`).
    pub async fn create_study(&self, spec: StudySpec) -> Result<Study, Status> {
        let response = self.inner.clone().create_study(CreateStudyRequest { spec: Some(spec) }).await?;
        Ok(response.into_inner())
    }

    /// The study named `name`, with its spec as stored (defaults filled in).
    pub async fn get_study(&self, name: &str) -> Result<Study, Status> {
        let response = self.inner.clone().get_study(GetStudyRequest { name: name.to_string() }).await?;
        Ok(response.into_inner())
    }

    /// One page of studies in name order. Pass the previous page's `next_page_token`
    /// (empty for the first page); `page_size` 0 means the server's default.
    pub async fn list_studies_page(
        &self,
        page_size: u32,
        page_token: &str,
    ) -> Result<ListStudiesResponse, Status> {
        let request = ListStudiesRequest { page_size, page_token: page_token.to_string() };
        Ok(self.inner.clone().list_studies(request).await?.into_inner())
    }

    /// Every study, in name order, following all pages.
    pub async fn list_studies(&self) -> Result<Vec<Study>, Status> {
        let mut studies = Vec::new();
        let mut token = String::new();
        loop {
            let page = self.list_studies_page(FOLLOW_PAGE_SIZE, &token).await?;
            studies.extend(page.studies);
            match next_token(&token, page.next_page_token)? {
                Some(next) => token = next,
                None => return Ok(studies),
            }
        }
    }

    /// Deletes the study `name` and all its trials; says how many trials went with it.
    pub async fn delete_study(&self, name: &str) -> Result<DeleteStudyResponse, Status> {
        let response = self.inner.clone().delete_study(DeleteStudyRequest { name: name.to_string() }).await?;
        Ok(response.into_inner())
    }

    /// Leases `count` trials of `study` to `worker_id`: first the unexpired PENDING trials
    /// this worker already holds (so a restarted worker resumes), then new ones.
    pub async fn suggest(&self, study: &str, worker_id: &str, count: u32) -> Result<Vec<Trial>, Status> {
        let request = SuggestRequest { study: study.to_string(), worker_id: worker_id.to_string(), count };
        Ok(self.inner.clone().suggest(request).await?.into_inner().trials)
    }

    /// Extends the lease of PENDING trial `trial_id`, which must be held by `worker_id`.
    /// Long evaluations call this well within `lease_seconds`.
    pub async fn heartbeat(&self, study: &str, trial_id: u64, worker_id: &str) -> Result<Trial, Status> {
        let request =
            HeartbeatRequest { study: study.to_string(), trial_id, worker_id: worker_id.to_string() };
        Ok(self.inner.clone().heartbeat(request).await?.into_inner())
    }

    /// Sends a report as built by the caller (value or failure, executed parameters,
    /// metadata). Idempotent: the same report twice returns the stored trial.
    pub async fn report(&self, request: ReportRequest) -> Result<Trial, Status> {
        Ok(self.inner.clone().report(request).await?.into_inner())
    }

    /// Completes `trial_id` with `value`. `executed_parameters` are what the robot really
    /// did (the commanded parameters plus actuation noise), or empty if unknown.
    pub async fn report_value(
        &self,
        study: &str,
        trial_id: u64,
        value: f64,
        executed_parameters: HashMap<String, f64>,
    ) -> Result<Trial, Status> {
        self.report(ReportRequest {
            study: study.to_string(),
            trial_id,
            outcome: Some(report_request::Outcome::Value(value)),
            executed_parameters,
            metadata: HashMap::new(),
        })
        .await
    }

    /// Marks `trial_id` FAILED with `reason`: the evaluation ran but produced no value (the
    /// simulator crashed, the robot fell over). The optimizer does not learn from it.
    pub async fn report_failure(&self, study: &str, trial_id: u64, reason: &str) -> Result<Trial, Status> {
        self.report(ReportRequest {
            study: study.to_string(),
            trial_id,
            outcome: Some(report_request::Outcome::Failure(Failure { reason: reason.to_string() })),
            executed_parameters: HashMap::new(),
            metadata: HashMap::new(),
        })
        .await
    }

    /// Adds trials evaluated elsewhere (warm start), all or none; returns them as stored,
    /// COMPLETED, with their new ids.
    pub async fn add_trials(&self, study: &str, trials: Vec<CompletedTrial>) -> Result<Vec<Trial>, Status> {
        let request = AddTrialsRequest { study: study.to_string(), trials };
        Ok(self.inner.clone().add_trials(request).await?.into_inner().trials)
    }

    /// One page of trials in id order, as described by `request` (states filter, page size,
    /// page token).
    pub async fn list_trials_page(&self, request: ListTrialsRequest) -> Result<ListTrialsResponse, Status> {
        Ok(self.inner.clone().list_trials(request).await?.into_inner())
    }

    /// Every trial of `study` in one of `states` (all trials if `states` is empty), in id
    /// order, following all pages.
    pub async fn list_trials(&self, study: &str, states: &[TrialState]) -> Result<Vec<Trial>, Status> {
        let mut trials = Vec::new();
        let mut token = String::new();
        loop {
            let request = ListTrialsRequest {
                study: study.to_string(),
                states: states.iter().map(|&state| state as i32).collect(),
                page_size: FOLLOW_PAGE_SIZE,
                page_token: token.clone(),
            };
            let page = self.list_trials_page(request).await?;
            trials.extend(page.trials);
            match next_token(&token, page.next_page_token)? {
                Some(next) => token = next,
                None => return Ok(trials),
            }
        }
    }

    /// Trial `trial_id` of `study`.
    pub async fn get_trial(&self, study: &str, trial_id: u64) -> Result<Trial, Status> {
        let request = GetTrialRequest { study: study.to_string(), trial_id };
        Ok(self.inner.clone().get_trial(request).await?.into_inner())
    }

    /// The study's current answer: the unscented optimal incumbent for UBO strategies, the
    /// best observed trial for the others.
    pub async fn get_recommendation(&self, study: &str) -> Result<Recommendation, Status> {
        let request = GetRecommendationRequest { study: study.to_string() };
        Ok(self.inner.clone().get_recommendation(request).await?.into_inner())
    }

    /// The recommendation after each model fit of `study`, oldest first, following all pages.
    pub async fn list_recommendations(&self, study: &str) -> Result<Vec<RecommendationSnapshot>, Status> {
        let mut snapshots = Vec::new();
        let mut token = String::new();
        loop {
            let request = ListRecommendationsRequest {
                study: study.to_string(),
                page_size: FOLLOW_PAGE_SIZE,
                page_token: token.clone(),
            };
            let page = self.inner.clone().list_recommendations(request).await?.into_inner();
            snapshots.extend(page.snapshots);
            match next_token(&token, page.next_page_token)? {
                Some(next) => token = next,
                None => return Ok(snapshots),
            }
        }
    }
}

/// The token to ask for next, or `None` after the last page. A server that hands back the
/// token it was just given would make the "all pages" loops spin forever; that is a server
/// bug, reported as `INTERNAL` rather than hung on.
fn next_token(current: &str, next: String) -> Result<Option<String>, Status> {
    if next.is_empty() {
        Ok(None)
    } else if next == current {
        Err(Status::internal(format!(
            "server returned the same page token {next:?} twice; stopping pagination"
        )))
    } else {
        Ok(Some(next))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_next_token_ends_pagination() {
        assert_eq!(next_token("abc", String::new()).unwrap(), None);
    }

    #[test]
    fn a_new_token_continues_pagination() {
        assert_eq!(next_token("", "p2".into()).unwrap(), Some("p2".into()));
    }

    #[test]
    fn a_repeated_token_is_an_internal_error_instead_of_a_hang() {
        let status = next_token("p2", "p2".into()).unwrap_err();
        assert_eq!(status.code(), tonic::Code::Internal);
    }
}
