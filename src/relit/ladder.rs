//! Relighting model-ladder tiles (version 3, docs/FORMAT.md §9.4): the f32
//! evaluator of `relume relight` and the server's relit routes, with its
//! weights computed once per light and tile as version 2's are (§7.5), and
//! the f64 reference it is tested against.
//!
//! A rung's planes split into lobes, each a function Σ_j k_j b_j of the
//! rung's basis: rungs 1 and 2 one (the luminance, after the three colour
//! planes), rung 3 two (the diffuse then the specular), rung 4 three (R, G,
//! B, no colour planes). Each lobe is evaluated as §7.5 evaluates f:
//! W0 + Σ q_j w_j with w_j = f32(s_j · b_j) and W0 = f32(−Σ β_j s_j b_j).

use std::borrow::Borrow;

use crate::archive::{ArchiveIndex, RangeRead};
use crate::codec::tile::LadderTile;
use crate::model::evaluate::clamp_value;
use crate::model::ladder::{LightBasis, Rung, MAX_TERMS};
use crate::model::{LightDir, PlaneQuant, Region, RelitImage};

use super::{overlap, resample, tiles_under, RelightPlan, RelitError};

/// The most lobes of a rung (rung 4: one per channel).
const MAX_LOBES: usize = 3;

/// The planes of lobe `lobe` of `rung` start at this plane (M terms each).
fn lobe_start(rung: Rung, lobe: usize) -> usize {
    let m = rung.basis().terms();
    match rung {
        Rung::Ptm | Rung::Lrgb(_) | Rung::TwoLobe(_) => 3 + lobe * m,
        Rung::Rgb(_) => lobe * m,
    }
}

/// Lobes of a rung: 1, 1, 2, 3.
fn lobes(rung: Rung) -> usize {
    match rung {
        Rung::Ptm | Rung::Lrgb(_) => 1,
        Rung::TwoLobe(_) => 2,
        Rung::Rgb(_) => 3,
    }
}

/// One tile's weights at one light (docs/FORMAT.md §9.4).
#[derive(Clone, Debug)]
pub struct LadderWeights {
    rung: Rung,
    terms: usize,
    /// Per lobe: W0 and the M weights.
    w0: [f32; MAX_LOBES],
    w: [[f32; MAX_TERMS]; MAX_LOBES],
    /// The colour planes' (scale, bias) (rungs 1–3).
    color: [PlaneQuant; 3],
    k: f32,
}

impl LadderWeights {
    /// The weights of `tile` at `light` with brightness `k` (a k that is not
    /// finite and ≥ 0 counts as 0, as in §7.2).
    pub fn new(tile: &LadderTile, light: &LightDir, k: f32) -> LadderWeights {
        let rung = tile.rung;
        let m = rung.basis().terms();
        let mut b = [0f64; MAX_TERMS];
        rung.basis().row_into(light.x, light.y, &mut b[..m]);
        let quants = tile.quants();
        let mut w0 = [0f32; MAX_LOBES];
        let mut w = [[0f32; MAX_TERMS]; MAX_LOBES];
        for lobe in 0..lobes(rung) {
            let first = lobe_start(rung, lobe);
            let mut acc = 0f64;
            for j in 0..m {
                let q = quants[first + j];
                let (s, beta) = (f64::from(q.scale), f64::from(q.bias));
                w[lobe][j] = (s * b[j]) as f32;
                acc -= (beta * s) * b[j];
            }
            w0[lobe] = acc as f32;
        }
        let color = match rung {
            Rung::Rgb(_) => {
                [PlaneQuant {
                    scale: 1.0,
                    bias: 0.0,
                }; 3]
            }
            _ => [quants[0], quants[1], quants[2]],
        };
        LadderWeights {
            rung,
            terms: m,
            w0,
            w,
            color,
            k: if k.is_finite() && k >= 0.0 { k } else { 0.0 },
        }
    }

    /// Lobe `lobe` at stored texel `t` of `tile`: W0 + Σ q_j w_j in f32, in order.
    #[inline]
    fn lobe(&self, tile: &LadderTile, lobe: usize, t: usize) -> f32 {
        let first = lobe_start(self.rung, lobe);
        let n = tile.stored_texels();
        let mut f = self.w0[lobe];
        for j in 0..self.terms {
            f += f32::from(tile.codes[(first + j) * n + t]) * self.w[lobe][j];
        }
        f
    }

    /// The relit RGB of stored texel `t` of `tile` (clamped at 0, and to the
    /// largest finite f32; NaN as 0).
    pub fn texel(&self, tile: &LadderTile, t: usize) -> [f32; 3] {
        let n = tile.stored_texels();
        let base = |c: usize| (f32::from(tile.codes[c * n + t]) - self.color[c].bias) * self.color[c].scale;
        match self.rung {
            Rung::Ptm | Rung::Lrgb(_) => {
                let g = self.k * self.lobe(tile, 0, t);
                [0, 1, 2].map(|c| clamp_value(base(c) * g))
            }
            Rung::TwoLobe(_) => {
                let (fd, fs) = (self.lobe(tile, 0, t), self.lobe(tile, 1, t));
                [0, 1, 2].map(|c| clamp_value(self.k * (base(c) * fd + fs)))
            }
            Rung::Rgb(_) => [0, 1, 2].map(|c| clamp_value(self.k * self.lobe(tile, c, t))),
        }
    }
}

/// The f64 reference of one stored texel, from MODEL.md's definition: every
/// plane dequantised in f64, each lobe Σ k_j b_j, the rung's formula, × k,
/// clamped at 0. What the f32 evaluator is tested against (within one
/// 8-bit code).
pub fn reference_texel(tile: &LadderTile, t: usize, light: &LightDir, k: f64) -> [f64; 3] {
    let rung = tile.rung;
    let m = rung.basis().terms();
    let b = rung.basis().row(light);
    let quants = tile.quants();
    let value = |p: usize| {
        let q = quants[p];
        (f64::from(tile.plane(p)[t]) - f64::from(q.bias)) * f64::from(q.scale)
    };
    let lobe = |l: usize| {
        let first = lobe_start(rung, l);
        (0..m).map(|j| value(first + j) * b[j]).sum::<f64>()
    };
    let c = match rung {
        Rung::Ptm | Rung::Lrgb(_) => [0, 1, 2].map(|c| value(c) * lobe(0)),
        Rung::TwoLobe(_) => [0, 1, 2].map(|c| value(c) * lobe(0) + lobe(1)),
        Rung::Rgb(_) => [0, 1, 2].map(lobe),
    };
    c.map(|v| (k * v).max(0.0))
}

/// A decoded ladder tile and where its core lies in its level.
#[derive(Clone, Debug)]
pub struct PlacedTile {
    /// The core's region in the level.
    pub region: Region,
    pub tile: LadderTile,
}

/// The relit values of `region` (texels of one level, RGB interleaved, row
/// 0 at the top) from the tiles under it. Each lobe is accumulated plane by
/// plane over a row (W0, then + q_j·w_j for j = 0, 1, …: per texel the same
/// f32 operations in the same order as [`LadderWeights::texel`], so the same
/// values, in loops the compiler vectorises).
pub fn relight_ladder<T: Borrow<PlacedTile>>(
    tiles: &[T],
    region: Region,
    light: &LightDir,
    k: f32,
) -> RelitImage {
    let mut rgb = vec![0f32; region.texels() * 3];
    for placed in tiles.iter().map(Borrow::borrow) {
        let Some(part) = overlap(placed.region, region) else {
            continue;
        };
        let t = &placed.tile;
        let wts = LadderWeights::new(t, light, k);
        let (sw, n) = (t.stored_width() as usize, t.stored_texels());
        let pw = part.w as usize;
        let nl = lobes(wts.rung);
        let mut lobe = vec![0f32; nl * pw];
        for y in part.y..part.y + part.h {
            let sy = (y - placed.region.y + t.border.top) as usize;
            let sx0 = (part.x - placed.region.x + t.border.left) as usize;
            let row = sy * sw + sx0;
            for (l, acc) in lobe.chunks_exact_mut(pw).enumerate() {
                acc.fill(wts.w0[l]);
                let first = lobe_start(wts.rung, l);
                for j in 0..wts.terms {
                    let w = wts.w[l][j];
                    let codes = &t.codes[(first + j) * n + row..(first + j) * n + row + pw];
                    for (a, &q) in acc.iter_mut().zip(codes) {
                        *a += f32::from(q) * w;
                    }
                }
            }
            let o0 = (((y - region.y) * region.w + (part.x - region.x)) * 3) as usize;
            let out = &mut rgb[o0..o0 + pw * 3];
            let base = |c: usize, i: usize| {
                (f32::from(t.codes[c * n + row + i]) - wts.color[c].bias) * wts.color[c].scale
            };
            match wts.rung {
                Rung::Ptm | Rung::Lrgb(_) => {
                    for (i, o) in out.chunks_exact_mut(3).enumerate() {
                        let g = wts.k * lobe[i];
                        for (c, v) in o.iter_mut().enumerate() {
                            *v = clamp_value(base(c, i) * g);
                        }
                    }
                }
                Rung::TwoLobe(_) => {
                    let (fd, fs) = lobe.split_at(pw);
                    for (i, o) in out.chunks_exact_mut(3).enumerate() {
                        for (c, v) in o.iter_mut().enumerate() {
                            *v = clamp_value(wts.k * (base(c, i) * fd[i] + fs[i]));
                        }
                    }
                }
                Rung::Rgb(_) => {
                    for (i, o) in out.chunks_exact_mut(3).enumerate() {
                        for (c, v) in o.iter_mut().enumerate() {
                            *v = clamp_value(wts.k * lobe[c * pw + i]);
                        }
                    }
                }
            }
        }
    }
    RelitImage {
        width: region.w,
        height: region.h,
        rgb,
    }
}

/// The tiles under a plan's source region, read and decoded.
pub fn read_ladder_tiles(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    plan: &RelightPlan,
) -> Result<Vec<PlacedTile>, RelitError> {
    use rayon::prelude::*;
    tiles_under(&index.manifest, plan.source)
        .into_par_iter()
        .map(|(x, y)| {
            let tile = crate::archive::read_ladder_tile(index, src, plan.level, x, y)?;
            Ok(place(index, plan.level, x, y, tile)?)
        })
        .collect()
}

/// A decoded tile placed at its core (level, x, y).
pub fn place(
    index: &ArchiveIndex,
    level: u32,
    x: u32,
    y: u32,
    tile: LadderTile,
) -> Result<PlacedTile, crate::archive::ArchiveError> {
    let geom = crate::archive::tile_geometry(index, level, x, y)?;
    Ok(PlacedTile {
        region: Region {
            x: geom.x,
            y: geom.y,
            w: geom.core_width,
            h: geom.core_height,
        },
        tile,
    })
}

/// The relit image of a plan from its ladder tiles, resampled to the
/// plan's size when that differs.
pub fn ladder_plan_image<T: Borrow<PlacedTile>>(
    tiles: &[T],
    plan: &RelightPlan,
    light: &LightDir,
    k: f32,
) -> RelitImage {
    resample(
        &relight_ladder(tiles, plan.source, light, k),
        plan.width,
        plan.height,
    )
}

/// Reads the tiles of a plan and relights them (`relume relight`'s path
/// for a ladder texture).
pub fn render_ladder(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    plan: &RelightPlan,
    light: &LightDir,
    k: f32,
) -> Result<RelitImage, RelitError> {
    let tiles = read_ladder_tiles(index, src, plan)?;
    Ok(ladder_plan_image(&tiles, plan, light, k))
}
