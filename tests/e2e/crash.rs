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
