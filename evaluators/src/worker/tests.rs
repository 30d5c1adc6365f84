//! The pull loop against an in-memory fake of the four RPCs it uses: values, failures,
//! input noise, retries, heartbeats, max-trials and shutdown. End-to-end runs against the
//! real server live in `tests/` (written by the lead).

use super::*;
use robopt_client::pb::{DoubleRange, ParameterSpec, StudySpec, TrialState};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use tokio::sync::oneshot;

/// Server-side state of the fake.
#[derive(Default)]
struct FakeState {
    parameter_names: Vec<String>,
    completed: u64,
    next_trial_id: u64,
    trials: HashMap<u64, Trial>,
    reports: Vec<ReportRequest>,
    heartbeats: Vec<(u64, String)>,
    suggests: usize,
    /// The next this many Suggests fail with UNAVAILABLE.
    unavailable_suggests: usize,
    /// The next Suggests fail with these statuses, in order.
    failing_suggests: Vec<Code>,
    /// The next Reports fail with these statuses, in order; the first two of them after
    /// the report was stored (the reply was lost), the rest before.
    failing_reports: Vec<Code>,
    /// Report calls received, stored or not.
    report_calls: usize,
    /// Lease of new trials.
    lease: Duration,
    /// Every RPC fails with NOT_FOUND (the study was deleted).
    study_missing: bool,
    /// Sent a message per heartbeat, for tests that wait for them.
    heartbeat_listener: Option<std::sync::mpsc::Sender<u64>>,
}

/// An in-memory robopt server for one study.
#[derive(Clone, Default)]
struct Fake {
    state: Arc<Mutex<FakeState>>,
}

impl Fake {
    /// A study with these parameter names and a 60 s lease.
    fn with_parameters(names: &[&str]) -> Fake {
        let fake = Fake::default();
        {
            let mut state = fake.state.lock().unwrap();
            state.parameter_names = names.iter().map(|n| n.to_string()).collect();
            state.lease = Duration::from_secs(60);
            state.next_trial_id = 1;
        }
        fake
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, FakeState> {
        self.state.lock().unwrap()
    }

    fn missing(state: &FakeState) -> Result<(), Status> {
        if state.study_missing {
            Err(Status::not_found("no study 'fake'"))
        } else {
            Ok(())
        }
    }
}

/// The parameters of trial `id`: a deterministic low-discrepancy walk in [0, 1] per name.
fn point_of_trial(id: u64, n: usize) -> Vec<f64> {
    (0..n).map(|axis| ((id as f64) * 0.618_033_988_75 + axis as f64 * 0.3).fract()).collect()
}

impl TrialService for Fake {
    async fn get_study(&self, name: &str) -> Result<Study, Status> {
        let state = self.lock();
        Fake::missing(&state)?;
        let parameters = state
            .parameter_names
            .iter()
            .map(|name| ParameterSpec {
                name: name.clone(),
                kind: Some(robopt_client::pb::parameter_spec::Kind::Double(DoubleRange {
                    min: 0.0,
                    max: 1.0,
                    scale: 0,
                })),
            })
            .collect();
        Ok(Study {
            name: name.to_string(),
            spec: Some(StudySpec { name: name.to_string(), parameters, ..StudySpec::default() }),
            completed_count: state.completed,
            trial_count: state.trials.len() as u64,
            ..Study::default()
        })
    }

    async fn suggest(&self, study: &str, worker_id: &str, count: u32) -> Result<Vec<Trial>, Status> {
        assert_eq!(count, 1);
        let mut state = self.lock();
        Fake::missing(&state)?;
        state.suggests += 1;
        if state.unavailable_suggests > 0 {
            state.unavailable_suggests -= 1;
            return Err(Status::unavailable("server restarting"));
        }
        if !state.failing_suggests.is_empty() {
            let code = state.failing_suggests.remove(0);
            return Err(Status::new(code, "a Suggest that failed this once"));
        }
        let id = state.next_trial_id;
        state.next_trial_id += 1;
        let values = point_of_trial(id, state.parameter_names.len());
        let trial = Trial {
            id,
            study: study.to_string(),
            state: TrialState::Pending as i32,
            parameters: state.parameter_names.iter().cloned().zip(values).collect(),
            worker_id: worker_id.to_string(),
            lease_expire_time: Some((SystemTime::now() + state.lease).into()),
            ..Trial::default()
        };
        state.trials.insert(id, trial.clone());
        Ok(vec![trial])
    }

    async fn heartbeat(&self, _study: &str, trial_id: u64, worker_id: &str) -> Result<Trial, Status> {
        let mut state = self.lock();
        Fake::missing(&state)?;
        state.heartbeats.push((trial_id, worker_id.to_string()));
        if let Some(listener) = &state.heartbeat_listener {
            let _ = listener.send(trial_id);
        }
        let lease = state.lease;
        let trial = state.trials.get_mut(&trial_id).ok_or_else(|| Status::not_found("no trial"))?;
        if trial.worker_id != worker_id {
            return Err(Status::failed_precondition("trial is leased to another worker"));
        }
        trial.lease_expire_time = Some((SystemTime::now() + lease).into());
        Ok(trial.clone())
    }

    async fn report(&self, request: ReportRequest) -> Result<Trial, Status> {
        let mut state = self.lock();
        Fake::missing(&state)?;
        let trial =
            state.trials.get(&request.trial_id).cloned().ok_or_else(|| Status::not_found("no trial"))?;
        state.report_calls += 1;
        let failure =
            if state.failing_reports.is_empty() { None } else { Some(state.failing_reports.remove(0)) };
        let lost_reply = failure.is_some() && state.report_calls <= 2;
        if let Some(code) = failure.filter(|_| !lost_reply) {
            return Err(Status::new(code, "the report did not land"));
        }
        // Idempotent, like the server: a resent identical report is acknowledged once more.
        if state.reports.iter().all(|r| r.trial_id != request.trial_id) {
            if matches!(request.outcome, Some(report_request::Outcome::Value(_))) {
                state.completed += 1;
            }
            state.reports.push(request);
        }
        if let Some(code) = failure.filter(|_| lost_reply) {
            return Err(Status::new(code, "stored, but the reply was lost"));
        }
        Ok(trial)
    }
}

/// A 2-D test objective on [0, 1] × [0, 100]: x₀ + x₁, or a failure when x₀ > `fail_above`.
/// With `gate`, each evaluation first waits for a message (so tests control its duration).
struct Sum {
    parameters: Vec<Parameter>,
    fail_above: f64,
    gate: Option<Mutex<std::sync::mpsc::Receiver<()>>>,
    started: Option<Mutex<std::sync::mpsc::Sender<()>>>,
    calls: AtomicUsize,
}

impl Sum {
    fn new() -> Sum {
        Sum {
            parameters: vec![Parameter::new("a", 0.0, 1.0), Parameter::new("b", 0.0, 100.0)],
            fail_above: f64::INFINITY,
            gate: None,
            started: None,
            calls: AtomicUsize::new(0),
        }
    }
}

impl Evaluator for Sum {
    fn name(&self) -> &str {
        "sum"
    }
    fn description(&self) -> &str {
        "a + b"
    }
    fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }
    fn goal(&self) -> crate::Goal {
        crate::Goal::Minimize
    }
    fn evaluate(&self, x: &[f64]) -> Result<f64, EvalError> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        if let Some(started) = &self.started {
            let _ = started.lock().unwrap().send(());
        }
        if let Some(gate) = &self.gate {
            gate.lock()
                .unwrap()
                .recv_timeout(Duration::from_secs(20))
                .map_err(|_| EvalError::Config("test gate never opened".into()))?;
        }
        if x[0] > self.fail_above {
            return Err(EvalError::Undefined {
                evaluator: "sum".into(),
                reason: format!("a = {} is too large", x[0]),
            });
        }
        Ok(x[0] + x[1])
    }
}

/// Collects events for assertions.
#[derive(Default)]
struct Recorder {
    events: Mutex<Vec<WorkerEvent>>,
}

impl Observer for Recorder {
    fn observe(&self, event: &WorkerEvent) {
        self.events.lock().unwrap().push(event.clone());
    }
}

fn config(concurrency: usize, max_trials: u64) -> WorkerConfig {
    WorkerConfig {
        concurrency,
        max_trials: Some(max_trials),
        worker_id_prefix: "test-host/1".into(),
        seed: 11,
        ..WorkerConfig::new("fake")
    }
}

fn value_of(report: &ReportRequest) -> Option<f64> {
    match report.outcome {
        Some(report_request::Outcome::Value(value)) => Some(value),
        _ => None,
    }
}

/// `run` with a shutdown that never fires.
async fn run_to_completion(
    fake: &Fake,
    evaluator: Arc<dyn Evaluator>,
    config: WorkerConfig,
) -> WorkerSummary {
    run(fake.clone(), evaluator, config, Arc::new(Recorder::default()), std::future::pending()).await.unwrap()
}

#[tokio::test]
async fn k_loops_with_their_own_ids_report_the_evaluators_values_until_max_trials() {
    let fake = Fake::with_parameters(&["a", "b"]);
    let summary = run_to_completion(&fake, Arc::new(Sum::new()), config(3, 12)).await;
    let state = fake.lock();
    // The loops share one budget: exactly max_trials, not up to K − 1 more.
    assert_eq!(state.completed, 12);
    assert_eq!(summary.completed, state.completed);
    assert_eq!(summary.failed, 0);
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
    for report in &state.reports {
        let trial = &state.trials[&report.trial_id];
        assert_eq!(value_of(report), Some(trial.parameters["a"] + trial.parameters["b"]));
        assert!(report.executed_parameters.is_empty(), "no input noise, no executed parameters");
        assert_eq!(report.metadata["worker_id"], trial.worker_id);
        assert_eq!(report.metadata["evaluator"], "sum");
    }
    let ids: std::collections::HashSet<&str> = state.trials.values().map(|t| t.worker_id.as_str()).collect();
    assert_eq!(ids, ["test-host/1/0", "test-host/1/1", "test-host/1/2"].into_iter().collect());
}

#[tokio::test]
async fn input_noise_evaluates_x_plus_eps_and_reports_it_as_executed_parameters() {
    let run_once = || async {
        let fake = Fake::with_parameters(&["a", "b"]);
        let noisy = WorkerConfig { input_noise: 0.05, ..config(1, 40) };
        run_to_completion(&fake, Arc::new(Sum::new()), noisy).await;
        let state = fake.lock();
        state
            .reports
            .iter()
            .map(|r| (r.trial_id, r.executed_parameters.clone(), value_of(r)))
            .collect::<Vec<_>>()
    };
    let reports = run_once().await;
    assert_eq!(reports.len(), 40);
    let mut offsets = [0.0f64; 2];
    for (trial_id, executed, value) in &reports {
        let commanded = point_of_trial(*trial_id, 2);
        // The objective saw x + ε (with b's noise scaled by its range of 100).
        assert_eq!(*value, Some(executed["a"] + executed["b"]));
        offsets[0] += (executed["a"] - commanded[0]).powi(2);
        offsets[1] += (executed["b"] - commanded[1]).powi(2);
    }
    let rms = offsets.map(|sum| (sum / reports.len() as f64).sqrt());
    assert!(rms[0] > 0.02 && rms[0] < 0.1, "rms offset of a {}", rms[0]);
    assert!(rms[1] > 2.0 && rms[1] < 10.0, "rms offset of b {} (range 100)", rms[1]);
    // The same seed draws the same noise.
    assert_eq!(run_once().await, reports);
}

#[tokio::test(start_paused = true)]
async fn unavailable_suggests_are_retried_with_backoff() {
    let fake = Fake::with_parameters(&["a", "b"]);
    fake.lock().unavailable_suggests = 4;
    let summary = run_to_completion(&fake, Arc::new(Sum::new()), config(1, 3)).await;
    assert_eq!(summary.completed, 3);
    assert_eq!(fake.lock().suggests, 4 + 3);
}

#[tokio::test(start_paused = true)]
async fn a_server_unavailable_past_every_retry_does_not_end_the_loop() {
    // 40 refusals: three times the retries of one call. The loop waits them out and finishes.
    let fake = Fake::with_parameters(&["a", "b"]);
    fake.lock().unavailable_suggests = 40;
    let summary = run_to_completion(&fake, Arc::new(Sum::new()), config(2, 3)).await;
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
    assert_eq!(summary.completed, 3);
}

#[tokio::test(start_paused = true)]
async fn suggest_errors_other_than_a_missing_study_never_end_the_loop() {
    let fake = Fake::with_parameters(&["a", "b"]);
    fake.lock().failing_suggests = vec![
        Code::Internal,
        Code::DeadlineExceeded,
        Code::ResourceExhausted,
        Code::Unknown,
        Code::FailedPrecondition,
    ];
    let summary = run_to_completion(&fake, Arc::new(Sum::new()), config(1, 4)).await;
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
    assert_eq!(summary.completed, 4);
    // A deleted study does end it.
    let gone = Fake::with_parameters(&["a", "b"]);
    gone.lock().failing_suggests = vec![Code::NotFound];
    let summary = run_to_completion(&gone, Arc::new(Sum::new()), config(1, 4)).await;
    assert!(matches!(
        &summary.errors[0].1,
        WorkerError::Rpc { operation: "Suggest", code: Code::NotFound, .. }
    ));
}

#[tokio::test(start_paused = true)]
async fn finished_evaluations_are_resent_on_every_transient_status_and_never_dropped() {
    let fake = Fake::with_parameters(&["a", "b"]);
    // Two lost replies (stored, then an error), then one of each transient status.
    fake.lock().failing_reports = vec![
        Code::Unavailable,
        Code::Internal,
        Code::DeadlineExceeded,
        Code::Cancelled,
        Code::Unknown,
        Code::ResourceExhausted,
        Code::Internal,
    ];
    let summary = run_to_completion(&fake, Arc::new(Sum::new()), config(1, 3)).await;
    assert!(summary.errors.is_empty(), "{:?}", summary.errors);
    assert_eq!(summary.completed, 3);
    assert_eq!(summary.rejected_reports, 0);
    let state = fake.lock();
    let mut ids: Vec<u64> = state.reports.iter().map(|r| r.trial_id).collect();
    ids.sort_unstable();
    assert_eq!(ids, [1, 2, 3], "every trial reported exactly once");
    assert_eq!(state.report_calls, 3 + 7);
}

#[tokio::test]
async fn evaluation_failures_are_reported_as_failures_with_the_reason() {
    let fake = Fake::with_parameters(&["a", "b"]);
    let evaluator = Sum { fail_above: 0.5, ..Sum::new() };
    let summary = run_to_completion(&fake, Arc::new(evaluator), config(1, 10)).await;
    let state = fake.lock();
    let failures: Vec<&str> = state
        .reports
        .iter()
        .filter_map(|r| match &r.outcome {
            Some(report_request::Outcome::Failure(failure)) => Some(failure.reason.as_str()),
            _ => None,
        })
        .collect();
    assert!(!failures.is_empty());
    assert_eq!(summary.failed as usize, failures.len());
    assert!(failures.iter().all(|reason| reason.contains("is too large")), "{failures:?}");
    assert_eq!(summary.completed, 10, "failures do not count toward max-trials");
}

#[test]
fn trials_missing_a_parameter_fail_with_a_reason_instead_of_panicking() {
    let evaluator = Sum::new();
    let mapping = ParameterMapping::new(&["a".into(), "b".into()], evaluator.parameters()).unwrap().0;
    assert_eq!(mapping.point(&HashMap::from([("a".into(), 0.5)])).unwrap_err(), "trial has no parameter `b`");
}

#[tokio::test]
async fn long_evaluations_are_heartbeated_from_the_trials_lease() {
    let fake = Fake::with_parameters(&["a", "b"]);
    let (heartbeat_sender, heartbeats) = std::sync::mpsc::channel();
    {
        let mut state = fake.lock();
        state.lease = Duration::from_millis(600);
        state.heartbeat_listener = Some(heartbeat_sender);
    }
    // The evaluation ends only after the fake has seen two heartbeats.
    let (gate_sender, gate) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for _ in 0..2 {
            if heartbeats.recv_timeout(Duration::from_secs(20)).is_err() {
                return;
            }
        }
        let _ = gate_sender.send(());
    });
    let evaluator = Sum { gate: Some(Mutex::new(gate)), ..Sum::new() };
    let summary = run_to_completion(&fake, Arc::new(evaluator), config(1, 1)).await;
    assert_eq!(summary.completed, 1, "{summary:?}");
    let state = fake.lock();
    assert!(state.heartbeats.len() >= 2);
    assert!(state.heartbeats.iter().all(|(id, worker)| *id == 1 && worker == "test-host/1/0"));
}

#[tokio::test]
async fn shutdown_lets_the_running_evaluation_finish_and_be_reported() {
    let fake = Fake::with_parameters(&["a", "b"]);
    let (gate_sender, gate) = std::sync::mpsc::channel();
    let (started_sender, started) = std::sync::mpsc::channel();
    let evaluator = Arc::new(Sum {
        gate: Some(Mutex::new(gate)),
        started: Some(Mutex::new(started_sender)),
        ..Sum::new()
    });
    let (stop_sender, stop) = oneshot::channel::<()>();
    let shutdown = async move {
        let _ = stop.await;
    };
    let worker = tokio::spawn(run(
        fake.clone(),
        evaluator.clone(),
        WorkerConfig { max_trials: None, ..config(1, 0) },
        Arc::new(Recorder::default()),
        shutdown,
    ));
    // Once the first evaluation is running, ask to stop, then let it finish.
    tokio::task::spawn_blocking(move || started.recv_timeout(Duration::from_secs(20)).unwrap())
        .await
        .unwrap();
    stop_sender.send(()).unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    gate_sender.send(()).unwrap();
    let summary = worker.await.unwrap().unwrap();
    assert_eq!(summary.completed, 1);
    let state = fake.lock();
    assert_eq!(state.reports.len(), 1, "the running trial was reported");
    assert_eq!(state.suggests, 1, "no new trial was taken after the stop");
    assert_eq!(evaluator.calls.load(Ordering::SeqCst), 1);
}

#[tokio::test]
async fn a_deleted_study_stops_every_loop_with_not_found() {
    let fake = Fake::with_parameters(&["a", "b"]);
    let recorder = Arc::new(Recorder::default());
    let shutdown = std::future::pending();
    let summary = {
        let fake_for_run = fake.clone();
        let unlimited = WorkerConfig { max_trials: None, ..config(2, 0) };
        let handle =
            tokio::spawn(run(fake_for_run, Arc::new(Sum::new()), unlimited, recorder.clone(), shutdown));
        tokio::time::sleep(Duration::from_millis(20)).await;
        fake.lock().study_missing = true;
        handle.await.unwrap().unwrap()
    };
    assert_eq!(summary.errors.len(), 2, "{summary:?}");
    assert!(summary.errors.iter().all(|(_, e)| matches!(e, WorkerError::Rpc { code: Code::NotFound, .. })));
    let stops = recorder
        .events
        .lock()
        .unwrap()
        .iter()
        .filter(|e| matches!(e, WorkerEvent::LoopStopped { .. }))
        .count();
    assert_eq!(stops, 2);
}

#[tokio::test]
async fn a_study_that_does_not_fit_the_evaluator_is_refused_up_front() {
    let fake = Fake::with_parameters(&["a", "b", "c"]);
    let error = run(
        fake.clone(),
        Arc::new(Sum::new()),
        config(1, 1),
        Arc::new(Recorder::default()),
        std::future::pending(),
    )
    .await
    .unwrap_err();
    assert!(
        matches!(&error, WorkerError::Incompatible { reason, .. } if reason.contains("3 parameters")),
        "{error}"
    );
    assert_eq!(fake.lock().suggests, 0);
}

#[tokio::test]
async fn invalid_configurations_list_every_problem() {
    let fake = Fake::with_parameters(&["a", "b"]);
    let bad = WorkerConfig { concurrency: 0, input_noise: -1.0, heartbeat_fraction: 1.5, ..config(1, 1) };
    let error = run(fake, Arc::new(Sum::new()), bad, Arc::new(Recorder::default()), std::future::pending())
        .await
        .unwrap_err();
    let message = error.to_string();
    for fragment in ["concurrency", "input noise", "heartbeat fraction"] {
        assert!(message.contains(fragment), "{message}");
    }
}

#[test]
fn parameters_map_by_name_in_any_order_and_by_position_as_a_fallback() {
    let evaluator = [Parameter::new("rx", -5.0, 5.0), Parameter::new("ry", -5.0, 5.0)];
    let (by_name, warning) = ParameterMapping::new(&["ry".into(), "rx".into()], &evaluator).unwrap();
    assert!(warning.is_none());
    let trial = HashMap::from([("rx".to_string(), 1.0), ("ry".to_string(), 2.0)]);
    assert_eq!(by_name.point(&trial).unwrap(), vec![1.0, 2.0]);
    assert_eq!(by_name.named(&[3.0, 4.0]), HashMap::from([("rx".into(), 3.0), ("ry".into(), 4.0)]));

    let (by_position, warning) = ParameterMapping::new(&["u".into(), "v".into()], &evaluator).unwrap();
    assert!(warning.unwrap().contains("by position"));
    let trial = HashMap::from([("u".to_string(), 1.0), ("v".to_string(), 2.0)]);
    assert_eq!(by_position.point(&trial).unwrap(), vec![1.0, 2.0]);
    assert!(ParameterMapping::new(&["u".into()], &evaluator).unwrap_err().contains("takes 2"));
}

#[test]
fn heartbeats_come_at_a_fraction_of_the_remaining_lease_and_never_faster_than_the_floor() {
    let now = SystemTime::now();
    let lease = |seconds: u64| Some((now + Duration::from_secs(seconds)).into());
    assert_eq!(heartbeat_wait(lease(30), 1.0 / 3.0, now), Some(Duration::from_secs(10)));
    assert_eq!(heartbeat_wait(lease(0), 1.0 / 3.0, now), Some(MIN_HEARTBEAT_WAIT));
    let expired = Some((now - Duration::from_secs(5)).into());
    assert_eq!(heartbeat_wait(expired, 0.5, now), Some(MIN_HEARTBEAT_WAIT));
    assert_eq!(heartbeat_wait(None, 0.5, now), None);
}
