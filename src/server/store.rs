//! The job store: one SQLite table of jobs, reached through sqlx.
//!
//! The database is the source of truth for every job's state. Everything the
//! service says about a job that is not running (and, after a crash, about one
//! that was) comes from here, so a restart loses nothing.
//!
//! Three SQLite settings matter and none of them is the default:
//!
//! * **WAL journal** (`journal_mode = WAL`): readers do not block the writer
//!   and commits are one append, not a rewrite of a rollback journal.
//! * **A busy timeout**: a connection that finds the database locked waits for
//!   the lock instead of failing at once with `SQLITE_BUSY`.
//! * **`create_if_missing`**: a fresh data directory gets a fresh database.
//!
//! Every state change is **one statement** (`UPDATE … WHERE state = … RETURNING *`),
//! so two workers can never claim the same job and a cancel can never race a
//! claim: whichever statement runs first wins, the other matches no row. A
//! deferred transaction that first reads and then writes would instead fail
//! with `SQLITE_BUSY` under contention without waiting for the busy timeout.
//!
//! Queries are the runtime-checked `sqlx::query*` functions (no
//! `DATABASE_URL` or offline query data at build time); the tests below run
//! every statement against a real database.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database could not be opened, read or written.
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// The schema migrations failed.
    #[error("database migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A row holds something this version does not understand.
    #[error("database row {id}: {what}")]
    Corrupt {
        /// Job id.
        id: i64,
        /// What is wrong.
        what: String,
    },
}

/// The state of a job, as stored (`TEXT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Waiting for a worker.
    Queued,
    /// A worker runs it.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Cancelled by a client.
    Cancelled,
}

impl State {
    /// The stored spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            State::Queued => "QUEUED",
            State::Running => "RUNNING",
            State::Succeeded => "SUCCEEDED",
            State::Failed => "FAILED",
            State::Cancelled => "CANCELLED",
        }
    }
    /// Whether the job can change no more.
    pub fn is_final(self) -> bool {
        matches!(self, State::Succeeded | State::Failed | State::Cancelled)
    }
}

impl FromStr for State {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "QUEUED" => State::Queued,
            "RUNNING" => State::Running,
            "SUCCEEDED" => State::Succeeded,
            "FAILED" => State::Failed,
            "CANCELLED" => State::Cancelled,
            other => return Err(format!("unknown state {other:?}")),
        })
    }
}

/// One row of `jobs`, as read.
#[derive(Debug, Clone, sqlx::FromRow)]
struct Row {
    id: i64,
    state: String,
    case_name: String,
    source: String,
    overrides: String,
    scene_toml: String,
    priority: i64,
    idempotency_key: Option<String>,
    attempts: i64,
    cancel_requested: i64,
    error: Option<String>,
    planned_steps: i64,
    planned_peak: i64,
    created_ms: i64,
    started_ms: Option<i64>,
    finished_ms: Option<i64>,
    result_path: Option<String>,
}

/// A job as the rest of the server sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    /// Row id, the job id.
    pub id: i64,
    /// Current state.
    pub state: State,
    /// Scene name.
    pub case_name: String,
    /// How the case was given.
    pub source: String,
    /// Overrides as submitted.
    pub overrides: Vec<String>,
    /// Resolved scene (TOML) the worker runs.
    pub scene_toml: String,
    /// Priority (higher first).
    pub priority: i32,
    /// Client idempotency key.
    pub idempotency_key: Option<String>,
    /// Times a worker started the job.
    pub attempts: u32,
    /// A client asked to cancel the running job.
    pub cancel_requested: bool,
    /// Failure or cancel reason.
    pub error: Option<String>,
    /// Planned steps.
    pub planned_steps: u64,
    /// Planned peak points.
    pub planned_peak: u64,
    /// Submission time (ms since the Unix epoch).
    pub created_ms: i64,
    /// Start of the last attempt (ms).
    pub started_ms: Option<i64>,
    /// Time of the final state (ms).
    pub finished_ms: Option<i64>,
    /// Run report file, relative to the data directory.
    pub result_path: Option<String>,
}

impl TryFrom<Row> for JobRecord {
    type Error = StoreError;
    fn try_from(r: Row) -> Result<Self, StoreError> {
        let corrupt = |what: String| StoreError::Corrupt { id: r.id, what };
        Ok(JobRecord {
            id: r.id,
            state: r.state.parse().map_err(corrupt)?,
            overrides: serde_json::from_str(&r.overrides).map_err(|e| corrupt(format!("overrides: {e}")))?,
            case_name: r.case_name,
            source: r.source,
            scene_toml: r.scene_toml,
            priority: r.priority as i32,
            idempotency_key: r.idempotency_key,
            attempts: r.attempts.max(0) as u32,
            cancel_requested: r.cancel_requested != 0,
            error: r.error,
            planned_steps: r.planned_steps.max(0) as u64,
            planned_peak: r.planned_peak.max(0) as u64,
            created_ms: r.created_ms,
            started_ms: r.started_ms,
            finished_ms: r.finished_ms,
            result_path: r.result_path,
        })
    }
}

/// What a submission stores.
#[derive(Debug, Clone)]
pub struct NewJob {
    /// Scene name.
    pub case_name: String,
    /// How the case was given.
    pub source: String,
    /// Overrides as submitted.
    pub overrides: Vec<String>,
    /// Resolved scene (TOML).
    pub scene_toml: String,
    /// Priority.
    pub priority: i32,
    /// Idempotency key, if any.
    pub idempotency_key: Option<String>,
    /// Planned steps.
    pub planned_steps: u64,
    /// Planned peak points.
    pub planned_peak: u64,
}

/// Outcome of [`Store::insert`].
#[derive(Debug)]
pub enum Inserted {
    /// A new job.
    Created(JobRecord),
    /// The job created earlier with the same idempotency key.
    Existing(JobRecord),
    /// The queue holds `limit` jobs already.
    QueueFull {
        /// The limit.
        limit: u64,
    },
}

/// What [`Store::recover`] did at start-up.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Recovered {
    /// Jobs put back in the queue.
    pub requeued: u64,
    /// Jobs failed because they had used all their attempts.
    pub failed: u64,
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// The job database.
#[derive(Clone, Debug)]
pub struct Store {
    pool: SqlitePool,
}

fn records(rows: Vec<Row>) -> Result<Vec<JobRecord>, StoreError> {
    rows.into_iter().map(JobRecord::try_from).collect()
}

fn record(row: Option<Row>) -> Result<Option<JobRecord>, StoreError> {
    row.map(JobRecord::try_from).transpose()
}

impl Store {
    /// Opens (creating if needed) the database at `path` and applies the migrations.
    pub async fn open(path: &Path) -> Result<Store, StoreError> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10));
        let pool = SqlitePoolOptions::new().max_connections(4).connect_with(options).await?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Store { pool })
    }

    /// Closes the connections (waits for them to be returned).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Stores a new job, unless its idempotency key is known (then the earlier
    /// job is returned) or the queue is full.
    ///
    /// The queue-length check and the insert are one statement
    /// (`INSERT … SELECT … WHERE (SELECT count(*) …) < limit`), so concurrent
    /// submissions cannot overfill the queue.
    pub async fn insert(&self, job: &NewJob, queue_limit: u64) -> Result<Inserted, StoreError> {
        if let Some(key) = &job.idempotency_key {
            if let Some(existing) = self.by_key(key).await? {
                return Ok(Inserted::Existing(existing));
            }
        }
        let overrides = serde_json::to_string(&job.overrides).expect("strings serialize");
        let row: Option<Row> = sqlx::query_as(
            "INSERT INTO jobs (case_name, source, overrides, scene_toml, priority, idempotency_key,
                               planned_steps, planned_peak, created_ms)
             SELECT ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9
             WHERE (SELECT count(*) FROM jobs WHERE state = 'QUEUED') < ?10
             ON CONFLICT (idempotency_key) DO NOTHING
             RETURNING *",
        )
        .bind(&job.case_name)
        .bind(&job.source)
        .bind(overrides)
        .bind(&job.scene_toml)
        .bind(job.priority as i64)
        .bind(&job.idempotency_key)
        .bind(job.planned_steps as i64)
        .bind(job.planned_peak as i64)
        .bind(now_ms())
        .bind(queue_limit.min(i64::MAX as u64) as i64)
        .fetch_optional(&self.pool)
        .await?;
        if let Some(row) = row {
            return Ok(Inserted::Created(row.try_into()?));
        }
        // No row: either another submission with the same key won the race, or the queue is full.
        if let Some(key) = &job.idempotency_key {
            if let Some(existing) = self.by_key(key).await? {
                return Ok(Inserted::Existing(existing));
            }
        }
        Ok(Inserted::QueueFull { limit: queue_limit })
    }

    async fn by_key(&self, key: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as("SELECT * FROM jobs WHERE idempotency_key = ?1")
            .bind(key)
            .fetch_optional(&self.pool)
            .await?;
        record(row)
    }

    /// One job by id.
    pub async fn get(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as("SELECT * FROM jobs WHERE id = ?1").bind(id).fetch_optional(&self.pool).await?;
        record(row)
    }

    /// Jobs newest first, optionally in one state, with ids below `before`.
    pub async fn list(
        &self,
        state: Option<State>,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<JobRecord>, StoreError> {
        let rows = sqlx::query_as(
            "SELECT * FROM jobs
             WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR id < ?2)
             ORDER BY id DESC LIMIT ?3",
        )
        .bind(state.map(State::as_str))
        .bind(before)
        .bind(limit as i64)
        .fetch_all(&self.pool)
        .await?;
        records(rows)
    }

    /// Number of jobs in a state.
    pub async fn count(&self, state: State) -> Result<u64, StoreError> {
        let (n,): (i64,) = sqlx::query_as("SELECT count(*) FROM jobs WHERE state = ?1")
            .bind(state.as_str())
            .fetch_one(&self.pool)
            .await?;
        Ok(n as u64)
    }

    /// Claims the best queued job (highest priority, then oldest) for a worker:
    /// one atomic `UPDATE … RETURNING`, so each job is claimed once.
    pub async fn claim(&self) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(
            "UPDATE jobs SET state = 'RUNNING', attempts = attempts + 1, started_ms = ?1
             WHERE id = (SELECT id FROM jobs WHERE state = 'QUEUED' ORDER BY priority DESC, id LIMIT 1)
               AND state = 'QUEUED'
             RETURNING *",
        )
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    /// Moves a running job to a final state. Returns the row, or `None` when
    /// the job was not running (nothing changed).
    pub async fn finish(
        &self,
        id: i64,
        state: State,
        error: Option<&str>,
        result_path: Option<&str>,
    ) -> Result<Option<JobRecord>, StoreError> {
        debug_assert!(state.is_final());
        let row = sqlx::query_as(
            "UPDATE jobs SET state = ?2, error = ?3, result_path = ?4, finished_ms = ?5
             WHERE id = ?1 AND state = 'RUNNING'
             RETURNING *",
        )
        .bind(id)
        .bind(state.as_str())
        .bind(error)
        .bind(result_path)
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    /// Puts a job that a graceful shutdown interrupted back in the queue; the
    /// attempt does not count.
    pub async fn requeue(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(
            "UPDATE jobs SET state = 'QUEUED', attempts = max(attempts - 1, 0), started_ms = NULL
             WHERE id = ?1 AND state = 'RUNNING'
             RETURNING *",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    /// Cancels a job that is still queued. `None` when it is not queued.
    pub async fn cancel_queued(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(
            "UPDATE jobs SET state = 'CANCELLED', error = 'cancelled before it started', finished_ms = ?2
             WHERE id = ?1 AND state = 'QUEUED'
             RETURNING *",
        )
        .bind(id)
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    /// Marks a running job as to be cancelled. `None` when it is not running.
    pub async fn request_cancel(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row =
            sqlx::query_as("UPDATE jobs SET cancel_requested = 1 WHERE id = ?1 AND state = 'RUNNING' RETURNING *")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
        record(row)
    }

    /// At start-up: jobs still RUNNING were interrupted by a crash. Those with
    /// attempts left go back to the queue, the others fail with a reason.
    /// Must run before any worker starts.
    pub async fn recover(&self, max_attempts: u32) -> Result<Recovered, StoreError> {
        let failed = sqlx::query(
            "UPDATE jobs SET state = 'FAILED', finished_ms = ?2,
                 error = 'the server stopped during the run ' || attempts || ' times (at most ' || ?1 || ' attempts)'
             WHERE state = 'RUNNING' AND attempts >= ?1",
        )
        .bind(max_attempts as i64)
        .bind(now_ms())
        .execute(&self.pool)
        .await?
        .rows_affected();
        let requeued = sqlx::query("UPDATE jobs SET state = 'QUEUED', started_ms = NULL WHERE state = 'RUNNING'")
            .execute(&self.pool)
            .await?
            .rows_affected();
        Ok(Recovered { requeued, failed })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(name: &str, priority: i32, key: Option<&str>) -> NewJob {
        NewJob {
            case_name: name.into(),
            source: "scene_toml".into(),
            overrides: vec!["time.end=0.1".into()],
            scene_toml: "name = \"x\"".into(),
            priority,
            idempotency_key: key.map(String::from),
            planned_steps: 10,
            planned_peak: 100,
        }
    }

    async fn store() -> (tempfile::TempDir, Store) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("jobs.db")).await.unwrap();
        (dir, store)
    }

    fn created(i: Inserted) -> JobRecord {
        match i {
            Inserted::Created(j) => j,
            other => panic!("expected a new job, got {other:?}"),
        }
    }

    #[tokio::test]
    async fn insert_get_list_and_idempotency() {
        let (_d, s) = store().await;
        let a = created(s.insert(&job("a", 0, Some("k1")), 10).await.unwrap());
        assert_eq!(a.state, State::Queued);
        assert_eq!(a.overrides, vec!["time.end=0.1".to_string()]);
        match s.insert(&job("other", 0, Some("k1")), 10).await.unwrap() {
            Inserted::Existing(j) => assert_eq!(j.id, a.id),
            other => panic!("{other:?}"),
        }
        let b = created(s.insert(&job("b", 0, None), 10).await.unwrap());
        assert_eq!(s.get(b.id).await.unwrap().unwrap().case_name, "b");
        assert!(s.get(9999).await.unwrap().is_none());
        let all = s.list(None, None, 10).await.unwrap();
        assert_eq!(all.iter().map(|j| j.id).collect::<Vec<_>>(), vec![b.id, a.id]);
        let page2 = s.list(None, Some(b.id), 10).await.unwrap();
        assert_eq!(page2.len(), 1);
        assert!(s.list(Some(State::Running), None, 10).await.unwrap().is_empty());
        assert_eq!(s.count(State::Queued).await.unwrap(), 2);
    }

    #[tokio::test]
    async fn queue_limit_is_enforced() {
        let (_d, s) = store().await;
        created(s.insert(&job("a", 0, None), 2).await.unwrap());
        created(s.insert(&job("b", 0, None), 2).await.unwrap());
        assert!(matches!(s.insert(&job("c", 0, None), 2).await.unwrap(), Inserted::QueueFull { limit: 2 }));
    }

    #[tokio::test]
    async fn claim_by_priority_finish_cancel_requeue_recover() {
        let (_d, s) = store().await;
        let low = created(s.insert(&job("low", 0, None), 10).await.unwrap());
        let high = created(s.insert(&job("high", 5, None), 10).await.unwrap());
        let c = s.claim().await.unwrap().unwrap();
        assert_eq!((c.id, c.state, c.attempts), (high.id, State::Running, 1));
        // A running job cannot be cancelled as queued, only flagged.
        assert!(s.cancel_queued(high.id).await.unwrap().is_none());
        assert!(s.request_cancel(high.id).await.unwrap().unwrap().cancel_requested);
        assert!(s.request_cancel(low.id).await.unwrap().is_none());
        let done = s.finish(high.id, State::Succeeded, None, Some("results/1.json")).await.unwrap().unwrap();
        assert_eq!(done.result_path.as_deref(), Some("results/1.json"));
        assert!(done.finished_ms.is_some());
        // Finishing twice changes nothing.
        assert!(s.finish(high.id, State::Failed, Some("x"), None).await.unwrap().is_none());
        // Graceful re-queue does not count the attempt.
        let c = s.claim().await.unwrap().unwrap();
        assert_eq!(c.id, low.id);
        let r = s.requeue(low.id).await.unwrap().unwrap();
        assert_eq!((r.state, r.attempts), (State::Queued, 0));
        // Crash recovery: two claims and a crash each, then failure at max 2.
        s.claim().await.unwrap().unwrap();
        assert_eq!(s.recover(2).await.unwrap(), Recovered { requeued: 1, failed: 0 });
        s.claim().await.unwrap().unwrap();
        assert_eq!(s.recover(2).await.unwrap(), Recovered { requeued: 0, failed: 1 });
        let f = s.get(low.id).await.unwrap().unwrap();
        assert_eq!(f.state, State::Failed);
        assert!(f.error.unwrap().contains("at most 2 attempts"));
        assert!(s.claim().await.unwrap().is_none());
        let q = created(s.insert(&job("q", 0, None), 10).await.unwrap());
        assert_eq!(s.cancel_queued(q.id).await.unwrap().unwrap().state, State::Cancelled);
        s.close().await;
    }

    #[tokio::test]
    async fn concurrent_claims_take_each_job_once() {
        let (_d, s) = store().await;
        for i in 0..40 {
            created(s.insert(&job(&format!("j{i}"), 0, None), 100).await.unwrap());
        }
        let mut tasks = Vec::new();
        for _ in 0..4 {
            let s = s.clone();
            tasks.push(tokio::spawn(async move {
                let mut got = Vec::new();
                while let Some(j) = s.claim().await.unwrap() {
                    got.push(j.id);
                }
                got
            }));
        }
        let mut all = Vec::new();
        for t in tasks {
            all.extend(t.await.unwrap());
        }
        all.sort();
        all.dedup();
        assert_eq!(all.len(), 40);
    }
}
