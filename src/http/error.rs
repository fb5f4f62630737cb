//! THE mapping of every module error to an HTTP status: capture, archive,
//! model, pipeline, store, job, render, request and CPU-pool errors. The
//! stable snake_case codes of the upload and fit path (capture, archive, model,
//! pipeline, store, job) are named by `jobs::error_code`, which a failed job
//! records too, so a job's `error.code` and the upload's answer agree; here
//! they get their status ([`status_of`]). Render, request and CPU-pool codes
//! are named here with their status.
//!
//! Body of every error: `{"error":{"code":"…","message":"…"}}`; a 5xx also
//! has `request_id` (the `X-Request-Id` of the answer), and its message is a
//! fixed sentence for its code ([`public_message`]), never a server path or a
//! library's error text: the full error goes to the log, with the request id.
//! Failed jobs' messages are shown the same way ([`public_job_message`]).
//!
//! Statuses: 400 a bad request value; 401 missing/wrong/expired/revoked token
//! or an expired signed link; 403 a token of too small a scope; 404 unknown
//! resource (also a private texture the caller may not read); 409 texture not ready / fit failed / a model-ladder texture on a path that reads the biquadratic only (`model_not_supported`); 413 upload too large; 422 a
//! capture that is well-formed HTTP but not a usable capture; 429 too many
//! event streams open or a client past its rate limit (with `Retry-After`); 500 our fault
//! (storage, database, a corrupt stored archive); 501 a IIIF feature relume
//! does not implement; 503 overloaded or the database unreachable (with
//! `Retry-After`). The IIIF routes send the same status and code as plain
//! text ([`plain_text`]).

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::json;

use super::auth::AuthError;
use super::cpu::CpuError;
use super::iiif::identifier::IdError;
use super::iiif::IiifError;
use super::params::RequestError;
use crate::archive::ArchiveError;
use crate::capture::CaptureError;
use crate::codec::image_out::ImageOutError;
use crate::codec::tile::TileError;
use crate::jobs::{error_code, JobError};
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
    /// Seconds, for 503 and 429.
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

    /// The server has `cap` event streams open already (429).
    pub fn too_many_streams(cap: usize, retry_after: u64) -> ApiError {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "too_many_streams",
            format!("the server has its maximum of {cap} job event streams open; retry shortly"),
        )
        .with_retry(retry_after)
    }

    /// The caller spent its request budget (429).
    pub fn rate_limited(retry_after: u64) -> ApiError {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "rate_limited",
            format!("too many requests from this client; retry in {retry_after} s"),
        )
        .with_retry(retry_after)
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
        "storage_full" => "the server's storage is full; try again later",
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

impl ApiError {
    /// The message an answer shows: a 5xx's fixed sentence (the full error
    /// goes to the log, in the request's span, so with the request id), a
    /// 4xx's own message cut to [`MAX_MESSAGE_CHARS`].
    fn shown_message(&self) -> String {
        if self.status.is_server_error() {
            tracing::error!(code = self.code, message = %self.message, "request failed");
            match public_message(self.code) {
                Some(m) => m.to_string(),
                None if self.status == StatusCode::INTERNAL_SERVER_ERROR => {
                    public_message("internal").unwrap_or_default().to_string()
                }
                None => self.message.clone(),
            }
        } else {
            self.message.chars().take(MAX_MESSAGE_CHARS).collect()
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let message = self.shown_message();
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

/// The HTTP status of a stable code of an upload's or a fit's error (the codes:
/// `jobs::error_code`), and the `Retry-After` of the 503s.
fn status_of(code: &str) -> (StatusCode, Option<u64>) {
    let status = match code {
        "bad_light" | "bad_region" | "bad_bits" | "bad_color_mode" | "bad_level" | "bad_body"
        | "duplicate_file" | "bad_parameter" | "bad_tile_size" | "bad_model" | "unsupported_ptm"
        | "bad_ptm" | "unsupported_rti" | "bad_rti" | "bad_map" | "bad_normal" | "map_size_mismatch"
        | "bad_maps_form" => BAD,
        "payload_too_large" | "too_many_entries" | "too_many_images" | "too_many_pixels" | "too_large" => {
            StatusCode::PAYLOAD_TOO_LARGE
        }
        "no_such_tile" => StatusCode::NOT_FOUND,
        // a ladder texture (docs/FORMAT.md §9) on a path that reads the
        // biquadratic only: the texture's state, not the request's syntax
        "duplicate" | "model_not_supported" => StatusCode::CONFLICT,
        "storage_error" | "corrupt_texture" | "internal" | "database_error" | "blob_missing"
        | "bad_configuration" => INTERNAL,
        "database_unavailable" => return (UNAVAILABLE, Some(5)),
        "storage_full" => return (StatusCode::INSUFFICIENT_STORAGE, Some(60)),
        "overloaded" => return (UNAVAILABLE, Some(30)),
        "cancelled" => UNAVAILABLE,
        // the capture's and the fit's own refusals: well-formed HTTP, not a usable capture
        _ => UNPROCESSABLE,
    };
    (status, None)
}

/// An error of the upload and fit path, by its code.
fn coded(code: &'static str, err: &dyn std::fmt::Display) -> ApiError {
    let (status, retry) = status_of(code);
    let api = if code == "unknown_archive_format" {
        // Its message names the spool file, a path of the server.
        ApiError::new(
            status,
            code,
            "the upload is not a zip, tar or tar.gz capture archive, nor a .ptm or HSH .rti (recognised by content)",
        )
    } else {
        e(status, code, err)
    };
    match retry {
        Some(secs) => api.with_retry(secs),
        None => api,
    }
}

/// Model errors: request values (400) or an unusable capture (422).
pub fn model_error(err: &ModelError) -> ApiError {
    coded(error_code::model_code(err), err)
}

/// Capture errors: the upload is not a usable capture.
pub fn capture_error(err: &CaptureError) -> ApiError {
    coded(error_code::capture_code(err), err)
}

/// Archive errors. Stored archives are written by us, so damage is a 500;
/// tile coordinates and levels come from the client.
pub fn archive_error(err: &ArchiveError) -> ApiError {
    coded(error_code::archive_code(err), err)
}

pub fn pipeline_error(err: &PipelineError) -> ApiError {
    coded(error_code::pipeline_code(err), err)
}

pub fn store_error(err: &StoreError) -> ApiError {
    coded(error_code::store_code(err), err)
}

pub fn job_error(err: &JobError) -> ApiError {
    match err {
        // A form part's own name, refused before anything is stored: the
        // request's fault (an unsafe member inside a capture archive is 422).
        JobError::UnsafeName(_) => e(BAD, err.code(), err),
        _ => coded(err.code(), err),
    }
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
    let body = format!("{}: {}\n", err.code, err.shown_message());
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
    IiifError => iiif_error,
    IdError => id_error,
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
            job_error(&JobError::Pipeline(PipelineError::Model(ModelError::NoAmbient))).status,
            UNPROCESSABLE
        );
    }

    #[test]
    fn a_full_disk_is_507_with_retry_after_everywhere_it_can_happen() {
        use std::io::Write;
        // /dev/full fails every write with ENOSPC, as a full disk does.
        let full = || {
            std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap()
                .write_all(&[0; 16])
                .unwrap_err()
        };
        let errors: Vec<ApiError> = vec![
            JobError::io("/spool/upload-1", full()).into(),
            StoreError::io("/data/blobs/x", full()).into(),
            ArchiveError::Io(full()).into(),
            JobError::Capture(crate::capture::CaptureError::Io {
                name: "a.jpg".into(),
                source: full(),
            })
            .into(),
        ];
        for err in errors {
            assert_eq!(
                (err.status, err.code, err.retry_after),
                (StatusCode::INSUFFICIENT_STORAGE, "storage_full", Some(60))
            );
            // The fixed sentence, not the server path of the message.
            assert_eq!(
                err.shown_message(),
                "the server's storage is full; try again later"
            );
        }
        // Any other write error stays a storage error.
        let denied = std::io::Error::from(std::io::ErrorKind::PermissionDenied);
        let err: ApiError = JobError::io("/spool/x", denied).into();
        assert_eq!((err.status, err.code), (INTERNAL, "storage_error"));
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
