//! The one place the service touches the capture reader before a fit: open
//! the uploaded archive with the configured limits and check its directory,
//! light file and image headers without decoding pixels, so that a bad upload
//! is refused at once instead of failing later in a worker.
//!
//! The service's upload limits become the capture reader's limits here.
//! An HP `.ptm` body (told by its `PTM_1.2` magic) is checked instead by its
//! header: format, size within the per-image pixel limit, and a file length
//! that matches the header (the JPEG streams are decoded by the worker).

use std::path::Path;

use super::UploadLimits;

use crate::capture::CaptureError;

impl UploadLimits {
    /// The capture reader's limits for these upload limits (the reader's own
    /// defaults for what the service does not configure).
    pub fn capture_limits(&self) -> crate::capture::CaptureLimits {
        crate::capture::CaptureLimits {
            max_archive_bytes: self.upload_bytes,
            max_entries: self.archive_entries as usize,
            max_images: self.images as usize,
            max_pixels_per_image: self.pixels_per_image,
            max_total_pixels: self.total_pixels,
            ..crate::capture::CaptureLimits::default()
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
pub fn check_capture(path: &Path, limits: &UploadLimits) -> Result<CaptureSummary, CaptureError> {
    let cap = crate::capture::Capture::open(path, &limits.capture_limits())?;
    Ok(CaptureSummary {
        lights: cap.image_names().len(),
        width: cap.width(),
        height: cap.height(),
        has_ambient: cap.ambient_name().is_some(),
    })
}

/// Checks an upload before it is queued: a `.ptm` by its header and length
/// ([`check_ptm`]), an `.rti` likewise, a bundle of normal maps by its header
/// and its maps' headers, anything else as a capture ([`check_capture`]).
pub fn check_upload(path: &Path, limits: &UploadLimits) -> Result<(), super::JobError> {
    let is_ptm = crate::pipeline::is_ptm_file(path).map_err(|e| super::JobError::io(path, e))?;
    if is_ptm {
        check_ptm(path, limits)
    } else if crate::pipeline::is_rti_file(path).map_err(|e| super::JobError::io(path, e))? {
        check_rti(path, limits)
    } else if crate::pipeline::is_normal_bundle(path).map_err(|e| super::JobError::io(path, e))? {
        // Header, length, parameters and map sizes; no pixel decoded.
        crate::interchange::normal_maps::check_bundle_file(path, limits.pixels_per_image)
            .map_err(|e| super::JobError::Pipeline(crate::pipeline::PipelineError::NormalMaps(e)))
    } else {
        check_capture(path, limits).map(|_| ()).map_err(Into::into)
    }
}

/// [`check_upload`] at the service's intake: a `.tar.gz` capture is first
/// inflated into the new file `inflated` and the tar is checked, so that
/// the tar is what is stored and fitted and the gzip stream is inflated once
/// in the upload's life (not at the check and again in the worker). Returns
/// whether it was; on an error `inflated` is removed.
pub fn check_upload_inflating(
    path: &Path,
    inflated: &Path,
    limits: &UploadLimits,
) -> Result<bool, super::JobError> {
    match crate::capture::inflate_tar_gz(path, inflated, &limits.capture_limits())? {
        Some(_) => {
            let checked = check_capture(inflated, limits);
            if checked.is_err() {
                let _ = std::fs::remove_file(inflated);
            }
            checked.map(|_| true).map_err(Into::into)
        }
        None => check_upload(path, limits).map(|()| false),
    }
}

/// The first `max_header + 1` bytes of an uploaded file (enough to refuse an
/// over-long header) and the file's length.
fn read_head(path: &Path, max_header: usize) -> Result<(Vec<u8>, u64), super::JobError> {
    use std::io::Read;
    let io = |e| super::JobError::io(path, e);
    let mut file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let mut head = Vec::new();
    (&mut file)
        .take(max_header as u64 + 1)
        .read_to_end(&mut head)
        .map_err(io)?;
    Ok((head, len))
}

/// An HSH `.rti` upload: a readable header, at most `pixels_per_image`
/// texels, and exactly the bytes the header announces.
pub fn check_rti(path: &Path, limits: &UploadLimits) -> Result<(), super::JobError> {
    use crate::interchange::rti::{check_length, read_header, RtiError, MAX_HEADER};
    use crate::pipeline::PipelineError;
    let bad = |e: RtiError| super::JobError::Pipeline(PipelineError::Rti(e));
    let (head, len) = read_head(path, MAX_HEADER)?;
    let header = read_header(&head).map_err(bad)?;
    let texels = u64::from(header.width) * u64::from(header.height);
    if texels > limits.pixels_per_image {
        return Err(bad(RtiError::TooManyTexels {
            width: header.width,
            height: header.height,
            limit: limits.pixels_per_image,
        }));
    }
    check_length(&head, len).map_err(bad)
}

/// A `.ptm` upload: a readable header, at most `pixels_per_image` texels, and
/// exactly the bytes the header announces.
pub fn check_ptm(path: &Path, limits: &UploadLimits) -> Result<(), super::JobError> {
    use crate::interchange::ptm::{read_header, PtmError, MAX_HEADER};
    use crate::pipeline::PipelineError;
    let bad = |e: PtmError| super::JobError::Pipeline(PipelineError::Ptm(e));
    let (head, len) = read_head(path, MAX_HEADER)?;
    let header = read_header(&head).map_err(bad)?;
    if header.texels() > limits.pixels_per_image {
        return Err(bad(PtmError::TooManyTexels {
            width: header.width,
            height: header.height,
            limit: limits.pixels_per_image,
        }));
    }
    if len != header.file_len() {
        return Err(bad(PtmError::BodyLength {
            width: header.width,
            height: header.height,
            format: header.format.name(),
            expected: header.body_len(),
            found: len.saturating_sub(header.data_offset as u64),
        }));
    }
    Ok(())
}
