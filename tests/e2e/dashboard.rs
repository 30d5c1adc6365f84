//! The web dashboard in a real browser: headless Chromium loads the page of a running
//! server (with a bearer token) holding a live study, and the rendered DOM shows the study,
//! every trial, the plots and the worker holding a lease; a screenshot is saved. The JSON
//! API refuses a request without the token and follows new reports.

use crate::support::*;
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_client::OptimizerClient;
use std::path::{Path, PathBuf};
use std::process::Command;
use tonic::transport::Channel;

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

    // Workers keep reporting: the API (and so the next refresh) follows.
    run_trials(&mut client, "w2", 5).await;
    let (_, body) = http_get(&dashboard, "/api/studies/dash", Some(TOKEN));
    assert_eq!(body.matches("\"state\":\"COMPLETED\"").count(), 17);
    let dom = headless(&url, profile.path(), &["--dump-dom"]);
    assert_eq!(dom.matches("data-trial=").count(), 18);

    // Without the token the page says what is missing instead of showing data.
    let other_profile = tempfile::tempdir().expect("profile dir");
    let dom = headless(&format!("http://{dashboard}/"), other_profile.path(), &["--dump-dom"]);
    assert!(dom.contains("401") && !dom.contains("data-trial="), "{dom}");

    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    headless(&url, profile.path(), &["--window-size=1280,1400", &format!("--screenshot={}", shot.display())]);
    let bytes = std::fs::metadata(&shot).expect("screenshot written").len();
    assert!(bytes > 20_000, "a screenshot of a rendered page, not a blank one: {bytes} bytes");
}
