//! The shared backend: studies and trials in PostgreSQL, for any number of server replicas.
//!
//! The tables (`migrations/`, applied on open) hold the same versioned protobuf records as
//! the sled store, with the columns the queries need beside them: a study's `revision` for
//! the compare-and-set, a trial's `pending` flag (a partial index), a snapshot's data
//! version. Every write is one transaction, committed before the call returns, so
//! [`PgStore::flush`] has nothing to wait for: PostgreSQL's own commit is the durability
//! point (with `synchronous_commit` on, its default; the server warns on open when it is
//! off).
//!
//! Why replicas cannot hand out a trial id twice or lose a report: a commit is
//! `UPDATE studies … WHERE id = $id AND revision = $read` and the trial rows, in one
//! statement (one transaction, one round trip). Under READ COMMITTED the update waits for a concurrent commit of the same
//! study and then re-checks the revision, so of two writers that read the same revision,
//! exactly one commits; the other gets [`StoreError::Conflict`], writes nothing, and the
//! service runs the call again on the new state.
//!
//! Why one replica cannot starve another: the compare-and-set alone is safe but not fair. A
//! replica with calls queued commits them back to back, each reading the revision its last
//! commit wrote, and a call from another replica that reads in between loses every race
//! (measured, two replicas with eight workers each and instant evaluations: one got fewer
//! than 100 of 400 trials on CI, its calls ABORTED after twelve conflicts; 145–262 of 408
//! here, against 202–206 with the lock). So a mutation first takes [`PgStore::lock_study`], a session advisory
//! lock per study that PostgreSQL grants in arrival order: replicas take turns, and the
//! compare-and-set is left to catch only what the lock cannot (a lock lost with its
//! connection, or passed over after [`STUDY_LOCK_WAIT`] because its holder hangs).

use super::pg_tls::DatabaseTls;
use super::{StoreError, StoredWarmStart, StudyRecord, TrialRecord};
use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod, Runtime};
use robopt_proto::v1 as pb;
use std::sync::Arc;
use std::time::Duration;
use tokio_postgres::error::SqlState;
use tokio_postgres::NoTls;

/// The migrations, in order: migration `i` takes the schema from version `i` to `i + 1`.
const MIGRATIONS: &[&str] = &[
    include_str!("../../migrations/0001_studies_trials.sql"),
    include_str!("../../migrations/0002_warm_starts.sql"),
];

/// The schema version this build writes: one per migration.
pub const PG_SCHEMA_VERSION: u32 = MIGRATIONS.len() as u32;

/// Key of the advisory lock that serializes migrations of replicas starting together.
const MIGRATION_LOCK: i64 = 0x726f_626f_7074; // "robopt"

/// Class (first key) of the per-study write locks, in the two-integer advisory key space,
/// which is apart from [`MIGRATION_LOCK`]'s single-key one.
const STUDY_LOCK_CLASS: i32 = 0x726f_626f; // "robo"

/// Class of the per-study fit claims ([`PgStore::claim_fit`]), beside the write locks'.
const FIT_CLAIM_CLASS: i32 = 0x6669_7473; // "fits"

/// How long a mutation waits for its study's lock before it goes on without it, guarded by
/// the compare-and-set alone: the lock is for fairness, not correctness, so a holder that
/// hangs (a frozen replica whose connection stays open) slows the others' writes to the
/// study, never stops them. Holders normally keep it for milliseconds; a proposal made
/// under the lock (a SYNCHRONOUS study's) for up to seconds at high d.
const STUDY_LOCK_WAIT: Duration = Duration::from_secs(5);

/// How long a call waits for a pooled connection, or for a new one, before it fails.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// A pool of connections to one PostgreSQL database.
#[derive(Clone)]
pub struct PgStore {
    pool: Pool,
    /// Connections that hold study write locks, apart from `pool`: a mutation holds one for
    /// its whole length and queries through `pool` meanwhile, so locks can never take every
    /// connection the queries need (a deadlock), only make the next locker wait.
    lock_pool: Pool,
    failing: Arc<tokio::sync::watch::Sender<Option<String>>>,
}

impl From<tokio_postgres::Error> for StoreError {
    fn from(err: tokio_postgres::Error) -> Self {
        // The server's message, with its SQLSTATE, says more than the client's summary.
        let detail = match err.as_db_error() {
            Some(db) => format!("{} ({})", db.message(), db.code().code()),
            // The cause too: "error performing TLS handshake" alone does not say what to fix.
            None => {
                let mut detail = err.to_string();
                let mut source = std::error::Error::source(&err);
                while let Some(cause) = source {
                    detail = format!("{detail}: {cause}");
                    source = cause.source();
                }
                detail
            }
        };
        StoreError::Database(detail)
    }
}

impl From<deadpool_postgres::PoolError> for StoreError {
    fn from(err: deadpool_postgres::PoolError) -> Self {
        match err {
            deadpool_postgres::PoolError::Backend(err) => err.into(),
            other => StoreError::Database(format!("no database connection: {other}")),
        }
    }
}

/// An id or counter as PostgreSQL's BIGINT. Ids are dense from 1 and never near 2⁶³.
fn bigint(n: u64) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}

fn unsigned(n: i64) -> u64 {
    u64::try_from(n).unwrap_or(0)
}

fn decode<M: prost::Message + Default>(what: &str, bytes: &[u8]) -> Result<M, StoreError> {
    M::decode(bytes).map_err(|source| StoreError::Corrupt { key: what.to_string(), source })
}

fn decode_trial(study_id: i64, trial_id: i64, bytes: &[u8]) -> Result<pb::Trial, StoreError> {
    let record: TrialRecord = decode(&format!("trial {study_id}/{trial_id}"), bytes)?;
    Ok(record.trial.unwrap_or_default())
}

fn trial_rows(rows: &[tokio_postgres::Row]) -> Result<Vec<pb::Trial>, StoreError> {
    rows.iter().map(|row| decode_trial(row.get(0), row.get(1), row.get(2))).collect()
}

impl PgStore {
    /// Connects to the database at `url` (`postgres://user:password@host:port/db`, or
    /// libpq's `key=value` form), with at most `connections` open at once (two at least),
    /// and brings its schema up to date; a schema newer than this build's is refused.
    pub async fn open(url: &str, connections: usize) -> Result<Self, StoreError> {
        let (config, tls) = super::pg_tls::database_config(url)?;
        let pool = |size: usize, config: tokio_postgres::Config| {
            let settings = ManagerConfig { recycling_method: RecyclingMethod::Fast };
            let manager = match &tls {
                DatabaseTls::Off => Manager::from_config(config, NoTls, settings),
                DatabaseTls::On(connector) => Manager::from_config(config, connector.clone(), settings),
            };
            Pool::builder(manager)
                .max_size(size.max(1))
                .runtime(Runtime::Tokio1)
                .wait_timeout(Some(CONNECT_TIMEOUT))
                .create_timeout(Some(CONNECT_TIMEOUT))
                .build()
                .map_err(|err| StoreError::Database(format!("database pool: {err}")))
        };
        // A third of the connections hold locks (one per study being written at once), the
        // rest query; at least one each.
        let locks = (connections / 3).max(1);
        let mut lock_config = config.clone();
        let options = format!(
            "{} -c lock_timeout={}",
            config.get_options().unwrap_or_default(),
            STUDY_LOCK_WAIT.as_millis()
        );
        lock_config.options(options.trim_start());
        let store = Self {
            pool: pool(connections.saturating_sub(locks).max(1), config)?,
            lock_pool: pool(locks, lock_config)?,
            failing: Arc::new(tokio::sync::watch::channel(None).0),
        };
        store.migrate().await.map_err(|err| match err {
            StoreError::Database(message) if message.contains("invalid peer certificate") => {
                StoreError::Database(format!(
                    "{message} (sslrootcert must hold the CA that signed the database's certificate; \
                     under verify-full the URL's host must be a name the certificate holds)"
                ))
            }
            other => other,
        })?;
        Ok(store)
    }

    /// Applies the migrations this database lacks, one transaction, under an advisory lock so
    /// that replicas starting together migrate once.
    async fn migrate(&self) -> Result<(), StoreError> {
        let mut client = self.pool.get().await?;
        let tx = client.transaction().await?;
        tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK]).await?;
        tx.batch_execute("CREATE TABLE IF NOT EXISTS robopt_schema (version INTEGER NOT NULL)").await?;
        let found: Option<i32> =
            tx.query_opt("SELECT version FROM robopt_schema", &[]).await?.map(|r| r.get(0));
        let found = found.map_or(0, |v| u32::try_from(v).unwrap_or(0));
        if found > PG_SCHEMA_VERSION {
            return Err(StoreError::NewerSchema { found });
        }
        for (version, sql) in MIGRATIONS.iter().enumerate().skip(found as usize) {
            tx.batch_execute(sql).await?;
            tracing::info!(version = version + 1, "database schema migrated");
        }
        let version = PG_SCHEMA_VERSION as i32;
        if found == 0 {
            tx.execute("INSERT INTO robopt_schema (version) VALUES ($1)", &[&version]).await?;
        } else if found < PG_SCHEMA_VERSION {
            tx.execute("UPDATE robopt_schema SET version = $1", &[&version]).await?;
        }
        tx.commit().await?;
        let synchronous: String = client.query_one("SHOW synchronous_commit", &[]).await?.get(0);
        if synchronous == "off" {
            tracing::warn!(
                "the database has synchronous_commit = off: an acknowledged write can be lost in a \
                 database crash; set it to on (its default) for the durability robopt promises"
            );
        }
        Ok(())
    }

    /// Records a write's outcome for [`Self::flush_failures`]: the first failure turns
    /// health NOT_SERVING, the next success turns it back.
    fn track<T>(&self, result: Result<T, StoreError>) -> Result<T, StoreError> {
        match &result {
            Err(StoreError::Database(detail)) => {
                let detail = detail.clone();
                self.failing.send_if_modified(|state| {
                    let first = state.is_none();
                    if first {
                        *state = Some(detail);
                    }
                    first
                });
            }
            Ok(_) => {
                self.failing.send_if_modified(|state| state.take().is_some());
            }
            Err(_) => {}
        }
        result
    }

    /// Nothing to wait for: every write was committed, durably, before it returned.
    pub async fn flush(&self) -> Result<(), StoreError> {
        Ok(())
    }

    /// A write to the database: whether it accepts writes right now.
    pub async fn probe(&self) -> Result<(), StoreError> {
        let result = async {
            let client = self.pool.get().await?;
            client
                .execute(
                    "INSERT INTO health_probe (id, at) VALUES (1, now()) \
                     ON CONFLICT (id) DO UPDATE SET at = EXCLUDED.at",
                    &[],
                )
                .await?;
            Ok(())
        }
        .await;
        self.track(result)
    }

    /// Follows whether writes fail (the first failure's error, `None` once one succeeds).
    pub fn flush_failures(&self) -> tokio::sync::watch::Receiver<Option<String>> {
        self.failing.subscribe()
    }

    /// The study named `name`, if any.
    pub async fn study(&self, name: &str) -> Result<Option<StudyRecord>, StoreError> {
        let client = self.pool.get().await?;
        let stmt = client.prepare_cached("SELECT record FROM studies WHERE name = $1").await?;
        let row = client.query_opt(&stmt, &[&name]).await?;
        row.map(|row| decode(&format!("study {name:?}"), row.get(0))).transpose()
    }

    async fn count(&self, sql: &str) -> Result<usize, StoreError> {
        let client = self.pool.get().await?;
        let stmt = client.prepare_cached(sql).await?;
        let n: i64 = client.query_one(&stmt, &[]).await?.get(0);
        Ok(usize::try_from(n).unwrap_or(0))
    }

    /// Number of studies.
    pub async fn study_count(&self) -> Result<usize, StoreError> {
        self.count("SELECT count(*) FROM studies").await
    }

    /// Number of PENDING trials across all studies (the partial index's size).
    pub async fn pending_count(&self) -> Result<usize, StoreError> {
        self.count("SELECT count(*) FROM trials WHERE pending").await
    }

    /// Bytes the database takes, for monitoring.
    pub async fn size_on_disk(&self) -> Result<u64, StoreError> {
        let client = self.pool.get().await?;
        let bytes: i64 = client.query_one("SELECT pg_database_size(current_database())", &[]).await?.get(0);
        Ok(unsigned(bytes))
    }

    /// Up to `limit` studies with names after `after`, in bytewise name order.
    pub async fn studies_after(
        &self,
        after: Option<&str>,
        limit: usize,
    ) -> Result<Vec<StudyRecord>, StoreError> {
        let client = self.pool.get().await?;
        let limit = bigint(limit as u64);
        let rows = match after {
            Some(after) => {
                let stmt = client
                    .prepare_cached("SELECT name, record FROM studies WHERE name > $1 ORDER BY name LIMIT $2")
                    .await?;
                client.query(&stmt, &[&after, &limit]).await?
            }
            None => {
                let stmt =
                    client.prepare_cached("SELECT name, record FROM studies ORDER BY name LIMIT $1").await?;
                client.query(&stmt, &[&limit]).await?
            }
        };
        rows.iter().map(|row| decode(&format!("study {:?}", row.get::<_, &str>(0)), row.get(1))).collect()
    }

    /// Stores a new study under a fresh id from the `study_ids` sequence (never reused). A
    /// name taken meanwhile, by another replica, is a [`StoreError::Conflict`]: the service
    /// runs CreateStudy again and finds it.
    pub async fn insert_study(&self, mut record: StudyRecord) -> Result<StudyRecord, StoreError> {
        let result = async {
            let client = self.pool.get().await?;
            let id: i64 = client.query_one("SELECT nextval('study_ids')", &[]).await?.get(0);
            record.id = unsigned(id);
            let bytes = prost::Message::encode_to_vec(&record);
            let stmt = client
                .prepare_cached(
                    "INSERT INTO studies (name, id, revision, record) VALUES ($1, $2, $3, $4) \
                     ON CONFLICT (name) DO NOTHING",
                )
                .await?;
            let inserted =
                client.execute(&stmt, &[&record.name, &id, &bigint(record.revision), &bytes]).await?;
            if inserted == 0 {
                return Err(StoreError::Conflict { study: record.name.clone() });
            }
            Ok(record)
        }
        .await;
        self.track(result)
    }

    /// Claims the right to sample study `study_id`'s model among the replicas on this
    /// database, without waiting: `None` while another replica holds the claim (it is
    /// fitting the study; its fit will be in `warm_starts` when it lets go), else the claim,
    /// held until released or dropped. The claim is an optimization, never a condition: when
    /// no lock connection is free beyond one left for write locks (each claim holds one for
    /// a whole fit), or the database fails, the answer is a claim that holds nothing, and
    /// the caller fits anyway.
    pub async fn claim_fit(&self, study_id: u64) -> Option<AdvisoryLock> {
        let key = study_id as i32;
        let nothing = AdvisoryLock { client: None, class: FIT_CLAIM_CLASS, key };
        let status = self.lock_pool.status();
        if status.max_size.saturating_sub(status.size) + status.available < 2 {
            return Some(nothing);
        }
        let Ok(Ok(client)) = tokio::time::timeout(Duration::from_millis(100), self.lock_pool.get()).await
        else {
            return Some(nothing);
        };
        let mut lock = AdvisoryLock { client: Some(client), class: FIT_CLAIM_CLASS, key };
        let granted = async {
            let client = lock.client.as_ref()?;
            let stmt = client.prepare_cached("SELECT pg_try_advisory_lock($1, $2)").await.ok()?;
            client.query_one(&stmt, &[&FIT_CLAIM_CLASS, &key]).await.ok().map(|row| row.get::<_, bool>(0))
        }
        .await;
        match granted {
            Some(true) => Some(lock),
            // Not taken: the connection goes back as it came.
            Some(false) => {
                lock.client = None;
                None
            }
            None => {
                tracing::debug!(study_id, "the fit claim could not be asked for; fitting without it");
                // The statement's fate is unknown: close the connection rather than pool it.
                lock.client.take().map(deadpool_postgres::Object::take);
                Some(nothing)
            }
        }
    }

    /// Waits for the write lock of study `study_id` across every replica on this database,
    /// and holds it until the returned lock is released or dropped. Waiters are served in
    /// arrival order; a replica that dies frees its locks with its connections. After
    /// [`STUDY_LOCK_WAIT`] the answer is a lock that holds nothing (a warning is logged),
    /// whether the wait was for another holder or for one of this replica's lock connections
    /// (all busy holding other studies' locks).
    pub async fn lock_study(&self, study_id: u64) -> Result<AdvisoryLock, StoreError> {
        // Ids beyond 32 bits wrap: two studies sharing a key only take turns needlessly.
        let key = study_id as i32;
        let Ok(client) = tokio::time::timeout(STUDY_LOCK_WAIT, self.lock_pool.get()).await else {
            tracing::warn!(
                study_id,
                wait_s = STUDY_LOCK_WAIT.as_secs_f64(),
                "every lock connection of this replica is holding another study's write lock; \
                 writing without it (the compare-and-set still guards the write; more \
                 --database-connections give more studies a lock at once)"
            );
            return Ok(AdvisoryLock { client: None, class: STUDY_LOCK_CLASS, key });
        };
        // The guard owns the connection before the request goes out: a call cancelled while
        // it waits here drops the guard, whose unlock queues behind the lock request, so the
        // connection never goes back to the pool holding the lock.
        let mut lock = AdvisoryLock { client: Some(client?), class: STUDY_LOCK_CLASS, key };
        let granted = match &lock.client {
            Some(client) => advisory(client, "SELECT pg_advisory_lock($1, $2)", STUDY_LOCK_CLASS, key).await,
            None => Ok(()),
        };
        match granted {
            Ok(_) => Ok(lock),
            Err(err) if err.code() == Some(&SqlState::LOCK_NOT_AVAILABLE) => {
                tracing::warn!(
                    study_id,
                    wait_s = STUDY_LOCK_WAIT.as_secs_f64(),
                    "another replica has held this study's write lock too long; writing without \
                     it (the compare-and-set still guards the write)"
                );
                // The wait was cancelled and nothing is held: the connection goes back as is.
                lock.client = None;
                Ok(lock)
            }
            Err(err) => Err(err.into()),
        }
    }

    /// Writes a study record (as read, changed) and some of its trials in one transaction, if
    /// the stored study still has the id and revision it was read with; otherwise nothing
    /// is written and the answer is [`StoreError::Conflict`].
    pub async fn commit(&self, study: &StudyRecord, trials: &[pb::Trial]) -> Result<(), StoreError> {
        let next = StudyRecord { revision: study.revision + 1, ..study.clone() };
        let study_bytes = prost::Message::encode_to_vec(&next);
        let trial_ids: Vec<i64> = trials.iter().map(|t| bigint(t.id)).collect();
        let pending: Vec<bool> = trials.iter().map(|t| t.state == pb::TrialState::Pending as i32).collect();
        let records: Vec<Vec<u8>> = trials
            .iter()
            .map(|t| prost::Message::encode_to_vec(&TrialRecord { version: 1, trial: Some(t.clone()) }))
            .collect();
        // One statement, so one round trip and its own transaction: the update is the
        // compare-and-set, and the trials are written only through the row it returns.
        let result = async {
            let client = self.pool.get().await?;
            let stmt = client
                .prepare_cached(
                    "WITH updated AS ( \
                         UPDATE studies SET revision = $1, record = $2 \
                         WHERE name = $3 AND id = $4 AND revision = $5 RETURNING id), \
                     written AS ( \
                         INSERT INTO trials (study_id, trial_id, pending, record) \
                         SELECT updated.id, t.trial_id, t.pending, t.record FROM updated, \
                             unnest($6::bigint[], $7::boolean[], $8::bytea[]) AS t(trial_id, pending, record) \
                         ON CONFLICT (study_id, trial_id) \
                         DO UPDATE SET pending = EXCLUDED.pending, record = EXCLUDED.record) \
                     SELECT count(*) FROM updated",
                )
                .await?;
            let params: [&(dyn tokio_postgres::types::ToSql + Sync); 8] = [
                &bigint(next.revision),
                &study_bytes,
                &study.name,
                &bigint(study.id),
                &bigint(study.revision),
                &trial_ids,
                &pending,
                &records,
            ];
            let updated: i64 = client.query_one(&stmt, &params).await?.get(0);
            if updated == 0 {
                return Err(StoreError::Conflict { study: study.name.clone() });
            }
            Ok(())
        }
        .await;
        self.track(result)
    }

    async fn query_trials(
        &self,
        sql: &str,
        params: &[&(dyn tokio_postgres::types::ToSql + Sync)],
    ) -> Result<Vec<pb::Trial>, StoreError> {
        let client = self.pool.get().await?;
        let stmt = client.prepare_cached(sql).await?;
        trial_rows(&client.query(&stmt, params).await?)
    }

    /// The trials of a study stored as PENDING (some may have expired since), in id order:
    /// a read of the partial index and of those trials only.
    pub async fn pending_trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        self.query_trials(
            "SELECT study_id, trial_id, record FROM trials WHERE study_id = $1 AND pending ORDER BY trial_id",
            &[&bigint(study_id)],
        )
        .await
    }

    /// Every trial of a study, in id order.
    pub async fn trials(&self, study_id: u64) -> Result<Vec<pb::Trial>, StoreError> {
        self.query_trials(
            "SELECT study_id, trial_id, record FROM trials WHERE study_id = $1 ORDER BY trial_id",
            &[&bigint(study_id)],
        )
        .await
    }

    /// Up to `limit` trials of a study with ids ≥ `from_id`, in id order.
    pub async fn trials_from(
        &self,
        study_id: u64,
        from_id: u64,
        limit: usize,
    ) -> Result<Vec<pb::Trial>, StoreError> {
        self.query_trials(
            "SELECT study_id, trial_id, record FROM trials WHERE study_id = $1 AND trial_id >= $2 \
             ORDER BY trial_id LIMIT $3",
            &[&bigint(study_id), &bigint(from_id), &bigint(limit as u64)],
        )
        .await
    }

    /// One trial.
    pub async fn trial(&self, study_id: u64, trial_id: u64) -> Result<Option<pb::Trial>, StoreError> {
        let trials = self
            .query_trials(
                "SELECT study_id, trial_id, record FROM trials WHERE study_id = $1 AND trial_id = $2",
                &[&bigint(study_id), &bigint(trial_id)],
            )
            .await?;
        Ok(trials.into_iter().next())
    }

    /// Deletes a study; its trials and recommendation history go with it (ON DELETE
    /// CASCADE), in one transaction. Returns the trial count.
    pub async fn delete_study(&self, study: &StudyRecord) -> Result<u64, StoreError> {
        let result = async {
            let mut client = self.pool.get().await?;
            let tx = client.transaction().await?;
            let id = bigint(study.id);
            // Lock the study first, so no commit adds a trial between the count and the delete.
            let locked = tx.query_opt("SELECT 1 FROM studies WHERE id = $1 FOR UPDATE", &[&id]).await?;
            let count: i64 =
                tx.query_one("SELECT count(*) FROM trials WHERE study_id = $1", &[&id]).await?.get(0);
            if locked.is_some() {
                tx.execute("DELETE FROM studies WHERE id = $1", &[&id]).await?;
            }
            tx.commit().await?;
            Ok(unsigned(count))
        }
        .await;
        self.track(result)
    }

    /// Records the recommendation a fit on `data_version` of a study gave. A study deleted
    /// meanwhile gets nothing (the insert finds no study row), so no orphan outlives it.
    pub async fn record_recommendation(
        &self,
        study: &StudyRecord,
        data_version: u64,
        snapshot: &pb::RecommendationSnapshot,
    ) -> Result<(), StoreError> {
        let sql = "INSERT INTO recommendations (study_id, data_version, snapshot) \
                   SELECT id, $2::bigint, $3::bytea FROM studies WHERE id = $1 \
                   ON CONFLICT (study_id, data_version) DO UPDATE SET snapshot = EXCLUDED.snapshot";
        self.record_derived(sql, study, data_version, &prost::Message::encode_to_vec(snapshot)).await
    }

    /// Keeps a fit's warm start unless one of a newer data version is kept (replicas' fits
    /// land in any order). A study deleted meanwhile gets nothing, as with the history.
    pub async fn record_warm_start(
        &self,
        study: &StudyRecord,
        warm: &StoredWarmStart,
    ) -> Result<(), StoreError> {
        let sql = "INSERT INTO warm_starts (study_id, data_version, state) \
                   SELECT id, $2::bigint, $3::bytea FROM studies WHERE id = $1 \
                   ON CONFLICT (study_id) DO UPDATE SET data_version = EXCLUDED.data_version, \
                   state = EXCLUDED.state WHERE warm_starts.data_version <= EXCLUDED.data_version";
        self.record_derived(sql, study, warm.data_version, &prost::Message::encode_to_vec(warm)).await
    }

    /// Runs `sql`, an insert of a fit's derived data taking the study id, the data version
    /// and the encoded record as `$1`–`$3` that selects the study's row, so a study deleted
    /// before it gets nothing and one deleted during it trips the foreign key: either way
    /// no orphan outlives the study.
    async fn record_derived(
        &self,
        sql: &str,
        study: &StudyRecord,
        data_version: u64,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        let result = async {
            let client = self.pool.get().await?;
            let stmt = client.prepare_cached(sql).await?;
            match client.execute(&stmt, &[&bigint(study.id), &bigint(data_version), &bytes]).await {
                // The study was deleted between the select and the insert: nothing to keep.
                Err(err) if err.code() == Some(&SqlState::FOREIGN_KEY_VIOLATION) => Ok(()),
                other => other.map(drop).map_err(StoreError::from),
            }
        }
        .await;
        self.track(result)
    }

    /// The study's kept warm start, if any.
    pub async fn warm_start(&self, study_id: u64) -> Result<Option<StoredWarmStart>, StoreError> {
        let client = self.pool.get().await?;
        let stmt = client.prepare_cached("SELECT state FROM warm_starts WHERE study_id = $1").await?;
        let row = client.query_opt(&stmt, &[&bigint(study_id)]).await?;
        row.map(|row| decode(&format!("warm start {study_id}"), row.get(0))).transpose()
    }

    /// Up to `limit` of a study's recommendation snapshots from data version `from_version`
    /// on, oldest first, each with its data version.
    pub async fn recommendations_from(
        &self,
        study_id: u64,
        from_version: u64,
        limit: usize,
    ) -> Result<Vec<(u64, pb::RecommendationSnapshot)>, StoreError> {
        let client = self.pool.get().await?;
        let stmt = client
            .prepare_cached(
                "SELECT data_version, snapshot FROM recommendations \
                 WHERE study_id = $1 AND data_version >= $2 ORDER BY data_version LIMIT $3",
            )
            .await?;
        let rows =
            client.query(&stmt, &[&bigint(study_id), &bigint(from_version), &bigint(limit as u64)]).await?;
        rows.iter()
            .map(|row| {
                let version: i64 = row.get(0);
                let snapshot = decode(&format!("recommendation {study_id}/{version}"), row.get(1))?;
                Ok((unsigned(version), snapshot))
            })
            .collect()
    }
}

/// A session advisory lock held on a connection of its own: a study's write lock
/// ([`PgStore::lock_study`]) or its fit claim ([`PgStore::claim_fit`]). A replica that dies
/// frees its locks with its connections.
pub struct AdvisoryLock {
    client: Option<deadpool_postgres::Object>,
    class: i32,
    key: i32,
}

impl AdvisoryLock {
    /// Whether the lock is held (false after a wait past [`STUDY_LOCK_WAIT`], or when no
    /// lock connection was free for a fit claim).
    pub fn is_held(&self) -> bool {
        self.client.is_some()
    }

    /// Frees the lock now, so the next holder (on any replica) goes on at once.
    pub async fn release(mut self) {
        if let Some(client) = self.client.take() {
            unlock(client, self.class, self.key).await;
        }
    }
}

impl Drop for AdvisoryLock {
    /// A lock not released (an error or a cancelled call left early) is freed by a task of
    /// its own; without a runtime, closing the connection frees it.
    fn drop(&mut self) {
        let Some(client) = self.client.take() else { return };
        match tokio::runtime::Handle::try_current() {
            Ok(runtime) => {
                runtime.spawn(unlock(client, self.class, self.key));
            }
            Err(_) => drop(deadpool_postgres::Object::take(client)),
        }
    }
}

/// Runs an advisory-lock statement (`sql` takes the class and the key) on `client`.
async fn advisory(
    client: &deadpool_postgres::Object,
    sql: &str,
    class: i32,
    key: i32,
) -> Result<(), tokio_postgres::Error> {
    let stmt = client.prepare_cached(sql).await?;
    client.execute(&stmt, &[&class, &key]).await.map(drop)
}

/// Frees an advisory lock; if that fails, closes the connection (which frees it too) rather
/// than pool a connection that may still hold it.
async fn unlock(client: deadpool_postgres::Object, class: i32, key: i32) {
    if let Err(err) = advisory(&client, "SELECT pg_advisory_unlock($1, $2)", class, key).await {
        tracing::warn!(%err, "could not free an advisory lock; closing its connection instead");
        drop(deadpool_postgres::Object::take(client));
    }
}

#[cfg(test)]
mod tests {
    use super::PgStore;
    use std::time::Duration;

    /// Two stores on one fresh database, as two replicas would have; `None` without a server.
    async fn two_replicas(test: &str) -> Option<(PgStore, PgStore)> {
        let admin = crate::testing::test_postgres(test)?;
        let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
        // One lock connection each, so a lock left behind on a pooled connection would be
        // met again by the next locker of the same store.
        Some((PgStore::open(&url, 2).await.expect("open"), PgStore::open(&url, 2).await.expect("open")))
    }

    /// Every sslmode against the test cluster, whose certificate names `localhost` only: the
    /// chain is always checked, the name only under verify-full, and a connection that
    /// opens is encrypted.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn tls_connections_check_the_chain_always_and_the_name_under_verify_full() {
        let test = "tls_connections_check_the_chain_always_and_the_name_under_verify_full";
        let (Some(admin), Some(tls)) =
            (crate::testing::test_postgres(test), crate::testing::test_postgres_tls(test))
        else {
            return;
        };
        let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
        let (ca, other_ca) = (tls.join("ca.pem"), tls.join("other-ca.pem"));
        assert!(url.contains("@127.0.0.1:"), "the test cluster listens on 127.0.0.1: {url}");
        let by_name = url.replace("@127.0.0.1:", "@localhost:");
        let open = |url: String| async move { PgStore::open(&url, 2).await };
        let encrypted = |store: PgStore| async move {
            let client = store.pool.get().await.expect("connection");
            let row = client
                .query_one("SELECT ssl FROM pg_stat_ssl WHERE pid = pg_backend_pid()", &[])
                .await
                .expect("pg_stat_ssl");
            row.get::<_, bool>(0)
        };
        let full = format!("{by_name}?hostaddr=127.0.0.1&sslmode=verify-full&sslrootcert={}", ca.display());
        assert!(encrypted(open(full).await.expect("verify-full by name")).await, "verify-full is TLS");
        let chain_only = format!("{url}?sslmode=verify-ca&sslrootcert={}", ca.display());
        assert!(encrypted(open(chain_only).await.expect("verify-ca by address")).await, "verify-ca is TLS");
        let require = format!("{url}?sslmode=require&sslrootcert={}", ca.display());
        assert!(encrypted(open(require).await.expect("require by address")).await, "require is TLS");
        assert!(!encrypted(open(url.clone()).await.expect("no sslmode")).await, "the default is plain");
        let refused = |url: String, why: &'static str| async move {
            match open(url).await {
                Ok(_) => panic!("{why}: connected"),
                Err(err) => err.to_string(),
            }
        };
        let wrong_name = refused(
            format!("{url}?sslmode=verify-full&sslrootcert={}", ca.display()),
            "verify-full to an address the certificate does not name",
        )
        .await;
        assert!(wrong_name.to_lowercase().contains("certificate"), "{wrong_name}");
        let wrong_ca = refused(
            format!("{by_name}?hostaddr=127.0.0.1&sslmode=verify-full&sslrootcert={}", other_ca.display()),
            "a certificate another CA signed",
        )
        .await;
        assert!(wrong_ca.to_lowercase().contains("certificate"), "{wrong_ca}");
    }

    /// Whether `lock` is still waiting after a while (it cannot finish while another holds
    /// the lock; a pass here proves the wait, never a speed).
    async fn still_waiting<T>(lock: &tokio::task::JoinHandle<T>) -> bool {
        tokio::time::sleep(Duration::from_millis(200)).await;
        !lock.is_finished()
    }

    /// Fails instead of hanging when a lock that should be free is not.
    async fn promptly<T>(what: &str, future: impl std::future::Future<Output = T>) -> T {
        tokio::time::timeout(Duration::from_secs(20), future)
            .await
            .unwrap_or_else(|_| panic!("{what}: still waiting"))
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_study_lock_makes_the_other_replica_wait_for_that_study_only() {
        let Some((a, b)) = two_replicas("study lock: waits").await else { return };
        let held = a.lock_study(7).await.expect("lock");
        promptly("another study's lock", async { b.lock_study(8).await.expect("lock").release().await })
            .await;
        let waiter = tokio::spawn({
            let b = b.clone();
            async move { b.lock_study(7).await.expect("lock").release().await }
        });
        assert!(still_waiting(&waiter).await, "replica b took study 7's lock while a held it");
        held.release().await;
        promptly("the lock after its release", waiter).await.expect("join");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_lock_held_too_long_is_passed_over_and_stays_with_its_holder() {
        let Some((a, b)) = two_replicas("study lock: held too long").await else { return };
        let held = a.lock_study(3).await.expect("lock");
        let passed_over = promptly("the wait's end", b.lock_study(3)).await.expect("not an error");
        assert!(!passed_over.is_held(), "b went on without the lock a holds");
        assert!(held.is_held());
        passed_over.release().await;
        held.release().await;
        let next = promptly("the lock once freed", b.lock_study(3)).await.expect("lock");
        assert!(next.is_held(), "a lock free again is taken, not passed over");
        next.release().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_replica_with_every_lock_connection_busy_writes_without_the_lock_instead_of_failing() {
        let Some((a, _b)) = two_replicas("study lock: lock pool busy").await else { return };
        // a has one lock connection; study 1's lock holds it.
        let held = a.lock_study(1).await.expect("lock");
        let other = promptly("the wait's end", a.lock_study(2)).await.expect("not an error");
        assert!(!other.is_held(), "no connection was free to hold study 2's lock");
        assert!(held.is_held());
        other.release().await;
        held.release().await;
        let next = promptly("a lock connection free again", a.lock_study(2)).await.expect("lock");
        assert!(next.is_held(), "with a connection free the lock is taken");
        next.release().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_lock_dropped_or_abandoned_while_waiting_is_freed() {
        let Some((a, b)) = two_replicas("study lock: dropped").await else { return };
        // Dropped without a release, as an error leaving a mutation early does.
        drop(a.lock_study(1).await.expect("lock"));
        promptly("a dropped lock", async { b.lock_study(1).await.expect("lock").release().await }).await;
        // A call cancelled while it waits for the lock: its request was sent, and is granted
        // once the holder lets go; the lock must not stay with the connection it used.
        let held = a.lock_study(1).await.expect("lock");
        let cancelled = tokio::time::timeout(Duration::from_millis(200), b.lock_study(1)).await;
        assert!(cancelled.is_err(), "b got the lock a holds");
        held.release().await;
        promptly("b's next lock", async { b.lock_study(1).await.expect("lock").release().await }).await;
        // a, on other connections, would wait forever for a lock b's connection kept.
        promptly("a's lock after b's cancelled wait", async {
            a.lock_study(1).await.expect("lock").release().await
        })
        .await;
    }

    /// A replica's claim, however it lets go, as seen by the other: granted once free.
    async fn claimed_after(what: &str, store: &PgStore, study: u64) {
        promptly(what, async {
            loop {
                if let Some(claim) = store.claim_fit(study).await {
                    assert!(claim.is_held(), "{what}");
                    claim.release().await;
                    return;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        })
        .await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_fit_claim_is_one_replicas_at_a_time_and_goes_with_its_holder() {
        let Some(admin) = crate::testing::test_postgres("fit claims") else { return };
        let url = crate::testing::fresh_database(&admin).await.expect("create a test database");
        // Six connections: two hold locks, so a claim may take one.
        let a = PgStore::open(&url, 6).await.expect("open");
        let b = PgStore::open(&url, 6).await.expect("open");
        let held = a.claim_fit(1).await.expect("granted");
        assert!(held.is_held());
        assert!(b.claim_fit(1).await.is_none(), "a holds it");
        let other = b.claim_fit(2).await.expect("another study's is free");
        assert!(other.is_held());
        other.release().await;
        held.release().await;
        claimed_after("a released claim", &b, 1).await;
        // Dropped without a release (a fit that failed), and a holder that dies: its
        // connection closes.
        drop(a.claim_fit(1).await.expect("granted"));
        claimed_after("a dropped claim", &b, 1).await;
        let mut dead = a.claim_fit(1).await.expect("granted");
        drop(dead.client.take().map(deadpool_postgres::Object::take));
        claimed_after("a dead holder's claim", &b, 1).await;
        // With one lock connection a claim never takes it from the write locks: it is
        // granted holding nothing, and the caller fits without it.
        let lean = PgStore::open(&url, 2).await.expect("open");
        assert!(!lean.claim_fit(3).await.expect("granted").is_held());
    }
}
