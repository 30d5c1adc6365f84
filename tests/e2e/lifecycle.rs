//! The life of a study: create → suggest → report → list → recommendation, plus affinity,
//! leases, idempotent reports and pagination.

use crate::support::*;
use robopt_proto::v1 as pb;
use std::time::Duration;

#[tokio::test]
async fn create_suggest_report_list_and_recommend() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    let study = create(&mut client, sobol_spec("life")).await;
    assert_eq!(study.trial_count, 0);
    // CreateStudy is idempotent by name.
    let again = create(&mut client, sobol_spec("life")).await;
    assert_eq!(again.spec, study.spec);

    let mut values = Vec::new();
    for _ in 0..6 {
        let trials = suggest(&mut client, "life", "w1", 1).await;
        assert_eq!(trials.len(), 1);
        let trial = &trials[0];
        assert_eq!(trial.state, pb::TrialState::Pending as i32);
        assert!(trial.lease_expire_time.is_some());
        let value = bowl(trial);
        values.push((trial.id, value));
        let stored = report(&mut client, "life", trial.id, value).await.expect("report");
        assert_eq!(stored.state, pb::TrialState::Completed as i32);
        assert_eq!(stored.value, Some(value));
    }
    let ids: Vec<u64> = values.iter().map(|v| v.0).collect();
    assert_eq!(ids, [1, 2, 3, 4, 5, 6], "ids are dense from 1");

    let trials = all_trials(&mut client, "life", &[pb::TrialState::Completed]).await;
    assert_eq!(trials.len(), 6);
    let study =
        client.get_study(pb::GetStudyRequest { name: "life".into() }).await.expect("get").into_inner();
    assert_eq!((study.trial_count, study.completed_count), (6, 6));

    let best = values.iter().min_by(|a, b| a.1.total_cmp(&b.1)).expect("values");
    let rec = client
        .get_recommendation(pb::GetRecommendationRequest { study: "life".into() })
        .await
        .expect("recommendation")
        .into_inner();
    assert_eq!(rec.trial_id, best.0);
    assert_eq!(rec.observed_value, best.1);
    assert_eq!(rec.method, "best_observed");

    let deleted = client.delete_study(pb::DeleteStudyRequest { name: "life".into() }).await.expect("delete");
    assert_eq!(deleted.into_inner().deleted_trials, 6);
    let err = client.get_study(pb::GetStudyRequest { name: "life".into() }).await.expect_err("deleted");
    assert_eq!(err.code(), tonic::Code::NotFound);
}

#[tokio::test]
async fn a_worker_that_asks_again_gets_its_pending_trial_back_and_another_worker_a_new_one() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    create(&mut client, sobol_spec("affinity")).await;
    let first = suggest(&mut client, "affinity", "w1", 1).await;
    let again = suggest(&mut client, "affinity", "w1", 1).await;
    assert_eq!(first[0].id, again[0].id);
    assert_eq!(first[0].parameters, again[0].parameters);
    let other = suggest(&mut client, "affinity", "w2", 1).await;
    assert_ne!(other[0].id, first[0].id);
    // Asking for two returns the held one first, then a new one.
    let two = suggest(&mut client, "affinity", "w1", 2).await;
    assert_eq!(two[0].id, first[0].id);
    assert!(two[1].id > other[0].id);
}

#[tokio::test]
async fn an_expired_lease_turns_stale_stops_counting_as_pending_and_a_late_report_completes_it() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    let mut spec = sobol_spec("lease");
    spec.lease_seconds = Some(2);
    create(&mut client, spec).await;
    let trial = suggest(&mut client, "lease", "slow", 1).await.remove(0);
    // Heartbeat extends the lease while it is alive.
    tokio::time::sleep(Duration::from_millis(600)).await;
    let beat = client
        .heartbeat(pb::HeartbeatRequest {
            study: "lease".into(),
            trial_id: trial.id,
            worker_id: "slow".into(),
        })
        .await
        .expect("heartbeat")
        .into_inner();
    assert!(
        beat.lease_expire_time.expect("lease").seconds >= trial.lease_expire_time.expect("lease").seconds
    );
    let wrong_worker = client
        .heartbeat(pb::HeartbeatRequest {
            study: "lease".into(),
            trial_id: trial.id,
            worker_id: "other".into(),
        })
        .await
        .expect_err("not the holder");
    assert_eq!(wrong_worker.code(), tonic::Code::FailedPrecondition);

    // The extended lease runs out about 2 s after the heartbeat.
    let stale = poll_until("the lease to run out", Duration::from_secs(60), async || {
        let stale = all_trials(&mut client, "lease", &[pb::TrialState::Stale]).await;
        (!stale.is_empty()).then_some(stale)
    })
    .await;
    assert_eq!(stale.iter().map(|t| t.id).collect::<Vec<_>>(), [trial.id]);
    assert!(all_trials(&mut client, "lease", &[pb::TrialState::Pending]).await.is_empty());
    // The slow worker asks again: its trial is stale, so it gets a new one.
    let fresh = suggest(&mut client, "lease", "slow", 1).await.remove(0);
    assert_ne!(fresh.id, trial.id);
    // Its late report is still accepted: data is never thrown away.
    let late = report(&mut client, "lease", trial.id, 1.25).await.expect("late report");
    assert_eq!(late.state, pb::TrialState::Completed as i32);
    assert_eq!(late.value, Some(1.25));
}

#[tokio::test]
async fn an_identical_report_is_ok_twice_and_a_conflicting_one_is_already_exists() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    create(&mut client, sobol_spec("idem")).await;
    let trial = suggest(&mut client, "idem", "w", 1).await.remove(0);
    let first = report(&mut client, "idem", trial.id, 0.5).await.expect("first report");
    let second = report(&mut client, "idem", trial.id, 0.5).await.expect("identical report");
    assert_eq!(first, second);
    let conflict = report(&mut client, "idem", trial.id, 0.75).await.expect_err("conflict");
    assert_eq!(conflict.code(), tonic::Code::AlreadyExists);
    assert!(conflict.message().contains("0.5"), "names the stored outcome: {}", conflict.message());
    let failure = client
        .report(pb::ReportRequest {
            study: "idem".into(),
            trial_id: trial.id,
            outcome: Some(pb::report_request::Outcome::Failure(pb::Failure { reason: "crashed".into() })),
            ..Default::default()
        })
        .await
        .expect_err("conflict");
    assert_eq!(failure.code(), tonic::Code::AlreadyExists);
}

#[tokio::test]
async fn two_hundred_fifty_trials_in_pages_of_one_hundred_come_back_exactly_once() {
    let (server, _dir) = start_server(&[]);
    let mut client = server.client().await;
    create(&mut client, sobol_spec("pages")).await;
    let trials: Vec<pb::CompletedTrial> = (0..250)
        .map(|i| pb::CompletedTrial {
            executed_parameters: Default::default(),
            categories: Default::default(),
            parameters: [("x".to_string(), -1.0 + i as f64 / 125.0), ("y".to_string(), 1.0)].into(),
            value: i as f64,
            metadata: Default::default(),
        })
        .collect();
    let added = client
        .add_trials(pb::AddTrialsRequest { study: "pages".into(), trials })
        .await
        .expect("add trials")
        .into_inner();
    assert_eq!(added.trials.len(), 250);
    let mut seen = Vec::new();
    let mut page_token = String::new();
    let mut pages = 0;
    loop {
        let page = client
            .list_trials(pb::ListTrialsRequest {
                study: "pages".into(),
                states: vec![],
                page_size: 100,
                page_token,
            })
            .await
            .expect("page")
            .into_inner();
        pages += 1;
        seen.extend(page.trials.iter().map(|t| t.id));
        if page.next_page_token.is_empty() {
            break;
        }
        page_token = page.next_page_token;
    }
    assert_eq!(pages, 3);
    assert_eq!(seen, (1..=250).collect::<Vec<u64>>());
}
