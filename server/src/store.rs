//! The durable store: studies, trials and recommendation histories.
//!
//! [`Store`] is what the service calls; its backend does the storing. Today that is
//! [`SledStore`]: sled in the server's own data directory, one process (docs/design.md §2).
//! The interface is the contract any backend must keep, so that a shared database can join
//! without touching the service:
//! - every method is async: a networked backend waits on I/O, sled runs its scans on the
//!   blocking pool so they never stall the reactor;
//! - a write is durable once [`Store::flush`] returns (sled: group commit; a backend whose
//!   commits are durable on their own returns at once);
//! - [`Store::commit`] is a compare-and-set on the study's [`StudyRecord::revision`], the
//!   only thing that makes a read-modify-write of a study safe when the service's per-study
//!   lock is not the only writer (another process, a deletion);
//! - trial ids are dense per study because only a commit that read the latest revision can
//!   hand out `next_trial_id`.

mod sled_store;

pub use sled_store::{SledStore, SCHEMA_VERSION};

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
    /// The data directory was written by a newer robopt.
    #[error("data directory has schema version {found}, newer than this server's {SCHEMA_VERSION}; upgrade robopt-server or use another --data-dir")]
    NewerSchema {
        /// The version on disk.
        found: u32,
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
}

/// Where the service's data lives. Cheap to clone (handles share one database).
#[derive(Clone)]
pub enum Store {
    /// sled in a local data directory.
    Sled(SledStore),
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
        }
    }

    /// A write and a flush of a probe key: whether the store can make writes durable right
    /// now, even when no client is writing (the server's health check runs it).
    pub async fn probe(&self) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.probe().await,
        }
    }

    /// Follows whether flushes fail (the first failure's error, `None` once one succeeds
    /// again), so health can turn NOT_SERVING on the first failed write, not the next probe.
    pub fn flush_failures(&self) -> tokio::sync::watch::Receiver<Option<String>> {
        match self {
            Self::Sled(store) => store.flush_failures(),
        }
    }

    /// The study named `name`, if any.
    pub async fn study(&self, name: &str) -> Result<Option<StudyRecord>, StoreError> {
        match self {
            Self::Sled(store) => store.study(name),
        }
    }

    /// Number of studies.
    pub async fn study_count(&self) -> Result<usize, StoreError> {
        match self {
            Self::Sled(store) => Ok(store.study_count()),
        }
    }

    /// Number of PENDING trials across all studies.
    pub async fn pending_count(&self) -> Result<usize, StoreError> {
        match self {
            Self::Sled(store) => Ok(store.pending_count()),
        }
    }

    /// Bytes the data take on disk, for monitoring.
    pub async fn size_on_disk(&self) -> Result<u64, StoreError> {
        match self {
            Self::Sled(store) => store.size_on_disk(),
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
        }
    }

    /// Stores a new study, giving it a fresh id that is never reused. The caller has checked
    /// the name is free.
    pub async fn insert_study(&self, record: StudyRecord) -> Result<StudyRecord, StoreError> {
        match self {
            Self::Sled(store) => store.insert_study(record),
        }
    }

    /// Writes a study record (as read, changed) and some of its trials atomically, if the
    /// stored record still has the id and revision it was read with; else
    /// [`StoreError::Conflict`] and nothing is written. Not durable until [`Self::flush`].
    pub async fn commit(&self, study: &StudyRecord, trials: &[pb::Trial]) -> Result<(), StoreError> {
        match self {
            Self::Sled(store) => store.commit(study, trials),
        }
    }

    /// The trials of a study stored as PENDING (some may have expired since), in id order.
    pub async fn pending_trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => store.pending_trials(study_id),
        }
    }

    /// Every trial of a study, in id order.
    pub async fn trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => off_reactor(store, move |s| s.trials(study_id)).await,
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
        }
    }

    /// One trial.
    pub async fn trial(&self, study_id: u64, trial_id: u64) -> Result<Option<pb::Trial>, StoreError> {
        match self {
            Self::Sled(store) => store.trial(study_id, trial_id),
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
        }
    }
}
