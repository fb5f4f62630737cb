//! The raw tile route, the GPU form of a tile:
//! `GET /v1/textures/{id}/tiles/{level}/{x}/{y}/raw[?planes=color,coef,residual]`
//! answers the tile's codes unfiltered (docs/FORMAT.md §8,
//! [`crate::codec::raw_tile`]), compressed for the wire with the best
//! `Content-Encoding` the client accepts (zstd, then gzip), so a browser or an
//! engine gets planes it can upload as they are, with no codec of its own.
//! Like every tile it is immutable: a strong ETag per representation,
//! `Cache-Control: immutable`, 304 on a matching `If-None-Match`. A
//! model-ladder tile (version 3) answers its own raw form (§8.1): every
//! plane of its rung, so `planes` may only be absent or `all` there.

use std::io::Write;
use std::sync::Arc;

use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue};
use axum::response::Response;

use super::caching::{cached_response, etag_of};
use super::error::{cpu_error, ApiError};
use super::params::{parse_level, parse_planes, parse_tile_coordinate, QueryMap};
use super::textures::ready_archive;
use super::{AppState, CachedBody};
use crate::archive::ArchiveError;
use crate::codec::raw_tile::{encode_raw, encode_raw_ladder};
use crate::codec::tile::{decode_tile_groups, GroupSet, TileGeometry};

/// Content codings of the raw form, best first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Coding {
    Zstd,
    Gzip,
    Identity,
}

impl Coding {
    fn name(self) -> Option<&'static str> {
        match self {
            Coding::Zstd => Some("zstd"),
            Coding::Gzip => Some("gzip"),
            Coding::Identity => None,
        }
    }

    /// The best coding `Accept-Encoding` allows (a coding listed with q=0 is
    /// refused; `*` allows any).
    pub(crate) fn negotiate(headers: &HeaderMap) -> Coding {
        let mut accepted = Vec::new();
        for value in headers.get_all(header::ACCEPT_ENCODING).iter() {
            let Ok(text) = value.to_str() else { continue };
            for item in text.split(',') {
                let mut parts = item.split(';');
                let name = parts.next().unwrap_or("").trim().to_ascii_lowercase();
                let refused = parts.any(|p| {
                    p.trim()
                        .strip_prefix("q=")
                        .and_then(|q| q.trim().parse::<f32>().ok())
                        .is_some_and(|q| q <= 0.0)
                });
                if !refused && !name.is_empty() {
                    accepted.push(name);
                }
            }
        }
        let any = accepted.iter().any(|n| n == "*");
        if any || accepted.iter().any(|n| n == "zstd") {
            Coding::Zstd
        } else if accepted.iter().any(|n| n == "gzip") {
            Coding::Gzip
        } else {
            Coding::Identity
        }
    }

    fn compress(self, raw: Vec<u8>) -> std::io::Result<Vec<u8>> {
        match self {
            Coding::Identity => Ok(raw),
            // Level 3 (zstd's default): a 258² tile of ten planes in a few
            // milliseconds, and most of the size of the stronger levels.
            Coding::Zstd => zstd::bulk::compress(&raw, 3),
            Coding::Gzip => {
                let mut enc = flate2::write::GzEncoder::new(
                    Vec::with_capacity(raw.len() / 2),
                    flate2::Compression::fast(),
                );
                enc.write_all(&raw)?;
                enc.finish()
            }
        }
    }
}

/// `GET /v1/textures/{id}/tiles/{level}/{x}/{y}/raw[?planes=…]`.
pub async fn raw_tile(
    State(state): State<Arc<AppState>>,
    Path((id, level, x, y)): Path<(String, String, String, String)>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let q = QueryMap::parse(raw.as_deref());
    let asked = q.get("planes");
    let groups = parse_planes(asked)?;
    let (level, x, y) = (
        parse_level(&level)?,
        parse_tile_coordinate(&x)?,
        parse_tile_coordinate(&y)?,
    );
    let open = ready_archive(&state, &id).await?;
    let m = &open.index.manifest;
    if m.is_ladder() {
        return ladder_raw_tile(&state, open, asked, (level, x, y), &headers).await;
    }
    let info = m.level(level).ok_or(ArchiveError::NoSuchLevel(level))?;
    let geom = TileGeometry::for_tile(info.width, info.height, m.tile_size, m.border, x, y)
        .ok_or(ArchiveError::NoSuchTile { level, x, y })?;
    let range = open
        .index
        .tile_range(level, x, y)?
        .ok_or(ArchiveError::NoSuchTile { level, x, y })?;
    let payload = open.source.read_range_async(range).await?;
    let coding = Coding::negotiate(&headers);
    let (max_texels, bits) = (m.max_tile_texels(), open.index.quant_params().bits);
    let (version, per_tile) = (m.version, m.per_tile_quantisation());
    // An explicit list must be there in full; by default, every group stored.
    // (`all` is every group the tile stores, as on the payload route)
    let require = asked.is_some() && groups != GroupSet::ALL;
    let body = state
        .cpu
        .run(move || -> Result<CachedBody, ApiError> {
            let tile = decode_tile_groups(&payload, max_texels, groups, require)?;
            // version 2: groups may be shallower than the manifest's deepest depth
            let bits_ok = if per_tile {
                tile.bits.count() <= bits.count()
            } else {
                tile.bits == bits
            };
            if tile.version as u32 != version
                || !bits_ok
                || tile.core_width != geom.core_width
                || tile.core_height != geom.core_height
                || tile.border != geom.border
            {
                return Err(ArchiveError::Corrupt(format!(
                    "tile {level}/{x}/{y} does not have the geometry the manifest gives"
                ))
                .into());
            }
            if tile.color.is_none() && tile.coef.is_none() && tile.residual.is_none() && tile.normal.is_none()
            {
                return Err(ArchiveError::Corrupt(format!("tile {level}/{x}/{y} holds no planes")).into());
            }
            coded_body(encode_raw(&tile), coding, (level, x, y))
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    Ok(raw_response(&headers, &body, coding))
}

/// The body of one representation: the raw bytes compressed for the wire,
/// with one strong ETag per representation (the identity bytes' hash,
/// marked with the coding).
fn coded_body(raw: Vec<u8>, coding: Coding, (level, x, y): (u32, u32, u32)) -> Result<CachedBody, ApiError> {
    let base = etag_of(&raw);
    let etag = match coding.name() {
        Some(c) => format!("{}-{c}\"", base.trim_end_matches('"')),
        None => base,
    };
    let bytes = coding
        .compress(raw)
        .map_err(|e| ApiError::internal(format!("compressing tile {level}/{x}/{y}: {e}")))?;
    Ok(CachedBody {
        bytes: bytes.into(),
        etag,
    })
}

fn raw_response(headers: &HeaderMap, body: &CachedBody, coding: Coding) -> Response {
    let mut response = cached_response(headers, body, "application/vnd.relume.raw-tile", &[]);
    let h = response.headers_mut();
    h.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    if let Some(c) = coding.name() {
        h.insert(header::CONTENT_ENCODING, HeaderValue::from_static(c));
    }
    response
}

/// The raw form of a version-3 tile (docs/FORMAT.md §8.1), decoded by the
/// ladder reader (which checks its geometry against the manifest's) through
/// the tile source's decoded cache.
async fn ladder_raw_tile(
    state: &Arc<AppState>,
    open: Arc<super::OpenArchive>,
    asked: Option<&str>,
    (level, x, y): (u32, u32, u32),
    headers: &HeaderMap,
) -> Result<Response, ApiError> {
    if let Some(a) = asked.filter(|a| a.trim() != "all") {
        return Err(ApiError::new(
            axum::http::StatusCode::BAD_REQUEST,
            "bad_planes",
            format!(
                "planes '{}': a model-ladder tile's raw form holds every plane of its rung; \
                 ask without planes (or planes=all)",
                a.chars().take(64).collect::<String>()
            ),
        ));
    }
    open.index
        .tile_range(level, x, y)?
        .ok_or(ArchiveError::NoSuchTile { level, x, y })?;
    // the decoded tile through the tile source: shared with the relit
    // routes' decoded cache and single flight
    let claimed =
        super::source::claim::<crate::relit::ladder::PlacedTile>(state, &open, level, &[(x, y)]).await?;
    let coding = Coding::negotiate(headers);
    let body = state
        .cpu
        .run(move || -> Result<CachedBody, ApiError> {
            let placed = claimed.decode(&open.index)?.pop().expect("one tile claimed");
            coded_body(encode_raw_ladder(&placed.tile), coding, (level, x, y))
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    Ok(raw_response(headers, &body, coding))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn accept(v: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::ACCEPT_ENCODING, HeaderValue::from_str(v).unwrap());
        h
    }

    #[test]
    fn negotiates_the_best_accepted_coding() {
        assert_eq!(Coding::negotiate(&HeaderMap::new()), Coding::Identity);
        assert_eq!(Coding::negotiate(&accept("gzip, deflate, br")), Coding::Gzip);
        assert_eq!(
            Coding::negotiate(&accept("gzip, deflate, br, zstd")),
            Coding::Zstd
        );
        assert_eq!(Coding::negotiate(&accept("zstd;q=0, gzip;q=0.5")), Coding::Gzip);
        assert_eq!(Coding::negotiate(&accept("identity")), Coding::Identity);
        assert_eq!(Coding::negotiate(&accept("*")), Coding::Zstd);
    }

    #[test]
    fn codings_round_trip() {
        let raw: Vec<u8> = (0..5000u32).map(|i| (i % 251) as u8).collect();
        let z = Coding::Zstd.compress(raw.clone()).unwrap();
        assert_eq!(zstd::bulk::decompress(&z, raw.len()).unwrap(), raw);
        let g = Coding::Gzip.compress(raw.clone()).unwrap();
        let mut back = Vec::new();
        std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&g[..]), &mut back).unwrap();
        assert_eq!(back, raw);
        assert_eq!(Coding::Identity.compress(raw.clone()).unwrap(), raw);
    }
}
