//! Writing a version-2 archive (docs/FORMAT.md §5.2): every tile quantised
//! on its own from the unquantised levels, so the writer needs no pass over
//! the whole texture for ranges, and a flat tile gets a narrow range. How a
//! tile's groups are quantised (depths, constant and dropped planes) is the
//! [`TileQuantiser`]'s choice: [`TileRanges`] (fixed depths, each plane's
//! range) or [`BudgetQuantiser`] (an error budget in the G-metric,
//! docs/FORMAT.md §5.3, `relume fit --max-error`). The writer measures what
//! every tile's codes add to the relit image in that metric and reports it
//! per level with the bytes ([`StorageReport`]).

use std::collections::HashSet;
use std::sync::Mutex;

use super::manifest::{LevelStorage, StorageSummary};
use super::write::{bad, write_tiles};
use super::*;
use crate::codec::tile::{Group, GroupCodes, PlaneChoice, PlaneCoding, TileError};
use crate::model::budget::{step_for, water_level, Metric};
use crate::model::{Bits, FloatMaps, PlaneQuant};

/// One tile's unquantised values, every group the archive stores.
pub struct TileValues<'a> {
    /// The level the tile belongs to (0 = full resolution).
    pub level: u32,
    pub geom: &'a TileGeometry,
    /// Each group's planes over the stored rectangle, planar, in group order.
    pub groups: &'a [(Group, Vec<f32>)],
}

impl TileValues<'_> {
    /// Texels of the stored rectangle (core and border).
    pub fn texels(&self) -> usize {
        self.geom.stored_width() as usize * self.geom.stored_height() as usize
    }

    /// The planes of `group`, if stored.
    pub fn values(&self, group: Group) -> Option<&[f32]> {
        self.groups
            .iter()
            .find(|(g, _)| *g == group)
            .map(|(_, v)| v.as_slice())
    }

    /// Texels of the core (what the tile shows).
    pub fn core_texels(&self) -> usize {
        self.geom.core_width as usize * self.geom.core_height as usize
    }

    /// Indices into the stored rectangle of the core texels (what the tile
    /// shows; the border repeats the neighbours' cores), row-major.
    pub fn core_indices(&self) -> Vec<usize> {
        let sw = self.geom.stored_width() as usize;
        let (l, t) = (self.geom.border.left as usize, self.geom.border.top as usize);
        let (cw, ch) = (self.geom.core_width as usize, self.geom.core_height as usize);
        (0..ch)
            .flat_map(|y| (0..cw).map(move |x| (t + y) * sw + l + x))
            .collect()
    }
}

/// Chooses the codes of a tile's groups.
pub trait TileQuantiser: Sync {
    /// The codes of every group of `tile`, in the tile's group order: the
    /// quantiser sees all groups at once, so the colour's choice can depend
    /// on the coefficients and the other way round.
    fn quantise_tile(&self, tile: &TileValues) -> Result<Vec<GroupCodes>, TileError>;

    /// The error budget it keeps (docs/FORMAT.md §5.3), if any.
    fn max_error(&self) -> Option<f32> {
        None
    }

    /// The zstd level the writer compresses this quantiser's codec-0 groups
    /// at, given the one the options ask for.
    fn payload_zstd_level(&self, requested: i32) -> i32 {
        requested
    }

    /// The bound the residual plane is stored within (RMSE, 8-bit units, per
    /// tile), if it has one (recorded in the storage summary).
    fn residual_max_error(&self) -> Option<f32> {
        None
    }

    /// The bound the normal group is stored within (RMS error in 8-bit
    /// normal steps, per tile), if it has one (recorded in the storage
    /// summary).
    fn normal_max_error(&self) -> Option<f32> {
        None
    }
}

/// Per-tile ranges at a fixed depth per group: a plane whose values are all
/// equal is stored as a constant (absent when 0), any other maps its tile's
/// [min, max] onto the full code range ([`GroupCodes::quantise`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TileRanges {
    pub color: Bits,
    pub coef: Bits,
    pub residual: Bits,
    pub normal: Bits,
}

impl TileRanges {
    /// Every group at `bits`.
    pub fn uniform(bits: Bits) -> TileRanges {
        TileRanges {
            color: bits,
            coef: bits,
            residual: bits,
            normal: bits,
        }
    }

    fn bits(&self, group: Group) -> Bits {
        match group {
            Group::Color => self.color,
            Group::Coef => self.coef,
            Group::Residual => self.residual,
            Group::Normal => self.normal,
        }
    }
}

impl TileQuantiser for TileRanges {
    fn quantise_tile(&self, tile: &TileValues) -> Result<Vec<GroupCodes>, TileError> {
        let texels = tile.texels();
        tile.groups
            .iter()
            .map(|(group, values)| GroupCodes::quantise(*group, self.bits(*group), values, texels))
            .collect()
    }
}

/// The error budget (docs/FORMAT.md §5.3): per tile and level, the colour
/// and coefficient planes are stored so that the RMSE they add to the relit
/// image over the hemisphere of lights (the G-metric, per channel, 8-bit
/// units, over the tile's core texels) is at most `max_error`:
///
/// 1. per plane, the weight of a uniform quantisation error (coefficient j:
///    G_jj · mean Σ_c base_c²; colour c: mean kᵀGk) and the exact cost of
///    dropping it: absent (implied 0) or constant (its weighted mean);
/// 2. the budget E² is shared by reverse water-filling
///    ([`water_level`]): planes whose drop cost is under the level θ are
///    dropped, each other gets a uniform step with step²·w/12 = θ, no finer
///    than the 16-bit codes of its range allow; a group is 8-bit when all its
///    steps fit 256 codes, else 16;
/// 3. the tile's exact added error is measured on the codes
///    ([`added_squared_error`]); over the budget (the planes' errors are not
///    independent, coarse steps are not uniform noise), the budget aimed at
///    is tightened and the tile quantised again; after 8 tries, or for a
///    budget of 0, every plane is coded at 16 bits over its range (the
///    finest the format holds; the bound then holds whenever that can meet it).
///
/// The kept payload is compressed at [`BUDGET_ZSTD_LEVEL`] (the searches
/// at level 3). The residual plane is coarse (8-bit codes no finer than one
/// 8-bit unit, [`RESIDUAL_STEP`], or for E > 0 the transform codec within
/// [`RESIDUAL_MAX_ERROR`] RMSE when smaller: it is a diagnostic), the
/// normals at `normal` bits per tile range. Every level gets the same E.
#[derive(Clone, Debug)]
pub struct BudgetQuantiser {
    max_error: f32,
    normal: Bits,
    metric: Metric,
}

/// Tries of [`BudgetQuantiser`] before it falls back to the finest codes.
const BUDGET_TRIES: usize = 8;

impl BudgetQuantiser {
    /// A budget of `max_error` (finite, ≥ 0: RMSE in 8-bit units).
    pub fn new(max_error: f32, normal: Bits) -> Result<BudgetQuantiser, TileError> {
        if !(max_error.is_finite() && max_error >= 0.0) {
            return Err(TileError::BadInput(format!(
                "error budget {max_error} is not a finite number ≥ 0"
            )));
        }
        Ok(BudgetQuantiser {
            max_error,
            normal,
            metric: Metric::new(),
        })
    }

    /// The colour and coefficient groups of one tile.
    fn relit_groups(
        &self,
        color: &[f32],
        coef: &[f32],
        tile: &TileValues,
    ) -> Result<[GroupCodes; 2], TileError> {
        let n = tile.texels();
        let clean =
            |v: &[f32]| -> Vec<f32> { v.iter().map(|&x| if x.is_finite() { x } else { 0.0 }).collect() };
        let (color, coef) = (clean(color), clean(coef));
        let core = tile.core_indices();
        let g = self.metric.g();
        let unit = 255.0f64 * 255.0 / 3.0;
        let m = core.len().max(1) as f64;
        // per core texel: Σ_c base_c² and kᵀGk
        let mut b2 = Vec::with_capacity(core.len());
        let mut kgk = Vec::with_capacity(core.len());
        for &t in &core {
            b2.push((0..3).map(|c| (color[c * n + t] as f64).powi(2)).sum::<f64>());
            let k: [f64; TERMS] = std::array::from_fn(|j| coef[j * n + t] as f64);
            kgk.push(self.metric.quad(&k));
        }
        // the planes: 0..3 colour, 3..9 coefficients
        struct Plane {
            weight: f64,
            absent: f64,
            constant: f64,
            mean: f32,
            lo: f32,
            hi: f32,
        }
        let plane = |values: &[f32], w: &[f64], scale: f64| -> Plane {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for &v in values {
                lo = lo.min(v);
                hi = hi.max(v);
            }
            let sw: f64 = w.iter().sum();
            let mean = if lo == hi {
                lo
            } else if sw > 0.0 {
                (core
                    .iter()
                    .zip(w)
                    .map(|(&t, &w)| w * values[t] as f64)
                    .sum::<f64>()
                    / sw) as f32
            } else {
                0.0
            };
            let cost = |v: f32| -> f64 {
                core.iter()
                    .zip(w)
                    .map(|(&t, &w)| w * (values[t] as f64 - v as f64).powi(2))
                    .sum::<f64>()
                    * scale
                    / m
            };
            Plane {
                weight: sw * scale / m,
                absent: cost(0.0),
                constant: if lo == hi { 0.0 } else { cost(mean) },
                mean,
                lo,
                hi,
            }
        };
        let mut planes = Vec::with_capacity(9);
        for c in 0..3 {
            planes.push(plane(&color[c * n..(c + 1) * n], &kgk, unit));
        }
        for j in 0..TERMS {
            planes.push(plane(&coef[j * n..(j + 1) * n], &b2, unit * g[j][j]));
        }
        let drop: Vec<f64> = planes.iter().map(|p| p.absent.min(p.constant)).collect();
        let budget = (self.max_error as f64).powi(2);
        let finest = |p: &Plane| ((p.hi as f64 - p.lo as f64) / Bits::B16.max_code() as f64).max(0.0);
        let quantise = |choices: &[PlaneChoice], widths: &[f64]| -> Result<[GroupCodes; 2], TileError> {
            let bits = |r: std::ops::Range<usize>| {
                if r.clone().all(|i| widths[i] <= Bits::B8.max_code() as f64) {
                    Bits::B8
                } else {
                    Bits::B16
                }
            };
            Ok([
                GroupCodes::from_choices(Group::Color, bits(0..3), &color, n, &choices[0..3])?,
                GroupCodes::from_choices(Group::Coef, bits(3..9), &coef, n, &choices[3..9])?,
            ])
        };
        let mut aim = budget;
        if budget > 0.0 {
            for _ in 0..BUDGET_TRIES {
                let theta = water_level(&drop, aim);
                let mut choices = Vec::with_capacity(9);
                let mut widths = Vec::with_capacity(9);
                for (p, &d) in planes.iter().zip(&drop) {
                    let (choice, width) = if p.lo == p.hi && p.lo == 0.0 {
                        (PlaneChoice::Absent, 0.0)
                    } else if p.lo == p.hi {
                        (PlaneChoice::Constant(p.lo), 0.0)
                    } else if d <= theta {
                        if p.absent <= p.constant || p.mean == 0.0 {
                            (PlaneChoice::Absent, 0.0)
                        } else {
                            (PlaneChoice::Constant(p.mean), 0.0)
                        }
                    } else {
                        let step = step_for(theta, p.weight).min(f32::MAX as f64).max(finest(p));
                        // codes must cover [lo, hi]: one more step than the range holds
                        let width = (p.hi as f64 - p.lo as f64) / step;
                        let step = step as f32;
                        if !(step > 0.0 && step.is_finite()) {
                            (PlaneChoice::Constant(p.mean), 0.0)
                        } else {
                            (PlaneChoice::Step { lo: p.lo, step }, width)
                        }
                    };
                    choices.push(choice);
                    widths.push(width);
                }
                let codes = quantise(&choices, &widths)?;
                let added = added_squared_error(&self.metric, tile, &codes[0], &codes[1]) / m;
                if added <= budget {
                    return self.with_transform(tile, &color, &coef, codes, budget);
                }
                // aim lower in proportion to the overshoot, and a little more
                aim *= 0.9 * budget / added;
            }
        }
        Ok([
            GroupCodes::quantise(Group::Color, Bits::B16, &color, n)?,
            GroupCodes::quantise(Group::Coef, Bits::B16, &coef, n)?,
        ])
    }
}

/// Tries of the transform codec per tile before the uniform codes are kept.
const TRANSFORM_TRIES: usize = 3;

impl BudgetQuantiser {
    /// The tile's colour and coefficient groups through the transform codec
    /// (docs/FORMAT.md §5.4) where that is smaller: `uniform` met the budget
    /// with uniform steps; each of its groups that codes a plane is re-coded
    /// from the values on a fine grid (8 bits over the tile's range of each
    /// plane when that rounding costs at most a tenth of the plane's share,
    /// else 16), its DCT steps searched within the group's share of the
    /// budget (weighted by the G-metric's diagonal, every stored texel
    /// counted, so at least the core's error), and the whole tile's exact
    /// added error checked again; a group is kept transform-coded only when
    /// its tile payload is smaller than the uniform codes'.
    fn with_transform(
        &self,
        tile: &TileValues,
        color: &[f32],
        coef: &[f32],
        uniform: [GroupCodes; 2],
        budget: f64,
    ) -> Result<[GroupCodes; 2], TileError> {
        use crate::codec::tile::dct;
        let n = tile.texels();
        let core = tile.core_texels().max(1) as f64;
        let (sw, sh) = (
            tile.geom.stored_width() as usize,
            tile.geom.stored_height() as usize,
        );
        let g = self.metric.g();
        let unit = 255.0f64 * 255.0 / 3.0;
        // per stored texel: Σ_c base_c² and kᵀGk, as the uniform path weighs them
        let b2: Vec<f64> = (0..n)
            .map(|t| (0..3).map(|c| (color[c * n + t] as f64).powi(2)).sum())
            .collect();
        let kgk: Vec<f64> = (0..n)
            .map(|t| self.metric.quad(&std::array::from_fn(|j| coef[j * n + t] as f64)))
            .collect();
        let coded = |c: &GroupCodes| c.coded_planes();
        let total = (coded(&uniform[0]) + coded(&uniform[1])).max(1) as f64;
        let size = |c: &GroupCodes| -> Result<usize, TileError> {
            Ok(tile::encode_tile_v2(std::slice::from_ref(c), tile.geom, 3, &tile::DEFAULT_FILTERS)?.len())
        };
        // the uniform groups' payload sizes, measured once
        let mut uniform_size = [None, None];
        let mut share = 1.0;
        for _ in 0..TRANSFORM_TRIES {
            let mut out = uniform.clone();
            for (slot, (values, first)) in [(color, 0usize), (coef, 3usize)].into_iter().enumerate() {
                let u = &uniform[slot];
                let planes: Vec<usize> = (0..u.group.planes())
                    .filter(|&i| u.planes[i].is_coded())
                    .collect();
                if planes.is_empty() {
                    continue;
                }
                let group_budget = share * budget * planes.len() as f64 / total;
                let plane_share = group_budget / planes.len() as f64;
                let weight = |i: usize, t: usize| -> f64 {
                    let p = first + i;
                    if p < 3 {
                        kgk[t] * unit / core
                    } else {
                        b2[t] * unit * g[p - 3][p - 3] / core
                    }
                };
                // the grid: 8 bits when its rounding (step²/12 per texel) is cheap
                let ranges: Vec<(f32, f32)> = planes
                    .iter()
                    .map(|&i| {
                        let v = &values[i * n..(i + 1) * n];
                        v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
                            (lo.min(x), hi.max(x))
                        })
                    })
                    .collect();
                let eight = planes.iter().zip(&ranges).all(|(&i, &(lo, hi))| {
                    let step = (hi as f64 - lo as f64) / Bits::B8.max_code() as f64;
                    let w: f64 = (0..n).map(|t| weight(i, t)).sum();
                    step * step / 12.0 * w <= 0.1 * plane_share
                });
                let bits = if eight { Bits::B8 } else { Bits::B16 };
                let mut codings = u.planes.clone();
                let mut grid = Vec::with_capacity(planes.len() * n);
                let mut weights = Vec::with_capacity(planes.len() * n);
                for (&i, &(lo, hi)) in planes.iter().zip(&ranges) {
                    let q = PlaneQuant::for_range(lo, hi, bits);
                    codings[i] = PlaneCoding::Coded(q);
                    grid.extend(on_grid(&values[i * n..(i + 1) * n], q, bits));
                    weights.extend((0..n).map(|t| (weight(i, t) * (q.scale as f64).powi(2)) as f32));
                }
                let Some(found) = dct::encode_within(&grid, &weights, sw, sh, bits, group_budget, 3)? else {
                    continue;
                };
                let candidate = GroupCodes {
                    group: u.group,
                    bits,
                    planes: codings,
                    codes: found.codes,
                    transform: Some(found.block),
                };
                let before = match uniform_size[slot] {
                    Some(bytes) => bytes,
                    None => *uniform_size[slot].insert(size(u)?),
                };
                if size(&candidate)? < before {
                    out[slot] = candidate;
                }
            }
            if out[0].transform.is_none() && out[1].transform.is_none() {
                return Ok(uniform);
            }
            let added = added_squared_error(&self.metric, tile, &out[0], &out[1]) / core;
            if added <= budget {
                return Ok(out);
            }
            share *= 0.7 * budget / added;
        }
        Ok(uniform)
    }
}

impl TileQuantiser for BudgetQuantiser {
    fn quantise_tile(&self, tile: &TileValues) -> Result<Vec<GroupCodes>, TileError> {
        let texels = tile.texels();
        let relit = match (tile.values(Group::Color), tile.values(Group::Coef)) {
            (Some(color), Some(coef)) => Some(self.relit_groups(color, coef, tile)?),
            _ => None,
        };
        let [color, coef] = match relit {
            Some([a, b]) => [Some(a), Some(b)],
            None => [None, None],
        };
        let (mut color, mut coef) = (color, coef);
        // the transform blocks were searched at a fast level: the kept ones
        // at the final one
        let recompressed = |mut g: GroupCodes| -> Result<GroupCodes, TileError> {
            if let Some(block) = &g.transform {
                let (sw, sh) = (
                    tile.geom.stored_width() as usize,
                    tile.geom.stored_height() as usize,
                );
                g.transform = Some(crate::codec::tile::dct::recompress(
                    block,
                    g.coded_planes(),
                    sw,
                    sh,
                    BUDGET_ZSTD_LEVEL,
                )?);
            }
            Ok(g)
        };
        tile.groups
            .iter()
            .map(|(group, values)| match group {
                Group::Color if color.is_some() => Ok(color.take().expect("checked")),
                Group::Coef if coef.is_some() => Ok(coef.take().expect("checked")),
                Group::Residual => self.residual(tile, values),
                Group::Normal => self.normals(tile, values),
                // a lone colour or coefficient group: nothing to weigh it by
                _ => GroupCodes::quantise(*group, Bits::B16, values, texels),
            })
            .map(|g| g.and_then(recompressed))
            .collect()
    }

    fn max_error(&self) -> Option<f32> {
        Some(self.max_error)
    }

    fn payload_zstd_level(&self, requested: i32) -> i32 {
        requested.max(BUDGET_ZSTD_LEVEL)
    }

    fn residual_max_error(&self) -> Option<f32> {
        (self.max_error > 0.0).then_some(RESIDUAL_MAX_ERROR)
    }

    fn normal_max_error(&self) -> Option<f32> {
        (self.max_error > 0.0).then_some(NORMAL_MAX_ERROR)
    }
}

/// The zstd level of a budgeted tile's final blocks. The size comparisons
/// compress at level 3; only the payload kept is compressed at this level
/// (the transform blocks recompressed, the same content), for no measurable
/// decode cost (docs/FORMAT.md §5.3, README "Error budget"). Level 13, not
/// 15: on a tile's few hundred kB zstd's level 14 and up switch to its
/// optimal parser: a 2048² bumps fit's write at E = 1 took 6.0–6.8 CPU-s
/// at 15 against 4.5–4.8 at 13, for 2 % fewer bytes (3 296 095 at 15,
/// 3 360 589 at 13, 3 449 088 at 12).
pub const BUDGET_ZSTD_LEVEL: i32 = 13;

/// The residual plane's own bound in a budgeted archive: its RMSE (8-bit
/// units, against the unquantised residual, over each tile's core texels)
/// when E > 0 (docs/FORMAT.md §5.3). The residual is a diagnostic, not part
/// of the relit image, so E does not cover it.
pub const RESIDUAL_MAX_ERROR: f32 = 0.5;

/// The normal group's own bound in a budgeted archive when E > 0: the RMS
/// error of n_x, n_y and conf over each tile's core texels, in 8-bit steps
/// of their full ranges (2/255 in n_x or n_y, about 0.45° for a normal
/// facing the camera; 1/255 in conf), against the unquantised values
/// (docs/FORMAT.md §5.3). The normals are not part of the relit image, so E
/// does not cover them; one step is under the photometric-stereo normals'
/// own noise on 8-bit photos.
pub const NORMAL_MAX_ERROR: f32 = 1.0;

/// The unit of [`NORMAL_MAX_ERROR`] per normal plane (n_x, n_y, conf): one
/// 8-bit step of the plane's full range ([−1, 1], [−1, 1], [0, 1]).
const NORMAL_STEP: [f32; 3] = [2.0 / 255.0, 2.0 / 255.0, 1.0 / 255.0];

impl BudgetQuantiser {
    /// The residual plane: [`coarse_residual`]'s uniform codes, or, when
    /// E > 0, the transform codec (docs/FORMAT.md §5.4) on the same grid with
    /// its steps searched so that the decoded residual stays within
    /// [`RESIDUAL_MAX_ERROR`] RMSE over the core texels (every stored texel
    /// counted, so at least the core's error), when that payload is smaller.
    /// A transform blurs where a coarser uniform step would posterise.
    fn residual(&self, tile: &TileValues, values: &[f32]) -> Result<GroupCodes, TileError> {
        let texels = tile.texels();
        let uniform = coarse_residual(values, texels)?;
        let Some(PlaneCoding::Coded(q)) = uniform.planes.first().copied() else {
            return Ok(uniform);
        };
        let Some(bound) = self.residual_max_error() else {
            return Ok(uniform);
        };
        let bound = bound as f64;
        let grid: Vec<f32> = on_grid(values, q, Bits::B8).collect();
        // code units to 8-bit units: one code is scale · 255 of them
        let unit = (q.scale as f64 * 255.0).powi(2) as f32;
        let weights = vec![unit; texels];
        let core = tile.core_texels() as f64;
        transform_if_smaller(tile, uniform, &grid, &weights, bound * bound * core)
    }
}

/// `values` in the code units of `q` at `bits`, unrounded and clamped to
/// the codes (a non-finite value as 0): the grid the transform codec codes.
fn on_grid(values: &[f32], q: PlaneQuant, bits: Bits) -> impl Iterator<Item = f32> + '_ {
    let top = bits.max_code() as f32;
    values.iter().map(move |&v| {
        if v.is_finite() {
            (v / q.scale + q.bias).clamp(0.0, top)
        } else {
            0.0
        }
    })
}

/// `uniform` (a group of one tile), or the transform codec of its coded
/// planes' `grid` (code units) whose decoded codes stay within `budget` (Σ
/// weight · error², [`dct::encode_within`]) when that payload is smaller:
/// the group's planes and depth stay `uniform`'s.
fn transform_if_smaller(
    tile: &TileValues,
    uniform: GroupCodes,
    grid: &[f32],
    weights: &[f32],
    budget: f64,
) -> Result<GroupCodes, TileError> {
    use crate::codec::tile::dct;
    let (sw, sh) = (
        tile.geom.stored_width() as usize,
        tile.geom.stored_height() as usize,
    );
    let Some(found) = dct::encode_within(grid, weights, sw, sh, uniform.bits, budget, 3)? else {
        return Ok(uniform);
    };
    let size = |c: &GroupCodes| -> Result<usize, TileError> {
        Ok(tile::encode_tile_v2(std::slice::from_ref(c), tile.geom, 3, &tile::DEFAULT_FILTERS)?.len())
    };
    let candidate = GroupCodes {
        group: uniform.group,
        bits: uniform.bits,
        planes: uniform.planes.clone(),
        codes: found.codes,
        transform: Some(found.block),
    };
    Ok(if size(&candidate)? < size(&uniform)? {
        candidate
    } else {
        uniform
    })
}

impl BudgetQuantiser {
    /// The normal group: uniform codes at `normal` bits over the tile's
    /// range of each plane, or, when E > 0, the transform codec (docs/FORMAT.md
    /// §5.4) on the same grid with its steps searched so that the decoded
    /// planes stay within [`NORMAL_MAX_ERROR`] RMS over the core texels
    /// (every stored texel counted), when that payload is smaller. The
    /// photometric-stereo normals vary smoothly but are never flat: coded
    /// losslessly they were most of a budgeted archive's bytes (bumps at
    /// 2048²: 2.54 of 3.36 MB) and of its writer's time.
    fn normals(&self, tile: &TileValues, values: &[f32]) -> Result<GroupCodes, TileError> {
        let texels = tile.texels();
        let uniform = GroupCodes::quantise(Group::Normal, self.normal, values, texels)?;
        let Some(bound) = self.normal_max_error() else {
            return Ok(uniform);
        };
        let coded: Vec<(usize, PlaneQuant)> = uniform
            .planes
            .iter()
            .enumerate()
            .filter_map(|(i, p)| match p {
                PlaneCoding::Coded(q) => Some((i, *q)),
                _ => None,
            })
            .collect();
        if coded.is_empty() {
            return Ok(uniform);
        }
        let bits = uniform.bits;
        let mut grid = Vec::with_capacity(coded.len() * texels);
        let mut weights = Vec::with_capacity(coded.len() * texels);
        for &(i, q) in &coded {
            // code units to the bound's: one code is scale / NORMAL_STEP of them
            let unit = ((q.scale / NORMAL_STEP[i]) as f64).powi(2) as f32;
            grid.extend(on_grid(&values[i * texels..(i + 1) * texels], q, bits));
            weights.extend(std::iter::repeat_n(unit, texels));
        }
        let core = tile.core_texels() as f64;
        let budget = (bound as f64).powi(2) * core * coded.len() as f64;
        transform_if_smaller(tile, uniform, &grid, &weights, budget)
    }
}

/// Step of the budget's residual plane, at least: one 8-bit unit of the
/// texture's values (1/255 of full scale). The residual is a diagnostic of
/// the fit (its RMS error, docs/FORMAT.md §1), read in 8-bit units; finer
/// steps store the noise of its last bits.
pub const RESIDUAL_STEP: f32 = 1.0 / 255.0;

/// The residual plane of a budgeted tile: 8-bit codes of step
/// max(range / 255, [`RESIDUAL_STEP`]) from the tile's smallest value
/// (constant or absent when it does not vary).
fn coarse_residual(values: &[f32], texels: usize) -> Result<GroupCodes, TileError> {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for &v in values.iter().filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo >= hi {
        return GroupCodes::quantise(Group::Residual, Bits::B8, values, texels);
    }
    let step = ((hi as f64 - lo as f64) / Bits::B8.max_code() as f64).max(RESIDUAL_STEP as f64) as f32;
    // the f32 step rounded down could leave hi one code past 255: widen by an ulp
    let step = if (hi as f64 - lo as f64) / step as f64 > Bits::B8.max_code() as f64 {
        f32::from_bits(step.to_bits() + 1)
    } else {
        step
    };
    GroupCodes::from_choices(
        Group::Residual,
        Bits::B8,
        values,
        texels,
        &[PlaneChoice::Step { lo, step }],
    )
}

/// The squared error the codes `color` and `coef` of a tile add to its relit
/// image in the G-metric (docs/FORMAT.md §5.3), summed over the tile's core
/// texels: Σ_t per-channel MSE in 8-bit units² (divide by the core texels for
/// the tile's MSE). Values are read back exactly as a decoder reads them
/// (constant and absent planes as their implied values); non-finite inputs
/// count as 0, as the quantiser codes them.
pub fn added_squared_error(metric: &Metric, tile: &TileValues, color: &GroupCodes, coef: &GroupCodes) -> f64 {
    let n = tile.texels();
    let (Some(cv), Some(kv)) = (tile.values(Group::Color), tile.values(Group::Coef)) else {
        return 0.0;
    };
    let mut dc = vec![0f32; 3 * n];
    let mut dk = vec![0f32; TERMS * n];
    for c in 0..3 {
        color.decoded_plane(c, n, &mut dc[c * n..(c + 1) * n]);
    }
    for j in 0..TERMS {
        coef.decoded_plane(j, n, &mut dk[j * n..(j + 1) * n]);
    }
    let fin = |x: f32| if x.is_finite() { x } else { 0.0 };
    tile.core_indices()
        .into_iter()
        .map(|t| {
            let base: [f32; 3] = std::array::from_fn(|c| fin(cv[c * n + t]));
            let k: [f32; TERMS] = std::array::from_fn(|j| fin(kv[j * n + t]));
            let base2: [f32; 3] = std::array::from_fn(|c| dc[c * n + t]);
            let k2: [f32; TERMS] = std::array::from_fn(|j| dk[j * n + t]);
            metric.texel_mse(&base, &k, &base2, &k2)
        })
        .sum()
}

/// What a version-2 archive's storage costs and adds, per level
/// (docs/FORMAT.md §5.3, §5.5): the manifest's [`StorageSummary`] and the
/// whole archive's size.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StorageReport {
    /// The budget kept (RMSE, 8-bit units, G-metric), null without one.
    pub max_error: Option<f32>,
    /// Bytes of the whole archive per level-0 texel (every level, every
    /// stored plane, headers and directories).
    pub bytes_per_texel: f64,
    /// The distinct tile payloads alone per level-0 texel.
    pub tile_bytes_per_texel: f64,
    /// As in the manifest's summary.
    pub coef_range: [[f32; 2]; TERMS],
    pub levels: Vec<LevelStorage>,
    /// As in the manifest's summary: the residual's own bound, if stated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_max_error: Option<f32>,
    /// As in the manifest's summary: the normals' own bound, if stated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal_max_error: Option<f32>,
}

impl StorageReport {
    /// The report of an archive of `bytes` whose tiles are summed up in `summary`.
    pub fn new(summary: &StorageSummary, bytes: u64, texels0: u64) -> StorageReport {
        StorageReport {
            max_error: summary.max_error,
            bytes_per_texel: bytes as f64 / texels0.max(1) as f64,
            tile_bytes_per_texel: summary.tile_bytes_per_texel,
            coef_range: summary.coef_range,
            levels: summary.levels.clone(),
            residual_max_error: summary.residual_max_error,
            normal_max_error: summary.normal_max_error,
        }
    }

    /// The summary the archive's manifest carries (`Manifest::storage`).
    pub fn summary(&self) -> StorageSummary {
        StorageSummary {
            max_error: self.max_error,
            tile_bytes_per_texel: self.tile_bytes_per_texel,
            coef_range: self.coef_range,
            levels: self.levels.clone(),
            residual_max_error: self.residual_max_error,
            normal_max_error: self.normal_max_error,
        }
    }
}

/// One encoded tile, before it is written: its payload, the squared
/// error its colour and coefficient codes add ([`added_squared_error`]) and
/// the range of its decoded coefficients over its core texels.
#[derive(Clone, Debug)]
pub(super) struct EncodedTile {
    pub payload: Vec<u8>,
    pub squared_error: f64,
    /// Per plane k0..k5: the smallest and largest finite decoded value
    /// (∞ and −∞ for none).
    pub coef_range: [[f32; 2]; TERMS],
}

impl Default for EncodedTile {
    fn default() -> Self {
        EncodedTile {
            payload: Vec::new(),
            squared_error: 0.0,
            coef_range: [[f32::INFINITY, f32::NEG_INFINITY]; TERMS],
        }
    }
}

/// The storage summary of a version-2 archive's tiles, `tiles[L]` level L's
/// in row-major order: bytes counted once per distinct payload in the order
/// the archive stores them (coarsest level first, so a payload a finer level
/// shares with a coarser one is the coarser one's), errors per level and
/// the worst tile's.
pub(super) fn storage_summary(
    manifest: &Manifest,
    tiles: &[Vec<EncodedTile>],
    max_error: Option<f32>,
) -> StorageSummary {
    let mut seen: HashSet<&[u8]> = HashSet::new();
    let mut levels: Vec<LevelStorage> = Vec::with_capacity(tiles.len());
    let mut range = [[f32::INFINITY, f32::NEG_INFINITY]; TERMS];
    let mut total = 0u64;
    let t = manifest.tile_size;
    for (l, info) in manifest.levels.iter().enumerate().rev() {
        let (mut bytes, mut squared, mut worst) = (0u64, 0f64, 0f64);
        for (i, tile) in tiles[l].iter().enumerate() {
            let (tx, ty) = (i as u32 % info.tiles_x, i as u32 / info.tiles_x);
            let core = ((info.width - tx * t).min(t) as u64 * (info.height - ty * t).min(t) as u64).max(1);
            if seen.insert(tile.payload.as_slice()) {
                bytes += tile.payload.len() as u64;
            }
            squared += tile.squared_error;
            worst = worst.max(tile.squared_error / core as f64);
            for (r, t) in range.iter_mut().zip(&tile.coef_range) {
                *r = [r[0].min(t[0]), r[1].max(t[1])];
            }
        }
        total += bytes;
        let texels = (info.width as u64 * info.height as u64).max(1) as f64;
        levels.push(LevelStorage {
            level: l as u32,
            bytes_per_texel: bytes as f64 / texels,
            added_rmse: (squared / texels).sqrt(),
            added_rmse_max: worst.sqrt(),
        });
    }
    levels.reverse();
    let texels0 = manifest
        .levels
        .first()
        .map_or(1, |i| (i.width as u64 * i.height as u64).max(1));
    StorageSummary {
        max_error,
        tile_bytes_per_texel: total as f64 / texels0 as f64,
        coef_range: range.map(|[lo, hi]| if lo <= hi { [lo, hi] } else { [0.0, 0.0] }),
        levels,
        residual_max_error: None,
        normal_max_error: None,
    }
}

/// Writes the tiles encoded beforehand, `tiles[L]` level L's row-major
/// (each taken), under `manifest` with their storage summary added. Returns
/// the manifest written, what was stored and the report.
pub(super) fn write_encoded(
    file: &mut std::fs::File,
    manifest: &Manifest,
    tiles: Vec<Vec<Mutex<EncodedTile>>>,
    quantiser: &dyn TileQuantiser,
) -> Result<(Manifest, WriteStats, StorageReport), ArchiveError> {
    let tiles: Vec<Vec<EncodedTile>> = tiles
        .into_iter()
        .map(|l| {
            l.into_iter()
                .map(|t| t.into_inner().expect("no tile encoder panicked"))
                .collect()
        })
        .collect();
    let mut summary = storage_summary(manifest, &tiles, quantiser.max_error());
    // the bounds of planes outside E, for the planes the archive stores
    if manifest.residual_quant().is_some() {
        summary.residual_max_error = quantiser.residual_max_error();
    }
    if manifest.has_normals() {
        summary.normal_max_error = quantiser.normal_max_error();
    }
    let mut written = manifest.clone();
    written.storage = Some(summary.clone());
    written.check().map_err(manifest::ManifestProblem::when_writing)?;
    let slots: Vec<Vec<Mutex<Vec<u8>>>> = tiles
        .into_iter()
        .map(|l| l.into_iter().map(|t| Mutex::new(t.payload)).collect())
        .collect();
    let ts = manifest.tile_size;
    let stats = write_tiles(
        file,
        &written,
        |_| (),
        |level, _, geom| {
            let info = &written.levels[level];
            let i = (geom.y / ts * info.tiles_x + geom.x / ts) as usize;
            Ok(std::mem::take(
                &mut *slots[level][i].lock().expect("no tile writer panicked"),
            ))
        },
    )?;
    let texels0 = manifest
        .levels
        .first()
        .map_or(1, |i| i.width as u64 * i.height as u64);
    let report = StorageReport::new(&summary, stats.bytes, texels0);
    Ok((written, stats, report))
}

impl Manifest {
    /// This manifest as version 2 (per-tile quantisation, docs/FORMAT.md §3):
    /// `bits` the deepest depth a tile's group may use, the planes' scale and
    /// bias 1 and 0 (unused).
    pub fn into_per_tile(mut self, deepest: Bits) -> Manifest {
        self.version = FORMAT_VERSION_2;
        self.quantisation = Some(manifest::PER_TILE.into());
        self.bits = deepest.count();
        for p in &mut self.planes {
            p.scale = 1.0;
            p.bias = 0.0;
        }
        self
    }
}
/// The values of `group` over the stored rectangle of `geom`, planar.
fn gather_values(
    maps: &FloatMaps,
    residual: Option<&[f32]>,
    normals: Option<&CaptureNormals>,
    group: Group,
    geom: &TileGeometry,
) -> Vec<f32> {
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let (x0, y0) = geom.stored_origin();
    let (x0, y0, mw) = (x0 as usize, y0 as usize, maps.width as usize);
    let n = sw * sh;
    let mut out = vec![0f32; group.planes() * n];
    for y in 0..sh {
        for x in 0..sw {
            let t = (y0 + y) * mw + x0 + x;
            let at = y * sw + x;
            match group {
                Group::Color => (0..3).for_each(|c| out[c * n + at] = maps.color[t * 3 + c]),
                Group::Coef => (0..TERMS).for_each(|j| out[j * n + at] = maps.coef[t * TERMS + j]),
                Group::Residual => out[at] = residual.map_or(0.0, |r| r[t]),
                Group::Normal => {
                    if let Some(nm) = normals {
                        out[at] = nm.normals[t][0];
                        out[n + at] = nm.normals[t][1];
                        out[2 * n + at] = nm.confidence[t];
                    }
                }
            }
        }
    }
    out
}

/// The quantiser's codes of `tile`, checked: one group per group of the
/// tile, in its order, none deeper than `deepest`.
pub(super) fn quantise_checked(
    quantiser: &dyn TileQuantiser,
    tile: &TileValues,
    deepest: Bits,
) -> Result<Vec<GroupCodes>, TileError> {
    let codes = quantiser.quantise_tile(tile)?;
    if codes.len() != tile.groups.len() {
        return Err(TileError::BadInput(format!(
            "the quantiser gave {} groups for {}",
            codes.len(),
            tile.groups.len()
        )));
    }
    for (c, (group, _)) in codes.iter().zip(tile.groups) {
        if c.group != *group || c.bits.count() > deepest.count() {
            return Err(TileError::BadInput(format!(
                "the quantiser gave {} codes at {} bits for the {} group (at most {})",
                c.group.name(),
                c.bits.count(),
                group.name(),
                deepest.count()
            )));
        }
    }
    Ok(codes)
}

/// One tile quantised ([`quantise_checked`]), measured
/// ([`added_squared_error`]) and encoded.
pub(super) fn encode_tile(
    metric: &Metric,
    quantiser: &dyn TileQuantiser,
    tile: &TileValues,
    deepest: Bits,
    zstd_level: i32,
) -> Result<EncodedTile, TileError> {
    let codes = quantise_checked(quantiser, tile, deepest)?;
    let squared_error = match (
        codes.iter().find(|c| c.group == Group::Color),
        codes.iter().find(|c| c.group == Group::Coef),
    ) {
        (Some(color), Some(coef)) => added_squared_error(metric, tile, color, coef),
        _ => 0.0,
    };
    let mut coef_range = [[f32::INFINITY, f32::NEG_INFINITY]; TERMS];
    if let Some(coef) = codes.iter().find(|c| c.group == Group::Coef) {
        let n = tile.texels();
        let core = tile.core_indices();
        let mut plane = vec![0f32; n];
        for (j, r) in coef_range.iter_mut().enumerate() {
            coef.decoded_plane(j, n, &mut plane);
            for v in core.iter().map(|&t| plane[t]).filter(|v| v.is_finite()) {
                *r = [r[0].min(v), r[1].max(v)];
            }
        }
    }
    let payload = tile::encode_tile_v2(
        &codes,
        tile.geom,
        quantiser.payload_zstd_level(zstd_level),
        &tile::DEFAULT_FILTERS,
    )?;
    Ok(EncodedTile {
        payload,
        squared_error,
        coef_range,
    })
}

/// Writes a version-2 archive to a seekable file: `levels[L]` the
/// unquantised maps of level L, `residual[L]` its residual map (all empty:
/// none stored), `normals[L]` its normals (empty: none stored), each tile's
/// groups quantised by `quantiser`. The manifest must be version 2
/// ([`Manifest::into_per_tile`]) and list the residual and normal planes
/// exactly when they are given.
pub fn write_per_tile(
    file: &mut std::fs::File,
    manifest: &Manifest,
    levels: &[FloatMaps],
    residual: &[Vec<f32>],
    normals: &[CaptureNormals],
    opts: &WriteOptions,
    quantiser: &dyn TileQuantiser,
) -> Result<WriteStats, ArchiveError> {
    write_per_tile_report(file, manifest, levels, residual, normals, opts, quantiser).map(|(s, _)| s)
}

/// As [`write_per_tile`], with what every level's storage costs and adds.
/// Every tile is quantised and compressed first (the payloads are held), so
/// that the manifest written carries their [`StorageSummary`]
/// (`Manifest::storage`, docs/FORMAT.md §5.5; any summary `manifest` has is
/// replaced).
pub fn write_per_tile_report(
    file: &mut std::fs::File,
    manifest: &Manifest,
    levels: &[FloatMaps],
    residual: &[Vec<f32>],
    normals: &[CaptureNormals],
    opts: &WriteOptions,
    quantiser: &dyn TileQuantiser,
) -> Result<(WriteStats, StorageReport), ArchiveError> {
    manifest
        .check()
        .map_err(manifest::ManifestProblem::when_writing)?;
    if !manifest.per_tile_quantisation() {
        return Err(bad("a per-tile writer needs a version-2 manifest"));
    }
    if opts.tile_size != manifest.tile_size || opts.border != manifest.border {
        return Err(bad("the options' tile size or border differ from the manifest's"));
    }
    let deepest = manifest.bit_depth()?;
    if levels.len() != manifest.levels.len() {
        return Err(bad(format!(
            "{} levels given, the manifest lists {}",
            levels.len(),
            manifest.levels.len()
        )));
    }
    let with_residual = residual.iter().any(|r| !r.is_empty());
    if with_residual != manifest.residual_quant().is_some() || normals.is_empty() == manifest.has_normals() {
        return Err(bad(
            "the residual and normal maps given differ from the manifest's planes",
        ));
    }
    for (l, (maps, info)) in levels.iter().zip(&manifest.levels).enumerate() {
        let n = maps.texels();
        let sized = (maps.width, maps.height) == (info.width, info.height)
            && maps.color.len() == n * 3
            && maps.coef.len() == n * TERMS
            && (!with_residual || residual.get(l).is_some_and(|r| r.len() == n))
            && (normals.is_empty()
                || normals
                    .get(l)
                    .is_some_and(|v| v.normals.len() == n && v.confidence.len() == n));
        if !sized {
            return Err(bad(format!(
                "level {l}'s maps do not match its {}×{} size",
                info.width, info.height
            )));
        }
    }
    let mut groups = vec![Group::Color, Group::Coef];
    if with_residual {
        groups.push(Group::Residual);
    }
    if !normals.is_empty() {
        groups.push(Group::Normal);
    }
    let metric = Metric::new();
    let mut tiles: Vec<Vec<Mutex<EncodedTile>>> = Vec::with_capacity(levels.len());
    for (level, info) in manifest.levels.iter().enumerate() {
        let encoded = (0..info.tiles_x * info.tiles_y)
            .into_par_iter()
            .map(|i| {
                let (x, y) = (i % info.tiles_x, i / info.tiles_x);
                let geom = TileGeometry::for_tile(
                    info.width,
                    info.height,
                    manifest.tile_size,
                    manifest.border,
                    x,
                    y,
                )
                .expect("tile inside the grid");
                let values: Vec<(Group, Vec<f32>)> = groups
                    .iter()
                    .map(|&group| {
                        let v = gather_values(
                            &levels[level],
                            residual.get(level).map(Vec::as_slice),
                            normals.get(level),
                            group,
                            &geom,
                        );
                        (group, v)
                    })
                    .collect();
                let tile = TileValues {
                    level: level as u32,
                    geom: &geom,
                    groups: &values,
                };
                encode_tile(&metric, quantiser, &tile, deepest, opts.zstd_level)
                    .map(Mutex::new)
                    .map_err(|e| bad(format!("tile {level}/{x}/{y}: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        tiles.push(encoded);
    }
    let (_, stats, report) = write_encoded(file, manifest, tiles, quantiser)?;
    Ok((stats, report))
}
