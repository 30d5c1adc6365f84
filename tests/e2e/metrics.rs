//! Operability: Prometheus metrics count what clients saw (calls by method and code,
//! latency, fits) and the store's contents; every server flag can come from a ROBOPT_*
//! environment variable.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

/// The value of the sample `name{labels}` in a text exposition (labels as printed).
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines().find_map(|line| line.strip_prefix(series)?.trim().parse().ok())
}

#[tokio::test]
async fn metrics_count_calls_by_method_and_code_fits_and_the_store() {
    let (server, _dir) = start_server_process(&["--metrics-listen", "127.0.0.1:0"]);
    let metrics = server.metrics.clone().expect("metrics address");
    let mut c = server.client().await;
    create(&mut c, sobol_spec("plain")).await;
    let model = spec("model", pb::Strategy::UboBoltz, vec![double("x", 0.0, 1.0)]);
    create(&mut c, model).await;
    for study in ["plain", "model"] {
        for _ in 0..7 {
            let trial = suggest(&mut c, study, "w", 1).await.remove(0);
            report(&mut c, study, trial.id, bowl(&trial)).await.expect("report");
        }
    }
    suggest(&mut c, "plain", "w", 1).await; // one PENDING
    let missing = c.get_study(pb::GetStudyRequest { name: "nope".into() }).await;
    assert_eq!(missing.expect_err("not found").code(), tonic::Code::NotFound);
    c.get_recommendation(pb::GetRecommendationRequest { study: "model".into() })
        .await
        .expect("recommendation");

    let (status, text) = http_get(&metrics, "/metrics", None);
    assert_eq!(status, 200);
    let count = |series: &str| sample(&text, series).unwrap_or_else(|| panic!("no {series} in\n{text}"));
    assert_eq!(count("robopt_rpc_requests_total{code=\"OK\",method=\"Suggest\"}"), 15.0);
    assert_eq!(count("robopt_rpc_requests_total{code=\"OK\",method=\"Report\"}"), 14.0);
    assert_eq!(count("robopt_rpc_requests_total{code=\"NotFound\",method=\"GetStudy\"}"), 1.0);
    assert_eq!(count("robopt_rpc_duration_seconds_count{method=\"Report\"}"), 14.0);
    assert!(count("robopt_fits_total{result=\"ok\"}") >= 1.0, "the UBO_BOLTZ study was fitted");
    assert!(count("robopt_fit_duration_seconds_count{strategy=\"UBO_BOLTZ\"}") >= 1.0);
    assert_eq!(count("robopt_trials{state=\"COMPLETED\"}"), 14.0);
    assert_eq!(count("robopt_trials{state=\"PENDING\"}"), 1.0);
    assert_eq!(count("robopt_trials{state=\"FAILED_OR_STALE\"}"), 0.0);
    assert_eq!(count("robopt_store{quantity=\"studies\"}"), 2.0);
    assert!(count("robopt_store{quantity=\"size_on_disk_bytes\"}") > 0.0);
}

#[test]
fn every_server_flag_can_come_from_the_environment() {
    let dir = tempfile::tempdir().expect("tempdir");
    let child = Command::new(bin("robopt-server"))
        .env("ROBOPT_LISTEN", "127.0.0.1:0")
        .env("ROBOPT_DATA_DIR", dir.path())
        .env("ROBOPT_DASHBOARD_LISTEN", "127.0.0.1:0")
        .env("ROBOPT_MAX_SUGGEST_COUNT", "oops")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn robopt-server");
    // A bad value from the environment is refused like a bad flag, naming the variable.
    let output = child.wait_with_output().expect("wait");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("oops") && stderr.contains("max-suggest-count"), "{stderr}");

    let mut child = Command::new(bin("robopt-server"))
        .env("ROBOPT_LISTEN", "127.0.0.1:0")
        .env("ROBOPT_DATA_DIR", dir.path())
        .env("ROBOPT_DASHBOARD_LISTEN", "127.0.0.1:0")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn robopt-server");
    let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
    let mut lines = [String::new(), String::new()];
    for line in &mut lines {
        stdout.read_line(line).expect("read");
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(lines[0].starts_with("listening on 127.0.0.1:"), "{lines:?}");
    assert!(lines[1].starts_with("dashboard on http://127.0.0.1:"), "{lines:?}");
    assert!(
        std::fs::read_dir(dir.path()).expect("data dir").next().is_some(),
        "the store opened in ROBOPT_DATA_DIR"
    );
}
