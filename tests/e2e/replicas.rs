//! Replicas: several `robopt-server` processes on one PostgreSQL database serve one study
//! together. They need a PostgreSQL server (`ROBOPT_TEST_POSTGRES`; skipped with a message
//! without one, except under CI), whatever backend the rest of the suite runs on.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BUDGET: u64 = 400;

/// Two `robopt-server` replicas on a fresh database.
async fn two_replicas(test: &str) -> Option<[ServerProcess; 2]> {
    let admin = robopt_server::testing::test_postgres(test)?;
    let url = robopt_server::testing::fresh_database(&admin).await.expect("create a test database");
    let start = || {
        let dir = tempfile::tempdir().expect("tempdir");
        let flags =
            ["--data-dir".to_string(), dir.path().display().to_string(), "--database".into(), url.clone()];
        ServerProcess::start_with(&flags, &[])
    };
    Some([start(), start()])
}

/// A `robopt-worker` with 8 loops on study `study` of `servers` (one URL, or a list),
/// logging acknowledged reports to `log`. Its worker ids are `w<seed>/slot`: two worker
/// processes on one host need their own.
fn worker(servers: &str, study: &str, seed: u64, log: &Path) -> Child {
    let log = std::fs::File::create(log).expect("log file");
    Command::new(bin("robopt-worker"))
        .args(["run", "--server", servers, "--study", study, "--evaluator", "rkhs", "--concurrency", "8"])
        .args(["--max-trials", &BUDGET.to_string(), "--seed", &seed.to_string()])
        .args(["--worker-id", &format!("w{seed}")])
        .env("RUST_LOG", "info,robopt_evaluators::worker::retry=debug")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("spawn robopt-worker")
}

async fn wait_for(mut worker: Child) {
    let status = tokio::task::spawn_blocking(move || worker.wait()).await.expect("join").expect("wait");
    assert!(status.success(), "a worker exited with {status:?}");
}

/// What both tests check at the end: the study's trial ids are 1..=n, each once; every
/// report a worker saw acknowledged is a COMPLETED trial, and nothing else is; the budget
/// was reached, overshot at most by both processes' loops: each worker process stops at the
/// budget counting the study's COMPLETED trials as it last read them (missing the other's
/// newest reports) plus only its own trials in flight, so each can take up to its 8 loops'
/// worth past it (409 seen, 2 runs in 22, once the study lock let both processes reach the
/// end together; the old bound of one process's 8 was too tight).
fn check_study(trials: &[pb::Trial], logs: &[String]) {
    let ids: Vec<u64> = trials.iter().map(|t| t.id).collect();
    assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "trial ids are dense, each once");
    let mut acknowledged: Vec<u64> = logs.iter().flat_map(|log| acknowledged_ids(log)).collect();
    let reported = acknowledged.len();
    acknowledged.sort_unstable();
    acknowledged.dedup();
    assert_eq!(acknowledged.len(), reported, "a trial was acknowledged twice");
    let completed: Vec<u64> =
        trials.iter().filter(|t| t.state == pb::TrialState::Completed as i32).map(|t| t.id).collect();
    assert_eq!(completed, acknowledged, "every acknowledged report is kept, and only those");
    assert!(
        (BUDGET..=BUDGET + 16).contains(&(completed.len() as u64)),
        "{} completed for a budget of {BUDGET}",
        completed.len()
    );
    for log in logs {
        assert!(!log.contains("report refused"), "a report was refused:\n{log}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_replicas_with_sixteen_workers_between_them_give_each_trial_id_once() {
    let Some(replicas) = two_replicas("two replicas, sixteen workers").await else { return };
    let mut client = replicas[0].client().await;
    let mut other = replicas[1].client().await;
    // The same study created through both replicas at once: one study, and both calls OK.
    let study = spec("shared", pb::Strategy::Sobol, vec![double("x", 0.0, 1.0)]);
    let (mut first, mut second) = (client.clone(), other.clone());
    let (a, b) = tokio::join!(
        first.create_study(pb::CreateStudyRequest { spec: Some(study.clone()) }),
        second.create_study(pb::CreateStudyRequest { spec: Some(study.clone()) }),
    );
    assert_eq!(a.expect("create via a").into_inner(), b.expect("create via b").into_inner());
    let listed = client.list_studies(pb::ListStudiesRequest::default()).await.expect("list").into_inner();
    assert_eq!(listed.studies.len(), 1, "{listed:?}");
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = [dir.path().join("a.log"), dir.path().join("b.log")];
    let workers = [
        worker(&replicas[0].url(), "shared", 1, &logs[0]),
        worker(&replicas[1].url(), "shared", 2, &logs[1]),
    ];
    for worker in workers {
        wait_for(worker).await;
    }
    // Each replica sees the whole study, whoever wrote it.
    let trials = all_trials(&mut client, "shared", &[]).await;
    assert_eq!(all_trials(&mut other, "shared", &[]).await, trials, "both replicas read the same study");
    let logs: Vec<String> = logs.iter().map(|path| std::fs::read_to_string(path).expect("log")).collect();
    check_study(&trials, &logs);
    let shares: Vec<usize> = logs.iter().map(|log| acknowledged_ids(log).len()).collect();
    eprintln!("acknowledged reports per replica: {shares:?}");
    for (log, replica) in logs.iter().zip(["a", "b"]) {
        assert!(acknowledged_ids(log).len() >= 100, "replica {replica}'s workers did their share:\n{log}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_mid_fleet_loses_nothing_and_its_workers_go_on_through_the_other() {
    let Some(replicas) = two_replicas("a replica killed mid-fleet").await else { return };
    let [mut doomed, survivor] = replicas;
    let mut client = survivor.client().await;
    create(&mut client, spec("failover", pb::Strategy::Sobol, vec![double("x", 0.0, 1.0)])).await;
    // Both workers know both replicas: tonic balances their calls over the two.
    let servers = format!("{},{}", doomed.url(), survivor.url());
    let dir = tempfile::tempdir().expect("tempdir");
    let logs = [dir.path().join("a.log"), dir.path().join("b.log")];
    let workers = [worker(&servers, "failover", 1, &logs[0]), worker(&servers, "failover", 2, &logs[1])];

    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let study = client.get_study(pb::GetStudyRequest { name: "failover".into() }).await.expect("get");
        if study.into_inner().completed_count >= BUDGET / 3 {
            break;
        }
        assert!(Instant::now() < deadline, "the study never got going");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let status = doomed.signal_and_wait("KILL");
    assert!(!status.success(), "kill -9 ended the replica: {status:?}");
    for worker in workers {
        wait_for(worker).await;
    }
    let trials = all_trials(&mut client, "failover", &[]).await;
    let logs: Vec<String> = logs.iter().map(|path| std::fs::read_to_string(path).expect("log")).collect();
    check_study(&trials, &logs);
    let retries: usize = logs.iter().map(|log| log.lines().filter(|l| l.contains("retrying")).count()).sum();
    assert!(retries > 0, "no worker saw the replica go, so the failover was not tested");
    // Trials leased through the dead replica were finished through the survivor, or expire.
    let pending = trials.iter().filter(|t| t.state == pb::TrialState::Pending as i32).count();
    assert!(pending <= 16, "{pending} trials still pending");
}
