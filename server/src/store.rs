//! The durable store: studies, trials and recommendation histories.
//!
//! [`Store`] is what the service calls; its backend does the storing:
//! - [`SledStore`], the default: sled in the server's own data directory, one process
//!   (docs/design.md §2);
//! - [`PgStore`]: PostgreSQL (`--database`), shared by any number of server replicas
//!   (docs/deployment.md).
//!
//! The interface is the contract both keep, so the service is the same over either:
//! - every method is async: a networked backend waits on I/O, sled runs its scans on the
//!   blocking pool so they never stall the reactor;
//! - a write is durable once [`Store::flush`] returns (sled: group commit; a backend whose
//!   commits are durable on their own returns at once);
//! - [`Store::commit`] is a compare-and-set on the study's [`StudyRecord::revision`], the
//!   only thing that makes a read-modify-write of a study safe when the service's per-study
//!   lock is not the only writer (another process, a deletion);
//! - trial ids are dense per study because only a commit that read the latest revision can
//!   hand out `next_trial_id`;
//! - [`Store::lock_study`] serializes one study's mutations across processes where several
//!   share the backend, in arrival order, so the compare-and-set rarely fails and no writer
//!   starves (sled has one process, whose per-study lock already does this).

mod pg_store;
mod pg_tls;
mod sled_store;

pub use pg_store::{AdvisoryLock, PgStore};
pub use sled_store::SledStore;

use robopt_proto::v1 as pb;
use std::path::Path;

/// A stored study: its spec with defaults resolved, and its counters.
#[derive(Clone, PartialEq, prost::Message)]
pub struct StudyRecord {
    /// Record format version.
    #[prost(uint32, tag = "1")]
    pub version: u32,
    /// Internal id, never reused, so orphaned keys of a deleted study can never collide.
    #[prost(uint64, tag = "2")]
    pub id: u64,
    /// The study's name.
    #[prost(string, tag = "3")]
    pub name: String,
    /// The resolved spec.
    #[prost(message, optional, tag = "4")]
    pub spec: Option<pb::StudySpec>,
    /// Creation time.
    #[prost(message, optional, tag = "5")]
    pub create_time: Option<prost_types::Timestamp>,
    /// Id the next trial gets (ids are dense from 1).
    #[prost(uint64, tag = "6")]
    pub next_trial_id: u64,
    /// Number of COMPLETED trials.
    #[prost(uint64, tag = "7")]
    pub completed_count: u64,
    /// Bumped whenever the completed data changes, so cached model fits know they are old.
    #[prost(uint64, tag = "8")]
    pub data_version: u64,
    /// Bumped by every commit of the study ([`Store::commit`]): a commit names the revision
    /// it read and is refused if another writer committed since, so a read-modify-write of
    /// a study is atomic even when several processes share the store. 0 before it existed.
    #[prost(uint64, tag = "9")]
    pub revision: u64,
}

impl StudyRecord {
    /// Number of trials the study has, in all states.
    pub fn trial_count(&self) -> u64 {
        self.next_trial_id.saturating_sub(1)
    }
}

/// A stored trial.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TrialRecord {
    /// Record format version.
    #[prost(uint32, tag = "1")]
    pub version: u32,
    /// The trial as the API shows it (its state as last written; lease expiry is applied
    /// when it is read).
    #[prost(message, optional, tag = "2")]
    pub trial: Option<pb::Trial>,
}

/// Where a study's newest model fit ended: its hyperparameter samples. A study's first fit
/// in a new process (after a restart) or on another replica starts its chain there and
/// burns in as a refit does, instead of from the prior with a cold start's budget. Derived data, like the recommendation history: kept one per study, the
/// newest data version winning, never flushed on its own, and gone with the study.
#[derive(Clone, PartialEq, prost::Message)]
pub struct StoredWarmStart {
    /// The study's data version the fit read.
    #[prost(uint64, tag = "1")]
    pub data_version: u64,
    /// How many observations the fit saw (the next fit burns in per report since).
    #[prost(uint64, tag = "2")]
    pub fitted_observations: u64,
    /// The kept hyperparameter vectors, last sample last.
    #[prost(message, repeated, tag = "3")]
    pub samples: Vec<HyperparameterSample>,
    /// The seed of the fit's lazily built state, so a restarted process rebuilds that very
    /// fit (absent in records written before it was kept).
    #[prost(uint64, optional, tag = "4")]
    pub model_seed: Option<u64>,
}

/// One hyperparameter vector of a [`StoredWarmStart`].
#[derive(Clone, PartialEq, prost::Message)]
pub struct HyperparameterSample {
    /// The vector, in the engine's layout for the study's settings.
    #[prost(double, repeated, tag = "1")]
    pub values: Vec<f64>,
}

/// The answer of [`Store::claim_fit`].
pub enum FitClaim {
    /// Fit, and keep this until the fit's warm start is written (it may hold nothing: on
    /// sled, or when the claim could not be asked for).
    Granted(Option<Box<AdvisoryLock>>),
    /// Another process is fitting the study now; its warm start lands in the store when it
    /// lets go.
    Busy,
}

/// What can go wrong in the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// sled failed (I/O, corruption).
    #[error("storage error: {0}")]
    Sled(#[from] sled::Error),
    /// A record could not be decoded.
    #[error("corrupt record under key {key}: {source}")]
    Corrupt {
        /// Hex of the key.
        key: String,
        /// The decode error.
        source: prost::DecodeError,
    },
    /// The data directory or database was written by a newer robopt.
    #[error("the store has schema version {found}, newer than this server's; upgrade robopt-server or use another --data-dir or --database")]
    NewerSchema {
        /// The version on disk.
        found: u32,
    },
    /// Another process holds the data directory's lock (sled allows one process per
    /// directory), and kept it past [`SledStore::open`]'s wait.
    #[error("the data directory {} is in use by another process (another robopt-server?); stop it or use another --data-dir", dir.display())]
    Locked {
        /// The directory.
        dir: std::path::PathBuf,
    },
    /// Writes could not be made durable.
    #[error("storage error: flush failed: {0}")]
    Flush(String),
    /// A commit named a revision of the study that is no longer the stored one: another
    /// writer committed, or deleted the study, since it was read. Nothing was written.
    #[error("study {study:?} changed while this call ran; retry it")]
    Conflict {
        /// The study's name.
        study: String,
    },
    /// A blocking storage task did not finish (the runtime is shutting down).
    #[error("storage task failed: {0}")]
    Task(String),
    /// PostgreSQL failed or could not be reached: transient as a rule (a restart, a
    /// failover, a full pool), so the call is worth retrying.
    #[error("database error: {0}")]
    Database(String),
}

/// Where the service's data lives. Cheap to clone (handles share one database).
#[derive(Clone)]
pub enum Store {
    /// sled in a local data directory.
    Sled(SledStore),
    /// A PostgreSQL database, possibly shared with other replicas.
    Postgres(PgStore),
}

/// Runs a sled call that scans or deletes on the blocking pool, off the async reactor.
async fn off_reactor<T: Send + 'static>(
    store: &SledStore,
    work: impl FnOnce(&SledStore) -> Result<T, StoreError> + Send + 'static,
) -> Result<T, StoreError> {
    let store = store.clone();
    tokio::task::spawn_blocking(move || work(&store))
        .await
        .map_err(|err| StoreError::Task(err.to_string()))?
}

impl Store {
    /// Opens (or creates) the sled store in `dir`, refusing a newer schema.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        SledStore::open(dir).map(Self::Sled)
    }

    /// Connects to the PostgreSQL database at `url` with a pool of at most `connections`,
    /// migrating its schema, refusing a newer one.
    pub async fn open_postgres(url: &str, connections: usize) -> Result<Self, StoreError> {
        PgStore::open(url, connections).await.map(Self::Postgres)
    }

    /// The sled store with its flushes run by `flush`: lets tests inject storage faults.
    #[cfg(test)]
    pub(crate) fn open_with_flush(
        dir: &Path,
        flush: crate::group_commit::FlushFn,
    ) -> Result<Self, StoreError> {
        SledStore::open_with_flush(dir, flush).map(Self::Sled)
    }

    /// Makes every write so far durable. Call before acknowledging a mutation.
    pub async fn flush(&self) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.flush().await,
            Self::Postgres(store) => store.flush().await,
        }
    }

    /// A write and a flush of a probe key: whether the store can make writes durable right
    /// now, even when no client is writing (the server's health check runs it).
    pub async fn probe(&self) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.probe().await,
            Self::Postgres(store) => store.probe().await,
        }
    }

    /// Follows whether flushes fail (the first failure's error, `None` once one succeeds
    /// again), so health can turn NOT_SERVING on the first failed write, not the next probe.
    pub fn flush_failures(&self) -> tokio::sync::watch::Receiver<Option<String>> {
        match self {
            Self::Sled(store) => store.flush_failures(),
            Self::Postgres(store) => store.flush_failures(),
        }
    }

    /// The study named `name`, if any.
    pub async fn study(&self, name: &str) -> Result<Option<StudyRecord>, StoreError> {
        match self {
            Self::Sled(store) => store.study(name),
            Self::Postgres(store) => store.study(name).await,
        }
    }

    /// Number of studies.
    pub async fn study_count(&self) -> Result<usize, StoreError> {
        match self {
            Self::Sled(store) => Ok(store.study_count()),
            Self::Postgres(store) => store.study_count().await,
        }
    }

    /// Number of PENDING trials across all studies.
    pub async fn pending_count(&self) -> Result<usize, StoreError> {
        match self {
            Self::Sled(store) => Ok(store.pending_count()),
            Self::Postgres(store) => store.pending_count().await,
        }
    }

    /// Bytes the data take on disk, for monitoring.
    pub async fn size_on_disk(&self) -> Result<u64, StoreError> {
        match self {
            Self::Sled(store) => store.size_on_disk(),
            Self::Postgres(store) => store.size_on_disk().await,
        }
    }

    /// Up to `limit` studies with names after `after`, in name order.
    pub async fn studies_after(
        &self,
        after: Option<&str>,
        limit: usize,
    ) -> Result<Vec<StudyRecord>, StoreError> {
        match self {
            Self::Sled(store) => {
                let after = after.map(str::to_owned);
                off_reactor(store, move |s| s.studies_after(after.as_deref(), limit)).await
            }
            Self::Postgres(store) => store.studies_after(after, limit).await,
        }
    }

    /// Stores a new study, giving it a fresh id that is never reused. The caller has checked
    /// the name is free.
    pub async fn insert_study(&self, record: StudyRecord) -> Result<StudyRecord, StoreError> {
        match self {
            Self::Sled(store) => store.insert_study(record),
            Self::Postgres(store) => store.insert_study(record).await,
        }
    }

    /// Takes study `study_id`'s cross-process write lock: `None` where this process is the
    /// only writer (sled). Hold it from the read to the commit of a mutation.
    pub async fn lock_study(&self, study_id: u64) -> Result<Option<AdvisoryLock>, StoreError> {
        match self {
            Self::Sled(_) => Ok(None),
            Self::Postgres(store) => store.lock_study(study_id).await.map(Some),
        }
    }

    /// Claims the right to sample `study_id`'s model among the processes sharing this store,
    /// without waiting, so replicas fit a study one at a time and take each other's fits
    /// instead of each sampling its own. One process owns a sled store: there the claim is
    /// always granted and holds nothing.
    pub async fn claim_fit(&self, study_id: u64) -> FitClaim {
        match self {
            Self::Sled(_) => FitClaim::Granted(None),
            Self::Postgres(store) => match store.claim_fit(study_id).await {
                Some(lock) => FitClaim::Granted(Some(Box::new(lock))),
                None => FitClaim::Busy,
            },
        }
    }

    /// Writes a study record (as read, changed) and some of its trials atomically, if the
    /// stored record still has the id and revision it was read with; else
    /// [`StoreError::Conflict`] and nothing is written. Not durable until [`Self::flush`].
    pub async fn commit(&self, study: &StudyRecord, trials: &[pb::Trial]) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.commit(study, trials),
            Self::Postgres(store) => store.commit(study, trials).await,
        }
    }

    /// The trials of a study stored as PENDING (some may have expired since), in id order.
    pub async fn pending_trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => store.pending_trials(study_id),
            Self::Postgres(store) => store.pending_trials(study_id).await,
        }
    }

    /// Every trial of a study, in id order.
    pub async fn trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => off_reactor(store, move |s| s.trials(study_id)).await,
            Self::Postgres(store) => store.trials(study_id).await,
        }
    }

    /// Up to `limit` trials of a study with ids ≥ `from_id`, in id order.
    pub async fn trials_from(
        &self,
        study_id: u64,
        from_id: u64,
        limit: usize,
    ) -> Result<Vec<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => off_reactor(store, move |s| s.trials_from(study_id, from_id, limit)).await,
            Self::Postgres(store) => store.trials_from(study_id, from_id, limit).await,
        }
    }

    /// One trial.
    pub async fn trial(&self, study_id: u64, trial_id: u64) -> Result<Option<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => store.trial(study_id, trial_id),
            Self::Postgres(store) => store.trial(study_id, trial_id).await,
        }
    }

    /// Deletes a study, all its trials and its recommendation history atomically. Returns
    /// the trial count.
    pub async fn delete_study(&self, study: &StudyRecord) -> Result<u64, StoreError> {
        match self {
            Self::Sled(store) => {
                let study = study.clone();
                off_reactor(store, move |s| s.delete_study(&study)).await
            }
            Self::Postgres(store) => store.delete_study(study).await,
        }
    }

    /// Records the recommendation a fit on `data_version` of a study gave: derived data, not
    /// flushed on its own. A study deleted meanwhile (gone, or re-created under a new id)
    /// gets nothing, so no orphan outlives it.
    pub async fn record_recommendation(
        &self,
        study: &StudyRecord,
        data_version: u64,
        snapshot: &pb::RecommendationSnapshot,
    ) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.record_recommendation(study, data_version, snapshot),
            Self::Postgres(store) => store.record_recommendation(study, data_version, snapshot).await,
        }
    }

    /// Keeps `warm` as the study's warm start unless one of a newer data version is kept
    /// (two replicas' fits may land in either order). Derived data, not flushed on its own; a
    /// study deleted meanwhile gets nothing.
    pub async fn record_warm_start(
        &self,
        study: &StudyRecord,
        warm: &StoredWarmStart,
    ) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.record_warm_start(study, warm),
            Self::Postgres(store) => store.record_warm_start(study, warm).await,
        }
    }

    /// The study's kept warm start, if any fit has left one.
    pub async fn warm_start(&self, study_id: u64) -> Result<Option<StoredWarmStart>, StoreError> {
        match self {
            Self::Sled(store) => store.warm_start(study_id),
            Self::Postgres(store) => store.warm_start(study_id).await,
        }
    }

    /// Up to `limit` of a study's recommendation snapshots from data version `from_version`
    /// on, oldest first, each with its data version.
    pub async fn recommendations_from(
        &self,
        study_id: u64,
        from_version: u64,
        limit: usize,
    ) -> Result<Vec<(u64, pb::RecommendationSnapshot)>, StoreError> {
        match self {
            Self::Sled(store) => {
                off_reactor(store, move |s| s.recommendations_from(study_id, from_version, limit)).await
            }
            Self::Postgres(store) => store.recommendations_from(study_id, from_version, limit).await,
        }
    }
}

/// The contract every backend keeps, run against each: sled always, PostgreSQL when
/// `ROBOPT_TEST_POSTGRES` names a server (see [`crate::testing`]).
#[cfg(test)]
mod contract {
    use super::*;

    /// The backends to test: a fresh sled directory (kept alive by the guard) and, when
    /// available, a fresh PostgreSQL database.
    async fn backends(test: &str) -> Vec<(Store, Option<tempfile::TempDir>)> {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut stores = vec![(Store::open(dir.path()).expect("open sled"), Some(dir))];
        if let Some(admin) = crate::testing::test_postgres(test) {
            let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
            stores.push((Store::open_postgres(&url, 4).await.expect("open postgres"), None));
        }
        stores
    }

    fn backend(store: &Store) -> &'static str {
        match store {
            Store::Sled(_) => "sled",
            Store::Postgres(_) => "postgres",
        }
    }

    fn study(name: &str) -> StudyRecord {
        StudyRecord { version: 1, name: name.into(), next_trial_id: 1, ..Default::default() }
    }

    fn trial(id: u64, state: pb::TrialState) -> pb::Trial {
        pb::Trial { id, state: state as i32, value: Some(id as f64), ..Default::default() }
    }

    /// Commits `trials` to the study as stored now (the service's read-modify-write).
    async fn commit(store: &Store, name: &str, trials: &[pb::Trial]) {
        let current = store.study(name).await.expect("read").expect("exists");
        store.commit(&current, trials).await.expect("commit");
        store.flush().await.expect("flush");
    }

    fn ids(trials: &[pb::Trial]) -> Vec<u64> {
        trials.iter().map(|t| t.id).collect()
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn trials_and_studies_read_back_in_order_and_deletion_takes_everything() {
        use pb::TrialState::{Completed, Pending};
        for (store, _guard) in backends("store contract: order and deletion").await {
            let name = backend(&store);
            let a = store.insert_study(study("a")).await.expect("insert");
            let b = store.insert_study(study("b")).await.expect("insert");
            store.insert_study(study("B")).await.expect("insert");
            assert_ne!(a.id, b.id, "{name}");
            let batch: Vec<_> = [3u64, 1, 256, 2].iter().map(|&id| trial(id, Completed)).collect();
            commit(&store, "a", &batch).await;
            commit(&store, "b", &[trial(1, Pending)]).await;
            assert_eq!(ids(&store.trials(a.id).await.expect("scan")), [1, 2, 3, 256], "{name}");
            assert_eq!(ids(&store.trials_from(a.id, 2, 2).await.expect("range")), [2, 3], "{name}");
            assert_eq!(store.trial(a.id, 256).await.expect("read").expect("exists").value, Some(256.0));
            assert!(store.trial(a.id, 4).await.expect("read").is_none(), "{name}");
            // Names in bytewise order, as sled's keys sort: "B" < "a" < "b".
            let names = |records: Vec<StudyRecord>| records.into_iter().map(|s| s.name).collect::<Vec<_>>();
            assert_eq!(names(store.studies_after(None, 10).await.expect("list")), ["B", "a", "b"], "{name}");
            assert_eq!(names(store.studies_after(Some("a"), 10).await.expect("list")), ["b"], "{name}");
            assert_eq!(store.study_count().await.expect("count"), 3, "{name}");
            assert_eq!(store.pending_count().await.expect("count"), 1, "{name}");
            let snapshot = |n| pb::RecommendationSnapshot { completed_trials: n, ..Default::default() };
            for version in [2, 1, 3] {
                store.record_recommendation(&a, version, &snapshot(version)).await.expect("record");
            }
            let history = store.recommendations_from(a.id, 2, 10).await.expect("history");
            let versions: Vec<(u64, u64)> = history.iter().map(|(v, s)| (*v, s.completed_trials)).collect();
            assert_eq!(versions, [(2, 2), (3, 3)], "{name}");

            let a = store.study("a").await.expect("read").expect("exists");
            assert_eq!(store.delete_study(&a).await.expect("delete"), 4, "{name}");
            store.flush().await.expect("flush");
            assert!(store.study("a").await.expect("read").is_none(), "{name}");
            assert!(store.trials(a.id).await.expect("scan").is_empty(), "{name}");
            assert!(store.recommendations_from(a.id, 0, 10).await.expect("history").is_empty(), "{name}");
            // A fit that finishes after the deletion leaves no orphan.
            store.record_recommendation(&a, 4, &snapshot(4)).await.expect("record");
            assert!(store.recommendations_from(a.id, 0, 10).await.expect("history").is_empty(), "{name}");
            assert_eq!(ids(&store.trials(b.id).await.expect("scan")), [1], "{name}: other studies untouched");
            let recreated = store.insert_study(study("a")).await.expect("re-create");
            assert!(recreated.id > b.id, "{name}: ids are never reused");
            store.probe().await.expect("probe");
            assert!(store.size_on_disk().await.expect("size") > 0, "{name}");
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_study_keeps_its_newest_warm_start_which_goes_with_it() {
        for (store, _guard) in backends("store contract: warm starts").await {
            let name = backend(&store);
            let a = store.insert_study(study("a")).await.expect("insert");
            let b = store.insert_study(study("b")).await.expect("insert");
            let warm = |data_version, values: &[f64]| StoredWarmStart {
                data_version,
                fitted_observations: data_version * 10,
                samples: vec![HyperparameterSample { values: values.to_vec() }; 2],
                model_seed: (data_version != 2).then_some(u64::MAX - data_version),
            };
            assert_eq!(store.warm_start(a.id).await.expect("read"), None, "{name}: no fit yet");
            store.record_warm_start(&a, &warm(2, &[0.5, -1.25])).await.expect("record");
            // A fit on older data landing later (another replica's) does not replace it.
            store.record_warm_start(&a, &warm(1, &[9.0])).await.expect("record");
            assert_eq!(store.warm_start(a.id).await.expect("read"), Some(warm(2, &[0.5, -1.25])), "{name}");
            store.record_warm_start(&a, &warm(3, &[f64::MIN_POSITIVE, 1e300])).await.expect("record");
            let kept = store.warm_start(a.id).await.expect("read");
            assert_eq!(kept, Some(warm(3, &[f64::MIN_POSITIVE, 1e300])), "{name}: bit for bit");
            store.record_warm_start(&b, &warm(7, &[1.0])).await.expect("record");

            let a = store.study("a").await.expect("read").expect("exists");
            store.delete_study(&a).await.expect("delete");
            assert_eq!(store.warm_start(a.id).await.expect("read"), None, "{name}: gone with the study");
            // A fit that lands after the deletion leaves no orphan.
            store.record_warm_start(&a, &warm(4, &[1.0])).await.expect("record");
            assert_eq!(store.warm_start(a.id).await.expect("read"), None, "{name}");
            assert_eq!(store.warm_start(b.id).await.expect("read"), Some(warm(7, &[1.0])), "{name}");
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_pending_trials_follow_every_state_change() {
        use pb::TrialState::{Completed, Failed, Pending, Stale};
        for (store, _guard) in backends("store contract: pending trials").await {
            let name = backend(&store);
            let a = store.insert_study(study("a")).await.expect("insert");
            let b = store.insert_study(study("b")).await.expect("insert");
            let batch: Vec<_> = (1..=5).map(|id| trial(id, Pending)).collect();
            commit(&store, "a", &batch).await;
            commit(&store, "b", &[trial(1, Pending), trial(2, Completed)]).await;
            let pending = |id| {
                let store = store.clone();
                async move { ids(&store.pending_trials(id).await.expect("pending")) }
            };
            assert_eq!(pending(a.id).await, [1, 2, 3, 4, 5], "{name}");
            commit(&store, "a", &[trial(2, Completed), trial(4, Failed), trial(5, Stale)]).await;
            assert_eq!(pending(a.id).await, [1, 3], "{name}");
            commit(&store, "a", &[trial(3, Pending)]).await;
            assert_eq!(pending(a.id).await, [1, 3], "{name}: a renewed lease stays pending");
            assert_eq!(pending(b.id).await, [1], "{name}");
            assert_eq!(store.pending_count().await.expect("count"), 3, "{name}");
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_commit_from_a_stale_read_or_onto_a_deleted_study_writes_nothing() {
        for (store, _guard) in backends("store contract: compare-and-set").await {
            let name = backend(&store);
            let read = store.insert_study(study("a")).await.expect("insert");
            let mut first = read.clone();
            first.next_trial_id = 2;
            store.commit(&first, &[trial(1, pb::TrialState::Pending)]).await.expect("first writer");
            let stored = store.study("a").await.expect("read").expect("exists");
            assert_eq!((stored.revision, stored.next_trial_id), (read.revision + 1, 2), "{name}");
            // A second writer that read the same revision would hand out trial 1 again.
            let err = store.commit(&first, &[trial(1, pb::TrialState::Completed)]).await.expect_err("stale");
            assert!(matches!(&err, StoreError::Conflict { study } if study == "a"), "{name}: {err}");
            let kept = store.trial(read.id, 1).await.expect("read").expect("kept");
            assert_eq!(
                kept.state,
                pb::TrialState::Pending as i32,
                "{name}: the refused commit wrote nothing"
            );
            store.delete_study(&stored).await.expect("delete");
            assert!(matches!(store.commit(&stored, &[]).await, Err(StoreError::Conflict { .. })), "{name}");
            assert!(store.study("a").await.expect("read").is_none(), "{name}: nothing re-created");
            let again = store.insert_study(study("a")).await.expect("re-create");
            assert!(matches!(store.commit(&stored, &[]).await, Err(StoreError::Conflict { .. })), "{name}");
            store.commit(&again, &[]).await.expect("the new study's own read");
        }
    }

    /// Two pools on one database are two replicas: writers on both, each a
    /// read-modify-write that retries lost compare-and-sets, hand out every trial id once.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn replicas_racing_on_one_study_hand_out_dense_ids_each_once() {
        let Some(admin) = crate::testing::test_postgres("store contract: racing replicas") else { return };
        let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
        let replicas = [
            Store::open_postgres(&url, 4).await.expect("replica 1"),
            Store::open_postgres(&url, 4).await.expect("replica 2"),
        ];
        replicas[0].insert_study(study("race")).await.expect("insert");
        // The same name from the other replica: refused, to be retried as a read.
        assert!(matches!(replicas[1].insert_study(study("race")).await, Err(StoreError::Conflict { .. })));
        let mut writers = tokio::task::JoinSet::new();
        for writer in 0..16 {
            let store = replicas[writer % 2].clone();
            writers.spawn(async move {
                let mut conflicts = 0;
                for _ in 0..10 {
                    loop {
                        let mut record = store.study("race").await.expect("read").expect("exists");
                        let id = record.next_trial_id;
                        record.next_trial_id += 1;
                        match store.commit(&record, &[trial(id, pb::TrialState::Pending)]).await {
                            Ok(()) => break,
                            Err(StoreError::Conflict { .. }) => conflicts += 1,
                            Err(err) => panic!("commit: {err}"),
                        }
                    }
                }
                conflicts
            });
        }
        let conflicts: u32 = writers.join_all().await.into_iter().sum();
        let record = replicas[1].study("race").await.expect("read").expect("exists");
        let trials = replicas[1].trials(record.id).await.expect("scan");
        assert_eq!(ids(&trials), (1..=160).collect::<Vec<_>>(), "dense ids, each once");
        assert_eq!(record.next_trial_id, 161);
        assert!(conflicts > 0, "16 writers on two replicas never collided: the race was not tested");
    }

    #[tokio::test]
    async fn a_database_url_that_does_not_parse_names_the_flag() {
        let err = Store::open_postgres("postgres://robopt@[bad/db", 1).await.err().expect("refused");
        assert!(err.to_string().contains("--database is not a PostgreSQL URL"), "{err}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_schema_1_postgres_database_is_migrated_and_keeps_its_studies() {
        let Some(admin) = crate::testing::test_postgres("store contract: schema 1 → 2") else { return };
        let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
        // A database as the first release left it: schema 1 and a study.
        let (client, connection) =
            tokio_postgres::connect(&url, tokio_postgres::NoTls).await.expect("connect");
        tokio::spawn(connection);
        client.batch_execute(include_str!("../migrations/0001_studies_trials.sql")).await.expect("schema 1");
        client
            .batch_execute(
                "CREATE TABLE robopt_schema (version INTEGER NOT NULL); \
                 INSERT INTO robopt_schema (version) VALUES (1)",
            )
            .await
            .expect("version 1");
        let store = Store::open_postgres(&url, 2).await.expect("schema 1 opens");
        let a = store.insert_study(study("a")).await.expect("insert");
        drop(store);
        let version: i32 =
            client.query_one("SELECT version FROM robopt_schema", &[]).await.expect("read").get(0);
        assert_eq!(version as u32, pg_store::PG_SCHEMA_VERSION);
        let store = Store::open_postgres(&url, 2).await.expect("reopen");
        assert_eq!(store.study("a").await.expect("read").map(|s| s.id), Some(a.id));
        let warm = StoredWarmStart {
            data_version: 1,
            fitted_observations: 3,
            samples: Vec::new(),
            model_seed: Some(7),
        };
        store.record_warm_start(&a, &warm).await.expect("the new table");
        assert_eq!(store.warm_start(a.id).await.expect("read"), Some(warm));
    }

    #[tokio::test]
    async fn a_newer_postgres_schema_is_refused_with_a_clear_message() {
        let Some(admin) = crate::testing::test_postgres("store contract: newer schema") else { return };
        let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
        drop(Store::open_postgres(&url, 1).await.expect("first open migrates"));
        let (client, connection) =
            tokio_postgres::connect(&url, tokio_postgres::NoTls).await.expect("connect");
        tokio::spawn(connection);
        client.batch_execute("UPDATE robopt_schema SET version = version + 1").await.expect("bump");
        let err = Store::open_postgres(&url, 1).await.err().expect("refused");
        assert!(err.to_string().contains("newer"), "{err}");
        let url_error =
            Store::open_postgres("postgres://nobody@127.0.0.1:1/none", 1).await.err().map(|e| e.to_string());
        assert!(url_error.is_some(), "a server that is not there fails the open");
    }
}
