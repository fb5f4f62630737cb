//! THE mapping of every module error to an HTTP status and a stable
//! snake_case code: capture, archive, model, pipeline, store, job, render,
//! request and CPU-pool errors. Nothing else in the crate decides a status or a
//! code; the job queue stores the codes of failed fits through
//! [`job_error_code`], so a job's `error.code` and the upload's answer agree.
//!
//! Body of every error: `{"error":{"code":"…","message":"…"}}`.
//!
//! Statuses: 400 a bad request value; 401 missing/wrong token; 404 unknown
//! resource; 409 texture not ready / fit failed; 413 upload too large; 422 a
//! capture that is well-formed HTTP but not a usable capture; 500 our fault
//! (storage, database, a corrupt stored archive); 501 a IIIF feature relume
//! does not implement; 503 overloaded or the database unreachable (with
//! `Retry-After`). The IIIF routes send the same status and code as plain
//! text ([`plain_text`]).

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::cpu::CpuError;
use super::iiif::identifier::IdError;
use super::iiif::IiifError;
use super::params::RequestError;
use crate::archive::ArchiveError;
use crate::capture::CaptureError;
use crate::codec::image_out::ImageOutError;
use crate::codec::tile::TileError;
use crate::interchange::PtmError;
use crate::jobs::JobError;
use crate::model::ModelError;
use crate::pipeline::PipelineError;
use crate::relit::RelitError;
use crate::store::StoreError;

/// An error response.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    /// Seconds, for 503.
    pub retry_after: Option<u64>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            code,
            message: message.into(),
            retry_after: None,
        }
    }

    fn with_retry(mut self, secs: u64) -> ApiError {
        self.retry_after = Some(secs);
        self
    }

    pub fn not_found(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    pub fn unauthorized() -> ApiError {
        ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this request needs the header 'Authorization: Bearer <token>' with the server's token",
        )
    }

    pub fn method_not_allowed() -> ApiError {
        ApiError::new(
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
            "this route does not take that method",
        )
    }

    pub fn not_ready(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::CONFLICT, "not_ready", message)
    }

    pub fn fit_failed(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::CONFLICT, "fit_failed", message)
    }

    pub fn not_implemented(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::NOT_IMPLEMENTED, "not_implemented", message)
    }

    pub fn internal(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }

    /// A bad query string (axum's own parser refused it).
    pub fn bad_query(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!(code = self.code, message = %self.message, "request failed");
        }
        let body = json!({"error": {"code": self.code, "message": self.message}});
        let mut response = (self.status, axum::Json(body)).into_response();
        if let Some(secs) = self.retry_after {
            if let Ok(v) = HeaderValue::from_str(&secs.to_string()) {
                response.headers_mut().insert(header::RETRY_AFTER, v);
            }
        }
        response
    }
}

fn e(status: StatusCode, code: &'static str, err: &dyn std::fmt::Display) -> ApiError {
    ApiError::new(status, code, err.to_string())
}

const BAD: StatusCode = StatusCode::BAD_REQUEST;
const UNPROCESSABLE: StatusCode = StatusCode::UNPROCESSABLE_ENTITY;
const INTERNAL: StatusCode = StatusCode::INTERNAL_SERVER_ERROR;
const UNAVAILABLE: StatusCode = StatusCode::SERVICE_UNAVAILABLE;

/// Model errors: request values (400) or an unusable capture (422).
pub fn model_error(err: &ModelError) -> ApiError {
    let (status, code) = match err {
        ModelError::BadLight(_) => (BAD, "bad_light"),
        ModelError::BadRegion(_) => (BAD, "bad_region"),
        ModelError::BadBits(_) => (BAD, "bad_bits"),
        ModelError::BadColorMode(_) => (BAD, "bad_color_mode"),
        ModelError::NoLights => (UNPROCESSABLE, "no_lights"),
        ModelError::EmptyImage => (UNPROCESSABLE, "empty_image"),
        ModelError::CountMismatch { .. } => (UNPROCESSABLE, "count_mismatch"),
        ModelError::LightIndex(_) => (UNPROCESSABLE, "bad_light_index"),
        ModelError::DuplicateImage(_) => (UNPROCESSABLE, "duplicate_image"),
        ModelError::MissingImage(_) => (UNPROCESSABLE, "missing_image"),
        ModelError::SizeMismatch { .. } => (UNPROCESSABLE, "size_mismatch"),
        ModelError::NoAmbient => (UNPROCESSABLE, "no_ambient"),
    };
    e(status, code, err)
}

/// Capture errors: the upload is not a usable capture.
pub fn capture_error(err: &CaptureError) -> ApiError {
    use CaptureError as C;
    let too_large = StatusCode::PAYLOAD_TOO_LARGE;
    let (status, code) = match err {
        C::NotFound { .. } | C::Io { .. } | C::NoSuchImage { .. } => (INTERNAL, "storage_error"),
        C::UnknownFormat { .. } => (UNPROCESSABLE, "unknown_archive_format"),
        C::CorruptArchive { .. } => (UNPROCESSABLE, "corrupt_archive"),
        C::NoLpFile => (UNPROCESSABLE, "no_lp_file"),
        C::MultipleLpFiles { .. } => (UNPROCESSABLE, "multiple_lp_files"),
        C::LpSyntax { .. } | C::LpDuplicate { .. } => (UNPROCESSABLE, "bad_lp"),
        C::LpCount { .. } => (UNPROCESSABLE, "lp_count_mismatch"),
        C::ZeroLight { .. } => (UNPROCESSABLE, "zero_light"),
        C::NoLights { .. } => (UNPROCESSABLE, "no_lights"),
        C::MissingImage { .. } => (UNPROCESSABLE, "missing_image"),
        C::AmbiguousImage { .. } | C::AmbiguousAmbient { .. } => (UNPROCESSABLE, "ambiguous_image"),
        C::ExtraImage { .. } => (UNPROCESSABLE, "extra_image"),
        C::DuplicateEntry { .. } => (UNPROCESSABLE, "duplicate_entry"),
        C::UnsafePath { .. } => (UNPROCESSABLE, "unsafe_path"),
        C::NonUtf8Name { .. } => (UNPROCESSABLE, "bad_name_encoding"),
        C::Symlink { .. } | C::UnsupportedEntry { .. } => (UNPROCESSABLE, "unsupported_entry"),
        C::TooManyEntries { .. } => (too_large, "too_many_entries"),
        C::EntryTooLarge { .. } | C::ArchiveTooLarge { .. } | C::TotalTooLarge { .. } => {
            (too_large, "payload_too_large")
        }
        C::TooManyImages { .. } => (too_large, "too_many_images"),
        C::TooManyPixels { .. } | C::TooManyTotalPixels { .. } => (too_large, "too_many_pixels"),
        C::SizeMismatch { .. } => (UNPROCESSABLE, "size_mismatch"),
        C::MixedOrientation { .. } => (UNPROCESSABLE, "mixed_orientation"),
        C::SampleKindMismatch { .. } | C::UnsupportedImage { .. } => (UNPROCESSABLE, "unsupported_image"),
        C::CorruptImage { .. } => (UNPROCESSABLE, "corrupt_image"),
        C::NonFiniteSample { .. } => (UNPROCESSABLE, "non_finite_sample"),
        C::BadCaptureJson { .. } => (UNPROCESSABLE, "bad_capture_json"),
        C::BadSphere { .. } => (UNPROCESSABLE, "bad_sphere"),
        C::NoSphereFound { .. } => (UNPROCESSABLE, "no_sphere_found"),
        C::SphereNotInAllPhotos { .. } => (UNPROCESSABLE, "sphere_not_in_all_photos"),
        C::TooFewHighlights { .. } => (UNPROCESSABLE, "too_few_highlights"),
        C::DomeSyntax { .. } => (UNPROCESSABLE, "bad_dome"),
    };
    e(status, code, err)
}

/// Archive errors. Stored archives are written by us, so damage is a 500;
/// tile coordinates and levels come from the client.
pub fn archive_error(err: &ArchiveError) -> ApiError {
    match err {
        ArchiveError::NotAnArchive(_) | ArchiveError::Corrupt(_) => e(INTERNAL, "corrupt_texture", err),
        ArchiveError::NoSuchTile { .. } => e(StatusCode::NOT_FOUND, "no_such_tile", err),
        ArchiveError::NoSuchLevel(_) => e(BAD, "bad_level", err),
        ArchiveError::BadRegion(_) => e(BAD, "bad_region", err),
        ArchiveError::BadInput(_) => e(INTERNAL, "internal", err),
        ArchiveError::Io(_) => e(INTERNAL, "storage_error", err),
    }
}

pub fn pipeline_error(err: &PipelineError) -> ApiError {
    match err {
        PipelineError::Model(m) => model_error(m),
        PipelineError::Archive(a) => archive_error(a),
        // The worker's fit re-reads the capture; upload-time checks map the
        // capture reader's errors one by one (capture_error).
        PipelineError::Capture(c) => capture_error(c),
        PipelineError::Ptm(p) => ptm_error(p, err),
        PipelineError::Cancelled => e(UNAVAILABLE, "cancelled", err),
    }
}

/// An uploaded `.ptm`: formats and features relume does not read are
/// `unsupported_ptm`, sizes beyond the limits `too_large`, the rest `bad_ptm`.
fn ptm_error(p: &PtmError, err: &PipelineError) -> ApiError {
    match p {
        PtmError::UnsupportedFormat(_) | PtmError::MotionCompensation { .. } => {
            e(BAD, "unsupported_ptm", err)
        }
        PtmError::TooLarge { .. } | PtmError::TooManyTexels { .. } => {
            e(StatusCode::PAYLOAD_TOO_LARGE, "too_large", err)
        }
        PtmError::BadMaps(_) => e(INTERNAL, "internal", err),
        _ => e(BAD, "bad_ptm", err),
    }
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

pub fn store_error(err: &StoreError) -> ApiError {
    match err {
        StoreError::Database(sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_)) => {
            e(UNAVAILABLE, "database_unavailable", err).with_retry(5)
        }
        StoreError::Database(sqlx::Error::Database(db)) if database_gone(db.as_ref()) => {
            e(UNAVAILABLE, "database_unavailable", err).with_retry(5)
        }
        StoreError::Database(_) | StoreError::Migrate(_) | StoreError::BadValue { .. } => {
            e(INTERNAL, "database_error", err)
        }
        StoreError::Duplicate { .. } => e(StatusCode::CONFLICT, "duplicate", err),
        StoreError::BlobNotFound(_) => e(INTERNAL, "blob_missing", err),
        StoreError::BadRange { .. } => e(INTERNAL, "corrupt_texture", err),
        StoreError::BadUrl { .. } => e(INTERNAL, "bad_configuration", err),
        StoreError::Blob { .. } | StoreError::Io { .. } => e(INTERNAL, "storage_error", err),
    }
}

pub fn job_error(err: &JobError) -> ApiError {
    match err {
        JobError::Store(s) => store_error(s),
        JobError::TooLarge { .. } => e(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", err),
        JobError::Body(_) => e(BAD, "bad_body", err),
        JobError::UnsafeName(_) => e(BAD, "unsafe_path", err),
        JobError::DuplicatePart(_) => e(BAD, "duplicate_file", err),
        JobError::TooManyParts { .. } => e(StatusCode::PAYLOAD_TOO_LARGE, "too_many_entries", err),
        JobError::Capture(c) => capture_error(c),
        JobError::Model(m) => model_error(m),
        JobError::BadOption { .. } => e(BAD, "bad_parameter", err),
        JobError::BadTileSize(_) => e(BAD, "bad_tile_size", err),
        JobError::Pipeline(p) => pipeline_error(p),
        JobError::QueueFull { .. } => e(UNAVAILABLE, "overloaded", err).with_retry(30),
        JobError::BadStoredOptions { .. } | JobError::EncodeOptions(_) => e(INTERNAL, "database_error", err),
        JobError::Io { .. } => e(INTERNAL, "storage_error", err),
        JobError::Crashed(_) => e(INTERNAL, "internal", err),
    }
}

/// The code stored with a failed job (the [`crate::jobs::Classifier`]).
pub fn job_error_code(err: &JobError) -> &'static str {
    job_error(err).code
}

/// Relit images: a level outside the pyramid is the archive's `NoSuchLevel`
/// (mapped once, in [`archive_error`]).
pub fn relit_error(err: &RelitError) -> ApiError {
    match err {
        RelitError::BadSize(_) => e(BAD, "bad_size", err),
        RelitError::TooLarge { .. } => e(BAD, "too_large", err),
        RelitError::Model(m) => model_error(m),
        RelitError::Archive(a) => archive_error(a),
        RelitError::Encode(i) => image_out_error(i),
    }
}

/// Image encoding: sizes a format cannot hold are the request's; the rest ours.
pub fn image_out_error(err: &ImageOutError) -> ApiError {
    match err {
        ImageOutError::TooLarge { .. } => e(BAD, "too_large", err),
        ImageOutError::UnknownFormat(_) => e(BAD, "bad_format", err),
        ImageOutError::BadQuality(_) => e(BAD, "bad_quality", err),
        _ => e(INTERNAL, "encode_failed", err),
    }
}

/// Tile payload rewriting (`planes=`): a group the tile lacks is the
/// request's; a payload that does not parse is a damaged stored archive.
pub fn tile_error(err: &TileError) -> ApiError {
    match err {
        TileError::MissingGroup(_) => e(StatusCode::NOT_FOUND, "no_such_planes", err),
        TileError::NoGroups | TileError::UnknownGroup(_) => e(BAD, "bad_planes", err),
        _ => e(INTERNAL, "corrupt_texture", err),
    }
}

pub fn request_error(err: &RequestError) -> ApiError {
    match err {
        RequestError::BadId { .. } => e(StatusCode::NOT_FOUND, "not_found", err),
        RequestError::Missing(_) => e(BAD, "missing_parameter", err),
        RequestError::Light(_) => e(BAD, "bad_light", err),
        RequestError::Region(_) => e(BAD, "bad_region", err),
        RequestError::BadLevel(_) => e(BAD, "bad_level", err),
        RequestError::BadSize(_) => e(BAD, "bad_size", err),
        RequestError::BadTileCoordinate(_) => e(StatusCode::NOT_FOUND, "no_such_tile", err),
        RequestError::BadFormat(_) => e(BAD, "bad_format", err),
        RequestError::BadQuality(_) => e(BAD, "bad_quality", err),
        RequestError::BadK(_) => e(BAD, "bad_k", err),
        RequestError::BadPlanes(_) => e(BAD, "bad_planes", err),
        RequestError::BadPaging(_) => e(BAD, "bad_paging", err),
        RequestError::BadFilter { .. } => e(BAD, "bad_parameter", err),
    }
}

/// IIIF image requests (Image API 3.0 §7.1): bad syntax or values are 400,
/// valid IIIF that relume does not implement is 501.
pub fn iiif_error(err: &IiifError) -> ApiError {
    let not_implemented = StatusCode::NOT_IMPLEMENTED;
    match err {
        IiifError::BadIdentifier(_) => e(BAD, "bad_identifier", err),
        IiifError::BadRegion(_) | IiifError::RegionOutside { .. } => e(BAD, "bad_region", err),
        IiifError::BadSize(_) | IiifError::Upscale { .. } => e(BAD, "bad_size", err),
        IiifError::AboveLimits { .. } => e(BAD, "too_large", err),
        IiifError::BadRotation(_) => e(BAD, "bad_rotation", err),
        IiifError::UnsupportedRotation(_) => e(not_implemented, "unsupported_rotation", err),
        IiifError::BadQuality(_) => e(BAD, "bad_quality", err),
        IiifError::UnsupportedQuality(_) => e(not_implemented, "unsupported_quality", err),
        IiifError::BadFormat(_) => e(BAD, "bad_format", err),
        IiifError::UnsupportedFormat(_) => e(not_implemented, "unsupported_format", err),
    }
}

/// A IIIF identifier: its texture id and light as request values, the rest IIIF.
pub fn id_error(err: &IdError) -> ApiError {
    match err {
        IdError::Request(r) => request_error(r),
        IdError::Iiif(i) => iiif_error(i),
    }
}

/// An error as the IIIF routes answer it: the same status and code, a
/// plain-text body `code: message` (the spec's style) instead of JSON.
pub fn plain_text(err: ApiError) -> Response {
    if err.status.is_server_error() {
        tracing::error!(code = err.code, message = %err.message, "request failed");
    }
    let body = format!("{}: {}\n", err.code, err.message);
    let mut response = (
        err.status,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        body,
    )
        .into_response();
    if let Some(secs) = err.retry_after {
        if let Ok(v) = HeaderValue::from_str(&secs.to_string()) {
            response.headers_mut().insert(header::RETRY_AFTER, v);
        }
    }
    response
}

pub fn cpu_error(err: &CpuError, retry_after: u64) -> ApiError {
    match err {
        CpuError::Overloaded { .. } => e(UNAVAILABLE, "overloaded", err).with_retry(retry_after),
        CpuError::Panicked => e(INTERNAL, "internal", err),
    }
}

macro_rules! from_ref {
    ($($t:ty => $f:ident),* $(,)?) => {$(
        impl From<$t> for ApiError {
            fn from(err: $t) -> ApiError {
                $f(&err)
            }
        }
    )*};
}

from_ref!(
    ModelError => model_error,
    CaptureError => capture_error,
    ArchiveError => archive_error,
    PipelineError => pipeline_error,
    StoreError => store_error,
    JobError => job_error,
    RelitError => relit_error,
    RequestError => request_error,
    ImageOutError => image_out_error,
    TileError => tile_error,
    IiifError => iiif_error,
    IdError => id_error,
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_values_are_400_with_their_codes() {
        let cases: Vec<(ApiError, &str)> = vec![
            (ModelError::BadLight("x".into()).into(), "bad_light"),
            (ModelError::BadRegion("x".into()).into(), "bad_region"),
            (
                RelitError::Archive(ArchiveError::NoSuchLevel(9)).into(),
                "bad_level",
            ),
            (RequestError::BadLevel("x".into()).into(), "bad_level"),
            (RequestError::BadSize("x".into()).into(), "bad_size"),
            (RequestError::BadFormat("gif".into()).into(), "bad_format"),
            (RequestError::Missing("light").into(), "missing_parameter"),
            (JobError::UnsafeName("../x".into()).into(), "unsafe_path"),
            (JobError::BadTileSize(100).into(), "bad_tile_size"),
            (JobError::Model(ModelError::BadBits(12)).into(), "bad_bits"),
        ];
        for (err, code) in cases {
            assert_eq!((err.status, err.code), (StatusCode::BAD_REQUEST, code));
        }
    }

    #[test]
    fn other_statuses() {
        let too_large: ApiError = JobError::TooLarge { limit: 5 }.into();
        assert_eq!(
            (too_large.status, too_large.code),
            (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large")
        );
        let unknown: ApiError = RequestError::BadId {
            what: "texture",
            id: "x".into(),
        }
        .into();
        assert_eq!(
            (unknown.status, unknown.code),
            (StatusCode::NOT_FOUND, "not_found")
        );
        let tile: ApiError = ArchiveError::NoSuchTile { level: 0, x: 9, y: 9 }.into();
        assert_eq!((tile.status, tile.code), (StatusCode::NOT_FOUND, "no_such_tile"));
        let corrupt: ApiError = ArchiveError::Corrupt("x".into()).into();
        assert_eq!((corrupt.status, corrupt.code), (INTERNAL, "corrupt_texture"));
        let capture: ApiError = ModelError::CountMismatch { lights: 3, images: 2 }.into();
        assert_eq!((capture.status, capture.code), (UNPROCESSABLE, "count_mismatch"));
        let full: ApiError = JobError::QueueFull { queued: 9, limit: 9 }.into();
        assert_eq!(
            (full.status, full.code, full.retry_after),
            (UNAVAILABLE, "overloaded", Some(30))
        );
        let busy = cpu_error(
            &CpuError::Overloaded {
                running: 2,
                waiting: 8,
            },
            3,
        );
        assert_eq!(
            (busy.status, busy.code, busy.retry_after),
            (UNAVAILABLE, "overloaded", Some(3))
        );
        let missing: ApiError = StoreError::BlobNotFound("k".into()).into();
        assert_eq!((missing.status, missing.code), (INTERNAL, "blob_missing"));
        assert_eq!(
            job_error_code(&JobError::Pipeline(PipelineError::Model(ModelError::NoAmbient))),
            "no_ambient"
        );
    }

    #[tokio::test]
    async fn the_body_is_the_error_object_and_503_has_retry_after() {
        let response = cpu_error(
            &CpuError::Overloaded {
                running: 1,
                waiting: 1,
            },
            7,
        )
        .into_response();
        assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(response.headers()[header::RETRY_AFTER], "7");
        let body = axum::body::to_bytes(response.into_body(), 1 << 16).await.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(v["error"]["code"], "overloaded");
        assert!(v["error"]["message"].as_str().unwrap().contains("busy"));
        assert_eq!(v.as_object().unwrap().len(), 1);
    }
}
