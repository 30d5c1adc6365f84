//! `robopt-server`'s flags (each also a `ROBOPT_*` environment variable) and what they open.
//!
//! They live in the library, not the binary, so that an in-process server (the end-to-end
//! tests, anything embedding a configured server) takes exactly the flags the binary takes and
//! turns them into the same [`ServerConfig`], store and listeners.

use crate::{Endpoints, Limits, ServerConfig, Store};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;
use tokio::net::TcpListener;

/// The robopt gRPC server: robust Bayesian optimization as a service.
#[derive(Debug, clap::Parser)]
#[command(name = "robopt-server", version, about)]
pub struct ServerFlags {
    /// Address to listen on. Binds loopback unless told otherwise; port 0 picks a free port.
    #[arg(long, env = "ROBOPT_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Directory of the sled database (created if missing). Ignored with --database.
    #[arg(long, env = "ROBOPT_DATA_DIR", default_value = "./robopt-data")]
    pub data_dir: PathBuf,
    /// Keep studies in this PostgreSQL database instead of --data-dir
    /// (`postgres://user:password@host:port/db`), so several replicas can share them; the
    /// schema is created or migrated on start. TLS: add `?sslmode=verify-full&sslrootcert=CA.pem`
    /// (the certificate is always checked). See docs/deployment.md.
    #[arg(long, env = "ROBOPT_DATABASE")]
    pub database: Option<String>,
    /// Most connections to --database this server opens at once (at least 2): a third of them
    /// hold study write locks, one per study being written, the rest run queries.
    #[arg(long, env = "ROBOPT_DATABASE_CONNECTIONS", default_value_t = 16)]
    pub database_connections: usize,
    /// File holding the bearer token clients must send; no auth if omitted.
    #[arg(long, env = "ROBOPT_AUTH_TOKEN_FILE")]
    pub auth_token_file: Option<PathBuf>,
    /// PEM certificate for TLS (with --tls-key).
    #[arg(long, env = "ROBOPT_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for TLS (with --tls-cert).
    #[arg(long, env = "ROBOPT_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Largest request or response message, in bytes.
    #[arg(long, env = "ROBOPT_MAX_MESSAGE_BYTES", default_value_t = 4 * 1024 * 1024)]
    pub max_message_bytes: usize,
    /// Largest `count` of one Suggest.
    #[arg(long, env = "ROBOPT_MAX_SUGGEST_COUNT", default_value_t = 100)]
    pub max_suggest_count: u32,
    /// Most studies the server holds.
    #[arg(long, env = "ROBOPT_MAX_STUDIES", default_value_t = 10_000)]
    pub max_studies: usize,
    /// Most trials per study.
    #[arg(long, env = "ROBOPT_MAX_TRIALS_PER_STUDY", default_value_t = 100_000)]
    pub max_trials_per_study: u64,
    /// Request timeout in seconds.
    #[arg(long, env = "ROBOPT_REQUEST_TIMEOUT_SECONDS", default_value_t = 300)]
    pub request_timeout_seconds: u64,
    /// Threads for optimizer work (default: the number of cores).
    #[arg(long, env = "ROBOPT_CPU_THREADS")]
    pub cpu_threads: Option<usize>,
    /// Memory for cached models, in MiB: beyond it the least recently used studies' models
    /// are dropped (they refit, warm-started, at their next Suggest).
    #[arg(long, env = "ROBOPT_MODEL_CACHE_MIB", default_value_t = 2048)]
    pub model_cache_mib: usize,
    /// Serve the read-only web dashboard here (e.g. 127.0.0.1:8080): studies, trials,
    /// convergence and workers, live. It wants the same bearer token (`/#token=TOKEN`).
    #[arg(long, env = "ROBOPT_DASHBOARD_LISTEN")]
    pub dashboard_listen: Option<SocketAddr>,
    /// Serve Prometheus metrics at http://ADDR/metrics (RPC counts and latency by method and
    /// code, fits and fit seconds, studies, trials by state, database size). No token: bind
    /// it where only the monitoring system reaches.
    #[arg(long, env = "ROBOPT_METRICS_LISTEN")]
    pub metrics_listen: Option<SocketAddr>,
    /// Log as JSON lines instead of text.
    #[arg(long, env = "ROBOPT_LOG_JSON")]
    pub log_json: bool,
}

/// What the flags opened: the store and every listener, bound (so port 0 has become a port)
/// but not yet served. Hand it to [`Opened::serve`].
pub struct Opened {
    /// The server configuration the flags give.
    pub config: ServerConfig,
    /// The opened store.
    pub store: Store,
    /// The gRPC listener.
    pub listener: TcpListener,
    /// The HTTP endpoints' listeners.
    pub endpoints: Endpoints,
}

impl ServerFlags {
    /// The configuration these flags give, reading the token and TLS files they name.
    pub fn config(&self) -> anyhow::Result<ServerConfig> {
        let auth_token = match &self.auth_token_file {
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
        let tls = match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => Some((
                std::fs::read(cert).with_context(|| format!("reading --tls-cert {}", cert.display()))?,
                std::fs::read(key).with_context(|| format!("reading --tls-key {}", key.display()))?,
            )),
            _ => None,
        };
        let mut config = ServerConfig {
            auth_token,
            tls,
            max_message_bytes: self.max_message_bytes,
            request_timeout: Duration::from_secs(self.request_timeout_seconds),
            limits: Limits {
                max_suggest_count: self.max_suggest_count,
                max_studies: self.max_studies,
                max_trials_per_study: self.max_trials_per_study,
                model_cache_bytes: self.model_cache_mib.saturating_mul(1 << 20),
                ..Limits::default()
            },
            ..ServerConfig::default()
        };
        if let Some(threads) = self.cpu_threads {
            config.cpu_threads = threads;
        }
        Ok(config)
    }

    /// Reads the configuration, opens the store and binds every listener, in that order, so
    /// a bad file or directory fails before any port is announced.
    pub async fn open(&self) -> anyhow::Result<Opened> {
        let config = self.config()?;
        let store = match &self.database {
            Some(url) => Store::open_postgres(url, self.database_connections)
                .await
                // The URL may hold a password: name the flag, not its value.
                .context("opening the PostgreSQL store given by --database")?,
            None => Store::open(&self.data_dir)
                .with_context(|| format!("opening the store in --data-dir {}", self.data_dir.display()))?,
        };
        let listener = TcpListener::bind(self.listen)
            .await
            .with_context(|| format!("binding --listen {}", self.listen))?;
        let endpoints = Endpoints {
            dashboard: bind(self.dashboard_listen, "--dashboard-listen").await?,
            metrics: bind(self.metrics_listen, "--metrics-listen").await?,
        };
        Ok(Opened { config, store, listener, endpoints })
    }
}

impl Opened {
    /// Runs the server ([`crate::serve`]) until `shutdown` completes.
    pub async fn serve(self, shutdown: impl std::future::Future<Output = ()> + Send) -> anyhow::Result<()> {
        crate::serve(self.listener, self.endpoints, self.store, self.config, shutdown).await
    }
}

/// Binds an HTTP endpoint's address, if given.
async fn bind(address: Option<SocketAddr>, flag: &str) -> anyhow::Result<Option<TcpListener>> {
    let Some(address) = address else { return Ok(None) };
    Ok(Some(TcpListener::bind(address).await.with_context(|| format!("binding {flag} {address}"))?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn flags_become_the_limits_and_threads_they_name() {
        let flags = ServerFlags::try_parse_from([
            "robopt-server",
            "--max-suggest-count",
            "7",
            "--cpu-threads",
            "3",
            "--model-cache-mib",
            "1",
            "--request-timeout-seconds",
            "9",
        ])
        .expect("valid flags");
        let config = flags.config().expect("no files to read");
        assert_eq!(config.limits.max_suggest_count, 7);
        assert_eq!(config.cpu_threads, 3);
        assert_eq!(config.limits.model_cache_bytes, 1 << 20);
        assert_eq!(config.request_timeout, Duration::from_secs(9));
        assert!(config.auth_token.is_none() && config.tls.is_none());
    }

    #[test]
    fn an_empty_token_file_is_refused_with_its_flag() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("token");
        std::fs::write(&path, "  \n").expect("write");
        let flags = ServerFlags::try_parse_from([
            "robopt-server",
            "--auth-token-file",
            path.to_str().expect("utf-8"),
        ])
        .expect("valid flags");
        let error = flags.config().expect_err("empty token").to_string();
        assert!(error.contains("--auth-token-file") && error.contains("empty"), "{error}");
    }
}
