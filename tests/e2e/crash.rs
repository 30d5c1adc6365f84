//! Durability: every acknowledged write survives `kill -9`, and a graceful stop exits 0.

use crate::support::*;
use robopt_proto::v1 as pb;

#[tokio::test]
async fn acknowledged_reports_survive_kill_dash_nine() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut server = ServerProcess::start_in(dir.path(), &[]);
    let mut client = server.client().await;
    create(&mut client, sobol_spec("crash")).await;
    let mut acknowledged = Vec::new();
    for _ in 0..25 {
        let trial = suggest(&mut client, "crash", "w", 1).await.remove(0);
        let value = bowl(&trial);
        report(&mut client, "crash", trial.id, value).await.expect("report");
        acknowledged.push((trial.id, value));
    }
    // Two leased, unreported trials: they must come back PENDING with the same lease.
    let pending = suggest(&mut client, "crash", "holder", 2).await;
    let status = server.signal_and_wait("KILL");
    assert!(!status.success());
    drop(server);

    let server = ServerProcess::start_in(dir.path(), &[]);
    let mut client = server.client().await;
    let completed = all_trials(&mut client, "crash", &[pb::TrialState::Completed]).await;
    let got: Vec<(u64, f64)> = completed.iter().map(|t| (t.id, t.value.expect("value"))).collect();
    assert_eq!(got, acknowledged);
    let still_pending = all_trials(&mut client, "crash", &[pb::TrialState::Pending]).await;
    assert_eq!(still_pending.len(), 2);
    for (before, after) in pending.iter().zip(&still_pending) {
        assert_eq!(before.id, after.id);
        assert_eq!(before.lease_expire_time, after.lease_expire_time);
        assert_eq!(before.worker_id, after.worker_id);
    }
    // Ids continue after the restart.
    let next = suggest(&mut client, "crash", "w", 1).await.remove(0);
    assert_eq!(next.id, 28);
}

#[tokio::test]
async fn sigterm_finishes_cleanly_with_exit_code_zero() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut server = ServerProcess::start_in(dir.path(), &[]);
    let mut client = server.client().await;
    create(&mut client, sobol_spec("term")).await;
    let trial = suggest(&mut client, "term", "w", 1).await.remove(0);
    report(&mut client, "term", trial.id, 1.0).await.expect("report");
    let status = server.signal_and_wait("TERM");
    assert!(status.success(), "exit status {status:?}");
    drop(server);
    let server = ServerProcess::start_in(dir.path(), &[]);
    let mut client = server.client().await;
    assert_eq!(all_trials(&mut client, "term", &[pb::TrialState::Completed]).await.len(), 1);
}

/// sled lets one process own a data directory: a second server on it waits for the lock (a
/// restarted server's predecessor may still be releasing it), then exits naming the directory.
#[tokio::test]
async fn a_second_server_on_a_held_data_directory_exits_saying_so() {
    if on_postgres() {
        return; // PostgreSQL replicas share one database by design (tests/e2e/replicas.rs).
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let _holder = ServerProcess::start_in(dir.path(), &[]);
    let second = std::process::Command::new(bin("robopt-server"))
        .args(["--listen", "127.0.0.1:0"])
        .args(store_flags(dir.path()))
        .env("RUST_LOG", "warn")
        .output()
        .expect("run a second robopt-server");
    assert!(!second.status.success(), "the second server exited with {:?}", second.status);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(stderr.contains("is in use by another process"), "{stderr}");
    assert!(stderr.contains(&dir.path().display().to_string()), "{stderr}");
    assert!(!String::from_utf8_lossy(&second.stdout).contains("listening on"));
}

/// A free loopback port (bound, read, released), so a restarted server can take the same
/// address its workers keep calling.
fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    listener.local_addr().expect("addr").port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixteen_workers_lose_no_evaluation_when_the_server_is_killed_mid_study() {
    const BUDGET: u64 = 3000;
    let dir = tempfile::tempdir().expect("tempdir");
    let listen = format!("127.0.0.1:{}", free_port());
    // Not `ServerProcess`: it binds port 0, and this server must come back at its address.
    let spawn_server = || {
        std::process::Command::new(bin("robopt-server"))
            .args(["--listen", &listen])
            .args(store_flags(dir.path()))
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("spawn robopt-server")
    };
    let mut server = spawn_server();
    let url = format!("http://{listen}");
    let mut client = connect(&url).await;
    create(&mut client, spec("k9", pb::Strategy::Sobol, vec![double("x", 0.0, 1.0)])).await;
    let log_path = dir.path().join("worker.log");
    let log = std::fs::File::create(&log_path).expect("log file");
    let mut worker = std::process::Command::new(bin("robopt-worker"))
        .args(["run", "--server", &url, "--study", "k9", "--evaluator", "rkhs", "--concurrency", "16"])
        .args(["--max-trials", &BUDGET.to_string(), "--seed", "5"])
        .env("RUST_LOG", "info,robopt_evaluators::worker::retry=debug")
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .expect("spawn robopt-worker");

    // Kill -9 once the study is under way, with reports in flight. Early (a tenth of the
    // budget): a test process starved of CPU between this poll and the kill must not let
    // the workers finish the whole budget first (seen once on a loaded 2-core machine).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    loop {
        let study =
            client.get_study(pb::GetStudyRequest { name: "k9".into() }).await.expect("get").into_inner();
        if study.completed_count >= BUDGET / 10 {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "the study never got going");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert!(
        worker.try_wait().expect("poll the worker").is_none(),
        "the workers finished the budget before the kill: nothing would be tested"
    );
    server.kill().expect("kill -9");
    server.wait().expect("reap");
    // Workers see the address refuse connections for a while, then the same store back.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let mut server = spawn_server();

    let status = tokio::task::spawn_blocking(move || worker.wait()).await.expect("join").expect("wait");
    assert!(status.success(), "worker exited with {status:?}");
    let mut client = connect(&url).await;
    let trials = all_trials(&mut client, "k9", &[]).await;
    let log = std::fs::read_to_string(&log_path).expect("read log");
    let acknowledged = acknowledged_ids(&log);
    let mut unique = acknowledged.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), acknowledged.len(), "a trial was acknowledged twice");
    assert!(!log.contains("report refused"), "a report was refused:\n{log}");
    let retries = log.lines().filter(|line| line.contains("retrying")).count();
    assert!(retries > 0, "the workers never saw the outage, so nothing was tested");
    let completed: Vec<&pb::Trial> =
        trials.iter().filter(|t| t.state == pb::TrialState::Completed as i32).collect();
    assert_eq!(completed.len() as u64, BUDGET, "the budget, exactly");
    // Every evaluation the workers finished is COMPLETED, once; nothing else is.
    let completed_ids: Vec<u64> = completed.iter().map(|t| t.id).collect();
    assert_eq!(completed_ids, unique);
    server.kill().expect("stop");
    let _ = server.wait();
}
