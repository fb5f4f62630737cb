//! THE mapping of every module error to an HTTP status and a stable
//! snake_case code: capture, archive, model, pipeline, store, job, render,
//! request and CPU-pool errors. Nothing else in the crate decides a status or a
//! code; the job queue stores the codes of failed fits through
//! [`job_error_code`], so a job's `error.code` and the upload's answer agree.
//!
//! Body of every error: `{"error":{"code":"…","message":"…"}}`; a 5xx also
//! has `request_id` (the `X-Request-Id` of the answer), and its message is a
//! fixed sentence for its code ([`public_message`]), never a server path or a
//! library's error text: the full error goes to the log, with the request id.
//! Failed jobs' messages are shown the same way ([`public_job_message`]).
//!
//! Statuses: 400 a bad request value; 401 missing/wrong/expired/revoked token
//! or an expired signed link; 403 a token of too small a scope; 404 unknown
//! resource (also a private texture the caller may not read); 409 texture not ready / fit failed; 413 upload too large; 422 a
//! capture that is well-formed HTTP but not a usable capture; 500 our fault
//! (storage, database, a corrupt stored archive); 503 overloaded or the
//! database unreachable (with `Retry-After`).

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::auth::AuthError;
use super::cpu::CpuError;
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

/// Longest message of a 4xx answer (the values it repeats are cut shorter,
/// `params::echo`; this bounds what is left).
const MAX_MESSAGE_CHARS: usize = 400;

/// The sentence a 5xx answer (and a failed job) of this code shows instead of
/// its internal message; `None` for codes whose message is safe to show
/// (`overloaded`, `cancelled`: written by relume, naming no server detail).
pub fn public_message(code: &str) -> Option<&'static str> {
    Some(match code {
        "storage_error" => "the server could not read or write its storage; the error is in its log",
        "blob_missing" => "a stored file of this texture is missing on the server; the error is in its log",
        "corrupt_texture" => "the stored texture is damaged; the error is in the server's log",
        "database_error" => "the metadata database failed; the error is in the server's log",
        "database_unavailable" => "the metadata database cannot be reached right now; try again",
        "bad_configuration" => "the server's storage is misconfigured; the error is in its log",
        "encode_failed" => "encoding the image failed; the error is in the server's log",
        "internal" => "an internal error occurred; the error is in the server's log",
        _ => return None,
    })
}

/// The message shown for a failed job: the stored one, unless its code is
/// one of the server's own failures ([`public_message`]); cut to the 4xx
/// message length either way.
pub fn public_job_message(code: &str, stored: &str) -> String {
    match public_message(code) {
        Some(m) => m.to_string(),
        None => stored.chars().take(MAX_MESSAGE_CHARS).collect(),
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let message = if self.status.is_server_error() {
            // In the request's span: the log line carries the request id.
            tracing::error!(code = self.code, message = %self.message, "request failed");
            match public_message(self.code) {
                Some(m) => m.to_string(),
                None if self.status == StatusCode::INTERNAL_SERVER_ERROR => {
                    public_message("internal").unwrap_or_default().to_string()
                }
                None => self.message,
            }
        } else {
            self.message.chars().take(MAX_MESSAGE_CHARS).collect()
        };
        let body = json!({"error": {"code": self.code, "message": message}});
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
    if let C::UnknownFormat { .. } = err {
        // Its message names the spool file, a path of the server.
        return ApiError::new(
            status,
            code,
            "the upload is not a zip, tar or tar.gz capture archive, nor a .ptm (recognised by content)",
        );
    }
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

/// Adds `request_id` to the error object of 5xx JSON answers (a middleware
/// inside the request-id layer: the request carries the id).
pub async fn stamp_request_id(req: axum::extract::Request, next: axum::middleware::Next) -> Response {
    let id = req
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let response = next.run(req).await;
    let json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    let (Some(id), true, true) = (id, response.status().is_server_error(), json) else {
        return response;
    };
    let (mut parts, body) = response.into_parts();
    let Ok(bytes) = axum::body::to_bytes(body, 1 << 16).await else {
        return (parts.status, axum::Json(json!({"error": {"code": "internal", "message": public_message("internal"), "request_id": id}}))).into_response();
    };
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap_or_else(|_| json!({}));
    if let Some(err) = v.get_mut("error").and_then(|e| e.as_object_mut()) {
        err.insert("request_id".into(), json!(id));
    }
    let bytes = serde_json::to_vec(&v).unwrap_or_else(|_| bytes.to_vec());
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, axum::body::Body::from(bytes))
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

/// Access refusals: no or a bad credential 401, a too small scope 403.
pub fn auth_error(err: &AuthError) -> ApiError {
    let unauthorized = StatusCode::UNAUTHORIZED;
    match err {
        AuthError::Missing(_) | AuthError::UnknownToken => e(unauthorized, "unauthorized", err),
        AuthError::TokenExpired => e(unauthorized, "token_expired", err),
        AuthError::TokenRevoked => e(unauthorized, "token_revoked", err),
        AuthError::LinkExpired => e(unauthorized, "link_expired", err),
        AuthError::Forbidden { .. } => e(StatusCode::FORBIDDEN, "forbidden", err),
    }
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
    AuthError => auth_error,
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
