//! Tile routes: the compressed tile payload as stored (optionally with some
//! plane groups dropped; the stored payloads are the tile source's cache, see
//! `source`), and one relit tile (its core, no border) for deep-zoom clients,
//! through the one relit path (`render`). Both are immutable: strong ETags
//! from the bytes, `Cache-Control: immutable`, 304 on a matching
//! `If-None-Match` (`caching`).

use std::sync::Arc;

use axum::extract::{Path, RawQuery, State};
use axum::http::HeaderMap;
use axum::response::Response;

use super::caching::cached_response;
use super::error::{cpu_error, ApiError};
use super::params::{
    parse_format, parse_k, parse_level, parse_light, parse_planes, parse_tile_coordinate, QueryMap,
};
use super::source::StoredTile;
use super::textures::ready_archive;
use super::{AppState, CachedBody, TileKey};
use crate::codec::tile::GroupSet;
use crate::relit::RelightPlan;

/// `GET /v1/textures/{id}/tiles/{level}/{x}/{y}[?planes=color,coef]`.
pub async fn tile(
    State(state): State<Arc<AppState>>,
    Path((id, level, x, y)): Path<(String, String, String, String)>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let q = QueryMap::parse(raw.as_deref());
    let groups = parse_planes(q.get("planes"))?;
    let (level, x, y) = (
        parse_level(&level)?,
        parse_tile_coordinate(&x)?,
        parse_tile_coordinate(&y)?,
    );
    let open = ready_archive(&state, &id).await?;
    let key = TileKey {
        texture: open.texture,
        level,
        x,
        y,
        groups,
    };
    let tile = match state.caches.tiles.get(&key) {
        Some(tile) => tile,
        None => {
            let stored = super::source::stored(&state, &open, level, x, y).await?;
            if groups == GroupSet::ALL {
                stored
            } else {
                let kept = state
                    .cpu
                    .run(move || crate::codec::tile::select_groups(&stored.bytes, groups))
                    .await
                    .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
                let tile = Arc::new(StoredTile::new(kept.into()));
                state
                    .caches
                    .tiles
                    .insert(key, tile.clone(), tile.bytes.len() as u64 + 128);
                tile
            }
        }
    };
    let body = CachedBody {
        etag: tile.etag().to_string(),
        bytes: tile.bytes.clone(),
    };
    Ok(cached_response(&headers, &body, "application/octet-stream", &[]))
}

/// `GET /v1/textures/{id}/tiles/{level}/{x}/{y}/relit.png|relit.jpg|relit.webp?light=…[&k=][&quality=]`.
pub async fn relit_tile(
    State(state): State<Arc<AppState>>,
    Path((id, level, x, y, file)): Path<(String, String, String, String, String)>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let ext = match file.as_str() {
        "relit.png" => "png",
        "relit.jpg" | "relit.jpeg" => "jpeg",
        "relit.webp" => "webp",
        _ => {
            return Err(ApiError::not_found(format!(
                "no tile resource '{file}' (use relit.png, relit.jpg, relit.webp)"
            )))
        }
    };
    let q = QueryMap::parse(raw.as_deref());
    let light = parse_light(q.get("light"))?;
    let k = parse_k(q.get("k"))?;
    let format = parse_format(Some(ext), q.get("quality"))?;
    let (level, x, y) = (
        parse_level(&level)?,
        parse_tile_coordinate(&x)?,
        parse_tile_coordinate(&y)?,
    );
    let open = ready_archive(&state, &id).await?;
    let core = crate::relit::tile_core(&open.index.manifest, level, x, y)?;
    let plan = RelightPlan {
        level,
        source: core,
        width: core.w,
        height: core.h,
    };
    super::render::relit(&state, open, plan, &light, k, format, &headers).await
}
