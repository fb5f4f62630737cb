//! The client side of the service: `relume upload` (batch upload of capture
//! archives and folders, skipping what the server has, following the fits)
//! and `relume status` (jobs and textures). Talks to the API v1 only, over
//! reqwest (rustls); `main.rs` only parses arguments and calls
//! [`upload::run`] and [`status::run`].
//!
//! - [`discover`]: which captures the paths name (archive files, folders
//!   holding an `.lp`, folders of those).
//! - [`pack`]: a folder as a deterministic tar (sorted entries, fixed modes
//!   and times) hashed in one pass and streamed in another, never written to
//!   a file; an archive file hashed and streamed as it is.
//! - [`api`]: requests with bounded retries of transient failures, job
//!   events (SSE) with a polling fallback.
//! - [`upload`], [`status`]: the two commands, with progress bars on a
//!   terminal and plain lines (or JSON) otherwise.

pub mod api;
pub mod discover;
pub mod pack;
pub mod progress;
pub mod sse;
pub mod status;
pub mod upload;

use std::path::PathBuf;

pub use api::{Api, RetryPolicy};
pub use discover::{discover, CaptureSource, SourceKind};
pub use upload::{CaptureResult, Outcome, UploadOptions};

/// Errors of the client.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// A path given on the command line does not exist.
    #[error("'{}' does not exist", .0.display())]
    NotFound(PathBuf),
    /// A folder that is neither a capture (no `.lp` in it) nor holds any
    /// capture folder or archive.
    #[error("'{}' holds no capture (no .lp file, no capture folders or archives)", .0.display())]
    NoCaptures(PathBuf),
    /// A file name inside a capture folder that is not UTF-8 (tar names must be).
    #[error("'{}': the file name is not UTF-8", .0.display())]
    BadName(PathBuf),
    /// Reading a local file or folder failed (or it changed while being sent).
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The server URL does not parse or is not http(s).
    #[error("server URL '{url}': {reason}")]
    BadServerUrl { url: String, reason: String },
    /// The request could not be sent or its answer not read (after retries
    /// for transient failures).
    #[error("request to {url} failed: {source}")]
    Http {
        url: String,
        #[source]
        source: reqwest::Error,
    },
    /// The server answered with an error (after retries for 502/503/504).
    #[error("server answered {status} {code}: {message}")]
    Server {
        status: u16,
        code: String,
        message: String,
    },
    /// The server's answer is not what API v1 promises.
    #[error("unexpected answer from the server: {0}")]
    Protocol(String),
    /// A background task (packing a folder, hashing a file) stopped unexpectedly.
    #[error("a background task failed: {0}")]
    Task(String),
}

impl ClientError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> ClientError {
        ClientError::Io {
            path: path.into(),
            source,
        }
    }

    /// A stable snake_case code for the results: the server's own code for
    /// server errors, else the client's.
    pub fn code(&self) -> String {
        match self {
            ClientError::Server { code, .. } => code.clone(),
            ClientError::NotFound(_) => "not_found".into(),
            ClientError::NoCaptures(_) => "no_captures".into(),
            ClientError::BadName(_) => "bad_name_encoding".into(),
            ClientError::Io { .. } => "read_failed".into(),
            ClientError::BadServerUrl { .. } => "bad_server_url".into(),
            ClientError::Http { .. } => "connection_failed".into(),
            ClientError::Protocol(_) => "bad_response".into(),
            ClientError::Task(_) => "internal".into(),
        }
    }

    /// The message without the code (for the results).
    pub fn message(&self) -> String {
        match self {
            ClientError::Server { message, .. } => message.clone(),
            other => other.to_string(),
        }
    }
}
