//! The client against a small in-process fake of the Optimizer service on a real loopback
//! socket: checks what goes over the wire (bearer token, paging requests, report outcomes)
//! and the dialling loop, without needing the real server. End-to-end tests against
//! `robopt-server` live in the workspace's `tests/` crate.

use std::collections::HashMap;
use std::time::Duration;

use robopt_client::pb::optimizer_server::{Optimizer, OptimizerServer};
use robopt_client::pb::{self, report_request};
use robopt_client::{Backoff, Client, ClientError, ConnectOptions};
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::{Request, Response, Status};

const TOKEN: &str = "t0ken-for-tests";
const N_STUDIES: usize = 5;
const N_TRIALS: u64 = 7;
/// The fake serves at most this many items per page whatever the client asks, so the
/// "all pages" methods must really follow tokens.
const FAKE_PAGE_CAP: usize = 2;

struct Fake;

fn check_token<T>(request: &Request<T>) -> Result<(), Status> {
    let header = request.metadata().get("authorization").and_then(|value| value.to_str().ok());
    if header == Some(&format!("Bearer {TOKEN}")) {
        Ok(())
    } else {
        Err(Status::unauthenticated(format!("bad authorization header {header:?}")))
    }
}

fn trial(id: u64) -> pb::Trial {
    let state = if id.is_multiple_of(2) { pb::TrialState::Completed } else { pb::TrialState::Pending };
    pb::Trial { id, study: "s".into(), state: state as i32, ..Default::default() }
}

/// Pages `items` with the offset as the page token.
fn page<T: Clone>(items: &[T], page_size: u32, token: &str) -> Result<(Vec<T>, String), Status> {
    let start: usize = if token.is_empty() {
        0
    } else {
        token.parse().map_err(|_| Status::invalid_argument("bad token"))?
    };
    let size = (page_size as usize).clamp(1, FAKE_PAGE_CAP);
    let end = (start + size).min(items.len());
    let next = if end < items.len() { end.to_string() } else { String::new() };
    Ok((items[start..end].to_vec(), next))
}

#[tonic::async_trait]
impl Optimizer for Fake {
    async fn create_study(
        &self,
        request: Request<pb::CreateStudyRequest>,
    ) -> Result<Response<pb::Study>, Status> {
        check_token(&request)?;
        let spec = request.into_inner().spec.ok_or_else(|| Status::invalid_argument("no spec"))?;
        Ok(Response::new(pb::Study { name: spec.name.clone(), spec: Some(spec), ..Default::default() }))
    }
    async fn get_study(&self, request: Request<pb::GetStudyRequest>) -> Result<Response<pb::Study>, Status> {
        check_token(&request)?;
        Err(Status::not_found(format!("no study {:?}", request.into_inner().name)))
    }
    async fn list_studies(
        &self,
        request: Request<pb::ListStudiesRequest>,
    ) -> Result<Response<pb::ListStudiesResponse>, Status> {
        check_token(&request)?;
        let request = request.into_inner();
        let studies: Vec<pb::Study> =
            (0..N_STUDIES).map(|i| pb::Study { name: format!("study-{i}"), ..Default::default() }).collect();
        let (studies, next_page_token) = page(&studies, request.page_size, &request.page_token)?;
        Ok(Response::new(pb::ListStudiesResponse { studies, next_page_token }))
    }
    async fn delete_study(
        &self,
        request: Request<pb::DeleteStudyRequest>,
    ) -> Result<Response<pb::DeleteStudyResponse>, Status> {
        check_token(&request)?;
        Ok(Response::new(pb::DeleteStudyResponse { deleted_trials: 3 }))
    }
    async fn suggest(
        &self,
        request: Request<pb::SuggestRequest>,
    ) -> Result<Response<pb::SuggestResponse>, Status> {
        check_token(&request)?;
        let request = request.into_inner();
        let trials = (1..=u64::from(request.count))
            .map(|id| pb::Trial {
                id,
                worker_id: request.worker_id.clone(),
                study: request.study.clone(),
                ..trial(1)
            })
            .collect();
        Ok(Response::new(pb::SuggestResponse { trials }))
    }
    async fn heartbeat(&self, request: Request<pb::HeartbeatRequest>) -> Result<Response<pb::Trial>, Status> {
        check_token(&request)?;
        let request = request.into_inner();
        Ok(Response::new(pb::Trial { worker_id: request.worker_id, ..trial(request.trial_id) }))
    }
    async fn report(&self, request: Request<pb::ReportRequest>) -> Result<Response<pb::Trial>, Status> {
        check_token(&request)?;
        let request = request.into_inner();
        let mut stored = pb::Trial { id: request.trial_id, study: request.study, ..Default::default() };
        match request.outcome {
            Some(report_request::Outcome::Value(value)) => {
                stored.state = pb::TrialState::Completed as i32;
                stored.value = Some(value);
            }
            Some(report_request::Outcome::Failure(failure)) => {
                stored.state = pb::TrialState::Failed as i32;
                stored.failure_reason = failure.reason;
            }
            None => return Err(Status::invalid_argument("no outcome")),
        }
        stored.executed_parameters = request.executed_parameters;
        Ok(Response::new(stored))
    }
    async fn add_trials(
        &self,
        request: Request<pb::AddTrialsRequest>,
    ) -> Result<Response<pb::AddTrialsResponse>, Status> {
        check_token(&request)?;
        let trials = (1..)
            .zip(request.into_inner().trials)
            .map(|(id, t)| pb::Trial { id, value: Some(t.value), ..trial(2) })
            .collect();
        Ok(Response::new(pb::AddTrialsResponse { trials }))
    }
    async fn list_trials(
        &self,
        request: Request<pb::ListTrialsRequest>,
    ) -> Result<Response<pb::ListTrialsResponse>, Status> {
        check_token(&request)?;
        let request = request.into_inner();
        let trials: Vec<pb::Trial> = (1..=N_TRIALS)
            .map(trial)
            .filter(|t| request.states.is_empty() || request.states.contains(&t.state))
            .collect();
        let (trials, next_page_token) = page(&trials, request.page_size, &request.page_token)?;
        Ok(Response::new(pb::ListTrialsResponse { trials, next_page_token }))
    }
    async fn get_trial(&self, request: Request<pb::GetTrialRequest>) -> Result<Response<pb::Trial>, Status> {
        check_token(&request)?;
        Ok(Response::new(trial(request.into_inner().trial_id)))
    }
    async fn get_recommendation(
        &self,
        request: Request<pb::GetRecommendationRequest>,
    ) -> Result<Response<pb::Recommendation>, Status> {
        check_token(&request)?;
        Ok(Response::new(pb::Recommendation {
            trial_id: 4,
            method: "best_observed".into(),
            ..Default::default()
        }))
    }
    async fn list_recommendations(
        &self,
        request: Request<pb::ListRecommendationsRequest>,
    ) -> Result<Response<pb::ListRecommendationsResponse>, Status> {
        check_token(&request)?;
        let request = request.into_inner();
        let history: Vec<pb::RecommendationSnapshot> = (1..=N_TRIALS)
            .map(|completed| pb::RecommendationSnapshot {
                completed_trials: completed,
                recommendation: Some(pb::Recommendation { trial_id: completed, ..Default::default() }),
                ..Default::default()
            })
            .collect();
        let (snapshots, next_page_token) = page(&history, request.page_size, &request.page_token)?;
        Ok(Response::new(pb::ListRecommendationsResponse { snapshots, next_page_token }))
    }
}

async fn serve(listener: TcpListener) {
    tonic::transport::Server::builder()
        .add_service(OptimizerServer::new(Fake))
        .serve_with_incoming(TcpListenerStream::new(listener))
        .await
        .expect("fake server runs");
}

async fn start_fake() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    tokio::spawn(serve(listener));
    url
}

fn fast_retries(url: &str, retries: u32) -> ConnectOptions {
    ConnectOptions {
        token: Some(TOKEN.into()),
        retries,
        backoff: Backoff {
            initial: Duration::from_millis(10),
            max: Duration::from_millis(50),
            multiplier: 2.0,
        },
        ..ConnectOptions::new(url)
    }
}

#[tokio::test]
async fn every_call_carries_the_bearer_token() {
    let url = start_fake().await;
    let client = Client::connect(fast_retries(&url, 0)).await.unwrap();
    let spec = pb::StudySpec { name: "s".into(), ..Default::default() };
    assert_eq!(client.create_study(spec).await.unwrap().name, "s");
    assert_eq!(client.get_recommendation("s").await.unwrap().trial_id, 4);

    let anonymous = Client::connect(ConnectOptions { token: None, ..fast_retries(&url, 0) }).await.unwrap();
    let status = anonymous.get_recommendation("s").await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::Unauthenticated);
    assert!(status.message().contains("None"), "{status:?}");
}

#[tokio::test]
async fn list_studies_follows_every_page() {
    let client = Client::connect(fast_retries(&start_fake().await, 0)).await.unwrap();
    let names: Vec<String> = client.list_studies().await.unwrap().into_iter().map(|s| s.name).collect();
    assert_eq!(names, ["study-0", "study-1", "study-2", "study-3", "study-4"]);
    let first = client.list_studies_page(10, "").await.unwrap();
    assert_eq!(first.studies.len(), FAKE_PAGE_CAP);
    assert_eq!(first.next_page_token, "2");
}

#[tokio::test]
async fn list_trials_follows_every_page_and_sends_the_state_filter() {
    let client = Client::connect(fast_retries(&start_fake().await, 0)).await.unwrap();
    let all: Vec<u64> = client.list_trials("s", &[]).await.unwrap().iter().map(|t| t.id).collect();
    assert_eq!(all, (1..=N_TRIALS).collect::<Vec<_>>());
    let completed: Vec<u64> =
        client.list_trials("s", &[pb::TrialState::Completed]).await.unwrap().iter().map(|t| t.id).collect();
    assert_eq!(completed, [2, 4, 6]);
}

#[tokio::test]
async fn list_recommendations_follows_every_page() {
    let client = Client::connect(fast_retries(&start_fake().await, 0)).await.unwrap();
    let history = client.list_recommendations("s").await.unwrap();
    let completed: Vec<u64> = history.iter().map(|s| s.completed_trials).collect();
    assert_eq!(completed, (1..=N_TRIALS).collect::<Vec<_>>());
}

#[tokio::test]
async fn report_helpers_send_value_or_failure() {
    let client = Client::connect(fast_retries(&start_fake().await, 0)).await.unwrap();
    let executed = HashMap::from([("x".to_string(), 0.31)]);
    let done = client.report_value("s", 3, -1.25, executed.clone()).await.unwrap();
    assert_eq!((done.id, done.state, done.value), (3, pb::TrialState::Completed as i32, Some(-1.25)));
    assert_eq!(done.executed_parameters, executed);
    let failed = client.report_failure("s", 4, "simulator crashed").await.unwrap();
    assert_eq!(failed.state, pb::TrialState::Failed as i32);
    assert_eq!(failed.failure_reason, "simulator crashed");
}

#[tokio::test]
async fn suggest_heartbeat_and_the_rest_reach_their_rpc() {
    let client = Client::connect(fast_retries(&start_fake().await, 0)).await.unwrap();
    let trials = client.suggest("s", "worker-a", 3).await.unwrap();
    assert_eq!(trials.len(), 3);
    assert!(trials.iter().all(|t| t.worker_id == "worker-a" && t.study == "s"));
    assert_eq!(client.heartbeat("s", 9, "worker-a").await.unwrap().id, 9);
    assert_eq!(client.get_trial("s", 6).await.unwrap().id, 6);
    assert_eq!(client.delete_study("s").await.unwrap().deleted_trials, 3);
    let added =
        client.add_trials("s", vec![pb::CompletedTrial { value: 2.5, ..Default::default() }]).await.unwrap();
    assert_eq!(added[0].value, Some(2.5));
    let status = client.get_study("nope").await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::NotFound);
}

#[tokio::test]
async fn connect_gives_up_after_the_configured_retries() {
    // Bind and drop a listener to get a port that nothing listens on.
    let port = TcpListener::bind("127.0.0.1:0").await.unwrap().local_addr().unwrap().port();
    let error = Client::connect(fast_retries(&format!("127.0.0.1:{port}"), 2)).await.unwrap_err();
    match &error {
        ClientError::Unreachable { attempts, url, .. } => {
            assert_eq!(*attempts, 3);
            assert_eq!(url, &format!("http://127.0.0.1:{port}"));
        }
        other => panic!("expected Unreachable, got {other:?}"),
    }
    assert_eq!(error.code(), tonic::Code::Unavailable);
}

#[tokio::test]
async fn connect_waits_for_a_server_that_starts_late() {
    let port = TcpListener::bind("127.0.0.1:0").await.unwrap().local_addr().unwrap().port();
    let url = format!("http://127.0.0.1:{port}");
    // The server binds only after the client has started dialling; retries must bridge the gap.
    let late_server = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(150)).await;
        serve(TcpListener::bind(("127.0.0.1", port)).await.unwrap()).await;
    });
    let client = Client::connect(fast_retries(&url, 100)).await.unwrap();
    assert_eq!(client.list_studies().await.unwrap().len(), N_STUDIES);
    late_server.abort();
}
