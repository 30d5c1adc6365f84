//! The per-study model cache: which model a Suggest or GetRecommendation uses, and when the
//! hyperparameters are re-sampled.
//!
//! A *fit* samples the hyperparameters (MCMC: hundreds of milliseconds at n = 100, seconds
//! at n = 200). *Conditioning* keeps the newest fit's hyperparameter samples and refactorizes
//! them on the current data (about a millisecond at n = 100). Per study:
//! - **Single flight.** At most one fit runs. It is a detached task: it finishes and lands
//!   in the cache even when every caller that wanted it is gone (cancelled, past its
//!   deadline), so retries never start a second fit. When reports arrived while it ran, it
//!   fits again: one fit per burst of reports, the newest data superseding the older.
//! - **BACKGROUND studies** (the default): once a study has a fit, a Suggest on changed data
//!   takes the newest fit conditioned on all current data and never waits for MCMC.
//!   Concurrent callers share one conditioning per data version.
//! - **SYNCHRONOUS studies**: a Suggest waits for a fit on the data version it saw, as the
//!   paper ran it, so a seed and a history give the same trials.
//! - **The answer after the fit.** Each fit's recommendation is computed and appended to
//!   the study's history after the fit is in the cache and its waiters have it: a
//!   SYNCHRONOUS Suggest waits for the fit, not for the answer search (0.7–0.9× a refit at
//!   n = 100, d = 4). The loop holds the study's single flight until the answer is
//!   recorded, so answers never pile up behind fits.
//! - **Memory.** Models are evicted least recently used when their total size passes a
//!   budget. The warm start (the hyperparameter samples, a few hundred bytes) stays, so a
//!   study that comes back refits from where its chain was, or, with no reports since, has
//!   its fit rebuilt from the store (below).
//! - **Warm across processes.** Each fit also leaves its warm start in the store (its
//!   hyperparameter samples and the seed of its lazy state), and each fit starts from the
//!   store's when that is newer than any model of the study the process holds: the first
//!   fit in a new process (after a restart or an eviction) and a replica's fit after another
//!   replica fitted the study start where the study's newest fit ended and burn in as a
//!   refit does, not from the prior with a cold start's budget. When that stored fit read
//!   the study's current data, it is rebuilt instead of refitted
//!   (a factorization per sample, no MCMC), and is the same model: a SYNCHRONOUS study
//!   proposes after a restart what it would have proposed had the server never stopped,
//!   wherever the stop fell, provided the fit's warm start was written (just after the fit,
//!   beside its answer). A BACKGROUND study whose stored fit is older, but no staler than
//!   [`max_staleness`] allows, gets that fit rebuilt on the current data as a stand-in,
//!   which serves Suggests at once while the loop fits the current data.
//! - **One fit per data version across replicas.** Sampling takes the study's fit claim
//!   ([`Store::claim_fit`]); a replica that finds another holding it waits for that fit's
//!   warm start and rebuilds the fit from it, so replicas sharing a database sample each
//!   data version of a study once.

use crate::error::ServiceError;
use crate::points::dataset;
use crate::store::{AdvisoryLock, FitClaim, HyperparameterSample, Store, StoredWarmStart, StudyRecord};
use robopt_engine::config::StrategyKind;
use robopt_engine::rng::{stage_rng, Stage};
use robopt_engine::space::SearchSpace;
use robopt_engine::strategy::MODEL_MAX_OBSERVATIONS;
use robopt_engine::strategy::{build_strategy, FittedModel, Strategy, WarmStart};
use robopt_proto::v1 as pb;
use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::{Notify, Semaphore};

/// A fit that landed, with the study as it read it (for the answer's history entry).
struct LandedFit {
    fitted: CachedModel,
    record: StudyRecord,
    parts: EngineParts,
    /// Rebuilt from the store's warm start, not sampled: on older data than the study's (a
    /// stand-in until the fit that follows it) or on the very data its fit saw.
    adopted: Option<Adopted>,
    /// The study's fit claim among replicas, held until this fit's warm start is written.
    claim: Option<Box<AdvisoryLock>>,
}

/// Where a fit starts ([`ModelCache::starting_point`]).
struct StartingPoint {
    /// The chain's start.
    warm_start: Option<WarmStart>,
    /// Rebuild the stored fit (of this data version) instead of sampling.
    adopt: Option<(u64, Adopted)>,
    /// `warm_start` is the store's, not this process's own.
    from_store: bool,
}

/// How a [`LandedFit`] rebuilt from the store relates to the study's data.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Adopted {
    /// The stored fit read the study's current data: it is that fit, answer included.
    Current,
    /// The stored fit is older: its samples conditioned on the current data serve
    /// BACKGROUND Suggests while the loop fits the current data.
    Older,
}

/// A model and the data it stands for.
#[derive(Clone)]
pub struct CachedModel {
    /// The study's `data_version` the model was fitted or conditioned on.
    pub data_version: u64,
    /// The model.
    pub model: Arc<dyn FittedModel>,
    /// Trial id of each observation of the dataset, in dataset order.
    pub trial_ids: Vec<u64>,
    /// Which fit of the study the hyperparameters come from (conditioned models keep their
    /// fit's): models of one fit condition from each other, carrying their shared state.
    pub fit_generation: u64,
}

/// How long a fit waits for another replica's fit of the study (its claim) before it samples
/// anyway: past any sane fit at high d. A replica that dies lets go at once; this bounds
/// the wait on one that hangs with its connection open.
const CLAIM_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// How often a fit waiting for another replica's looks for it in the store.
const CLAIM_POLL: std::time::Duration = std::time::Duration::from_millis(20);

/// How many reports a BACKGROUND study's hyperparameters may lag behind its data before a
/// Suggest waits for the running refit: one per 20 observations, at least one. A fit lagging
/// far behind serves proposals from outdated length scales and noise; with evaluations
/// faster than a refit (the quick suite's native problems) an unbounded lag measurably hurt
/// push4. Evaluations slower than a refit (robots, simulators) never reach the bound.
///
/// The bound is relative to what the model sees: a large study's model holds at most
/// [`MODEL_MAX_OBSERVATIONS`] of its trials, so 5 000 trials do not license 250 reports of lag.
pub fn max_staleness(completed: u64) -> u64 {
    (completed.min(MODEL_MAX_OBSERVATIONS as u64) / 20).max(1)
}

/// What the engine needs to know about a study, decoded once from its stored spec.
#[derive(Clone)]
pub struct EngineParts {
    /// The search space.
    pub space: SearchSpace,
    /// The strategy built from the spec's settings.
    pub strategy: Arc<dyn Strategy>,
    /// The study's seed.
    pub seed: u64,
    /// Whether the goal is MAXIMIZE (values are negated for the engine).
    pub maximize: bool,
    /// Whether a Suggest waits for a fit on exactly its data (see the module docs).
    pub synchronous: bool,
    /// SOBOL or RANDOM: proposals need no data, so a Suggest needs no model.
    pub model_free: bool,
    /// Whether the model places a trial at its reported executed parameters.
    pub models_executed_points: bool,
}

impl EngineParts {
    /// Decodes the stored spec of `record`.
    pub fn of(record: &StudyRecord) -> Result<Self, ServiceError> {
        let spec = record
            .spec
            .as_ref()
            .ok_or_else(|| ServiceError::Internal(format!("study {:?} has no stored spec", record.name)))?;
        let (space, settings) = crate::spec::engine_view(spec).map_err(ServiceError::InvalidArgument)?;
        let strategy = build_strategy(&settings, &space)?;
        // A model-free strategy's "fit" is a scan of the data: nothing to do in the background.
        let model_free = matches!(strategy.kind(), StrategyKind::Sobol | StrategyKind::Random);
        Ok(Self {
            space,
            strategy,
            seed: settings.seed,
            maximize: spec.goal == pb::Goal::Maximize as i32,
            synchronous: model_free || crate::spec::synchronous_refit(spec),
            model_free,
            models_executed_points: !model_free && settings.use_executed_parameters,
        })
    }

    /// `trial` as a reply carries it: with where this study's model places it
    /// (`Trial.model_input`, never stored).
    pub fn marked(&self, mut trial: pb::Trial) -> pb::Trial {
        trial.model_input =
            crate::points::model_input(&self.space, self.models_executed_points, self.model_free, &trial)
                as i32;
        trial
    }
}

/// Bounds engine work to the number of cores, whatever the number of requests.
#[derive(Clone)]
pub struct CpuPool {
    slots: Arc<Semaphore>,
}

impl CpuPool {
    /// A pool of `threads` slots (at least one).
    pub fn new(threads: usize) -> Self {
        Self { slots: Arc::new(Semaphore::new(threads.max(1))) }
    }

    /// Runs CPU-bound engine work on the blocking pool once a slot is free.
    pub async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, ServiceError> {
        let _permit = self.slots.acquire().await.map_err(|_| ServiceError::ShuttingDown)?;
        tokio::task::spawn_blocking(work)
            .await
            .map_err(|err| ServiceError::Internal(format!("engine task failed: {err}")))
    }

    /// Stops new work from starting: callers get UNAVAILABLE.
    pub fn close(&self) {
        self.slots.close();
    }
}

/// Runs blocking storage work (scans, decodes) off the async reactor.
pub async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> Result<T, ServiceError> + Send + 'static,
) -> Result<T, ServiceError> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|err| ServiceError::Internal(format!("storage task failed: {err}")))?
}

/// The study's completed trials as the model's dataset ([`dataset`]), with their trial ids:
/// a scan of every trial (the store keeps it off the reactor), mapped on the blocking pool.
pub async fn read_dataset(
    store: &Store,
    study_id: u64,
    parts: &EngineParts,
) -> Result<(robopt_engine::strategy::Dataset, Vec<u64>), ServiceError> {
    let trials = store.trials(study_id).await?;
    let (space, maximize) = (parts.space.clone(), parts.maximize);
    blocking(move || Ok(dataset(&space, maximize, &trials))).await
}

/// Counters for tests and logs.
#[derive(Debug, Default)]
pub struct CacheStats {
    /// Full fits started.
    pub fits_started: AtomicU64,
    /// Full fits that landed in the cache.
    pub fits_completed: AtomicU64,
    /// Conditionings of a fit on newer data.
    pub conditionings: AtomicU64,
    /// Models evicted to stay within the memory budget.
    pub evictions: AtomicU64,
    /// Fits whose answer was computed and appended to the study's history.
    pub answers_recorded: AtomicU64,
    /// Fits that started from a warm start read from the store: newer than any model of the
    /// study this process held (none after a restart or an eviction, or another replica's).
    pub warm_starts_read: AtomicU64,
    /// Stored fits rebuilt from their warm start instead of sampled (see the module docs).
    pub fits_adopted: AtomicU64,
    /// Fits that found the study's fit claim held and waited for it: by another replica, or
    /// by this process's previous fit of the study until that fit's samples are stored.
    pub claims_waited: AtomicU64,
}

#[derive(Default)]
struct SlotState {
    /// The newest full fit.
    fitted: Option<CachedModel>,
    /// The newest model, fitted or conditioned; its version is ≥ `fitted`'s.
    latest: Option<CachedModel>,
    /// The hyperparameter samples of the newest fit; outlives eviction.
    warm_start: Option<WarmStart>,
    fit_running: bool,
    /// The newest data version a caller asked a model for: a running fit loop goes on
    /// until it has fitted at least this (callers record it under the slot lock before
    /// they look for a running fit, so none is left waiting on a loop that stopped early).
    wanted: u64,
    /// Data version and message of the last fit that failed.
    failure: Option<(u64, String)>,
    /// Fits installed so far.
    generations: u64,
    last_used: u64,
    bytes: usize,
}

impl SlotState {
    fn install(&mut self, mut model: CachedModel, fitted: bool) {
        if fitted {
            self.generations += 1;
            model.fit_generation = self.generations;
            self.warm_start = model.model.warm_start();
            self.failure = None;
            if self.fitted.as_ref().is_none_or(|f| f.data_version <= model.data_version) {
                self.fitted = Some(model.clone());
            }
        }
        if self.latest.as_ref().is_none_or(|l| l.data_version <= model.data_version) {
            self.latest = Some(model);
        }
        // Models of one fit share their factor rows and moments, so the larger stands for
        // both; models of different fits share nothing.
        let fitted = self.fitted.as_ref().map_or(0, |m| m.model.memory_bytes());
        let latest = self.latest.as_ref().map_or(0, |m| m.model.memory_bytes());
        let same_fit = match (&self.fitted, &self.latest) {
            (Some(f), Some(l)) => f.fit_generation == l.fit_generation,
            _ => false,
        };
        self.bytes = if same_fit { fitted.max(latest) } else { fitted + latest };
    }
}

#[derive(Default)]
struct Slot {
    state: Mutex<SlotState>,
    /// Woken when a fit lands or fails.
    changed: Notify,
    /// Woken (one permit) when a caller asks for newer data than it asked before, so a fit
    /// loop recording an answer goes on to the next fit.
    wanted_raised: Notify,
    /// One conditioning at a time per study; later callers take its result.
    conditioning: tokio::sync::Mutex<()>,
}

impl Slot {
    fn lock(&self) -> MutexGuard<'_, SlotState> {
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// The cache of every study's model (see the module docs).
pub struct ModelCache {
    store: Store,
    cpu: CpuPool,
    slots: Mutex<HashMap<u64, Arc<Slot>>>,
    budget_bytes: usize,
    clock: AtomicU64,
    stats: CacheStats,
    /// Tests hold answers here (no permits) to see who waits for them.
    #[cfg(test)]
    answer_gate: Mutex<Option<Arc<Semaphore>>>,
}

impl ModelCache {
    /// A cache over `store` running engine work on `cpu`, holding at most about
    /// `budget_bytes` of models.
    pub fn new(store: Store, cpu: CpuPool, budget_bytes: usize) -> Arc<Self> {
        Arc::new(Self {
            store,
            cpu,
            slots: Mutex::default(),
            budget_bytes,
            clock: AtomicU64::new(0),
            stats: CacheStats::default(),
            #[cfg(test)]
            answer_gate: Mutex::default(),
        })
    }

    /// The counters (read by the cache's tests).
    #[cfg(test)]
    pub fn stats(&self) -> &CacheStats {
        &self.stats
    }

    /// Makes every fit's answer wait for a permit of `gate` before it is computed.
    #[cfg(test)]
    pub fn hold_answers(&self, gate: Arc<Semaphore>) {
        *self.answer_gate.lock().unwrap_or_else(|p| p.into_inner()) = Some(gate);
    }

    fn slots(&self) -> MutexGuard<'_, HashMap<u64, Arc<Slot>>> {
        self.slots.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn slot(&self, study_id: u64) -> Arc<Slot> {
        self.slots().entry(study_id).or_default().clone()
    }

    /// Drops everything cached for a deleted study.
    pub fn forget(&self, study_id: u64) {
        self.slots().remove(&study_id);
    }

    /// The study's model for data version `record.data_version` or newer. BACKGROUND: the
    /// newest fit conditioned on the current data (waiting only for a study's first fit);
    /// SYNCHRONOUS: a fit on at least that version. Either way a refit is started when the
    /// data moved and none is running.
    pub async fn model(
        self: &Arc<Self>,
        record: &StudyRecord,
        parts: &EngineParts,
    ) -> Result<CachedModel, ServiceError> {
        self.model_with(record, parts, parts.synchronous).await
    }

    /// The study's model fitted on at least `record.data_version`, whatever the refit mode:
    /// for answers that must not rest on stale hyperparameters (the recommendation: a
    /// conditioned fit keeps the old learned noise, and on fast evaluators its answer was
    /// measurably worse), and that are asked rarely enough to wait.
    pub async fn fitted_model(
        self: &Arc<Self>,
        record: &StudyRecord,
        parts: &EngineParts,
    ) -> Result<CachedModel, ServiceError> {
        self.model_with(record, parts, true).await
    }

    async fn model_with(
        self: &Arc<Self>,
        record: &StudyRecord,
        parts: &EngineParts,
        synchronous: bool,
    ) -> Result<CachedModel, ServiceError> {
        let slot = self.slot(record.id);
        let wanted = record.data_version;
        loop {
            let notified = slot.changed.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            let condition_from = {
                let mut state = slot.lock();
                state.last_used = self.clock.fetch_add(1, Ordering::Relaxed);
                if wanted > state.wanted {
                    state.wanted = wanted;
                    slot.wanted_raised.notify_one();
                }
                let fitted_version = state.fitted.as_ref().map(|f| f.data_version);
                let fresh_enough = fitted_version
                    .is_some_and(|v| wanted.saturating_sub(v) <= max_staleness(record.completed_count));
                if fitted_version.is_some_and(|v| v >= wanted) || (!synchronous && fresh_enough) {
                    if let Some(latest) = state.latest.as_ref().filter(|l| l.data_version >= wanted) {
                        return Ok(latest.clone());
                    }
                }
                // The same data would fail the same way (the fit's seed is a function of the
                // data): answer with the failure instead of refitting per call.
                let failed =
                    state.failure.as_ref().filter(|(version, _)| *version >= wanted).map(|(_, m)| m.clone());
                if fitted_version.is_none_or(|v| v < wanted) && !state.fit_running && failed.is_none() {
                    state.fit_running = true;
                    self.stats.fits_started.fetch_add(1, Ordering::Relaxed);
                    tokio::spawn(Arc::clone(self).fit_loop(
                        Arc::clone(&slot),
                        record.id,
                        record.name.clone(),
                    ));
                }
                match (&state.fitted, synchronous) {
                    // Too stale: wait for the running fit, unless it failed (then the old
                    // hyperparameters beat an error).
                    (Some(fitted), false) if fresh_enough || failed.is_some() => Some(fitted.clone()),
                    _ => match failed {
                        Some(message) if !state.fit_running => {
                            return Err(ServiceError::Internal(format!("the model fit failed: {message}")));
                        }
                        _ => None,
                    },
                }
            };
            match condition_from {
                Some(fitted) => return self.conditioned(&slot, fitted, record, parts).await,
                None => notified.await,
            }
        }
    }

    /// `fitted` conditioned on the study's data at `record.data_version` (or newer), shared
    /// by concurrent callers.
    async fn conditioned(
        &self,
        slot: &Slot,
        fitted: CachedModel,
        record: &StudyRecord,
        parts: &EngineParts,
    ) -> Result<CachedModel, ServiceError> {
        let _single = slot.conditioning.lock().await;
        let fitted = {
            let state = slot.lock();
            if let Some(latest) = state.latest.as_ref().filter(|l| l.data_version >= record.data_version) {
                return Ok(latest.clone());
            }
            // A fit may have landed while this call waited: condition the newest. The latest
            // model of that fit is the better start: it already carries the fit's shared
            // state (candidate set, ĝ) up to its own data, so only newer reports remain.
            let fitted = state.fitted.clone().unwrap_or(fitted);
            match &state.latest {
                Some(latest) if latest.fit_generation == fitted.fit_generation => latest.clone(),
                _ => fitted,
            }
        };
        // The trials are read after the record, so they hold at least its data.
        let (data, trial_ids) = read_dataset(&self.store, record.id, parts).await?;
        let model = fitted.model.clone();
        let model = self.cpu.run(move || model.condition_on(&data)).await??;
        self.stats.conditionings.fetch_add(1, Ordering::Relaxed);
        let conditioned = CachedModel {
            data_version: record.data_version,
            model,
            trial_ids,
            fit_generation: fitted.fit_generation,
        };
        slot.lock().install(conditioned.clone(), false);
        self.enforce_budget(record.id);
        Ok(conditioned)
    }

    /// Fits until the fit is on the study's newest data, installing each fit as it lands.
    /// Detached from any request (see the module docs).
    ///
    /// Each fit's answer is recorded beside the next fit rather than before it, so a
    /// SYNCHRONOUS Suggest on newer data waits for its own fit only. Answers still land in
    /// fit order, one at a time (the next starts when the last is recorded), and the loop
    /// holds the study's single flight until the last one is recorded.
    async fn fit_loop(self: Arc<Self>, slot: Arc<Slot>, study_id: u64, name: String) {
        let mut answer: Option<Pin<Box<dyn Future<Output = ()> + Send + '_>>> = None;
        loop {
            let fitting = async {
                let landed = self.fit_once(&slot, study_id, &name).await;
                self.install(&slot, &name, landed)
            };
            let landed = match answer.take() {
                Some(previous) => tokio::join!(fitting, previous).0,
                None => fitting.await,
            };
            answer = landed.map(|landed| Box::pin(self.record_answer(landed)) as Pin<Box<_>>);
            // Stop only with no answer left to record; with one, record it and look again
            // (a caller may have committed newer data meanwhile).
            let behind = loop {
                let behind = self.still_behind(&slot, study_id, &name, answer.is_none()).await;
                match answer.take() {
                    Some(mut pending) if !behind => {
                        tokio::select! {
                            () = &mut pending => {}
                            // Newer data wanted: fit it beside this answer.
                            () = slot.wanted_raised.notified() => answer = Some(pending),
                        }
                    }
                    pending => {
                        answer = pending;
                        break behind;
                    }
                }
            };
            slot.changed.notify_waiters();
            self.enforce_budget(study_id);
            if !behind {
                return;
            }
            self.stats.fits_started.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Puts a fit that landed into the slot and lets its waiters go on; a failure is kept
    /// for them instead. Returns what the fit's answer needs.
    fn install(
        &self,
        slot: &Slot,
        name: &str,
        landed: Result<Option<LandedFit>, (u64, ServiceError)>,
    ) -> Option<LandedFit> {
        match landed {
            Ok(Some(landed)) => {
                let counter = match landed.adopted {
                    None => &self.stats.fits_completed,
                    Some(_) => &self.stats.fits_adopted,
                };
                counter.fetch_add(1, Ordering::Relaxed);
                slot.lock().install(landed.fitted.clone(), true);
                // Its waiters (a SYNCHRONOUS Suggest) go on now; the answer follows. A
                // stand-in on older data has no answer of its own: the next fit's follows.
                slot.changed.notify_waiters();
                (landed.adopted != Some(Adopted::Older)).then_some(landed)
            }
            Ok(None) => None,
            Err((version, err)) => {
                tracing::warn!(study = %name, data_version = version, error = %err, "refit failed");
                slot.lock().failure = Some((version, err.to_string()));
                None
            }
        }
    }

    /// Whether the slot's fit is behind the study's data (or the study is gone: not behind).
    /// With `may_stop`, a loop that is not behind ends its single flight here, decided under
    /// the slot lock, so a caller that saw newer data either finds the loop still running or
    /// starts its own.
    async fn still_behind(&self, slot: &Slot, study_id: u64, name: &str, may_stop: bool) -> bool {
        // Read before the slot lock (a store read may wait on I/O); a caller that committed
        // newer data since has raised `wanted` by then.
        let current = self.store.study(name).await.ok().flatten().filter(|r| r.id == study_id);
        let mut state = slot.lock();
        let behind = match (&current, &state.fitted, &state.failure) {
            (None, ..) => false,
            (Some(_), _, Some(_)) => false,
            (Some(record), Some(fitted), None) => fitted.data_version < record.data_version.max(state.wanted),
            (Some(_), None, None) => true,
        };
        if !behind && may_stop {
            state.fit_running = false;
        }
        behind
    }

    /// Appends a fit's answer to the study's history (a few store reads and a write; the
    /// incumbent is the fit's own, already computed or cached), kept whether or not anyone
    /// asks. The answer is computed once per model and kept, on the CPU pool, not the
    /// reactor (a SYNCHRONOUS fit has not prepared it).
    async fn record_answer(&self, landed: LandedFit) {
        #[cfg(test)]
        let gate = self.answer_gate.lock().unwrap_or_else(|p| p.into_inner()).clone();
        #[cfg(test)]
        if let Some(gate) = gate {
            let _permit = gate.acquire().await;
        }
        let LandedFit { fitted, record, parts, adopted, claim } = landed;
        // An adopted fit's warm start is the stored one already.
        if let Some(warm) = fitted.model.warm_start().filter(|_| adopted.is_none()) {
            let stored = StoredWarmStart {
                data_version: fitted.data_version,
                fitted_observations: warm.fitted_observations as u64,
                samples: warm
                    .hyperparameter_samples
                    .into_iter()
                    .map(|values| HyperparameterSample { values })
                    .collect(),
                model_seed: warm.model_seed,
            };
            if let Err(error) = self.store.record_warm_start(&record, &stored).await {
                tracing::warn!(study = %record.name, %error, "the fit's warm start was not kept");
            }
        }
        // The fit is in the store: a replica waiting for it takes it from there.
        if let Some(claim) = claim {
            (*claim).release().await;
        }
        let model = fitted.model.clone();
        match self.cpu.run(move || model.recommend().map(drop)).await {
            Ok(_) => {
                crate::recommendation::record_fit(&self.store, &record, &parts, &fitted).await;
                self.stats.answers_recorded.fetch_add(1, Ordering::Relaxed);
            }
            Err(error) => {
                tracing::warn!(study = %record.name, %error, "the fit's recommendation was not recorded")
            }
        }
    }

    /// One fit on the study's current data. `Ok(None)`: the study is gone.
    async fn fit_once(
        &self,
        slot: &Slot,
        study_id: u64,
        name: &str,
    ) -> Result<Option<LandedFit>, (u64, ServiceError)> {
        // Sample only under the study's fit claim, so replicas sharing a database fit a study
        // one at a time: while another holds it, wait for it to let go and read the study
        // again, taking the other's fit from the store when it covers the data (a replica
        // that dies lets go with its connection; one that hangs is waited for up to
        // CLAIM_WAIT). The claim is kept until this fit's warm start is written, just after
        // the fit.
        let mut claim = None;
        let mut claimed = false;
        let mut waited_since: Option<std::time::Instant> = None;
        let (record, parts, start) = loop {
            let record = match self.store.study(name).await {
                Ok(Some(record)) if record.id == study_id => record,
                Ok(_) => return Ok(None),
                Err(err) => return Err((0, err.into())),
            };
            let parts = EngineParts::of(&record).map_err(|err| (record.data_version, err))?;
            let start = self.starting_point(slot, study_id, name, &record, &parts).await;
            if claimed || start.adopt.is_some() || parts.model_free {
                // A claim taken for a fit that turned into a rebuild goes back at once.
                claim = claim.filter(|_| start.adopt.is_none());
                break (record, parts, start);
            }
            match self.store.claim_fit(study_id).await {
                FitClaim::Granted(lock) => {
                    claimed = true;
                    // Held: read once more, as another replica may have let go of it (its
                    // fit stored) between the read above and the claim.
                    if !lock.as_ref().is_some_and(|lock| lock.is_held()) {
                        break (record, parts, start);
                    }
                    claim = lock;
                }
                FitClaim::Busy => {
                    let since = *waited_since.get_or_insert_with(|| {
                        self.stats.claims_waited.fetch_add(1, Ordering::Relaxed);
                        std::time::Instant::now()
                    });
                    if since.elapsed() > CLAIM_WAIT {
                        tracing::warn!(
                            study = %name,
                            wait_s = CLAIM_WAIT.as_secs_f64(),
                            "another replica has held this study's fit claim too long; fitting here too"
                        );
                        claimed = true;
                    } else {
                        // Soon at first (the holder may be this process's previous fit,
                        // which lets go as soon as its samples are written), then every
                        // CLAIM_POLL.
                        let polls = since.elapsed().as_millis() / CLAIM_POLL.as_millis().max(1);
                        let wait = if polls == 0 { CLAIM_POLL / 8 } else { CLAIM_POLL };
                        tokio::time::sleep(wait).await;
                    }
                }
            }
        };
        let version = record.data_version;
        let fail = |err: ServiceError| (version, err);
        let (data, trial_ids) = read_dataset(&self.store, study_id, &parts).await.map_err(fail)?;
        if start.from_store {
            self.stats.warm_starts_read.fetch_add(1, Ordering::Relaxed);
        }
        let StartingPoint { warm_start, adopt, .. } = start;
        let n_observations = data.observations.len() as u64;
        let span = tracing::info_span!("fit", study = %name, n_observations);
        let (strategy, seed) = (parts.strategy.clone(), parts.seed);
        // BACKGROUND fits also build what every proposal of the fit shares, off the request
        // path, so models conditioned on it re-score its candidates instead of building
        // their own. SYNCHRONOUS fits leave that to their first Suggest, as before.
        let prepare = !parts.synchronous;
        let (model, adopted) = self
            .cpu
            .run(move || {
                let _enter = span.enter();
                let started = std::time::Instant::now();
                let mut rng = stage_rng(seed, n_observations, Stage::Fit, 0);
                let rebuilt = match (adopt, warm_start.as_ref()) {
                    (Some((_, how)), Some(warm)) => match strategy.adopt(&data, warm, &mut rng) {
                        Ok(Some(model)) => Some((model, how)),
                        Ok(None) => None,
                        Err(error) => {
                            tracing::warn!(%error, "the stored fit could not be rebuilt; fitting");
                            None
                        }
                    },
                    _ => None,
                };
                let (model, adopted) = match rebuilt {
                    Some((model, how)) => (Ok(model), Some(how)),
                    None => {
                        let model = strategy.fit(&data, warm_start.as_ref(), &mut rng);
                        crate::metrics::observe_fit(
                            strategy.kind().name(),
                            started.elapsed().as_secs_f64(),
                            model.is_ok(),
                        );
                        (model, None)
                    }
                };
                if let (Ok(model), true) = (&model, prepare) {
                    model.prepare();
                }
                model.map(|model| (model, adopted))
            })
            .await
            .map_err(fail)?
            .map_err(|err| fail(err.into()))?;
        // A stand-in is labelled with the data version its hyperparameters were sampled on,
        // so the loop goes on to fit the current data and SYNCHRONOUS callers wait for that.
        let data_version = match (adopted, adopt) {
            (Some(Adopted::Older), Some((stored, _))) => stored,
            _ => version,
        };
        let fitted = CachedModel { data_version, model, trial_ids, fit_generation: 0 };
        Ok(Some(LandedFit { fitted, record, parts, adopted, claim }))
    }

    /// Where a fit of `record`'s data starts: the warm start to sample from (this process's
    /// own, or the store's when that is newer than the model this process holds: none yet
    /// after a restart or an eviction, an older one when another replica fitted since), and
    /// whether to rebuild the stored fit instead of sampling. That is done when the stored
    /// fit read the current data, or for a BACKGROUND study when it is recent enough that a
    /// conditioned model of it would serve a Suggest anyway (a stand-in: a fit on the current
    /// data follows it). One small store read.
    async fn starting_point(
        &self,
        slot: &Slot,
        study_id: u64,
        name: &str,
        record: &StudyRecord,
        parts: &EngineParts,
    ) -> StartingPoint {
        let (kept, own_version) = {
            let state = slot.lock();
            (state.warm_start.clone(), state.fitted.as_ref().map(|f| f.data_version))
        };
        let stored = match parts.model_free {
            true => None,
            false => self.stored_warm_start(study_id, name).await,
        };
        let Some((stored, warm)) = stored.filter(|(stored, _)| own_version.is_none_or(|own| *stored > own))
        else {
            return StartingPoint { warm_start: kept, adopt: None, from_store: false };
        };
        let adopt = match record.data_version.checked_sub(stored) {
            Some(0) => Some((stored, Adopted::Current)),
            Some(behind) if !parts.synchronous && behind <= max_staleness(record.completed_count) => {
                Some((stored, Adopted::Older))
            }
            _ => None,
        };
        StartingPoint { warm_start: Some(warm), adopt, from_store: true }
    }

    /// The warm start the study's newest fit left in the store, if any, with the data
    /// version that fit read. A read failure only costs a cold start, so it is logged, not
    /// raised.
    async fn stored_warm_start(&self, study_id: u64, name: &str) -> Option<(u64, WarmStart)> {
        match self.store.warm_start(study_id).await {
            Ok(stored) => stored.map(|stored| {
                let warm = WarmStart {
                    hyperparameter_samples: stored.samples.into_iter().map(|s| s.values).collect(),
                    fitted_observations: usize::try_from(stored.fitted_observations).unwrap_or(usize::MAX),
                    model_seed: stored.model_seed,
                };
                (stored.data_version, warm)
            }),
            Err(error) => {
                tracing::warn!(study = %name, %error, "the stored warm start was not read; fitting cold");
                None
            }
        }
    }

    /// Evicts least recently used models (never `keep`'s) until the cache fits its budget.
    fn enforce_budget(&self, keep: u64) {
        let slots: Vec<(u64, Arc<Slot>)> =
            self.slots().iter().map(|(id, slot)| (*id, slot.clone())).collect();
        let mut total = 0;
        let mut candidates: Vec<(u64, usize, Arc<Slot>)> = Vec::new();
        for (id, slot) in slots {
            let (last_used, bytes) = {
                let state = slot.lock();
                (state.last_used, state.bytes)
            };
            total += bytes;
            if id != keep && bytes > 0 {
                candidates.push((last_used, bytes, slot));
            }
        }
        candidates.sort_by_key(|(last_used, ..)| *last_used);
        for (_, bytes, slot) in candidates {
            if total <= self.budget_bytes {
                break;
            }
            let mut state = slot.lock();
            state.fitted = None;
            state.latest = None;
            state.bytes = 0;
            total -= bytes;
            self.stats.evictions.fetch_add(1, Ordering::Relaxed);
        }
    }
}
