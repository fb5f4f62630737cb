//! The relight web format's `type: "hsh"` for model-ladder textures
//! (docs/INTERCHANGE.md §"Model-ladder textures"): every tile, whatever its
//! rung, as per-channel hemispherical harmonics of order 3 (`colorspace:
//! "rgb"`, 27 planes in 9 plane images), the one model beyond the
//! biquadratic that the format's viewers evaluate (OpenLIME's `HSH` and
//! relight-cli's `lightWeightsHsh` know H0…H8 only).
//!
//! A texel's relit colour is projected onto H0…H8 by least squares over the
//! budget's hemisphere of lights ([`crate::model::ladder::Projection`]):
//! exact for a rung already in that basis, the closest order-3 function for
//! the others, with the error it leaves measured exactly per texel and
//! reported ([`ProjectionReport`]). Plane image j holds term j of R, G and B
//! (the format's RGB order: plane p = 3·j + c) as a YCbCr JPEG without
//! chroma subsampling (the three are one colour's, so the transform
//! decorrelates them; relight-cli writes its planes so), each plane quantised over
//! its range in every exported level, q = 255·(v/scale + bias); a viewer
//! relights as C_c = Σ_j H_j(l)·v_{3j+c}, in relume's units (C = 1 is full
//! scale, as the LRGB export, [`super::relight_web`]).
//!
//! Tiles are read and projected one at a time, twice (once for the planes'
//! ranges, once to write): nothing level-sized is held but the plane images
//! of the `image` layout (27 bytes per texel); the `deepzoom` layout writes
//! each stored tile as its Deep Zoom tiles (relume's tile side and border
//! are Deep Zoom's TileSize and Overlap). The server's live folder
//! (`http::relight_web`) serves the same files from the same functions
//! ([`deepzoom_material`], [`deepzoom_info`], [`deepzoom_tile_images`]).

use std::path::Path;

use rayon::prelude::*;

use super::relight_web::{
    dzi_name, encode_ycc_plane, plane_material, tile_path, write_encoded, DeepZoom, Material, RelightFolder,
    RelightInfo, RelightWebError,
};
use super::InterchangeError;
use crate::archive::{self, ArchiveIndex, RangeRead};
use crate::codec::tile::LadderTile;
pub use crate::model::ladder::project::ProjectionReport;
use crate::model::ladder::project::ProjectionSet;
use crate::model::ladder::{Basis, MAX_TERMS};
use crate::model::LightDir;

/// The HSH terms the web format's viewers evaluate (order 3).
pub const HSH_TERMS: usize = 9;

/// Planes of the export: 9 terms × 3 channels.
pub const HSH_PLANES: usize = 3 * HSH_TERMS;

/// Every basis onto HSH order 3: made once per process (each request of
/// the live folder needs it).
fn projections() -> Result<&'static ProjectionSet, RelightWebError> {
    static SET: std::sync::OnceLock<ProjectionSet> = std::sync::OnceLock::new();
    if let Some(set) = SET.get() {
        return Ok(set);
    }
    let set = ProjectionSet::new(Basis::Hsh9).map_err(|e| RelightWebError::Encode(e.to_string()))?;
    Ok(SET.get_or_init(|| set))
}

/// A tile's stored rectangle (core and borders) projected: 27 values per
/// texel (plane 3·j + c), and the report of its core texels.
fn project_tile(
    tile: &LadderTile,
    projections: &ProjectionSet,
) -> Result<(Vec<f32>, ProjectionReport), RelightWebError> {
    let rung = tile.rung;
    let proj = projections.from(rung.basis());
    let quants = tile.quants();
    let n = tile.stored_texels();
    let sw = tile.stored_width() as usize;
    let core_x = tile.border.left as usize..(tile.border.left + tile.core_width) as usize;
    let core_y = tile.border.top as usize..(tile.border.top + tile.core_height) as usize;
    let planes = rung.coefficients();
    let mut out = vec![0f32; n * HSH_PLANES];
    let mut coefs = vec![0f64; planes];
    let mut h = [0f64; 3 * MAX_TERMS];
    let mut report = ProjectionReport::default();
    for t in 0..n {
        tile.texel_values(&quants, t, &mut coefs);
        let mse = proj.texel(rung, &coefs, &mut h);
        let o = &mut out[t * HSH_PLANES..(t + 1) * HSH_PLANES];
        for (dst, &v) in o.iter_mut().zip(&h[..HSH_PLANES]) {
            *dst = v as f32;
        }
        if o.iter().any(|v| !v.is_finite()) {
            return Err(RelightWebError::NonFinite);
        }
        if core_x.contains(&(t % sw)) && core_y.contains(&(t / sw)) {
            report.add(mse);
        }
    }
    Ok((out, report))
}

/// Every tile (x, y) of a level.
fn tiles_of(index: &ArchiveIndex, level: u32) -> Result<Vec<(u32, u32)>, RelightWebError> {
    let info = index
        .manifest
        .level(level)
        .ok_or_else(|| RelightWebError::BadLevels(format!("the texture has no level {level}")))?;
    Ok((0..info.tiles_y)
        .flat_map(|y| (0..info.tiles_x).map(move |x| (x, y)))
        .collect())
}

fn read(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    level: u32,
    x: u32,
    y: u32,
) -> Result<LadderTile, RelightWebError> {
    archive::read_ladder_tile(index, src, level, x, y).map_err(|e| RelightWebError::Source(e.to_string()))
}

/// Pass one: every plane's range over `levels` (tiles in parallel) and the
/// projection report of the first of them.
fn ranges(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    levels: std::ops::Range<u32>,
    projections: &ProjectionSet,
) -> Result<(Material, ProjectionReport), RelightWebError> {
    type Range = ([f32; HSH_PLANES], [f32; HSH_PLANES]);
    let empty: Range = ([f32::INFINITY; HSH_PLANES], [f32::NEG_INFINITY; HSH_PLANES]);
    let join = |a: Range, b: Range| {
        let mut r = a;
        for p in 0..HSH_PLANES {
            r.0[p] = r.0[p].min(b.0[p]);
            r.1[p] = r.1[p].max(b.1[p]);
        }
        r
    };
    let first = levels.start;
    let mut all = empty;
    let mut report = ProjectionReport::default();
    for level in levels {
        let (r, rep) = tiles_of(index, level)?
            .into_par_iter()
            .map(|(x, y)| {
                let (values, rep) = project_tile(&read(index, src, level, x, y)?, projections)?;
                let mut r = empty;
                for texel in values.chunks_exact(HSH_PLANES) {
                    for (p, &v) in texel.iter().enumerate() {
                        r.0[p] = r.0[p].min(v);
                        r.1[p] = r.1[p].max(v);
                    }
                }
                Ok((r, rep))
            })
            .try_reduce(
                || (empty, ProjectionReport::default()),
                |a, b| Ok((join(a.0, b.0), a.1.merge(b.1))),
            )?;
        all = join(all, r);
        if level == first {
            report = rep;
        }
    }
    let mut scale = vec![1f32; HSH_PLANES];
    let mut bias = vec![0f32; HSH_PLANES];
    for p in 0..HSH_PLANES {
        (scale[p], bias[p]) = plane_material(all.0[p], all.1[p]);
    }
    Ok((Material { scale, bias }, report))
}

/// Plane image `image`'s samples (term `image` of R, G, B) of `values` (27
/// per texel): q = 255·(v/scale + bias), rounded and clamped.
fn samples(values: &[f32], material: &Material, image: usize, out: &mut Vec<u8>) {
    for texel in values.chunks_exact(HSH_PLANES) {
        for c in 0..3 {
            let p = 3 * image + c;
            let q = 255.0 * (texel[p] / material.scale[p] + material.bias[p]);
            out.push(q.round().clamp(0.0, 255.0) as u8);
        }
    }
}

fn info_for(width: u32, height: u32, quality: u8, material: Material, lights: &[LightDir]) -> RelightInfo {
    RelightInfo {
        width: width.into(),
        height: height.into(),
        format: "jpg".into(),
        kind: "hsh".into(),
        colorspace: "rgb".into(),
        nplanes: HSH_PLANES,
        quality: Some(quality),
        materials: vec![material],
        lights: lights.iter().flat_map(|l| [l.x, l.y, l.z]).collect(),
    }
}

fn check(index: &ArchiveIndex, level: u32, quality: u8) -> Result<(u32, u32), RelightWebError> {
    if !index.manifest.is_ladder() {
        return Err(RelightWebError::NotLadder);
    }
    if !(1..=100).contains(&quality) {
        return Err(RelightWebError::Encode(format!(
            "quality {quality} is outside 1..=100"
        )));
    }
    let info = index
        .manifest
        .level(level)
        .ok_or_else(|| RelightWebError::BadLevels(format!("the texture has no level {level}")))?;
    let (w, h) = (info.width, info.height);
    if u64::from(w) * u64::from(h) > super::MAX_TEXELS || w > u32::from(u16::MAX) || h > u32::from(u16::MAX) {
        return Err(RelightWebError::BadSize {
            width: w.into(),
            height: h.into(),
        });
    }
    Ok((w, h))
}

/// The `image` layout of level `level` of a model-ladder texture: 9
/// `plane_N.jpg` at `quality`, with the projection's report.
pub fn encode(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    level: u32,
    quality: u8,
) -> Result<(RelightFolder, ProjectionReport), RelightWebError> {
    let (w, h) = check(index, level, quality)?;
    let projections = projections()?;
    let (material, report) = ranges(index, src, level..level + 1, projections)?;
    // pass two: each tile's core into the 9 plane images
    let (w_us, texels) = (w as usize, w as usize * h as usize);
    let mut images: Vec<Vec<u8>> = (0..HSH_TERMS).map(|_| vec![0u8; texels * 3]).collect();
    let parts = tiles_of(index, level)?
        .into_par_iter()
        .map(|(x, y)| {
            let tile = read(index, src, level, x, y)?;
            let geom = archive::tile_geometry(index, level, x, y)
                .map_err(|e| RelightWebError::Source(e.to_string()))?;
            let (values, _) = project_tile(&tile, projections)?;
            Ok((geom, tile.stored_width(), values))
        })
        .collect::<Result<Vec<_>, RelightWebError>>()?;
    let mut row = Vec::new();
    for (geom, sw, values) in parts {
        for cy in 0..geom.core_height {
            let s0 = ((cy + geom.border.top) * sw + geom.border.left) as usize * HSH_PLANES;
            let core_row = &values[s0..s0 + geom.core_width as usize * HSH_PLANES];
            let d0 = ((geom.y + cy) as usize * w_us + geom.x as usize) * 3;
            for (image, out) in images.iter_mut().enumerate() {
                row.clear();
                samples(core_row, &material, image, &mut row);
                out[d0..d0 + row.len()].copy_from_slice(&row);
            }
        }
    }
    let files = images
        .into_par_iter()
        .enumerate()
        .map(|(image, s)| {
            Ok((
                format!("plane_{image}.jpg"),
                encode_ycc_plane(&s, w as u16, h as u16, quality)?,
            ))
        })
        .collect::<Result<Vec<_>, RelightWebError>>()?;
    Ok((
        RelightFolder {
            info: info_for(w, h, quality, material, &index.manifest.lights),
            files,
        },
        report,
    ))
}

/// The Deep Zoom geometry of the `deepzoom` layout from level `level`: the
/// level's size, and every coarser stored level one Deep Zoom level.
pub fn deepzoom_geometry(index: &ArchiveIndex, level: u32, quality: u8) -> Result<DeepZoom, RelightWebError> {
    let (w, h) = check(index, level, quality)?;
    let m = &index.manifest;
    let dz = DeepZoom::new(w, h, m.tile_size, m.border)?;
    let top = dz.top_level();
    let stored = m.levels.len() as u32;
    if stored - level != top + 1 {
        return Err(RelightWebError::BadLevels(format!(
            "{} levels from level {level}, a {w}×{h} image has {} Deep Zoom levels",
            stored - level,
            top + 1
        )));
    }
    Ok(dz)
}

/// The material of the `deepzoom` layout from level `level` (every plane's
/// range over every tile of that level and the coarser ones: pass one of
/// [`encode_deepzoom`]) and the projection report of level `level`.
pub fn deepzoom_material(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    level: u32,
) -> Result<(Material, ProjectionReport), RelightWebError> {
    check(index, level, 1)?;
    ranges(
        index,
        src,
        level..index.manifest.levels.len() as u32,
        projections()?,
    )
}

/// The `info.json` of the `deepzoom` layout from level `level` with
/// `material` ([`deepzoom_material`]) at `quality`.
pub fn deepzoom_info(
    index: &ArchiveIndex,
    level: u32,
    quality: u8,
    material: Material,
) -> Result<RelightInfo, RelightWebError> {
    let dz = deepzoom_geometry(index, level, quality)?;
    Ok(info_for(
        dz.width,
        dz.height,
        quality,
        material,
        &index.manifest.lights,
    ))
}

/// The Deep Zoom tile images `images` (plane images, in 0..9) of stored tile
/// (`level`, x, y), read as `tile`, which is tile (x, y) of Deep Zoom level
/// `dz_level` of `dz` ([`deepzoom_geometry`]): the stored rectangle (border
/// as the overlap) projected onto HSH order 3, each image a YCbCr JPEG at
/// `quality` of `material`'s samples.
#[allow(clippy::too_many_arguments)]
pub fn deepzoom_tile_images(
    index: &ArchiveIndex,
    tile: &LadderTile,
    (level, x, y): (u32, u32, u32),
    (dz, dz_level): (&DeepZoom, u32),
    material: &Material,
    images: std::ops::Range<usize>,
    quality: u8,
) -> Result<Vec<Vec<u8>>, RelightWebError> {
    if images.end > HSH_TERMS {
        return Err(RelightWebError::Encode(format!("no plane images {images:?}")));
    }
    let geom =
        archive::tile_geometry(index, level, x, y).map_err(|e| RelightWebError::Source(e.to_string()))?;
    let region = dz
        .tile_region(dz_level, x, y)
        .ok_or_else(|| RelightWebError::BadLevels(format!("no Deep Zoom tile {dz_level}/{x}_{y}")))?;
    // the Deep Zoom tile is the stored rectangle (relume's border is its overlap)
    let (sx, sy) = (geom.x - geom.border.left, geom.y - geom.border.top);
    if (region.x, region.y, region.w, region.h) != (sx, sy, tile.stored_width(), tile.stored_height()) {
        return Err(RelightWebError::BadLevels(format!(
            "tile {level}/{x}/{y} is not Deep Zoom tile {dz_level}/{x}_{y}"
        )));
    }
    let (values, _) = project_tile(tile, projections()?)?;
    let mut s = Vec::with_capacity(values.len() / HSH_TERMS);
    images
        .map(|image| {
            s.clear();
            samples(&values, material, image, &mut s);
            encode_ycc_plane(&s, region.w as u16, region.h as u16, quality)
        })
        .collect()
}

/// The `deepzoom` layout from level `level` down to the texture's 1×1
/// level: per plane image a `plane_N.dzi` and each stored tile as its Deep
/// Zoom tiles, one material over every level.
pub fn encode_deepzoom(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    level: u32,
    quality: u8,
) -> Result<(RelightFolder, ProjectionReport), RelightWebError> {
    let dz = deepzoom_geometry(index, level, quality)?;
    let top = dz.top_level();
    let stored = index.manifest.levels.len() as u32;
    let (material, report) = deepzoom_material(index, src, level)?;
    let mut files: Vec<(String, Vec<u8>)> = (0..HSH_TERMS)
        .map(|i| (dzi_name(i), dz.dzi("jpg").into_bytes()))
        .collect();
    for relume_level in level..stored {
        let dz_level = top - (relume_level - level);
        let tiles = tiles_of(index, relume_level)?;
        let encoded = tiles
            .into_par_iter()
            .map(|(x, y)| {
                let tile = read(index, src, relume_level, x, y)?;
                let images = deepzoom_tile_images(
                    index,
                    &tile,
                    (relume_level, x, y),
                    (&dz, dz_level),
                    &material,
                    0..HSH_TERMS,
                    quality,
                )?;
                Ok(images
                    .into_iter()
                    .enumerate()
                    .map(|(image, jpeg)| (tile_path(image, dz_level, x, y, "jpg"), jpeg))
                    .collect::<Vec<_>>())
            })
            .collect::<Result<Vec<_>, RelightWebError>>()?;
        files.extend(encoded.into_iter().flatten());
    }
    Ok((
        RelightFolder {
            info: deepzoom_info(index, level, quality, material)?,
            files,
        },
        report,
    ))
}

/// Writes [`encode`] or [`encode_deepzoom`] (`deepzoom`) of a model-ladder
/// texture to the folder `dir`, through a temporary folder and a rename.
pub fn write_folder(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    level: u32,
    quality: u8,
    deepzoom: bool,
    dir: &Path,
) -> Result<ProjectionReport, InterchangeError> {
    let web = |source| InterchangeError::RelightWeb {
        file: super::file_name(dir),
        source,
    };
    let (folder, report) = if deepzoom {
        encode_deepzoom(index, src, level, quality).map_err(web)?
    } else {
        encode(index, src, level, quality).map_err(web)?
    };
    write_encoded(&folder, dir)?;
    Ok(report)
}

/// The 9 plane images of an encoded `image`-layout folder as 8-bit RGB
/// samples (each checked against info.json's size).
pub fn decode_planes(folder: &RelightFolder) -> Result<Vec<Vec<u8>>, RelightWebError> {
    let (w, h) = (folder.info.width, folder.info.height);
    (0..HSH_TERMS)
        .map(|j| {
            let name = format!("plane_{j}.jpg");
            let bad = |reason: String| RelightWebError::BadPlane {
                file: name.clone(),
                reason,
            };
            let bytes = folder
                .files
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, b)| b)
                .ok_or_else(|| bad("missing".into()))?;
            let img = image::load_from_memory(bytes)
                .map_err(|e| bad(e.to_string()))?
                .into_rgb8();
            if (u64::from(img.width()), u64::from(img.height())) != (w, h) {
                return Err(bad(format!(
                    "it is {}×{}, expected {w}×{h}",
                    img.width(),
                    img.height()
                )));
            }
            Ok(img.into_raw())
        })
        .collect()
}

/// What a viewer computes at `light` from the plane samples: C_c = Σ_j
/// H_j(l)·((q/255 − bias)·scale) for plane 3j + c, in relume's units, RGB
/// interleaved, unclamped (relume's H0…H8; OpenLIME's differ below 8.6° of
/// elevation only, see the module doc).
pub fn relight_planes(info: &RelightInfo, planes: &[Vec<u8>], light: &LightDir) -> Vec<f32> {
    use crate::model::ladder::LightBasis;
    let mut hw = [0.0; HSH_TERMS];
    Basis::Hsh9.row_into(light.x, light.y, &mut hw);
    let m = &info.materials[0];
    let n = (info.width * info.height) as usize;
    let mut out = vec![0f32; n * 3];
    for (j, plane) in planes.iter().enumerate().take(HSH_TERMS) {
        for c in 0..3 {
            let p = 3 * j + c;
            let (s, b) = (m.scale[p], m.bias[p]);
            let w = hw[j] as f32;
            for (o, &q) in out
                .iter_mut()
                .skip(c)
                .step_by(3)
                .zip(plane.iter().skip(c).step_by(3))
            {
                *o += w * (f32::from(q) / 255.0 - b) * s;
            }
        }
    }
    out
}
