//! The robopt server: serves `robopt.v1.Optimizer` over gRPC, with server reflection and
//! gRPC health, on top of a store: sled in one process, or PostgreSQL shared by replicas.
//!
//! The public surface is small: [`flags`] (the binary's flags, and what they open), [`serve`]
//! with its [`ServerConfig`] and [`Endpoints`], and [`Store`] and [`Limits`]. Everything else
//! is private, so the modules below can change without breaking a caller.
//!
//! # Layout
//! - [`flags`]: `robopt-server`'s flags and environment variables → config, store, listeners.
//! - [`store`]: the durable store (studies, trials, schema version): sled by default,
//!   PostgreSQL with `--database`, behind one async interface with a compare-and-set commit.
//! - [`testing`]: fresh PostgreSQL databases for the tests (`ROBOPT_TEST_POSTGRES`).
//! - [`group_commit`]: one fsync for every write acknowledged meanwhile, across studies.
//! - [`health`]: gRPC health that turns NOT_SERVING while the store cannot flush.
//! - [`spec`]: validation of study specs at the edge, and their engine view.
//! - [`service`]: the Optimizer service: validation, locking, the store and the model around
//!   each call.
//! - [`trials`]: the trial state machine (leases, affinity, reports, heartbeats) as pure
//!   functions.
//! - [`model_cache`]: which model a call uses; detached single-flight refits, conditioning
//!   for BACKGROUND studies, memory-bounded eviction.
//! - [`paging`]: page tokens, page sizes and ListTrials' state filter.
//! - [`recommendation`]: the study's answer, and its history (one snapshot per model fit).
//! - [`points`]: parameter maps ↔ engine points, trials → the engine's dataset.
//! - [`dashboard`]: the read-only web page (`--dashboard-listen`), through the same calls.
//! - [`metrics`]: Prometheus metrics (`--metrics-listen`): RPCs, fits, the store.
//! - [`error`]: the one error type and its mapping to gRPC status codes.
//! - [`serve`]: opens the store and wires the service, auth, limits, reflection and health
//!   into a tonic server, runs it until a shutdown signal, then flushes the store.
//!
//! **Architecture invariant:** only this crate touches sled and PostgreSQL; the engine is called with owned
//! snapshots on a bounded CPU pool.

mod dashboard;
mod error;
pub mod flags;
mod group_commit;
mod health;
mod metrics;
mod model_cache;
#[cfg(test)]
mod model_cache_tests;
mod paging;
mod points;
mod recommendation;
mod service;
mod spec;
mod store;
pub mod testing;
mod trials;

pub use service::Limits;
use service::OptimizerService;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
pub use store::Store;
use subtle::ConstantTimeEq;
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::codegen::http;
use tonic::transport::{Identity, Server, ServerTlsConfig};
use tonic::{Request, Status};

/// Everything the server needs besides its listener.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Bearer token clients must send (`authorization: Bearer <token>`); `None` = no auth.
    pub auth_token: Option<String>,
    /// PEM certificate and key for TLS; `None` = plaintext.
    pub tls: Option<(Vec<u8>, Vec<u8>)>,
    /// Largest request or response message, in bytes.
    pub max_message_bytes: usize,
    /// Longest a request may take before it fails with DEADLINE_EXCEEDED.
    pub request_timeout: Duration,
    /// Most concurrent requests per connection.
    pub concurrency_per_connection: usize,
    /// Service limits (count, studies, trials, page size).
    pub limits: Limits,
    /// Threads for engine work (fits and proposals).
    pub cpu_threads: usize,
    /// How long a shutdown waits for in-flight calls before closing anyway.
    pub shutdown_grace: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            auth_token: None,
            tls: None,
            max_message_bytes: 4 * 1024 * 1024,
            request_timeout: Duration::from_secs(300),
            concurrency_per_connection: 256,
            limits: Limits::default(),
            cpu_threads: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(2),
            shutdown_grace: Duration::from_secs(10),
        }
    }
}

/// Whether an `authorization` value is `Bearer <expected>`, compared in constant time so
/// response timing leaks nothing about the token. gRPC and the dashboard both check this.
fn bearer_token_matches(authorization: Option<&str>, expected: &[u8]) -> bool {
    let presented = authorization.and_then(|v| v.strip_prefix("Bearer ")).unwrap_or_default();
    bool::from(presented.as_bytes().ct_eq(expected))
}

/// Checks the bearer token in constant time, so response timing leaks nothing about it.
#[derive(Clone)]
struct BearerAuth {
    expected: Option<Arc<Vec<u8>>>,
}

impl tonic::service::Interceptor for BearerAuth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else { return Ok(request) };
        let authorization = request.metadata().get("authorization").and_then(|v| v.to_str().ok());
        if authorization.and_then(|v| v.strip_prefix("Bearer ")).is_none() {
            return Err(Status::unauthenticated("missing `authorization: Bearer <token>` metadata"));
        }
        if bearer_token_matches(authorization, expected) {
            Ok(request)
        } else {
            Err(Status::unauthenticated("invalid bearer token"))
        }
    }
}

/// tonic answers a request above the message-size limit with OUT_OF_RANGE; the gRPC spec
/// (and docs/design.md §3: limits are RESOURCE_EXHAUSTED) wants RESOURCE_EXHAUSTED, so clients
/// can tell "too big" from "bad value". The status travels in the trailers-only headers.
fn oversize_is_resource_exhausted<B>(mut response: http::Response<B>) -> http::Response<B> {
    let headers = response.headers_mut();
    let is_oversize = headers.get("grpc-status").is_some_and(|v| v == "11")
        && headers.get("grpc-message").and_then(|v| v.to_str().ok()).is_some_and(|m| {
            m.contains("message%20length%20too%20large") || m.contains("message length too large")
        });
    if is_oversize {
        headers.insert("grpc-status", http::HeaderValue::from_static("8"));
    }
    response
}

/// How often health probes the store when nobody writes (a write and an fsync each).
const HEALTH_PROBE_INTERVAL: Duration = Duration::from_secs(2);

/// The one way to run a server: serves gRPC on `listener` and `endpoints` on theirs, over
/// `store` ([`Store::open`] a data directory first, so that a bad directory fails before the
/// port is announced), until `shutdown` completes; then finishes in-flight calls and flushes
/// the store. `robopt-server` and the CLI's embedded server both call it.
pub async fn serve(
    listener: TcpListener,
    endpoints: Endpoints,
    store: Store,
    config: ServerConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> anyhow::Result<()> {
    run_with(listener, endpoints, store, config, shutdown).await
}

/// The HTTP endpoints a server may serve beside gRPC, each on its own listener.
#[derive(Debug, Default)]
pub struct Endpoints {
    /// The read-only web dashboard ([`dashboard`]), behind the same bearer token.
    pub dashboard: Option<TcpListener>,
    /// Prometheus metrics at `/metrics` ([`metrics`]); no token (scrapers rarely send one),
    /// so bind it where only the monitoring system reaches.
    pub metrics: Option<TcpListener>,
}

/// [`serve`] on an opened store.
async fn run_with(
    listener: TcpListener,
    endpoints: Endpoints,
    store: Store,
    config: ServerConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> anyhow::Result<()> {
    // One level of parallelism only: requests and MCMC run concurrently on the CPU pool, so
    // faer's own routines stay sequential.
    faer::set_global_parallelism(faer::Par::Seq);
    let service = OptimizerService::new(store.clone(), config.limits.clone(), config.cpu_threads);
    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health::set_all(&health_reporter, tonic_health::ServingStatus::Serving).await;
    let storage_health =
        tokio::spawn(health::follow_storage(store.clone(), health_reporter.clone(), HEALTH_PROBE_INTERVAL));
    // Both reflection versions: v1 for current tools, v1alpha for grpcurl ≤ 1.8 and Python's
    // grpcio-reflection, which speak only v1alpha ("server does not support the reflection
    // API" otherwise).
    let reflection_builder = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(robopt_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection = reflection_builder().build_v1()?;
    let reflection_v1alpha = reflection_builder().build_v1alpha()?;
    let optimizer = robopt_proto::v1::optimizer_server::OptimizerServer::new(service.clone())
        .max_decoding_message_size(config.max_message_bytes)
        .max_encoding_message_size(config.max_message_bytes);
    let mut http_tasks = Vec::new();
    if let Some(listener) = endpoints.dashboard {
        let routes = dashboard::router(service.clone(), config.auth_token.clone());
        http_tasks.push(tokio::spawn(async move {
            if let Err(error) = axum::serve(listener, routes).await {
                tracing::error!(%error, "the dashboard stopped");
            }
        }));
    }
    if let Some(listener) = endpoints.metrics {
        let store = store.clone();
        let routes = axum::Router::new().route(
            "/metrics",
            axum::routing::get(move || {
                let store = store.clone();
                async move {
                    // The store scans its studies off the reactor.
                    let text = metrics::render(&store).await;
                    ([(http::header::CONTENT_TYPE, "text/plain; version=0.0.4")], text)
                }
            }),
        );
        http_tasks.push(tokio::spawn(async move {
            if let Err(error) = axum::serve(listener, routes).await {
                tracing::error!(%error, "the metrics endpoint stopped");
            }
        }));
    }
    let auth = BearerAuth { expected: config.auth_token.map(|t| Arc::new(t.into_bytes())) };
    let optimizer = tonic::service::interceptor::InterceptedService::new(optimizer, auth);

    let mut builder = Server::builder()
        .timeout(config.request_timeout)
        .concurrency_limit_per_connection(config.concurrency_per_connection)
        .trace_fn(|request| tracing::info_span!("rpc", method = %request.uri().path()))
        .layer(tower::util::MapResponseLayer::new(oversize_is_resource_exhausted))
        .layer(metrics::RpcMetricsLayer);
    if let Some((cert, key)) = &config.tls {
        builder = builder.tls_config(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))?;
    }
    let drained = {
        let health_reporter = health_reporter.clone();
        async move {
            shutdown.await;
            tracing::info!("shutdown requested: refusing new work, finishing in-flight calls");
            // For good: the storage follower must not turn it back.
            storage_health.abort();
            health::set_all(&health_reporter, tonic_health::ServingStatus::NotServing).await;
        }
    };
    // Graceful shutdown waits for in-flight calls; idle client connections that never close
    // must not keep the process alive, so the drain has a deadline.
    let stopping = Arc::new(tokio::sync::Notify::new());
    let drained = {
        let stopping = stopping.clone();
        async move {
            drained.await;
            stopping.notify_one();
        }
    };
    let serve = builder
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(optimizer)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), drained);
    tokio::pin!(serve);
    tokio::select! {
        result = &mut serve => result?,
        () = async { stopping.notified().await; tokio::time::sleep(config.shutdown_grace).await } => {
            tracing::warn!(grace = ?config.shutdown_grace, "in-flight calls outlived the shutdown grace period; closing");
        }
    }
    for task in http_tasks {
        task.abort();
    }
    service.close();
    store.flush().await?;
    tracing::info!("store flushed; bye");
    Ok(())
}
