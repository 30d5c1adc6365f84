//! The embedded backend: studies and trials in sled, in one process.
//!
//! Trees (docs/design.md §2): `studies` (name → [`StudyRecord`]), `trials` (study id BE ‖ trial
//! id BE → [`TrialRecord`], so a prefix scan returns one study's trials in id order), `pending`
//! (the same keys, empty values: the trials whose stored state is PENDING, so the calls every
//! worker makes — Suggest's expiry and affinity, the pending points — read those few trials
//! instead of decoding the whole study), `recommendations` (study id BE ‖ data version BE →
//! `pb::RecommendationSnapshot`, one per model fit: derived data, written without a flush of
//! its own and rebuilt by the next fit if a crash loses it), `meta` (schema version and the study-id counter). Records are versioned protobuf. Every mutation is
//! one sled transaction; callers flush ([`Store::flush`]) before acknowledging it, because sled
//! only guarantees durability after a flush.
//!
//! The service serializes mutations of one study with a per-study lock, so within one
//! process commits never race; [`SledStore::commit`] still checks the study's revision, as
//! every backend must (a study deleted, or re-created, meanwhile is a conflict).

use super::{StoreError, StudyRecord, TrialRecord};
use crate::group_commit::GroupCommit;
use robopt_proto::v1 as pb;
use sled::transaction::{ConflictableTransactionError, TransactionError, Transactional};
use std::path::Path;

/// The schema this build writes. A newer schema on disk is refused, not misread; an older
/// one is upgraded on open (version 1 had no `pending` index: it is built from the trials).
pub const SCHEMA_VERSION: u32 = 2;
const SCHEMA_KEY: &[u8] = b"schema_version";
const NEXT_STUDY_ID_KEY: &[u8] = b"next_study_id";
const PROBE_KEY: &[u8] = b"health_probe";

/// The sled database and its trees.
#[derive(Clone)]
pub struct SledStore {
    db: sled::Db,
    commits: GroupCommit,
    studies: sled::Tree,
    trials: sled::Tree,
    pending: sled::Tree,
    recommendations: sled::Tree,
    meta: sled::Tree,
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

fn flatten(err: TransactionError<StoreError>) -> StoreError {
    match err {
        TransactionError::Abort(err) => err,
        TransactionError::Storage(err) => StoreError::Sled(err),
    }
}

fn encode_trial(trial: &pb::Trial) -> Vec<u8> {
    prost::Message::encode_to_vec(&TrialRecord { version: 1, trial: Some(trial.clone()) })
}

impl SledStore {
    /// Opens (or creates) the store in `dir`, refusing a newer schema.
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
        let db = sled::Config::new().path(dir).flush_every_ms(Some(500)).open()?;
        let commits = start_commits(db.clone()).map_err(|err| StoreError::Sled(sled::Error::Io(err)))?;
        let store = Self {
            commits,
            studies: db.open_tree("studies")?,
            trials: db.open_tree("trials")?,
            pending: db.open_tree("pending")?,
            recommendations: db.open_tree("recommendations")?,
            meta: db.open_tree("meta")?,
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
        Ok(store)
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
    pub fn insert_study(&self, mut record: StudyRecord) -> Result<StudyRecord, StoreError> {
        let stored = (&self.studies, &self.meta)
            .transaction(|(studies, meta)| {
                let next = match meta.get(NEXT_STUDY_ID_KEY)? {
                    Some(bytes) => bytes.as_ref().try_into().map(u64::from_be_bytes).unwrap_or(1),
                    None => 1,
                };
                meta.insert(NEXT_STUDY_ID_KEY, &(next + 1).to_be_bytes())?;
                let mut record = record.clone();
                record.id = next;
                studies.insert(record.name.as_bytes(), prost::Message::encode_to_vec(&record))?;
                Ok(record)
            })
            .map_err(flatten)?;
        record.id = stored.id;
        Ok(record)
    }

    /// Writes a study record and some of its trials in one transaction, keeping the pending
    /// index in step with each trial's state. `study` is the record as read, changed: the
    /// write happens only if the stored record still has its id and revision, and it stores
    /// the next revision; otherwise nothing is written and the answer is
    /// [`StoreError::Conflict`].
    pub fn commit(&self, study: &StudyRecord, trials: &[pb::Trial]) -> Result<(), StoreError> {
        let next = StudyRecord { revision: study.revision + 1, ..study.clone() };
        let study_bytes = prost::Message::encode_to_vec(&next);
        let trial_rows: Vec<([u8; 16], Vec<u8>, bool)> = trials
            .iter()
            .map(|t| (scoped_key(study.id, t.id), encode_trial(t), t.state == pb::TrialState::Pending as i32))
            .collect();
        (&self.studies, &self.trials, &self.pending)
            .transaction(|(studies, trials_tree, pending)| {
                let name = study.name.as_bytes();
                let stored = studies
                    .get(name)?
                    .map(|bytes| decode::<StudyRecord>(name, &bytes))
                    .transpose()
                    .map_err(ConflictableTransactionError::Abort)?;
                if !stored.is_some_and(|s| s.id == study.id && s.revision == study.revision) {
                    let conflict = StoreError::Conflict { study: study.name.clone() };
                    return Err(ConflictableTransactionError::Abort(conflict));
                }
                studies.insert(name, study_bytes.as_slice())?;
                for (key, bytes, is_pending) in &trial_rows {
                    trials_tree.insert(&key[..], bytes.as_slice())?;
                    if *is_pending {
                        pending.insert(&key[..], &[])?;
                    } else {
                        pending.remove(&key[..])?;
                    }
                }
                Ok(())
            })
            .map_err(flatten)
    }

    /// The trials of a study stored as PENDING (some may have expired since), in id order:
    /// a read of the pending index and of those trials only.
    pub fn pending_trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        let mut trials = Vec::new();
        for key in self.pending.scan_prefix(study_id.to_be_bytes()).keys() {
            let key = key?;
            // A key without its trial cannot come from `commit`; skip rather than fail.
            if let Some(bytes) = self.trials.get(&key)? {
                let record: TrialRecord = decode(&key, &bytes)?;
                trials.push(record.trial.unwrap_or_default());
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

    /// Deletes a study, all its trials and its recommendation history in one transaction.
    /// Returns the trial count.
    pub fn delete_study(&self, study: &StudyRecord) -> Result<u64, StoreError> {
        let prefix = study.id.to_be_bytes();
        let keys: Vec<sled::IVec> =
            self.trials.scan_prefix(prefix).keys().collect::<Result<_, sled::Error>>()?;
        let snapshots: Vec<sled::IVec> =
            self.recommendations.scan_prefix(prefix).keys().collect::<Result<_, sled::Error>>()?;
        (&self.studies, &self.trials, &self.pending, &self.recommendations)
            .transaction(|(studies, trials, pending, recommendations)| {
                studies.remove(study.name.as_bytes())?;
                for key in &keys {
                    trials.remove(key)?;
                    pending.remove(key)?;
                }
                for key in &snapshots {
                    recommendations.remove(key)?;
                }
                Ok(())
            })
            .map_err(flatten)?;
        Ok(keys.len() as u64)
    }

    /// Records the recommendation a fit on `data_version` of a study gave. Not flushed here:
    /// the history is derived data, made durable by the next acknowledged write's fsync. A
    /// study deleted meanwhile (its record gone or re-created under a new id) gets nothing,
    /// so no orphan outlives it.
    pub fn record_recommendation(
        &self,
        study: &StudyRecord,
        data_version: u64,
        snapshot: &pb::RecommendationSnapshot,
    ) -> Result<(), StoreError> {
        let bytes = prost::Message::encode_to_vec(snapshot);
        (&self.studies, &self.recommendations)
            .transaction(|(studies, recommendations)| {
                let current = studies.get(study.name.as_bytes())?;
                let alive = current
                    .map(|b| decode::<StudyRecord>(study.name.as_bytes(), &b).map(|r| r.id == study.id))
                    .transpose()
                    .map_err(ConflictableTransactionError::Abort)?
                    .unwrap_or(false);
                if alive {
                    recommendations.insert(&scoped_key(study.id, data_version), bytes.as_slice())?;
                }
                Ok(())
            })
            .map_err(flatten)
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
