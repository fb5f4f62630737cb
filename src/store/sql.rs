//! [`MetaStore`] on SQL through sqlx's `Any` driver: one implementation for
//! SQLite (embedded default) and PostgreSQL.
//!
//! Queries are written once with `$n` placeholders, which both drivers accept
//! (sqlx's SQLite driver reads `$n` as the n-th argument). Columns use only types both backends
//! and the `Any` driver share: TEXT (ids are UUID text), BIGINT/INTEGER (Unix
//! milliseconds, counts), DOUBLE/REAL. The only backend-specific query is the
//! claim, which on PostgreSQL adds `FOR UPDATE SKIP LOCKED` so that several
//! processes can share one queue.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions, AnyRow};
use sqlx::{AnyPool, Row};
use uuid::Uuid;

use super::meta::{
    Claim, JobRow, JobState, MetaStore, NewJob, NewTexture, Recovery, TextureRow, TextureState,
};
use super::StoreError;

/// SQL flavour of the connected database.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dialect {
    Sqlite,
    Postgres,
}

/// The SQL metadata store.
pub struct SqlMetaStore {
    pool: AnyPool,
    dialect: Dialect,
}

const TEXTURE_COLUMNS: &str =
    "id, name, state, source_sha256, fit_key, archive_key, archive_bytes, manifest, created_at, updated_at";
const JOB_COLUMNS: &str = "id, texture_id, state, progress, stage, error_code, error_message, fit_options, \
     capture_key, attempts, claimed_by, heartbeat_at, created_at, updated_at, finished_at";

/// `sqlite://` URL of a database file (created if missing).
pub fn sqlite_url(path: &Path) -> String {
    // sqlx percent-decodes the path; escape what would end it early.
    let mut url = String::from("sqlite://");
    for c in path.to_string_lossy().chars() {
        match c {
            '%' => url.push_str("%25"),
            '?' => url.push_str("%3F"),
            '#' => url.push_str("%23"),
            c => url.push(c),
        }
    }
    url.push_str("?mode=rwc");
    url
}

impl SqlMetaStore {
    /// Connects to `url` (`sqlite://…` or `postgres://…`) and applies the
    /// migrations of that backend (`migrations/sqlite`, `migrations/postgres`).
    pub async fn connect(url: &str, max_connections: u32) -> Result<SqlMetaStore, StoreError> {
        sqlx::any::install_default_drivers();
        let dialect = if url.starts_with("sqlite:") {
            Dialect::Sqlite
        } else if url.starts_with("postgres:") || url.starts_with("postgresql:") {
            Dialect::Postgres
        } else {
            return Err(StoreError::BadUrl {
                url: redact(url),
                reason: "use sqlite://PATH or postgres://…".into(),
            });
        };
        let options = AnyConnectOptions::from_str(url).map_err(|e| StoreError::BadUrl {
            url: redact(url),
            reason: e.to_string(),
        })?;
        let mut pool = AnyPoolOptions::new()
            .max_connections(max_connections.max(1))
            .acquire_timeout(Duration::from_secs(10));
        if dialect == Dialect::Sqlite {
            // WAL lets readers proceed while a job commits; foreign keys and a
            // busy timeout are sqlx's SQLite defaults already.
            pool = pool.after_connect(|conn, _meta| {
                Box::pin(async move {
                    sqlx::query("PRAGMA journal_mode = WAL")
                        .execute(&mut *conn)
                        .await?;
                    sqlx::query("PRAGMA foreign_keys = ON")
                        .execute(&mut *conn)
                        .await?;
                    Ok(())
                })
            });
        }
        let pool = pool.connect_with(options).await?;
        match dialect {
            Dialect::Sqlite => sqlx::migrate!("./migrations/sqlite").run(&pool).await?,
            Dialect::Postgres => sqlx::migrate!("./migrations/postgres").run(&pool).await?,
        }
        Ok(SqlMetaStore { pool, dialect })
    }

    pub async fn close(&self) {
        self.pool.close().await
    }
}

/// A URL with its password replaced, for error messages and logs.
pub fn redact(url: &str) -> String {
    match url::Url::parse(url) {
        Ok(mut u) if u.password().is_some() => {
            let _ = u.set_password(Some("***"));
            u.to_string()
        }
        _ => url.to_string(),
    }
}

fn uuid_of(column: &'static str, text: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(text).map_err(|_| StoreError::BadValue {
        column,
        value: text.to_string(),
    })
}

fn texture_of(row: &AnyRow) -> Result<TextureRow, StoreError> {
    Ok(TextureRow {
        id: uuid_of("textures.id", &row.try_get::<String, _>("id")?)?,
        name: row.try_get("name")?,
        state: TextureState::parse(&row.try_get::<String, _>("state")?)?,
        source_sha256: row.try_get("source_sha256")?,
        fit_key: row.try_get("fit_key")?,
        archive_key: row.try_get("archive_key")?,
        archive_bytes: row
            .try_get::<Option<i64>, _>("archive_bytes")?
            .map(|b| b.max(0) as u64),
        manifest: row.try_get("manifest")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

fn job_of(row: &AnyRow) -> Result<JobRow, StoreError> {
    Ok(JobRow {
        id: uuid_of("jobs.id", &row.try_get::<String, _>("id")?)?,
        texture_id: uuid_of("jobs.texture_id", &row.try_get::<String, _>("texture_id")?)?,
        state: JobState::parse(&row.try_get::<String, _>("state")?)?,
        progress: row.try_get("progress")?,
        stage: row.try_get("stage")?,
        error_code: row.try_get("error_code")?,
        error_message: row.try_get("error_message")?,
        fit_options: row.try_get("fit_options")?,
        capture_key: row.try_get("capture_key")?,
        attempts: row.try_get::<i64, _>("attempts")?.clamp(0, u32::MAX as i64) as u32,
        claimed_by: row.try_get("claimed_by")?,
        heartbeat_at: row.try_get("heartbeat_at")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
        finished_at: row.try_get("finished_at")?,
    })
}

#[async_trait::async_trait]
impl MetaStore for SqlMetaStore {
    fn backend(&self) -> &'static str {
        match self.dialect {
            Dialect::Sqlite => "sqlite",
            Dialect::Postgres => "postgres",
        }
    }

    fn is_embedded(&self) -> bool {
        self.dialect == Dialect::Sqlite
    }

    async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    async fn create_texture_with_job(&self, texture: &NewTexture, job: &NewJob) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        let inserted = sqlx::query(
            "INSERT INTO textures (id, name, state, source_sha256, fit_key, created_at, updated_at) \
             VALUES ($1, $2, 'pending', $3, $4, $5, $5)",
        )
        .bind(texture.id.to_string())
        .bind(texture.name.clone())
        .bind(texture.source_sha256.clone())
        .bind(texture.fit_key.clone())
        .bind(texture.created_at)
        .execute(&mut *tx)
        .await;
        match inserted {
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                return Err(StoreError::Duplicate {
                    sha256: texture.source_sha256.clone(),
                    fit_key: texture.fit_key.clone(),
                })
            }
            other => other?,
        };
        sqlx::query(
            "INSERT INTO jobs (id, texture_id, state, progress, stage, fit_options, capture_key, attempts, \
             created_at, updated_at) VALUES ($1, $2, 'queued', 0.0, 'queued', $3, $4, 0, $5, $5)",
        )
        .bind(job.id.to_string())
        .bind(job.texture_id.to_string())
        .bind(job.fit_options.clone())
        .bind(job.capture_key.clone())
        .bind(job.created_at)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    async fn texture_by_source(&self, sha256: &str, fit_key: &str) -> Result<Option<TextureRow>, StoreError> {
        let q = format!("SELECT {TEXTURE_COLUMNS} FROM textures WHERE source_sha256 = $1 AND fit_key = $2");
        let row = sqlx::query(&q)
            .bind(sha256.to_string())
            .bind(fit_key.to_string())
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(texture_of).transpose()
    }

    async fn texture(&self, id: Uuid) -> Result<Option<TextureRow>, StoreError> {
        let q = format!("SELECT {TEXTURE_COLUMNS} FROM textures WHERE id = $1");
        let row = sqlx::query(&q)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(texture_of).transpose()
    }

    async fn list_textures(&self, before: Option<Uuid>, limit: u32) -> Result<Vec<TextureRow>, StoreError> {
        let rows = match before {
            Some(cursor) => {
                let q =
                    format!("SELECT {TEXTURE_COLUMNS} FROM textures WHERE id < $1 ORDER BY id DESC LIMIT $2");
                sqlx::query(&q)
                    .bind(cursor.to_string())
                    .bind(limit as i64)
                    .fetch_all(&self.pool)
                    .await?
            }
            None => {
                let q = format!("SELECT {TEXTURE_COLUMNS} FROM textures ORDER BY id DESC LIMIT $1");
                sqlx::query(&q).bind(limit as i64).fetch_all(&self.pool).await?
            }
        };
        rows.iter().map(texture_of).collect()
    }

    async fn textures_by_sha256(&self, sha256: &str, limit: u32) -> Result<Vec<TextureRow>, StoreError> {
        let q = format!(
            "SELECT {TEXTURE_COLUMNS} FROM textures WHERE source_sha256 = $1 ORDER BY id DESC LIMIT $2"
        );
        let rows = sqlx::query(&q)
            .bind(sha256.to_string())
            .bind(limit as i64)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(texture_of).collect()
    }

    async fn delete_texture(&self, id: Uuid) -> Result<Option<TextureRow>, StoreError> {
        let mut tx = self.pool.begin().await?;
        let q = format!("SELECT {TEXTURE_COLUMNS} FROM textures WHERE id = $1");
        let row = sqlx::query(&q)
            .bind(id.to_string())
            .fetch_optional(&mut *tx)
            .await?;
        let Some(row) = row else {
            return Ok(None);
        };
        let texture = texture_of(&row)?;
        // Jobs go explicitly too, not only by ON DELETE CASCADE, so that the
        // behaviour does not depend on the foreign-key pragma.
        sqlx::query("DELETE FROM jobs WHERE texture_id = $1")
            .bind(id.to_string())
            .execute(&mut *tx)
            .await?;
        sqlx::query("DELETE FROM textures WHERE id = $1")
            .bind(id.to_string())
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Some(texture))
    }

    async fn job(&self, id: Uuid) -> Result<Option<JobRow>, StoreError> {
        let q = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = $1");
        let row = sqlx::query(&q)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(job_of).transpose()
    }

    async fn job_of_texture(&self, texture_id: Uuid) -> Result<Option<JobRow>, StoreError> {
        let q = format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE texture_id = $1 ORDER BY created_at DESC, id DESC LIMIT 1"
        );
        let row = sqlx::query(&q)
            .bind(texture_id.to_string())
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(job_of).transpose()
    }

    async fn list_jobs(
        &self,
        state: Option<JobState>,
        before: Option<Uuid>,
        limit: u32,
    ) -> Result<Vec<JobRow>, StoreError> {
        let mut conditions = Vec::new();
        let mut n = 0;
        let mut next = || {
            n += 1;
            format!("${n}")
        };
        if state.is_some() {
            conditions.push(format!("state = {}", next()));
        }
        if before.is_some() {
            conditions.push(format!("id < {}", next()));
        }
        let filter = if conditions.is_empty() {
            String::new()
        } else {
            format!("WHERE {}", conditions.join(" AND "))
        };
        let q = format!(
            "SELECT {JOB_COLUMNS} FROM jobs {filter} ORDER BY id DESC LIMIT {}",
            next()
        );
        let mut query = sqlx::query(&q);
        if let Some(s) = state {
            query = query.bind(s.as_str().to_string());
        }
        if let Some(b) = before {
            query = query.bind(b.to_string());
        }
        let rows = query.bind(limit as i64).fetch_all(&self.pool).await?;
        rows.iter().map(job_of).collect()
    }

    async fn count_jobs(&self) -> Result<Vec<(JobState, u64)>, StoreError> {
        let rows = sqlx::query("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state")
            .fetch_all(&self.pool)
            .await?;
        rows.iter()
            .map(|r| {
                let state = JobState::parse(&r.try_get::<String, _>("state")?)?;
                Ok((state, r.try_get::<i64, _>("n")?.max(0) as u64))
            })
            .collect()
    }

    async fn claim_job(&self, worker: &str, now: i64) -> Result<Option<JobRow>, StoreError> {
        let lock = match self.dialect {
            Dialect::Postgres => " FOR UPDATE SKIP LOCKED",
            // SQLite has one writer at a time: the UPDATE is atomic as it is.
            Dialect::Sqlite => "",
        };
        let q = format!(
            "UPDATE jobs SET state = 'running', claimed_by = $1, heartbeat_at = $2, attempts = attempts + 1, \
             stage = 'starting', progress = 0.0, updated_at = $2 \
             WHERE id = (SELECT id FROM jobs WHERE state = 'queued' ORDER BY created_at, id LIMIT 1{lock}) \
             AND state = 'queued' RETURNING {JOB_COLUMNS}"
        );
        let row = sqlx::query(&q)
            .bind(worker.to_string())
            .bind(now)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(job_of).transpose()
    }

    async fn heartbeat(
        &self,
        claim: &Claim,
        stage: &str,
        progress: f64,
        now: i64,
    ) -> Result<bool, StoreError> {
        let done = sqlx::query(
            "UPDATE jobs SET stage = $1, progress = $2, heartbeat_at = $3, updated_at = $3 \
             WHERE id = $4 AND claimed_by = $5 AND attempts = $6 AND state = 'running'",
        )
        .bind(stage.to_string())
        .bind(progress.clamp(0.0, 1.0))
        .bind(now)
        .bind(claim.job.to_string())
        .bind(claim.worker.clone())
        .bind(claim.attempt as i64)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    async fn complete_job(
        &self,
        claim: &Claim,
        texture: Uuid,
        archive_key: &str,
        archive_bytes: u64,
        manifest_json: &str,
        now: i64,
    ) -> Result<bool, StoreError> {
        let mut tx = self.pool.begin().await?;
        // The job row first: on PostgreSQL its row lock orders this against a
        // concurrent recovery or claim of the same job.
        let job_done = sqlx::query(
            "UPDATE jobs SET state = 'succeeded', stage = 'done', progress = 1.0, claimed_by = NULL, \
             updated_at = $1, finished_at = $1 \
             WHERE id = $2 AND claimed_by = $3 AND attempts = $4 AND state = 'running'",
        )
        .bind(now)
        .bind(claim.job.to_string())
        .bind(claim.worker.clone())
        .bind(claim.attempt as i64)
        .execute(&mut *tx)
        .await?;
        if job_done.rows_affected() != 1 {
            return Ok(false);
        }
        let texture_done = sqlx::query(
            "UPDATE textures SET state = 'ready', archive_key = $1, archive_bytes = $2, manifest = $3, \
             updated_at = $4 WHERE id = $5 AND state = 'pending'",
        )
        .bind(archive_key.to_string())
        .bind(archive_bytes.min(i64::MAX as u64) as i64)
        .bind(manifest_json.to_string())
        .bind(now)
        .bind(texture.to_string())
        .execute(&mut *tx)
        .await?;
        if texture_done.rows_affected() != 1 {
            // Rolled back (dropped): the job stays running under its claim.
            return Ok(false);
        }
        tx.commit().await?;
        Ok(true)
    }

    async fn fail_job(&self, claim: &Claim, code: &str, message: &str, now: i64) -> Result<bool, StoreError> {
        let mut tx = self.pool.begin().await?;
        let q = format!(
            "UPDATE jobs SET state = 'failed', stage = 'failed', error_code = $1, error_message = $2, \
             claimed_by = NULL, updated_at = $3, finished_at = $3 \
             WHERE id = $4 AND claimed_by = $5 AND attempts = $6 AND state = 'running' RETURNING {JOB_COLUMNS}"
        );
        let row = sqlx::query(&q)
            .bind(code.to_string())
            .bind(message.to_string())
            .bind(now)
            .bind(claim.job.to_string())
            .bind(claim.worker.clone())
            .bind(claim.attempt as i64)
            .fetch_optional(&mut *tx)
            .await?;
        let Some(row) = row else {
            return Ok(false);
        };
        let failed = job_of(&row)?;
        sqlx::query(
            "UPDATE textures SET state = 'failed', updated_at = $1 WHERE id = $2 AND state = 'pending'",
        )
        .bind(now)
        .bind(failed.texture_id.to_string())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(true)
    }

    async fn release_job(&self, claim: &Claim, now: i64) -> Result<bool, StoreError> {
        let done = sqlx::query(
            "UPDATE jobs SET state = 'queued', stage = 'queued', progress = 0.0, claimed_by = NULL, \
             heartbeat_at = NULL, attempts = CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END, \
             updated_at = $1 WHERE id = $2 AND claimed_by = $3 AND attempts = $4 AND state = 'running'",
        )
        .bind(now)
        .bind(claim.job.to_string())
        .bind(claim.worker.clone())
        .bind(claim.attempt as i64)
        .execute(&self.pool)
        .await?;
        Ok(done.rows_affected() == 1)
    }

    async fn recover_jobs(
        &self,
        stale_before: i64,
        max_attempts: u32,
        now: i64,
    ) -> Result<Recovery, StoreError> {
        let mut tx = self.pool.begin().await?;
        let stale = "state = 'running' AND (heartbeat_at IS NULL OR heartbeat_at < $1)";
        let abandoned = sqlx::query(&format!(
            "UPDATE jobs SET state = 'failed', stage = 'failed', error_code = 'abandoned', \
             error_message = 'the worker stopped (crash or kill) on each of ' || attempts || ' attempts', \
             claimed_by = NULL, updated_at = $3, finished_at = $3 WHERE {stale} AND attempts >= $2"
        ))
        .bind(stale_before)
        .bind(max_attempts as i64)
        .bind(now)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        sqlx::query(
            "UPDATE textures SET state = 'failed', updated_at = $1 WHERE state = 'pending' AND id IN \
             (SELECT texture_id FROM jobs WHERE state = 'failed')",
        )
        .bind(now)
        .execute(&mut *tx)
        .await?;
        let requeued = sqlx::query(&format!(
            "UPDATE jobs SET state = 'queued', stage = 'queued', progress = 0.0, claimed_by = NULL, \
             heartbeat_at = NULL, updated_at = $2 WHERE {stale}"
        ))
        .bind(stale_before)
        .bind(now)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(Recovery { requeued, abandoned })
    }

    async fn live_blob_keys(&self) -> Result<Vec<String>, StoreError> {
        let rows = sqlx::query(
            "SELECT archive_key AS k FROM textures WHERE archive_key IS NOT NULL \
             UNION SELECT capture_key AS k FROM jobs WHERE state IN ('queued', 'running')",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(|r| Ok(r.try_get::<String, _>("k")?)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqlite_urls_escape_characters_that_end_the_path() {
        assert_eq!(
            sqlite_url(Path::new("/data/a b?#%/relume.db")),
            "sqlite:///data/a b%3F%23%25/relume.db?mode=rwc"
        );
    }

    #[test]
    fn redact_hides_passwords_only() {
        assert_eq!(redact("postgres://u:secret@h/db"), "postgres://u:***@h/db");
        assert_eq!(redact("sqlite:///x.db"), "sqlite:///x.db");
    }

    use crate::store::testing::PgTestDb;

    /// What keeps a test database alive: a temporary folder or a PostgreSQL database.
    #[allow(dead_code)]
    enum Guard {
        Sqlite(tempfile::TempDir),
        Postgres(PgTestDb),
    }

    impl Guard {
        /// Another connection pool on the same database (a second process).
        async fn connect(&self) -> SqlMetaStore {
            let url = match self {
                Guard::Sqlite(dir) => sqlite_url(&dir.path().join("relume.db")),
                Guard::Postgres(db) => db.url.clone(),
            };
            SqlMetaStore::connect(&url, 4).await.unwrap()
        }
    }

    async fn sqlite_store() -> (Guard, SqlMetaStore) {
        let guard = Guard::Sqlite(tempfile::tempdir().unwrap());
        let store = guard.connect().await;
        (guard, store)
    }

    /// `None` when the test is skipped (no server, and none required).
    async fn postgres_store() -> Option<(Guard, SqlMetaStore)> {
        let guard = Guard::Postgres(PgTestDb::create().await?);
        let store = guard.connect().await;
        assert_eq!(store.backend(), "postgres");
        Some((guard, store))
    }

    /// Runs each behaviour test (an `async fn(&SqlMetaStore, &Guard)`) on a
    /// fresh SQLite file (`NAME::sqlite`) and a fresh PostgreSQL database
    /// (`NAME::postgres`).
    macro_rules! on_both_backends {
        ($($name:ident),* $(,)?) => {$(
            mod $name {
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn sqlite() {
                    let (guard, store) = super::sqlite_store().await;
                    super::$name(&store, &guard).await;
                    store.close().await;
                }

                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn postgres() {
                    let Some((guard, store)) = super::postgres_store().await else {
                        return;
                    };
                    super::$name(&store, &guard).await;
                    store.close().await;
                }
            }
        )*};
    }

    fn new_pair(sha: &str, created_at: i64) -> (NewTexture, NewJob) {
        let texture = NewTexture {
            id: Uuid::now_v7(),
            name: Some(format!("t-{sha}")),
            source_sha256: sha.to_string(),
            fit_key: "bits=8".to_string(),
            created_at,
        };
        let job = NewJob {
            id: Uuid::now_v7(),
            texture_id: texture.id,
            fit_options: "{}".to_string(),
            capture_key: format!("captures/{}", texture.id),
            created_at,
        };
        (texture, job)
    }

    async fn texture_and_job_rows_round_trip_and_dedupe(store: &SqlMetaStore, _guard: &Guard) {
        let (t, j) = new_pair("aa", 1000);
        store.create_texture_with_job(&t, &j).await.unwrap();
        let row = store.texture(t.id).await.unwrap().unwrap();
        assert_eq!(row.state, TextureState::Pending);
        assert_eq!(row.name.as_deref(), Some("t-aa"));
        assert_eq!(
            (row.archive_key, row.archive_bytes, row.manifest),
            (None, None, None)
        );
        assert_eq!(row.created_at, 1000);
        let job = store.job(j.id).await.unwrap().unwrap();
        assert_eq!(
            (job.state, job.attempts, job.texture_id),
            (JobState::Queued, 0, t.id)
        );
        assert_eq!(store.job_of_texture(t.id).await.unwrap().unwrap().id, j.id);
        assert_eq!(
            store.texture_by_source("aa", "bits=8").await.unwrap().unwrap().id,
            t.id
        );
        assert!(store.texture_by_source("aa", "bits=16").await.unwrap().is_none());

        // Same source and options: refused, and nothing of the second pair lands.
        let (mut t2, mut j2) = new_pair("aa", 2000);
        t2.name = None;
        j2.texture_id = t2.id;
        assert!(matches!(
            store.create_texture_with_job(&t2, &j2).await,
            Err(StoreError::Duplicate { .. })
        ));
        assert!(store.texture(t2.id).await.unwrap().is_none());
        assert!(store.job(j2.id).await.unwrap().is_none());
        assert!(store.texture(Uuid::now_v7()).await.unwrap().is_none());
    }

    async fn claim_complete_and_the_claim_guard(store: &SqlMetaStore, _guard: &Guard) {
        let (t1, j1) = new_pair("one", 1);
        let (t2, j2) = new_pair("two", 2);
        store.create_texture_with_job(&t1, &j1).await.unwrap();
        store.create_texture_with_job(&t2, &j2).await.unwrap();

        // Oldest first, one claimant each.
        let c1 = store.claim_job("w1", 10).await.unwrap().unwrap();
        assert_eq!((c1.id, c1.state, c1.attempts), (j1.id, JobState::Running, 1));
        assert_eq!(
            (c1.claimed_by.as_deref(), c1.heartbeat_at),
            (Some("w1"), Some(10))
        );
        let c2 = store.claim_job("w2", 11).await.unwrap().unwrap();
        assert_eq!(c2.id, j2.id);
        assert!(store.claim_job("w3", 12).await.unwrap().is_none());

        let w1 = Claim::of(&c1, "w1");
        let w2 = Claim::of(&c2, "w2");
        assert!(store.heartbeat(&w1, "fit", 0.5, 20).await.unwrap());
        assert!(
            !store
                .heartbeat(
                    &Claim {
                        job: j1.id,
                        ..w2.clone()
                    },
                    "fit",
                    0.9,
                    20
                )
                .await
                .unwrap(),
            "not w2's job"
        );
        let job = store.job(j1.id).await.unwrap().unwrap();
        assert_eq!(
            (job.stage.as_str(), job.progress, job.heartbeat_at),
            ("fit", 0.5, Some(20))
        );

        assert!(!store
            .complete_job(
                &Claim {
                    job: j1.id,
                    ..w2.clone()
                },
                t1.id,
                "k",
                5,
                "{}",
                30
            )
            .await
            .unwrap());
        assert!(store
            .complete_job(&w1, t1.id, "textures/x", 5, "{\"a\":1}", 30)
            .await
            .unwrap());
        let tex = store.texture(t1.id).await.unwrap().unwrap();
        assert_eq!(tex.state, TextureState::Ready);
        assert_eq!(
            (tex.archive_key.as_deref(), tex.archive_bytes),
            (Some("textures/x"), Some(5))
        );
        assert_eq!(tex.manifest.as_deref(), Some("{\"a\":1}"));
        let job = store.job(j1.id).await.unwrap().unwrap();
        assert_eq!(
            (job.state, job.progress, job.finished_at),
            (JobState::Succeeded, 1.0, Some(30))
        );
        assert!(
            !store.heartbeat(&w1, "late", 0.1, 40).await.unwrap(),
            "finished jobs take no writes"
        );

        assert!(store.fail_job(&w2, "bad_capture", "no", 31).await.unwrap());
        let job = store.job(j2.id).await.unwrap().unwrap();
        assert_eq!(
            (job.state, job.error_code.as_deref()),
            (JobState::Failed, Some("bad_capture"))
        );
        assert_eq!(
            store.texture(t2.id).await.unwrap().unwrap().state,
            TextureState::Failed
        );

        let mut counts = store.count_jobs().await.unwrap();
        counts.sort_by_key(|c| c.0.as_str());
        assert_eq!(counts, vec![(JobState::Failed, 1), (JobState::Succeeded, 1)]);
        assert_eq!(
            store.live_blob_keys().await.unwrap(),
            vec!["textures/x".to_string()]
        );
    }

    async fn release_and_recovery_requeue_or_abandon(store: &SqlMetaStore, _guard: &Guard) {
        let (t, j) = new_pair("r", 1);
        store.create_texture_with_job(&t, &j).await.unwrap();

        // A graceful release does not use up an attempt.
        let c = store.claim_job("w", 10).await.unwrap().unwrap();
        assert!(store.release_job(&Claim::of(&c, "w"), 11).await.unwrap());
        let job = store.job(j.id).await.unwrap().unwrap();
        assert_eq!(
            (job.state, job.attempts, job.claimed_by),
            (JobState::Queued, 0, None)
        );

        // Crashes: a fresh heartbeat is not stale; an old one is re-queued
        // until the attempts are used up, then the job is abandoned.
        for attempt in 1..=2u32 {
            let c = store.claim_job("w", 100).await.unwrap().unwrap();
            assert_eq!(c.attempts, attempt);
            assert_eq!(
                store.recover_jobs(100, 2, 150).await.unwrap(),
                Recovery::default()
            );
            let r = store.recover_jobs(101, 2, 150).await.unwrap();
            if attempt < 2 {
                assert_eq!(
                    r,
                    Recovery {
                        requeued: 1,
                        abandoned: 0
                    }
                );
                assert_eq!(store.job(j.id).await.unwrap().unwrap().state, JobState::Queued);
                // The dead worker's late writes are refused.
                assert!(!store
                    .heartbeat(&Claim::of(&c, "w"), "fit", 0.9, 160)
                    .await
                    .unwrap());
            } else {
                assert_eq!(
                    r,
                    Recovery {
                        requeued: 0,
                        abandoned: 1
                    }
                );
            }
        }
        let job = store.job(j.id).await.unwrap().unwrap();
        assert_eq!(
            (job.state, job.error_code.as_deref()),
            (JobState::Failed, Some("abandoned"))
        );
        assert!(job.error_message.unwrap().contains("2 attempts"));
        assert_eq!(
            store.texture(t.id).await.unwrap().unwrap().state,
            TextureState::Failed
        );
        assert!(store.live_blob_keys().await.unwrap().is_empty());
    }

    async fn listing_pages_newest_first_and_delete_removes_jobs(store: &SqlMetaStore, _guard: &Guard) {
        let mut ids = Vec::new();
        for i in 0..5 {
            let (t, j) = new_pair(&format!("s{i}"), i);
            store.create_texture_with_job(&t, &j).await.unwrap();
            ids.push((t.id, j.id));
        }
        let page1 = store.list_textures(None, 2).await.unwrap();
        assert_eq!(
            page1.iter().map(|t| t.id).collect::<Vec<_>>(),
            vec![ids[4].0, ids[3].0]
        );
        let page2 = store.list_textures(Some(page1[1].id), 2).await.unwrap();
        assert_eq!(
            page2.iter().map(|t| t.id).collect::<Vec<_>>(),
            vec![ids[2].0, ids[1].0]
        );
        let page3 = store.list_textures(Some(page2[1].id), 2).await.unwrap();
        assert_eq!(page3.iter().map(|t| t.id).collect::<Vec<_>>(), vec![ids[0].0]);

        let deleted = store.delete_texture(ids[2].0).await.unwrap().unwrap();
        assert_eq!(deleted.id, ids[2].0);
        assert!(store.texture(ids[2].0).await.unwrap().is_none());
        assert!(store.job(ids[2].1).await.unwrap().is_none());
        assert!(store.delete_texture(ids[2].0).await.unwrap().is_none());
        assert_eq!(store.list_textures(None, 10).await.unwrap().len(), 4);
    }

    async fn jobs_list_by_state_in_pages_and_textures_by_hash(store: &SqlMetaStore, _guard: &Guard) {
        let mut ids = Vec::new();
        for i in 0..5 {
            let (t, j) = new_pair(&format!("h{i}"), i);
            store.create_texture_with_job(&t, &j).await.unwrap();
            ids.push((t.id, j.id));
        }
        let running = store.claim_job("w", 10).await.unwrap().unwrap();
        assert_eq!(running.id, ids[0].1);
        let all = store.list_jobs(None, None, 10).await.unwrap();
        assert_eq!(
            all.iter().map(|j| j.id).collect::<Vec<_>>(),
            ids.iter().rev().map(|p| p.1).collect::<Vec<_>>()
        );
        let queued = store.list_jobs(Some(JobState::Queued), None, 2).await.unwrap();
        assert_eq!(
            queued.iter().map(|j| j.id).collect::<Vec<_>>(),
            vec![ids[4].1, ids[3].1]
        );
        let rest = store
            .list_jobs(Some(JobState::Queued), Some(queued[1].id), 10)
            .await
            .unwrap();
        assert_eq!(
            rest.iter().map(|j| j.id).collect::<Vec<_>>(),
            vec![ids[2].1, ids[1].1]
        );
        let only_running = store.list_jobs(Some(JobState::Running), None, 10).await.unwrap();
        assert_eq!(
            only_running.iter().map(|j| j.id).collect::<Vec<_>>(),
            vec![ids[0].1]
        );
        assert!(store
            .list_jobs(Some(JobState::Failed), None, 10)
            .await
            .unwrap()
            .is_empty());

        let by_hash = store.textures_by_sha256("h3", 10).await.unwrap();
        assert_eq!(by_hash.iter().map(|t| t.id).collect::<Vec<_>>(), vec![ids[3].0]);
        assert!(store.textures_by_sha256("nope", 10).await.unwrap().is_empty());
    }

    async fn the_queue_is_fifo_by_created_time_not_by_insertion(store: &SqlMetaStore, _guard: &Guard) {
        // Inserted newest first: the claim still takes the oldest.
        let (late_t, late_j) = new_pair("late", 300);
        let (mid_t, mid_j) = new_pair("mid", 200);
        let (early_t, early_j) = new_pair("early", 100);
        for (t, j) in [(&late_t, &late_j), (&mid_t, &mid_j), (&early_t, &early_j)] {
            store.create_texture_with_job(t, j).await.unwrap();
        }
        let order: Vec<Uuid> = [
            store.claim_job("w", 400).await.unwrap().unwrap().id,
            store.claim_job("w", 401).await.unwrap().unwrap().id,
            store.claim_job("w", 402).await.unwrap().unwrap().id,
        ]
        .to_vec();
        assert_eq!(order, vec![early_j.id, mid_j.id, late_j.id]);
    }

    async fn a_late_attempt_cannot_commit_after_its_job_was_requeued(store: &SqlMetaStore, _guard: &Guard) {
        let (t, j) = new_pair("late", 1);
        store.create_texture_with_job(&t, &j).await.unwrap();
        // The same worker name twice: only the attempt tells the claims apart.
        let first = Claim::of(&store.claim_job("w", 10).await.unwrap().unwrap(), "w");
        assert_eq!(store.recover_jobs(11, 5, 20).await.unwrap().requeued, 1);
        let second = Claim::of(&store.claim_job("w", 30).await.unwrap().unwrap(), "w");
        assert_eq!((first.attempt, second.attempt), (1, 2));
        assert!(!store.heartbeat(&first, "fit", 0.5, 31).await.unwrap());
        assert!(!store.fail_job(&first, "x", "late", 32).await.unwrap());
        assert!(!store.release_job(&first, 32).await.unwrap());
        assert!(!store
            .complete_job(&first, t.id, "textures/first", 1, "{}", 33)
            .await
            .unwrap());
        let tex = store.texture(t.id).await.unwrap().unwrap();
        assert_eq!((tex.state, tex.archive_key), (TextureState::Pending, None));
        assert!(store
            .complete_job(&second, t.id, "textures/second", 2, "{}", 34)
            .await
            .unwrap());
        assert!(
            !store
                .complete_job(&second, t.id, "textures/again", 3, "{}", 35)
                .await
                .unwrap(),
            "committed once"
        );
        let tex = store.texture(t.id).await.unwrap().unwrap();
        assert_eq!(
            (tex.state, tex.archive_key.as_deref(), tex.archive_bytes),
            (TextureState::Ready, Some("textures/second"), Some(2))
        );
        let job = store.job(j.id).await.unwrap().unwrap();
        assert_eq!(
            (job.state, job.attempts, job.claimed_by),
            (JobState::Succeeded, 2, None)
        );
    }

    async fn racing_claimants_take_each_job_once(store: &SqlMetaStore, guard: &Guard) {
        const JOBS: usize = 24;
        let mut all = Vec::new();
        for i in 0..JOBS {
            let (t, j) = new_pair(&format!("race{i}"), i as i64);
            store.create_texture_with_job(&t, &j).await.unwrap();
            all.push(j.id);
        }
        // Two "processes" (pools), four claimants each, all at once.
        let other = std::sync::Arc::new(guard.connect().await);
        let mine = std::sync::Arc::new(guard.connect().await);
        let mut tasks = Vec::new();
        for n in 0..8 {
            let pool = if n % 2 == 0 { other.clone() } else { mine.clone() };
            tasks.push(tokio::spawn(async move {
                let worker = format!("w{n}");
                let mut got = Vec::new();
                while let Some(job) = pool.claim_job(&worker, 100).await.unwrap() {
                    got.push(Claim::of(&job, &worker));
                }
                got
            }));
        }
        let mut claims = Vec::new();
        for t in tasks {
            claims.extend(t.await.unwrap());
        }
        let mut ids: Vec<Uuid> = claims.iter().map(|c| c.job).collect();
        ids.sort();
        let mut expected = all.clone();
        expected.sort();
        assert_eq!(ids, expected, "every job claimed exactly once");
        assert!(claims.iter().all(|c| c.attempt == 1));

        // Each claimant completes while a reaper, believing every worker dead,
        // re-queues running jobs and a rival claims them: per job exactly one
        // of the two commits lands.
        let mut races = Vec::new();
        for claim in claims {
            let (a, b) = (mine.clone(), other.clone());
            races.push(tokio::spawn(async move {
                let job = a.job(claim.job).await.unwrap().unwrap();
                let key = format!("textures/{}-1", claim.job);
                let commit = {
                    let (a, claim, key) = (a.clone(), claim.clone(), key.clone());
                    tokio::spawn(async move {
                        a.complete_job(&claim, job.texture_id, &key, 1, "{}", 200)
                            .await
                            .unwrap()
                    })
                };
                let rival = tokio::spawn(async move {
                    b.recover_jobs(i64::MAX, 1000, 200).await.unwrap();
                    // Whatever is queued now: it may be another race's job.
                    let next = b.claim_job("rival", 201).await.unwrap()?;
                    let key = format!("textures/{}-{}", next.id, next.attempts);
                    let won = b
                        .complete_job(&Claim::of(&next, "rival"), next.texture_id, &key, 2, "{}", 202)
                        .await
                        .unwrap();
                    Some((next.id, won))
                });
                (claim.job, commit.await.unwrap(), rival.await.unwrap())
            }));
        }
        let mut wins = std::collections::HashMap::<Uuid, u32>::new();
        for r in races {
            let (job, first_won, rival) = r.await.unwrap();
            *wins.entry(job).or_default() += first_won as u32;
            if let Some((job, true)) = rival {
                *wins.entry(job).or_default() += 1;
            }
        }
        // Jobs a rival re-queued and nobody claimed again are queued; claim and
        // finish them, so that every job ends with exactly one commit.
        while let Some(job) = store.claim_job("last", 300).await.unwrap() {
            let key = format!("textures/{}-{}", job.id, job.attempts);
            assert!(store
                .complete_job(&Claim::of(&job, "last"), job.texture_id, &key, 3, "{}", 301)
                .await
                .unwrap());
            *wins.entry(job.id).or_default() += 1;
        }
        for id in &all {
            assert_eq!(wins.get(id).copied(), Some(1), "job {id}: one commit");
            let job = store.job(*id).await.unwrap().unwrap();
            assert_eq!(job.state, JobState::Succeeded);
            let tex = store.texture(job.texture_id).await.unwrap().unwrap();
            assert_eq!(tex.state, TextureState::Ready);
            assert_eq!(
                tex.archive_key,
                Some(format!("textures/{id}-{}", job.attempts)),
                "the texture holds the archive of the attempt that won"
            );
        }
        other.close().await;
        mine.close().await;
    }

    async fn a_reopened_database_keeps_its_rows(store: &SqlMetaStore, guard: &Guard) {
        let (t, j) = new_pair("keep", 1);
        store.create_texture_with_job(&t, &j).await.unwrap();
        // Another pool: migrations are not re-applied, the rows are there.
        let again = guard.connect().await;
        assert_eq!(again.texture(t.id).await.unwrap().unwrap().source_sha256, "keep");
        assert!(again.ping().await.is_ok());
        again.close().await;
    }

    on_both_backends!(
        texture_and_job_rows_round_trip_and_dedupe,
        claim_complete_and_the_claim_guard,
        release_and_recovery_requeue_or_abandon,
        listing_pages_newest_first_and_delete_removes_jobs,
        jobs_list_by_state_in_pages_and_textures_by_hash,
        the_queue_is_fifo_by_created_time_not_by_insertion,
        a_late_attempt_cannot_commit_after_its_job_was_requeued,
        racing_claimants_take_each_job_once,
        a_reopened_database_keeps_its_rows,
    );

    #[tokio::test]
    async fn a_reopened_sqlite_file_keeps_its_rows() {
        let dir = tempfile::tempdir().unwrap();
        let url = sqlite_url(&dir.path().join("relume.db"));
        let (t, j) = new_pair("keep", 1);
        {
            let store = SqlMetaStore::connect(&url, 2).await.unwrap();
            store.create_texture_with_job(&t, &j).await.unwrap();
            store.close().await;
        }
        let store = SqlMetaStore::connect(&url, 2).await.unwrap();
        assert_eq!(store.texture(t.id).await.unwrap().unwrap().source_sha256, "keep");
        assert!(store.ping().await.is_ok());
    }

    #[tokio::test]
    async fn bad_database_urls_are_refused() {
        assert!(matches!(
            SqlMetaStore::connect("mysql://x/y", 1).await,
            Err(StoreError::BadUrl { .. })
        ));
    }
}
