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
            // the core's normals as 8-bit RGB, then one PNG
            let (rgb, cw, ch) = if open.index.manifest.is_ladder() {
                ladder_normals(&open.index, &stored.bytes, level, x, y)?
            } else if let Some(q) = from_capture {
                let (_, tile) = decode_checked(&open.index, &stored.bytes, level, x, y, GroupSet::NORMAL)?;
                let codes = tile.normal.as_ref().ok_or_else(|| {
                    ArchiveError::Corrupt(format!("tile {level}/{x}/{y} has no normal planes"))
                })?;
                let plane = tile.texels();
                // a version-2 tile carries its own quantisation (§5.2); the
                // manifest's is version 1's
                let nq: [crate::model::PlaneQuant; 2] = std::array::from_fn(|i| {
                    tile.plane_quant(crate::codec::tile::Group::Normal, i)
                        .unwrap_or(q[i])
                });
                core_rgb(tile.width, tile.core_width, tile.core_height, tile.border, |t| {
                    encode_normal_rgb8(normal_from_xy(
                        nq[0].decode(codes[t]),
                        nq[1].decode(codes[plane + t]),
                    ))
                })
            } else {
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
                let plane = tile.texels();
                core_rgb(tile.width, tile.core_width, tile.core_height, tile.border, |t| {
                    let k: [f32; TERMS] = std::array::from_fn(|j| coef_q[j].decode(coef[j * plane + t]));
                    encode_normal_rgb8(normal_from_coefs(&k).0)
                })
            };
            let png = encode_rgb8(&rgb, cw, ch, OutputFormat::Png8)?;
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

/// The RGB of a tile's core (texels `texel(t)` of its stored rectangle, `t`
/// the stored index), with the core's width and height.
fn core_rgb(
    stored_width: u32,
    core_width: u32,
    core_height: u32,
    border: crate::codec::tile::Borders,
    mut texel: impl FnMut(usize) -> [u8; 3],
) -> (Vec<u8>, u32, u32) {
    let (w, cw, ch) = (stored_width as usize, core_width as usize, core_height as usize);
    let (left, top) = (border.left as usize, border.top as usize);
    let mut rgb = Vec::with_capacity(cw * ch * 3);
    for row in top..top + ch {
        for col in left..left + cw {
            rgb.extend_from_slice(&texel(row * w + col));
        }
    }
    (rgb, core_width, core_height)
}

/// A model-ladder tile's normals: those of its rung-1 fall-back's
/// coefficients (docs/INTERCHANGE.md §5), as `relume export --format normals`.
fn ladder_normals(
    index: &crate::archive::ArchiveIndex,
    payload: &[u8],
    level: u32,
    x: u32,
    y: u32,
) -> Result<(Vec<u8>, u32, u32), ApiError> {
    let tile = crate::archive::decode_ladder_payload(index, payload, level, x, y)?;
    let fallback = PtmFallback::shared().map_err(|e| ArchiveError::Corrupt(e.to_string()))?;
    let quants = tile.quants();
    let mut coefs = vec![0f64; tile.rung.coefficients()];
    let (mut color, mut k6) = ([0f64; 3], [0f64; TERMS]);
    Ok(core_rgb(
        tile.stored_width(),
        tile.core_width,
        tile.core_height,
        tile.border,
        |t| {
            tile.texel_values(&quants, t, &mut coefs);
            fallback.texel(tile.rung, &coefs, &mut color, &mut k6);
            let k: [f32; TERMS] = std::array::from_fn(|j| k6[j] as f32);
            encode_normal_rgb8(normal_from_coefs(&k).0)
        },
    ))
}
