//! The `robopt.v1.Optimizer` service: the study and trial state machine on top of the
//! store, with the engine behind one seam.
//!
//! # Concurrency
//! Each study has a [`StudyState`] with two async locks:
//! - `mutation` serializes every write to the study (Suggest's allocation, Report,
//!   Heartbeat, AddTrials, Delete), so commits never race within a study and trial
//!   ids stay dense. It is released *before* the flush, so concurrent reports share fsyncs
//!   (group commit) while each reply still waits for its own write to be durable.
//! - The model comes from [`crate::model_cache`]: one detached fit per study at a time, and
//!   for BACKGROUND studies the newest fit conditioned on the current data, so a Suggest
//!   never waits for MCMC once a study has a fit. Reports that land after the model was
//!   taken are folded in with [`robopt_engine::strategy::FittedModel::condition_on`] (hyperparameters fixed) before
//!   the model proposes.
//! - Proposals that are independent draws given the model (UBO_BOLTZ past its initial
//!   design, BACKGROUND studies) are made *before* the mutation lock is taken, so Reports
//!   and Heartbeats never queue behind a proposal; each draws from its own stream. Greedy
//!   and design proposals, and SYNCHRONOUS studies, propose under the lock (they must see
//!   every pending point; SYNCHRONOUS studies stay bit-reproducible).
//! - A call that waited for the lock re-reads the study and checks its id: a study deleted
//!   and re-created under the same name while the call waited is a different study.
//! - The lock covers one process; on a shared database the store's study lock
//!   ([`Store::lock_study`]), taken after it, makes replicas take turns. Every commit is
//!   also a compare-and-set on the study's revision, so a writer neither lock saw (a lock
//!   lost with its connection) makes it fail with nothing written; the mutating RPCs then
//!   run again on the new state ([`retry_conflicts`]) before a conflict reaches the client.
//!
//! # Leases
//! A PENDING trial whose lease has passed is STALE. Reads apply expiry on the fly; writes of
//! the study persist it, so the stored state catches up at the next mutation.

use crate::error::ServiceError;
use crate::model_cache::{read_dataset, CachedModel, CpuPool, EngineParts, ModelCache};
use crate::paging::{
    decode_numbered_page_token, decode_page_token, encode_page_token, page_size, state_filter,
};
use crate::points::{pending_points, sorted, trial_values, user_point};
use crate::spec;
use crate::store::{Store, StoreError, StudyRecord};
use crate::trials::{self, expire, timestamp, HeartbeatEffect, ReportEffect};
use robopt_engine::rng::{stage_rng, Stage};
use robopt_engine::space::{SearchSpace, UnitPoint};
use robopt_engine::strategy::ProposalContext;
use robopt_proto::v1 as pb;
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};
use tonic::{Request, Response, Status};

/// Limits that keep one client from exhausting the server.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Largest `count` a Suggest may ask for.
    pub max_suggest_count: u32,
    /// Most studies the server holds.
    pub max_studies: usize,
    /// Most trials one study holds.
    pub max_trials_per_study: u64,
    /// Largest page of ListTrials/ListStudies.
    pub max_page_size: u32,
    /// About how many bytes of fitted models the server keeps in memory; least recently
    /// used studies' models are dropped beyond it (they refit, warm-started, when used).
    pub model_cache_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_suggest_count: 100,
            max_studies: 10_000,
            max_trials_per_study: 100_000,
            max_page_size: 1000,
            model_cache_bytes: 2 << 30,
        }
    }
}

const MAX_WORKER_ID_BYTES: usize = 256;
/// Longest failure reason a report may carry: a message, not a log.
const MAX_FAILURE_REASON_BYTES: usize = 4096;
const MAX_METADATA_ENTRIES: usize = 64;
const MAX_METADATA_BYTES: usize = 4096;

/// Per-study coordination (see the module docs).
#[derive(Default)]
struct StudyState {
    mutation: tokio::sync::Mutex<()>,
    /// Salts the streams of proposals made outside the lock, so concurrent ones differ.
    proposals: AtomicU64,
}

/// A study's writes held for one call: the process's lock, then the store's lock across
/// replicas (where the store has one). Taking them in this order means at most one call
/// per study and process waits on the database.
struct MutationGuard<'a> {
    _local: tokio::sync::MutexGuard<'a, ()>,
    shared: Option<crate::store::AdvisoryLock>,
}

impl MutationGuard<'_> {
    /// Lets the next writer in, on this replica and the others.
    async fn release(mut self) {
        if let Some(shared) = self.shared.take() {
            shared.release().await;
        }
    }
}

/// The Optimizer service.
#[derive(Clone)]
pub struct OptimizerService {
    store: Store,
    limits: Limits,
    /// Bounds engine work to the number of cores, whatever the number of requests.
    cpu: CpuPool,
    models: Arc<ModelCache>,
    studies: Arc<Mutex<HashMap<u64, Arc<StudyState>>>>,
    /// Serializes study creation, so the name check and the limit check are atomic.
    create_lock: Arc<tokio::sync::Mutex<()>>,
}

/// How long a trial's lease lasts in this study (Suggest and Heartbeat grant it).
fn lease(record: &StudyRecord) -> Duration {
    let seconds = record.spec.as_ref().and_then(|s| s.lease_seconds).unwrap_or(spec::DEFAULT_LEASE_SECONDS);
    Duration::from_secs(u64::from(seconds))
}

fn check_metadata(metadata: &HashMap<String, String>) -> Result<(), ServiceError> {
    let bytes: usize = metadata.iter().map(|(k, v)| k.len() + v.len()).sum();
    if metadata.len() > MAX_METADATA_ENTRIES || bytes > MAX_METADATA_BYTES {
        return Err(ServiceError::InvalidArgument(format!(
            "metadata is limited to {MAX_METADATA_ENTRIES} entries and {MAX_METADATA_BYTES} bytes; got {} entries, {bytes} bytes",
            metadata.len()
        )));
    }
    Ok(())
}

/// Largest |value| a report may carry. Finite values near f64::MAX (1.5e308) overflow the
/// model's standardization (their squares are infinite) and would leave the study with a
/// NaN model for good; no objective of this field needs more than 1e100.
pub const MAX_ABS_VALUE: f64 = 1e100;

fn check_magnitude(value: f64, field: &str) -> Result<(), ServiceError> {
    if value.abs() > MAX_ABS_VALUE {
        return Err(ServiceError::InvalidArgument(format!(
            "{field} {value} is beyond ±{MAX_ABS_VALUE:e}; rescale the objective"
        )));
    }
    Ok(())
}

/// Executed parameters name the study's parameters, are finite, and — since they are where
/// the model places a trial (robust preset) — lie near the box: within one box width of it
/// on every side (unit coordinates in [−1, 2]). `field` names them in messages.
fn check_executed(
    space: &SearchSpace,
    executed: &HashMap<String, f64>,
    field: &str,
) -> Result<(), ServiceError> {
    let names: HashSet<&str> = space.parameters().iter().map(|p| p.name.as_str()).collect();
    for (name, value) in executed {
        if !names.contains(name.as_str()) {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}: unknown parameter {name:?}; the study has {:?}",
                sorted(&names)
            )));
        }
        if !value.is_finite() {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}[{name:?}] must be finite, got {value}"
            )));
        }
    }
    for (index, parameter) in space.parameters().iter().enumerate() {
        let Some(&value) = executed.get(&parameter.name) else { continue };
        let Some(unit) = space.to_unit_axis(index, value) else {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}[{:?}]: a categorical parameter always runs with its suggested value; leave it out",
                parameter.name
            )));
        };
        if !(unit.is_finite() && (-1.0..=2.0).contains(&unit)) {
            return Err(ServiceError::InvalidArgument(format!(
                "{field}[{:?}] = {value} is more than one range width outside the parameter's bounds",
                parameter.name
            )));
        }
    }
    Ok(())
}

impl OptimizerService {
    /// A service over `store`, running engine work on at most `cpu_slots` threads at once.
    pub fn new(store: Store, limits: Limits, cpu_slots: usize) -> Self {
        let cpu = CpuPool::new(cpu_slots);
        Self {
            models: ModelCache::new(store.clone(), cpu.clone(), limits.model_cache_bytes),
            store,
            limits,
            cpu,
            studies: Arc::default(),
            create_lock: Arc::default(),
        }
    }

    /// Stops engine work from starting: calls that need the CPU pool get UNAVAILABLE.
    pub fn close(&self) {
        self.cpu.close();
    }

    /// The model cache's counters (fits, conditionings, evictions), read by its tests.
    #[cfg(test)]
    pub fn cache_stats(&self) -> &crate::model_cache::CacheStats {
        self.models.stats()
    }

    /// Holds every fit's answer until `gate` gives a permit (see the model cache's tests).
    #[cfg(test)]
    pub fn hold_answers(&self, gate: Arc<tokio::sync::Semaphore>) {
        self.models.hold_answers(gate);
    }

    fn state(&self, study_id: u64) -> Arc<StudyState> {
        let mut studies = self.studies.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        studies.entry(study_id).or_default().clone()
    }

    /// Holds study `study_id`'s writes (see [`MutationGuard`]) until the guard is released
    /// or dropped.
    async fn lock_mutation<'a>(
        &self,
        state: &'a StudyState,
        study_id: u64,
    ) -> Result<MutationGuard<'a>, ServiceError> {
        let local = state.mutation.lock().await;
        let shared = self.store.lock_study(study_id).await?;
        Ok(MutationGuard { _local: local, shared })
    }

    async fn load(&self, name: &str) -> Result<StudyRecord, ServiceError> {
        self.store.study(name).await?.ok_or_else(|| ServiceError::StudyNotFound(name.to_string()))
    }

    /// The study again after waiting for its lock: NOT_FOUND if it was deleted meanwhile,
    /// even if a study of the same name was created since (that one is another study).
    async fn reload(&self, name: &str, id: u64) -> Result<StudyRecord, ServiceError> {
        self.store
            .study(name)
            .await?
            .filter(|record| record.id == id)
            .ok_or_else(|| ServiceError::StudyNotFound(format!("{name} (deleted while this call waited)")))
    }

    fn study_message(record: &StudyRecord) -> pb::Study {
        pb::Study {
            name: record.name.clone(),
            spec: record.spec.clone(),
            state: pb::StudyState::Active as i32,
            trial_count: record.trial_count(),
            create_time: record.create_time,
            completed_count: record.completed_count,
        }
    }

    /// Brings a cached fit up to the study's current data with its hyperparameters fixed
    /// (reading the completed trials, on the blocking pool, only when it is behind).
    async fn condition(
        &self,
        cached: CachedModel,
        record: &StudyRecord,
        parts: &EngineParts,
    ) -> Result<CachedModel, ServiceError> {
        // A model at the caller's version or newer already holds every report the caller
        // saw: conditioning it again would redo the same work.
        if cached.data_version >= record.data_version {
            return Ok(cached);
        }
        let (data, trial_ids) = read_dataset(&self.store, record.id, parts).await?;
        let model = cached.model.clone();
        let model = self.cpu.run(move || model.condition_on(&data)).await??;
        Ok(CachedModel {
            data_version: record.data_version,
            model,
            trial_ids,
            fit_generation: cached.fit_generation,
        })
    }

    /// The study's PENDING trials with lease expiry applied (expired ones come back STALE),
    /// from the pending index.
    async fn pending_trials(&self, study_id: u64, now: SystemTime) -> Result<Vec<pb::Trial>, ServiceError> {
        let mut trials = self.store.pending_trials(study_id).await?;
        trials.iter_mut().for_each(|trial| {
            expire(trial, now);
        });
        Ok(trials)
    }

    async fn commit_and_flush(
        &self,
        record: &StudyRecord,
        trials: &[pb::Trial],
        guard: MutationGuard<'_>,
    ) -> Result<(), ServiceError> {
        self.store.commit(record, trials).await?;
        guard.release().await;
        self.store.flush().await?;
        Ok(())
    }

    async fn create_study(&self, request: pb::CreateStudyRequest) -> Result<pb::Study, ServiceError> {
        let raw = request
            .spec
            .ok_or_else(|| ServiceError::InvalidArgument("spec: required (the study to create)".into()))?;
        let resolved = spec::resolve(&raw).map_err(ServiceError::InvalidSpec)?;
        let record = StudyRecord {
            version: 1,
            id: 0,
            name: resolved.name.clone(),
            spec: Some(resolved),
            create_time: Some(timestamp(SystemTime::now())),
            next_trial_id: 1,
            completed_count: 0,
            data_version: 0,
            revision: 0,
        };
        // Refuse strategies the engine lacks, and settings it cannot combine (e.g. the EXACT
        // integral without its kernel), now and as the caller's error, not at the first Suggest.
        EngineParts::of(&record).map_err(|err| match err {
            ServiceError::Engine(robopt_engine::EngineError::InvalidSetting(detail)) => {
                ServiceError::InvalidArgument(format!("spec.algorithm: {detail}"))
            }
            other => other,
        })?;
        let _guard = self.create_lock.lock().await;
        if let Some(existing) = self.store.study(&record.name).await? {
            return if existing.spec == record.spec {
                // An identical retry: answer only once the first call's write is durable.
                self.store.flush().await?;
                Ok(Self::study_message(&existing))
            } else {
                Err(ServiceError::StudyConflict(record.name))
            };
        }
        if self.store.study_count().await? >= self.limits.max_studies {
            return Err(ServiceError::ResourceExhausted(format!(
                "the server holds its limit of {} studies; delete some first",
                self.limits.max_studies
            )));
        }
        let stored = self.store.insert_study(record).await?;
        self.store.flush().await?;
        tracing::info!(study = %stored.name, id = stored.id, "study created");
        Ok(Self::study_message(&stored))
    }

    async fn list_studies(
        &self,
        request: pb::ListStudiesRequest,
    ) -> Result<pb::ListStudiesResponse, ServiceError> {
        let size = page_size(request.page_size, &self.limits)?;
        let after = decode_page_token(&request.page_token)?;
        let mut records = self.store.studies_after(after.as_deref(), size + 1).await?;
        let next_page_token = if records.len() > size {
            records.truncate(size);
            records.last().map(|r| encode_page_token(&r.name)).unwrap_or_default()
        } else {
            String::new()
        };
        Ok(pb::ListStudiesResponse {
            studies: records.iter().map(Self::study_message).collect(),
            next_page_token,
        })
    }

    async fn delete_study(&self, name: &str) -> Result<pb::DeleteStudyResponse, ServiceError> {
        let record = self.load(name).await?;
        let state = self.state(record.id);
        let _guard = self.lock_mutation(&state, record.id).await?;
        let record = self.reload(name, record.id).await?;
        let deleted_trials = self.store.delete_study(&record).await?;
        self.store.flush().await?;
        self.studies.lock().unwrap_or_else(|p| p.into_inner()).remove(&record.id);
        self.models.forget(record.id);
        tracing::info!(study = %name, deleted_trials, "study deleted");
        Ok(pb::DeleteStudyResponse { deleted_trials })
    }

    async fn suggest(&self, request: pb::SuggestRequest) -> Result<Vec<pb::Trial>, ServiceError> {
        if request.worker_id.is_empty() || request.worker_id.len() > MAX_WORKER_ID_BYTES {
            return Err(ServiceError::InvalidArgument(format!(
                "worker_id must be 1 to {MAX_WORKER_ID_BYTES} bytes (e.g. host/slot), got {} bytes",
                request.worker_id.len()
            )));
        }
        if request.count == 0 || request.count > self.limits.max_suggest_count {
            return Err(ServiceError::InvalidArgument(format!(
                "count must be in [1, {}], got {}",
                self.limits.max_suggest_count, request.count
            )));
        }
        let count = request.count as usize;
        let record = self.load(&request.study).await?;
        let parts = EngineParts::of(&record)?;
        let lease = lease(&record);
        let state = self.state(record.id);

        // Affinity first: a worker that still holds trials gets them back without a model.
        // Model-free strategies (SOBOL, RANDOM) need no model and make no early draws, so
        // they skip this read of the pending trials: the locked section reads them anyway.
        let fitted = if parts.model_free || self.holds_enough(&record, &request.worker_id, count).await? {
            None
        } else {
            Some(self.suggest_model(&record, &parts).await?)
        };
        let drawn = match &fitted {
            Some(cached) => {
                self.draw_unlocked(&record, &parts, &state, cached, count, &request.worker_id).await?
            }
            None => None,
        };

        let guard = self.lock_mutation(&state, record.id).await?;
        let mut record = self.reload(&request.study, record.id).await?;
        // Only PENDING trials can expire, be leased again or repel a proposal: the pending
        // index holds them, so this reads a handful of trials, not the whole study.
        let now = SystemTime::now();
        let mut trials = self.store.pending_trials(record.id).await?;
        let trials::Renewal { mut leased, mut changed } =
            trials::expire_and_renew(&mut trials, &request.worker_id, count, now, lease);
        let need = count - leased.len();
        if need > 0 {
            if record.trial_count() + need as u64 > self.limits.max_trials_per_study {
                return Err(ServiceError::ResourceExhausted(format!(
                    "study {:?} has {} trials; the limit per study is {}",
                    record.name,
                    record.trial_count(),
                    self.limits.max_trials_per_study
                )));
            }
            let points = match drawn {
                Some(mut points) if points.len() >= need => {
                    points.truncate(need);
                    points
                }
                _ => {
                    let cached = match fitted {
                        Some(cached) => cached,
                        None => self.suggest_model(&record, &parts).await?,
                    };
                    let next_trial_index = record.trial_count();
                    let seed = parts.seed;
                    if parts.model_free {
                        // Design points: microseconds, no data; not worth a trip to the pool.
                        let ctx = ProposalContext { next_trial_index, pending: &[] };
                        let mut rng = stage_rng(seed, next_trial_index, Stage::Propose, 0);
                        cached.model.propose(&ctx, need, &mut rng)?
                    } else {
                        let cached = self.condition(cached, &record, &parts).await?;
                        let pending = pending_points(&parts.space, &trials);
                        let model = cached.model.clone();
                        self.cpu
                            .run(move || {
                                let ctx = ProposalContext { next_trial_index, pending: &pending };
                                let mut rng = stage_rng(seed, next_trial_index, Stage::Propose, 0);
                                model.propose(&ctx, need, &mut rng)
                            })
                            .await??
                    }
                }
            };
            let space = &parts.space;
            for point in points {
                let values = trial_values(space, &space.to_user(&point));
                let trial = trials::new_pending(
                    record.next_trial_id,
                    &record.name,
                    values,
                    &request.worker_id,
                    now,
                    lease,
                );
                record.next_trial_id += 1;
                leased.push(trial.clone());
                changed.push(trial);
            }
        }
        self.commit_and_flush(&record, &changed, guard).await?;
        Ok(leased)
    }

    /// The model a Suggest proposes from: the cache's for model-based strategies; for SOBOL
    /// and RANDOM, whose proposals depend on the trial count alone, a model of no data (no
    /// scan, no fit).
    async fn suggest_model(
        &self,
        record: &StudyRecord,
        parts: &EngineParts,
    ) -> Result<CachedModel, ServiceError> {
        if !parts.model_free {
            return self.models.model(record, parts).await;
        }
        let mut rng = stage_rng(parts.seed, 0, Stage::Fit, 0);
        let model = parts.strategy.fit(&robopt_engine::strategy::Dataset::default(), None, &mut rng)?;
        Ok(CachedModel { data_version: record.data_version, model, trial_ids: Vec::new(), fit_generation: 0 })
    }

    /// Whether `worker_id` already holds at least `count` unexpired PENDING trials. A read of
    /// the pending index: as many trials as are leased out (about one per worker), whatever
    /// the study's length, so it runs in place rather than on the blocking pool.
    async fn holds_enough(
        &self,
        record: &StudyRecord,
        worker_id: &str,
        count: usize,
    ) -> Result<bool, ServiceError> {
        let held = self
            .pending_trials(record.id, SystemTime::now())
            .await?
            .iter()
            .filter(|trial| trial.state == pb::TrialState::Pending as i32 && trial.worker_id == worker_id)
            .count();
        Ok(held >= count)
    }

    /// `count` proposals made before the mutation lock, when they are independent draws given
    /// the model and the study is BACKGROUND (see the module docs); `None` otherwise. The
    /// pending points are those of this snapshot: a concurrent call's draws may not be among
    /// them, which independent draws tolerate by design.
    async fn draw_unlocked(
        &self,
        record: &StudyRecord,
        parts: &EngineParts,
        state: &StudyState,
        cached: &CachedModel,
        count: usize,
        worker_id: &str,
    ) -> Result<Option<Vec<UnitPoint>>, ServiceError> {
        let next_trial_index = record.trial_count();
        if parts.synchronous || !cached.model.independent_proposals(next_trial_index) {
            return Ok(None);
        }
        let cached = self.condition(cached.clone(), record, parts).await?;
        let trials = self.pending_trials(record.id, SystemTime::now()).await?;
        let pending = pending_points(&parts.space, &trials);
        // The worker's name is in the salt too: replicas sharing a database count their draws
        // separately, and two of them drawing for two workers at the same trial count must
        // not propose the same point.
        let salt = worker_salt(worker_id).wrapping_add(state.proposals.fetch_add(1, Ordering::Relaxed) + 1);
        let (model, seed) = (cached.model, parts.seed);
        let points = self
            .cpu
            .run(move || {
                let ctx = ProposalContext { next_trial_index, pending: &pending };
                let mut rng = stage_rng(seed, next_trial_index, Stage::Propose, salt);
                model.propose(&ctx, count, &mut rng)
            })
            .await??;
        Ok(Some(points))
    }

    async fn heartbeat(&self, request: pb::HeartbeatRequest) -> Result<pb::Trial, ServiceError> {
        let record = self.load(&request.study).await?;
        let state = self.state(record.id);
        let guard = self.lock_mutation(&state, record.id).await?;
        let record = self.reload(&request.study, record.id).await?;
        let trial = self.store.trial(record.id, request.trial_id).await?.ok_or_else(|| {
            ServiceError::TrialNotFound { study: record.name.clone(), trial_id: request.trial_id }
        })?;
        match trials::heartbeat(&trial, &request.worker_id, SystemTime::now(), lease(&record))? {
            HeartbeatEffect::Renewed(trial) => {
                self.commit_and_flush(&record, std::slice::from_ref(&trial), guard).await?;
                Ok(trial)
            }
            HeartbeatEffect::Expired(stale, refusal) => {
                self.commit_and_flush(&record, std::slice::from_ref(&stale), guard).await?;
                Err(refusal)
            }
        }
    }

    async fn report(&self, request: pb::ReportRequest) -> Result<pb::Trial, ServiceError> {
        let outcome = request.outcome.clone().ok_or_else(|| {
            ServiceError::InvalidArgument("outcome: set `value` (a finite number) or `failure`".into())
        })?;
        if let pb::report_request::Outcome::Value(value) = outcome {
            if !value.is_finite() {
                return Err(ServiceError::InvalidArgument(format!(
                    "value must be finite, got {value}; report a failure instead if the evaluation broke"
                )));
            }
            check_magnitude(value, "value")?;
        }
        if let pb::report_request::Outcome::Failure(failure) = &outcome {
            if failure.reason.len() > MAX_FAILURE_REASON_BYTES {
                return Err(ServiceError::InvalidArgument(format!(
                    "failure.reason is {} bytes; at most {MAX_FAILURE_REASON_BYTES} (keep the gist, log the rest)",
                    failure.reason.len()
                )));
            }
        }
        check_metadata(&request.metadata)?;
        let record = self.load(&request.study).await?;
        let parts = EngineParts::of(&record)?;
        check_executed(&parts.space, &request.executed_parameters, "executed_parameters")?;
        let state = self.state(record.id);
        let guard = self.lock_mutation(&state, record.id).await?;
        let mut record = self.reload(&request.study, record.id).await?;
        let trial = self.store.trial(record.id, request.trial_id).await?.ok_or_else(|| {
            ServiceError::TrialNotFound { study: record.name.clone(), trial_id: request.trial_id }
        })?;
        let effect = trials::report(
            &trial,
            &outcome,
            &request.executed_parameters,
            &request.metadata,
            SystemTime::now(),
        );
        match effect {
            Ok(ReportEffect::Finish { trial, completes }) => {
                if completes {
                    record.completed_count += 1;
                    record.data_version += 1;
                }
                self.commit_and_flush(&record, std::slice::from_ref(&trial), guard).await?;
                Ok(parts.marked(trial))
            }
            Ok(ReportEffect::Retry(trial)) => {
                guard.release().await;
                // The first call's write may still be on its way to disk: this reply, too,
                // promises durability.
                self.store.flush().await?;
                Ok(parts.marked(trial))
            }
            Err(conflict) => Err(conflict),
        }
    }

    async fn add_trials(&self, request: pb::AddTrialsRequest) -> Result<Vec<pb::Trial>, ServiceError> {
        let record = self.load(&request.study).await?;
        let parts = EngineParts::of(&record)?;
        let space = &parts.space;
        let mut points = Vec::with_capacity(request.trials.len());
        for (idx, trial) in request.trials.iter().enumerate() {
            let point = user_point(space, &trial.parameters, &trial.categories)
                .and_then(|x| space.check_in_bounds(&x).map(|()| x))
                .map_err(|msg| ServiceError::InvalidArgument(format!("trials[{idx}]: {msg}")))?;
            if !trial.value.is_finite() {
                return Err(ServiceError::InvalidArgument(format!(
                    "trials[{idx}].value must be finite, got {}",
                    trial.value
                )));
            }
            check_magnitude(trial.value, &format!("trials[{idx}].value"))?;
            check_metadata(&trial.metadata)?;
            check_executed(space, &trial.executed_parameters, &format!("trials[{idx}].executed_parameters"))?;
            points.push(point);
        }
        let state = self.state(record.id);
        let guard = self.lock_mutation(&state, record.id).await?;
        let mut record = self.reload(&request.study, record.id).await?;
        if record.trial_count() + request.trials.len() as u64 > self.limits.max_trials_per_study {
            return Err(ServiceError::ResourceExhausted(format!(
                "adding {} trials would exceed the limit of {} per study",
                request.trials.len(),
                self.limits.max_trials_per_study
            )));
        }
        let now = Some(timestamp(SystemTime::now()));
        let mut stored = Vec::with_capacity(points.len());
        for (input, point) in request.trials.iter().zip(&points) {
            let values = trial_values(space, point);
            stored.push(pb::Trial {
                id: record.next_trial_id,
                study: record.name.clone(),
                state: pb::TrialState::Completed as i32,
                parameters: values.parameters,
                categories: values.categories,
                executed_parameters: input.executed_parameters.clone(),
                value: Some(input.value),
                create_time: now,
                complete_time: now,
                metadata: input.metadata.clone(),
                ..Default::default()
            });
            record.next_trial_id += 1;
            record.completed_count += 1;
        }
        if !stored.is_empty() {
            record.data_version += 1;
        }
        self.commit_and_flush(&record, &stored, guard).await?;
        Ok(stored.into_iter().map(|trial| parts.marked(trial)).collect())
    }

    async fn list_trials(
        &self,
        request: pb::ListTrialsRequest,
    ) -> Result<pb::ListTrialsResponse, ServiceError> {
        let record = self.load(&request.study).await?;
        let parts = EngineParts::of(&record)?;
        let size = page_size(request.page_size, &self.limits)?;
        let wanted = state_filter(&request.states)?;
        let from_id = decode_numbered_page_token(&request.page_token, 1)?;
        let now = SystemTime::now();
        let mut trials = Vec::with_capacity(size.min(1024));
        let mut next_page_token = String::new();
        // Read in chunks: a state filter may pass over many trials before a page is full.
        let chunk = (size + 1).clamp(64, 1024);
        let mut from = from_id;
        'scan: loop {
            let batch = self.store.trials_from(record.id, from, chunk).await?;
            let exhausted = batch.len() < chunk;
            for mut trial in batch {
                from = trial.id.saturating_add(1);
                expire(&mut trial, now);
                if !wanted.admits(trial.state) {
                    continue;
                }
                if trials.len() == size {
                    next_page_token = encode_page_token(&trial.id.to_string());
                    break 'scan;
                }
                trials.push(parts.marked(trial));
            }
            if exhausted {
                break;
            }
        }
        Ok(pb::ListTrialsResponse { trials, next_page_token })
    }

    async fn get_trial(&self, request: pb::GetTrialRequest) -> Result<pb::Trial, ServiceError> {
        let record = self.load(&request.study).await?;
        let mut trial = self.store.trial(record.id, request.trial_id).await?.ok_or_else(|| {
            ServiceError::TrialNotFound { study: record.name.clone(), trial_id: request.trial_id }
        })?;
        expire(&mut trial, SystemTime::now());
        Ok(EngineParts::of(&record)?.marked(trial))
    }

    async fn recommendation(&self, name: &str) -> Result<pb::Recommendation, ServiceError> {
        let record = self.load(name).await?;
        if record.completed_count == 0 {
            return Err(ServiceError::FailedPrecondition(format!(
                "study {name:?} has no completed trials yet; report some first"
            )));
        }
        let parts = EngineParts::of(&record)?;
        let cached = self.models.fitted_model(&record, &parts).await?;
        // The answer search is CPU work (seconds at high d): on the CPU pool, never on the
        // reactor. A model computes it once and keeps it, so this is free when the fit's
        // history entry (or another caller) got there first.
        let model = cached.model.clone();
        self.cpu.run(move || model.recommend().map(drop)).await?;
        crate::recommendation::answer(&self.store, &record, &parts, &cached).await
    }

    async fn list_recommendations(
        &self,
        request: pb::ListRecommendationsRequest,
    ) -> Result<pb::ListRecommendationsResponse, ServiceError> {
        let record = self.load(&request.study).await?;
        let size = page_size(request.page_size, &self.limits)?;
        let from_version = decode_numbered_page_token(&request.page_token, 0)?;
        let mut page = self.store.recommendations_from(record.id, from_version, size + 1).await?;
        let next_page_token = match page.get(size) {
            Some((version, _)) => encode_page_token(&version.to_string()),
            None => String::new(),
        };
        page.truncate(size);
        let snapshots = page.into_iter().map(|(_, snapshot)| snapshot).collect();
        Ok(pb::ListRecommendationsResponse { snapshots, next_page_token })
    }
}

type RpcResult<T> = Result<Response<T>, Status>;

/// A stable 64-bit FNV-1a hash of a worker's name (the same in every process and build), so
/// unlocked draws stay reproducible for a given worker.
fn worker_salt(worker_id: &str) -> u64 {
    worker_id.bytes().fold(0xcbf2_9ce4_8422_2325, |hash, byte| {
        (hash ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Attempts a mutation gets before a lost compare-and-set reaches the client as ABORTED.
const CONFLICT_ATTEMPTS: u32 = 12;

/// Runs a mutating call again while it loses the store's compare-and-set
/// ([`StoreError::Conflict`]): another writer — a replica on the same database, or a
/// deletion — committed the study between this call's read and its write. A conflict wrote
/// nothing, so running the whole call again, on the new state, is safe; a short random
/// pause, growing with each attempt, keeps two replicas from colliding in step.
async fn retry_conflicts<T, F, Fut>(mut call: F) -> Result<T, ServiceError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, ServiceError>>,
{
    let mut attempt = 1;
    loop {
        match call().await {
            Err(ServiceError::Storage(StoreError::Conflict { .. })) if attempt < CONFLICT_ATTEMPTS => {
                let ceiling_us = 500u64 << attempt.min(7);
                tokio::time::sleep(Duration::from_micros(jitter(ceiling_us))).await;
                attempt += 1;
            }
            outcome => return outcome,
        }
    }
}

/// A uniform-ish pause in `[0, ceiling)` microseconds, from the process's random hasher
/// keys and the clock: no RNG crate needed for a backoff.
fn jitter(ceiling: u64) -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    hasher
        .write_u128(SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default().as_nanos());
    hasher.finish() % ceiling.max(1)
}

fn reply<T>(result: Result<T, ServiceError>) -> RpcResult<T> {
    result.map(Response::new).map_err(Status::from)
}

#[tonic::async_trait]
impl pb::optimizer_server::Optimizer for OptimizerService {
    #[tracing::instrument(skip_all, fields(study = request.get_ref().spec.as_ref().map(|s| s.name.as_str()).unwrap_or("")))]
    async fn create_study(&self, request: Request<pb::CreateStudyRequest>) -> RpcResult<pb::Study> {
        reply(retry_conflicts(|| OptimizerService::create_study(self, request.get_ref().clone())).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().name))]
    async fn get_study(&self, request: Request<pb::GetStudyRequest>) -> RpcResult<pb::Study> {
        reply(self.load(&request.get_ref().name).await.map(|r| Self::study_message(&r)))
    }

    #[tracing::instrument(skip_all)]
    async fn list_studies(
        &self,
        request: Request<pb::ListStudiesRequest>,
    ) -> RpcResult<pb::ListStudiesResponse> {
        reply(OptimizerService::list_studies(self, request.into_inner()).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().name))]
    async fn delete_study(
        &self,
        request: Request<pb::DeleteStudyRequest>,
    ) -> RpcResult<pb::DeleteStudyResponse> {
        reply(OptimizerService::delete_study(self, &request.get_ref().name).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study, worker = %request.get_ref().worker_id, count = request.get_ref().count))]
    async fn suggest(&self, request: Request<pb::SuggestRequest>) -> RpcResult<pb::SuggestResponse> {
        reply(
            retry_conflicts(|| OptimizerService::suggest(self, request.get_ref().clone()))
                .await
                .map(|trials| pb::SuggestResponse { trials }),
        )
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study, trial = request.get_ref().trial_id))]
    async fn heartbeat(&self, request: Request<pb::HeartbeatRequest>) -> RpcResult<pb::Trial> {
        reply(retry_conflicts(|| OptimizerService::heartbeat(self, request.get_ref().clone())).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study, trial = request.get_ref().trial_id))]
    async fn report(&self, request: Request<pb::ReportRequest>) -> RpcResult<pb::Trial> {
        reply(retry_conflicts(|| OptimizerService::report(self, request.get_ref().clone())).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study, n = request.get_ref().trials.len()))]
    async fn add_trials(&self, request: Request<pb::AddTrialsRequest>) -> RpcResult<pb::AddTrialsResponse> {
        reply(
            retry_conflicts(|| OptimizerService::add_trials(self, request.get_ref().clone()))
                .await
                .map(|trials| pb::AddTrialsResponse { trials }),
        )
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study))]
    async fn list_trials(
        &self,
        request: Request<pb::ListTrialsRequest>,
    ) -> RpcResult<pb::ListTrialsResponse> {
        reply(OptimizerService::list_trials(self, request.into_inner()).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study, trial = request.get_ref().trial_id))]
    async fn get_trial(&self, request: Request<pb::GetTrialRequest>) -> RpcResult<pb::Trial> {
        reply(OptimizerService::get_trial(self, request.into_inner()).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study))]
    async fn get_recommendation(
        &self,
        request: Request<pb::GetRecommendationRequest>,
    ) -> RpcResult<pb::Recommendation> {
        reply(OptimizerService::recommendation(self, &request.get_ref().study).await)
    }

    #[tracing::instrument(skip_all, fields(study = %request.get_ref().study))]
    async fn list_recommendations(
        &self,
        request: Request<pb::ListRecommendationsRequest>,
    ) -> RpcResult<pb::ListRecommendationsResponse> {
        reply(OptimizerService::list_recommendations(self, request.into_inner()).await)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pb::optimizer_server::Optimizer;

    fn spec(name: &str, parameters: &[&str]) -> pb::StudySpec {
        pb::StudySpec {
            name: name.into(),
            parameters: parameters
                .iter()
                .map(|p| pb::ParameterSpec {
                    name: (*p).into(),
                    kind: Some(pb::parameter_spec::Kind::Double(pb::DoubleRange {
                        min: 0.0,
                        max: 1.0,
                        scale: 1,
                    })),
                })
                .collect(),
            algorithm: Some(pb::AlgorithmConfig {
                strategy: pb::Strategy::Sobol as i32,
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[tokio::test]
    async fn lost_compare_and_sets_are_run_again_and_only_they() {
        use std::sync::atomic::AtomicU32;
        let conflict = || ServiceError::Storage(StoreError::Conflict { study: "s".into() });
        let calls = AtomicU32::new(0);
        let outcome = retry_conflicts(|| async {
            match calls.fetch_add(1, Ordering::SeqCst) {
                0 | 1 => Err(conflict()),
                n => Ok(n),
            }
        })
        .await;
        assert_eq!(outcome.expect("the third attempt wins"), 2);
        calls.store(0, Ordering::SeqCst);
        let outcome: Result<(), _> = retry_conflicts(|| async {
            calls.fetch_add(1, Ordering::SeqCst);
            Err(conflict())
        })
        .await;
        let status = Status::from(outcome.expect_err("gives up"));
        assert_eq!((calls.load(Ordering::SeqCst), status.code()), (CONFLICT_ATTEMPTS, tonic::Code::Aborted));
        calls.store(0, Ordering::SeqCst);
        let outcome: Result<(), _> = retry_conflicts(|| async {
            calls.fetch_add(1, Ordering::SeqCst);
            Err(ServiceError::StudyNotFound("s".into()))
        })
        .await;
        assert!(matches!(outcome, Err(ServiceError::StudyNotFound(_))));
        assert_eq!(calls.load(Ordering::SeqCst), 1, "only conflicts are retried");
    }

    #[test]
    fn worker_salts_are_stable_and_tell_workers_apart() {
        // FNV-1a's published test vectors: the empty string and "a".
        assert_eq!(worker_salt(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(worker_salt("a"), 0xaf63_dc4c_8601_ec8c);
        assert_ne!(worker_salt("host/0"), worker_salt("host/1"));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_call_parked_on_a_deleted_studys_lock_never_writes_into_its_namesake() {
        let dir = tempfile::tempdir().expect("tempdir");
        let service = OptimizerService::new(Store::open(dir.path()).expect("store"), Limits::default(), 2);
        let create = |spec| service.create_study(pb::CreateStudyRequest { spec: Some(spec) });
        create(spec("race", &["x"])).await.expect("create the old study");
        let old = service.load("race").await.expect("old record");
        // Hold the old study's lock, as a long write would, while Suggests queue behind it.
        let state = service.state(old.id);
        let guard = state.mutation.lock().await;
        let parked: Vec<_> = (0..4)
            .map(|i| {
                let service = service.clone();
                tokio::spawn(async move {
                    let request =
                        pb::SuggestRequest { study: "race".into(), worker_id: format!("w/{i}"), count: 1 };
                    Optimizer::suggest(&service, Request::new(request)).await
                })
            })
            .collect();
        tokio::time::sleep(Duration::from_millis(50)).await;
        // Delete as DeleteStudy does (it would wait for the lock we hold), then re-create.
        service.store.delete_study(&old).await.expect("delete");
        service.studies.lock().unwrap_or_else(|p| p.into_inner()).remove(&old.id);
        create(spec("race", &["a", "b"])).await.expect("create the new study");
        drop(guard);
        for call in parked {
            match call.await.expect("task") {
                Ok(_) => {}
                Err(status) => assert_eq!(status.code(), tonic::Code::NotFound, "{status:?}"),
            }
        }
        let new = service.load("race").await.expect("new record");
        assert_ne!(new.id, old.id);
        for trial in service.store.trials(new.id).await.expect("trials") {
            let mut names: Vec<&str> = trial.parameters.keys().map(String::as_str).collect();
            names.sort_unstable();
            assert_eq!(names, ["a", "b"], "the new study holds only its own kind of trial");
        }
    }

    /// `Trial.model_input` says where each study's model put each trial: at the executed point
    /// only when the study models executed points and the report gave one.
    #[tokio::test]
    async fn every_reply_says_where_the_model_placed_the_trial() {
        use pb::ModelInput::{Executed, Intended, Unspecified};
        let dir = tempfile::tempdir().expect("tempdir");
        let service = OptimizerService::new(Store::open(dir.path()).expect("store"), Limits::default(), 2);
        let with = |name: &str, strategy: pb::Strategy, preset: pb::Preset| {
            let mut spec = spec(name, &["x", "y"]);
            spec.algorithm = Some(pb::AlgorithmConfig {
                strategy: strategy as i32,
                preset: preset as i32,
                ..Default::default()
            });
            spec
        };
        let studies = [
            ("robust", with("robust", pb::Strategy::UboBoltz, pb::Preset::Robust), [Executed, Intended]),
            ("paper", with("paper", pb::Strategy::UboBoltz, pb::Preset::Paper), [Intended, Intended]),
            ("sobol", with("sobol", pb::Strategy::Sobol, pb::Preset::Robust), [Unspecified, Unspecified]),
        ];
        let inputs = |trials: &[pb::Trial]| trials.iter().map(|t| t.model_input).collect::<Vec<_>>();
        for (name, spec, [with_executed, without]) in studies {
            service.create_study(pb::CreateStudyRequest { spec: Some(spec) }).await.expect("create");
            // AddTrials: one with a partial executed point (the rest is the intended value), one without.
            let completed = |x: f64, executed: &[(&str, f64)]| pb::CompletedTrial {
                parameters: [("x".to_string(), x), ("y".to_string(), 0.5)].into(),
                value: x,
                executed_parameters: executed.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
                ..Default::default()
            };
            let added = service
                .add_trials(pb::AddTrialsRequest {
                    study: name.into(),
                    trials: vec![completed(0.2, &[("x", 0.21)]), completed(0.4, &[])],
                })
                .await
                .expect("add trials");
            assert_eq!(inputs(&added), [with_executed as i32, without as i32], "{name}: AddTrials");
            // Suggest (PENDING: no model input), then Report with the executed point.
            let suggested = service
                .suggest(pb::SuggestRequest { study: name.into(), worker_id: "w".into(), count: 2 })
                .await
                .expect("suggest");
            assert_eq!(inputs(&suggested), [Unspecified as i32; 2], "{name}: PENDING trials");
            let report = |trial: &pb::Trial, outcome, executed: &[(&str, f64)]| pb::ReportRequest {
                study: name.into(),
                trial_id: trial.id,
                outcome: Some(outcome),
                executed_parameters: executed.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
                ..Default::default()
            };
            let value = pb::report_request::Outcome::Value(1.0);
            let reported = service
                .report(report(&suggested[0], value.clone(), &[("x", 0.3), ("y", 0.6)]))
                .await
                .expect("report");
            assert_eq!(reported.model_input, with_executed as i32, "{name}: Report");
            let retried =
                service.report(report(&suggested[0], value, &[("x", 0.3), ("y", 0.6)])).await.expect("retry");
            assert_eq!(retried.model_input, with_executed as i32, "{name}: a retried Report");
            let failure = pb::report_request::Outcome::Failure(pb::Failure { reason: "broke".into() });
            let failed =
                service.report(report(&suggested[1], failure, &[("x", 0.3)])).await.expect("failure");
            assert_eq!(failed.model_input, Unspecified as i32, "{name}: a FAILED trial is in no model");
            // The reads say the same, and nothing of it is stored.
            let listed = service
                .list_trials(pb::ListTrialsRequest { study: name.into(), ..Default::default() })
                .await
                .expect("list")
                .trials;
            assert_eq!(
                inputs(&listed),
                [with_executed as i32, without as i32, with_executed as i32, Unspecified as i32],
                "{name}: ListTrials"
            );
            let got = service
                .get_trial(pb::GetTrialRequest { study: name.into(), trial_id: added[1].id })
                .await
                .expect("get");
            assert_eq!(got.model_input, without as i32, "{name}: GetTrial");
            let record = service.load(name).await.expect("record");
            let stored = service.store.trial(record.id, reported.id).await.expect("read").expect("stored");
            assert_eq!(stored.model_input, Unspecified as i32, "{name}: stored trials carry no model input");
        }
    }
}
