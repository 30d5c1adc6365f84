//! The web dashboard in a real browser: headless Chromium loads the page of a running
//! server (with a bearer token) holding a live study, and the rendered DOM shows the study,
//! every trial, the plots and the worker holding a lease; a screenshot is saved. The JSON
//! API refuses a request without the token. A second test drives one open page over the
//! DevTools protocol and watches it follow new reports, and the server's ĝ history, without
//! a reload.

use crate::support::*;
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

const TOKEN: &str = "dashboard-test-token";

fn authed<T>(message: T) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.metadata_mut().insert("authorization", format!("Bearer {TOKEN}").parse().expect("ascii"));
    request
}

fn chromium() -> PathBuf {
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        if let Ok(output) = Command::new("sh").arg("-c").arg(format!("command -v {name}")).output() {
            let path = String::from_utf8_lossy(&output.stdout).trim().to_string();
            if output.status.success() && !path.is_empty() {
                return PathBuf::from(path);
            }
        }
    }
    panic!("no chromium on PATH: install Debian's `chromium` package (scripts/test.sh does)");
}

/// Runs headless Chromium on `url` with `args` (e.g. `--dump-dom`), returning stdout.
fn headless(url: &str, profile: &Path, args: &[&str]) -> String {
    let output = Command::new(chromium())
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--hide-scrollbars"])
        .arg(format!("--user-data-dir={}", profile.display()))
        // Virtual time: the page's fetches and first refreshes run to completion.
        .arg("--virtual-time-budget=5000")
        .args(args)
        .arg(url)
        .output()
        .expect("run chromium");
    assert!(output.status.success(), "chromium failed: {}", String::from_utf8_lossy(&output.stderr));
    String::from_utf8_lossy(&output.stdout).into_owned()
}

async fn run_trials(client: &mut OptimizerClient<Channel>, worker: &str, count: usize) {
    for _ in 0..count {
        let request = pb::SuggestRequest { study: "dash".into(), worker_id: worker.into(), count: 1 };
        let trial = client.suggest(authed(request)).await.expect("suggest").into_inner().trials.remove(0);
        let x = trial.parameters["x"];
        let value = (x - 0.3).powi(2) + if trial.categories["gait"] == "trot" { 0.0 } else { 0.5 };
        let report = pb::ReportRequest {
            study: "dash".into(),
            trial_id: trial.id,
            outcome: Some(pb::report_request::Outcome::Value(value)),
            ..Default::default()
        };
        client.report(authed(report)).await.expect("report");
    }
}

#[tokio::test]
async fn headless_chromium_renders_a_live_study_behind_the_token() {
    let dir = tempfile::tempdir().expect("tempdir");
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, TOKEN).expect("write token");
    let data = dir.path().join("data");
    let server = InProcessServer::start_in(
        &data,
        &["--auth-token-file", token_file.to_str().expect("utf-8"), "--dashboard-listen", "127.0.0.1:0"],
    );
    let dashboard = server.dashboard.clone().expect("dashboard address");
    let mut client = server.client().await;
    let gait = pb::ParameterSpec {
        name: "gait".into(),
        kind: Some(pb::parameter_spec::Kind::Categorical(pb::CategoricalSpec {
            values: vec!["walk".into(), "trot".into()],
        })),
    };
    let spec = spec("dash", pb::Strategy::Sobol, vec![double("x", 0.0, 1.0), gait]);
    client.create_study(authed(pb::CreateStudyRequest { spec: Some(spec) })).await.expect("create");
    run_trials(&mut client, "w1", 12).await;
    // One trial leased and not yet reported: the workers table shows its lease.
    let pending = pb::SuggestRequest { study: "dash".into(), worker_id: "robot-7".into(), count: 1 };
    client.suggest(authed(pending)).await.expect("suggest");

    let (status, _) = http_get(&dashboard, "/api/studies", None);
    assert_eq!(status, 401, "the API wants the token");
    let (status, body) = http_get(&dashboard, "/api/studies/dash", Some(TOKEN));
    assert_eq!(status, 200, "{body}");
    assert_eq!(body.matches("\"state\":\"COMPLETED\"").count(), 12, "{body}");
    let (status, page) = http_get(&dashboard, "/", None);
    assert_eq!(status, 200);
    assert!(page.contains("<title>robopt dashboard</title>"));

    let url = format!("http://{dashboard}/#token={TOKEN}&study=dash");
    let profile = tempfile::tempdir().expect("profile dir");
    let dom = headless(&url, profile.path(), &["--dump-dom"]);
    assert!(dom.contains("data-study=\"dash\""), "the studies table lists the study:\n{dom}");
    assert!(dom.contains("<td>ACTIVE</td>"), "with its state");
    assert_eq!(dom.matches("data-trial=").count(), 13, "a row per trial:\n{dom}");
    assert!(dom.contains("robot-7"), "the worker holding a lease is listed");
    assert!(dom.contains("state-PENDING") && dom.contains("state-COMPLETED"));
    assert!(dom.contains("trot") && dom.contains("walk"), "categorical values are shown by name");
    assert!(dom.matches("<circle").count() >= 3 * 12, "convergence and two scatter plots");
    assert!(dom.contains("live · refreshed"), "the page fetched its data without an error");

    // Without the token the page says what is missing instead of showing data.
    let other_profile = tempfile::tempdir().expect("profile dir");
    let dom = headless(&format!("http://{dashboard}/"), other_profile.path(), &["--dump-dom"]);
    assert!(dom.contains("401") && !dom.contains("data-trial="), "{dom}");

    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    headless(&url, profile.path(), &["--window-size=1280,1400", &format!("--screenshot={}", shot.display())]);
    let bytes = std::fs::metadata(&shot).expect("screenshot written").len();
    assert!(bytes > 20_000, "a screenshot of a rendered page, not a blank one: {bytes} bytes");
}

/// Headless Chromium with one page, driven over the DevTools protocol (a WebSocket): the
/// test evaluates JavaScript in the open page while the server changes under it.
struct Browser {
    child: Child,
    socket: WebSocket<MaybeTlsStream<TcpStream>>,
    session: String,
    next_id: u64,
    _profile: tempfile::TempDir,
}

impl Browser {
    /// Opens `url` in a new headless browser.
    fn open(url: &str) -> Self {
        let profile = tempfile::tempdir().expect("profile dir");
        let mut child = Command::new(chromium())
            .args(["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("--remote-debugging-port=0")
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start chromium");
        let mut stderr = BufReader::new(child.stderr.take().expect("stderr"));
        let mut endpoint = None;
        let mut seen = String::new();
        while endpoint.is_none() {
            let mut line = String::new();
            if stderr.read_line(&mut line).expect("read chromium's stderr") == 0 {
                panic!("chromium exited before it listened for DevTools:\n{seen}");
            }
            endpoint = line.trim().strip_prefix("DevTools listening on ").map(str::to_string);
            seen.push_str(&line);
        }
        // Keep draining, so a chatty browser never blocks on a full pipe.
        std::thread::spawn(move || std::io::copy(&mut stderr, &mut std::io::sink()));
        let endpoint = endpoint.expect("the DevTools address");
        let (socket, _) = tungstenite::connect(endpoint.as_str()).expect("connect to DevTools");
        let mut browser = Self { child, socket, session: String::new(), next_id: 0, _profile: profile };
        let target = browser.call(None, "Target.createTarget", json!({ "url": url }))["targetId"].clone();
        let attached =
            browser.call(None, "Target.attachToTarget", json!({ "targetId": target, "flatten": true }));
        browser.session = attached["sessionId"].as_str().expect("a session id").to_string();
        browser
    }

    /// One DevTools command (on the page's session when `session` is given); its result.
    fn call(&mut self, session: Option<&str>, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let mut command = json!({ "id": id, "method": method, "params": params });
        if let Some(session) = session {
            command["sessionId"] = json!(session);
        }
        self.socket.send(Message::text(command.to_string())).expect("send a DevTools command");
        loop {
            let Message::Text(text) = self.socket.read().expect("read from DevTools") else { continue };
            let reply: Value = serde_json::from_str(&text).expect("DevTools sends JSON");
            // Events (no id) and other replies are not ours.
            if reply["id"] == json!(id) {
                assert!(reply.get("error").is_none(), "{method} failed: {reply}");
                return reply["result"].clone();
            }
        }
    }

    /// The value of a JavaScript expression in the page.
    fn eval(&mut self, expression: &str) -> Value {
        let session = self.session.clone();
        let params = json!({ "expression": expression, "returnByValue": true });
        self.call(Some(&session), "Runtime.evaluate", params)["result"]["value"].clone()
    }

    /// Polls `expression` until it is `true`; panics with `what` and `report`'s value after a
    /// minute.
    fn wait_until(&mut self, what: &str, expression: &str, report: &str) {
        let start = Instant::now();
        while self.eval(expression) != json!(true) {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "timed out waiting for {what}: {}",
                self.eval(report)
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs `count` trials of a 1-D bowl on study `study`.
async fn bowl_trials(client: &mut OptimizerClient<Channel>, study: &str, count: usize) {
    for _ in 0..count {
        let trial = suggest(client, study, "w", 1).await.remove(0);
        report(client, study, trial.id, bowl(&trial)).await.expect("report");
    }
}

#[tokio::test]
async fn one_open_page_follows_new_reports_and_the_servers_recommendation_history() {
    let (server, _dir) = start_server(&["--dashboard-listen", "127.0.0.1:0"]);
    let dashboard = server.dashboard.clone().expect("dashboard address");
    let mut client = server.client().await;
    let mut study = spec("live", pb::Strategy::UboBoltz, vec![double("x", 0.0, 1.0)]);
    if let Some(algorithm) = study.algorithm.as_mut() {
        algorithm.initial_trials = Some(4);
        algorithm.input_noise = vec![0.02];
    }
    create(&mut client, study).await;
    bowl_trials(&mut client, "live", 8).await;

    let mut browser = Browser::open(&format!("http://{dashboard}/#study=live"));
    let rows = "document.querySelectorAll('[data-trial]').length";
    browser.wait_until("the first render", &format!("{rows} === 8"), rows);
    // A mark in the page's JavaScript state, which a reload would wipe.
    browser.eval("window.robopt_test_mark = 'still the same page'");
    let refreshes = "Number(document.getElementById('status').dataset.refreshes)";
    let first_refreshes = browser.eval(refreshes).as_u64().expect("a refresh count");
    let ghat_points = "Number(document.querySelector('polyline.ghat')?.dataset.points || 0)";
    browser.wait_until("ĝ from the server's history", &format!("{ghat_points} >= 1"), ghat_points);
    let first_points = browser.eval(ghat_points).as_u64().expect("a point count");

    // Workers keep reporting while the page stays open.
    bowl_trials(&mut client, "live", 5).await;
    browser.wait_until("the page to show the new trials", &format!("{rows} === 13"), rows);
    browser.wait_until("a ĝ point for the new data", &format!("{ghat_points} > {first_points}"), ghat_points);
    assert_eq!(browser.eval("window.robopt_test_mark"), json!("still the same page"), "no reload");
    // These workers report no executed parameters: the model places every trial as suggested.
    let intended =
        "[...document.querySelectorAll('#trials td')].filter(td => td.textContent === 'intended').length";
    assert_eq!(browser.eval(intended), json!(13), "a 'modelled at' cell per trial");
    let header = "[...document.querySelectorAll('#trials th')].some(th => th.textContent === 'modelled at')";
    assert_eq!(browser.eval(header), json!(true));
    assert!(browser.eval(refreshes).as_u64().expect("a refresh count") > first_refreshes);
    assert_eq!(
        browser.eval("document.getElementById('status').className"),
        json!("status"),
        "no error shown"
    );

    // The page's ĝ line is the server's history: its last snapshot comes to see all 13
    // trials (a fit's entry lands just after its answer search, so it may trail a moment).
    let start = Instant::now();
    let history = loop {
        let (status, body) = http_get(&dashboard, "/api/studies/live", None);
        assert_eq!(status, 200, "{body}");
        let data: Value = serde_json::from_str(&body).expect("JSON");
        let history = data["history"].as_array().expect("a history").clone();
        if history.last().map(|h| h[0].clone()) == Some(json!(13)) {
            break history;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no snapshot of 13 trials: {history:?}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let completed: Vec<u64> = history.iter().filter_map(|h| h[0].as_u64()).collect();
    assert!(completed.windows(2).all(|w| w[0] < w[1]), "one snapshot per fit, in order: {completed:?}");

    // The picture in docs/usage.md: a model-based study with its ĝ line.
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-live.png");
    let profile = tempfile::tempdir().expect("profile dir");
    let url = format!("http://{dashboard}/#study=live");
    headless(&url, profile.path(), &["--window-size=1280,1400", &format!("--screenshot={}", shot.display())]);
    assert!(std::fs::metadata(&shot).expect("screenshot written").len() > 20_000);
}
