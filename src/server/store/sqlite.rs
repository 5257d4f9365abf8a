//! The SQLite backend: the embedded default, one file.
//!
//! Three SQLite settings matter and none of them is the default:
//!
//! * **WAL journal** (`journal_mode = WAL`): readers do not block the writer
//!   and commits are one append, not a rewrite of a rollback journal.
//! * **A busy timeout**: a connection that finds the database locked waits for
//!   the lock instead of failing at once with `SQLITE_BUSY`.
//! * **`create_if_missing`**: a fresh data directory gets a fresh database.
//!
//! Several `mpflow serve` processes on one machine may share the file: they
//! take part through the same leases as on PostgreSQL. Each claim is one
//! `UPDATE … WHERE id = (SELECT … LIMIT 1) AND state = 'QUEUED' RETURNING`,
//! which SQLite runs under its single write lock, so two processes never
//! claim the same job. (A deferred transaction that first reads and then
//! writes would instead fail with `SQLITE_BUSY` under contention.) SQLite's
//! locking needs one machine's file system: never put the file on a network
//! share; use PostgreSQL for several machines.
//!
//! Times are this machine's clock (every process sharing the file runs on it).

use std::path::Path;
use std::time::Duration;

use sqlx::migrate::MigrateError;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous};

use super::{
    now_ms, record, records, sql, Held, JobRecord, NewJob, Recovered, Row, RunRecord, StoreError, JOB_COLUMNS,
};

/// A job store in one SQLite file.
#[derive(Clone, Debug)]
pub struct Sqlite {
    pool: SqlitePool,
}

impl Sqlite {
    /// Opens (creating if needed) the file and applies `migrations/sqlite`.
    pub async fn open(path: &Path) -> Result<Sqlite, StoreError> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10));
        // Servers started together on a new file race to create it and to
        // switch it to WAL, and SQLite answers that switch with SQLITE_BUSY
        // without calling the busy handler: the loser retries (within about
        // the busy timeout: 8 s in all) instead of exiting at start-up.
        let mut tries = 0;
        let pool = loop {
            match SqlitePoolOptions::new().max_connections(4).connect_with(options.clone()).await {
                Ok(pool) => break pool,
                Err(e) if is_busy(&e) && tries < 25 => {
                    tries += 1;
                    tracing::debug!("opening {} (another server is creating it): {e}; retrying", path.display());
                    tokio::time::sleep(Duration::from_millis(25 * tries)).await;
                }
                Err(e) => return Err(e.into()),
            }
        };
        // sqlx takes no lock around SQLite migrations: two servers starting
        // at once on a new file both try to apply them, and the later one's
        // fails ("table jobs already exists") and rolls back. Its retry then
        // finds them applied (and checks their checksums).
        tries = 0;
        loop {
            match sqlx::migrate!("./migrations/sqlite").run(&pool).await {
                Ok(()) => break,
                Err(e @ (MigrateError::Execute(_) | MigrateError::ExecuteMigration(..))) if tries < 10 => {
                    tries += 1;
                    tracing::debug!("migrating {} (another server may be at it): {e}; retrying", path.display());
                    tokio::time::sleep(Duration::from_millis(100 * tries)).await;
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(Sqlite { pool })
    }

    pub(super) async fn close(&self) {
        self.pool.close().await;
    }

    pub(super) async fn insert(
        &self,
        job: &NewJob,
        overrides: &str,
        limit: i64,
    ) -> Result<Option<JobRecord>, StoreError> {
        let row: Option<Row> = sqlx::query_as(sql(format!(
            "INSERT INTO jobs (case_name, source, overrides, scene_toml, priority, idempotency_key,
                               planned_steps, planned_peak, created_ms)
             SELECT ?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9
             WHERE (SELECT count(*) FROM jobs WHERE state = 'QUEUED') < ?10
             ON CONFLICT (idempotency_key) DO NOTHING
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(&job.case_name)
        .bind(&job.source)
        .bind(overrides)
        .bind(&job.scene_toml)
        .bind(job.priority as i64)
        .bind(&job.idempotency_key)
        .bind(job.planned_steps.min(i64::MAX as u64) as i64)
        .bind(job.planned_peak.min(i64::MAX as u64) as i64)
        .bind(now_ms())
        .bind(limit)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn by_key(&self, key: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!("SELECT {JOB_COLUMNS} FROM jobs WHERE idempotency_key = ?1")))
            .bind(key)
            .fetch_optional(&self.pool)
            .await?;
        record(row)
    }

    pub(super) async fn get(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?1")))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        record(row)
    }

    pub(super) async fn list(
        &self,
        state: Option<&str>,
        before: Option<i64>,
        limit: i64,
    ) -> Result<Vec<JobRecord>, StoreError> {
        let rows = sqlx::query_as(sql(format!(
            "SELECT {JOB_COLUMNS} FROM jobs
             WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR id < ?2)
             ORDER BY id DESC LIMIT ?3"
        )))
        .bind(state)
        .bind(before)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        records(rows)
    }

    pub(super) async fn count(&self, state: &str) -> Result<u64, StoreError> {
        let (n,): (i64,) =
            sqlx::query_as("SELECT count(*) FROM jobs WHERE state = ?1").bind(state).fetch_one(&self.pool).await?;
        Ok(n as u64)
    }

    pub(super) async fn claim(&self, owner: &str, lease_ms: i64) -> Result<Option<JobRecord>, StoreError> {
        let now = now_ms();
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET state = 'RUNNING', attempts = attempts + 1, started_ms = ?1,
                             owner = ?2, lease_until_ms = ?1 + ?3, progress = NULL
             WHERE id = (SELECT id FROM jobs WHERE state = 'QUEUED' ORDER BY priority DESC, id LIMIT 1)
               AND state = 'QUEUED'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(now)
        .bind(owner)
        .bind(lease_ms)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn heartbeat(&self, owner: &str, lease_ms: i64) -> Result<Vec<Held>, StoreError> {
        let mut held: Vec<Held> = sqlx::query_as(
            "UPDATE jobs SET lease_until_ms = ?2 + ?3 WHERE owner = ?1 AND state = 'RUNNING'
             RETURNING id, cancel_requested",
        )
        .bind(owner)
        .bind(now_ms())
        .bind(lease_ms)
        .fetch_all(&self.pool)
        .await?;
        held.sort_by_key(|h| h.id);
        Ok(held)
    }

    /// Fails, then re-queues, the RUNNING jobs that `cond` (with `?1` the
    /// attempt limit and `?2` a value for it) selects.
    async fn release(&self, cond: &str, max_attempts: i64, value: &str) -> Result<Recovered, StoreError> {
        let failed = sqlx::query(sql(format!(
            "UPDATE jobs SET state = 'FAILED', finished_ms = ?3, lease_until_ms = NULL, progress = NULL,
                 error = 'the server stopped during the run ' || attempts || ' times (at most ' || ?1 || ' attempts)'
             WHERE state = 'RUNNING' AND {cond} AND attempts >= ?1"
        )))
        .bind(max_attempts)
        .bind(value)
        .bind(now_ms())
        .execute(&self.pool)
        .await?
        .rows_affected();
        let requeued = sqlx::query(sql(format!(
            "UPDATE jobs SET state = 'QUEUED', started_ms = NULL, owner = NULL, lease_until_ms = NULL,
                             progress = NULL
             WHERE state = 'RUNNING' AND {cond} AND attempts < ?1 AND ?3 IS NOT NULL"
        )))
        .bind(max_attempts)
        .bind(value)
        .bind(now_ms())
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok(Recovered { requeued, failed })
    }

    pub(super) async fn reap(&self, max_attempts: i64) -> Result<Recovered, StoreError> {
        let now = now_ms().to_string();
        self.release("(lease_until_ms IS NULL OR lease_until_ms < CAST(?2 AS INTEGER))", max_attempts, &now).await
    }

    pub(super) async fn release_owned(&self, owner: &str, max_attempts: i64) -> Result<Recovered, StoreError> {
        self.release("owner = ?2", max_attempts, owner).await
    }

    pub(super) async fn finish(
        &self,
        id: i64,
        owner: &str,
        state: &str,
        error: Option<&str>,
        report_json: Option<&str>,
    ) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET state = ?3, error = ?4, report_json = ?5, finished_ms = ?6,
                             lease_until_ms = NULL, progress = NULL
             WHERE id = ?1 AND owner = ?2 AND state = 'RUNNING'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .bind(owner)
        .bind(state)
        .bind(error)
        .bind(report_json)
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn requeue(&self, id: i64, owner: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET state = 'QUEUED', attempts = max(attempts - 1, 0), started_ms = NULL,
                             owner = NULL, lease_until_ms = NULL, progress = NULL
             WHERE id = ?1 AND owner = ?2 AND state = 'RUNNING'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .bind(owner)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn cancel_queued(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET state = 'CANCELLED', error = 'cancelled before it started', finished_ms = ?2
             WHERE id = ?1 AND state = 'QUEUED'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn request_cancel(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET cancel_requested = 1 WHERE id = ?1 AND state = 'RUNNING' RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn publish_progress(&self, id: i64, owner: &str, progress: Vec<u8>) -> Result<(), StoreError> {
        sqlx::query("UPDATE jobs SET progress = ?3 WHERE id = ?1 AND owner = ?2 AND state = 'RUNNING'")
            .bind(id)
            .bind(owner)
            .bind(progress)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    pub(super) async fn save_checkpoint(&self, id: i64, owner: &str, data: &[u8]) -> Result<bool, StoreError> {
        let done = sqlx::query(
            "INSERT INTO job_checkpoints (job_id, data, saved_ms)
             SELECT ?1, ?3, ?4 WHERE EXISTS
                 (SELECT 1 FROM jobs WHERE id = ?1 AND owner = ?2 AND state = 'RUNNING')
             ON CONFLICT (job_id) DO UPDATE SET data = excluded.data, saved_ms = excluded.saved_ms",
        )
        .bind(id)
        .bind(owner)
        .bind(data)
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() > 0)
    }

    pub(super) async fn checkpoint(&self, id: i64) -> Result<Option<Vec<u8>>, StoreError> {
        let row: Option<(Vec<u8>,)> = sqlx::query_as("SELECT data FROM job_checkpoints WHERE job_id = ?1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|(d,)| d))
    }

    pub(super) async fn delete_checkpoint(&self, id: i64) -> Result<(), StoreError> {
        sqlx::query("DELETE FROM job_checkpoints WHERE job_id = ?1").bind(id).execute(&self.pool).await?;
        Ok(())
    }

    pub(super) async fn add_profile(&self, id: i64, seq: i64, profile: Vec<u8>) -> Result<(), StoreError> {
        sqlx::query("INSERT INTO job_profiles (job_id, seq, profile) VALUES (?1, ?2, ?3) ON CONFLICT DO NOTHING")
            .bind(id)
            .bind(seq)
            .bind(profile)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    pub(super) async fn profiles(&self, id: i64, from: i64) -> Result<Vec<Vec<u8>>, StoreError> {
        let rows: Vec<(Vec<u8>,)> =
            sqlx::query_as("SELECT profile FROM job_profiles WHERE job_id = ?1 AND seq >= ?2 ORDER BY seq")
                .bind(id)
                .bind(from)
                .fetch_all(&self.pool)
                .await?;
        Ok(rows.into_iter().map(|(p,)| p).collect())
    }

    pub(super) async fn report(&self, id: i64) -> Result<(Option<String>, Option<String>), StoreError> {
        let row: Option<(Option<String>, Option<String>)> = sqlx::query_as(
            "SELECT report_json, result_path FROM jobs WHERE id = ?1 AND state IN ('SUCCEEDED', 'FAILED', 'CANCELLED')",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.unwrap_or((None, None)))
    }

    pub(super) async fn runs(&self, id: i64) -> Result<Vec<RunRecord>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT job_id, attempt, owner, started_ms, ended_ms, outcome FROM runs WHERE job_id = ?1 ORDER BY id",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?)
    }
}

/// SQLITE_BUSY or SQLITE_LOCKED, in any of their extended forms: another
/// connection holds the lock, and trying again later may succeed.
fn is_busy(e: &sqlx::Error) -> bool {
    let code = e.as_database_error().and_then(|d| d.code()).and_then(|c| c.parse::<i32>().ok());
    matches!(code.map(|c| c & 0xff), Some(5 | 6))
}
