//! The one place the service touches the capture reader before a fit: open
//! the uploaded archive with the configured limits and check its directory,
//! light file and image headers without decoding pixels, so that a bad upload
//! is refused at once instead of failing later in a worker.
//!
//! PENDING: `capture` is being written; until it lands this only checks that
//! the file exists, and `CaptureError` is a stand-in for `capture::CaptureError`.

use std::path::Path;

use super::Limits;

/// Stand-in for `capture::CaptureError` until the capture module lands.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The capture file cannot be read.
    #[error("{0}")]
    Unreadable(String),
}

/// What the check learnt about a capture.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureSummary {
    /// Light images (the ambient photo not counted).
    pub lights: usize,
    pub width: u32,
    pub height: u32,
    pub has_ambient: bool,
}

/// Opens the capture at `path` under `limits`.
pub fn check_capture(path: &Path, _limits: &Limits) -> Result<CaptureSummary, CaptureError> {
    std::fs::metadata(path).map_err(|e| CaptureError::Unreadable(format!("{}: {e}", path.display())))?;
    Ok(CaptureSummary {
        lights: 0,
        width: 0,
        height: 0,
        has_ambient: false,
    })
}
