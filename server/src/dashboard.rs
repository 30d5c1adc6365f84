//! A read-only web dashboard (`--dashboard-listen ADDR`): one page that lists the studies
//! and, per study, its trials, convergence, parameter-vs-value scatter plots and the
//! workers holding leases, refreshed every two seconds while workers report.
//!
//! It reads through the same [`OptimizerService`] calls a gRPC client makes (ListStudies,
//! ListTrials, GetRecommendation, ListRecommendations), in process, so it shows exactly what clients see and
//! adds no second path to the store. The page itself holds no data; the JSON under `/api`
//! wants the server's bearer token when it has one (`Authorization: Bearer`, which the page
//! sends from the token given in its address, `#token=...`).

use crate::service::OptimizerService;
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_server::Optimizer;
use serde_json::{json, Value};
use std::sync::Arc;
use tonic::Request;

/// The page: HTML, CSS and script in one file, no build step and nothing fetched from
/// elsewhere, so it works offline and behind any proxy.
const PAGE: &str = include_str!("dashboard.html");

#[derive(Clone)]
struct Dashboard {
    service: OptimizerService,
    token: Option<Arc<Vec<u8>>>,
}

/// The dashboard's routes over `service`; `/api` wants `token` when it is set.
pub fn router(service: OptimizerService, token: Option<String>) -> Router {
    let state = Dashboard { service, token: token.map(|t| Arc::new(t.into_bytes())) };
    Router::new()
        .route("/", get(page))
        .route("/api/studies", get(studies))
        .route("/api/studies/{name}", get(study))
        .with_state(state)
}

async fn page() -> impl IntoResponse {
    ([(header::CACHE_CONTROL, "no-store")], Html(PAGE))
}

impl Dashboard {
    /// `Err` with 401 unless the request carries the server's token (or there is none).
    fn authorize(&self, headers: &HeaderMap) -> Result<(), Response> {
        let Some(expected) = &self.token else { return Ok(()) };
        let presented = headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        if crate::bearer_token_matches(presented, expected) {
            Ok(())
        } else {
            Err((
                StatusCode::UNAUTHORIZED,
                "this server wants its bearer token: open the page as /#token=TOKEN",
            )
                .into_response())
        }
    }
}

/// A failed service call as an HTTP error with the status message.
fn failure(status: tonic::Status) -> Response {
    let code = match status.code() {
        tonic::Code::NotFound => StatusCode::NOT_FOUND,
        tonic::Code::InvalidArgument => StatusCode::BAD_REQUEST,
        tonic::Code::Unavailable => StatusCode::SERVICE_UNAVAILABLE,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    };
    (code, status.message().to_string()).into_response()
}

fn seconds(timestamp: Option<&prost_types::Timestamp>) -> Value {
    timestamp.map_or(Value::Null, |t| json!(t.seconds as f64 + f64::from(t.nanos) * 1e-9))
}

fn enum_name<E: TryFrom<i32>>(value: i32, name: impl Fn(&E) -> &'static str) -> &'static str {
    E::try_from(value).map(|e| name(&e)).unwrap_or("UNSPECIFIED")
}

fn study_summary(study: &pb::Study) -> Value {
    let spec = study.spec.clone().unwrap_or_default();
    let algorithm = spec.algorithm.clone().unwrap_or_default();
    json!({
        "name": study.name,
        "state": enum_name(study.state, pb::StudyState::as_str_name),
        "goal": enum_name(spec.goal, pb::Goal::as_str_name),
        "strategy": enum_name(algorithm.strategy, pb::Strategy::as_str_name),
        "preset": enum_name(algorithm.preset, pb::Preset::as_str_name),
        "input_noise": algorithm.input_noise,
        "parameters": spec.parameters.iter().map(|p| p.name.clone()).collect::<Vec<_>>(),
        "trials": study.trial_count,
        "completed": study.completed_count,
        "create_time": seconds(study.create_time.as_ref()),
    })
}

async fn studies(State(dashboard): State<Dashboard>, headers: HeaderMap) -> Result<Json<Value>, Response> {
    dashboard.authorize(&headers)?;
    let mut all = Vec::new();
    let mut page_token = String::new();
    loop {
        let request = pb::ListStudiesRequest { page_size: 1000, page_token };
        let page = dashboard.service.list_studies(Request::new(request)).await.map_err(failure)?.into_inner();
        all.extend(page.studies.iter().map(study_summary));
        if page.next_page_token.is_empty() {
            return Ok(Json(Value::Array(all)));
        }
        page_token = page.next_page_token;
    }
}

/// Numeric and categorical parameters in one object, as the page shows them.
fn params_json(
    parameters: &std::collections::HashMap<String, f64>,
    categories: &std::collections::HashMap<String, String>,
) -> Value {
    let mut params = serde_json::Map::new();
    for (name, value) in parameters {
        params.insert(name.clone(), json!(value));
    }
    for (name, value) in categories {
        params.insert(name.clone(), json!(value));
    }
    Value::Object(params)
}

fn trial_json(trial: &pb::Trial) -> Value {
    let params = params_json(&trial.parameters, &trial.categories);
    json!({
        "id": trial.id,
        "state": enum_name(trial.state, pb::TrialState::as_str_name),
        "value": trial.value,
        "params": params,
        "worker": trial.worker_id,
        "failure": trial.failure_reason,
        "modelled_at": pb::ModelInput::label_of(trial.model_input),
        "create_time": seconds(trial.create_time.as_ref()),
        "complete_time": seconds(trial.complete_time.as_ref()),
        "lease_expire_time": seconds(trial.lease_expire_time.as_ref()),
    })
}

async fn study(
    State(dashboard): State<Dashboard>,
    Path(name): Path<String>,
    headers: HeaderMap,
) -> Result<Json<Value>, Response> {
    dashboard.authorize(&headers)?;
    let service = &dashboard.service;
    let study = service
        .get_study(Request::new(pb::GetStudyRequest { name: name.clone() }))
        .await
        .map_err(failure)?
        .into_inner();
    let mut trials = Vec::new();
    let mut page_token = String::new();
    loop {
        let request = pb::ListTrialsRequest { study: name.clone(), states: vec![], page_size: 0, page_token };
        let page = service.list_trials(Request::new(request)).await.map_err(failure)?.into_inner();
        trials.extend(page.trials);
        if page.next_page_token.is_empty() {
            break;
        }
        page_token = page.next_page_token;
    }
    // No recommendation yet (nothing completed) is not an error for a dashboard.
    let recommendation = match service
        .get_recommendation(Request::new(pb::GetRecommendationRequest { study: name.clone() }))
        .await
    {
        Ok(response) => {
            let r = response.into_inner();
            let params = params_json(&r.parameters, &r.categories);
            json!({
                "trial_id": r.trial_id,
                "method": r.method,
                "observed_value": r.observed_value,
                "robust_value": r.robust_value,
                "robust_std_dev": r.robust_std_dev,
                "params": params,
            })
        }
        Err(status) if status.code() == tonic::Code::FailedPrecondition => Value::Null,
        Err(status) => return Err(failure(status)),
    };
    // ĝ over completed trials, as the server recorded it after every fit.
    let mut history = Vec::new();
    let mut page_token = String::new();
    loop {
        let request = pb::ListRecommendationsRequest { study: name.clone(), page_size: 1000, page_token };
        let page = service.list_recommendations(Request::new(request)).await.map_err(failure)?.into_inner();
        history.extend(page.snapshots.iter().filter_map(|s| {
            let r = s.recommendation.as_ref()?;
            Some(json!([s.completed_trials, r.robust_value?, r.robust_std_dev]))
        }));
        if page.next_page_token.is_empty() {
            break;
        }
        page_token = page.next_page_token;
    }
    Ok(Json(json!({
        "study": study_summary(&study),
        "trials": trials.iter().map(trial_json).collect::<Vec<_>>(),
        "recommendation": recommendation,
        "history": history,
    })))
}
