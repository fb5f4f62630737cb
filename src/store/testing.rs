//! Test support for the shared backends: a uniquely named PostgreSQL database
//! and an S3 bucket per test, on servers found through environment variables.
//! Used by the unit tests and by `tests/` (so it is public), not by the service.
//!
//! - PostgreSQL: [`POSTGRES_ENV`] is the URL of a database to connect to for
//!   `CREATE DATABASE` (default [`DEFAULT_POSTGRES`]). Unset and no server
//!   answering: the test prints `SKIPPED: …` and returns. Set and no server
//!   answering: the test fails (`.ci/run` sets it, so CI really runs them).
//! - S3: [`S3_ENV`] is the endpoint of an S3-compatible server (e.g. the moto
//!   server that `.ci/run` starts). Unset: `SKIPPED: …`. Set and not answering:
//!   the test fails.
//!
//! The skip line is written straight to the process's stderr, past the test
//! harness's output capture, so that `cargo test` shows it.

use std::io::Write;
use std::time::Duration;

use sqlx::{Connection, Executor};

use super::{ObjectBlobStore, StoreError};

/// Environment variable: admin URL of the PostgreSQL server for tests.
pub const POSTGRES_ENV: &str = "RELUME_TEST_POSTGRES";
/// Tried when [`POSTGRES_ENV`] is unset (the server of the development machine).
pub const DEFAULT_POSTGRES: &str = "postgres://postgres@127.0.0.1:5432/postgres";
/// Environment variable: endpoint of the S3-compatible server for tests.
pub const S3_ENV: &str = "RELUME_TEST_S3_ENDPOINT";

/// Says that a test is skipped, visibly (not captured by the test harness).
pub fn skip(what: &str) {
    let _ = writeln!(std::io::stderr(), "SKIPPED: {what}");
}

/// A database of its own for one test, dropped (with `FORCE`) when this is dropped.
pub struct PgTestDb {
    /// URL of the test's database.
    pub url: String,
    admin: String,
    name: String,
}

impl PgTestDb {
    /// Creates `relume_test_<uuid>`; `None` (skipped) when no server answers
    /// and [`POSTGRES_ENV`] is unset. Panics when it is set and nothing answers.
    pub async fn create() -> Option<PgTestDb> {
        let (admin, required) = match std::env::var(POSTGRES_ENV) {
            Ok(v) if !v.is_empty() => (v, true),
            _ => (DEFAULT_POSTGRES.to_string(), false),
        };
        sqlx::any::install_default_drivers();
        let connected =
            tokio::time::timeout(Duration::from_secs(10), sqlx::AnyConnection::connect(&admin)).await;
        let mut conn = match connected {
            Ok(Ok(c)) => c,
            Ok(Err(e)) => return Self::absent(&admin, required, &e.to_string()),
            Err(_) => return Self::absent(&admin, required, "no answer in 10 s"),
        };
        let name = format!("relume_test_{}", uuid::Uuid::new_v4().simple());
        conn.execute(format!("CREATE DATABASE {name}").as_str())
            .await
            .unwrap_or_else(|e| panic!("CREATE DATABASE {name} on {admin}: {e}"));
        let _ = conn.close().await;
        let mut url = url::Url::parse(&admin).expect("the PostgreSQL URL parses");
        url.set_path(&name);
        Some(PgTestDb {
            url: url.to_string(),
            admin,
            name,
        })
    }

    fn absent(admin: &str, required: bool, why: &str) -> Option<PgTestDb> {
        if required {
            panic!("{POSTGRES_ENV}={admin} is set but PostgreSQL does not answer: {why}");
        }
        skip(&format!(
            "no PostgreSQL at {admin} ({why}); set {POSTGRES_ENV} to make this a failure"
        ));
        None
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

impl Drop for PgTestDb {
    fn drop(&mut self) {
        // Drop runs in async tests too: a thread of its own with its own runtime.
        let (admin, name) = (self.admin.clone(), self.name.clone());
        let dropped = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .map_err(|e| e.to_string())?;
            rt.block_on(async {
                let mut conn = sqlx::AnyConnection::connect(&admin)
                    .await
                    .map_err(|e| e.to_string())?;
                conn.execute(format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)").as_str())
                    .await
                    .map_err(|e| e.to_string())?;
                Ok::<(), String>(())
            })
        })
        .join();
        if let Ok(Err(e)) | Err(e) = dropped.map_err(|_| "panicked".to_string()) {
            let _ = writeln!(
                std::io::stderr(),
                "warning: dropping test database {}: {e}",
                self.name
            );
        }
    }
}

/// A fresh bucket on the S3 test server (moto or s3s-fs), left to the server's
/// lifetime (CI stops the server afterwards; moto keeps buckets in memory).
pub struct S3TestBucket {
    /// `http://127.0.0.1:PORT`.
    pub endpoint: String,
    pub bucket: String,
}

impl S3TestBucket {
    /// Creates `relume-test-<uuid>`; `None` (skipped) when [`S3_ENV`] is unset.
    /// Panics when it is set and the server does not answer.
    pub async fn create() -> Option<S3TestBucket> {
        let endpoint = match std::env::var(S3_ENV) {
            Ok(v) if !v.is_empty() => v.trim_end_matches('/').to_string(),
            _ => {
                skip(&format!(
                    "no S3 endpoint ({S3_ENV} is unset; .ci/run starts a moto server and sets it)"
                ));
                return None;
            }
        };
        let bucket = format!("relume-test-{}", uuid::Uuid::new_v4().simple());
        // object_store cannot create buckets; test servers accept an unsigned PUT.
        let answer = reqwest::Client::new()
            .put(format!("{endpoint}/{bucket}"))
            .timeout(Duration::from_secs(10))
            .send()
            .await
            .unwrap_or_else(|e| panic!("{S3_ENV}={endpoint} is set but the S3 server does not answer: {e}"));
        assert!(
            answer.status().is_success(),
            "creating bucket {bucket} at {endpoint}: {}",
            answer.status()
        );
        Some(S3TestBucket { endpoint, bucket })
    }

    /// `s3://<bucket>/<prefix>`.
    pub fn url(&self, prefix: &str) -> String {
        format!("s3://{}/{}", self.bucket, prefix.trim_matches('/'))
    }

    /// The object-store options of the test server (endpoint, plain HTTP,
    /// dummy credentials), as `ServeConfig::storage_options` takes them.
    pub fn options(&self) -> Vec<(String, String)> {
        [
            ("aws_endpoint", self.endpoint.as_str()),
            ("aws_allow_http", "true"),
            ("aws_access_key_id", "relume-test"),
            ("aws_secret_access_key", "relume-test"),
            ("aws_region", "us-east-1"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    /// The same as the `AWS_*` environment of a `relume` child process.
    pub fn env(&self) -> Vec<(String, String)> {
        self.options()
            .into_iter()
            .map(|(k, v)| {
                let k = if k == "aws_endpoint" {
                    "AWS_ENDPOINT_URL".to_string()
                } else {
                    k.to_uppercase()
                };
                (k, v)
            })
            .collect()
    }

    /// A blob store on `s3://<bucket>/<prefix>`.
    pub fn store(&self, prefix: &str) -> Result<ObjectBlobStore, StoreError> {
        ObjectBlobStore::from_url_with(&self.url(prefix), &self.options())
    }

    /// Every key in the bucket (with prefixes), sorted.
    pub async fn keys(&self) -> Vec<String> {
        use super::BlobStore;
        let whole = ObjectBlobStore::from_url_with(&format!("s3://{}", self.bucket), &self.options())
            .expect("the bucket URL is valid");
        let mut keys: Vec<String> = whole
            .list("")
            .await
            .expect("listing the bucket")
            .into_iter()
            .map(|b| b.key)
            .collect();
        keys.sort();
        keys
    }
}
