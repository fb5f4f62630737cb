//! The stable snake_case code of every error an upload or a fit can meet:
//! what a failed job records (`error.code` of `GET /v1/jobs/{id}`) and what the
//! HTTP layer answers for the same error at upload time, so the two agree.
//! `http::error` only adds the HTTP status of each code.

use crate::archive::ArchiveError;
use crate::capture::CaptureError;
use crate::interchange::PtmError;
use crate::model::ModelError;
use crate::pipeline::PipelineError;
use crate::store::StoreError;

use super::JobError;

impl JobError {
    /// The code a failed job records.
    pub fn code(&self) -> &'static str {
        match self {
            JobError::Store(s) => store_code(s),
            JobError::TooLarge { .. } => "payload_too_large",
            JobError::Body(_) => "bad_body",
            JobError::UnsafeName(_) => "unsafe_path",
            JobError::DuplicatePart(_) => "duplicate_file",
            JobError::TooManyParts { .. } => "too_many_entries",
            JobError::Capture(c) => capture_code(c),
            JobError::Model(m) => model_code(m),
            JobError::BadOption { .. } => "bad_parameter",
            JobError::BadTileSize(_) => "bad_tile_size",
            JobError::BadModel(_) => "bad_model",
            JobError::Pipeline(p) => pipeline_code(p),
            JobError::QueueFull { .. } => "overloaded",
            JobError::BadStoredOptions { .. } | JobError::EncodeOptions(_) => "database_error",
            JobError::Io { source, .. } if disk_full(source) => "storage_full",
            JobError::Io { .. } => "storage_error",
            JobError::Crashed(_) => "internal",
        }
    }
}

/// Fit options (`bad_*`) and captures the fit cannot use.
pub fn model_code(err: &ModelError) -> &'static str {
    match err {
        ModelError::BadLight(_) => "bad_light",
        ModelError::BadRegion(_) => "bad_region",
        ModelError::BadBits(_) => "bad_bits",
        ModelError::BadColorMode(_) => "bad_color_mode",
        ModelError::NoLights => "no_lights",
        ModelError::EmptyImage => "empty_image",
        ModelError::CountMismatch { .. } => "count_mismatch",
        ModelError::LightIndex(_) => "bad_light_index",
        ModelError::DuplicateImage(_) => "duplicate_image",
        ModelError::MissingImage(_) => "missing_image",
        ModelError::SizeMismatch { .. } => "size_mismatch",
        ModelError::NoAmbient => "no_ambient",
        ModelError::BadShininess(_) | ModelError::BadSpecular(_) => "bad_parameter",
    }
}

/// The capture reader's refusals, one code per problem a photographer can fix.
pub fn capture_code(err: &CaptureError) -> &'static str {
    use CaptureError as C;
    match err {
        C::Io { source, .. } if disk_full(source) => "storage_full",
        C::NotFound { .. } | C::Io { .. } | C::NoSuchImage { .. } => "storage_error",
        C::UnknownFormat { .. } => "unknown_archive_format",
        C::CorruptArchive { .. } => "corrupt_archive",
        C::NoLpFile => "no_lp_file",
        C::MultipleLpFiles { .. } => "multiple_lp_files",
        C::LpSyntax { .. } | C::LpDuplicate { .. } => "bad_lp",
        C::LpCount { .. } => "lp_count_mismatch",
        C::ZeroLight { .. } => "zero_light",
        C::NoLights { .. } => "no_lights",
        C::MissingImage { .. } => "missing_image",
        C::AmbiguousImage { .. } | C::AmbiguousAmbient { .. } => "ambiguous_image",
        C::ExtraImage { .. } => "extra_image",
        C::DuplicateEntry { .. } => "duplicate_entry",
        C::UnsafePath { .. } => "unsafe_path",
        C::NonUtf8Name { .. } => "bad_name_encoding",
        C::Symlink { .. } | C::UnsupportedEntry { .. } => "unsupported_entry",
        C::TooManyEntries { .. } => "too_many_entries",
        C::EntryTooLarge { .. } | C::ArchiveTooLarge { .. } | C::TotalTooLarge { .. } => "payload_too_large",
        C::TooManyImages { .. } => "too_many_images",
        C::TooManyPixels { .. } | C::TooManyTotalPixels { .. } => "too_many_pixels",
        C::SizeMismatch { .. } => "size_mismatch",
        C::MixedOrientation { .. } => "mixed_orientation",
        C::SampleKindMismatch { .. } | C::UnsupportedImage { .. } => "unsupported_image",
        C::CorruptImage { .. } => "corrupt_image",
        C::NonFiniteSample { .. } => "non_finite_sample",
        C::BadCaptureJson { .. } => "bad_capture_json",
        C::BadSphere { .. } => "bad_sphere",
        C::NoSphereFound { .. } => "no_sphere_found",
        C::SphereNotInAllPhotos { .. } => "sphere_not_in_all_photos",
        C::TooFewHighlights { .. } => "too_few_highlights",
        C::TooFewUsablePhotos { .. } => "too_few_usable_photos",
        C::DomeSyntax { .. } => "bad_dome",
    }
}

/// Archive errors. Stored archives are written by us, so damage is
/// `corrupt_texture`; tile coordinates and levels come from the client.
pub fn archive_code(err: &ArchiveError) -> &'static str {
    match err {
        ArchiveError::NotAnArchive(_) | ArchiveError::Corrupt(_) => "corrupt_texture",
        ArchiveError::NoSuchTile { .. } => "no_such_tile",
        ArchiveError::NoSuchLevel(_) => "bad_level",
        ArchiveError::BadRegion(_) => "bad_region",
        ArchiveError::BadInput(_) => "internal",
        ArchiveError::ModelNotSupported(_) => "model_not_supported",
        ArchiveError::Io(e) if disk_full(e) => "storage_full",
        ArchiveError::Io(_) => "storage_error",
    }
}

pub fn pipeline_code(err: &PipelineError) -> &'static str {
    match err {
        PipelineError::Model(m) => model_code(m),
        PipelineError::Archive(a) => archive_code(a),
        // The worker's fit re-reads the capture: the same codes as the
        // upload-time checks.
        PipelineError::Capture(c) => capture_code(c),
        PipelineError::Ptm(p) => ptm_code(p),
        PipelineError::Rti(r) => rti_code(r),
        PipelineError::NormalMaps(n) => normal_maps_code(n),
        // handled inside the fit (the photos left out, the fit run again)
        PipelineError::ClippedPhotos(_) => "internal",
        PipelineError::Cancelled => "cancelled",
    }
}

/// An uploaded `.ptm`: formats and features relume does not read are
/// `unsupported_ptm`, sizes beyond the limits `too_large`, the rest `bad_ptm`.
pub fn ptm_code(err: &PtmError) -> &'static str {
    match err {
        PtmError::UnsupportedFormat(_) | PtmError::MotionCompensation { .. } => "unsupported_ptm",
        PtmError::TooLarge { .. } | PtmError::TooManyTexels { .. } => "too_large",
        PtmError::BadMaps(_) => "internal",
        _ => "bad_ptm",
    }
}

/// An uploaded HSH `.rti`: file types, channel and term counts and element
/// sizes relume does not read are `unsupported_rti`, more texels than the
/// limit `too_large`, the rest `bad_rti`.
pub fn rti_code(err: &crate::interchange::rti::RtiError) -> &'static str {
    use crate::interchange::rti::RtiError;
    match err {
        RtiError::UnsupportedType(_)
        | RtiError::BadChannels(_)
        | RtiError::BadTerms(_)
        | RtiError::BadElementSize(_) => "unsupported_rti",
        RtiError::TooManyTexels { .. } => "too_large",
        RtiError::Lights(_) => "internal",
        _ => "bad_rti",
    }
}

pub fn store_code(err: &StoreError) -> &'static str {
    match err {
        StoreError::Database(sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_)) => {
            "database_unavailable"
        }
        StoreError::Database(sqlx::Error::Database(db)) if database_gone(db.as_ref()) => {
            "database_unavailable"
        }
        StoreError::Database(_) | StoreError::Migrate(_) | StoreError::BadValue { .. } => "database_error",
        StoreError::Duplicate { .. } => "duplicate",
        StoreError::BlobNotFound(_) => "blob_missing",
        StoreError::BadRange { .. } => "corrupt_texture",
        StoreError::BadUrl { .. } => "bad_configuration",
        StoreError::Io { source, .. } if disk_full(source) => "storage_full",
        StoreError::Blob { .. } | StoreError::Io { .. } => "storage_error",
    }
}

/// A write failed because the disk (or the user's quota) is full: ENOSPC or
/// EDQUOT. Not the server's fault nor the client's, and it passes: its own
/// code (507 with a `Retry-After`), so a client retries instead of reporting a
/// bug, and an operator sees it in the metrics by name.
pub fn disk_full(err: &std::io::Error) -> bool {
    use std::io::ErrorKind;
    matches!(err.kind(), ErrorKind::StorageFull | ErrorKind::QuotaExceeded)
        || matches!(err.raw_os_error(), Some(28 | 122))
}

/// A database error that says the database cannot be reached right now (as
/// opposed to a bad query): PostgreSQL connection exceptions (08…), shutdown
/// or not accepting connections (57P01–57P03, 55000 at connect), too many
/// connections (53300), the database dropped (3D000); SQLite cannot open the
/// file (14) or it is locked (5, 6).
fn database_gone(db: &dyn sqlx::error::DatabaseError) -> bool {
    let code = db.code().unwrap_or_default();
    code.starts_with("08")
        || matches!(
            &*code,
            "57P01" | "57P02" | "57P03" | "53300" | "3D000" | "14" | "5" | "6"
        )
        || (code == "55000" && db.message().contains("accepting connections"))
}

/// Uploaded normal, albedo and specular maps: an unreadable or unfit map is
/// `bad_map`, a texel without a normal `bad_normal`, maps of different sizes
/// `map_size_mismatch`, a map past the pixel limit `too_many_pixels`, a bad
/// form value `bad_parameter`, a bundle that does not parse `bad_maps_form`.
pub fn normal_maps_code(err: &crate::interchange::normal_maps::NormalMapError) -> &'static str {
    use crate::interchange::normal_maps::NormalMapError as N;
    match err {
        N::BadMap { .. }
        | N::OneChannel { .. }
        | N::NonFinite { .. }
        | N::NegativeUnsigned { .. }
        | N::SignedPng { .. }
        | N::SpecularRange { .. } => "bad_map",
        N::NoNormal { .. } => "bad_normal",
        N::SizeMismatch { .. } => "map_size_mismatch",
        N::TooManyPixels { .. } => "too_many_pixels",
        N::BadParameter { .. } => "bad_parameter",
        N::Model(m) => model_code(m),
        N::BadBundle(_) => "bad_maps_form",
        N::Io { .. } => "storage_error",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_errors_take_the_code_of_their_cause() {
        let no_ambient = JobError::Pipeline(PipelineError::Model(ModelError::NoAmbient));
        assert_eq!(no_ambient.code(), "no_ambient");
        let level = JobError::Pipeline(PipelineError::Archive(ArchiveError::NoSuchLevel(3)));
        assert_eq!(level.code(), "bad_level");
        let lp = JobError::Capture(CaptureError::NoLpFile);
        assert_eq!(lp.code(), "no_lp_file");
        assert_eq!(
            JobError::Store(StoreError::BlobNotFound("k".into())).code(),
            "blob_missing"
        );
        assert_eq!(JobError::Crashed("x".into()).code(), "internal");
        assert_eq!(JobError::QueueFull { queued: 1, limit: 1 }.code(), "overloaded");
    }
}
