//! The model cache under cancellation and in both refit modes, in process (the counters are
//! not on the wire). Counts, not timings: however a machine's speed orders the events, a
//! study's unchanged data gets one fit, and a BACKGROUND Suggest on changed data is served by
//! conditioning while SYNCHRONOUS waits for a fit.

use crate::service::{Limits, OptimizerService};
use crate::store::Store;
use robopt_proto::v1 as pb;
use robopt_proto::v1::optimizer_server::Optimizer;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tonic::Request;

const DIM: usize = 4;

fn objective(x: &[f64]) -> f64 {
    x.iter().map(|v| (v - 0.3).powi(2)).sum()
}

fn parameters(x: &[f64]) -> HashMap<String, f64> {
    x.iter().enumerate().map(|(i, v)| (format!("x{i}"), *v)).collect()
}

/// A 4-D UBO_BOLTZ study with `n` completed trials.
async fn seeded_study(service: &OptimizerService, name: &str, n: u64, mode: pb::RefitMode) {
    let spec = pb::StudySpec {
        name: name.into(),
        parameters: (0..DIM)
            .map(|i| pb::ParameterSpec {
                name: format!("x{i}"),
                kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
                    min: 0.0,
                    max: 1.0,
                    scale: 1,
                })),
            })
            .collect(),
        algorithm: Some(pb::AlgorithmConfig {
            strategy: pb::Strategy::UboBoltz as i32,
            input_noise: vec![0.02; DIM],
            refit_mode: mode as i32,
            ..Default::default()
        }),
        ..Default::default()
    };
    service.create_study(Request::new(pb::CreateStudyRequest { spec: Some(spec) })).await.expect("create");
    // A space-filling design: the engine's own Sobol points.
    let trials = robopt_engine::sobol::points(DIM, 0, n as usize)
        .into_iter()
        .map(|x| pb::CompletedTrial {
            value: objective(&x.0),
            parameters: parameters(&x.0),
            ..Default::default()
        })
        .collect();
    service.add_trials(Request::new(pb::AddTrialsRequest { study: name.into(), trials })).await.expect("add");
}

async fn suggest(service: &OptimizerService, study: &str, worker: &str) -> Result<pb::Trial, tonic::Status> {
    let request = pb::SuggestRequest { study: study.into(), worker_id: worker.into(), count: 1 };
    service.suggest(Request::new(request)).await.map(|r| r.into_inner().trials.remove(0))
}

/// Reports the objective's value at `trial`'s parameters.
async fn report_its_value(service: &OptimizerService, study: &str, trial: &pb::Trial) {
    let x: Vec<f64> = (0..DIM).map(|i| trial.parameters[&format!("x{i}")]).collect();
    let report = pb::ReportRequest {
        study: study.into(),
        trial_id: trial.id,
        outcome: Some(pb::report_request::Outcome::Value(objective(&x))),
        ..Default::default()
    };
    service.report(Request::new(report)).await.expect("report");
}

fn service() -> (tempfile::TempDir, OptimizerService) {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = Store::open(dir.path()).expect("store");
    (dir, OptimizerService::new(store, Limits::default(), 2))
}

/// Waits (bounded) until `done` holds.
async fn eventually(what: &str, done: impl Fn() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < Duration::from_secs(120), "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelled_suggests_start_one_fit_and_its_result_serves_the_next_suggest() {
    for mode in [pb::RefitMode::Background, pb::RefitMode::Synchronous] {
        let (_dir, service) = service();
        let name = format!("cancel-{}", mode.as_str_name().to_lowercase());
        seeded_study(&service, &name, 60, mode).await;
        // Callers that give up after a few milliseconds (whether or not the fit is done by then).
        for attempt in 0..6 {
            let _ = tokio::time::timeout(
                Duration::from_millis(5),
                suggest(&service, &name, &format!("impatient/{attempt}")),
            )
            .await;
        }
        let stats = service.cache_stats();
        eventually("the fit to land", || stats.fits_completed.load(Ordering::Relaxed) == 1).await;
        suggest(&service, &name, "patient/0").await.expect("suggest after the fit");
        assert_eq!(stats.fits_started.load(Ordering::Relaxed), 1, "{mode:?}: one fit for one data version");
        assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 1, "{mode:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_background_suggest_on_new_data_is_conditioned_and_a_synchronous_one_waits_for_a_fit() {
    for mode in [pb::RefitMode::Background, pb::RefitMode::Synchronous] {
        let (_dir, service) = service();
        let name = format!("modes-{}", mode.as_str_name().to_lowercase());
        seeded_study(&service, &name, 40, mode).await;
        let stats = service.cache_stats();
        let trial = suggest(&service, &name, "w/0").await.expect("first suggest");
        assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 1);
        report_its_value(&service, &name, &trial).await;
        suggest(&service, &name, "w/0").await.expect("suggest on new data");
        assert_eq!(stats.fits_started.load(Ordering::Relaxed), 2, "{mode:?}: the new data starts one refit");
        match mode {
            pb::RefitMode::Background => {
                assert!(stats.conditionings.load(Ordering::Relaxed) >= 1, "served by the conditioned fit");
                eventually("the background refit", || stats.fits_completed.load(Ordering::Relaxed) == 2)
                    .await;
            }
            _ => {
                assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 2, "waited for the refit");
                assert_eq!(stats.conditionings.load(Ordering::Relaxed), 0);
            }
        }
        // Nothing new: no further fit, whatever the mode.
        suggest(&service, &name, "w/1").await.expect("another suggest");
        assert_eq!(stats.fits_started.load(Ordering::Relaxed), 2);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_synchronous_suggest_waits_for_its_fit_but_not_for_the_fits_answer() {
    let (_dir, service) = service();
    let gate = std::sync::Arc::new(tokio::sync::Semaphore::new(0));
    service.hold_answers(gate.clone());
    let name = "answer-after-the-fit";
    seeded_study(&service, name, 40, pb::RefitMode::Synchronous).await;
    let stats = service.cache_stats();
    // Were the answer on the Suggest's path, this would wait for the gate forever.
    let trial = tokio::time::timeout(Duration::from_secs(120), suggest(&service, name, "w/0"))
        .await
        .expect("the Suggest waited for the fit's answer")
        .expect("suggest");
    assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 1, "the Suggest waited for its fit");
    assert_eq!(stats.answers_recorded.load(Ordering::Relaxed), 0, "the answer is held");
    // New data while that answer is still held: the next SYNCHRONOUS Suggest waits for its
    // own fit only, which runs beside the held answer.
    report_its_value(&service, name, &trial).await;
    tokio::time::timeout(Duration::from_secs(120), suggest(&service, name, "w/0"))
        .await
        .expect("the Suggest on new data waited for the previous fit's answer")
        .expect("suggest on new data");
    assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 2, "the second Suggest waited for its fit");
    assert_eq!(stats.answers_recorded.load(Ordering::Relaxed), 0, "both answers are held");
    // GetRecommendation needs no gate: it computes the answer itself, off the reactor.
    let asked = service
        .get_recommendation(Request::new(pb::GetRecommendationRequest { study: name.into() }))
        .await
        .expect("recommendation while the fit's answer is held")
        .into_inner();
    gate.add_permits(2);
    eventually("both fits' answers in the history", || stats.answers_recorded.load(Ordering::Relaxed) == 2)
        .await;
    let history = service
        .list_recommendations(Request::new(pb::ListRecommendationsRequest {
            study: name.into(),
            ..Default::default()
        }))
        .await
        .expect("history")
        .into_inner();
    let seen: Vec<u64> = history.snapshots.iter().map(|s| s.completed_trials).collect();
    assert_eq!(seen, [40, 41], "one entry per fit, in fit order");
    assert_eq!(history.snapshots[1].recommendation.as_ref(), Some(&asked), "the same answer, computed once");
    assert_eq!(stats.fits_started.load(Ordering::Relaxed), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_beyond_the_memory_budget_are_evicted_and_rebuilt_from_the_store_when_used_again() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = Store::open(dir.path()).expect("store");
    // Room for about one 30-observation model (10 GPs × 30² doubles ≈ 72 kB).
    let limits = Limits { model_cache_bytes: 100_000, ..Limits::default() };
    let service = OptimizerService::new(store, limits, 2);
    seeded_study(&service, "first", 30, pb::RefitMode::Synchronous).await;
    seeded_study(&service, "second", 30, pb::RefitMode::Synchronous).await;
    let stats = service.cache_stats();
    suggest(&service, "first", "w/0").await.expect("first");
    suggest(&service, "second", "w/0").await.expect("second");
    assert_eq!(stats.evictions.load(Ordering::Relaxed), 1, "the older study's model made room");
    assert_eq!(stats.fits_started.load(Ordering::Relaxed), 2);
    // Evicted: the first study's next Suggest needs its model again, the second's does not.
    // No data came since its fit, so the fit its warm start stands for is rebuilt from the
    // store (written with the fit's answer), not sampled again.
    eventually("both fits recorded", || stats.answers_recorded.load(Ordering::Relaxed) == 2).await;
    suggest(&service, "second", "w/1").await.expect("second again");
    assert_eq!(stats.fits_started.load(Ordering::Relaxed), 2);
    suggest(&service, "first", "w/1").await.expect("first again");
    assert_eq!(stats.fits_started.load(Ordering::Relaxed), 3);
    assert_eq!(stats.fits_adopted.load(Ordering::Relaxed), 1, "rebuilt");
    assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 2, "not sampled");
}

async fn recommendation(service: &OptimizerService, study: &str) -> pb::Recommendation {
    let request = pb::GetRecommendationRequest { study: study.into() };
    service.get_recommendation(Request::new(request)).await.expect("recommendation").into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_takes_the_fit_another_made_of_the_current_data_instead_of_sampling_its_own() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = Store::open(dir.path()).expect("store");
    // Two replicas on one store: each has its own model cache.
    let a = OptimizerService::new(store.clone(), Limits::default(), 2);
    let b = OptimizerService::new(store, Limits::default(), 2);
    seeded_study(&a, "shared", 20, pb::RefitMode::Synchronous).await;
    let trial = suggest(&a, "shared", "w/a").await.expect("suggest on a");
    eventually("a's first fit recorded", || a.cache_stats().answers_recorded.load(Ordering::Relaxed) == 1)
        .await;
    // b has no model: it takes a's fit of the same data.
    assert_eq!(
        recommendation(&b, "shared").await,
        recommendation(&a, "shared").await,
        "the same fit, the same answer"
    );
    // b's fit loop ends with its answer (a loop still running would fit the report below
    // itself, before a's fit of it is in the store).
    eventually("b's answer recorded", || b.cache_stats().answers_recorded.load(Ordering::Relaxed) == 1).await;
    report_its_value(&a, "shared", &trial).await;
    let newer = recommendation(&a, "shared").await;
    eventually("a's second fit recorded", || a.cache_stats().answers_recorded.load(Ordering::Relaxed) == 2)
        .await;
    // b holds an older model of its own: the store's is newer and on the current data.
    assert_eq!(recommendation(&b, "shared").await, newer);
    let (a_stats, b_stats) = (a.cache_stats(), b.cache_stats());
    assert_eq!(a_stats.fits_completed.load(Ordering::Relaxed), 2);
    assert_eq!(b_stats.fits_completed.load(Ordering::Relaxed), 0, "b sampled nothing");
    assert_eq!(b_stats.fits_adopted.load(Ordering::Relaxed), 2);
    // With nothing newer in the store, b's own fit of new data starts from its own chain.
    let trial = suggest(&b, "shared", "w/b").await.expect("suggest on b");
    report_its_value(&b, "shared", &trial).await;
    recommendation(&b, "shared").await;
    assert_eq!(b_stats.fits_completed.load(Ordering::Relaxed), 1);
    assert_eq!(b_stats.warm_starts_read.load(Ordering::Relaxed), 2, "only the two it took");
}

async fn history(service: &OptimizerService, study: &str, page_size: u32) -> Vec<pb::RecommendationSnapshot> {
    let mut snapshots = Vec::new();
    let mut page_token = String::new();
    loop {
        let request = pb::ListRecommendationsRequest { study: study.into(), page_size, page_token };
        let page = service.list_recommendations(Request::new(request)).await.expect("list").into_inner();
        assert!(page.snapshots.len() <= page_size as usize);
        snapshots.extend(page.snapshots);
        if page.next_page_token.is_empty() {
            return snapshots;
        }
        page_token = page.next_page_token;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_fit_appends_its_recommendation_to_the_history_which_dies_with_the_study() {
    let (_dir, service) = service();
    let name = "history";
    seeded_study(&service, name, 20, pb::RefitMode::Synchronous).await;
    assert!(history(&service, name, 10).await.is_empty(), "no fit, no history");
    let mut answers = Vec::new();
    for round in 0..3 {
        // A SYNCHRONOUS Suggest waits for a fit on the data it saw: one fit per round.
        let trial = suggest(&service, name, "w").await.expect("suggest");
        let x: Vec<f64> = (0..DIM).map(|i| trial.parameters[&format!("x{i}")]).collect();
        let answer = service
            .get_recommendation(Request::new(pb::GetRecommendationRequest { study: name.into() }))
            .await
            .expect("recommendation")
            .into_inner();
        answers.push(answer);
        let report = pb::ReportRequest {
            study: name.into(),
            trial_id: trial.id,
            outcome: Some(pb::report_request::Outcome::Value(objective(&x) + f64::from(round))),
            ..Default::default()
        };
        service.report(Request::new(report)).await.expect("report");
    }
    // Each fit's entry lands after its answer search, beside the next fit: the last one may
    // still be on its way when the loop above ends.
    let stats = service.cache_stats();
    eventually("the third fit's entry", || stats.answers_recorded.load(Ordering::Relaxed) == 3).await;
    let snapshots = history(&service, name, 1).await;
    let completed: Vec<u64> = snapshots.iter().map(|s| s.completed_trials).collect();
    assert_eq!(completed, [20, 21, 22], "one snapshot per fit, oldest first, over pages of one");
    for (snapshot, answer) in snapshots.iter().zip(&answers) {
        assert_eq!(snapshot.recommendation.as_ref(), Some(answer), "the answer GetRecommendation gave then");
        assert!(snapshot.time.is_some());
    }
    assert!(answers.iter().all(|a| a.robust_value.is_some()), "a UBO model backs every answer");

    service.delete_study(Request::new(pb::DeleteStudyRequest { name: name.into() })).await.expect("delete");
    seeded_study(&service, name, 20, pb::RefitMode::Synchronous).await;
    assert!(history(&service, name, 10).await.is_empty(), "a namesake starts with no history");
    let bad = pb::ListRecommendationsRequest { study: name.into(), page_size: 0, page_token: "zz".into() };
    let error = service.list_recommendations(Request::new(bad)).await.expect_err("a foreign token");
    assert_eq!(error.code(), tonic::Code::InvalidArgument);
    let missing = pb::ListRecommendationsRequest { study: "nope".into(), ..Default::default() };
    let error = service.list_recommendations(Request::new(missing)).await.expect_err("no such study");
    assert_eq!(error.code(), tonic::Code::NotFound);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_server_fits_warm_and_proposes_what_an_uninterrupted_one_would() {
    /// Suggest, Report, Suggest on a SYNCHRONOUS study: two fits, each keeping its warm start.
    /// Returns the second trial, still PENDING: with nothing reported after the second fit,
    /// no fit on newer data can follow it before a stop (that one would be the newest warm
    /// start, and a restarted server would refit its data from its end, another chain).
    async fn two_fits(service: &OptimizerService) -> pb::Trial {
        seeded_study(service, "warm", 20, pb::RefitMode::Synchronous).await;
        let trial = suggest(service, "warm", "w").await.expect("suggest");
        report_its_value(service, "warm", &trial).await;
        let pending = suggest(service, "warm", "w").await.expect("suggest");
        let stats = service.cache_stats();
        // The warm start is written with the fit's answer, just after the fit.
        eventually("both fits recorded", || stats.answers_recorded.load(Ordering::Relaxed) == 2).await;
        pending
    }
    let (_dir, uninterrupted) = service();
    let pending = two_fits(&uninterrupted).await;
    report_its_value(&uninterrupted, "warm", &pending).await;
    let expected = suggest(&uninterrupted, "warm", "w").await.expect("third suggest");
    assert_eq!(uninterrupted.cache_stats().warm_starts_read.load(Ordering::Relaxed), 0, "its own fits");

    // A stop right after a fit on the current data (here the answer's): the restarted
    // server rebuilds that fit from the store instead of sampling, so it is the same model.
    let dir = tempfile::tempdir().expect("tempdir");
    let store = Store::open(dir.path()).expect("store");
    let first = OptimizerService::new(store.clone(), Limits::default(), 2);
    let pending = two_fits(&first).await;
    report_its_value(&first, "warm", &pending).await;
    recommendation(&first, "warm").await;
    let stats = first.cache_stats();
    eventually("the third fit recorded", || stats.answers_recorded.load(Ordering::Relaxed) == 3).await;
    store.flush().await.expect("flush");
    drop((first, store));
    let restarted = OptimizerService::new(Store::open(dir.path()).expect("reopen"), Limits::default(), 2);
    let third = suggest(&restarted, "warm", "w").await.expect("third suggest after the restart");
    let stats = restarted.cache_stats();
    assert_eq!(stats.fits_adopted.load(Ordering::Relaxed), 1, "the stored fit, rebuilt");
    assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 0, "no sampling");
    assert_eq!(third.parameters, expected.parameters, "the same model, so the same proposal");
    drop(restarted);

    let dir = tempfile::tempdir().expect("tempdir");
    let store = Store::open(dir.path()).expect("store");
    let first = OptimizerService::new(store.clone(), Limits::default(), 2);
    let pending = two_fits(&first).await;
    // A graceful stop, as the server's: the store is flushed on the way out (the warm start
    // is derived data, written without a flush of its own).
    store.flush().await.expect("flush");
    drop((first, store));
    let restarted = OptimizerService::new(Store::open(dir.path()).expect("reopen"), Limits::default(), 2);
    report_its_value(&restarted, "warm", &pending).await;
    let third = suggest(&restarted, "warm", "w").await.expect("third suggest after the restart");
    let stats = restarted.cache_stats();
    assert_eq!(stats.warm_starts_read.load(Ordering::Relaxed), 1, "started from the store");
    assert_eq!(stats.fits_adopted.load(Ordering::Relaxed), 0, "on older data a SYNCHRONOUS study fits");
    assert_eq!(third.parameters, expected.parameters, "the same chain, so the same proposal");

    // A deleted study's warm start goes with it: a namesake starts cold.
    restarted
        .delete_study(Request::new(pb::DeleteStudyRequest { name: "warm".into() }))
        .await
        .expect("delete");
    drop(restarted);
    let again = OptimizerService::new(Store::open(dir.path()).expect("reopen"), Limits::default(), 2);
    seeded_study(&again, "warm", 20, pb::RefitMode::Synchronous).await;
    suggest(&again, "warm", "w").await.expect("suggest on the namesake");
    assert_eq!(again.cache_stats().warm_starts_read.load(Ordering::Relaxed), 0, "nothing of the old study");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_background_study_is_served_by_its_stored_fit_while_the_current_data_is_fitted() {
    let dir = tempfile::tempdir().expect("tempdir");
    let store = Store::open(dir.path()).expect("store");
    let first = OptimizerService::new(store.clone(), Limits::default(), 2);
    seeded_study(&first, "standin", 20, pb::RefitMode::Background).await;
    let trial = suggest(&first, "standin", "w").await.expect("suggest");
    let stats = first.cache_stats();
    eventually("the first fit recorded", || stats.answers_recorded.load(Ordering::Relaxed) == 1).await;
    store.flush().await.expect("flush");
    drop((first, store));

    let restarted = OptimizerService::new(Store::open(dir.path()).expect("reopen"), Limits::default(), 2);
    // One report newer than the stored fit: within what a BACKGROUND Suggest may lag.
    report_its_value(&restarted, "standin", &trial).await;
    let next = suggest(&restarted, "standin", "w").await.expect("suggest after the restart");
    assert_ne!(next.id, trial.id);
    let stats = restarted.cache_stats();
    assert_eq!(stats.fits_adopted.load(Ordering::Relaxed), 1, "the stored fit served first");
    assert!(stats.conditionings.load(Ordering::Relaxed) >= 1, "conditioned on the new report");
    // The loop goes on to sample the current data, warm from the stand-in, and records
    // that fit's answer only (the stand-in's data has none of its own).
    eventually("the fit on the current data", || stats.answers_recorded.load(Ordering::Relaxed) == 1).await;
    assert_eq!(stats.fits_completed.load(Ordering::Relaxed), 1);
    let completed: Vec<u64> =
        history(&restarted, "standin", 100).await.iter().map(|s| s.completed_trials).collect();
    assert_eq!(completed, [20, 21], "one entry per sampled fit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_on_one_database_sample_each_data_version_once_and_share_the_fit() {
    let Some(admin) = crate::testing::test_postgres("model cache: fit claims") else { return };
    let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
    let replica = async || {
        let store = Store::open_postgres(&url, 6).await.expect("open");
        OptimizerService::new(store, Limits::default(), 2)
    };
    let (a, b) = (replica().await, replica().await);
    seeded_study(&a, "claimed", 20, pb::RefitMode::Synchronous).await;
    for round in 0..3 {
        // Both need a model of the same data at once: one samples it, the other waits for
        // that fit and takes it from the database.
        let (on_a, on_b) = tokio::join!(recommendation(&a, "claimed"), recommendation(&b, "claimed"));
        assert_eq!(on_a, on_b, "round {round}: the same fit, the same answer");
        if round < 2 {
            let trial = suggest(&a, "claimed", "w").await.expect("suggest");
            report_its_value(&b, "claimed", &trial).await;
        }
    }
    let count = |service: &OptimizerService, counter: fn(&crate::model_cache::CacheStats) -> &AtomicU64| {
        counter(service.cache_stats()).load(Ordering::Relaxed)
    };
    let sampled = count(&a, |s| &s.fits_completed) + count(&b, |s| &s.fits_completed);
    let adopted = count(&a, |s| &s.fits_adopted) + count(&b, |s| &s.fits_adopted);
    assert_eq!((sampled, adopted), (3, 3), "one sampled fit per data version, taken by the other replica");
}
