//! Background fitting: taking in uploads (spool while hashing, check the
//! capture, de-duplicate, queue), the worker pool that runs
//! `pipeline::fit_to_archive` off the request path, and start-up recovery and
//! garbage collection; the start-up of the queue for `relume serve` and
//! `relume worker` ([`service`]). Knows nothing about HTTP: the service layer
//! calls in. A failed job records the stable code of its error
//! ([`error_code`]), the same code the HTTP layer answers at upload time.

pub mod capture_check;
pub mod cleanup;
pub mod error_code;
pub mod events;
pub mod ingest;
pub mod params;
pub mod service;
pub mod worker;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

pub use capture_check::{check_capture, CaptureSummary};
pub use cleanup::{collect_garbage, recover, remove_texture, GcReport};
pub use events::JobEvents;
pub use ingest::{pack_parts, spool_stream, submit, Part, Spooled, Submitted};
pub use service::{open_queue, reap, work_until, JobsConfig};
pub use worker::Workers;

use crate::store::{BlobStore, MetaStore, StoreError};

/// Errors of ingest and of running jobs.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The metadata database or blob store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The upload is larger than the configured limit.
    #[error("the upload is larger than the limit of {limit} bytes")]
    TooLarge { limit: u64 },
    /// The request body broke off or could not be read.
    #[error("reading the upload failed: {0}")]
    Body(String),
    /// A form part whose file name is not one plain file name.
    #[error("part file name '{0}' is not a plain file name (no folders, no '..')")]
    UnsafeName(String),
    /// Two files of a form with the same name.
    #[error("the form holds two files named '{0}'")]
    DuplicatePart(String),
    /// A form with more parts than a capture may have entries.
    #[error("the form has more than {limit} files")]
    TooManyParts { limit: u64 },
    /// The capture was refused by its checks (archive, .lp, image headers, limits).
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    /// A fit option that is not valid (bits, colour mode).
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    /// An upload option that does not parse (e.g. `bits=x`).
    #[error("option {name}='{value}' is not valid")]
    BadOption { name: &'static str, value: String },
    /// The upload's `model` is not a model name (`ptm`, `lrgb`, `twolobe`,
    /// `rgb`, `auto`), or a ladder model with an option it does not take.
    #[error("{0}")]
    BadModel(String),
    /// A tile size outside what the archive supports.
    #[error("tile size {0} is not a power of two in 16..=4096")]
    BadTileSize(u32),
    /// The fit or the archive writer failed.
    #[error(transparent)]
    Pipeline(#[from] crate::pipeline::PipelineError),
    /// Too many fit jobs are waiting.
    #[error("{queued} fit jobs are waiting already (limit {limit}); try again later")]
    QueueFull { queued: u64, limit: u64 },
    /// A job row whose stored fit options do not parse.
    #[error("job {job} holds unreadable fit options: {reason}")]
    BadStoredOptions { job: uuid::Uuid, reason: String },
    /// The fit options could not be written as JSON for the job row.
    #[error("the fit options could not be stored: {0}")]
    EncodeOptions(String),
    /// A local spool file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The fit thread panicked or was lost.
    #[error("the fit stopped unexpectedly: {0}")]
    Crashed(String),
}

impl JobError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> JobError {
        JobError::Io {
            path: path.into(),
            source,
        }
    }
}

/// Limits on uploads, checked while streaming and before any pixel is decoded.
#[derive(Clone, Debug, PartialEq)]
pub struct UploadLimits {
    /// Bytes of one upload (archive or whole form).
    pub upload_bytes: u64,
    /// Images in one capture (light images plus ambient).
    pub images: u64,
    /// Pixels (width × height) of one image.
    pub pixels_per_image: u64,
    /// Pixels of all images of a capture together (the decoding work of a fit).
    pub total_pixels: u64,
    /// Entries in a capture archive (files of any kind).
    pub archive_entries: u64,
}

impl Default for UploadLimits {
    fn default() -> Self {
        UploadLimits {
            upload_bytes: 2 << 30,
            images: 512,
            pixels_per_image: 100_000_000,
            total_pixels: 10_000_000_000,
            archive_entries: 2048,
        }
    }
}

/// Settings of the job queue.
#[derive(Clone, Debug)]
pub struct QueueSettings {
    /// Fits running at once in this process.
    pub concurrency: usize,
    /// Queued jobs beyond which uploads are refused (`QueueFull`).
    pub max_queued: u64,
    /// Attempts (claims) of a job before a crashing job is marked failed.
    pub max_attempts: u32,
    /// How often a running job writes its heartbeat (and progress, if changed).
    pub heartbeat: Duration,
    /// How often progress is written at most.
    pub progress_interval: Duration,
    /// A running job whose heartbeat is older than this is re-queued.
    pub stale_after: Duration,
    /// How often idle workers look for work they were not woken for (jobs
    /// queued by other processes).
    pub poll: Duration,
}

impl Default for QueueSettings {
    fn default() -> Self {
        QueueSettings {
            concurrency: 1,
            max_queued: 100,
            max_attempts: 3,
            heartbeat: Duration::from_secs(5),
            progress_interval: Duration::from_millis(250),
            stale_after: Duration::from_secs(60),
            poll: Duration::from_secs(2),
        }
    }
}

/// What ingest, workers and cleanup share.
pub struct JobContext {
    pub meta: Arc<dyn MetaStore>,
    pub blobs: Arc<dyn BlobStore>,
    /// Local folder for uploads being received, downloads and archives being written.
    pub spool: PathBuf,
    pub limits: UploadLimits,
    pub queue: QueueSettings,
    pub events: JobEvents,
    /// Wakes an idle worker when a job is queued.
    pub wake: tokio::sync::Notify,
}

impl JobContext {
    pub fn new(
        meta: Arc<dyn MetaStore>,
        blobs: Arc<dyn BlobStore>,
        spool: PathBuf,
        limits: UploadLimits,
        queue: QueueSettings,
    ) -> JobContext {
        JobContext {
            meta,
            blobs,
            spool,
            limits,
            queue,
            events: JobEvents::new(),
            wake: tokio::sync::Notify::new(),
        }
    }
}

/// Blob key of a texture's uploaded capture.
pub fn capture_key(texture: uuid::Uuid) -> String {
    format!("captures/{texture}")
}

/// Blob key of the archive written by one attempt of a job (unique per attempt,
/// so that an attempt that lost its claim can delete its own output safely).
pub fn archive_key(texture: uuid::Uuid, job: uuid::Uuid, attempt: u32) -> String {
    format!("textures/{texture}/{job}-{attempt}.pmtiles")
}
