//! The worker fleet end to end: real `robopt-worker` processes against a real server, with
//! native evaluators, with the MuJoCo pusher over a socket, and with a worker killed mid-study.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn unit_cube_spec(name: &str, names: &[&str], strategy: pb::Strategy) -> pb::StudySpec {
    spec(name, strategy, names.iter().map(|n| double(n, 0.0, 1.0)).collect())
}

fn worker(url: &str, study: &str, extra: &[&str]) -> Command {
    let mut command = Command::new(bin("robopt-worker"));
    command
        .arg("run")
        .arg("--server")
        .arg(url)
        .arg("--study")
        .arg(study)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    command
}

fn run_to_completion(mut command: Command, limit: Duration) {
    let mut child = command.spawn().expect("spawn robopt-worker");
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("poll worker") {
            assert!(status.success(), "worker exited with {status:?}");
            return;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("worker did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn four_concurrent_workers_complete_a_forty_trial_rover4_study() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    let mut study = unit_cube_spec("rover", &["x0", "x1", "x2", "x3"], pb::Strategy::UboBoltz);
    study.algorithm.as_mut().expect("algorithm").input_noise = vec![0.02];
    create(&mut client, study).await;
    let url = server.url();
    let command = worker(
        &url,
        "rover",
        &[
            "--evaluator",
            "rover4",
            "--concurrency",
            "4",
            "--max-trials",
            "40",
            "--input-noise",
            "0.02",
            "--seed",
            "7",
        ],
    );
    tokio::task::spawn_blocking(move || run_to_completion(command, Duration::from_secs(600)))
        .await
        .expect("join");
    let completed = all_trials(&mut client, "rover", &[pb::TrialState::Completed]).await;
    assert!(completed.len() >= 40, "only {} completed", completed.len());
    let workers: std::collections::HashSet<&str> = completed.iter().map(|t| t.worker_id.as_str()).collect();
    assert!(workers.len() >= 2, "trials came from {workers:?}");
    // Input noise: every report says what was really executed, and it differs from the intent.
    for trial in &completed {
        assert_eq!(trial.executed_parameters.len(), 4, "trial {} lacks executed parameters", trial.id);
        assert_ne!(trial.executed_parameters, trial.parameters);
    }
    let rec = client
        .get_recommendation(pb::GetRecommendationRequest { study: "rover".into() })
        .await
        .expect("recommendation")
        .into_inner();
    // The default (robust) preset answers with the least ĝ + κ·s_g, at a trial or at an
    // untried point inside that trial's noise ball (±2σ; the rover's parameters span [0, 1]),
    // and says how sure it is.
    let anchor = completed.iter().find(|t| t.id == rec.trial_id).expect("the recommendation names a trial");
    match rec.method.as_str() {
        "robust_incumbent" => assert_eq!(rec.parameters, anchor.parameters),
        "robust_model_optimum" => {
            for (name, value) in &rec.parameters {
                assert!((value - anchor.parameters[name]).abs() <= 2.0 * 0.02 + 1e-9, "{name} left the ball");
            }
        }
        other => panic!("unexpected recommendation method {other}"),
    }
    assert!(rec.robust_value.is_some_and(f64::is_finite));
    assert!(rec.robust_std_dev.is_some_and(|s| s.is_finite() && s >= 0.0));
}

/// Starts the MuJoCo pusher on an ephemeral port; returns the process and its address.
fn start_pusher() -> (Child, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../evaluators/mujoco/pusher.py");
    let mut child = Command::new("python3")
        .arg(script)
        .args(["--variant", "push3", "--host", "127.0.0.1", "--port", "0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start pusher.py (pip install -r evaluators/mujoco/requirements.txt)");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("read");
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .unwrap_or_else(|| panic!("pusher said {line:?}"))
        .to_string();
    (child, addr)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_mujoco_pusher_over_a_socket_completes_a_twenty_trial_study() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    let study = spec(
        "mujoco",
        pb::Strategy::UboBoltz,
        vec![double("rx", -5.0, 5.0), double("ry", -5.0, 5.0), double("t_r", 1.0, 30.0)],
    );
    create(&mut client, study).await;
    let (mut pusher, addr) = start_pusher();
    let command = worker(
        &server.url(),
        "mujoco",
        &["--evaluator", "socket", "--socket", &addr, "--concurrency", "2", "--max-trials", "20"],
    );
    let result =
        tokio::task::spawn_blocking(move || run_to_completion(command, Duration::from_secs(600))).await;
    let _ = pusher.kill();
    let _ = pusher.wait();
    result.expect("worker finished");
    let completed = all_trials(&mut client, "mujoco", &[pb::TrialState::Completed]).await;
    assert!(completed.len() >= 20, "only {} completed", completed.len());
    assert!(completed.iter().all(|t| t.value.is_some_and(|v| v.is_finite() && v >= 0.0)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_workers_trial_stays_pending_until_its_lease_expires_and_another_worker_finishes() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    let mut study = unit_cube_spec("orphan", &["x0", "x1", "x2", "x3"], pb::Strategy::Sobol);
    study.lease_seconds = Some(3);
    create(&mut client, study).await;

    // A socket objective that accepts requests and never answers: the worker is stuck
    // mid-evaluation, holding its trial, when it is killed.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let silent_addr = silent.local_addr().expect("addr").to_string();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for stream in silent.incoming().flatten() {
            held.push(stream);
        }
    });
    let dir = tempfile::tempdir().expect("tempdir");
    let space = dir.path().join("space.json");
    std::fs::write(
        &space,
        r#"{"name":"silent","dim":4,"lower":[0,0,0,0],"upper":[1,1,1,1],"names":["x0","x1","x2","x3"],"goal":"minimize"}"#,
    )
    .expect("write space");
    let mut stuck = worker(
        &server.url(),
        "orphan",
        &[
            "--evaluator",
            "socket",
            "--socket",
            &silent_addr,
            "--socket-spec",
            space.to_str().expect("utf-8"),
            "--worker-id-prefix",
            "doomed",
        ],
    )
    .spawn()
    .expect("spawn worker");
    let held = poll_until("the worker to take a trial", Duration::from_secs(60), async || {
        let pending = all_trials(&mut client, "orphan", &[pb::TrialState::Pending]).await;
        (!pending.is_empty()).then_some(pending)
    })
    .await;
    let status = Command::new("kill").arg("-KILL").arg(stuck.id().to_string()).status().expect("kill");
    assert!(status.success());
    let _ = stuck.wait();
    // Still PENDING right after the kill: the lease, not the connection, decides.
    let pending = all_trials(&mut client, "orphan", &[pb::TrialState::Pending]).await;
    assert_eq!(
        pending.iter().map(|t| t.id).collect::<Vec<_>>(),
        held.iter().map(|t| t.id).collect::<Vec<_>>()
    );
    // Stale once the lease (3 s from the last heartbeat before the kill) runs out.
    poll_until("the lease to run out", Duration::from_secs(60), async || {
        let stale = all_trials(&mut client, "orphan", &[pb::TrialState::Stale]).await;
        (stale.len() == held.len()).then_some(())
    })
    .await;

    let command = worker(
        &server.url(),
        "orphan",
        &["--evaluator", "rover4", "--concurrency", "2", "--max-trials", "12"],
    );
    tokio::task::spawn_blocking(move || run_to_completion(command, Duration::from_secs(300)))
        .await
        .expect("join");
    let completed = all_trials(&mut client, "orphan", &[pb::TrialState::Completed]).await;
    assert!(completed.len() >= 12);
    assert!(completed.iter().all(|t| !t.worker_id.starts_with("doomed")));
}

/// The soak of the service issue, short enough for CI: 64 pull loops on one BACKGROUND
/// UBO_BOLTZ study (rkhs, 1-D), where Suggests, Reports and background refits overlap all
/// the time. Every trial must be accounted for: exactly the budget COMPLETED, none FAILED or
/// STALE, no trial reported twice, and the worker exits cleanly (it retries transient
/// errors, so a server error would show up as a missing or failed trial).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixty_four_loops_on_one_background_ubo_boltz_study_lose_nothing() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    let mut study = unit_cube_spec("soak", &["x"], pb::Strategy::UboBoltz);
    let algorithm = study.algorithm.as_mut().expect("algorithm");
    algorithm.input_noise = vec![0.02];
    algorithm.refit_mode = pb::RefitMode::Background as i32;
    create(&mut client, study).await;
    let command = worker(
        &server.url(),
        "soak",
        &[
            "--evaluator",
            "rkhs",
            "--concurrency",
            "64",
            "--max-trials",
            "240",
            "--input-noise",
            "0.02",
            "--seed",
            "3",
        ],
    );
    tokio::task::spawn_blocking(move || run_to_completion(command, Duration::from_secs(600)))
        .await
        .expect("join");
    let all = all_trials(&mut client, "soak", &[]).await;
    let completed: Vec<&pb::Trial> =
        all.iter().filter(|t| t.state == pb::TrialState::Completed as i32).collect();
    assert_eq!(completed.len(), 240, "exactly the budget completed");
    for trial in &all {
        assert!(
            trial.state == pb::TrialState::Completed as i32 || trial.state == pb::TrialState::Pending as i32,
            "trial {} is {:?}",
            trial.id,
            pb::TrialState::try_from(trial.state)
        );
    }
    let pending = all.len() - completed.len();
    assert!(pending <= 64, "{pending} trials left pending by 64 loops");
    let mut ids: Vec<u64> = all.iter().map(|t| t.id).collect();
    ids.dedup();
    assert_eq!(ids.len(), all.len(), "trial ids are unique");
    let rec = client
        .get_recommendation(pb::GetRecommendationRequest { study: "soak".into() })
        .await
        .expect("recommendation")
        .into_inner();
    assert!(rec.robust_value.is_some_and(f64::is_finite));
}
