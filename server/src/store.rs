//! The durable store: studies and trials in sled.
//!
//! Trees (docs/design.md §2): `studies` (name → [`StudyRecord`]), `trials` (study id BE ‖ trial
//! id BE → [`TrialRecord`], so a prefix scan returns one study's trials in id order), `meta`
//! (schema version and the study-id counter). Records are versioned protobuf. Every mutation is
//! one sled transaction; callers flush ([`Store::flush`]) before acknowledging it, because sled
//! only guarantees durability after a flush.
//!
//! The store does no locking of its own beyond sled's: the service serializes mutations of
//! one study with a per-study lock, so transactions never race within a study.

use robopt_proto::v1 as pb;
use sled::transaction::{TransactionError, Transactional};
use std::path::Path;

/// The schema this build writes. A newer schema on disk is refused, not misread.
pub const SCHEMA_VERSION: u32 = 1;
const SCHEMA_KEY: &[u8] = b"schema_version";
const NEXT_STUDY_ID_KEY: &[u8] = b"next_study_id";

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
}

/// The sled database and its trees.
#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    commits: crate::group_commit::GroupCommit,
    studies: sled::Tree,
    trials: sled::Tree,
    meta: sled::Tree,
}

fn trial_key(study_id: u64, trial_id: u64) -> [u8; 16] {
    let mut key = [0; 16];
    key[..8].copy_from_slice(&study_id.to_be_bytes());
    key[8..].copy_from_slice(&trial_id.to_be_bytes());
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

impl Store {
    /// Opens (or creates) the store in `dir`, refusing a newer schema.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        let db = sled::Config::new().path(dir).flush_every_ms(Some(500)).open()?;
        let commits = crate::group_commit::GroupCommit::start(db.clone())
            .map_err(|err| StoreError::Sled(sled::Error::Io(err)))?;
        let store = Self {
            commits,
            studies: db.open_tree("studies")?,
            trials: db.open_tree("trials")?,
            meta: db.open_tree("meta")?,
            db,
        };
        match store.meta.get(SCHEMA_KEY)? {
            Some(bytes) => {
                let found = bytes.as_ref().try_into().map(u32::from_be_bytes).unwrap_or(u32::MAX);
                if found > SCHEMA_VERSION {
                    return Err(StoreError::NewerSchema { found });
                }
            }
            None => {
                store.meta.insert(SCHEMA_KEY, &SCHEMA_VERSION.to_be_bytes())?;
                store.db.flush()?;
            }
        }
        Ok(store)
    }

    /// Makes every write so far durable. Call before acknowledging a mutation.
    ///
    /// Concurrent callers share fsyncs by group commit ([`crate::group_commit`]): one
    /// flusher thread runs sled's blocking `flush` back to back for every caller waiting.
    /// (sled 0.34's `flush_async` can deadlock with concurrent callers: spacejam/sled#1308,
    /// #1241; seen here with 32 concurrent reporters.)
    pub async fn flush(&self) -> Result<(), StoreError> {
        self.commits.flush().await.map_err(|message| {
            StoreError::Sled(sled::Error::Io(std::io::Error::other(format!("flush failed: {message}"))))
        })
    }

    /// The study named `name`, if any.
    pub fn study(&self, name: &str) -> Result<Option<StudyRecord>, StoreError> {
        self.studies.get(name.as_bytes())?.map(|bytes| decode(name.as_bytes(), &bytes)).transpose()
    }

    /// Number of studies.
    pub fn study_count(&self) -> usize {
        self.studies.len()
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

    /// Writes a study record and some of its trials in one transaction.
    pub fn commit(&self, study: &StudyRecord, trials: &[pb::Trial]) -> Result<(), StoreError> {
        let study_bytes = prost::Message::encode_to_vec(study);
        let trial_rows: Vec<([u8; 16], Vec<u8>)> =
            trials.iter().map(|t| (trial_key(study.id, t.id), encode_trial(t))).collect();
        (&self.studies, &self.trials)
            .transaction(|(studies, trials_tree)| {
                studies.insert(study.name.as_bytes(), study_bytes.as_slice())?;
                for (key, bytes) in &trial_rows {
                    trials_tree.insert(&key[..], bytes.as_slice())?;
                }
                Ok(())
            })
            .map_err(flatten)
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

    /// Trials of a study with ids ≥ `from_id`, in id order, while `keep_going` says so.
    pub fn trials_from(
        &self,
        study_id: u64,
        from_id: u64,
        mut visit: impl FnMut(pb::Trial) -> bool,
    ) -> Result<(), StoreError> {
        let start = trial_key(study_id, from_id);
        let end = trial_key(study_id, u64::MAX);
        for entry in self.trials.range(start..=end) {
            let (key, value) = entry?;
            let record: TrialRecord = decode(&key, &value)?;
            if !visit(record.trial.unwrap_or_default()) {
                break;
            }
        }
        Ok(())
    }

    /// One trial.
    pub fn trial(&self, study_id: u64, trial_id: u64) -> Result<Option<pb::Trial>, StoreError> {
        let key = trial_key(study_id, trial_id);
        self.trials
            .get(key)?
            .map(|bytes| decode::<TrialRecord>(&key, &bytes).map(|r| r.trial.unwrap_or_default()))
            .transpose()
    }

    /// Deletes a study and all its trials in one transaction. Returns the trial count.
    pub fn delete_study(&self, study: &StudyRecord) -> Result<u64, StoreError> {
        let keys: Vec<sled::IVec> =
            self.trials.scan_prefix(study.id.to_be_bytes()).keys().collect::<Result<_, sled::Error>>()?;
        (&self.studies, &self.trials)
            .transaction(|(studies, trials)| {
                studies.remove(study.name.as_bytes())?;
                for key in &keys {
                    trials.remove(key)?;
                }
                Ok(())
            })
            .map_err(flatten)?;
        Ok(keys.len() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study(name: &str) -> StudyRecord {
        StudyRecord { version: 1, name: name.into(), next_trial_id: 1, ..Default::default() }
    }

    #[test]
    fn trials_come_back_in_id_order_per_study_and_survive_reopen() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let store = Store::open(dir.path()).expect("open");
            let a = store.insert_study(study("a")).expect("insert");
            let b = store.insert_study(study("b")).expect("insert");
            assert_ne!(a.id, b.id);
            let trials: Vec<pb::Trial> =
                [3u64, 1, 256, 2].iter().map(|&id| pb::Trial { id, ..Default::default() }).collect();
            store.commit(&a, &trials).expect("commit");
            store.commit(&b, &[pb::Trial { id: 1, ..Default::default() }]).expect("commit");
            store.db.flush().expect("flush");
        }
        let store = Store::open(dir.path()).expect("reopen");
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

    #[test]
    fn a_newer_schema_is_refused_with_a_clear_message() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let store = Store::open(dir.path()).expect("open");
            store.meta.insert(SCHEMA_KEY, &(SCHEMA_VERSION + 1).to_be_bytes()).expect("write");
            store.db.flush().expect("flush");
        }
        let err = Store::open(dir.path()).err().expect("refused");
        assert!(err.to_string().contains("newer"), "{err}");
    }
}
