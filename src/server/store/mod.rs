//! The job store: the queue, the leases of running jobs, live progress for
//! watchers on other servers, and the results, in SQLite or PostgreSQL.
//!
//! The database is the source of truth for every job. Everything the service
//! says about a job that this server is not running itself comes from here,
//! so a restart loses nothing and every server sharing the database gives the
//! same answers.
//!
//! **One interface, a backend each.** [`Store`] is an enum over
//! [`sqlite::Sqlite`] and [`postgres::Postgres`]; each backend writes its own
//! SQL. The dialects differ where it matters (placeholders, the clock, locking:
//! `FOR UPDATE SKIP LOCKED` exists only in PostgreSQL), and `sqlx::Any` would
//! hide exactly those differences behind the lowest common denominator while
//! still needing per-backend SQL strings. Both backends share the row type and
//! the record conversion below, and the tests at the end run one suite
//! against each (PostgreSQL when `MPFLOW_TEST_PG` names a server).
//!
//! **Leases.** A claim sets `owner` (the claiming server's id) and
//! `lease_until_ms`; the owner renews the lease with a heartbeat
//! ([`Store::heartbeat`]). Every server re-queues RUNNING jobs whose lease has
//! expired ([`Store::reap`]), counting the crashed attempt, or fails them after
//! the maximum attempts. Finishing or re-queueing a job checks the owner, so a
//! server that lost its lease (it stalled past it and another server took the
//! job) cannot overwrite the new run's outcome.
//!
//! Every state change is one statement (`UPDATE … WHERE state = … RETURNING`),
//! so a job is claimed once and a cancel never races a claim: whichever runs
//! first wins, the other matches no row. Queries are the runtime-checked
//! `sqlx::query*` functions (no `DATABASE_URL` or offline query data at build
//! time); the tests below run every statement against a real database.

pub mod postgres;
pub mod sqlite;

use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use prost::Message as _;

use super::proto as pb;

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

/// Which database holds the jobs (`--db`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Database {
    /// An SQLite file, embedded: the default.
    Sqlite(PathBuf),
    /// A PostgreSQL server (`postgres://…` URL; `sslmode` and the rest as sqlx reads them).
    Postgres(String),
}

impl Database {
    /// `postgres://…` or `postgresql://…` is a server; anything else an SQLite
    /// file path (an optional `sqlite://` prefix is dropped).
    pub fn parse(s: &str) -> Database {
        let lower = s.get(..13).unwrap_or(s).to_ascii_lowercase();
        if lower.starts_with("postgres://") || lower.starts_with("postgresql://") {
            Database::Postgres(s.to_string())
        } else {
            Database::Sqlite(PathBuf::from(s.strip_prefix("sqlite://").unwrap_or(s)))
        }
    }

    /// For logs: the path, or the URL without its password.
    pub fn describe(&self) -> String {
        match self {
            Database::Sqlite(p) => p.display().to_string(),
            Database::Postgres(url) => match (url.find("://"), url.rfind('@')) {
                (Some(s), Some(at)) if at > s => {
                    let creds = &url[s + 3..at];
                    let user = creds.split(':').next().unwrap_or("");
                    format!("{}{user}{}", &url[..s + 3], &url[at..])
                }
                _ => url.clone(),
            },
        }
    }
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

/// The columns of a job row that [`JobRecord`] reads (not the report, which
/// can be large and is read only by [`Store::report`]).
pub(crate) const JOB_COLUMNS: &str = "id, state, case_name, source, overrides, scene_toml, priority, \
     idempotency_key, attempts, cancel_requested, error, planned_steps, planned_peak, created_ms, \
     started_ms, finished_ms, result_path, owner, lease_until_ms, progress";

/// One row of `jobs`, as read by either backend.
#[derive(Debug, Clone, sqlx::FromRow)]
pub(crate) struct Row {
    id: i64,
    state: String,
    case_name: String,
    source: String,
    overrides: String,
    scene_toml: String,
    priority: i64,
    idempotency_key: Option<String>,
    attempts: i64,
    cancel_requested: bool,
    error: Option<String>,
    planned_steps: i64,
    planned_peak: i64,
    created_ms: i64,
    started_ms: Option<i64>,
    finished_ms: Option<i64>,
    result_path: Option<String>,
    owner: Option<String>,
    lease_until_ms: Option<i64>,
    progress: Option<Vec<u8>>,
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
    /// Run report file of a job finished by an earlier version (relative to the data directory).
    pub result_path: Option<String>,
    /// The server that holds (or last held) the job's lease.
    pub owner: Option<String>,
    /// End of the lease of a running job (ms, on the database's clock for PostgreSQL).
    pub lease_until_ms: Option<i64>,
    /// Latest progress the running server published.
    pub progress: Option<pb::Progress>,
}

impl TryFrom<Row> for JobRecord {
    type Error = StoreError;
    fn try_from(r: Row) -> Result<Self, StoreError> {
        let corrupt = |what: String| StoreError::Corrupt { id: r.id, what };
        let progress = match &r.progress {
            Some(bytes) => Some(pb::Progress::decode(bytes.as_slice()).map_err(|e| corrupt(format!("progress: {e}")))?),
            None => None,
        };
        Ok(JobRecord {
            id: r.id,
            state: r.state.parse().map_err(corrupt)?,
            overrides: serde_json::from_str(&r.overrides).map_err(|e| corrupt(format!("overrides: {e}")))?,
            case_name: r.case_name,
            source: r.source,
            scene_toml: r.scene_toml,
            priority: r.priority.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
            idempotency_key: r.idempotency_key,
            attempts: r.attempts.clamp(0, u32::MAX as i64) as u32,
            cancel_requested: r.cancel_requested,
            error: r.error,
            planned_steps: r.planned_steps.max(0) as u64,
            planned_peak: r.planned_peak.max(0) as u64,
            created_ms: r.created_ms,
            started_ms: r.started_ms,
            finished_ms: r.finished_ms,
            result_path: r.result_path,
            owner: r.owner,
            lease_until_ms: r.lease_until_ms,
            progress,
        })
    }
}

pub(crate) fn records(rows: Vec<Row>) -> Result<Vec<JobRecord>, StoreError> {
    rows.into_iter().map(JobRecord::try_from).collect()
}

pub(crate) fn record(row: Option<Row>) -> Result<Option<JobRecord>, StoreError> {
    row.map(JobRecord::try_from).transpose()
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
    /// The job created earlier with the same idempotency key and the same case.
    Existing(JobRecord),
    /// The idempotency key belongs to a job with a different case or priority.
    KeyConflict(JobRecord),
    /// The queue holds `limit` jobs already.
    QueueFull {
        /// The limit.
        limit: u64,
    },
}

/// What [`Store::reap`] or [`Store::release_owned`] did.
#[derive(Debug, Default, PartialEq, Eq, Clone, Copy)]
pub struct Recovered {
    /// Jobs put back in the queue.
    pub requeued: u64,
    /// Jobs failed because they had used all their attempts.
    pub failed: u64,
}

/// A running job's lease as renewed by [`Store::heartbeat`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, sqlx::FromRow)]
pub struct Held {
    /// Job id.
    pub id: i64,
    /// A client asked (on any server) to cancel it.
    pub cancel_requested: bool,
}

/// One start of a job (the `runs` table, written by the database's triggers).
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct RunRecord {
    /// Job id.
    pub job_id: i64,
    /// The job's attempt count at this start.
    pub attempt: i64,
    /// The server that ran it.
    pub owner: Option<String>,
    /// Start (ms).
    pub started_ms: i64,
    /// End (ms); `None` while it runs.
    pub ended_ms: Option<i64>,
    /// The state the job left RUNNING for (`QUEUED` when it was re-queued).
    pub outcome: Option<String>,
}

/// The stored result of a SUCCEEDED job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoredReport {
    /// The report JSON, in the database.
    Json(String),
    /// A file under the data directory (jobs finished by an earlier version).
    File(String),
}

/// Milliseconds since the Unix epoch, now, on this machine's clock.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// Marks a statement composed with `format!` as safe: the store builds SQL
/// only from its own constants (the column list, fixed conditions), never
/// from request data, which is always bound as a parameter.
pub(crate) fn sql(statement: String) -> sqlx::AssertSqlSafe<String> {
    sqlx::AssertSqlSafe(statement)
}

fn millis(d: Duration) -> i64 {
    d.as_millis().min(i64::MAX as u128) as i64
}

/// The job database: SQLite or PostgreSQL.
#[derive(Clone, Debug)]
pub enum Store {
    /// An SQLite file.
    Sqlite(sqlite::Sqlite),
    /// A PostgreSQL server.
    Postgres(postgres::Postgres),
}

macro_rules! each {
    ($self:ident, $b:ident => $e:expr) => {
        match $self {
            Store::Sqlite($b) => $e,
            Store::Postgres($b) => $e,
        }
    };
}

impl Store {
    /// Opens (creating an SQLite file if needed) the database and applies its migrations.
    pub async fn open(db: &Database) -> Result<Store, StoreError> {
        Ok(match db {
            Database::Sqlite(path) => Store::Sqlite(sqlite::Sqlite::open(path).await?),
            Database::Postgres(url) => Store::Postgres(postgres::Postgres::open(url).await?),
        })
    }

    /// Closes the connections (waits for them to be returned).
    pub async fn close(&self) {
        each!(self, b => b.close().await)
    }

    /// Stores a new job, unless its idempotency key is known (then the earlier
    /// job is returned if it has the same case and priority, or reported as a
    /// conflict) or the queue is full. The queue-length check and the insert
    /// are atomic, so concurrent submissions cannot overfill the queue.
    pub async fn insert(&self, job: &NewJob, queue_limit: u64) -> Result<Inserted, StoreError> {
        let overrides = serde_json::to_string(&job.overrides).expect("strings serialize");
        let limit = queue_limit.min(i64::MAX as u64) as i64;
        let inserted = each!(self, b => b.insert(job, &overrides, limit).await?);
        Ok(match inserted {
            Some(row) => Inserted::Created(row),
            None => match &job.idempotency_key {
                Some(key) => match self.by_key(key).await? {
                    Some(e) if e.scene_toml == job.scene_toml && e.priority == job.priority => Inserted::Existing(e),
                    Some(e) => Inserted::KeyConflict(e),
                    None => Inserted::QueueFull { limit: queue_limit },
                },
                None => Inserted::QueueFull { limit: queue_limit },
            },
        })
    }

    async fn by_key(&self, key: &str) -> Result<Option<JobRecord>, StoreError> {
        each!(self, b => b.by_key(key).await)
    }

    /// One job by id.
    pub async fn get(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        each!(self, b => b.get(id).await)
    }

    /// Jobs newest first, optionally in one state, with ids below `before`.
    pub async fn list(
        &self,
        state: Option<State>,
        before: Option<i64>,
        limit: u32,
    ) -> Result<Vec<JobRecord>, StoreError> {
        each!(self, b => b.list(state.map(State::as_str), before, limit as i64).await)
    }

    /// Number of jobs in a state.
    pub async fn count(&self, state: State) -> Result<u64, StoreError> {
        each!(self, b => b.count(state.as_str()).await)
    }

    /// Claims the best queued job (highest priority, then oldest) for `owner`,
    /// with a lease of `lease`: one atomic statement, so each job is claimed once.
    pub async fn claim(&self, owner: &str, lease: Duration) -> Result<Option<JobRecord>, StoreError> {
        each!(self, b => b.claim(owner, millis(lease)).await)
    }

    /// Renews the leases of every job `owner` runs; returns those it still
    /// holds, with their cancel requests. A running job missing from the
    /// answer was taken from this server (its lease expired).
    pub async fn heartbeat(&self, owner: &str, lease: Duration) -> Result<Vec<Held>, StoreError> {
        each!(self, b => b.heartbeat(owner, millis(lease)).await)
    }

    /// Jobs RUNNING under an expired lease (their server died or stalled):
    /// back to the queue, or FAILED once they have used `max_attempts`.
    /// Rows of earlier versions, which have no lease, count as expired.
    pub async fn reap(&self, max_attempts: u32) -> Result<Recovered, StoreError> {
        each!(self, b => b.reap(max_attempts as i64).await)
    }

    /// At start-up: jobs still RUNNING under this server's own id were
    /// interrupted by its previous life; treated as [`reap`](Self::reap) does.
    pub async fn release_owned(&self, owner: &str, max_attempts: u32) -> Result<Recovered, StoreError> {
        each!(self, b => b.release_owned(owner, max_attempts as i64).await)
    }

    /// Moves a job `owner` runs to a final state, with the report of a
    /// SUCCEEDED run. `None` when the job is no longer RUNNING under `owner`.
    pub async fn finish(
        &self,
        id: i64,
        owner: &str,
        state: State,
        error: Option<&str>,
        report_json: Option<&str>,
    ) -> Result<Option<JobRecord>, StoreError> {
        debug_assert!(state.is_final());
        each!(self, b => b.finish(id, owner, state.as_str(), error, report_json).await)
    }

    /// Puts a job that a graceful shutdown interrupted back in the queue; the
    /// attempt does not count. `None` when `owner` no longer runs it.
    pub async fn requeue(&self, id: i64, owner: &str) -> Result<Option<JobRecord>, StoreError> {
        each!(self, b => b.requeue(id, owner).await)
    }

    /// Cancels a job that is still queued. `None` when it is not queued.
    pub async fn cancel_queued(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        each!(self, b => b.cancel_queued(id).await)
    }

    /// Marks a running job as to be cancelled (its server sees it at its next
    /// heartbeat). `None` when it is not running.
    pub async fn request_cancel(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        each!(self, b => b.request_cancel(id).await)
    }

    /// Publishes the latest progress of a job `owner` runs.
    pub async fn publish_progress(&self, id: i64, owner: &str, p: &pb::Progress) -> Result<(), StoreError> {
        each!(self, b => b.publish_progress(id, owner, p.encode_to_vec()).await)
    }

    /// Keeps `data` as the latest checkpoint of job `id`, replacing the one
    /// before, if `owner` still runs it; false (nothing written) otherwise, so
    /// a server that lost its lease never overwrites the new run's checkpoint.
    /// A job's checkpoint is dropped by the database when the job ends.
    pub async fn save_checkpoint(&self, id: i64, owner: &str, data: &[u8]) -> Result<bool, StoreError> {
        each!(self, b => b.save_checkpoint(id, owner, data).await)
    }

    /// The latest checkpoint of job `id`, if it has one.
    pub async fn checkpoint(&self, id: i64) -> Result<Option<Vec<u8>>, StoreError> {
        each!(self, b => b.checkpoint(id).await)
    }

    /// Drops the checkpoint of job `id` (one that cannot be resumed).
    pub async fn delete_checkpoint(&self, id: i64) -> Result<(), StoreError> {
        each!(self, b => b.delete_checkpoint(id).await)
    }

    /// Appends section profile number `seq` (from 0) of the current run.
    pub async fn add_profile(&self, id: i64, seq: i64, p: &pb::SectionProfile) -> Result<(), StoreError> {
        each!(self, b => b.add_profile(id, seq, p.encode_to_vec()).await)
    }

    /// The current run's profiles from number `from` on, in order.
    pub async fn profiles(&self, id: i64, from: i64) -> Result<Vec<pb::SectionProfile>, StoreError> {
        let rows: Vec<Vec<u8>> = each!(self, b => b.profiles(id, from).await?);
        rows.iter()
            .map(|b| {
                pb::SectionProfile::decode(b.as_slice())
                    .map_err(|e| StoreError::Corrupt { id, what: format!("profile: {e}") })
            })
            .collect()
    }

    /// The stored result of a finished job, if it has one: a succeeded run's,
    /// or what a failed or cancelled run measured up to where it stopped.
    pub async fn report(&self, id: i64) -> Result<Option<StoredReport>, StoreError> {
        let (json, path): (Option<String>, Option<String>) = each!(self, b => b.report(id).await?);
        Ok(json.map(StoredReport::Json).or(path.map(StoredReport::File)))
    }

    /// Every start of a job, oldest first.
    pub async fn runs(&self, id: i64) -> Result<Vec<RunRecord>, StoreError> {
        each!(self, b => b.runs(id).await)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn job(name: &str, priority: i32, key: Option<&str>) -> NewJob {
        NewJob {
            case_name: name.into(),
            source: "scene_toml".into(),
            overrides: vec!["time.end=0.1".into()],
            scene_toml: format!("name = \"{name}\""),
            priority,
            idempotency_key: key.map(String::from),
            planned_steps: 10,
            planned_peak: 100,
        }
    }

    fn created(i: Inserted) -> JobRecord {
        match i {
            Inserted::Created(j) => j,
            other => panic!("expected a new job, got {other:?}"),
        }
    }

    const LEASE: Duration = Duration::from_secs(30);

    /// A fresh PostgreSQL database on the server `MPFLOW_TEST_PG` names (its
    /// URL), or `None` with a notice when the variable is unset.
    pub async fn fresh_postgres(test: &str) -> Option<String> {
        let Ok(base) = std::env::var("MPFLOW_TEST_PG") else {
            eprintln!("{test}: skipped, MPFLOW_TEST_PG is not set (a postgres:// URL; .ci/run sets it)");
            return None;
        };
        Some(postgres::create_test_database(&base).await.expect("creating a test database"))
    }

    async fn sqlite() -> (tempfile::TempDir, Store) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&Database::Sqlite(dir.path().join("jobs.db"))).await.unwrap();
        (dir, store)
    }

    async fn insert_get_list_and_idempotency(s: Store) {
        let a = created(s.insert(&job("a", 0, Some("k1")), 10).await.unwrap());
        assert_eq!(a.state, State::Queued);
        assert_eq!(a.overrides, vec!["time.end=0.1".to_string()]);
        match s.insert(&job("a", 0, Some("k1")), 10).await.unwrap() {
            Inserted::Existing(j) => assert_eq!(j.id, a.id),
            other => panic!("{other:?}"),
        }
        // The same key with another case or priority is a conflict, not the old job.
        for other in [job("other", 0, Some("k1")), job("a", 3, Some("k1"))] {
            match s.insert(&other, 10).await.unwrap() {
                Inserted::KeyConflict(j) => assert_eq!(j.id, a.id),
                other => panic!("{other:?}"),
            }
        }
        // Keys are compared byte for byte.
        let upper = created(s.insert(&job("a", 0, Some("K1")), 10).await.unwrap());
        assert_ne!(upper.id, a.id);
        let b = created(s.insert(&job("b", 0, None), 10).await.unwrap());
        assert_eq!(s.get(b.id).await.unwrap().unwrap().case_name, "b");
        assert!(s.get(9999).await.unwrap().is_none());
        let all = s.list(None, None, 10).await.unwrap();
        assert_eq!(all.iter().map(|j| j.id).collect::<Vec<_>>(), vec![b.id, upper.id, a.id]);
        let page2 = s.list(None, Some(b.id), 10).await.unwrap();
        assert_eq!(page2.len(), 2);
        assert!(s.list(Some(State::Running), None, 10).await.unwrap().is_empty());
        assert_eq!(s.count(State::Queued).await.unwrap(), 3);
        s.close().await;
    }

    async fn queue_limit_is_enforced(s: Store) {
        created(s.insert(&job("a", 0, None), 2).await.unwrap());
        created(s.insert(&job("b", 0, None), 2).await.unwrap());
        assert!(matches!(s.insert(&job("c", 0, None), 2).await.unwrap(), Inserted::QueueFull { limit: 2 }));
        // Concurrent submissions do not overfill it.
        let mut tasks = Vec::new();
        for i in 0..12 {
            let s = s.clone();
            tasks.push(tokio::spawn(async move { s.insert(&job(&format!("j{i}"), 0, None), 8).await.unwrap() }));
        }
        let mut made = 0;
        for t in tasks {
            made += matches!(t.await.unwrap(), Inserted::Created(_)) as usize;
        }
        assert_eq!(made, 6);
        assert_eq!(s.count(State::Queued).await.unwrap(), 8);
        s.close().await;
    }

    async fn claim_finish_cancel_requeue_and_results(s: Store) {
        let low = created(s.insert(&job("low", 0, None), 10).await.unwrap());
        let high = created(s.insert(&job("high", 5, None), 10).await.unwrap());
        let c = s.claim("A", LEASE).await.unwrap().unwrap();
        assert_eq!((c.id, c.state, c.attempts, c.owner.as_deref()), (high.id, State::Running, 1, Some("A")));
        assert!(c.lease_until_ms.is_some());
        // A running job cannot be cancelled as queued, only flagged; its server sees the flag.
        assert!(s.cancel_queued(high.id).await.unwrap().is_none());
        assert_eq!(s.heartbeat("A", LEASE).await.unwrap(), vec![Held { id: high.id, cancel_requested: false }]);
        assert!(s.request_cancel(high.id).await.unwrap().unwrap().cancel_requested);
        assert!(s.request_cancel(low.id).await.unwrap().is_none());
        assert_eq!(s.heartbeat("A", LEASE).await.unwrap(), vec![Held { id: high.id, cancel_requested: true }]);
        assert!(s.heartbeat("B", LEASE).await.unwrap().is_empty());
        // Progress and profiles for watchers elsewhere.
        let p = pb::Progress { step: 7, time: 0.5, ..Default::default() };
        s.publish_progress(high.id, "A", &p).await.unwrap();
        assert_eq!(s.get(high.id).await.unwrap().unwrap().progress, Some(p));
        for (seq, name) in ["A-A", "B-B"].iter().enumerate() {
            let profile = pb::SectionProfile { name: name.to_string(), ..Default::default() };
            s.add_profile(high.id, seq as i64, &profile).await.unwrap();
        }
        let names: Vec<_> = s.profiles(high.id, 1).await.unwrap().into_iter().map(|p| p.name).collect();
        assert_eq!(names, vec!["B-B".to_string()]);
        // Only the owner finishes it.
        assert!(s.finish(high.id, "B", State::Succeeded, None, Some("{}")).await.unwrap().is_none());
        let done = s.finish(high.id, "A", State::Succeeded, None, Some("{\"case\":1}")).await.unwrap().unwrap();
        assert!(done.finished_ms.is_some() && done.progress.is_none());
        assert_eq!(s.report(high.id).await.unwrap(), Some(StoredReport::Json("{\"case\":1}".into())));
        assert_eq!(s.report(low.id).await.unwrap(), None);
        // Finishing twice changes nothing.
        assert!(s.finish(high.id, "A", State::Failed, Some("x"), None).await.unwrap().is_none());
        // Graceful re-queue does not count the attempt; only the owner can do it.
        let c = s.claim("A", LEASE).await.unwrap().unwrap();
        assert_eq!(c.id, low.id);
        assert!(s.requeue(low.id, "B").await.unwrap().is_none());
        let r = s.requeue(low.id, "A").await.unwrap().unwrap();
        assert_eq!((r.state, r.attempts, r.owner), (State::Queued, 0, None));
        let runs = s.runs(low.id).await.unwrap();
        assert_eq!(runs.len(), 1);
        assert_eq!((runs[0].owner.as_deref(), runs[0].outcome.as_deref()), (Some("A"), Some("QUEUED")));
        let runs = s.runs(high.id).await.unwrap();
        assert_eq!(runs.len(), 1);
        assert_eq!(runs[0].outcome.as_deref(), Some("SUCCEEDED"));
        assert!(runs[0].ended_ms.is_some());
        let q = created(s.insert(&job("q", 0, None), 10).await.unwrap());
        s.claim("A", LEASE).await.unwrap().unwrap();
        assert_eq!(s.cancel_queued(q.id).await.unwrap().unwrap().state, State::Cancelled);
        s.close().await;
    }

    async fn expired_leases_move_to_another_server(s: Store) {
        let j = created(s.insert(&job("j", 0, None), 10).await.unwrap());
        // Server A claims with a lease that runs out at once; a live server B's job is left alone.
        s.claim("A", Duration::from_millis(1)).await.unwrap().unwrap();
        let other = created(s.insert(&job("other", -1, None), 10).await.unwrap());
        s.claim("B", LEASE).await.unwrap().unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert_eq!(s.reap(2).await.unwrap(), Recovered { requeued: 1, failed: 0 });
        assert_eq!(s.get(other.id).await.unwrap().unwrap().state, State::Running);
        // A lost its lease: it can no longer finish the job, and its heartbeat no longer lists it.
        assert!(s.finish(j.id, "A", State::Succeeded, None, Some("{}")).await.unwrap().is_none());
        assert!(s.heartbeat("A", LEASE).await.unwrap().is_empty());
        let c = s.claim("C", Duration::from_millis(1)).await.unwrap().unwrap();
        assert_eq!((c.id, c.attempts), (j.id, 2));
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert_eq!(s.reap(2).await.unwrap(), Recovered { requeued: 0, failed: 1 });
        let f = s.get(j.id).await.unwrap().unwrap();
        assert_eq!(f.state, State::Failed);
        assert!(f.error.unwrap().contains("at most 2 attempts"));
        // At start-up a server releases what it held in its previous life, and nothing else.
        assert_eq!(s.release_owned("A", 3).await.unwrap(), Recovered::default());
        assert_eq!(s.release_owned("B", 3).await.unwrap(), Recovered { requeued: 1, failed: 0 });
        let runs: Vec<_> = s.runs(j.id).await.unwrap().into_iter().map(|r| (r.owner, r.outcome)).collect();
        assert_eq!(runs, vec![(Some("A".into()), Some("QUEUED".into())), (Some("C".into()), Some("FAILED".into()))]);
        s.close().await;
    }

    async fn concurrent_claims_take_each_job_once(s: Store) {
        for i in 0..40 {
            created(s.insert(&job(&format!("j{i}"), 0, None), 100).await.unwrap());
        }
        let mut tasks = Vec::new();
        for w in 0..4 {
            let s = s.clone();
            tasks.push(tokio::spawn(async move {
                let mut got = Vec::new();
                while let Some(j) = s.claim(&format!("w{w}"), LEASE).await.unwrap() {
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
        s.close().await;
    }

    async fn checkpoints_belong_to_the_lease_holder_and_end_with_the_job(s: Store) {
        let j = created(s.insert(&job("j", 0, None), 10).await.unwrap());
        // Not running: nothing is kept.
        assert!(!s.save_checkpoint(j.id, "A", b"early").await.unwrap());
        assert_eq!(s.checkpoint(j.id).await.unwrap(), None);
        s.claim("A", Duration::from_millis(1)).await.unwrap().unwrap();
        assert!(s.save_checkpoint(j.id, "A", b"one").await.unwrap());
        assert!(s.save_checkpoint(j.id, "A", b"two").await.unwrap());
        assert!(!s.save_checkpoint(j.id, "B", b"not B's").await.unwrap());
        assert_eq!(s.checkpoint(j.id).await.unwrap().as_deref(), Some(&b"two"[..]), "the latest, one per job");
        // A dies; its job goes back to the queue with the checkpoint, and A can no longer write it.
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert_eq!(s.reap(3).await.unwrap(), Recovered { requeued: 1, failed: 0 });
        assert!(!s.save_checkpoint(j.id, "A", b"stale").await.unwrap());
        assert_eq!(s.checkpoint(j.id).await.unwrap().as_deref(), Some(&b"two"[..]));
        let c = s.claim("B", LEASE).await.unwrap().unwrap();
        assert_eq!((c.id, c.attempts), (j.id, 2));
        assert!(s.save_checkpoint(j.id, "B", b"three").await.unwrap());
        // The job ends: its checkpoint goes; the job row and its result stay.
        s.finish(j.id, "B", State::Succeeded, None, Some("{}")).await.unwrap().unwrap();
        assert_eq!(s.checkpoint(j.id).await.unwrap(), None);
        assert_eq!(s.report(j.id).await.unwrap(), Some(StoredReport::Json("{}".into())));
        // One that cannot be resumed is dropped on request.
        let k = created(s.insert(&job("k", 0, None), 10).await.unwrap());
        s.claim("B", LEASE).await.unwrap().unwrap();
        assert!(s.save_checkpoint(k.id, "B", b"bad").await.unwrap());
        s.delete_checkpoint(k.id).await.unwrap();
        assert_eq!(s.checkpoint(k.id).await.unwrap(), None);
        assert_eq!(s.get(k.id).await.unwrap().unwrap().state, State::Running);
        s.close().await;
    }

    macro_rules! on_both {
        ($($name:ident),* $(,)?) => {
            mod sqlite_backend {
                $(#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let (_d, s) = super::sqlite().await;
                    super::$name(s).await;
                })*
            }
            mod postgres_backend {
                $(#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let Some(url) = super::fresh_postgres(stringify!($name)).await else { return };
                    let s = super::Store::open(&super::Database::Postgres(url)).await.unwrap();
                    super::$name(s).await;
                })*
            }
        };
    }

    on_both!(
        insert_get_list_and_idempotency,
        queue_limit_is_enforced,
        claim_finish_cancel_requeue_and_results,
        expired_leases_move_to_another_server,
        concurrent_claims_take_each_job_once,
        checkpoints_belong_to_the_lease_holder_and_end_with_the_job,
    );

    #[test]
    fn database_urls_and_paths() {
        assert_eq!(Database::parse("jobs.db"), Database::Sqlite("jobs.db".into()));
        assert_eq!(Database::parse("sqlite://x/jobs.db"), Database::Sqlite("x/jobs.db".into()));
        let pg = Database::parse("postgres://u:secret@h:5432/db?sslmode=require");
        assert!(matches!(pg, Database::Postgres(_)));
        assert_eq!(pg.describe(), "postgres://u@h:5432/db?sslmode=require");
        assert!(matches!(Database::parse("PostgreSQL://h/db"), Database::Postgres(_)));
    }

    /// A database made by the first version (only the first migration) opens,
    /// its rows read, and its RUNNING jobs (no lease) are re-queued.
    #[tokio::test]
    async fn an_old_sqlite_database_is_migrated() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join("old-migrations");
        std::fs::create_dir(&old).unwrap();
        std::fs::write(old.join("0001_jobs.sql"), include_str!("../../../migrations/sqlite/0001_jobs.sql")).unwrap();
        let path = dir.path().join("old.db");
        {
            let opts = sqlx::sqlite::SqliteConnectOptions::new().filename(&path).create_if_missing(true);
            let pool = sqlx::SqlitePool::connect_with(opts).await.unwrap();
            sqlx::migrate::Migrator::new(old.as_path()).await.unwrap().run(&pool).await.unwrap();
            sqlx::query(
                "INSERT INTO jobs (case_name, source, scene_toml, state, attempts, created_ms, result_path)
                 VALUES ('a', 'scene_toml', 'x', 'SUCCEEDED', 1, 1, 'results/1.json'),
                        ('b', 'scene_toml', 'y', 'RUNNING', 1, 2, NULL)",
            )
            .execute(&pool)
            .await
            .unwrap();
            pool.close().await;
        }
        let s = Store::open(&Database::Sqlite(path)).await.unwrap();
        assert_eq!(s.report(1).await.unwrap(), Some(StoredReport::File("results/1.json".into())));
        assert_eq!(s.reap(3).await.unwrap(), Recovered { requeued: 1, failed: 0 });
        assert_eq!(s.get(2).await.unwrap().unwrap().state, State::Queued);
        s.close().await;
    }

    /// Servers started together on a new file all open it: the first
    /// connections race to create the file and switch it to WAL, and SQLite
    /// answers that switch with "database is locked" without waiting on the
    /// busy timeout (`tests/cluster.rs` saw a server exit at start-up so).
    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn servers_starting_at_once_on_a_new_sqlite_file_all_open_it() {
        for round in 0..20 {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("shared.db");
            let opens: Vec<_> = (0..6)
                .map(|_| {
                    let path = path.clone();
                    tokio::spawn(async move { Store::open(&Database::Sqlite(path)).await })
                })
                .collect();
            for open in opens {
                let s = open.await.unwrap().unwrap_or_else(|e| panic!("round {round}: {e}"));
                s.close().await;
            }
        }
    }
}
