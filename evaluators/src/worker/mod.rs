//! The worker pull loop behind `robopt-worker run` (docs/design.md §5.1): K concurrent loops,
//! each with its own worker id, doing Suggest → evaluate → Report against a robopt study.
//!
//! # How a loop runs
//! 1. If `max_trials` is set, stop once the study's COMPLETED trials plus the trials this run's
//!    loops are still evaluating reach it (checked before every Suggest, under one lock shared
//!    by the K loops, so this run never overshoots; other processes working on the same study
//!    are only seen through the study's count and can still make it overshoot).
//! 2. Suggest one trial (retrying `UNAVAILABLE` with backoff, [`retry`]).
//! 3. Map its parameters to the evaluator's order ([`ParameterMapping`]), add simulated input
//!    noise if asked ([`noise`]), and evaluate on tokio's blocking pool, so CPU-bound
//!    objectives and blocking sockets never stall the reactor. While it runs, heartbeat the
//!    trial every `heartbeat_fraction` of its remaining lease.
//! 4. Report the value, or `Failure{reason}` if the evaluation failed, with `x + ε` as
//!    `executed_parameters` under input noise.
//!
//! A stop request (SIGTERM/SIGINT in the binary: the `shutdown` future of [`run`]) lets every
//! loop finish and report the evaluation it is running, then return; it also cuts short any
//! backoff wait. Progress goes to an [`Observer`] so the binary can draw a bar on a terminal
//! and log plain lines otherwise, and the library prints nothing itself.

pub mod identity;
pub mod noise;
pub mod retry;
pub mod service;

#[cfg(test)]
mod tests;

use crate::evaluator::{EvalError, Evaluator, Parameter};
use noise::{perturb, slot_rng, WorkerRng};
use rand::{Rng, SeedableRng};
use retry::{with_retry, with_retry_on, RetryPolicy};
use robopt_client::pb::{report_request, Failure, ReportRequest, Study, Trial};
use service::TrialService;
use std::collections::HashMap;
use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};
use tokio::sync::watch;
use tokio::task::JoinSet;
use tonic::{Code, Status};

/// Everything a worker run needs besides the service and the evaluator.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Study to work on.
    pub study: String,
    /// Number of concurrent pull loops (K).
    pub concurrency: usize,
    /// Stop once the study has this many COMPLETED trials, counting the trials this run is
    /// still evaluating as if they had completed (so K loops do not overshoot).
    pub max_trials: Option<u64>,
    /// σ of simulated input noise in unit-cube units (0 = none).
    pub input_noise: f64,
    /// Evaluate with the objective's own randomness ([`Evaluator::evaluate_noisy`], e.g.
    /// push's velocity noise) instead of its noise-free value.
    pub original_noise: bool,
    /// Seed of every random draw the worker makes (input noise, original noise), so a run is
    /// reproducible loop by loop.
    pub seed: u64,
    /// Worker ids are `prefix/slot`; default `host` ([`identity::default_prefix`]).
    pub worker_id_prefix: String,
    /// How `UNAVAILABLE` RPCs are retried.
    pub retry: RetryPolicy,
    /// Heartbeat after this fraction of the remaining lease, in (0, 1).
    pub heartbeat_fraction: f64,
    /// Wait before asking again when Suggest returns no trial.
    pub idle_wait: Duration,
}

impl WorkerConfig {
    /// One loop on `study`, no input noise, seed 0, default ids, retries and heartbeats (a
    /// third of the lease, so two heartbeats can be lost before the trial goes stale).
    pub fn new(study: impl Into<String>) -> WorkerConfig {
        WorkerConfig {
            study: study.into(),
            concurrency: 1,
            max_trials: None,
            input_noise: 0.0,
            original_noise: false,
            seed: 0,
            worker_id_prefix: identity::default_prefix(),
            retry: RetryPolicy::default(),
            heartbeat_fraction: 1.0 / 3.0,
            idle_wait: Duration::from_secs(1),
        }
    }

    /// Every problem with the configuration, or `Ok`.
    fn validate(&self) -> Result<(), WorkerError> {
        let mut problems = Vec::new();
        if self.concurrency == 0 {
            problems.push("concurrency must be at least 1".to_string());
        }
        if !(self.input_noise.is_finite() && self.input_noise >= 0.0) {
            problems.push(format!("input noise σ = {} must be finite and ≥ 0", self.input_noise));
        }
        if !(self.heartbeat_fraction > 0.0 && self.heartbeat_fraction < 1.0) {
            problems.push(format!("heartbeat fraction {} must be in (0, 1)", self.heartbeat_fraction));
        }
        if let Err(problem) = identity::check_prefix(&self.worker_id_prefix, self.concurrency) {
            problems.push(problem);
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(WorkerError::Config(problems.join("; ")))
        }
    }
}

/// Why a worker could not start or a loop had to stop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum WorkerError {
    /// The configuration is unusable.
    #[error("invalid worker configuration: {0}")]
    Config(String),
    /// An RPC failed with a status that retrying did not fix.
    #[error("{operation} failed: {code:?}: {message}")]
    Rpc {
        /// Which RPC.
        operation: &'static str,
        /// The final status code.
        code: Code,
        /// The server's message.
        message: String,
    },
    /// The study's parameters cannot be fed to the evaluator.
    #[error("study `{study}` does not fit evaluator `{evaluator}`: {reason}")]
    Incompatible {
        /// Study name.
        study: String,
        /// Evaluator name.
        evaluator: String,
        /// What does not match.
        reason: String,
    },
}

impl WorkerError {
    /// The error for a failed RPC.
    fn rpc(operation: &'static str, status: &Status) -> WorkerError {
        WorkerError::Rpc { operation, code: status.code(), message: status.message().to_string() }
    }
}

/// Why a pull loop ended.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// A stop was requested.
    Shutdown,
    /// The study reached `max_trials` completed trials.
    MaxTrialsReached,
    /// An unrecoverable error (study deleted, permission denied, server gone for good).
    Error(WorkerError),
}

/// What happened in a pull loop, for progress display and logs.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkerEvent {
    /// The loop is about to evaluate a trial.
    TrialStarted {
        /// Loop index.
        slot: usize,
        /// Trial id.
        trial_id: u64,
    },
    /// A value was reported.
    TrialCompleted {
        /// Loop index.
        slot: usize,
        /// Trial id.
        trial_id: u64,
        /// The reported value.
        value: f64,
        /// Evaluation wall time.
        seconds: f64,
    },
    /// A failure was reported.
    TrialFailed {
        /// Loop index.
        slot: usize,
        /// Trial id.
        trial_id: u64,
        /// The reported reason.
        reason: String,
    },
    /// The server refused the report (e.g. `ALREADY_EXISTS`: someone else reported it).
    ReportRejected {
        /// Loop index.
        slot: usize,
        /// Trial id.
        trial_id: u64,
        /// The refusal.
        error: WorkerError,
    },
    /// A heartbeat failed; the loop keeps evaluating and reports anyway (the server accepts
    /// reports for stale trials).
    HeartbeatFailed {
        /// Loop index.
        slot: usize,
        /// Trial id.
        trial_id: u64,
        /// The failure.
        error: WorkerError,
    },
    /// The loop ended.
    LoopStopped {
        /// Loop index.
        slot: usize,
        /// Why.
        reason: StopReason,
    },
}

/// Receives [`WorkerEvent`]s: the binary draws them as a progress bar on a
/// terminal and as log lines otherwise.
pub trait Observer: Send + Sync {
    /// Called from the loop that produced the event; keep it quick.
    fn observe(&self, event: &WorkerEvent);
}

/// Logs every event with `tracing` at a level that fits it.
#[derive(Debug, Default, Clone, Copy)]
pub struct TracingObserver;

impl Observer for TracingObserver {
    fn observe(&self, event: &WorkerEvent) {
        match event {
            WorkerEvent::TrialStarted { slot, trial_id } => tracing::debug!(slot, trial_id, "evaluating"),
            WorkerEvent::TrialCompleted { slot, trial_id, value, seconds } => {
                tracing::info!(slot, trial_id, value, seconds, "reported value")
            }
            WorkerEvent::TrialFailed { slot, trial_id, reason } => {
                tracing::warn!(slot, trial_id, reason = reason.as_str(), "reported failure")
            }
            WorkerEvent::ReportRejected { slot, trial_id, error } => {
                tracing::warn!(slot, trial_id, error = %error, "report refused")
            }
            WorkerEvent::HeartbeatFailed { slot, trial_id, error } => {
                tracing::warn!(slot, trial_id, error = %error, "heartbeat failed")
            }
            WorkerEvent::LoopStopped { slot, reason: StopReason::Error(error) } => {
                tracing::error!(slot, error = %error, "pull loop stopped")
            }
            WorkerEvent::LoopStopped { slot, reason } => tracing::info!(slot, ?reason, "pull loop stopped"),
        }
    }
}

/// Totals of a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorkerSummary {
    /// Values reported and acknowledged.
    pub completed: u64,
    /// Failures reported and acknowledged.
    pub failed: u64,
    /// Reports the server refused.
    pub rejected_reports: u64,
    /// Loops that stopped on an error, with the error.
    pub errors: Vec<(usize, WorkerError)>,
}

/// Which study parameter feeds each evaluator coordinate.
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterMapping {
    /// Study parameter name per evaluator coordinate.
    study_names: Vec<String>,
}

impl ParameterMapping {
    /// Matches a study's parameters to an evaluator's: by name when every evaluator name is
    /// in the study (any order), else by position when the counts agree (a study made with
    /// other names; the second value is a warning to log), else an error naming both lists.
    pub fn new(
        study_names: &[String],
        evaluator_parameters: &[Parameter],
    ) -> Result<(ParameterMapping, Option<String>), String> {
        let by_name = evaluator_parameters.iter().all(|p| study_names.contains(&p.name));
        if by_name && study_names.len() == evaluator_parameters.len() {
            let names = evaluator_parameters.iter().map(|p| p.name.clone()).collect();
            return Ok((ParameterMapping { study_names: names }, None));
        }
        let evaluator_names: Vec<&str> = evaluator_parameters.iter().map(|p| p.name.as_str()).collect();
        if study_names.len() == evaluator_parameters.len() {
            let warning = format!(
                "study parameters {study_names:?} differ from the evaluator's {evaluator_names:?}; mapping them by position"
            );
            return Ok((ParameterMapping { study_names: study_names.to_vec() }, Some(warning)));
        }
        Err(format!(
            "the study has {} parameters {study_names:?}; the evaluator takes {} {evaluator_names:?}",
            study_names.len(),
            evaluator_parameters.len()
        ))
    }

    /// The evaluator's input for a trial's parameter map.
    pub fn point(&self, parameters: &HashMap<String, f64>) -> Result<Vec<f64>, String> {
        self.study_names
            .iter()
            .map(|name| {
                parameters.get(name).copied().ok_or_else(|| format!("trial has no parameter `{name}`"))
            })
            .collect()
    }

    /// A parameter map (study names) for evaluator-ordered values.
    pub fn named(&self, values: &[f64]) -> HashMap<String, f64> {
        self.study_names.iter().cloned().zip(values.iter().copied()).collect()
    }
}

/// Runs `config.concurrency` pull loops on `config.study` until `shutdown` completes, the
/// study reaches `max_trials`, or every loop has stopped on an error; returns the totals.
/// Fails up front if the configuration is invalid or the study cannot be fetched or does not
/// fit the evaluator.
pub async fn run<S: TrialService>(
    service: S,
    evaluator: Arc<dyn Evaluator>,
    config: WorkerConfig,
    observer: Arc<dyn Observer>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<WorkerSummary, WorkerError> {
    config.validate()?;
    let mut setup_rng = WorkerRng::seed_from_u64(config.seed ^ 0x5eed);
    let study = with_retry(&config.retry, &mut setup_rng, None, || service.get_study(&config.study))
        .await
        .map_err(|status| WorkerError::rpc("GetStudy", &status))?;
    let mapping = mapping_for(&study, &config.study, evaluator.as_ref())?;
    let (stop_sender, stop) = watch::channel(false);
    let watcher = tokio::spawn(async move {
        shutdown.await;
        let _ = stop_sender.send(true);
    });
    let config = Arc::new(config);
    let mapping = Arc::new(mapping);
    let mut loops = JoinSet::new();
    let budget = Arc::new(std::sync::Mutex::new(Budget::default()));
    for slot in 0..config.concurrency {
        let pull_loop = PullLoop {
            slot,
            worker_id: identity::worker_id(&config.worker_id_prefix, slot),
            service: service.clone(),
            evaluator: Arc::clone(&evaluator),
            config: Arc::clone(&config),
            mapping: Arc::clone(&mapping),
            observer: Arc::clone(&observer),
            stop: stop.clone(),
            // Two streams per slot: the noise stream is consumed only by noise, so retries
            // (which draw jitter) cannot change which noise a trial gets.
            noise_rng: slot_rng(config.seed, 2 * slot),
            jitter_rng: slot_rng(config.seed, 2 * slot + 1),
            budget: Arc::clone(&budget),
        };
        loops.spawn(pull_loop.run());
    }
    let mut summary = WorkerSummary::default();
    while let Some(joined) = loops.join_next().await {
        match joined {
            Ok(outcome) => {
                summary.completed += outcome.completed;
                summary.failed += outcome.failed;
                summary.rejected_reports += outcome.rejected;
                if let StopReason::Error(error) = outcome.reason {
                    summary.errors.push((outcome.slot, error));
                }
            }
            Err(join_error) => summary
                .errors
                .push((usize::MAX, WorkerError::Config(format!("a pull loop panicked: {join_error}")))),
        }
    }
    watcher.abort();
    Ok(summary)
}

/// Checks the study against the evaluator and builds the mapping.
fn mapping_for(
    study: &Study,
    study_name: &str,
    evaluator: &dyn Evaluator,
) -> Result<ParameterMapping, WorkerError> {
    let incompatible = |reason: String| WorkerError::Incompatible {
        study: study_name.to_string(),
        evaluator: evaluator.name().to_string(),
        reason,
    };
    let names: Vec<String> = study
        .spec
        .as_ref()
        .map(|spec| spec.parameters.iter().map(|p| p.name.clone()).collect())
        .unwrap_or_default();
    let (mapping, warning) = ParameterMapping::new(&names, evaluator.parameters()).map_err(incompatible)?;
    if let Some(warning) = warning {
        tracing::warn!(study = study_name, "{warning}");
    }
    Ok(mapping)
}

/// The trials this run's loops hold, shared by the loops so that together they take exactly
/// `max_trials − completed` more trials rather than one each when the budget is nearly spent.
#[derive(Debug, Default)]
struct Budget {
    /// Trials leased (or about to be) and not yet reported.
    in_flight: u64,
    /// Values this run reported and the server acknowledged.
    completed_here: u64,
    /// The study's COMPLETED count when the run started.
    completed_at_start: Option<u64>,
}

impl Budget {
    /// Claims one trial of `max_trials` if the study's count (the larger of the server's
    /// `completed_count`, which may be stale by the reports that landed since it was read,
    /// and this run's own tally) plus the trials in flight leaves room for it.
    fn try_claim(&mut self, completed_count: u64, max_trials: u64) -> bool {
        let start = *self.completed_at_start.get_or_insert(completed_count);
        let completed = completed_count.max(start + self.completed_here);
        if completed + self.in_flight >= max_trials {
            return false;
        }
        self.in_flight += 1;
        true
    }

    /// Returns a claim: the trial completed (`completed`) or did not (failed, refused, or no
    /// trial was handed out).
    fn release(&mut self, completed: bool) {
        self.in_flight = self.in_flight.saturating_sub(1);
        if completed {
            self.completed_here += 1;
        }
    }
}

/// What one loop did.
struct LoopOutcome {
    slot: usize,
    completed: u64,
    failed: u64,
    rejected: u64,
    reason: StopReason,
}

/// One pull loop and everything it owns.
struct PullLoop<S> {
    slot: usize,
    worker_id: String,
    service: S,
    evaluator: Arc<dyn Evaluator>,
    config: Arc<WorkerConfig>,
    mapping: Arc<ParameterMapping>,
    observer: Arc<dyn Observer>,
    stop: watch::Receiver<bool>,
    noise_rng: WorkerRng,
    jitter_rng: WorkerRng,
    budget: Arc<std::sync::Mutex<Budget>>,
}

impl<S: TrialService> PullLoop<S> {
    /// Suggest → evaluate → Report until told to stop.
    async fn run(mut self) -> LoopOutcome {
        let mut outcome = LoopOutcome {
            slot: self.slot,
            completed: 0,
            failed: 0,
            rejected: 0,
            reason: StopReason::Shutdown,
        };
        outcome.reason = self.pull(&mut outcome).await;
        self.observer.observe(&WorkerEvent::LoopStopped { slot: self.slot, reason: outcome.reason.clone() });
        outcome
    }

    /// The loop proper; returns why it ended.
    async fn pull(&mut self, outcome: &mut LoopOutcome) -> StopReason {
        loop {
            if self.stopping() {
                return StopReason::Shutdown;
            }
            let claimed = self.config.max_trials.is_some();
            if let Some(max_trials) = self.config.max_trials {
                let study =
                    with_retry(&self.config.retry, &mut self.jitter_rng, Some(&mut self.stop), || {
                        self.service.get_study(&self.config.study)
                    })
                    .await;
                match study {
                    Ok(study) => {
                        if !self.lock_budget().try_claim(study.completed_count, max_trials) {
                            return StopReason::MaxTrialsReached;
                        }
                    }
                    Err(_) if self.stopping() => return StopReason::Shutdown,
                    Err(status) if is_final(&status) => {
                        return StopReason::Error(WorkerError::rpc("GetStudy", &status))
                    }
                    Err(status) => {
                        self.pause_after_error("GetStudy", &status).await;
                        continue;
                    }
                }
            }
            let suggested =
                with_retry(&self.config.retry, &mut self.jitter_rng, Some(&mut self.stop), || {
                    self.service.suggest(&self.config.study, &self.worker_id, 1)
                })
                .await;
            let trials = match suggested {
                Ok(trials) if !trials.is_empty() => trials,
                other => {
                    if claimed {
                        self.lock_budget().release(false);
                    }
                    match other {
                        Ok(_) => {}
                        Err(_) if self.stopping() => return StopReason::Shutdown,
                        // The study is gone or we may not use it: retrying cannot help.
                        Err(status) if is_final(&status) => {
                            return StopReason::Error(WorkerError::rpc("Suggest", &status))
                        }
                        // Anything else (a deadline, an overloaded or restarting server, a
                        // model that failed this once) must not end the loop: wait, then ask
                        // again.
                        Err(status) => {
                            self.pause_after_error("Suggest", &status).await;
                            continue;
                        }
                    }
                    Vec::new()
                }
            };
            if trials.is_empty() {
                let mut stop = self.stop.clone();
                tokio::select! {
                    () = tokio::time::sleep(self.config.idle_wait) => {}
                    _ = stop.wait_for(|stopping| *stopping) => {}
                }
                continue;
            }
            // Trials already leased, even if a stop arrived meanwhile: finish them.
            for trial in trials {
                let processed = self.process(trial, outcome).await;
                if claimed {
                    self.lock_budget().release(matches!(processed, Ok(true)));
                }
                if let Err(error) = processed {
                    return StopReason::Error(error);
                }
            }
        }
    }

    /// After an RPC error the loop survives: logs it and waits the backoff's ceiling (or
    /// until a stop), so a persistent error costs one call per 10 s, not a spin.
    async fn pause_after_error(&mut self, operation: &'static str, status: &Status) {
        tracing::warn!(slot = self.slot, code = ?status.code(), message = status.message(), "{operation} failed; asking again");
        let wait = self.config.retry.backoff.ceiling(self.config.retry.max_retries);
        let mut stop = self.stop.clone();
        tokio::select! {
            () = tokio::time::sleep(wait) => {}
            _ = stop.wait_for(|stopping| *stopping) => {}
        }
    }

    /// Whether a stop was requested.
    fn stopping(&self) -> bool {
        *self.stop.borrow()
    }

    /// The run's shared budget. A loop that panicked while holding it left only counters
    /// behind, so a poisoned lock is still usable.
    fn lock_budget(&self) -> std::sync::MutexGuard<'_, Budget> {
        self.budget.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Evaluates and reports one trial; `Ok(true)` when a value was acknowledged. Only a
    /// study that vanished is an error for the loop.
    async fn process(&mut self, trial: Trial, outcome: &mut LoopOutcome) -> Result<bool, WorkerError> {
        let trial_id = trial.id;
        self.observer.observe(&WorkerEvent::TrialStarted { slot: self.slot, trial_id });
        let started = Instant::now();
        let mut executed = None;
        let result: Result<f64, String> = match self.mapping.point(&trial.parameters) {
            Err(reason) => Err(reason),
            Ok(commanded) => {
                match perturb(
                    &commanded,
                    self.evaluator.parameters(),
                    self.config.input_noise,
                    &mut self.noise_rng,
                ) {
                    Err(error) => Err(error.to_string()),
                    Ok(point) => {
                        let evaluation_seed: u64 = self.noise_rng.random();
                        executed = Some(point.clone());
                        self.evaluate_with_heartbeats(&trial, point, evaluation_seed)
                            .await
                            .map_err(|e| e.to_string())
                    }
                }
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        let request = self.report_request(trial_id, &result, executed.as_deref(), seconds);
        // Report is idempotent: resend on every transient status, even while stopping (the
        // evaluation is done; only the server's final word may drop it).
        let policy = self.config.retry.for_reports();
        let reply = with_retry_on(&policy, &mut self.jitter_rng, None, retry::is_transient, || {
            self.service.report(request.clone())
        })
        .await;
        match (reply, result) {
            (Ok(_), Ok(value)) => {
                outcome.completed += 1;
                self.observer.observe(&WorkerEvent::TrialCompleted {
                    slot: self.slot,
                    trial_id,
                    value,
                    seconds,
                });
                return Ok(true);
            }
            (Ok(_), Err(reason)) => {
                outcome.failed += 1;
                self.observer.observe(&WorkerEvent::TrialFailed { slot: self.slot, trial_id, reason });
            }
            (Err(status), _) => {
                outcome.rejected += 1;
                let error = WorkerError::rpc("Report", &status);
                self.observer.observe(&WorkerEvent::ReportRejected {
                    slot: self.slot,
                    trial_id,
                    error: error.clone(),
                });
                if matches!(status.code(), Code::NotFound | Code::Unauthenticated | Code::PermissionDenied) {
                    return Err(error);
                }
            }
        }
        Ok(false)
    }

    /// The Report for a result: a value or a failure, `x + ε` when noise was added, and
    /// notes on who evaluated it and how long it took.
    fn report_request(
        &self,
        trial_id: u64,
        result: &Result<f64, String>,
        executed: Option<&[f64]>,
        seconds: f64,
    ) -> ReportRequest {
        let outcome = match result {
            Ok(value) => report_request::Outcome::Value(*value),
            Err(reason) => {
                report_request::Outcome::Failure(Failure { reason: clip(reason, MAX_REASON_BYTES) })
            }
        };
        let executed_parameters = match executed {
            Some(point) if self.config.input_noise > 0.0 => self.mapping.named(point),
            _ => HashMap::new(),
        };
        let mut metadata = HashMap::from([
            ("worker_id".to_string(), self.worker_id.clone()),
            ("evaluator".to_string(), self.evaluator.name().to_string()),
            ("eval_seconds".to_string(), format!("{seconds:.6}")),
        ]);
        if self.config.input_noise > 0.0 {
            metadata.insert("input_noise".to_string(), self.config.input_noise.to_string());
        }
        if self.config.original_noise {
            metadata.insert("original_noise".to_string(), "true".to_string());
        }
        ReportRequest {
            study: self.config.study.clone(),
            trial_id,
            outcome: Some(outcome),
            executed_parameters,
            metadata,
        }
    }

    /// Evaluates `point` on the blocking pool, heartbeating the trial while it runs.
    async fn evaluate_with_heartbeats(
        &mut self,
        trial: &Trial,
        point: Vec<f64>,
        seed: u64,
    ) -> Result<f64, EvalError> {
        let evaluator = Arc::clone(&self.evaluator);
        let original_noise = self.config.original_noise;
        let mut evaluation = tokio::task::spawn_blocking(move || {
            if original_noise {
                evaluator.evaluate_noisy(&point, &mut WorkerRng::seed_from_u64(seed))
            } else {
                evaluator.evaluate(&point)
            }
        });
        let mut lease_expire_time = trial.lease_expire_time;
        let mut heartbeating = true;
        loop {
            let wait = heartbeat_wait(lease_expire_time, self.config.heartbeat_fraction, SystemTime::now());
            tokio::select! {
                joined = &mut evaluation => {
                    return joined.unwrap_or_else(|join_error| Err(EvalError::Undefined {
                        evaluator: self.evaluator.name().to_string(),
                        reason: format!("the evaluation panicked: {join_error}"),
                    }));
                }
                () = tokio::time::sleep(wait.unwrap_or(Duration::MAX)), if heartbeating && wait.is_some() => {
                    match self.service.heartbeat(&self.config.study, trial.id, &self.worker_id).await {
                        Ok(updated) => {
                            tracing::debug!(slot = self.slot, trial_id = trial.id, "heartbeat extended the lease");
                            lease_expire_time = updated.lease_expire_time;
                        }
                        Err(status) => {
                            let error = WorkerError::rpc("Heartbeat", &status);
                            self.observer.observe(&WorkerEvent::HeartbeatFailed { slot: self.slot, trial_id: trial.id, error });
                            // A transient failure is retried at the next (shorter) interval;
                            // anything else (trial no longer ours) ends heartbeating.
                            heartbeating = retry::is_retryable(&status);
                        }
                    }
                }
            }
        }
    }
}

/// Shortest wait between heartbeats, so an expired or nearly expired lease is not hammered.
const MIN_HEARTBEAT_WAIT: Duration = Duration::from_millis(100);

/// How long to wait before the next heartbeat: `fraction` of the lease time left at `now`, at
/// least [`MIN_HEARTBEAT_WAIT`]; `None` when the trial has no lease to keep alive.
pub fn heartbeat_wait(
    lease_expire_time: Option<prost_types::Timestamp>,
    fraction: f64,
    now: SystemTime,
) -> Option<Duration> {
    let expires = SystemTime::try_from(lease_expire_time?).ok()?;
    let remaining = expires.duration_since(now).unwrap_or(Duration::ZERO);
    Some(remaining.mul_f64(fraction).max(MIN_HEARTBEAT_WAIT))
}

/// Statuses that end a pull loop: the study is gone, or this worker may not use it. Every
/// other error is waited out.
fn is_final(status: &Status) -> bool {
    matches!(
        status.code(),
        Code::NotFound | Code::Unauthenticated | Code::PermissionDenied | Code::InvalidArgument
    )
}

/// The server refuses failure reasons above 4096 bytes; a worker sends at most this many
/// (an evaluator's error can carry a whole traceback).
const MAX_REASON_BYTES: usize = 4000;

/// `text` cut to at most `max` bytes on a character boundary, marked when cut.
fn clip(text: &str, max: usize) -> String {
    if text.len() <= max {
        return text.to_string();
    }
    let mut end = max.saturating_sub(3);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &text[..end])
}

#[cfg(test)]
mod clip_tests {
    #[test]
    fn long_reasons_are_cut_on_a_character_boundary() {
        assert_eq!(super::clip("short", 10), "short");
        let long = "é".repeat(3000);
        let cut = super::clip(&long, 4000);
        assert!(cut.len() <= 4000 && cut.ends_with('…'));
    }
}
