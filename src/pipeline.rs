//! capture → fit → pyramid → archive, and archive → relit image: the work the
//! CLI and the job workers share. Synchronous; callers run it on a blocking
//! thread. STUB: signatures are the contract; bodies are being implemented.

use std::io::Write;
use std::path::Path;

use crate::archive::{ArchiveError, Manifest};
use crate::model::{Bits, ColorMode, FitReport, ValueSpace};

/// Errors of the pipeline: each wraps the module that failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The fit itself refused the data (see the model error).
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    /// The texture archive could not be written or read.
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// The job was cancelled through its progress sink.
    #[error("cancelled")]
    Cancelled,
}

/// Settings of one fit.
#[derive(Clone, Debug)]
pub struct FitOptions {
    pub bits: Bits,
    pub color: ColorMode,
    pub space: ValueSpace,
    pub tile_size: u32,
    pub border: u32,
    pub rcond: f64,
    pub title: Option<String>,
    pub source_sha256: Option<String>,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            bits: Bits::B8,
            color: ColorMode::Auto,
            space: ValueSpace::Encoded,
            tile_size: 256,
            border: 1,
            rcond: crate::model::DEFAULT_RCOND,
            title: None,
            source_sha256: None,
        }
    }
}

/// Where progress goes: stage name and fraction in [0, 1]. Returning false cancels.
pub trait Progress: Sync {
    fn report(&self, stage: &str, fraction: f64) -> bool;
}

/// Fits the capture at `capture` (directory or archive file) and writes the
/// texture archive to `out`. Returns the manifest written and the fit report.
pub fn fit_to_archive(
    _capture: &Path,
    _opts: &FitOptions,
    _progress: &dyn Progress,
    _out: &mut dyn Write,
) -> Result<(Manifest, FitReport), PipelineError> {
    todo!("pipeline")
}
