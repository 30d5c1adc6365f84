//! `robopt-server`: parses flags, opens the store, binds the socket and runs the server until
//! SIGINT or SIGTERM. All the logic lives in the library (`robopt_server::serve`).

use anyhow::Context;
use clap::Parser;
use robopt_server::ServerConfig;
use robopt_server::{Limits, Store};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// The robopt gRPC server: robust Bayesian optimization as a service.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Address to listen on. Binds loopback unless told otherwise; port 0 picks a free port.
    #[arg(long, env = "ROBOPT_LISTEN", default_value = "127.0.0.1:50051")]
    listen: SocketAddr,
    /// Directory of the sled database (created if missing).
    #[arg(long, env = "ROBOPT_DATA_DIR", default_value = "./robopt-data")]
    data_dir: PathBuf,
    /// File holding the bearer token clients must send; no auth if omitted.
    #[arg(long, env = "ROBOPT_AUTH_TOKEN_FILE")]
    auth_token_file: Option<PathBuf>,
    /// PEM certificate for TLS (with --tls-key).
    #[arg(long, env = "ROBOPT_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with --tls-cert).
    #[arg(long, env = "ROBOPT_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Largest request or response message, in bytes.
    #[arg(long, env = "ROBOPT_MAX_MESSAGE_BYTES", default_value_t = 4 * 1024 * 1024)]
    max_message_bytes: usize,
    /// Largest `count` of one Suggest.
    #[arg(long, env = "ROBOPT_MAX_SUGGEST_COUNT", default_value_t = 100)]
    max_suggest_count: u32,
    /// Most studies the server holds.
    #[arg(long, env = "ROBOPT_MAX_STUDIES", default_value_t = 10_000)]
    max_studies: usize,
    /// Most trials per study.
    #[arg(long, env = "ROBOPT_MAX_TRIALS_PER_STUDY", default_value_t = 100_000)]
    max_trials_per_study: u64,
    /// Request timeout in seconds.
    #[arg(long, env = "ROBOPT_REQUEST_TIMEOUT_SECONDS", default_value_t = 300)]
    request_timeout_seconds: u64,
    /// Threads for optimizer work (default: the number of cores).
    #[arg(long, env = "ROBOPT_CPU_THREADS")]
    cpu_threads: Option<usize>,
    /// Memory for cached models, in MiB: beyond it the least recently used studies' models
    /// are dropped (they refit, warm-started, at their next Suggest).
    #[arg(long, env = "ROBOPT_MODEL_CACHE_MIB", default_value_t = 2048)]
    model_cache_mib: usize,
    /// Serve the read-only web dashboard here (e.g. 127.0.0.1:8080): studies, trials,
    /// convergence and workers, live. It wants the same bearer token (`/#token=TOKEN`).
    #[arg(long, env = "ROBOPT_DASHBOARD_LISTEN")]
    dashboard_listen: Option<SocketAddr>,
    /// Serve Prometheus metrics at http://ADDR/metrics (RPC counts and latency by method and
    /// code, fits and fit seconds, studies, trials by state, database size). No token: bind
    /// it where only the monitoring system reaches.
    #[arg(long, env = "ROBOPT_METRICS_LISTEN")]
    metrics_listen: Option<SocketAddr>,
    /// Log as JSON lines instead of text.
    #[arg(long, env = "ROBOPT_LOG_JSON")]
    log_json: bool,
}

/// A fit running on the blocking pool cannot be interrupted; once the store is flushed
/// nothing it would produce is needed, so the process does not wait for it.
const FIT_ABANDON_AFTER: Duration = Duration::from_millis(200);

fn main() -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = runtime.block_on(serve());
    runtime.shutdown_timeout(FIT_ABANDON_AFTER);
    result
}

async fn serve() -> anyhow::Result<()> {
    let args = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    if args.log_json {
        tracing_subscriber::fmt().json().with_env_filter(filter).with_writer(std::io::stderr).init();
    } else {
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    }

    let auth_token = match &args.auth_token_file {
        Some(path) => {
            let token = std::fs::read_to_string(path)
                .with_context(|| format!("reading --auth-token-file {}", path.display()))?
                .trim()
                .to_string();
            anyhow::ensure!(!token.is_empty(), "--auth-token-file {} is empty", path.display());
            Some(token)
        }
        None => None,
    };
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some((
            std::fs::read(cert).with_context(|| format!("reading --tls-cert {}", cert.display()))?,
            std::fs::read(key).with_context(|| format!("reading --tls-key {}", key.display()))?,
        )),
        _ => None,
    };
    let mut config = ServerConfig {
        auth_token,
        tls,
        max_message_bytes: args.max_message_bytes,
        request_timeout: Duration::from_secs(args.request_timeout_seconds),
        limits: Limits {
            max_suggest_count: args.max_suggest_count,
            max_studies: args.max_studies,
            max_trials_per_study: args.max_trials_per_study,
            model_cache_bytes: args.model_cache_mib.saturating_mul(1 << 20),
            ..Limits::default()
        },
        ..ServerConfig::default()
    };
    if let Some(threads) = args.cpu_threads {
        config.cpu_threads = threads;
    }

    let store = Store::open(&args.data_dir)
        .with_context(|| format!("opening the store in --data-dir {}", args.data_dir.display()))?;
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("binding --listen {}", args.listen))?;
    let addr = listener.local_addr()?;
    // Tests and scripts read this line to learn the port.
    println!("listening on {addr}");
    // Tests and scripts read these lines too, in this order.
    let endpoints = robopt_server::Endpoints {
        dashboard: bind_http(args.dashboard_listen, "--dashboard-listen", "dashboard on http://{}/").await?,
        metrics: bind_http(args.metrics_listen, "--metrics-listen", "metrics on http://{}/metrics").await?,
    };
    tracing::info!(%addr, data_dir = %args.data_dir.display(), "robopt-server ready");
    robopt_server::serve(listener, endpoints, store, config, robopt_process::shutdown_signal("server")).await
}

/// Binds an HTTP endpoint's address, if given, and prints `line` with the bound address
/// (port 0 picks a free one).
async fn bind_http(
    address: Option<SocketAddr>,
    flag: &str,
    line: &str,
) -> anyhow::Result<Option<tokio::net::TcpListener>> {
    let Some(address) = address else { return Ok(None) };
    let listener =
        tokio::net::TcpListener::bind(address).await.with_context(|| format!("binding {flag} {address}"))?;
    println!("{}", line.replace("{}", &listener.local_addr()?.to_string()));
    Ok(Some(listener))
}
