//! The embedded backend: studies and trials in sled, in one process.
//!
//! Trees (docs/design.md §2): `studies` (name → [`StudyRecord`]), `trials` (study id BE ‖ trial
//! id BE → [`TrialRecord`], so a prefix scan returns one study's trials in id order), `pending`
//! (the same keys, empty values: the trials whose stored state is PENDING, so the calls every
//! worker makes — Suggest's expiry and affinity, the pending points — read those few trials
//! instead of decoding the whole study), `recommendations` (study id BE ‖ data version BE →
//! `pb::RecommendationSnapshot`, one per model fit: derived data, written without a flush of
//! its own and rebuilt by the next fit if a crash loses it), `warm_starts` (study id BE →
//! [`StoredWarmStart`], the newest fit's hyperparameter samples: derived the same way),
//! `in_flight` (study id BE →
//! [`InFlight`]: a commit or deletion being applied, see below), `meta` (schema version and
//! the study-id counter). Records are versioned protobuf. Callers flush ([`Store::flush`])
//! before acknowledging a mutation, because sled only guarantees durability after a flush.
//!
//! **Why no sled transactions.** In sled 0.34 every multi-key transaction and `apply_batch`
//! seals and writes the log's IO buffer twice (`PageCache::pin_log`, marked a HACK there) and
//! takes sled's global write lock. Measured with `examples/load` (64 clients, SOBOL studies,
//! 2-core AMD EPYC): ≈ 4 `pwrite` + `sync_file_range` per Suggest+Report pair *even with
//! every flush disabled*, half the server's CPU, and 1 350–1 540 pairs/s against 2 570–2 920
//! with single-key writes. So a mutation is a sequence of single-key writes made atomic by
//! a redo record instead:
//!
//! 1. under the study's lock (a stripe of [`SledStore::locks`]), check the compare-and-set,
//! 2. write the whole mutation to `in_flight` under the study's id (one key: atomic),
//! 3. apply it key by key — trial rows and the pending index first, the study record last,
//! 4. remove the `in_flight` entry.
//!
//! sled recovers a *prefix* of its log after a crash (it refuses a later segment whose
//! predecessor was torn: sled's `pagecache/segment.rs`), and one thread's writes enter the
//! log in order. So after a crash each mutation is either absent, or its `in_flight` entry
//! survived and [`SledStore::open`] applies it again (every step is an idempotent put or
//! delete), or it was applied whole. Readers do not take the lock: while a commit is applied
//! they may see its new trial rows a moment before the study record that counts them, never
//! the record before its rows, so a model fit labelled with a data version always holds at
//! least that version's data.
//!
//! The service serializes mutations of one study with a per-study lock, so within one
//! process commits never race; [`SledStore::commit`] still checks the study's revision, as
//! every backend must (a study deleted, or re-created, meanwhile is a conflict).

use super::{StoreError, StoredWarmStart, StudyRecord, TrialRecord};
use crate::group_commit::GroupCommit;
use robopt_proto::v1 as pb;
use std::hash::{Hash, Hasher};
use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

/// The schema this build writes. A newer schema on disk is refused, not misread; an older
/// one is upgraded on open (version 1 had no `pending` index: it is built from the trials;
/// version 2 had no `in_flight` tree, and needs nothing). Version 3 exists so that a binary
/// that does not finish interrupted mutations refuses a directory that may hold one.
pub const SCHEMA_VERSION: u32 = 3;
const SCHEMA_KEY: &[u8] = b"schema_version";
const NEXT_STUDY_ID_KEY: &[u8] = b"next_study_id";
const PROBE_KEY: &[u8] = b"health_probe";

/// Stripes of the per-study write locks: enough that unrelated studies rarely share one.
const LOCK_STRIPES: usize = 64;

/// A mutation being applied, kept in the `in_flight` tree until it is applied whole (see the
/// module notes): a commit (the study record as it will be stored, and its trials) or a
/// deletion.
#[derive(Clone, PartialEq, prost::Message)]
struct InFlight {
    /// The study record to store, revision already advanced; `None` for a deletion.
    #[prost(message, optional, tag = "1")]
    committed: Option<StudyRecord>,
    /// The commit's trials, as they will be stored.
    #[prost(message, repeated, tag = "2")]
    trials: Vec<pb::Trial>,
    /// The study being deleted (its name and id); `None` for a commit.
    #[prost(message, optional, tag = "3")]
    deleted: Option<StudyRecord>,
}

/// The sled database and its trees.
#[derive(Clone)]
pub struct SledStore {
    db: sled::Db,
    commits: GroupCommit,
    studies: sled::Tree,
    trials: sled::Tree,
    pending: sled::Tree,
    recommendations: sled::Tree,
    warm_starts: sled::Tree,
    in_flight: sled::Tree,
    meta: sled::Tree,
    /// Write locks striped by study name: a commit's compare-and-set and its writes, a
    /// deletion, and a recommendation's liveness check and insert each hold their study's.
    locks: Arc<[Mutex<()>; LOCK_STRIPES]>,
}

/// The key of a study's entry `n` (a trial id, a data version): study id BE ‖ n BE, so a
/// prefix scan returns one study's entries in order.
fn scoped_key(study_id: u64, n: u64) -> [u8; 16] {
    let mut key = [0; 16];
    key[..8].copy_from_slice(&study_id.to_be_bytes());
    key[8..].copy_from_slice(&n.to_be_bytes());
    key
}

fn decode<M: prost::Message + Default>(key: &[u8], bytes: &[u8]) -> Result<M, StoreError> {
    M::decode(bytes).map_err(|source| StoreError::Corrupt {
        key: key.iter().map(|b| format!("{b:02x}")).collect(),
        source,
    })
}

fn encode_trial(trial: &pb::Trial) -> Vec<u8> {
    prost::Message::encode_to_vec(&TrialRecord { version: 1, trial: Some(trial.clone()) })
}

/// How long [`SledStore::open`] waits for the directory's lock before it says who holds it.
///
/// sled 0.34 releases its file lock from a background thread that `Db::drop` signals but does
/// not join (spacejam/sled#1234), so a store reopened right after it was dropped — a server
/// restarted in place, a test reopening its directory — can find the lock still held for a
/// few milliseconds. A held lock that outlasts this wait belongs to another live process.
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// Opens sled in `dir`, retrying while its lock is held, for at most `wait`.
fn open_waiting_for_lock(dir: &Path, wait: std::time::Duration) -> Result<sled::Db, StoreError> {
    let deadline = std::time::Instant::now() + wait;
    let mut pause = std::time::Duration::from_millis(5);
    loop {
        match sled::Config::new().path(dir).flush_every_ms(Some(500)).open() {
            Err(err) if is_lock_held(&err) => {
                let now = std::time::Instant::now();
                if now >= deadline {
                    return Err(StoreError::Locked { dir: dir.to_path_buf() });
                }
                std::thread::sleep(pause.min(deadline - now));
                pause = (pause * 2).min(std::time::Duration::from_millis(100));
            }
            opened => return Ok(opened?),
        }
    }
}

/// Whether sled refused to open because another handle holds the directory's lock. sled 0.34
/// reports this only in the message of an `io::ErrorKind::Other` error.
fn is_lock_held(err: &sled::Error) -> bool {
    matches!(err, sled::Error::Io(io) if io.to_string().contains("could not acquire lock"))
}

impl SledStore {
    /// Opens (or creates) the store in `dir`, refusing a newer schema, and waiting briefly
    /// for a lock that a store just dropped may still hold ([`LOCK_WAIT`]).
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        Self::open_with(dir, GroupCommit::start)
    }

    /// Opens the store with its flushes run by `flush`: lets tests inject storage faults.
    #[cfg(test)]
    pub(crate) fn open_with_flush(
        dir: &Path,
        flush: crate::group_commit::FlushFn,
    ) -> Result<Self, StoreError> {
        Self::open_with(dir, move |_| GroupCommit::start_with(flush))
    }

    fn open_with(
        dir: &Path,
        start_commits: impl FnOnce(sled::Db) -> std::io::Result<GroupCommit>,
    ) -> Result<Self, StoreError> {
        let db = open_waiting_for_lock(dir, LOCK_WAIT)?;
        let commits = start_commits(db.clone()).map_err(|err| StoreError::Sled(sled::Error::Io(err)))?;
        let store = Self {
            commits,
            studies: db.open_tree("studies")?,
            trials: db.open_tree("trials")?,
            pending: db.open_tree("pending")?,
            recommendations: db.open_tree("recommendations")?,
            warm_starts: db.open_tree("warm_starts")?,
            in_flight: db.open_tree("in_flight")?,
            meta: db.open_tree("meta")?,
            locks: Arc::new(std::array::from_fn(|_| Mutex::new(()))),
            db,
        };
        let stored = store
            .meta
            .get(SCHEMA_KEY)?
            .map(|bytes| bytes.as_ref().try_into().map(u32::from_be_bytes).unwrap_or(u32::MAX));
        match stored {
            Some(found) if found > SCHEMA_VERSION => return Err(StoreError::NewerSchema { found }),
            Some(found) if found < 2 => store.build_pending_index()?,
            _ => {}
        }
        if stored != Some(SCHEMA_VERSION) {
            store.meta.insert(SCHEMA_KEY, &SCHEMA_VERSION.to_be_bytes())?;
            store.db.flush()?;
        }
        store.finish_interrupted_mutations()?;
        Ok(store)
    }

    /// Applies again every mutation a crash interrupted (its `in_flight` entry survived), so
    /// each is whole, then makes that durable.
    fn finish_interrupted_mutations(&self) -> Result<(), StoreError> {
        let mut finished = 0;
        for entry in self.in_flight.iter() {
            let (key, value) = entry?;
            self.apply(&decode(&key, &value)?)?;
            self.in_flight.remove(key)?;
            finished += 1;
        }
        if finished > 0 {
            self.db.flush()?;
            tracing::warn!(finished, "store: mutations interrupted by a crash were applied again");
        }
        Ok(())
    }

    /// The write lock of the study named `name`.
    fn lock(&self, name: &str) -> MutexGuard<'_, ()> {
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        name.hash(&mut hasher);
        let stripe = (hasher.finish() % LOCK_STRIPES as u64) as usize;
        // The lock guards no data of its own, so a panic elsewhere cannot leave it inconsistent.
        self.locks[stripe].lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Records `change` in `in_flight`, applies it, and clears it: the protocol of the module
    /// notes. The caller holds the study's lock. Returns [`Self::apply`]'s count.
    fn apply_whole(&self, study_id: u64, change: &InFlight) -> Result<u64, StoreError> {
        let key = study_id.to_be_bytes();
        self.in_flight.insert(key, prost::Message::encode_to_vec(change))?;
        let removed = self.apply(change)?;
        self.in_flight.remove(key)?;
        Ok(removed)
    }

    /// Writes a mutation key by key. Every step is an idempotent put or delete, so applying
    /// it again after a crash finishes it. A commit writes its trial rows (a trial's pending
    /// entry before it becomes pending, after it stops being so) and then the study record,
    /// so no reader sees a record that counts rows not yet written. Returns the number of
    /// trials a deletion removed (0 for a commit).
    fn apply(&self, change: &InFlight) -> Result<u64, StoreError> {
        let mut removed = 0;
        if let Some(record) = &change.committed {
            for trial in &change.trials {
                let key = scoped_key(record.id, trial.id);
                if trial.state == pb::TrialState::Pending as i32 {
                    self.pending.insert(key, &[])?;
                    self.trials.insert(key, encode_trial(trial))?;
                } else {
                    self.trials.insert(key, encode_trial(trial))?;
                    self.pending.remove(key)?;
                }
            }
            self.studies.insert(record.name.as_bytes(), prost::Message::encode_to_vec(record))?;
        }
        if let Some(study) = &change.deleted {
            if self.stored_id(&study.name)? == Some(study.id) {
                self.studies.remove(study.name.as_bytes())?;
            }
            let prefix = study.id.to_be_bytes();
            for key in self.trials.scan_prefix(prefix).keys() {
                let key = key?;
                self.trials.remove(&key)?;
                self.pending.remove(&key)?;
                removed += 1;
            }
            for key in self.recommendations.scan_prefix(prefix).keys() {
                self.recommendations.remove(key?)?;
            }
            self.warm_starts.remove(prefix)?;
        }
        Ok(removed)
    }

    /// The id of the study stored under `name`, if any.
    fn stored_id(&self, name: &str) -> Result<Option<u64>, StoreError> {
        self.studies
            .get(name.as_bytes())?
            .map(|bytes| decode::<StudyRecord>(name.as_bytes(), &bytes).map(|record| record.id))
            .transpose()
    }

    /// Upgrade from schema 1: index every trial stored as PENDING.
    fn build_pending_index(&self) -> Result<(), StoreError> {
        let mut indexed = 0;
        for entry in self.trials.iter() {
            let (key, value) = entry?;
            let record: TrialRecord = decode(&key, &value)?;
            if record.trial.is_some_and(|t| t.state == pb::TrialState::Pending as i32) {
                self.pending.insert(key, &[])?;
                indexed += 1;
            }
        }
        tracing::info!(indexed, "store upgraded to schema {SCHEMA_VERSION}: pending-trial index built");
        Ok(())
    }

    /// Makes every write so far durable. Call before acknowledging a mutation.
    ///
    /// Concurrent callers share fsyncs by group commit ([`crate::group_commit`]): one
    /// flusher thread runs sled's blocking `flush` back to back for every caller waiting.
    /// (sled 0.34's `flush_async` can deadlock with concurrent callers: spacejam/sled#1308,
    /// #1241; seen here with 32 concurrent reporters.)
    pub async fn flush(&self) -> Result<(), StoreError> {
        self.commits.flush().await.map_err(StoreError::Flush)
    }

    /// A write and a flush of a probe key: whether the store can make writes durable right
    /// now, even when no client is writing (the server's health check runs it).
    pub async fn probe(&self) -> Result<(), StoreError> {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        self.meta.insert(PROBE_KEY, &now.as_nanos().to_be_bytes())?;
        self.flush().await
    }

    /// Follows whether flushes fail (the first failure's error, `None` once one succeeds
    /// again), so health can turn NOT_SERVING on the first failed write, not the next probe.
    pub fn flush_failures(&self) -> tokio::sync::watch::Receiver<Option<String>> {
        self.commits.failing()
    }

    /// The study named `name`, if any.
    pub fn study(&self, name: &str) -> Result<Option<StudyRecord>, StoreError> {
        self.studies.get(name.as_bytes())?.map(|bytes| decode(name.as_bytes(), &bytes)).transpose()
    }

    /// Number of studies.
    pub fn study_count(&self) -> usize {
        self.studies.len()
    }

    /// Number of PENDING trials across all studies (the pending index's size).
    pub fn pending_count(&self) -> usize {
        self.pending.len()
    }

    /// Bytes the database takes on disk, for monitoring.
    pub fn size_on_disk(&self) -> Result<u64, StoreError> {
        Ok(self.db.size_on_disk()?)
    }

    /// Up to `limit` studies with names after `after`, in name order.
    pub fn studies_after(&self, after: Option<&str>, limit: usize) -> Result<Vec<StudyRecord>, StoreError> {
        let iter = match after {
            Some(name) => self
                .studies
                .range::<&[u8], _>((std::ops::Bound::Excluded(name.as_bytes()), std::ops::Bound::Unbounded)),
            None => self.studies.iter(),
        };
        iter.take(limit)
            .map(|entry| {
                let (key, value) = entry?;
                decode(&key, &value)
            })
            .collect()
    }

    /// Stores a new study, giving it a fresh id. The caller has checked the name is free.
    ///
    /// The id counter is advanced by one atomic single-key update before the record is
    /// written, so a crash between the two skips an id and never reuses one.
    pub fn insert_study(&self, mut record: StudyRecord) -> Result<StudyRecord, StoreError> {
        let _lock = self.lock(&record.name);
        let advanced = self.meta.update_and_fetch(NEXT_STUDY_ID_KEY, |current| {
            let next = current.and_then(|bytes| bytes.try_into().ok()).map_or(1, u64::from_be_bytes);
            Some((next + 1).to_be_bytes().to_vec())
        })?;
        let after = advanced.as_deref().and_then(|bytes| bytes.try_into().ok()).map_or(2, u64::from_be_bytes);
        record.id = after - 1;
        self.studies.insert(record.name.as_bytes(), prost::Message::encode_to_vec(&record))?;
        Ok(record)
    }

    /// Writes a study record and some of its trials as one mutation (see the module notes),
    /// keeping the pending index in step with each trial's state. `study` is the record as
    /// read, changed: the write happens only if the stored record still has its id and
    /// revision, and it stores the next revision; otherwise nothing is written and the answer
    /// is [`StoreError::Conflict`].
    pub fn commit(&self, study: &StudyRecord, trials: &[pb::Trial]) -> Result<(), StoreError> {
        let _lock = self.lock(&study.name);
        let name = study.name.as_bytes();
        let stored = self.studies.get(name)?.map(|bytes| decode::<StudyRecord>(name, &bytes)).transpose()?;
        if !stored.is_some_and(|s| s.id == study.id && s.revision == study.revision) {
            return Err(StoreError::Conflict { study: study.name.clone() });
        }
        let next = StudyRecord { revision: study.revision + 1, ..study.clone() };
        let change = InFlight { committed: Some(next), trials: trials.to_vec(), deleted: None };
        self.apply_whole(study.id, &change).map(drop)
    }

    /// The trials of a study stored as PENDING (some may have expired since), in id order:
    /// a read of the pending index and of those trials only.
    pub fn pending_trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        let mut trials = Vec::new();
        for key in self.pending.scan_prefix(study_id.to_be_bytes()).keys() {
            let key = key?;
            // A key without its trial, or a trial no longer pending, is a commit being applied
            // (the module notes): skip it.
            if let Some(bytes) = self.trials.get(&key)? {
                let trial = decode::<TrialRecord>(&key, &bytes)?.trial.unwrap_or_default();
                if trial.state == pb::TrialState::Pending as i32 {
                    trials.push(trial);
                }
            }
        }
        Ok(trials)
    }

    /// Every trial of a study, in id order.
    pub fn trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        self.trials
            .scan_prefix(study_id.to_be_bytes())
            .map(|entry| {
                let (key, value) = entry?;
                let record: TrialRecord = decode(&key, &value)?;
                Ok(record.trial.unwrap_or_default())
            })
            .collect()
    }

    /// Up to `limit` trials of a study with ids ≥ `from_id`, in id order.
    pub fn trials_from(
        &self,
        study_id: u64,
        from_id: u64,
        limit: usize,
    ) -> Result<Vec<pb::Trial>, StoreError> {
        let start = scoped_key(study_id, from_id);
        let end = scoped_key(study_id, u64::MAX);
        self.trials
            .range(start..=end)
            .take(limit)
            .map(|entry| {
                let (key, value) = entry?;
                let record: TrialRecord = decode(&key, &value)?;
                Ok(record.trial.unwrap_or_default())
            })
            .collect()
    }

    /// One trial.
    pub fn trial(&self, study_id: u64, trial_id: u64) -> Result<Option<pb::Trial>, StoreError> {
        let key = scoped_key(study_id, trial_id);
        self.trials
            .get(key)?
            .map(|bytes| decode::<TrialRecord>(&key, &bytes).map(|r| r.trial.unwrap_or_default()))
            .transpose()
    }

    /// Deletes a study, all its trials and its recommendation history as one mutation (see
    /// the module notes). Returns the trial count.
    pub fn delete_study(&self, study: &StudyRecord) -> Result<u64, StoreError> {
        let _lock = self.lock(&study.name);
        let change = InFlight { committed: None, trials: Vec::new(), deleted: Some(study.clone()) };
        self.apply_whole(study.id, &change)
    }

    /// Records the recommendation a fit on `data_version` of a study gave. Not flushed here:
    /// the history is derived data, made durable by the next acknowledged write's fsync. A
    /// study deleted meanwhile (its record gone or re-created under a new id) gets nothing,
    /// so no orphan outlives it: the check and the insert hold the study's lock, which a
    /// deletion takes too.
    pub fn record_recommendation(
        &self,
        study: &StudyRecord,
        data_version: u64,
        snapshot: &pb::RecommendationSnapshot,
    ) -> Result<(), StoreError> {
        let _lock = self.lock(&study.name);
        if self.stored_id(&study.name)? == Some(study.id) {
            self.recommendations
                .insert(scoped_key(study.id, data_version), prost::Message::encode_to_vec(snapshot))?;
        }
        Ok(())
    }

    /// Keeps a fit's warm start unless a newer one is kept; derived data, not flushed here,
    /// and refused quietly for a deleted study, under the study's lock as
    /// [`SledStore::record_recommendation`] is.
    pub fn record_warm_start(&self, study: &StudyRecord, warm: &StoredWarmStart) -> Result<(), StoreError> {
        let _lock = self.lock(&study.name);
        if self.stored_id(&study.name)? != Some(study.id) {
            return Ok(());
        }
        let key = study.id.to_be_bytes();
        let kept = self.warm_start(study.id)?;
        if kept.is_none_or(|kept| kept.data_version <= warm.data_version) {
            self.warm_starts.insert(key, prost::Message::encode_to_vec(warm))?;
        }
        Ok(())
    }

    /// The study's kept warm start, if any.
    pub fn warm_start(&self, study_id: u64) -> Result<Option<StoredWarmStart>, StoreError> {
        let key = study_id.to_be_bytes();
        self.warm_starts.get(key)?.map(|bytes| decode(&key, &bytes)).transpose()
    }

    /// Up to `limit` of a study's recommendation snapshots from data version `from_version`
    /// on, oldest first, each with its data version.
    pub fn recommendations_from(
        &self,
        study_id: u64,
        from_version: u64,
        limit: usize,
    ) -> Result<Vec<(u64, pb::RecommendationSnapshot)>, StoreError> {
        let start = scoped_key(study_id, from_version);
        let end = scoped_key(study_id, u64::MAX);
        self.recommendations
            .range(start..=end)
            .take(limit)
            .map(|entry| {
                let (key, value) = entry?;
                let version = key.get(8..16).and_then(|b| b.try_into().ok()).map_or(0, u64::from_be_bytes);
                Ok((version, decode(&key, &value)?))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study(name: &str) -> StudyRecord {
        StudyRecord { version: 1, name: name.into(), next_trial_id: 1, ..Default::default() }
    }

    /// Commits `trials` to the study as it is stored now (the service's read-modify-write).
    fn commit(store: &SledStore, name: &str, trials: &[pb::Trial]) {
        let current = store.study(name).expect("read").expect("exists");
        store.commit(&current, trials).expect("commit");
    }

    #[test]
    fn trials_come_back_in_id_order_per_study_and_survive_reopen() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let store = SledStore::open(dir.path()).expect("open");
            let a = store.insert_study(study("a")).expect("insert");
            let b = store.insert_study(study("b")).expect("insert");
            assert_ne!(a.id, b.id);
            let trials: Vec<pb::Trial> =
                [3u64, 1, 256, 2].iter().map(|&id| pb::Trial { id, ..Default::default() }).collect();
            commit(&store, "a", &trials);
            commit(&store, "b", &[pb::Trial { id: 1, ..Default::default() }]);
            store.db.flush().expect("flush");
        }
        let store = SledStore::open(dir.path()).expect("reopen");
        let a = store.study("a").expect("read").expect("exists");
        let ids: Vec<u64> = store.trials(a.id).expect("scan").iter().map(|t| t.id).collect();
        assert_eq!(ids, [1, 2, 3, 256]);
        let names: Vec<String> =
            store.studies_after(Some("a"), 10).expect("list").into_iter().map(|s| s.name).collect();
        assert_eq!(names, ["b"]);
        assert_eq!(store.delete_study(&a).expect("delete"), 4);
        assert!(store.study("a").expect("read").is_none());
        assert_eq!(store.trials(a.id).expect("scan").len(), 0);
    }

    fn trial(id: u64, state: pb::TrialState) -> pb::Trial {
        pb::Trial { id, state: state as i32, ..Default::default() }
    }

    fn pending_ids(store: &SledStore, study_id: u64) -> Vec<u64> {
        store.pending_trials(study_id).expect("pending").iter().map(|t| t.id).collect()
    }

    #[test]
    fn the_pending_index_follows_every_state_change_and_deletion() {
        use pb::TrialState::{Completed, Failed, Pending, Stale};
        let dir = tempfile::tempdir().expect("tempdir");
        let store = SledStore::open(dir.path()).expect("open");
        let a = store.insert_study(study("a")).expect("insert");
        let b = store.insert_study(study("b")).expect("insert");
        let batch: Vec<_> = (1..=5).map(|id| trial(id, Pending)).collect();
        commit(&store, "a", &batch);
        commit(&store, "b", &[trial(1, Pending), trial(2, Completed)]);
        assert_eq!(pending_ids(&store, a.id), [1, 2, 3, 4, 5]);
        commit(&store, "a", &[trial(2, Completed), trial(4, Failed), trial(5, Stale)]);
        assert_eq!(pending_ids(&store, a.id), [1, 3]);
        // A pending trial stays indexed when rewritten as pending (a renewed lease).
        commit(&store, "a", &[trial(3, Pending)]);
        assert_eq!(pending_ids(&store, a.id), [1, 3]);
        assert_eq!(pending_ids(&store, b.id), [1]);
        store.delete_study(&a).expect("delete");
        assert!(pending_ids(&store, a.id).is_empty());
        assert!(store.pending.scan_prefix(a.id.to_be_bytes()).next().is_none(), "no orphaned keys");
        assert_eq!(pending_ids(&store, b.id), [1]);
    }

    #[test]
    fn a_schema_1_store_gets_its_pending_index_on_open() {
        use pb::TrialState::{Completed, Pending, Stale};
        let dir = tempfile::tempdir().expect("tempdir");
        let id = {
            let store = SledStore::open(dir.path()).expect("open");
            let a = store.insert_study(study("a")).expect("insert");
            commit(
                &store,
                "a",
                &[trial(1, Completed), trial(2, Pending), trial(3, Stale), trial(4, Pending)],
            );
            // What a schema-1 server left behind: the same trials, no index.
            store.pending.clear().expect("clear");
            store.meta.insert(SCHEMA_KEY, &1u32.to_be_bytes()).expect("write");
            store.db.flush().expect("flush");
            a.id
        };
        let store = SledStore::open(dir.path()).expect("reopen");
        assert_eq!(pending_ids(&store, id), [2, 4]);
        let version = store.meta.get(SCHEMA_KEY).expect("read").expect("present");
        assert_eq!(version.as_ref(), SCHEMA_VERSION.to_be_bytes());
    }

    #[test]
    fn a_commit_from_a_stale_read_or_onto_a_deleted_study_writes_nothing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = SledStore::open(dir.path()).expect("open");
        let read = store.insert_study(study("a")).expect("insert");
        let mut first = read.clone();
        first.next_trial_id = 2;
        store.commit(&first, &[trial(1, pb::TrialState::Pending)]).expect("first writer");
        let stored = store.study("a").expect("read").expect("exists");
        assert_eq!((stored.revision, stored.next_trial_id), (read.revision + 1, 2));
        // A second writer that read the same revision would hand out trial 1 again: refused.
        let err = store.commit(&first, &[trial(1, pb::TrialState::Completed)]).expect_err("stale read");
        assert!(matches!(&err, StoreError::Conflict { study } if study == "a"), "{err}");
        assert!(err.to_string().contains("retry"), "{err}");
        assert_eq!(
            store.trial(read.id, 1).expect("read").expect("kept").state,
            pb::TrialState::Pending as i32
        );
        // Deleted, then re-created under the same name: the old study's record is stale too.
        store.delete_study(&stored).expect("delete");
        assert!(matches!(store.commit(&stored, &[]), Err(StoreError::Conflict { .. })));
        assert!(store.study("a").expect("read").is_none(), "a refused commit re-creates nothing");
        let again = store.insert_study(study("a")).expect("re-create");
        assert!(matches!(store.commit(&stored, &[]), Err(StoreError::Conflict { .. })));
        store.commit(&again, &[]).expect("the new study's own read");
    }

    /// Threads writing one study from their own reads: of writers that read the same
    /// revision exactly one commits, and retried read-modify-writes hand out dense ids.
    #[test]
    fn racing_writers_on_one_study_win_once_per_revision_and_hand_out_dense_ids() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = SledStore::open(dir.path()).expect("open");
        let read = store.insert_study(study("race")).expect("insert");
        let start = std::sync::Barrier::new(8);
        let wins: usize = std::thread::scope(|scope| {
            let writers: Vec<_> = (0..8)
                .map(|_| {
                    scope.spawn(|| {
                        let mut next = read.clone();
                        next.next_trial_id = 2;
                        start.wait();
                        usize::from(store.commit(&next, &[trial(1, pb::TrialState::Pending)]).is_ok())
                    })
                })
                .collect();
            writers.into_iter().map(|w| w.join().expect("writer")).sum()
        });
        assert_eq!(wins, 1, "writers that read one revision: exactly one commits");
        std::thread::scope(|scope| {
            for _ in 0..8 {
                scope.spawn(|| {
                    for _ in 0..20 {
                        loop {
                            let mut record = store.study("race").expect("read").expect("exists");
                            let id = record.next_trial_id;
                            record.next_trial_id += 1;
                            match store.commit(&record, &[trial(id, pb::TrialState::Pending)]) {
                                Ok(()) => break,
                                Err(StoreError::Conflict { .. }) => continue,
                                Err(err) => panic!("commit: {err}"),
                            }
                        }
                    }
                });
            }
        });
        let record = store.study("race").expect("read").expect("exists");
        let ids: Vec<u64> = store.trials(record.id).expect("scan").iter().map(|t| t.id).collect();
        assert_eq!(ids, (1..=161).collect::<Vec<_>>(), "dense ids, each once");
        assert_eq!(record.next_trial_id, 162);
        assert_eq!(record.revision, read.revision + 161);
    }

    /// A crash in the middle of applying a commit (here: after its `in_flight` record and the
    /// first of its writes) leaves a state that reopening finishes: the commit whole.
    #[test]
    fn a_commit_interrupted_by_a_crash_is_finished_on_open() {
        use pb::TrialState::{Completed, Pending};
        let dir = tempfile::tempdir().expect("tempdir");
        let id = {
            let store = SledStore::open(dir.path()).expect("open");
            let read = store.insert_study(study("a")).expect("insert");
            let mut first = read.clone();
            first.next_trial_id = 3;
            store.commit(&first, &[trial(1, Pending), trial(2, Pending)]).expect("commit");
            let stored = store.study("a").expect("read").expect("exists");
            // What a crash after step 2 and the first write of step 3 leaves on disk.
            let next =
                StudyRecord { revision: stored.revision + 1, next_trial_id: 4, completed_count: 1, ..stored };
            let trials = vec![trial(1, Completed), trial(3, Pending)];
            let change = InFlight { committed: Some(next), trials, deleted: None };
            store
                .in_flight
                .insert(read.id.to_be_bytes(), prost::Message::encode_to_vec(&change))
                .expect("write");
            store.trials.insert(scoped_key(read.id, 1), encode_trial(&trial(1, Completed))).expect("write");
            store.db.flush().expect("flush");
            read.id
        };
        let store = SledStore::open(dir.path()).expect("reopen");
        let record = store.study("a").expect("read").expect("exists");
        assert_eq!((record.revision, record.next_trial_id, record.completed_count), (2, 4, 1));
        assert_eq!(store.trial(id, 1).expect("read").expect("kept").state, Completed as i32);
        assert_eq!(pending_ids(&store, id), [2, 3], "trial 1 left the index, trial 3 joined it");
        assert!(store.in_flight.is_empty(), "nothing is left in flight");
        // Reopening again changes nothing: applying a mutation twice is applying it once.
        drop(store);
        let store = SledStore::open(dir.path()).expect("reopen");
        assert_eq!(store.study("a").expect("read").expect("exists"), record);
        assert_eq!(pending_ids(&store, id), [2, 3]);
    }

    /// A crash in the middle of a deletion (the record gone, its trials and history not yet)
    /// is finished on open, and a namesake created since under a new id is not touched.
    #[test]
    fn a_deletion_interrupted_by_a_crash_is_finished_on_open() {
        use pb::TrialState::{Completed, Pending};
        let dir = tempfile::tempdir().expect("tempdir");
        let (old, new) = {
            let store = SledStore::open(dir.path()).expect("open");
            let old = store.insert_study(study("a")).expect("insert");
            commit(&store, "a", &[trial(1, Completed), trial(2, Pending)]);
            let snapshot = pb::RecommendationSnapshot { completed_trials: 1, ..Default::default() };
            store.record_recommendation(&old, 1, &snapshot).expect("history");
            let change = InFlight { committed: None, trials: Vec::new(), deleted: Some(old.clone()) };
            store
                .in_flight
                .insert(old.id.to_be_bytes(), prost::Message::encode_to_vec(&change))
                .expect("write");
            store.studies.remove("a").expect("write");
            let new = store.insert_study(study("a")).expect("namesake");
            store.db.flush().expect("flush");
            (old, new)
        };
        let store = SledStore::open(dir.path()).expect("reopen");
        assert!(store.trials(old.id).expect("scan").is_empty());
        assert!(pending_ids(&store, old.id).is_empty());
        assert!(store.recommendations_from(old.id, 0, 10).expect("history").is_empty());
        assert_eq!(store.study("a").expect("read").expect("namesake kept").id, new.id);
        assert!(store.in_flight.is_empty());
    }

    /// A lock held by a live store is waited for, then refused with a message naming the
    /// directory; a lock released during the wait is taken (as after sled's late release).
    #[test]
    fn a_held_directory_is_waited_for_and_then_refused_by_name() {
        let dir = tempfile::tempdir().expect("tempdir");
        let holder = SledStore::open(dir.path()).expect("open");
        let err =
            open_waiting_for_lock(dir.path(), std::time::Duration::from_millis(50)).expect_err("refused");
        assert!(matches!(err, StoreError::Locked { .. }), "{err}");
        assert!(err.to_string().contains(&dir.path().display().to_string()), "{err}");
        let release = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(200));
            drop(holder);
        });
        open_waiting_for_lock(dir.path(), LOCK_WAIT).expect("taken once released");
        release.join().expect("holder thread");
    }

    #[test]
    fn a_recommendation_for_a_deleted_study_is_not_recorded() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = SledStore::open(dir.path()).expect("open");
        let old = store.insert_study(study("a")).expect("insert");
        store.delete_study(&old).expect("delete");
        let new = store.insert_study(study("a")).expect("namesake");
        let snapshot = pb::RecommendationSnapshot::default();
        store.record_recommendation(&old, 1, &snapshot).expect("refused quietly");
        store.record_recommendation(&new, 1, &snapshot).expect("recorded");
        assert!(store.recommendations_from(old.id, 0, 10).expect("history").is_empty());
        assert_eq!(store.recommendations_from(new.id, 0, 10).expect("history").len(), 1);
    }

    #[test]
    fn a_newer_schema_is_refused_with_a_clear_message() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let store = SledStore::open(dir.path()).expect("open");
            store.meta.insert(SCHEMA_KEY, &(SCHEMA_VERSION + 1).to_be_bytes()).expect("write");
            store.db.flush().expect("flush");
        }
        let err = SledStore::open(dir.path()).err().expect("refused");
        assert!(err.to_string().contains("newer"), "{err}");
    }
}
