//! Prometheus metrics (`--metrics-listen ADDR`, scraped at `/metrics`): RPC counts by method
//! and status code, RPC latency by method, model fits and their seconds, and — read from the
//! store at scrape time — studies, trials by state and the database's size on disk.
//!
//! The RPC figures come from a tower layer around the whole gRPC server, so they count what
//! clients saw, rejected calls (a bad token, an oversize message) included. Every call of
//! robopt.v1 is unary: an error is a trailers-only response whose `grpc-status` is in the
//! headers, and a response without one there is OK; latency runs until those headers.

use crate::store::Store;
use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGaugeVec, Opts, Registry, TextEncoder,
};
use std::sync::LazyLock;
use std::task::{Context, Poll};
use std::time::Instant;
use tonic::codegen::http;

/// The process's metrics. One set per process: an embedded server in an experiment shares it.
pub struct Metrics {
    registry: Registry,
    rpc_requests: IntCounterVec,
    rpc_seconds: HistogramVec,
    fits: IntCounterVec,
    fit_seconds: HistogramVec,
    trials: IntGaugeVec,
    gauges: IntGaugeVec,
}

/// Latency buckets from 1 ms (a Report) to 2 min (a fit at n = 5 000 under load).
const SECONDS_BUCKETS: [f64; 14] =
    [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0, 30.0, 120.0];

fn build() -> Result<Metrics, prometheus::Error> {
    let registry = Registry::new();
    let rpc_requests = IntCounterVec::new(
        Opts::new("robopt_rpc_requests_total", "gRPC calls answered, by method and status code"),
        &["method", "code"],
    )?;
    let rpc_seconds = HistogramVec::new(
        HistogramOpts::new("robopt_rpc_duration_seconds", "gRPC call latency until the response headers")
            .buckets(SECONDS_BUCKETS.to_vec()),
        &["method"],
    )?;
    let fits = IntCounterVec::new(
        Opts::new("robopt_fits_total", "model fits (hyperparameter sampling) run, by result"),
        &["result"],
    )?;
    let fit_seconds = HistogramVec::new(
        HistogramOpts::new("robopt_fit_duration_seconds", "wall time of one model fit")
            .buckets(SECONDS_BUCKETS.to_vec()),
        &["strategy"],
    )?;
    let trials = IntGaugeVec::new(
        Opts::new("robopt_trials", "trials in the store by state (FAILED and STALE together)"),
        &["state"],
    )?;
    let gauges =
        IntGaugeVec::new(Opts::new("robopt_store", "the store: studies and bytes on disk"), &["quantity"])?;
    for collector in [
        Box::new(rpc_requests.clone()) as Box<dyn prometheus::core::Collector>,
        Box::new(rpc_seconds.clone()),
        Box::new(fits.clone()),
        Box::new(fit_seconds.clone()),
        Box::new(trials.clone()),
        Box::new(gauges.clone()),
    ] {
        registry.register(collector)?;
    }
    Ok(Metrics { registry, rpc_requests, rpc_seconds, fits, fit_seconds, trials, gauges })
}

/// The process's metrics; built on first use (the names are constants, so building fails
/// only on a bug, and then metrics are off rather than the server down).
pub fn global() -> Option<&'static Metrics> {
    static METRICS: LazyLock<Option<Metrics>> =
        LazyLock::new(|| build().map_err(|error| tracing::error!(%error, "metrics disabled")).ok());
    METRICS.as_ref()
}

/// Records one model fit of `strategy` that took `seconds`; `ok` whether it succeeded.
pub fn observe_fit(strategy: &str, seconds: f64, ok: bool) {
    if let Some(metrics) = global() {
        metrics.fits.with_label_values(&[if ok { "ok" } else { "error" }]).inc();
        if ok {
            metrics.fit_seconds.with_label_values(&[strategy]).observe(seconds);
        }
    }
}

/// The text exposition of every metric, with the store's gauges read now.
pub async fn render(store: &Store) -> String {
    let Some(metrics) = global() else { return String::new() };
    let (mut studies, mut total, mut completed) = (0i64, 0u64, 0u64);
    let mut after: Option<String> = None;
    loop {
        let Ok(page) = store.studies_after(after.as_deref(), 1000).await else { break };
        for record in &page {
            studies += 1;
            total += record.trial_count();
            completed += record.completed_count;
        }
        match page.last() {
            Some(last) if page.len() == 1000 => after = Some(last.name.clone()),
            _ => break,
        }
    }
    let pending = store.pending_count().await.unwrap_or(0) as u64;
    let as_gauge = |v: u64| i64::try_from(v).unwrap_or(i64::MAX);
    metrics.trials.with_label_values(&["COMPLETED"]).set(as_gauge(completed));
    metrics.trials.with_label_values(&["PENDING"]).set(as_gauge(pending));
    metrics
        .trials
        .with_label_values(&["FAILED_OR_STALE"])
        .set(as_gauge(total.saturating_sub(completed + pending)));
    metrics.gauges.with_label_values(&["studies"]).set(studies);
    metrics
        .gauges
        .with_label_values(&["size_on_disk_bytes"])
        .set(as_gauge(store.size_on_disk().await.unwrap_or(0)));
    let mut out = Vec::new();
    if let Err(error) = TextEncoder::new().encode(&metrics.registry.gather(), &mut out) {
        tracing::error!(%error, "encoding metrics");
    }
    String::from_utf8(out).unwrap_or_default()
}

/// The tower layer that counts and times every gRPC call.
#[derive(Debug, Clone, Copy, Default)]
pub struct RpcMetricsLayer;

impl<S> tower::Layer<S> for RpcMetricsLayer {
    type Service = RpcMetrics<S>;

    fn layer(&self, inner: S) -> Self::Service {
        RpcMetrics { inner }
    }
}

/// [`RpcMetricsLayer`]'s service.
#[derive(Debug, Clone)]
pub struct RpcMetrics<S> {
    inner: S,
}

impl<S, B, R> tower::Service<http::Request<B>> for RpcMetrics<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<R>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = std::pin::Pin<Box<dyn std::future::Future<Output = Result<S::Response, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        // The method's last path segment ("/robopt.v1.Optimizer/Suggest" → "Suggest"), and
        // the service for the others (health, reflection).
        let path = request.uri().path();
        let method = path.rsplit('/').next().filter(|m| !m.is_empty()).unwrap_or(path).to_string();
        let started = Instant::now();
        let future = self.inner.call(request);
        Box::pin(async move {
            let response = future.await;
            if let (Some(metrics), Ok(response)) = (global(), &response) {
                let code = response
                    .headers()
                    .get("grpc-status")
                    .and_then(|v| v.to_str().ok())
                    .and_then(|v| v.parse::<i32>().ok())
                    .unwrap_or(0);
                // go-grpc-prometheus' names: OK, InvalidArgument, NotFound, …
                let name = match tonic::Code::from_i32(code) {
                    tonic::Code::Ok => "OK".to_string(),
                    other => format!("{other:?}"),
                };
                metrics.rpc_requests.with_label_values(&[&method, &name]).inc();
                metrics.rpc_seconds.with_label_values(&[&method]).observe(started.elapsed().as_secs_f64());
            }
            response
        })
    }
}
