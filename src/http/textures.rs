//! Texture routes: upload (`POST /v1/textures`), list, get (the manifest),
//! change visibility (PATCH), delete; and [`ready_archive`], the shared "open this texture's archive"
//! step of the tile and relight routes.

use std::sync::Arc;

use axum::extract::{Extension, FromRequest, Path, RawQuery, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use futures::TryStreamExt;
use serde_json::{json, Value};

use super::auth::ListAccess;
use super::error::{cpu_error, ApiError};
use super::params::{parse_id, parse_paging, parse_sha256, QueryMap};
use super::{AppState, OpenArchive};
use crate::interchange::normal_maps::NormalMapError;
use crate::jobs::{self, JobError, Part};
use crate::store::{now_ms, rfc3339, BlobSource, StoreError, TextureRow, TextureState, Visibility};

/// `POST /v1/textures`: a capture archive as the body, or a multipart form
/// (of capture files, or of normal/albedo/specular maps: [`MapsForm`]).
pub async fn upload(
    State(state): State<Arc<AppState>>,
    RawQuery(raw): RawQuery,
    req: Request,
) -> Result<Response, ApiError> {
    let q = QueryMap::parse(raw.as_deref());
    let mut options = jobs::params::parse(q.get("bits"), q.get("color"), q.get("tile"))?;
    jobs::params::parse_normals(&mut options, q.get("normals"))?;
    jobs::params::parse_max_error(&mut options, q.get("max_error"))?;
    jobs::params::parse_model(&mut options, q.get("model"))?;
    let name = q.get("name").map(str::to_string).filter(|n| !n.is_empty());
    let visibility = match q.get("visibility") {
        None | Some("") => state.config.default_visibility,
        Some(v) => parse_visibility(v)?,
    };
    let limit = state.config.limits.upload_bytes;
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit) {
        return Err(JobError::TooLarge { limit }.into());
    }
    let spool = state.jobs.spool.clone();
    let upload = if is_multipart(req.headers()) {
        let form = axum::extract::Multipart::from_request(req, &())
            .await
            .map_err(|e| ApiError::from(JobError::Body(e.body_text())))?;
        receive_form(&state, form).await?
    } else {
        let declared_ptm = is_ptm_type(req.headers());
        let declared_rti = content_type_is(req.headers(), "application/x-rti");
        let body = req.into_body().into_data_stream();
        let spooled = jobs::spool_stream(&spool, body, limit).await?;
        if declared_ptm {
            refuse_unless_ptm(spooled.path()).await?;
        }
        if declared_rti
            && !crate::pipeline::is_rti_file(spooled.path())
                .map_err(|e| ApiError::from(JobError::io(spooled.path(), e)))?
        {
            return Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                "bad_rti",
                "the body is declared application/x-rti but does not start with #HSH (the comment RTIBuilder writes)",
            ));
        }
        spooled
    };
    let submitted = jobs::submit(&state.jobs, upload, &options, name, visibility).await?;
    let status = if submitted.created {
        StatusCode::ACCEPTED
    } else {
        StatusCode::OK
    };
    let body = json!({"texture_id": submitted.texture_id, "job_id": submitted.job_id});
    let location = format!("/v1/textures/{}", submitted.texture_id);
    Ok((status, [(header::LOCATION, location)], Json(body)).into_response())
}

/// `public` or `private`; 400 `bad_parameter` otherwise.
fn parse_visibility(text: &str) -> Result<Visibility, ApiError> {
    Visibility::parse(text).ok_or_else(|| {
        super::params::RequestError::BadFilter {
            name: "visibility",
            value: text.chars().take(64).collect(),
            expected: "public or private",
        }
        .into()
    })
}

/// `Content-Type: application/x-ptm`: the body must be a `.ptm` (one is also
/// recognised by its magic without the header).
fn is_ptm_type(headers: &HeaderMap) -> bool {
    content_type_is(headers, "application/x-ptm")
}

/// Whether the request's `Content-Type` is `media_type` (lower case), any case
/// and parameters aside.
fn content_type_is(headers: &HeaderMap, media_type: &str) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.trim_start().to_ascii_lowercase().starts_with(media_type))
}

/// A body declared as `.ptm` that does not start like one: refused as such.
async fn refuse_unless_ptm(path: &std::path::Path) -> Result<(), ApiError> {
    let mut head = vec![0u8; 16];
    let got = {
        use tokio::io::AsyncReadExt;
        let mut f = tokio::fs::File::open(path)
            .await
            .map_err(|e| ApiError::from(JobError::io(path, e)))?;
        f.read(&mut head)
            .await
            .map_err(|e| ApiError::from(JobError::io(path, e)))?
    };
    head.truncate(got);
    match crate::interchange::ptm::read_header(&head) {
        Err(e @ crate::interchange::PtmError::NotPtm { .. }) => {
            Err(JobError::Pipeline(crate::pipeline::PipelineError::Ptm(e)).into())
        }
        _ => Ok(()),
    }
}

fn is_multipart(headers: &HeaderMap) -> bool {
    content_type_is(headers, "multipart/form-data")
}

/// Spools every file of the form (within the one upload budget) and packs them
/// into a tar. A part named `ambient` becomes `ambient.<its extension>`.
async fn receive_form(
    state: &AppState,
    mut form: axum::extract::Multipart,
) -> Result<jobs::Spooled, ApiError> {
    let limits = &state.config.limits;
    let spool = &state.jobs.spool;
    let mut parts = Vec::new();
    let mut used = 0u64;
    let mut spheres: Option<String> = None;
    let mut maps = MapsForm::default();
    while let Some(field) = form
        .next_field()
        .await
        .map_err(|e| ApiError::from(JobError::Body(e.body_text())))?
    {
        if let Some(name) = field
            .name()
            .filter(|n| MAP_FIELDS.contains(n))
            .map(str::to_string)
        {
            // A field of a maps form (normal, albedo, specular, …): kept apart.
            let file_name = field.file_name().map(str::to_string);
            match file_name {
                Some(file_name) => {
                    let file = spool_field(spool, field, limits.upload_bytes, &mut used).await?;
                    maps.file(&name, file_name, file)?;
                }
                None => {
                    let text = field
                        .text()
                        .await
                        .map_err(|e| ApiError::from(JobError::Body(e.body_text())))?;
                    maps.value(&name, text)?;
                }
            }
            continue;
        }
        let Some(file_name) = field.file_name().map(str::to_string) else {
            // A plain form value; `spheres` (highlight RTI, docs/CAPTURES.md).
            if field.name() == Some("spheres") {
                let text = field
                    .text()
                    .await
                    .map_err(|e| ApiError::from(JobError::Body(e.body_text())))?;
                spheres = Some(text);
            }
            continue;
        };
        let name = if field.name() == Some("ambient") {
            let ext = std::path::Path::new(&file_name)
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("png");
            format!("ambient.{ext}")
        } else {
            file_name
        };
        jobs::ingest::check_part_name(&name)?;
        if parts.len() as u64 >= limits.archive_entries {
            return Err(JobError::TooManyParts {
                limit: limits.archive_entries,
            }
            .into());
        }
        let file = spool_field(spool, field, limits.upload_bytes, &mut used).await?;
        parts.push(Part { name, file });
    }
    if !maps.is_empty() {
        if !parts.is_empty() || spheres.is_some() {
            return Err(maps_form_error(
                "the form mixes normal-map fields with capture files: send either a capture or maps",
            ));
        }
        return maps.bundle(spool, limits.upload_bytes).await;
    }
    if let Some(text) = spheres {
        // The circles travel as the capture's own capture.json, so the capture
        // reader (and the texture's hash) see them like any other capture's.
        let circles: Vec<String> = text
            .split(';')
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .map(|c| {
                c.parse::<crate::capture::sphere::Circle>()
                    .map(|c| c.to_string())
                    .map_err(|_| JobError::BadOption {
                        name: "spheres",
                        value: text.clone(),
                    })
            })
            .collect::<Result<_, _>>()?;
        if parts.iter().any(|p| p.name.eq_ignore_ascii_case("capture.json")) {
            return Err(ApiError::from(JobError::BadOption {
                name: "spheres",
                value: "give the spheres in the form or in capture.json, not both".into(),
            }));
        }
        let json = serde_json::json!({ "spheres": circles }).to_string();
        let body = futures::stream::once(async move { Ok::<_, String>(bytes::Bytes::from(json)) });
        let file =
            jobs::spool_stream(spool, Box::pin(body), limits.upload_bytes.saturating_sub(used)).await?;
        parts.push(Part {
            name: "capture.json".into(),
            file,
        });
    }
    Ok(jobs::pack_parts(spool, parts).await?)
}

/// The fields of a maps form (docs: src/http/README.md, `POST /v1/textures`).
const MAP_FIELDS: [&str; 6] = [
    "normal",
    "albedo",
    "specular",
    "shininess",
    "normal_convention",
    "normal_encoding",
];

/// Longest file name kept from a map part (it only names the map in messages
/// and titles the texture).
const MAX_MAP_NAME: usize = 128;

/// A form of maps as it arrives: spooled files and text values by field.
#[derive(Default)]
struct MapsForm {
    normal: Option<(String, jobs::Spooled)>,
    albedo: Option<(String, jobs::Spooled)>,
    specular_map: Option<(String, jobs::Spooled)>,
    specular: Option<String>,
    shininess: Option<String>,
    convention: Option<String>,
    encoding: Option<String>,
}

/// Spools one file field of a form within what is left of the whole form's
/// byte budget `limit` (`used` so far, counted up); past it, `TooLarge` names
/// the form's limit, not the remainder.
async fn spool_field(
    spool: &std::path::Path,
    field: axum::extract::multipart::Field<'_>,
    limit: u64,
    used: &mut u64,
) -> Result<jobs::Spooled, ApiError> {
    let stream = field.map_err(|e| e.body_text());
    let file = match jobs::spool_stream(spool, Box::pin(stream), limit - *used).await {
        Err(JobError::TooLarge { .. }) => return Err(JobError::TooLarge { limit }.into()),
        other => other?,
    };
    *used += file.bytes;
    Ok(file)
}

fn maps_form_error(message: impl Into<String>) -> ApiError {
    normal_maps_error(NormalMapError::BadBundle(message.into()))
}

fn normal_maps_error(err: NormalMapError) -> ApiError {
    JobError::Pipeline(crate::pipeline::PipelineError::NormalMaps(err)).into()
}

fn duplicate_field(name: &str) -> ApiError {
    maps_form_error(format!("the form has the field '{name}' twice"))
}

impl MapsForm {
    fn is_empty(&self) -> bool {
        self.normal.is_none()
            && self.albedo.is_none()
            && self.specular_map.is_none()
            && self.specular.is_none()
            && self.shininess.is_none()
            && self.convention.is_none()
            && self.encoding.is_none()
    }

    fn file(&mut self, field: &str, file_name: String, file: jobs::Spooled) -> Result<(), ApiError> {
        let name: String = file_name
            .chars()
            .filter(|c| !c.is_control())
            .take(MAX_MAP_NAME)
            .collect();
        let name = if name.is_empty() { field.to_string() } else { name };
        let slot = match field {
            "normal" => &mut self.normal,
            "albedo" => &mut self.albedo,
            "specular" if self.specular.is_none() => &mut self.specular_map,
            "specular" => return Err(duplicate_field(field)),
            _ => {
                return Err(maps_form_error(format!(
                    "the field '{field}' is a value, not a file"
                )))
            }
        };
        if slot.is_some() {
            return Err(duplicate_field(field));
        }
        *slot = Some((name, file));
        Ok(())
    }

    fn value(&mut self, field: &str, text: String) -> Result<(), ApiError> {
        let slot = match field {
            "specular" if self.specular_map.is_none() => &mut self.specular,
            "shininess" => &mut self.shininess,
            "normal_convention" => &mut self.convention,
            "normal_encoding" => &mut self.encoding,
            "specular" => return Err(duplicate_field(field)),
            _ => {
                return Err(maps_form_error(format!(
                    "the field '{field}' must be a file (a part with a filename)"
                )))
            }
        };
        if slot.is_some() {
            return Err(duplicate_field(field));
        }
        *slot = Some(text.trim().to_string());
        Ok(())
    }

    /// Parses the values and writes the bundle (header line + the maps' bytes,
    /// `interchange::normal_maps`) as the one spooled upload a job converts.
    async fn bundle(self, spool: &std::path::Path, limit: u64) -> Result<jobs::Spooled, ApiError> {
        use crate::interchange::normal_maps::{BundleHeader, BundledMap, NormalConvention, NormalEncoding};
        let Some(normal) = self.normal else {
            return Err(maps_form_error(
                "the form has maps fields but no 'normal' file (the normal map is required)",
            ));
        };
        let number = |name: &'static str, text: &str| -> Result<f64, ApiError> {
            text.parse::<f64>().map_err(|_| {
                normal_maps_error(NormalMapError::BadParameter {
                    name,
                    value: text.chars().take(64).collect(),
                    expected: "a number",
                })
            })
        };
        let specular = self
            .specular
            .as_deref()
            .map(|t| number("specular", t).map(|v| v as f32))
            .transpose()?;
        let shininess = self
            .shininess
            .as_deref()
            .map(|t| number("shininess", t))
            .transpose()?;
        let normal_convention = match self.convention.as_deref() {
            None | Some("") => NormalConvention::Gl,
            Some(t) => NormalConvention::parse(t).map_err(normal_maps_error)?,
        };
        let normal_encoding = match self.encoding.as_deref() {
            None | Some("") => NormalEncoding::Unsigned,
            Some(t) => NormalEncoding::parse(t).map_err(normal_maps_error)?,
        };
        let entry = |(name, file): &(String, jobs::Spooled)| BundledMap {
            name: name.clone(),
            bytes: file.bytes,
        };
        let header = BundleHeader {
            normal: entry(&normal),
            albedo: self.albedo.as_ref().map(entry),
            specular_map: self.specular_map.as_ref().map(entry),
            specular,
            shininess,
            normal_convention,
            normal_encoding,
        };
        let prefix = header.prefix();
        use futures::StreamExt;
        let mut pieces: Vec<futures::stream::BoxStream<'static, Result<bytes::Bytes, std::io::Error>>> =
            Vec::new();
        pieces.push(futures::stream::once(async move { Ok(bytes::Bytes::from(prefix)) }).boxed());
        let files = [Some(&normal), self.albedo.as_ref(), self.specular_map.as_ref()];
        for (_, spooled) in files.into_iter().flatten() {
            let path = spooled.path();
            let f = tokio::fs::File::open(path)
                .await
                .map_err(|e| ApiError::from(JobError::io(path, e)))?;
            pieces.push(tokio_util::io::ReaderStream::new(f).boxed());
        }
        let body = futures::stream::iter(pieces).flatten();
        // The maps were counted against the upload budget already; the
        // header line adds at most its bounded size.
        let budget = limit.saturating_add(crate::interchange::normal_maps::MAX_BUNDLE_HEADER as u64 + 64);
        let out = jobs::spool_stream(spool, Box::pin(body), budget).await?;
        // `normal`, `albedo`, `specular_map` (spooled parts) are removed on drop.
        Ok(out)
    }
}

/// The stored manifest of a texture as JSON: `None` before the fit wrote it;
/// a ready texture without one, or one that does not parse as a JSON object,
/// is damaged stored data (an error, not a texture with empty fields).
fn stored_manifest(row: &TextureRow) -> Result<Option<serde_json::Map<String, Value>>, StoreError> {
    let bad = |value: String| StoreError::BadValue {
        column: "textures.manifest",
        value,
    };
    let Some(text) = row.manifest.as_deref() else {
        return match row.state {
            TextureState::Ready => Err(bad(format!("texture {} is ready without a manifest", row.id))),
            _ => Ok(None),
        };
    };
    match serde_json::from_str(text) {
        Ok(Value::Object(m)) => Ok(Some(m)),
        Ok(_) => Err(bad(format!(
            "the manifest of texture {} is not a JSON object",
            row.id
        ))),
        Err(e) => Err(bad(format!(
            "the manifest of texture {} does not parse: {e}",
            row.id
        ))),
    }
}

/// One line of the texture list.
fn summary(row: &TextureRow) -> Result<Value, StoreError> {
    let manifest = stored_manifest(row)?;
    let field = |name: &str| {
        manifest
            .as_ref()
            .map_or(Value::Null, |m| m.get(name).cloned().unwrap_or(Value::Null))
    };
    Ok(json!({
        "id": row.id,
        "name": row.name,
        "state": row.state,
        "visibility": row.visibility,
        "created": rfc3339(row.created_at),
        "width": field("width"),
        "height": field("height"),
        "bits": field("bits"),
        "levels": manifest.as_ref().and_then(|m| m.get("levels").and_then(Value::as_array).map(Vec::len)),
        "archive_bytes": row.archive_bytes,
        "source_sha256": row.source_sha256,
    }))
}

/// `GET /v1/textures?limit=&cursor=`: newest first; `next_cursor` is the
/// cursor of the next page (null on the last page).
///
/// `GET /v1/textures?hash=SHA256[&bits=&color=&tile=]`: the textures fitted
/// from the archive with that SHA-256 (one page, `next_cursor` null), each
/// with its `job_id`; with any of `bits`, `color`, `tile` only the one an
/// upload with those options would find (defaults for the others), so a
/// client can skip an upload the server would not fit again.
///
/// Private textures are listed only to callers with a `read` token or more.
pub async fn list(
    State(state): State<Arc<AppState>>,
    access: Option<Extension<ListAccess>>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let public_only = !access.is_some_and(|a| a.private);
    let q = QueryMap::parse(raw.as_deref());
    if let Some(hash) = q.get("hash") {
        return by_hash(&state, &q, hash, public_only).await;
    }
    let (limit, cursor) = parse_paging(q.get("limit"), q.get("cursor"))?;
    let rows = state.meta().list_textures(cursor, limit, public_only).await?;
    let next = (rows.len() as u32 == limit)
        .then(|| rows.last().map(|r| r.id))
        .flatten();
    let items = rows.iter().map(summary).collect::<Result<Vec<Value>, _>>()?;
    Ok(Json(json!({"textures": items, "next_cursor": next})).into_response())
}

/// Textures from one archive: there is one per distinct set of fit options.
const MAX_BY_HASH: u32 = 500;

async fn by_hash(
    state: &AppState,
    q: &QueryMap,
    hash: &str,
    public_only: bool,
) -> Result<Response, ApiError> {
    let sha256 = parse_sha256(hash)?;
    let (bits, color, tile) = (q.get("bits"), q.get("color"), q.get("tile"));
    let (normals, max_error, model) = (q.get("normals"), q.get("max_error"), q.get("model"));
    let chosen = bits.is_some()
        || color.is_some()
        || tile.is_some()
        || normals.is_some()
        || max_error.is_some()
        || model.is_some();
    let fit_key = if chosen {
        let mut options = jobs::params::parse(bits, color, tile)?;
        jobs::params::parse_normals(&mut options, normals)?;
        jobs::params::parse_max_error(&mut options, max_error)?;
        jobs::params::parse_model(&mut options, model)?;
        Some(jobs::params::key(&options))
    } else {
        None
    };
    // One query: each texture comes with its newest job's id.
    let rows = state
        .meta()
        .textures_by_sha256(&sha256, MAX_BY_HASH, public_only)
        .await?;
    let mut items = Vec::new();
    for (row, job) in rows
        .iter()
        .filter(|(r, _)| fit_key.as_ref().is_none_or(|k| *k == r.fit_key))
    {
        let mut item = summary(row)?;
        if let Some(obj) = item.as_object_mut() {
            obj.insert("job_id".into(), json!(job));
        }
        items.push(item);
    }
    Ok(Json(json!({"textures": items, "next_cursor": null})).into_response())
}

/// The texture row, or 404.
async fn row(state: &AppState, id: &str) -> Result<TextureRow, ApiError> {
    let id = parse_id("texture", id)?;
    state
        .meta()
        .texture(id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no texture '{id}'")))
}

/// 409 for a texture that is not ready, naming its job's state.
async fn not_ready(state: &AppState, row: &TextureRow) -> ApiError {
    let job = state.meta().job_of_texture(row.id).await.ok().flatten();
    match (row.state, job) {
        (TextureState::Failed, Some(j)) => {
            let code = j.error_code.as_deref().unwrap_or("failed");
            ApiError::fit_failed(format!(
                "the fit of texture {} failed ({code}): {}",
                row.id,
                super::error::public_job_message(code, j.error_message.as_deref().unwrap_or(""))
            ))
        }
        (TextureState::Failed, None) => ApiError::fit_failed(format!("the fit of texture {} failed", row.id)),
        (_, Some(j)) => ApiError::not_ready(format!(
            "texture {} is being fitted: job {} is {} ({}, {:.0}%)",
            row.id,
            j.id,
            j.state.as_str(),
            j.stage,
            j.progress * 100.0
        )),
        (_, None) => ApiError::not_ready(format!("texture {} is not ready", row.id)),
    }
}

/// `GET /v1/textures/{id}`: the manifest plus id, name, state, created.
pub async fn get_one(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let row = row(&state, &id).await?;
    if row.state != TextureState::Ready {
        return Err(not_ready(&state, &row).await);
    }
    let mut object = stored_manifest(&row)?.unwrap_or_default();
    object.insert("id".into(), json!(row.id));
    object.insert("name".into(), json!(row.name));
    object.insert("state".into(), json!(row.state));
    object.insert("visibility".into(), json!(row.visibility));
    object.insert("created".into(), json!(rfc3339(row.created_at)));
    object.insert("archive_bytes".into(), json!(row.archive_bytes));
    Ok(Json(Value::Object(object)).into_response())
}

/// `GET /v1/textures/{id}/lights.lp`: the `.lp` found for a capture that had
/// none (from its spheres or `.dome`), as kept in the fit report; 404 when the
/// capture came with its own `.lp`.
pub async fn lights_lp(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let row = row(&state, &id).await?;
    if row.state != TextureState::Ready {
        return Err(not_ready(&state, &row).await);
    }
    let manifest: Value = serde_json::from_str(row.manifest.as_deref().unwrap_or("{}"))
        .map_err(|e| ApiError::internal(format!("stored manifest: {e}")))?;
    match manifest["fit"]["light_detection"]["lp"].as_str() {
        Some(lp) => Ok((
            [(axum::http::header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            lp.to_string(),
        )
            .into_response()),
        None => Err(ApiError::not_found(format!(
            "texture {} was fitted from its own .lp: no lights were detected",
            row.id
        ))),
    }
}

/// `DELETE /v1/textures/{id}`: 204, or 404.
pub async fn delete(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = parse_id("texture", &id)?;
    state.caches.forget(id);
    match jobs::remove_texture(&state.jobs, id).await? {
        Some(_) => {
            state.caches.forget(id);
            state.access.forget(id);
            Ok(StatusCode::NO_CONTENT.into_response())
        }
        None => Err(ApiError::not_found(format!("no texture '{id}'"))),
    }
}

/// `PATCH /v1/textures/{id}` `{"visibility": "public"|"private"}`: 200
/// `{"id","visibility"}`, or 404. Other replicas see the change within
/// `auth::VISIBILITY_TTL`.
pub async fn update(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    body: axum::body::Body,
) -> Result<Response, ApiError> {
    let id = parse_id("texture", &id)?;
    let v = super::tokens::small_json(body, r#"{"visibility": "private"}"#)
        .await?
        .unwrap_or(Value::Null);
    let visibility = match v.get("visibility").and_then(Value::as_str) {
        Some(text) => parse_visibility(text)?,
        None => {
            return Err(ApiError::bad_query(
                "the body names no visibility (public or private)",
            ))
        }
    };
    if !state.meta().set_visibility(id, visibility, now_ms()).await? {
        return Err(ApiError::not_found(format!("no texture '{id}'")));
    }
    state.access.forget(id);
    Ok(Json(json!({"id": id, "visibility": visibility})).into_response())
}

/// How long an opened archive is served from the cache without asking the
/// database whether its texture still exists: the bound within which a
/// texture deleted through another replica stops being served here (the
/// replica that deletes forgets it at once). Documented in `src/http/README.md`.
pub const ARCHIVE_RECHECK: std::time::Duration = std::time::Duration::from_secs(2);

/// The opened archive of a ready texture (cached; checked against the
/// database every [`ARCHIVE_RECHECK`]): 404 unknown, 409 not ready.
pub(crate) async fn ready_archive(state: &AppState, id: &str) -> Result<Arc<OpenArchive>, ApiError> {
    use std::sync::atomic::Ordering;
    let uuid = parse_id("texture", id)?;
    if let Some(open) = state.caches.index.get(&uuid) {
        let now = now_ms();
        if now - open.checked_at.load(Ordering::Relaxed) < ARCHIVE_RECHECK.as_millis() as i64 {
            return Ok(open);
        }
        let row = state.meta().texture(uuid).await?;
        let same = row.as_ref().is_some_and(|r| {
            r.state == TextureState::Ready && r.archive_key.as_deref() == Some(open.archive_key.as_str())
        });
        if same {
            open.checked_at.store(now, Ordering::Relaxed);
            return Ok(open);
        }
        // Deleted (or refitted) through another replica: drop every cached
        // piece of it, then answer as for an uncached texture.
        state.caches.forget(uuid);
        state.access.forget(uuid);
    }
    let row = row(state, id).await?;
    if row.state != TextureState::Ready {
        return Err(not_ready(state, &row).await);
    }
    let key = row
        .archive_key
        .clone()
        .ok_or_else(|| ApiError::internal(format!("texture {uuid} is ready without an archive")))?;
    let source = BlobSource::open(state.blobs().clone(), &key).await?;
    let opened = state
        .cpu
        .run(move || crate::archive::open(&source).map(|index| (index, source)))
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))?;
    let (index, source) = opened?;
    let tiles: u64 = index
        .manifest
        .levels
        .iter()
        .map(|l| l.tiles_x as u64 * l.tiles_y as u64)
        .sum();
    // The directory holds a few words per tile; the manifest is its JSON.
    let estimate = 4096 + tiles * 32 + row.manifest.as_ref().map_or(0, |m| m.len() as u64);
    let open = Arc::new(OpenArchive {
        texture: uuid,
        archive_key: key,
        index,
        source,
        checked_at: std::sync::atomic::AtomicI64::new(now_ms()),
        hsh_material: std::sync::OnceLock::new(),
    });
    state.caches.index.insert(uuid, open.clone(), estimate);
    Ok(open)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(state: TextureState, manifest: Option<&str>) -> TextureRow {
        TextureRow {
            id: uuid::Uuid::nil(),
            name: Some("t".into()),
            state,
            source_sha256: "ab".into(),
            fit_key: "k".into(),
            archive_key: None,
            archive_bytes: Some(7),
            manifest: manifest.map(str::to_string),
            visibility: Visibility::Public,
            created_at: 0,
            updated_at: 0,
        }
    }

    #[test]
    fn a_summary_reads_the_manifest_fields() {
        let ready = row(
            TextureState::Ready,
            Some(r#"{"width":5,"height":3,"bits":8,"levels":[{},{},{}]}"#),
        );
        let v = summary(&ready).unwrap();
        assert_eq!(
            (&v["width"], &v["height"], &v["bits"], &v["levels"]),
            (&json!(5), &json!(3), &json!(8), &json!(3))
        );
        // Before the fit there is no manifest yet: empty fields are the truth.
        let queued = summary(&row(TextureState::Pending, None)).unwrap();
        assert_eq!(
            (&queued["width"], &queued["levels"]),
            (&Value::Null, &Value::Null)
        );
    }

    #[test]
    fn an_unreadable_stored_manifest_is_an_error_with_a_code() {
        for bad in [
            row(TextureState::Ready, Some("{not json")),
            row(TextureState::Ready, Some("[1,2]")),
            row(TextureState::Ready, None),
        ] {
            let err = ApiError::from(summary(&bad).unwrap_err());
            assert_eq!(
                (err.status, err.code),
                (StatusCode::INTERNAL_SERVER_ERROR, "database_error"),
                "{:?}",
                bad.manifest
            );
            assert!(err.message.contains("textures.manifest"), "{}", err.message);
            assert!(stored_manifest(&bad).is_err());
        }
    }
}
