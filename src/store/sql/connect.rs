//! Connecting: the database URL, the pool, the migrations of each backend.

use super::*;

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
