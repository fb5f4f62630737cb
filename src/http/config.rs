//! Configuration of `relume serve`, with documented defaults. The command line
//! (clap, in `main.rs`) fills a [`ServeConfig`]; everything has a default so
//! `relume serve` runs with nothing installed (SQLite and a local folder).
//! The table of defaults is in `src/http/README.md`.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::jobs::{JobsConfig, QueueSettings, UploadLimits};
pub use crate::store::Visibility;

pub use crate::relit::RelightLimits;

/// Byte budgets of the in-memory caches.
#[derive(Clone, Debug, PartialEq)]
pub struct CacheSizes {
    /// Archive indexes (manifest and tile directory), per texture.
    pub index_bytes: u64,
    /// Compressed tile payloads served by the tile route.
    pub tile_bytes: u64,
    /// Decoded tile cores (8-bit planes kept as 8-bit) used by every relit response.
    pub decoded_bytes: u64,
    /// Encoded relit responses.
    pub relit_bytes: u64,
    /// Spare core buffers, already touched, that tiles decoded for the first
    /// time are decoded into (`relit::SparePlanes`): 4 MiB holds six 8-bit
    /// 256² cores. 0 turns them off.
    pub spare_bytes: u64,
}

impl Default for CacheSizes {
    fn default() -> Self {
        CacheSizes {
            index_bytes: 32 << 20,
            tile_bytes: 128 << 20,
            decoded_bytes: 256 << 20,
            relit_bytes: 128 << 20,
            spare_bytes: 4 << 20,
        }
    }
}

/// A per-client request budget: `per_second` on average, bursts of `burst`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RateLimit {
    pub per_second: u32,
    pub burst: u32,
}

/// Everything `relume serve` needs.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// Address to listen on.
    pub bind: SocketAddr,
    /// Data folder: `relume.db` (embedded database) and, by default, the blobs.
    pub data_dir: PathBuf,
    /// `sqlite://…` or `postgres://…`; default `sqlite://<data>/relume.db` (env RELUME_DATABASE_URL).
    pub database_url: Option<String>,
    /// `file:///…`, `s3://bucket/prefix` or `memory://`; default the data folder (env RELUME_STORAGE_URL).
    pub storage_url: Option<String>,
    /// Object-store options for `storage_url` by `object_store`'s names
    /// (`aws_endpoint`, `aws_allow_http`, `aws_access_key_id`, …); they override
    /// the `AWS_*` environment variables, which apply as well. Empty by default.
    pub storage_options: Vec<(String, String)>,
    /// Connections in the database pool.
    pub database_connections: u32,
    /// Run no fit workers in this process (an API-only node).
    pub no_worker: bool,
    /// A bearer token with the `admin` scope (env RELUME_TOKEN); scoped tokens
    /// are in the database (`relume token`).
    pub token: Option<String>,
    /// Key of signed links (env RELUME_SECRET, at least 16 characters); unset:
    /// `<data>/secret`, generated at the first start. Replicas must share it.
    pub secret: Option<String>,
    /// Visibility of an upload that names none (`visibility=`).
    pub default_visibility: Visibility,
    /// Origins allowed by CORS; empty: no CORS headers; `*`: any origin.
    pub cors_origins: Vec<String>,
    /// Upload limits (also passed to the capture reader).
    pub limits: UploadLimits,
    /// Job queue: worker concurrency, queue limit, attempts, heartbeats.
    pub queue: QueueSettings,
    pub relight: RelightLimits,
    pub cache: CacheSizes,
    /// Threads for decoding, relighting and encoding (the blocking pool's permits).
    pub cpu_threads: usize,
    /// CPU tasks allowed to wait for a thread; beyond, requests get 503 `overloaded`.
    pub cpu_queue: usize,
    /// Seconds clients are told to wait (`Retry-After`) when overloaded.
    pub retry_after_secs: u64,
    /// Job event streams (SSE) open at once; beyond, 429 `too_many_streams`.
    pub max_event_streams: usize,
    /// An event stream with no change for this long is closed.
    pub event_idle: Duration,
    /// Per-client request rate limit (by token, else by IP); `None`: off.
    pub rate_limit: Option<RateLimit>,
    /// How long shutdown waits for in-flight requests and running fits.
    pub shutdown_grace: Duration,
}

impl Default for ServeConfig {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        ServeConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: PathBuf::from("storage"),
            database_url: None,
            storage_url: None,
            storage_options: Vec::new(),
            database_connections: 8,
            no_worker: false,
            token: None,
            secret: None,
            default_visibility: Visibility::Public,
            cors_origins: Vec::new(),
            limits: UploadLimits::default(),
            queue: QueueSettings::default(),
            relight: RelightLimits::default(),
            cache: CacheSizes::default(),
            cpu_threads: cores,
            cpu_queue: 64,
            retry_after_secs: 1,
            max_event_streams: 256,
            event_idle: Duration::from_secs(300),
            rate_limit: None,
            shutdown_grace: Duration::from_secs(30),
        }
    }
}

impl ServeConfig {
    /// Defaults with another data folder.
    pub fn with_data_dir(data_dir: impl AsRef<Path>) -> ServeConfig {
        ServeConfig {
            data_dir: data_dir.as_ref().to_path_buf(),
            ..ServeConfig::default()
        }
    }

    /// Fills `token`, `secret`, `database_url` and `storage_url` from
    /// RELUME_TOKEN, RELUME_SECRET, RELUME_DATABASE_URL and RELUME_STORAGE_URL
    /// where they are unset (for callers that do not read the environment
    /// through clap).
    pub fn with_env(mut self) -> ServeConfig {
        let var = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
        self.token = self.token.or_else(|| var("RELUME_TOKEN"));
        self.secret = self.secret.or_else(|| var("RELUME_SECRET"));
        self.database_url = self.database_url.or_else(|| var("RELUME_DATABASE_URL"));
        self.storage_url = self.storage_url.or_else(|| var("RELUME_STORAGE_URL"));
        self
    }

    /// The database URL in effect.
    pub fn database_url(&self) -> String {
        self.database_url
            .clone()
            .unwrap_or_else(|| crate::store::sql::sqlite_url(&self.data_dir.join("relume.db")))
    }

    /// Local folder for spool files (uploads being received, archives being written).
    pub fn spool_dir(&self) -> PathBuf {
        self.data_dir.join(crate::store::blob::TMP_PREFIX)
    }

    /// The settings of the job queue (`relume serve`'s workers, `relume worker`).
    pub fn jobs(&self) -> JobsConfig {
        JobsConfig {
            data_dir: self.data_dir.clone(),
            database_url: self.database_url(),
            database_connections: self.database_connections,
            storage_url: self.storage_url.clone(),
            storage_options: self.storage_options.clone(),
            spool_dir: self.spool_dir(),
            limits: self.limits.clone(),
            queue: self.queue.clone(),
            shutdown_grace: self.shutdown_grace,
        }
    }
}
