//! Persistence of the service: texture and job metadata ([`MetaStore`], SQLite
//! by default, PostgreSQL by URL) and blobs ([`BlobStore`]: uploaded captures
//! while they are fitted, texture archives; a local folder by default, any
//! `object_store` backend by URL).
//!
//! Both are small object-safe traits so that the job queue and the HTTP layer
//! never name a backend. Nothing here knows about HTTP.

pub mod access;
pub mod blob;
pub mod meta;
pub mod sql;
pub mod testing;

pub use access::{Scope, TokenRow, Visibility};
pub use blob::{BlobInfo, BlobSource, BlobStore, BlobWrite, LocalCopy, ObjectBlobStore};
pub use meta::{
    now_ms, rfc3339, Claim, JobRow, JobState, MetaStore, NewJob, NewTexture, Recovery, TextureRow,
    TextureState,
};
pub use sql::SqlMetaStore;

/// Errors of the metadata database and the blob store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A database URL or storage URL that cannot be used.
    #[error("bad store URL '{url}': {reason}")]
    BadUrl { url: String, reason: String },
    /// The metadata database refused a query or is unreachable.
    #[error("metadata database: {0}")]
    Database(#[from] sqlx::Error),
    /// The schema migrations could not be applied.
    #[error("metadata database migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A texture with the same source hash and fit options already exists.
    #[error("a texture with source {sha256} and options {fit_key} already exists")]
    Duplicate { sha256: String, fit_key: String },
    /// A stored value that does not parse (state name, id).
    #[error("metadata database holds a bad value in {column}: '{value}'")]
    BadValue { column: &'static str, value: String },
    /// A blob that does not exist.
    #[error("blob '{0}' does not exist")]
    BlobNotFound(String),
    /// A byte range outside a blob.
    #[error("range {start}..{end} is outside blob '{key}' of {size} bytes")]
    BadRange {
        key: String,
        start: u64,
        end: u64,
        size: u64,
    },
    /// The object store failed on a blob.
    #[error("blob store, '{key}': {source}")]
    Blob {
        key: String,
        #[source]
        source: object_store::Error,
    },
    /// Local file I/O failed (spool files, the local blob folder).
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl StoreError {
    pub(crate) fn io(path: impl Into<std::path::PathBuf>, source: std::io::Error) -> StoreError {
        StoreError::Io {
            path: path.into(),
            source,
        }
    }
}
