//! The relight web format served live, in the Deep Zoom layout
//! (docs/INTERCHANGE.md §2), so OpenLIME's `rti` layer (layout `deepzoom1px`)
//! can read a texture straight from the server:
//!
//! - `GET /v1/textures/{id}/relight/info.json` and `.../relight/plane_N.dzi`;
//! - `GET /v1/textures/{id}/relight/plane_N_files/{level}/{x}_{y}.jpg`.
//!
//! Deep Zoom level d is relume level (top − d), tile (x, y) its stored tile
//! (x, y) with the border as the overlap, so one tile answer reads one stored
//! tile (through the tile cache) and the material depends on the manifest
//! alone: the bytes equal `relume export --format relight --layout deepzoom`
//! at the default quality. Every answer is immutable: strong ETag,
//! `Cache-Control: immutable`, 304 on a matching `If-None-Match`.
//!
//! A version-2 texture (each tile quantised on its own) is served from the
//! one range per plane its manifest's storage summary records
//! (docs/FORMAT.md §5.5): each tile's values are decoded with the tile's own
//! quantisation and quantised again with that range; the overlap texels are
//! the stored tile's border (in version 2 the neighbours' values in this
//! tile's quantisation), and the export reads each Deep Zoom tile the same
//! way from its stored tile, so the two are the same bytes in both versions.

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::Response;

use super::caching::{cached_response, etag_of};
use super::error::{cpu_error, ApiError};
use super::params::{parse_level, parse_tile_coordinate};
use super::textures::ready_archive;
use super::{AppState, CachedBody, OpenArchive};
use crate::archive::{decode_checked, ArchiveError};
use crate::codec::tile::GroupSet;
use crate::interchange::relight_web::{self as web, DeepZoom};
use crate::model::{QuantMaps, QuantParams, TERMS};

/// The JPEG quality of served planes: `relume export`'s default.
pub const SERVED_QUALITY: u8 = 95;

/// The Deep Zoom geometry of a stored texture, if its levels are the full
/// chain down to 1×1 (every archive relume writes).
fn geometry(open: &OpenArchive) -> Result<DeepZoom, ApiError> {
    let m = &open.index.manifest;
    // the web format has one range per plane; a version-2 texture records
    // its tiles' in the storage summary (written before it: none)
    if single_quant(open)?.is_none() {
        return Err(ApiError::not_found(
            "no web-format view of this texture: its tiles are quantised each on its own (format version 2) \
             and its manifest records no range per plane (an archive written before the storage summary); \
             use `relume export --format relight`",
        ));
    }
    let dz = DeepZoom::new(m.width, m.height, m.tile_size, m.border)
        .map_err(|e| ApiError::not_found(format!("no web-format view of this texture: {e}")))?;
    if m.levels.len() != dz.top_level() as usize + 1 {
        return Err(ApiError::not_found(format!(
            "no web-format view of this texture: it stores {} levels, Deep Zoom needs {}",
            m.levels.len(),
            dz.top_level() + 1
        )));
    }
    Ok(dz)
}

/// The texture's one quantisation per plane ([`crate::archive::Manifest::single_quant`]).
fn single_quant(open: &OpenArchive) -> Result<Option<QuantParams>, ApiError> {
    Ok(open.index.manifest.single_quant()?)
}

/// Plane image index of `plane_N` + `suffix`, N in 0..3.
fn plane_of(name: &str, suffix: &str) -> Option<usize> {
    let n = name.strip_prefix("plane_")?.strip_suffix(suffix)?;
    matches!(n, "0" | "1" | "2").then(|| n.parse().ok()).flatten()
}

fn unknown(name: &str) -> ApiError {
    ApiError::not_found(format!(
        "no web-format file '{}' (info.json, plane_N.dzi or plane_N_files/{{level}}/{{x}}_{{y}}.jpg, N in 0..3)",
        name.chars().take(64).collect::<String>()
    ))
}

/// `GET /v1/textures/{id}/relight/{file}`: `info.json` or `plane_N.dzi`.
pub async fn descriptor(
    State(state): State<Arc<AppState>>,
    Path((id, file)): Path<(String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let is_info = file == "info.json";
    if !is_info && plane_of(&file, ".dzi").is_none() {
        return Err(unknown(&file));
    }
    let open = ready_archive(&state, &id).await?;
    open.index.manifest.require_ptm("the relight web format")?;
    let dz = geometry(&open)?;
    let m = &open.index.manifest;
    let (bytes, content_type) = if is_info {
        if m.value_space == crate::model::ValueSpace::Linear {
            return Err(ApiError::not_found(
                "no web-format view of this texture: it was fitted in linear light, which the format's viewers show unencoded",
            ));
        }
        let params = single_quant(&open)?.expect("geometry checked it");
        let info = web::deepzoom_info(&dz, &params, SERVED_QUALITY, &m.lights);
        let bytes = serde_json::to_vec_pretty(&info).map_err(|e| {
            ApiError::new(
                axum::http::StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                e.to_string(),
            )
        })?;
        (bytes, "application/json")
    } else {
        (dz.dzi("jpg").into_bytes(), "application/xml")
    };
    let body = CachedBody {
        etag: etag_of(&bytes),
        bytes: bytes.into(),
    };
    Ok(cached_response(&headers, &body, content_type, &[]))
}

/// `GET /v1/textures/{id}/relight/{dir}/{level}/{file}`: tile `{x}_{y}.jpg`
/// of `plane_N_files` at Deep Zoom level `level`.
pub async fn tile(
    State(state): State<Arc<AppState>>,
    Path((id, dir, level, file)): Path<(String, String, String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let image = plane_of(&dir, "_files").ok_or_else(|| unknown(&dir))?;
    let (x, y) = file
        .strip_suffix(".jpg")
        .and_then(|s| s.split_once('_'))
        .ok_or_else(|| unknown(&file))?;
    let (level, x, y) = (
        parse_level(&level)?,
        parse_tile_coordinate(x)?,
        parse_tile_coordinate(y)?,
    );
    let open = ready_archive(&state, &id).await?;
    open.index.manifest.require_ptm("the relight web format")?;
    let dz = geometry(&open)?;
    let top = dz.top_level();
    if level > top {
        return Err(ArchiveError::NoSuchTile { level, x, y }.into());
    }
    let stored_level = top - level;
    let stored = super::source::stored(&state, &open, stored_level, x, y).await?;
    let body = state
        .cpu
        .run(move || -> Result<CachedBody, ApiError> {
            let (_, tile) =
                decode_checked(&open.index, &stored.bytes, stored_level, x, y, GroupSet::RELIGHT)?;
            let params = single_quant(&open)?.expect("geometry checked it");
            let maps = if open.index.manifest.per_tile_quantisation() {
                // each tile's own quantisation, then the texture's one range
                // per plane, as the export quantises the levels it reads
                crate::archive::tile_values(&tile, &params)?
                    .quantise_with(params)
                    .dequantise()
            } else {
                let missing =
                    || ArchiveError::Corrupt(format!("tile {stored_level}/{x}/{y} lacks a plane group"));
                let color = tile.color.as_ref().ok_or_else(missing)?;
                let coef = tile.coef.as_ref().ok_or_else(missing)?;
                let n = tile.texels();
                // the stored rectangle, overlap included, interleaved as maps
                let mut maps = QuantMaps {
                    width: tile.width,
                    height: tile.height,
                    params,
                    color: vec![0; n * 3],
                    coef: vec![0; n * TERMS],
                };
                for t in 0..n {
                    for c in 0..3 {
                        maps.color[t * 3 + c] = color[c * n + t];
                    }
                    for j in 0..TERMS {
                        maps.coef[t * TERMS + j] = coef[j * n + t];
                    }
                }
                maps.dequantise()
            };
            let material = web::material_for_params(&params);
            let jpeg = web::encode_tile(&maps, &material, image, SERVED_QUALITY)
                .map_err(|e| ArchiveError::Corrupt(format!("tile {stored_level}/{x}/{y}: {e}")))?;
            Ok(CachedBody {
                etag: etag_of(&jpeg),
                bytes: jpeg.into(),
            })
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    Ok(cached_response(&headers, &body, "image/jpeg", &[]))
}
