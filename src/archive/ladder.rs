//! Model-ladder archives (version 3, docs/FORMAT.md §9): the manifest's
//! `model`, the writer of version-3 tiles, the reader of one tile and the
//! rung-1 fall-back of a level for readers of the paper's model only.
//!
//! The writer takes each tile's rung and its planes from a callback, so the
//! caller decides where they come from (a whole-image fit, per-tile fits);
//! the rung counts must be known first because the manifest is written
//! before the tiles.

use super::manifest::{self, LadderModel, LevelRungs, FORMAT_VERSION_3, PER_TILE};
use super::write::write_tiles;
use super::BUDGET_ZSTD_LEVEL;
use super::{read_tile, ArchiveError, ArchiveIndex, Manifest, RangeRead, WriteStats};
use crate::codec::tile::{self, dct, LadderCodes, LadderTile, PlaneCoding, TileGeometry, DEFAULT_FILTERS};
use crate::model::ladder::project::{ProjectionReport, PtmFallback};
use crate::model::ladder::{Basis, LadderMetric, Rung};
use crate::model::{Bits, PlaneQuant};

/// The formula of a version-3 manifest, for humans (docs/MODEL.md §3 is exact).
pub const LADDER_FORMULA: &str = "per tile, one rung of the model ladder (docs/MODEL.md §3): \
ptm C_c = base_c · Σ k_j b_j; lrgb C_c = base_c · Σ k_j b_j; twolobe C_c = base_c · Σ d_j b_j + Σ s_j b_j; \
rgb C_c = Σ k_cj b_j; b the rung's basis at (lu, lv); every plane (q − bias) · scale with the tile's numbers";

/// Turns a manifest built for the texture (`build_manifest`, version 1) into
/// a version-3 ladder manifest: `choice` is `auto` or the rung asked for,
/// `rungs[L][i]` the rung of tile i (row-major) of level L, `bits` the depth
/// of every tile's coded planes (within a budget, `max_error`: the deepest
/// any tile may use). The planes list keeps the nine names of
/// colour and k0…k5 with scale 1 and bias 0 (unused: each tile lists its own
/// planes, §9).
pub fn ladder_manifest(
    mut m: Manifest,
    choice: &str,
    basis: Basis,
    rungs: &[Vec<Rung>],
    bits: Bits,
    max_error: Option<f32>,
) -> Result<Manifest, ArchiveError> {
    m.version = FORMAT_VERSION_3;
    m.quantisation = Some(PER_TILE.into());
    m.bits = bits.count();
    m.planes.truncate(9);
    for p in &mut m.planes {
        p.scale = 1.0;
        p.bias = 0.0;
    }
    m.formula = LADDER_FORMULA.into();
    m.storage = None;
    let levels = rungs
        .iter()
        .enumerate()
        .map(|(level, tiles)| {
            let mut r = LevelRungs {
                level: level as u32,
                ..LevelRungs::default()
            };
            tiles.iter().for_each(|&t| r.add(t));
            r
        })
        .collect();
    m.model = Some(LadderModel {
        choice: choice.into(),
        basis: basis.name().into(),
        levels,
        max_error,
    });
    m.check().map_err(manifest::ManifestProblem::when_writing)?;
    Ok(m)
}

/// Writes a version-3 archive: `tile(level, geom)` gives the tile's rung
/// and its planes over the stored rectangle of `geom` (planar, the rung's
/// coefficients in MODEL.md §3's order), which must be the rung the
/// manifest counted (checked by count per level).
pub fn write_ladder(
    file: &mut std::fs::File,
    manifest: &Manifest,
    zstd_level: i32,
    tile: impl Fn(usize, &TileGeometry) -> Result<(Rung, Vec<f32>), String> + Sync,
) -> Result<WriteStats, ArchiveError> {
    write_ladder_within(file, manifest, zstd_level, None, tile).map(|(stats, _)| stats)
}

/// What storage added to one level of a ladder archive written within an
/// error budget (G-metric, 8-bit units per channel, §9.5).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct LadderLevelStorage {
    pub level: u32,
    /// Bytes of the level's tile payloads (each distinct or not: as addressed).
    pub tile_bytes: u64,
    /// RMS over the level's core texels of the added error.
    pub added_rmse: f64,
    /// The largest tile's added RMSE (≤ the budget).
    pub max_tile_rmse: f64,
    /// Tiles stored through the transform codec (codec 1).
    pub transform_tiles: u64,
    pub tiles: u64,
}

/// As [`write_ladder`], with every tile stored within `budget` when one is
/// given (else exactly as [`write_ladder`]): also returns, per level, what
/// storage added (all zeros without a budget).
pub fn write_ladder_within(
    file: &mut std::fs::File,
    manifest: &Manifest,
    zstd_level: i32,
    budget: Option<&LadderBudget>,
    tile: impl Fn(usize, &TileGeometry) -> Result<(Rung, Vec<f32>), String> + Sync,
) -> Result<(WriteStats, Vec<LadderLevelStorage>), ArchiveError> {
    manifest
        .check()
        .map_err(manifest::ManifestProblem::when_writing)?;
    if !manifest.is_ladder() {
        return Err(ArchiveError::BadInput(
            "a ladder writer needs a version-3 manifest".into(),
        ));
    }
    let bits = manifest.bit_depth()?;
    let counts: Vec<std::sync::Mutex<LevelRungs>> = manifest
        .levels
        .iter()
        .map(|_| std::sync::Mutex::new(LevelRungs::default()))
        .collect();
    // per level: Σ tile MSE × core texels, core texels, largest tile MSE, …
    let storage: Vec<std::sync::Mutex<(LadderLevelStorage, f64, u64)>> = (0..manifest.levels.len())
        .map(|level| {
            std::sync::Mutex::new((
                LadderLevelStorage {
                    level: level as u32,
                    ..LadderLevelStorage::default()
                },
                0.0,
                0,
            ))
        })
        .collect();
    let stats = write_tiles(
        file,
        manifest,
        |_| (),
        |level, _, geom| {
            let (rung, values) = tile(level, geom).map_err(tile::TileError::BadInput)?;
            counts[level].lock().expect("no tile writer panicked").add(rung);
            let (payload, mse, transform) = match budget {
                None => (
                    tile::encode_ladder_tile(rung, &values, geom, bits, zstd_level, &DEFAULT_FILTERS)?,
                    0.0,
                    false,
                ),
                Some(b) => {
                    let within = b.encode(rung, &values, geom, bits)?;
                    (within.payload, within.added_mse, within.transform)
                }
            };
            let core = geom.core_width as u64 * geom.core_height as u64;
            let mut s = storage[level].lock().expect("no tile writer panicked");
            s.0.tile_bytes += payload.len() as u64;
            s.0.tiles += 1;
            s.0.transform_tiles += transform as u64;
            s.0.max_tile_rmse = s.0.max_tile_rmse.max(mse.sqrt());
            s.1 += mse * core as f64;
            s.2 += core;
            Ok(payload)
        },
    )?;
    let storage = storage
        .into_iter()
        .map(|s| {
            let (mut level, sum, texels) = s.into_inner().expect("no tile writer panicked");
            level.added_rmse = (sum / texels.max(1) as f64).sqrt();
            level
        })
        .collect();
    let model = manifest.model.as_ref().expect("a checked version-3 manifest");
    for (want, got) in model.levels.iter().zip(counts) {
        let got = got.into_inner().expect("no tile writer panicked");
        if (want.ptm, want.lrgb, want.twolobe, want.rgb) != (got.ptm, got.lrgb, got.twolobe, got.rgb) {
            return Err(ArchiveError::BadInput(format!(
                "level {}: the tiles' rungs {got:?} differ from the manifest's {want:?}",
                want.level
            )));
        }
    }
    Ok((stats, storage))
}

/// The error budget for ladder tiles (docs/FORMAT.md §9.5, `relume fit
/// --model X --max-error E`): per tile and level, the RMSE that storage adds
/// to the relit image over the hemisphere of lights (the G-metric of the
/// tile's rung, [`LadderMetric`], per channel, 8-bit units, over the tile's
/// core texels) is at most E. The version-2 budget's measure and its
/// transform codec's step search ([`dct::encode_within`]), applied to a
/// rung's planes:
///
/// 1. the uniform codes: each plane over the tile's range at 8 bits (what a
///    lossless ladder archive stores), or 16 bits when the 8-bit codes add
///    more than E (and the texture's depth allows 16);
/// 2. the transform codec on the coded planes: the codes of a fine grid (8
///    bits over each plane's range when its rounding costs at most a tenth
///    of the plane's share of E², else 16), weighted per texel by the cost
///    of one plane's error there ([`LadderMetric::plane_weights`] × scale²),
///    the steps searched within a share of E²; the tile's exact added error
///    (every cross term) is measured on the decoded codes, and over E the
///    share is cut and the search run again (3 tries);
/// 3. the smaller payload of the two that meet E is stored (the uniform
///    codes when the transform's is not smaller, or when none met E), its
///    block compressed at [`BUDGET_ZSTD_LEVEL`] (the searches at level 3).
///
/// Every level gets the same E (levels ≥ 1 store the ptm rung, §9.3).
#[derive(Debug)]
pub struct LadderBudget {
    max_error: f32,
    /// One metric per basis, made when first needed.
    metrics: [std::sync::OnceLock<LadderMetric>; 5],
}

/// One tile stored within a budget.
#[derive(Clone, Debug, PartialEq)]
pub struct WithinLadderBudget {
    /// The version-3 payload.
    pub payload: Vec<u8>,
    /// Its added light-mean squared error, mean over the core texels,
    /// per channel, 8-bit units².
    pub added_mse: f64,
    /// Stored through the transform codec.
    pub transform: bool,
}

/// Tries of the transform codec per ladder tile.
const LADDER_TRANSFORM_TRIES: usize = 3;

impl LadderBudget {
    /// A budget of `max_error` (finite, ≥ 0: RMSE in 8-bit units).
    pub fn new(max_error: f32) -> Result<LadderBudget, ArchiveError> {
        if !(max_error.is_finite() && max_error >= 0.0) {
            return Err(ArchiveError::BadInput(format!(
                "error budget {max_error} is not a finite number ≥ 0"
            )));
        }
        Ok(LadderBudget {
            max_error,
            metrics: Default::default(),
        })
    }

    /// The budget E.
    pub fn max_error(&self) -> f32 {
        self.max_error
    }

    /// The metric of `basis`.
    pub fn metric(&self, basis: Basis) -> &LadderMetric {
        let i = match basis {
            Basis::Biquadratic => 0,
            Basis::Hsh9 => 1,
            Basis::Hsh16 => 2,
            Basis::Poly3 => 3,
            Basis::Poly4 => 4,
        };
        self.metrics[i].get_or_init(|| LadderMetric::new(basis))
    }

    /// The added error of `codes` against `values` (both the rung's planes
    /// over the stored rectangle of `geom`): mean over the core texels of
    /// the light-mean squared relit difference, per channel, 8-bit units².
    pub fn added_mse(&self, codes: &LadderCodes, values: &[f32], geom: &TileGeometry) -> f64 {
        let metric = self.metric(codes.rung.basis());
        let (sw, n) = (
            geom.stored_width() as usize,
            geom.stored_width() as usize * geom.stored_height() as usize,
        );
        let p = codes.rung.coefficients();
        let mut decoded = vec![0f32; p * n];
        for (i, plane) in decoded.chunks_exact_mut(n).enumerate() {
            codes.decoded_plane(i, n, plane);
        }
        let (l, t) = (geom.border.left as usize, geom.border.top as usize);
        let (mut a, mut b) = (vec![0.0; p], vec![0.0; p]);
        let mut sum = 0.0;
        for y in 0..geom.core_height as usize {
            for x in 0..geom.core_width as usize {
                let at = (t + y) * sw + l + x;
                for i in 0..p {
                    a[i] = values[i * n + at] as f64;
                    b[i] = decoded[i * n + at] as f64;
                }
                sum += metric.texel_mse(codes.rung, &a, &b);
            }
        }
        sum / (geom.core_width as f64 * geom.core_height as f64).max(1.0)
    }

    /// One tile of rung `rung` (`values`: its planes over the stored
    /// rectangle of `geom`, planar) within the budget, its planes at most
    /// `deepest` bits (the texture's depth). Non-finite values are stored
    /// as 0 (as the uniform codes store them).
    pub fn encode(
        &self,
        rung: Rung,
        values: &[f32],
        geom: &TileGeometry,
        deepest: Bits,
    ) -> Result<WithinLadderBudget, tile::TileError> {
        let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
        let n = sw * sh;
        let p = rung.coefficients();
        if values.len() != p * n {
            return Err(tile::TileError::BadInput(format!(
                "{} values for the {p} planes of rung {} over {n} texels",
                values.len(),
                rung.name()
            )));
        }
        let values: Vec<f32> = values
            .iter()
            .map(|&v| if v.is_finite() { v } else { 0.0 })
            .collect();
        let budget = (self.max_error as f64).powi(2);
        // 1. the uniform codes
        let mut uniform = LadderCodes::quantise(rung, &values, n, Bits::B8)?;
        let mut uniform_mse = self.added_mse(&uniform, &values, geom);
        if uniform_mse > budget && deepest == Bits::B16 {
            uniform = LadderCodes::quantise(rung, &values, n, Bits::B16)?;
            uniform_mse = self.added_mse(&uniform, &values, geom);
        }
        let finish = |codes: &LadderCodes, mse: f64| -> Result<WithinLadderBudget, tile::TileError> {
            let mut codes = codes.clone();
            if let Some(block) = &codes.transform {
                codes.transform = Some(dct::recompress(
                    block,
                    codes.coded_planes(),
                    sw,
                    sh,
                    BUDGET_ZSTD_LEVEL,
                )?);
            }
            Ok(WithinLadderBudget {
                payload: tile::encode_ladder_codes(&codes, geom, BUDGET_ZSTD_LEVEL, &DEFAULT_FILTERS)?,
                added_mse: mse,
                transform: codes.transform.is_some(),
            })
        };
        let coded: Vec<usize> = (0..p).filter(|&i| uniform.planes[i].is_coded()).collect();
        if budget == 0.0 || coded.is_empty() {
            return finish(&uniform, uniform_mse);
        }
        let uniform_bytes = (uniform_mse <= budget)
            .then(|| tile::encode_ladder_codes(&uniform, geom, 3, &DEFAULT_FILTERS).map(|b| b.len()))
            .transpose()?;
        // 2. the transform codec: per texel and plane, one plane's error cost
        let metric = self.metric(rung.basis());
        let core = (geom.core_width as f64 * geom.core_height as f64).max(1.0);
        let mut cost = vec![0f64; p * n];
        {
            let (mut c, mut w) = (vec![0.0; p], vec![0.0; p]);
            for t in 0..n {
                for i in 0..p {
                    c[i] = values[i * n + t] as f64;
                }
                metric.plane_weights(rung, &c, &mut w);
                for i in 0..p {
                    cost[i * n + t] = w[i] / core;
                }
            }
        }
        let ranges: Vec<(f32, f32)> = coded
            .iter()
            .map(|&i| {
                values[i * n..(i + 1) * n]
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
                        (lo.min(x), hi.max(x))
                    })
            })
            .collect();
        let mut share = 1.0;
        let mut best: Option<(LadderCodes, f64, usize)> = None;
        for _ in 0..LADDER_TRANSFORM_TRIES {
            let plane_share = share * budget / coded.len() as f64;
            let eight = deepest == Bits::B8
                || coded.iter().zip(&ranges).all(|(&i, &(lo, hi))| {
                    let step = (hi as f64 - lo as f64) / Bits::B8.max_code() as f64;
                    let w: f64 = cost[i * n..(i + 1) * n].iter().sum();
                    step * step / 12.0 * w <= 0.1 * plane_share
                });
            let bits = if eight { Bits::B8 } else { Bits::B16 };
            let mut planes = uniform.planes.clone();
            let mut grid = Vec::with_capacity(coded.len() * n);
            let mut weights = Vec::with_capacity(coded.len() * n);
            let top = bits.max_code() as f32;
            for (&i, &(lo, hi)) in coded.iter().zip(&ranges) {
                let q = PlaneQuant::for_range(lo, hi, bits);
                planes[i] = PlaneCoding::Coded(q);
                let s2 = (q.scale as f64).powi(2);
                for t in 0..n {
                    grid.push((values[i * n + t] / q.scale + q.bias).clamp(0.0, top));
                    weights.push((cost[i * n + t] * s2) as f32);
                }
            }
            let Some(found) = dct::encode_within(&grid, &weights, sw, sh, bits, share * budget, 3)? else {
                break;
            };
            let candidate = LadderCodes {
                rung,
                bits,
                planes,
                codes: found.codes,
                transform: Some(found.block),
            };
            let mse = self.added_mse(&candidate, &values, geom);
            if mse <= budget {
                let bytes = tile::encode_ladder_codes(&candidate, geom, 3, &DEFAULT_FILTERS)?.len();
                best = Some((candidate, mse, bytes));
                break;
            }
            // aim lower in proportion to the overshoot, and a little more
            share *= 0.7 * budget / mse;
        }
        // 3. the smaller of the two that meet the budget
        match best {
            Some((codes, mse, bytes)) if uniform_bytes.is_none_or(|u| bytes < u) => finish(&codes, mse),
            _ => finish(&uniform, uniform_mse),
        }
    }
}

/// Reads and decodes one version-3 tile, checking its geometry against the
/// manifest's (a payload of another tile's shape is corrupt).
pub fn read_ladder_tile(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    x: u32,
    y: u32,
) -> Result<LadderTile, ArchiveError> {
    let payload = read_tile(index, src, level, x, y)?;
    decode_ladder_payload(index, &payload, level, x, y)
}

/// Decodes one version-3 payload of tile (level, x, y) of `index`.
pub fn decode_ladder_payload(
    index: &ArchiveIndex,
    payload: &[u8],
    level: u32,
    x: u32,
    y: u32,
) -> Result<LadderTile, ArchiveError> {
    let m = &index.manifest;
    if !m.is_ladder() {
        return Err(ArchiveError::Corrupt(format!(
            "a ladder tile read from a version-{} texture",
            m.version
        )));
    }
    let geom = super::tile_geometry(index, level, x, y)?;
    let t = tile::decode_ladder_tile(payload, m.max_tile_texels())
        .map_err(|e| ArchiveError::Corrupt(format!("tile {level}/{x}/{y}: {e}")))?;
    if (t.core_width, t.core_height, t.border) != (geom.core_width, geom.core_height, geom.border) {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y}: its header's geometry differs from the manifest's"
        )));
    }
    if t.bits.count() > m.bits {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y}: {}-bit planes in a {}-bit texture",
            t.bits.count(),
            m.bits
        )));
    }
    Ok(t)
}

/// Level `level` of a model-ladder texture as the paper's model (rung 1):
/// every tile's texels through [`PtmFallback`] (docs/INTERCHANGE.md, "The
/// rung-1 fall-back"), for the readers that know only that model, with what
/// it costs on the level's texels. Tiles are read and converted in parallel.
pub fn read_level_as_ptm(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    level: u32,
) -> Result<(crate::model::FloatMaps, ProjectionReport), ArchiveError> {
    use rayon::prelude::*;
    let m = &index.manifest;
    if !m.is_ladder() {
        return Err(ArchiveError::Corrupt(format!(
            "the rung-1 fall-back reads model-ladder textures; this is version {}",
            m.version
        )));
    }
    let info = m.level(level).ok_or(ArchiveError::NoSuchLevel(level))?;
    let fallback = PtmFallback::shared().map_err(|e| ArchiveError::Corrupt(e.to_string()))?;
    let tiles: Vec<(u32, u32)> = (0..info.tiles_y)
        .flat_map(|y| (0..info.tiles_x).map(move |x| (x, y)))
        .collect();
    let parts = tiles
        .into_par_iter()
        .map(|(x, y)| {
            let t = read_ladder_tile(index, src, level, x, y)?;
            let geom = super::tile_geometry(index, level, x, y)?;
            let quants = t.quants();
            let sw = t.stored_width() as usize;
            let (cw, ch) = (geom.core_width as usize, geom.core_height as usize);
            let mut color = vec![0f32; cw * ch * 3];
            let mut coef = vec![0f32; cw * ch * crate::model::TERMS];
            let mut coefs = vec![0f64; t.rung.coefficients()];
            let mut report = ProjectionReport::default();
            let (mut c3, mut k6) = ([0.0; 3], [0.0; 6]);
            for cy in 0..ch {
                for cx in 0..cw {
                    let s = (cy + t.border.top as usize) * sw + cx + t.border.left as usize;
                    t.texel_values(&quants, s, &mut coefs);
                    report.add(fallback.texel(t.rung, &coefs, &mut c3, &mut k6));
                    let o = cy * cw + cx;
                    for c in 0..3 {
                        color[o * 3 + c] = c3[c] as f32;
                    }
                    for j in 0..crate::model::TERMS {
                        coef[o * crate::model::TERMS + j] = k6[j] as f32;
                    }
                }
            }
            if color.iter().chain(&coef).any(|v| !v.is_finite()) {
                return Err(ArchiveError::Corrupt(format!(
                    "tile {level}/{x}/{y}: its values are not finite"
                )));
            }
            Ok((geom, color, coef, report))
        })
        .collect::<Result<Vec<_>, ArchiveError>>()?;
    let mut maps = crate::model::FloatMaps::zeros(info.width, info.height);
    let mut report = ProjectionReport::default();
    let w = info.width as usize;
    let terms = crate::model::TERMS;
    for (geom, color, coef, r) in parts {
        let cw = geom.core_width as usize;
        for cy in 0..geom.core_height as usize {
            let d = (geom.y as usize + cy) * w + geom.x as usize;
            maps.color[d * 3..(d + cw) * 3].copy_from_slice(&color[cy * cw * 3..(cy + 1) * cw * 3]);
            maps.coef[d * terms..(d + cw) * terms]
                .copy_from_slice(&coef[cy * cw * terms..(cy + 1) * cw * terms]);
        }
        report = report.merge(r);
    }
    Ok((maps, report))
}
