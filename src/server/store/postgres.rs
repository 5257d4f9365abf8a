//! The PostgreSQL backend: one queue shared by any number of `mpflow serve`
//! processes on any machines.
//!
//! * **Claims** lock the chosen row with `FOR UPDATE SKIP LOCKED`, so
//!   concurrent claimers each take a different job without waiting on one
//!   another.
//! * **Time** is the database's clock (`mpflow_now_ms()`, from
//!   `migrations/postgres`): leases are set and compared on one clock, so the
//!   servers' clocks may disagree.
//! * **Submissions** take a transaction-scoped advisory lock before counting
//!   the queue, so concurrent submissions on several servers cannot overfill it.
//! * **TLS**: the URL's `sslmode` (and `sslrootcert`) are honoured, through
//!   sqlx's rustls support.

use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions};
use sqlx::ConnectOptions as _;

use super::{record, records, sql, Held, JobRecord, NewJob, Recovered, Row, RunRecord, StoreError, JOB_COLUMNS};

/// The advisory lock key that serializes submissions (any constant; "mpflow" in ASCII).
const SUBMIT_LOCK: i64 = 0x6d70_666c_6f77;

/// A job store in a PostgreSQL database.
#[derive(Clone, Debug)]
pub struct Postgres {
    pool: PgPool,
}

impl Postgres {
    /// Connects to `url` and applies `migrations/postgres`.
    pub async fn open(url: &str) -> Result<Postgres, StoreError> {
        let options: PgConnectOptions = url.parse()?;
        let pool = PgPoolOptions::new().max_connections(8).connect_with(options).await?;
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        Ok(Postgres { pool })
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
        let mut tx = self.pool.begin().await?;
        sqlx::query("SELECT pg_advisory_xact_lock($1)").bind(SUBMIT_LOCK).execute(&mut *tx).await?;
        let row: Option<Row> = sqlx::query_as(sql(format!(
            "INSERT INTO jobs (case_name, source, overrides, scene_toml, priority, idempotency_key,
                               planned_steps, planned_peak, created_ms)
             SELECT $1, $2, $3, $4, $5, $6, $7, $8, mpflow_now_ms()
             WHERE (SELECT count(*) FROM jobs WHERE state = 'QUEUED') < $9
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
        .bind(limit)
        .fetch_optional(&mut *tx)
        .await?;
        tx.commit().await?;
        record(row)
    }

    pub(super) async fn by_key(&self, key: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!("SELECT {JOB_COLUMNS} FROM jobs WHERE idempotency_key = $1")))
            .bind(key)
            .fetch_optional(&self.pool)
            .await?;
        record(row)
    }

    pub(super) async fn get(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1")))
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
             WHERE ($1::text IS NULL OR state = $1) AND ($2::bigint IS NULL OR id < $2)
             ORDER BY id DESC LIMIT $3"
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
            sqlx::query_as("SELECT count(*) FROM jobs WHERE state = $1").bind(state).fetch_one(&self.pool).await?;
        Ok(n as u64)
    }

    pub(super) async fn claim(&self, owner: &str, lease_ms: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET state = 'RUNNING', attempts = attempts + 1, started_ms = mpflow_now_ms(),
                             owner = $1, lease_until_ms = mpflow_now_ms() + $2, progress = NULL
             WHERE id = (SELECT id FROM jobs WHERE state = 'QUEUED' ORDER BY priority DESC, id
                         FOR UPDATE SKIP LOCKED LIMIT 1)
               AND state = 'QUEUED'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(owner)
        .bind(lease_ms)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn heartbeat(&self, owner: &str, lease_ms: i64) -> Result<Vec<Held>, StoreError> {
        let mut held: Vec<Held> = sqlx::query_as(
            "UPDATE jobs SET lease_until_ms = mpflow_now_ms() + $2 WHERE owner = $1 AND state = 'RUNNING'
             RETURNING id, cancel_requested",
        )
        .bind(owner)
        .bind(lease_ms)
        .fetch_all(&self.pool)
        .await?;
        held.sort_by_key(|h| h.id);
        Ok(held)
    }

    /// Fails, then re-queues, the RUNNING jobs that `cond` (over `$2`) selects;
    /// `$1` is the attempt limit.
    async fn release(&self, cond: &str, max_attempts: i64, value: Option<&str>) -> Result<Recovered, StoreError> {
        let failed = sqlx::query(sql(format!(
            "UPDATE jobs SET state = 'FAILED', finished_ms = mpflow_now_ms(), lease_until_ms = NULL,
                             progress = NULL,
                 error = 'the server stopped during the run ' || attempts || ' times (at most ' || $1::bigint || ' attempts)'
             WHERE state = 'RUNNING' AND {cond} AND attempts >= $1::bigint"
        )))
        .bind(max_attempts)
        .bind(value)
        .execute(&self.pool)
        .await?
        .rows_affected();
        let requeued = sqlx::query(sql(format!(
            "UPDATE jobs SET state = 'QUEUED', started_ms = NULL, owner = NULL, lease_until_ms = NULL,
                             progress = NULL
             WHERE state = 'RUNNING' AND {cond} AND attempts < $1::bigint"
        )))
        .bind(max_attempts)
        .bind(value)
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok(Recovered { requeued, failed })
    }

    pub(super) async fn reap(&self, max_attempts: i64) -> Result<Recovered, StoreError> {
        let cond = "($2::text IS NULL) AND (lease_until_ms IS NULL OR lease_until_ms < mpflow_now_ms())";
        self.release(cond, max_attempts, None).await
    }

    pub(super) async fn release_owned(&self, owner: &str, max_attempts: i64) -> Result<Recovered, StoreError> {
        self.release("owner = $2::text", max_attempts, Some(owner)).await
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
            "UPDATE jobs SET state = $3, error = $4, report_json = $5, finished_ms = mpflow_now_ms(),
                             lease_until_ms = NULL, progress = NULL
             WHERE id = $1 AND owner = $2 AND state = 'RUNNING'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .bind(owner)
        .bind(state)
        .bind(error)
        .bind(report_json)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn requeue(&self, id: i64, owner: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET state = 'QUEUED', attempts = GREATEST(attempts - 1, 0), started_ms = NULL,
                             owner = NULL, lease_until_ms = NULL, progress = NULL
             WHERE id = $1 AND owner = $2 AND state = 'RUNNING'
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
            "UPDATE jobs SET state = 'CANCELLED', error = 'cancelled before it started',
                             finished_ms = mpflow_now_ms()
             WHERE id = $1 AND state = 'QUEUED'
             RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn request_cancel(&self, id: i64) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query_as(sql(format!(
            "UPDATE jobs SET cancel_requested = TRUE WHERE id = $1 AND state = 'RUNNING' RETURNING {JOB_COLUMNS}"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        record(row)
    }

    pub(super) async fn publish_progress(&self, id: i64, owner: &str, progress: Vec<u8>) -> Result<(), StoreError> {
        sqlx::query("UPDATE jobs SET progress = $3 WHERE id = $1 AND owner = $2 AND state = 'RUNNING'")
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
             SELECT $1, $3, mpflow_now_ms() WHERE EXISTS
                 (SELECT 1 FROM jobs WHERE id = $1 AND owner = $2 AND state = 'RUNNING')
             ON CONFLICT (job_id) DO UPDATE SET data = EXCLUDED.data, saved_ms = EXCLUDED.saved_ms",
        )
        .bind(id)
        .bind(owner)
        .bind(data)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() > 0)
    }

    pub(super) async fn checkpoint(&self, id: i64) -> Result<Option<Vec<u8>>, StoreError> {
        let row: Option<(Vec<u8>,)> = sqlx::query_as("SELECT data FROM job_checkpoints WHERE job_id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|(d,)| d))
    }

    pub(super) async fn delete_checkpoint(&self, id: i64) -> Result<(), StoreError> {
        sqlx::query("DELETE FROM job_checkpoints WHERE job_id = $1").bind(id).execute(&self.pool).await?;
        Ok(())
    }

    pub(super) async fn add_profile(&self, id: i64, seq: i64, profile: Vec<u8>) -> Result<(), StoreError> {
        sqlx::query("INSERT INTO job_profiles (job_id, seq, profile) VALUES ($1, $2, $3) ON CONFLICT DO NOTHING")
            .bind(id)
            .bind(seq)
            .bind(profile)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    pub(super) async fn profiles(&self, id: i64, from: i64) -> Result<Vec<Vec<u8>>, StoreError> {
        let rows: Vec<(Vec<u8>,)> =
            sqlx::query_as("SELECT profile FROM job_profiles WHERE job_id = $1 AND seq >= $2 ORDER BY seq")
                .bind(id)
                .bind(from)
                .fetch_all(&self.pool)
                .await?;
        Ok(rows.into_iter().map(|(p,)| p).collect())
    }

    pub(super) async fn report(&self, id: i64) -> Result<(Option<String>, Option<String>), StoreError> {
        let row: Option<(Option<String>, Option<String>)> = sqlx::query_as(
            "SELECT report_json, result_path FROM jobs WHERE id = $1 AND state IN ('SUCCEEDED', 'FAILED', 'CANCELLED')",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.unwrap_or((None, None)))
    }

    pub(super) async fn runs(&self, id: i64) -> Result<Vec<RunRecord>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT job_id, attempt, owner, started_ms, ended_ms, outcome FROM runs WHERE job_id = $1 ORDER BY id",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?)
    }
}

/// Creates a database with a fresh random name on the server of `base` (a
/// `postgres://` URL) and returns its URL: each test gets its own, so tests
/// run in parallel. For tests; needs the right to `CREATE DATABASE`.
pub async fn create_test_database(base: &str) -> Result<String, StoreError> {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_nanos());
    h.write_u32(std::process::id());
    let name = format!("mpflow_test_{:016x}", h.finish());
    let mut conn = base.parse::<PgConnectOptions>()?.connect().await?;
    sqlx::query(sql(format!("CREATE DATABASE {name}"))).execute(&mut conn).await?;
    Ok(with_database(base, &name))
}

/// `url` with its database name replaced by `name`.
pub fn with_database(url: &str, name: &str) -> String {
    let (head, query) = match url.find('?') {
        Some(q) => (&url[..q], &url[q..]),
        None => (url, ""),
    };
    let authority_start = head.find("://").map_or(0, |i| i + 3);
    let path_start = head[authority_start..].find('/').map_or(head.len(), |i| authority_start + i);
    format!("{}/{name}{query}", &head[..path_start])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn database_name_is_replaced() {
        assert_eq!(with_database("postgres://u@h:5/postgres", "x"), "postgres://u@h:5/x");
        assert_eq!(with_database("postgres://u@h:5", "x"), "postgres://u@h:5/x");
        assert_eq!(with_database("postgres://u@h/db?sslmode=require", "x"), "postgres://u@h/x?sslmode=require");
    }
}
