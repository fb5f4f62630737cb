//! The normal-map tile route:
//! `GET /v1/textures/{id}/normals/{level}/{x}/{y}.png` answers the tangent-space
//! normals of one stored tile's core as an 8-bit RGB PNG in the OpenGL
//! convention (n = 2·rgb − 1, +Y up; docs/CONVENTIONS.md, "Normals"): the
//! capture's photometric-stereo normals when the texture stores them (the
//! `normal` plane group, docs/FORMAT.md §5), else normals derived from its
//! coefficients ([`crate::model::normals`]); for a model-ladder texture,
//! from the coefficients of its rung-1 fall-back (docs/INTERCHANGE.md §5).
//! `X-Relume-Normals: capture` or `coefficients` says which. Like every tile it is immutable: a strong ETag
//! of the PNG, `Cache-Control: immutable`, 304 on a matching `If-None-Match`.
//!
//! The router cannot match a parameter with a static suffix, so the last
//! segment is `{file}` and must be `{y}.png`.

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderName};
use axum::response::Response;

use super::caching::{cached_response, etag_of};
use super::error::{cpu_error, ApiError};
use super::params::{parse_level, parse_tile_coordinate};
use super::textures::ready_archive;
use super::{AppState, CachedBody};
use crate::archive::{decode_checked, normal_from_xy, ArchiveError};
use crate::codec::image_out::{encode_rgb8, OutputFormat};
use crate::codec::tile::GroupSet;
use crate::model::ladder::project::PtmFallback;
use crate::model::normals::{encode_normal_rgb8, normal_from_coefs};
use crate::model::TERMS;

/// `GET /v1/textures/{id}/normals/{level}/{x}/{y}.png`.
pub async fn normal_tile(
    State(state): State<Arc<AppState>>,
    Path((id, level, x, file)): Path<(String, String, String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let Some(y) = file.strip_suffix(".png") else {
        return Err(ApiError::not_found(format!(
            "no normal tile '{}' (use {{y}}.png)",
            file.chars().take(64).collect::<String>()
        )));
    };
    let (level, x, y) = (
        parse_level(&level)?,
        parse_tile_coordinate(&x)?,
        parse_tile_coordinate(y)?,
    );
    let open = ready_archive(&state, &id).await?;
    // the stored payload through the tile cache, decoded and checked by the
    // archive's one bit-depth and geometry check
    let stored = super::source::stored(&state, &open, level, x, y).await?;
    let from_capture = open.index.manifest.normal_quant();
    let source = if from_capture.is_some() {
        "capture"
    } else {
        "coefficients"
    };
    let body = state
        .cpu
        .run(move || -> Result<CachedBody, ApiError> {
            if open.index.manifest.is_ladder() {
                // a model-ladder tile: the normals of its rung-1 fall-back
                // (docs/INTERCHANGE.md §5), as `relume export --format normals`
                let tile = crate::archive::decode_ladder_payload(&open.index, &stored.bytes, level, x, y)?;
                let fallback = PtmFallback::shared().map_err(|e| ArchiveError::Corrupt(e.to_string()))?;
                let quants = tile.quants();
                let w = tile.stored_width() as usize;
                let (cw, ch) = (tile.core_width as usize, tile.core_height as usize);
                let (left, top) = (tile.border.left as usize, tile.border.top as usize);
                let mut coefs = vec![0f64; tile.rung.coefficients()];
                let (mut color, mut k6, mut k) = ([0f64; 3], [0f64; TERMS], [0f32; TERMS]);
                let mut rgb = Vec::with_capacity(cw * ch * 3);
                for row in top..top + ch {
                    for col in left..left + cw {
                        let t = row * w + col;
                        for (p, v) in coefs.iter_mut().enumerate() {
                            *v = (f64::from(tile.plane(p)[t]) - f64::from(quants[p].bias))
                                * f64::from(quants[p].scale);
                        }
                        fallback.texel(tile.rung, &coefs, &mut color, &mut k6);
                        for j in 0..TERMS {
                            k[j] = k6[j] as f32;
                        }
                        rgb.extend_from_slice(&encode_normal_rgb8(normal_from_coefs(&k).0));
                    }
                }
                let png = encode_rgb8(&rgb, cw as u32, ch as u32, OutputFormat::Png8)?;
                return Ok(CachedBody {
                    etag: etag_of(&png),
                    bytes: png.into(),
                });
            }
            if let Some(q) = from_capture {
                let (_, tile) = decode_checked(&open.index, &stored.bytes, level, x, y, GroupSet::NORMAL)?;
                let codes = tile.normal.as_ref().ok_or_else(|| {
                    ArchiveError::Corrupt(format!("tile {level}/{x}/{y} has no normal planes"))
                })?;
                let (w, plane) = (tile.width as usize, tile.texels());
                let (cw, ch) = (tile.core_width as usize, tile.core_height as usize);
                let (left, top) = (tile.border.left as usize, tile.border.top as usize);
                let mut rgb = Vec::with_capacity(cw * ch * 3);
                for row in top..top + ch {
                    for col in left..left + cw {
                        let t = row * w + col;
                        let n = normal_from_xy(q[0].decode(codes[t]), q[1].decode(codes[plane + t]));
                        rgb.extend_from_slice(&encode_normal_rgb8(n));
                    }
                }
                let png = encode_rgb8(&rgb, cw as u32, ch as u32, OutputFormat::Png8)?;
                return Ok(CachedBody {
                    etag: etag_of(&png),
                    bytes: png.into(),
                });
            }
            let (_, tile) = decode_checked(&open.index, &stored.bytes, level, x, y, GroupSet::COEF)?;
            let params = open.index.quant_params();
            // version 2: the tile's own quantisation (docs/FORMAT.md §5.2)
            let coef_q: [crate::model::PlaneQuant; TERMS] = std::array::from_fn(|j| {
                tile.plane_quant(crate::codec::tile::Group::Coef, j)
                    .unwrap_or(params.coef[j])
            });
            let coef = tile.coef.as_ref().ok_or_else(|| {
                ArchiveError::Corrupt(format!("tile {level}/{x}/{y} has no coefficient planes"))
            })?;
            let (w, plane) = (tile.width as usize, tile.texels());
            let (cw, ch) = (tile.core_width as usize, tile.core_height as usize);
            let (left, top) = (tile.border.left as usize, tile.border.top as usize);
            let mut rgb = Vec::with_capacity(cw * ch * 3);
            let (mut codes, mut k) = ([0u16; TERMS], [0f32; TERMS]);
            for row in top..top + ch {
                for col in left..left + cw {
                    let t = row * w + col;
                    for (j, c) in codes.iter_mut().enumerate() {
                        *c = coef[j * plane + t];
                    }
                    for j in 0..TERMS {
                        k[j] = coef_q[j].decode(codes[j]);
                    }
                    rgb.extend_from_slice(&encode_normal_rgb8(normal_from_coefs(&k).0));
                }
            }
            let png = encode_rgb8(&rgb, cw as u32, ch as u32, OutputFormat::Png8)?;
            Ok(CachedBody {
                etag: etag_of(&png),
                bytes: png.into(),
            })
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    Ok(cached_response(
        &headers,
        &body,
        "image/png",
        &[(HeaderName::from_static("x-relume-normals"), source.into())],
    ))
}
