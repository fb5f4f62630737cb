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
//!
//! A model-ladder texture (version 3) is served as the export writes it,
//! `type: "hsh"` with 9 plane images (`interchange::relight_hsh`): each tile
//! projected onto HSH order 3 with one material over every level, found by
//! a pass over every tile on the first request and kept with the open
//! archive ([`hsh_material`]).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::Response;

use super::caching::{cached_response, etag_of};
use super::error::{cpu_error, ApiError};
use super::params::{parse_level, parse_tile_coordinate};
use super::textures::ready_archive;
use super::{AppState, CachedBody, OpenArchive, ResponseKey};
use crate::archive::{decode_checked, ArchiveError};
use crate::codec::tile::GroupSet;
use crate::interchange::relight_hsh;
use crate::interchange::relight_web::{self as web, DeepZoom, Material};
use crate::model::{QuantMaps, QuantParams, TERMS};
use tokio::sync::OnceCell;

/// The JPEG quality of served planes: `relume export`'s default.
pub const SERVED_QUALITY: u8 = 95;

/// The Deep Zoom geometry of a stored texture, if its levels are the full
/// chain down to 1×1 (every archive relume writes).
fn geometry(open: &OpenArchive) -> Result<DeepZoom, ApiError> {
    let m = &open.index.manifest;
    // the web format has one range per plane; a version-2 texture records
    // its tiles' in the storage summary (written before it: none); a
    // ladder texture's are found from its tiles ([`hsh_material`])
    if !m.is_ladder() && single_quant(open)?.is_none() {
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

/// Plane images of the texture's web format: 3 (`type: "ptm"`), or 9 for
/// a model ladder (`type: "hsh"`).
fn images_of(open: &OpenArchive) -> usize {
    if open.index.manifest.is_ladder() {
        relight_hsh::HSH_TERMS
    } else {
        3
    }
}

/// Plane image index of `plane_N` + `suffix`, N in 0..images (one digit).
fn plane_of(name: &str, suffix: &str, images: usize) -> Option<usize> {
    let n = name.strip_prefix("plane_")?.strip_suffix(suffix)?;
    let n: usize = (n.len() == 1).then(|| n.parse().ok()).flatten()?;
    (n < images).then_some(n)
}

fn unknown(name: &str, images: usize) -> ApiError {
    ApiError::not_found(format!(
        "no web-format file '{}' (info.json, plane_N.dzi or plane_N_files/{{level}}/{{x}}_{{y}}.jpg, N in 0..{images})",
        name.chars().take(64).collect::<String>()
    ))
}

/// A model-ladder texture's material of its live `type: "hsh"` folder:
/// every plane's range over every tile (the export's pass one,
/// [`relight_hsh::deepzoom_material`]), found once per open archive on the
/// CPU pool.
async fn hsh_material(state: &Arc<AppState>, open: &Arc<OpenArchive>) -> Result<Arc<Material>, ApiError> {
    if let Some(m) = open.hsh_material.get() {
        return Ok(m.clone());
    }
    let source = open.clone();
    let material = state
        .cpu
        .run(move || {
            relight_hsh::deepzoom_material(&source.index, &source.source, 0)
                .map(|(m, _)| m)
                .map_err(|e| ArchiveError::Corrupt(format!("the HSH view of the texture: {e}")))
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    Ok(open.hsh_material.get_or_init(|| Arc::new(material)).clone())
}

/// Deep Zoom tiles of the live `type: "hsh"` folder being made now, each a
/// once-cell its requests share: a viewer asks for a tile's 9 plane images
/// at once, and one projection of the stored tile makes all 9.
#[derive(Default)]
pub struct WebTiles {
    flights: Mutex<HashMap<WebTileKey, Arc<WebFlight>>>,
    projections: AtomicU64,
}

/// A Deep Zoom tile of a texture: (texture, level, x, y).
type WebTileKey = (uuid::Uuid, u32, u32, u32);

/// One Deep Zoom tile being made: its plane images, once made.
type WebFlight = OnceCell<Arc<Vec<Arc<CachedBody>>>>;

impl WebTiles {
    /// Deep Zoom tiles projected since start (a metric; the single-flight
    /// test counts them).
    pub fn projections(&self) -> u64 {
        self.projections.load(Ordering::Relaxed)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<WebTileKey, Arc<WebFlight>>> {
        self.flights.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Plane image `image` of Deep Zoom tile `dz_level`/`x`_`y` of a ladder
/// texture's HSH view: from the response cache, else every plane image of
/// the tile made by one projection of stored tile (`stored_level`, x, y)
/// (single flight) and kept in the response cache.
async fn web_plane(
    state: &Arc<AppState>,
    open: &Arc<OpenArchive>,
    (dz_level, x, y): (u32, u32, u32),
    stored_level: u32,
    image: usize,
    dz: &DeepZoom,
) -> Result<Arc<CachedBody>, ApiError> {
    let key = |image: usize| ResponseKey::WebPlane {
        texture: open.texture,
        level: dz_level,
        x,
        y,
        image: image as u8,
    };
    if let Some(body) = state.caches.relit.get(&key(image)) {
        return Ok(body);
    }
    let tile_key = (open.texture, dz_level, x, y);
    let cell = state.caches.web_tiles.lock().entry(tile_key).or_default().clone();
    let made = cell
        .get_or_try_init(|| async {
            let material = hsh_material(state, open).await?;
            let claimed = super::source::claim::<crate::relit::ladder::PlacedTile>(
                state,
                open,
                stored_level,
                &[(x, y)],
            )
            .await?;
            let (source, dz) = (open.clone(), *dz);
            let images = images_of(open);
            let bodies = state
                .cpu
                .run(move || -> Result<Vec<Arc<CachedBody>>, ApiError> {
                    let placed = claimed.decode(&source.index)?.pop().expect("one tile claimed");
                    let jpegs = relight_hsh::deepzoom_tile_images(
                        &source.index,
                        &placed.tile,
                        (stored_level, x, y),
                        (&dz, dz_level),
                        &material,
                        0..images,
                        SERVED_QUALITY,
                    )
                    .map_err(|e| ArchiveError::Corrupt(format!("tile {stored_level}/{x}/{y}: {e}")))?;
                    Ok(jpegs
                        .into_iter()
                        .map(|jpeg| {
                            Arc::new(CachedBody {
                                etag: etag_of(&jpeg),
                                bytes: jpeg.into(),
                            })
                        })
                        .collect())
                })
                .await
                .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
            state.caches.web_tiles.projections.fetch_add(1, Ordering::Relaxed);
            for (i, body) in bodies.iter().enumerate() {
                state
                    .caches
                    .relit
                    .insert(key(i), body.clone(), body.bytes.len() as u64 + 256);
            }
            Ok::<_, ApiError>(Arc::new(bodies))
        })
        .await
        .cloned();
    // the flight ends with its first answer (or error): later requests
    // read the response cache, or make the tile again once it has left it
    {
        let mut flights = state.caches.web_tiles.lock();
        if flights.get(&tile_key).is_some_and(|c| Arc::ptr_eq(c, &cell)) {
            flights.remove(&tile_key);
        }
    }
    let made = made?;
    made.get(image)
        .cloned()
        .ok_or_else(|| unknown(&format!("plane_{image}"), made.len()))
}

/// `GET /v1/textures/{id}/relight/{file}`: `info.json` or `plane_N.dzi`.
pub async fn descriptor(
    State(state): State<Arc<AppState>>,
    Path((id, file)): Path<(String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let is_info = file == "info.json";
    let open = ready_archive(&state, &id).await?;
    let images = images_of(&open);
    if !is_info && plane_of(&file, ".dzi", images).is_none() {
        return Err(unknown(&file, images));
    }
    let dz = geometry(&open)?;
    let m = &open.index.manifest;
    let (bytes, content_type) = if is_info {
        if m.value_space == crate::model::ValueSpace::Linear {
            return Err(ApiError::not_found(
                "no web-format view of this texture: it was fitted in linear light, which the format's viewers show unencoded",
            ));
        }
        let info = if m.is_ladder() {
            let material = hsh_material(&state, &open).await?;
            relight_hsh::deepzoom_info(&open.index, 0, SERVED_QUALITY, (*material).clone())
                .map_err(|e| ArchiveError::Corrupt(format!("the HSH view of the texture: {e}")))?
        } else {
            let params = single_quant(&open)?.expect("geometry checked it");
            web::deepzoom_info(&dz, &params, SERVED_QUALITY, &m.lights)
        };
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
    let open = ready_archive(&state, &id).await?;
    let images = images_of(&open);
    let image = plane_of(&dir, "_files", images).ok_or_else(|| unknown(&dir, images))?;
    let (x, y) = file
        .strip_suffix(".jpg")
        .and_then(|s| s.split_once('_'))
        .ok_or_else(|| unknown(&file, images))?;
    let (level, x, y) = (
        parse_level(&level)?,
        parse_tile_coordinate(x)?,
        parse_tile_coordinate(y)?,
    );
    let dz = geometry(&open)?;
    let top = dz.top_level();
    if level > top {
        return Err(ArchiveError::NoSuchTile { level, x, y }.into());
    }
    let stored_level = top - level;
    if open.index.manifest.is_ladder() {
        let body = web_plane(&state, &open, (level, x, y), stored_level, image, &dz).await?;
        return Ok(cached_response(&headers, &body, "image/jpeg", &[]));
    }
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
