//! The one place the service touches the capture reader before a fit: open
//! the uploaded archive with the configured limits and check its directory,
//! light file and image headers without decoding pixels, so that a bad upload
//! is refused at once instead of failing later in a worker.
//!
//! The service's upload limits become the capture reader's limits here.

use std::path::Path;

use super::Limits;

pub use crate::capture::CaptureError;

impl Limits {
    /// The capture reader's limits for these upload limits (the reader's own
    /// defaults for what the service does not configure).
    pub fn capture_limits(&self) -> crate::capture::Limits {
        crate::capture::Limits {
            max_archive_bytes: self.upload_bytes,
            max_entries: self.archive_entries as usize,
            max_images: self.images as usize,
            max_pixels_per_image: self.pixels_per_image,
            max_total_pixels: self.total_pixels,
            ..crate::capture::Limits::default()
        }
    }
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

/// Opens the capture at `path` under `limits`: directory, .lp, pairing and
/// image headers are checked; no pixel is decoded.
pub fn check_capture(path: &Path, limits: &Limits) -> Result<CaptureSummary, CaptureError> {
    let cap = crate::capture::Capture::open(path, &limits.capture_limits())?;
    Ok(CaptureSummary {
        lights: cap.image_names().len(),
        width: cap.width(),
        height: cap.height(),
        has_ambient: cap.ambient_name().is_some(),
    })
}
