//! Tile routes: the compressed tile payload as stored (optionally with some
//! plane groups dropped), and one relit tile (its core, no border) for
//! deep-zoom clients. Both are immutable: strong ETags from the bytes,
//! `Cache-Control: immutable`, 304 on a matching `If-None-Match`.

use std::sync::Arc;

use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::error::{cpu_error, ApiError};
use super::params::{
    parse_format, parse_k, parse_level, parse_light, parse_planes, parse_tile_coordinate, QueryMap,
};
use super::relight::relit_response;
use super::render::{self, LightKey, RelightPlan};
use super::textures::ready_archive;
use super::{AppState, CachedBody, DecodedKey, RelitKey, TileKey};
use crate::archive::ArchiveError;
use crate::codec::tile::GroupSet;

/// The Cache-Control of everything derived from an immutable texture.
pub(crate) const IMMUTABLE: &str = "public, max-age=31536000, immutable";

/// Strong ETag of some bytes: the first 128 bits of their SHA-256.
pub(crate) fn etag_of(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    format!("\"{}\"", hex::encode(&digest[..16]))
}

/// True when `If-None-Match` lists this ETag (or `*`); weak prefixes are
/// ignored, as the weak comparison of RFC 9110 requires for this header.
pub(crate) fn not_modified(headers: &HeaderMap, etag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(|t| t.trim().trim_start_matches("W/"))
        .any(|t| t == "*" || t == etag)
}

/// A 200 with the body, or a 304, with the immutable caching headers.
pub(crate) fn cached_response(
    headers: &HeaderMap,
    body: &CachedBody,
    content_type: &'static str,
    extra: &[(header::HeaderName, String)],
) -> Response {
    let mut response = if not_modified(headers, &body.etag) {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        let mut r = body.bytes.clone().into_response();
        r.headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
        r
    };
    let h = response.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&body.etag) {
        h.insert(header::ETAG, v);
    }
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static(IMMUTABLE));
    for (name, value) in extra {
        if let Ok(v) = HeaderValue::from_str(value) {
            h.insert(name.clone(), v);
        }
    }
    response
}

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
    let body = match state.caches.tiles.get(&key) {
        Some(body) => body,
        None => {
            if level as usize >= open.index.manifest.levels.len() {
                return Err(ArchiveError::NoSuchLevel(level).into());
            }
            let range = open
                .index
                .tile_range(level, x, y)?
                .ok_or(ArchiveError::NoSuchTile { level, x, y })?;
            let stored = open.source.read_range_async(range).await?;
            let bytes = if groups == GroupSet::ALL {
                stored
            } else {
                let kept = state
                    .cpu
                    .run(move || crate::codec::tile::select_groups(&stored, groups))
                    .await
                    .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
                bytes::Bytes::from(kept)
            };
            let body = Arc::new(CachedBody {
                etag: etag_of(&bytes),
                bytes,
            });
            state
                .caches
                .tiles
                .insert(key, body.clone(), body.bytes.len() as u64 + 128);
            body
        }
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
    let core = render::tile_core(&open.index.manifest, level, x, y)?;
    let key = RelitKey {
        texture: open.texture,
        plan: RelightPlan {
            level,
            source: core,
            width: core.w,
            height: core.h,
        },
        light: LightKey::of(&light),
        k: k.to_bits(),
        format,
    };
    if let Some(body) = state.caches.relit.get(&key) {
        return Ok(relit_response(&headers, &body, &key));
    }
    let decoded_key = DecodedKey {
        texture: open.texture,
        level,
        x,
        y,
    };
    let maps = match state.caches.decoded.get(&decoded_key) {
        Some(maps) => maps,
        None => {
            let reader = open.clone();
            let maps = state
                .cpu
                .run(move || crate::archive::read_region(&reader.index, &reader.source, level, core))
                .await
                .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
            let maps = Arc::new(maps);
            let bytes = (maps.color.len() + maps.coef.len()) as u64 * 2 + 256;
            state.caches.decoded.insert(decoded_key, maps.clone(), bytes);
            maps
        }
    };
    let space = open.index.manifest.value_space;
    let encoded = state
        .cpu
        .run(move || -> Result<Vec<u8>, render::RenderError> {
            let light = key.light.light()?;
            let image = render::relight_maps(&maps, core.w, core.h, &light, k)?;
            render::encode(&image, space, format)
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    let body = Arc::new(CachedBody {
        etag: etag_of(&encoded),
        bytes: encoded.into(),
    });
    state
        .caches
        .relit
        .insert(key, body.clone(), body.bytes.len() as u64 + 256);
    Ok(relit_response(&headers, &body, &key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn etags_are_strong_content_hashes() {
        let a = etag_of(b"tile");
        assert_eq!(a.len(), 34);
        assert!(a.starts_with('"') && a.ends_with('"'));
        assert_eq!(a, etag_of(b"tile"));
        assert_ne!(a, etag_of(b"tile2"));
    }

    #[test]
    fn if_none_match_lists_and_weak_tags() {
        let tag = etag_of(b"x");
        let mut h = HeaderMap::new();
        assert!(!not_modified(&h, &tag));
        h.insert(
            header::IF_NONE_MATCH,
            HeaderValue::from_str(&format!("\"other\", W/{tag}")).unwrap(),
        );
        assert!(not_modified(&h, &tag));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("\"other\""));
        assert!(!not_modified(&h, &tag));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("*"));
        assert!(not_modified(&h, &tag));
    }
}
