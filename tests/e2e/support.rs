//! Shared machinery of the end-to-end tests: a real server on an ephemeral port with a
//! temporary data directory, and helpers to build studies.
//!
//! Two kinds of server, with the same flags:
//! - [`start_server`]: in this process, on its own thread and runtime, configured by the
//!   library's own flag parser (`robopt_server::flags`). `cargo test` needs nothing built
//!   beforehand for the tests that use it.
//! - [`ServerProcess`]: the `robopt-server` binary, for tests that kill, signal or restart the
//!   process, read what it prints, or count process-global metrics.
//!
//! Both keep their studies where [`store_flags`] says: in the data directory (sled), or, with
//! `ROBOPT_E2E_BACKEND=postgres`, in a fresh PostgreSQL database on the server
//! `ROBOPT_TEST_POSTGRES` names — one per data directory, so a server restarted on the same
//! directory finds its studies again. scripts/test.sh runs the suite both ways.

use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use tonic::transport::Channel;

/// Path of a workspace binary built next to this test binary.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    // target/<profile>/deps/e2e-<hash> → target/<profile>/<name>
    let dir = exe.parent().and_then(Path::parent).expect("target profile dir");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not found: build the binaries first with `cargo build --workspace --bins` in the same profile (scripts/test.sh does)",
        path.display()
    );
    path
}

/// Whether this run of the suite keeps studies in PostgreSQL (`ROBOPT_E2E_BACKEND=postgres`)
/// rather than sled (unset, or `sled`).
pub fn on_postgres() -> bool {
    match std::env::var("ROBOPT_E2E_BACKEND").as_deref() {
        Ok("postgres") => true,
        Ok("sled") | Err(_) => false,
        Ok(other) => panic!("ROBOPT_E2E_BACKEND={other:?}: use sled or postgres"),
    }
}

/// The `robopt-server` flags that put a server's studies in `data_dir`'s store: `--data-dir`,
/// plus `--database` on PostgreSQL. The database is created on first use and its URL kept
/// in the directory, so every server started on `data_dir` shares it.
pub fn store_flags(data_dir: &Path) -> Vec<String> {
    let mut flags = vec!["--data-dir".to_string(), data_dir.to_str().expect("a UTF-8 data directory").into()];
    if on_postgres() {
        flags.extend(["--database".to_string(), database_of(data_dir)]);
    }
    flags
}

fn database_of(data_dir: &Path) -> String {
    let remembered = data_dir.join("postgres-url");
    if let Ok(url) = std::fs::read_to_string(&remembered) {
        return url;
    }
    let admin = std::env::var(robopt_server::testing::TEST_POSTGRES_VAR)
        .expect("ROBOPT_E2E_BACKEND=postgres needs ROBOPT_TEST_POSTGRES (scripts/test.sh sets both)");
    // On a thread of its own: callers may be inside a runtime already.
    let url = std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a runtime");
        runtime.block_on(robopt_server::testing::fresh_database(&admin))
    })
    .join()
    .expect("the database thread")
    .expect("create a test database");
    std::fs::create_dir_all(data_dir).expect("the data directory");
    std::fs::write(&remembered, &url).expect("remember the database");
    url
}

/// A running server process. Killed (SIGKILL) when dropped.
pub struct ServerProcess {
    pub child: Child,
    pub addr: String,
    /// The metrics endpoint's `host:port`, when started with `--metrics-listen`.
    pub metrics: Option<String>,
}

impl ServerProcess {
    /// Starts `robopt-server` on 127.0.0.1:0 with `data_dir` and extra flags, and waits for
    /// its `listening on` line.
    pub fn start_in(data_dir: &Path, extra: &[&str]) -> Self {
        Self::start_with(&store_flags(data_dir), extra)
    }

    /// Starts `robopt-server` on 127.0.0.1:0 with the store `store` names (`--data-dir`,
    /// `--database`) and extra flags, and waits for its `listening on` line.
    pub fn start_with(store: &[String], extra: &[&str]) -> Self {
        let mut child = Command::new(bin("robopt-server"))
            .arg("--listen")
            .arg("127.0.0.1:0")
            .args(store)
            .args(extra)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn robopt-server");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read listening line");
        let addr = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("unexpected first line from the server: {line:?}"))
            .to_string();
        // The HTTP endpoints' lines follow, in this order, for the flags given.
        let mut endpoint = |flag: &str, prefix: &str, suffix: &str| {
            extra.contains(&flag).then(|| {
                let mut line = String::new();
                stdout.read_line(&mut line).expect("read an endpoint line");
                line.trim()
                    .strip_prefix(prefix)
                    .and_then(|rest| rest.strip_suffix(suffix))
                    .unwrap_or_else(|| panic!("expected {prefix}…{suffix} from the server, got {line:?}"))
                    .to_string()
            })
        };
        // The dashboard's line comes first; in-process tests read the dashboard.
        let _dashboard = endpoint("--dashboard-listen", "dashboard on http://", "/");
        let metrics = endpoint("--metrics-listen", "metrics on http://", "/metrics");
        Self { child, addr, metrics }
    }

    /// The server's URL for tonic clients.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A connected client.
    pub async fn client(&self) -> OptimizerClient<Channel> {
        connect(&self.url()).await
    }

    /// Sends a signal by name (`KILL`, `TERM`, `INT`) and waits for the exit status.
    pub fn signal_and_wait(&mut self, signal: &str) -> std::process::ExitStatus {
        let status = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("run kill");
        assert!(status.success(), "kill -{signal} failed");
        self.child.wait().expect("wait for server")
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A server running in this process on its own thread and multi-threaded runtime (so tests
/// that block, e.g. on a child process, cannot starve it). Shut down gracefully — in-flight
/// calls finished, the store flushed — when dropped.
pub struct InProcessServer {
    pub addr: String,
    /// The dashboard's `host:port`, when started with `--dashboard-listen`.
    pub dashboard: Option<String>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl InProcessServer {
    /// Starts a server on 127.0.0.1:0 with `data_dir` and extra `robopt-server` flags; returns
    /// once it is bound.
    pub fn start_in(data_dir: &Path, extra: &[&str]) -> Self {
        use clap::Parser;
        let store = store_flags(data_dir);
        let mut args = vec!["robopt-server", "--listen", "127.0.0.1:0"];
        args.extend(store.iter().map(String::as_str));
        args.extend_from_slice(extra);
        let flags = robopt_server::flags::ServerFlags::try_parse_from(&args)
            .unwrap_or_else(|error| panic!("bad server flags {extra:?}: {error}"));
        let (bound_tx, bound_rx) = std::sync::mpsc::channel();
        let (shutdown, shutdown_rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("a server runtime");
            runtime.block_on(async move {
                let opened = flags.open().await.expect("open the store and bind the listeners");
                let addr = opened.listener.local_addr().expect("bound address").to_string();
                let dashboard =
                    opened.endpoints.dashboard.as_ref().map(|l| l.local_addr().expect("bound").to_string());
                bound_tx.send((addr, dashboard)).expect("the test waits for the address");
                opened
                    .serve(async {
                        let _ = shutdown_rx.await;
                    })
                    .await
                    .expect("the server runs until shut down");
            });
            // Like `robopt-server`: a fit still running after the flush is not waited for.
            runtime.shutdown_timeout(Duration::from_millis(200));
        });
        let (addr, dashboard) = bound_rx.recv().expect("the server thread binds or panics");
        Self { addr, dashboard, shutdown: Some(shutdown), thread: Some(thread) }
    }

    /// The server's URL for tonic clients.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A connected client.
    pub async fn client(&self) -> OptimizerClient<Channel> {
        connect(&self.url()).await
    }
}

impl Drop for InProcessServer {
    fn drop(&mut self) {
        if let Some(shutdown) = self.shutdown.take() {
            let _ = shutdown.send(());
        }
        if let Some(thread) = self.thread.take() {
            // A panic on the server thread fails the test that owned it, unless it is already
            // failing.
            if thread.join().is_err() && !std::thread::panicking() {
                panic!("the in-process server panicked");
            }
        }
    }
}

/// The trial ids of a worker log's "reported value" lines (acknowledged reports), in order.
pub fn acknowledged_ids(log: &str) -> Vec<u64> {
    log.lines()
        .filter(|line| line.contains("reported value"))
        .filter_map(|line| {
            let rest = &line[line.find("trial_id=")? + "trial_id=".len()..];
            rest.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
        })
        .collect()
}

/// One plain HTTP/1.1 GET: the status code and the body.
pub fn http_get(addr: &str, path: &str, token: Option<&str>) -> (u16, String) {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).expect("connect over HTTP");
    let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Connection: close\r\n\r\n").expect("send");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read");
    let status = response.split(' ').nth(1).and_then(|code| code.parse().ok()).expect("status line");
    let body = response.split_once("\r\n\r\n").map(|(_, body)| body.to_string()).unwrap_or_default();
    (status, body)
}

/// An in-process server on a fresh temporary data directory (kept alive by the returned
/// guard), with extra `robopt-server` flags.
pub fn start_server(extra: &[&str]) -> (InProcessServer, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("tempdir");
    (InProcessServer::start_in(dir.path(), extra), dir)
}

/// The `robopt-server` binary on a fresh temporary data directory.
pub fn start_server_process(extra: &[&str]) -> (ServerProcess, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("tempdir");
    (ServerProcess::start_in(dir.path(), extra), dir)
}

/// Polls `check` until it gives a value, failing the test with `what` after `timeout`: waits
/// for a server's background work (a lease running out, a study getting going) without
/// sleeping a guessed time, which a loaded machine would turn into a failure.
pub async fn poll_until<T>(what: &str, timeout: Duration, mut check: impl AsyncFnMut() -> Option<T>) -> T {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if let Some(value) = check().await {
            return value;
        }
        assert!(std::time::Instant::now() < deadline, "timed out after {timeout:?} waiting for {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Connects, retrying briefly while the server finishes starting.
pub async fn connect(url: &str) -> OptimizerClient<Channel> {
    // A deadline rather than a count of tries: a loaded CI machine may start a server slowly.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    loop {
        let err = match OptimizerClient::connect(url.to_string()).await {
            Ok(client) => return client,
            Err(err) => err,
        };
        assert!(std::time::Instant::now() < deadline, "cannot connect to {url}: {err:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A double parameter in [min, max].
pub fn double(name: &str, min: f64, max: f64) -> pb::ParameterSpec {
    pb::ParameterSpec {
        name: name.into(),
        kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
            min,
            max,
            scale: pb::Scale::Linear as i32,
        })),
    }
}

/// A study spec with the given strategy over `parameters`.
pub fn spec(name: &str, strategy: pb::Strategy, parameters: Vec<pb::ParameterSpec>) -> pb::StudySpec {
    pb::StudySpec {
        name: name.into(),
        parameters,
        goal: pb::Goal::Minimize as i32,
        algorithm: Some(pb::AlgorithmConfig { strategy: strategy as i32, ..Default::default() }),
        lease_seconds: None,
    }
}

/// A 2-D SOBOL study named `name`.
pub fn sobol_spec(name: &str) -> pb::StudySpec {
    spec(name, pb::Strategy::Sobol, vec![double("x", -1.0, 1.0), double("y", 0.0, 2.0)])
}

/// Creates a study and returns it.
pub async fn create(client: &mut OptimizerClient<Channel>, spec: pb::StudySpec) -> pb::Study {
    client.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await.expect("create study").into_inner()
}

/// Leases `count` trials to `worker`.
pub async fn suggest(
    client: &mut OptimizerClient<Channel>,
    study: &str,
    worker: &str,
    count: u32,
) -> Vec<pb::Trial> {
    client
        .suggest(pb::SuggestRequest { study: study.into(), worker_id: worker.into(), count })
        .await
        .expect("suggest")
        .into_inner()
        .trials
}

/// Reports a value.
pub async fn report(
    client: &mut OptimizerClient<Channel>,
    study: &str,
    trial_id: u64,
    value: f64,
) -> Result<pb::Trial, tonic::Status> {
    client
        .report(pb::ReportRequest {
            study: study.into(),
            trial_id,
            outcome: Some(pb::report_request::Outcome::Value(value)),
            ..Default::default()
        })
        .await
        .map(tonic::Response::into_inner)
}

/// Every trial of a study, following pages.
pub async fn all_trials(
    client: &mut OptimizerClient<Channel>,
    study: &str,
    states: &[pb::TrialState],
) -> Vec<pb::Trial> {
    let mut trials = Vec::new();
    let mut page_token = String::new();
    loop {
        let page = client
            .list_trials(pb::ListTrialsRequest {
                study: study.into(),
                states: states.iter().map(|s| *s as i32).collect(),
                page_size: 1000,
                page_token,
            })
            .await
            .expect("list trials")
            .into_inner();
        trials.extend(page.trials);
        if page.next_page_token.is_empty() {
            return trials;
        }
        page_token = page.next_page_token;
    }
}

/// A simple objective: a quadratic bowl.
pub fn bowl(trial: &pb::Trial) -> f64 {
    trial.parameters.values().map(|v| (v - 0.3) * (v - 0.3)).sum()
}
