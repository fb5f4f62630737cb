//! Leave-k-lights-out cross-validation per tile, and the per-tile choice of
//! a rung by held-out error against coded bytes (docs/MODEL.md §5).
//!
//! The capture's lights are split into F folds (light i in fold i mod F; for
//! a Fibonacci or dome ordering each fold is spread over the hemisphere; by
//! default F = N, leave-one-out).
//! A rung's held-out values at a fold's lights are those of the rung fitted
//! from the other lights, on every `stride`-th texel in each direction; the
//! squared differences to the captured values are summed per tile and light.
//!
//! # No refit (the hat-matrix identity)
//! Once a texel's base colour is fixed, every rung's fit is a colour
//! projector Q (3×3, [`colour_projector`]) applied to the per-channel least
//! squares K_c = P y_c of one design matrix A shared by all texels. For the
//! per-channel fit, leaving out the lights f gives the held-out residuals
//! without a refit: with r = y − A K the all-lights residuals and
//! H = A A⁺ the hat matrix, e_f = (I − H_ff)⁻¹ r_f, one small matrix per
//! fold and basis shared by all texels. The rung's held-out value is then
//! Q (y_f − e_f) (clamped at 0 as the evaluator clamps). So one pass fits K
//! from all lights, one more pass gives the residuals, and every rung of a
//! basis is validated from the same residuals.
//!
//! The identity holds when A and every fold's A₋f have full column rank
//! (then I − H_ff is invertible and the pseudo-inverses are the unique
//! least-squares solutions). When a light set drops a term for any fold,
//! [`cross_validate`] falls back to [`cross_validate_refit`] (a refit per
//! fold and basis) and says so in [`TileCv::refit`].
//!
//! The base colour of rungs 1–3 is the all-lights fit's (or the ambient
//! photo's); the refit reference fits it again per fold. With the ambient
//! base both are the same computation and agree to f32 rounding
//! (tests/model_ladder.rs); with the fitted base they differ by the base's
//! own fold-to-fold variation (3 values per texel estimated from N lights),
//! measured by `relume bench ladder`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::fit::{
    accumulate, basis_row_f32, colour_projector, eval_texel, finish_all, fit_rungs, FitOptions, LadderFit,
    LadderMaps, Observations, TexelSet,
};
use super::rate::code_planes;
use super::solver::BasisSolver;
use super::{LadderError, Rung};
use crate::model::LightDir;

/// Cross-validation settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CvOptions {
    /// Folds F (each leaves out about N/F lights); 2 ≤ F ≤ N, or 0 for
    /// leave-one-out (F = N, the default: free with the hat-matrix identity).
    pub folds: usize,
    /// Every `stride`-th texel in each direction is validated (1: all).
    pub stride: u32,
    /// Side of the square tiles the choice is made for.
    pub tile: u32,
    pub fit: FitOptions,
}

impl Default for CvOptions {
    /// Leave-one-out, every 4th texel each way (64² per 256² tile), 256² tiles.
    fn default() -> Self {
        CvOptions {
            folds: LEAVE_ONE_OUT,
            stride: 4,
            tile: 256,
            fit: FitOptions::default(),
        }
    }
}

/// [`CvOptions::folds`] for leave-one-out. With 5 folds (32 training lights
/// of 40) the CV error of slippery's highlight tiles was nearly the same for
/// rungs 2–4 (within 2%) while a fit from all 40 lights separates them by
/// 15%: the held-out error of a fit from fewer lights is a poorer proxy of
/// the all-lights fit's, and `auto` scored 3.63 against rung 3's 2.96;
/// leave-one-out (39 training lights) scored 3.06 (`relume bench ladder`,
/// 2026-12-24, docs/MODEL.md §6).
pub const LEAVE_ONE_OUT: usize = 0;

/// The archive's default error budget E (`relume fit --max-error 1`, 8-bit
/// units, RMSE per channel): a model error below what quantisation adds
/// anyway buys nothing visible.
pub const DEFAULT_BUDGET: f64 = 1.0;

/// [`Chooser::tolerance`] by default. Not the paired per-light standard
/// error ([`TileCv::paired_difference`]): a gain concentrated on the few
/// lights that put a highlight in the tile is real, yet its per-light
/// differences look like noise (one light of 40 carrying a gain B gives a
/// mean B/40 and a standard error B/40), and the one-standard-error rule
/// kept 7 of 16 slippery tiles below rung 3 at a held-out RMSE of 4.05
/// against rung 3's 2.96 (`relume bench ladder`, 2026-12-24).
pub const DEFAULT_TOLERANCE: f64 = 0.02;

/// The chooser's rule (docs/MODEL.md §5): per tile, the rung of fewest coded
/// bytes among the admissible ones; a rung is admissible when its CV error
/// is within the error budget, or within `tolerance` (relative) of the best
/// rung's. Ties go to the lower rung.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Chooser {
    /// Error budget E in `unit`s (RMSE per channel, as the archive's
    /// `--max-error`); 0: only the best rungs are admissible.
    pub budget: f64,
    /// Relative CV error within which a rung ties the best (0.02: the
    /// issue's "within 2%").
    pub tolerance: f64,
    /// Scale of the error: 255 for values in [0, 1] (8-bit units).
    pub unit: f64,
}

impl Default for Chooser {
    fn default() -> Self {
        Chooser {
            budget: DEFAULT_BUDGET,
            tolerance: DEFAULT_TOLERANCE,
            unit: 255.0,
        }
    }
}

/// One tile's cross-validation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileCv {
    /// The tile (stride 1).
    pub tile: TexelSet,
    /// Texels validated.
    pub texels: usize,
    /// Held-out RMSE per rung (value units), in the order of the rungs given.
    pub errors: Vec<(Rung, f64)>,
    /// Per rung (same order), the held-out MSE at each light (value units²;
    /// every light is held out once, in its fold).
    pub light_mse: Vec<Vec<f64>>,
    /// Per rung (same order), coded bytes per texel of the rung's planes
    /// fitted from all lights on the validated texels ([`code_planes`], one
    /// block per tile; no mips).
    pub bytes: Vec<f64>,
    /// The refit fallback was used (a fold's light set drops a term).
    pub refit: bool,
}

impl TileCv {
    /// Mean and standard error of the paired per-light differences of the
    /// held-out MSE of rung `a` minus rung `b` (indices into [`TileCv::errors`]).
    pub fn paired_difference(&self, a: usize, b: usize) -> (f64, f64) {
        let d: Vec<f64> = self.light_mse[a]
            .iter()
            .zip(&self.light_mse[b])
            .map(|(x, y)| x - y)
            .collect();
        let f = d.len() as f64;
        let mean = d.iter().sum::<f64>() / f.max(1.0);
        let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (f - 1.0).max(1.0);
        (mean, (var / f.max(1.0)).sqrt())
    }

    /// The CV noise of rung `i`'s RMSE (value units): the standard error of
    /// the mean of its per-light MSEs, carried to the RMSE (δe ≈ δMSE / 2e).
    pub fn noise(&self, i: usize) -> f64 {
        let m = &self.light_mse[i];
        let f = m.len() as f64;
        let mean = m.iter().sum::<f64>() / f.max(1.0);
        let var = m.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (f - 1.0).max(1.0);
        let e = self.errors[i].1;
        if e > 0.0 {
            (var / f.max(1.0)).sqrt() / (2.0 * e)
        } else {
            0.0
        }
    }
}

/// The rung [`Chooser`] picks for a tile; None for a tile with no rungs.
pub fn choose(cv: &TileCv, rule: &Chooser) -> Option<Rung> {
    let finite = |e: f64| if e.is_finite() { e } else { f64::INFINITY };
    let best =
        (0..cv.errors.len()).min_by(|&a, &b| finite(cv.errors[a].1).total_cmp(&finite(cv.errors[b].1)))?;
    let e_best = finite(cv.errors[best].1);
    let admissible = |i: usize| {
        let e = finite(cv.errors[i].1);
        rule.unit * e <= rule.budget || i == best || e <= e_best * (1.0 + rule.tolerance)
    };
    let bytes = |i: usize| {
        cv.bytes
            .get(i)
            .copied()
            .unwrap_or(cv.errors[i].0.coefficients() as f64)
    };
    (0..cv.errors.len())
        .filter(|&i| admissible(i))
        .min_by(|&a, &b| bytes(a).total_cmp(&bytes(b)).then(a.cmp(&b)))
        .map(|i| cv.errors[i].0)
}

/// The tiles of a width × height image, row by row.
pub fn tiles(width: u32, height: u32, tile: u32) -> Vec<TexelSet> {
    let t = tile.max(1);
    let mut out = Vec::new();
    for y0 in (0..height).step_by(t as usize) {
        for x0 in (0..width).step_by(t as usize) {
            out.push(TexelSet::region(x0, y0, t.min(width - x0), t.min(height - y0)));
        }
    }
    out
}

/// The layout shared by both CV paths: the validated texels, the tiles and
/// the folds.
struct Layout {
    set: TexelSet,
    tiles: Vec<TexelSet>,
    tiles_x: usize,
    tile: u32,
    folds: Vec<Vec<usize>>,
    /// fold of each light
    fold_of: Vec<usize>,
}

impl Layout {
    fn new(obs: &Observations, opts: &CvOptions) -> Result<Layout, LadderError> {
        let n = obs.lights().len();
        let folds = if opts.folds == LEAVE_ONE_OUT {
            n
        } else {
            opts.folds
        };
        if folds < 2 || folds > n {
            return Err(LadderError::BadCv(format!(
                "{folds} folds for {n} lights (need 2 ≤ folds ≤ lights)"
            )));
        }
        if opts.tile == 0 {
            return Err(LadderError::BadCv("tile side 0".into()));
        }
        let (w, h) = (obs.width(), obs.height());
        Ok(Layout {
            set: TexelSet::full(w, h).strided(opts.stride),
            tiles: tiles(w, h, opts.tile),
            tiles_x: w.div_ceil(opts.tile) as usize,
            tile: opts.tile,
            folds: (0..folds)
                .map(|f| (0..n).filter(|i| i % folds == f).collect())
                .collect(),
            fold_of: (0..n).map(|i| i % folds).collect(),
        })
    }

    fn tile_of(&self, c: usize, r: usize) -> usize {
        let (x, y) = self.set.texel(c, r);
        (y / self.tile) as usize * self.tiles_x + (x / self.tile) as usize
    }

    /// Validated texels per tile.
    fn texels(&self) -> Vec<usize> {
        let mut t = vec![0usize; self.tiles.len()];
        for r in 0..self.set.rows() {
            for c in 0..self.set.cols() {
                t[self.tile_of(c, r)] += 1;
            }
        }
        t
    }

    /// Squared-error sums indexed [(rung · tiles + tile) · lights + light].
    fn zero(&self, rungs: usize) -> Vec<f64> {
        vec![0f64; rungs * self.tiles.len() * self.fold_of.len()]
    }

    fn at(&self, rung: usize, tile: usize, light: usize) -> usize {
        (rung * self.tiles.len() + tile) * self.fold_of.len() + light
    }
}

/// Leave-k-lights-out CV error of every rung on every tile, and each rung's
/// coded bytes (see the module docs): by the hat-matrix identity when every
/// fold's light set has full rank in every basis, else by refits.
pub fn cross_validate(
    obs: &Observations,
    rungs: &[Rung],
    opts: &CvOptions,
) -> Result<Vec<TileCv>, LadderError> {
    let layout = Layout::new(obs, opts)?;
    let mut bases: Vec<_> = rungs.iter().map(|r| r.basis()).collect();
    bases.sort_by_key(|b| b.name());
    bases.dedup();
    let mut identities = Vec::new();
    for basis in bases {
        match FoldIdentity::new(&basis, obs.lights(), &layout.folds, opts.fit.rcond)? {
            Some(id) => identities.push((basis, id)),
            None => return cross_validate_refit(obs, rungs, opts),
        }
    }
    let mut sums = layout.zero(rungs.len());
    let mut samples: Vec<Option<LadderMaps>> = vec![None; rungs.len()];
    let all: Vec<usize> = (0..obs.lights().len()).collect();
    for (basis, id) in identities {
        let k = accumulate(obs, &id.solver, &all, &layout.set);
        let mine: Vec<usize> = (0..rungs.len()).filter(|&i| rungs[i].basis() == basis).collect();
        let fits: Vec<LadderFit> = mine
            .iter()
            .map(|&i| finish_all(obs, rungs[i], &id.solver, &k, layout.set, &opts.fit))
            .collect();
        let maps: Vec<&LadderMaps> = fits.iter().map(|f| &f.maps).collect();
        let part = held_out_sums(obs, &layout, &id, &k, &maps);
        for (j, &i) in mine.iter().enumerate() {
            for t in 0..layout.tiles.len() {
                for l in 0..layout.fold_of.len() {
                    sums[layout.at(i, t, l)] = part[layout.at(j, t, l)];
                }
            }
        }
        for (f, &i) in fits.into_iter().zip(&mine) {
            samples[i] = Some(f.maps);
        }
    }
    let samples: Vec<LadderMaps> = samples
        .into_iter()
        .map(|m| m.expect("every rung's basis is validated"))
        .collect();
    summarise(obs, rungs, &layout, &sums, &samples, false)
}

/// Cross-validation by refitting every rung per fold from the other lights
/// (bases refitted too): the reference of the hat-matrix path, and its
/// fallback for light sets where a fold drops a term.
pub fn cross_validate_refit(
    obs: &Observations,
    rungs: &[Rung],
    opts: &CvOptions,
) -> Result<Vec<TileCv>, LadderError> {
    let layout = Layout::new(obs, opts)?;
    let (w, set) = (obs.width() as usize, layout.set);
    let cols = set.cols();
    let mut sums = layout.zero(rungs.len());
    for (fold, held) in layout.folds.iter().enumerate() {
        let train: Vec<usize> = (0..obs.lights().len())
            .filter(|&i| layout.fold_of[i] != fold)
            .collect();
        let fits = fit_rungs(obs, rungs, &train, set, &opts.fit)?;
        for (ri, f) in fits.iter().enumerate() {
            for &li in held {
                let b = basis_row_f32(f.maps.rung, &obs.lights()[li]);
                let img = obs.image(li);
                let per_tile = (0..set.rows())
                    .into_par_iter()
                    .map(|r| {
                        let mut acc = vec![0f64; layout.tiles.len()];
                        for c in 0..cols {
                            let (x, y) = set.texel(c, r);
                            let i = (y as usize * w + x as usize) * 3;
                            let p = eval_texel(f.maps.rung, f.maps.texel(r * cols + c), &b);
                            let e: f64 = (0..3).map(|ch| f64::from(p[ch] - img[i + ch]).powi(2)).sum();
                            acc[layout.tile_of(c, r)] += e;
                        }
                        acc
                    })
                    .reduce(|| vec![0f64; layout.tiles.len()], add_into);
                for (t, v) in per_tile.into_iter().enumerate() {
                    sums[layout.at(ri, t, li)] += v;
                }
            }
        }
    }
    let all: Vec<usize> = (0..obs.lights().len()).collect();
    let samples: Vec<LadderMaps> = fit_rungs(obs, rungs, &all, set, &opts.fit)?
        .into_iter()
        .map(|f| f.maps)
        .collect();
    summarise(obs, rungs, &layout, &sums, &samples, true)
}

fn add_into(mut a: Vec<f64>, b: Vec<f64>) -> Vec<f64> {
    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
    a
}

/// The per-tile report from the squared-error sums and the rungs' fits on
/// the validated texels (coded per tile for the bytes).
fn summarise(
    obs: &Observations,
    rungs: &[Rung],
    layout: &Layout,
    sums: &[f64],
    samples: &[LadderMaps],
    refit: bool,
) -> Result<Vec<TileCv>, LadderError> {
    let texels = layout.texels();
    let n = obs.lights().len();
    let stride = layout.set.stride.max(1);
    layout
        .tiles
        .par_iter()
        .enumerate()
        .map(|(t, &tile)| {
            let count = (3 * texels[t]).max(1) as f64;
            let total = (3 * n * texels[t]).max(1) as f64;
            let light_mse: Vec<Vec<f64>> = (0..rungs.len())
                .map(|ri| (0..n).map(|l| sums[layout.at(ri, t, l)] / count).collect())
                .collect();
            let errors = (0..rungs.len())
                .map(|ri| {
                    let s: f64 = (0..n).map(|l| sums[layout.at(ri, t, l)]).sum();
                    (rungs[ri], (s / total).sqrt())
                })
                .collect();
            let bytes = samples
                .iter()
                .map(|m| {
                    let sub = sub_maps(m, &tile, stride);
                    let (b, _) = code_planes(&sub, layout.tile)?;
                    Ok(b as f64 / sub.set.len().max(1) as f64)
                })
                .collect::<Result<Vec<f64>, LadderError>>()?;
            Ok(TileCv {
                tile,
                texels: texels[t],
                errors,
                light_mse,
                bytes,
                refit,
            })
        })
        .collect()
}

/// The part of strided maps (covering the image from (0, 0)) inside `tile`.
fn sub_maps(m: &LadderMaps, tile: &TexelSet, stride: u32) -> LadderMaps {
    let n = m.rung.coefficients();
    let (c0, r0) = (
        tile.x0.div_ceil(stride) as usize,
        tile.y0.div_ceil(stride) as usize,
    );
    let c1 = ((tile.x0 + tile.width).div_ceil(stride) as usize).min(m.set.cols());
    let r1 = ((tile.y0 + tile.height).div_ceil(stride) as usize).min(m.set.rows());
    let mut coefs = Vec::with_capacity((c1 - c0) * (r1 - r0) * n);
    for r in r0..r1 {
        coefs.extend_from_slice(&m.coefs[(r * m.set.cols() + c0) * n..(r * m.set.cols() + c1) * n]);
    }
    LadderMaps {
        rung: m.rung,
        set: TexelSet {
            x0: c0 as u32 * stride,
            y0: r0 as u32 * stride,
            // only the counts of columns and rows are meant here
            width: (c1 - c0) as u32 * stride,
            height: (r1 - r0) as u32 * stride,
            stride,
        },
        coefs,
    }
}

/// One basis' all-lights solver and the fold matrices of the identity.
struct FoldIdentity {
    solver: BasisSolver,
    /// A in f32, N×M row-major.
    rows: Vec<f32>,
    /// Per fold, (I − H_ff)⁻¹ (|f|×|f|, row-major, f64).
    inv: Vec<Vec<f64>>,
}

impl FoldIdentity {
    /// None when the identity does not apply: the basis loses a term for
    /// all the lights or for a fold's training lights.
    fn new(
        basis: &super::Basis,
        lights: &[LightDir],
        folds: &[Vec<usize>],
        rcond: f64,
    ) -> Result<Option<FoldIdentity>, LadderError> {
        let solver = BasisSolver::new(basis, lights, rcond)?;
        if !solver.full_rank() {
            return Ok(None);
        }
        for held in folds {
            let train: Vec<LightDir> = (0..lights.len())
                .filter(|i| !held.contains(i))
                .map(|i| lights[i])
                .collect();
            if train.is_empty() || !BasisSolver::new(basis, &train, rcond)?.full_rank() {
                return Ok(None);
            }
        }
        let h = solver.hat();
        let mut inv = Vec::with_capacity(folds.len());
        for held in folds {
            let k = held.len();
            let block =
                nalgebra::DMatrix::from_fn(k, k, |a, b| f64::from(u8::from(a == b)) - h[(held[a], held[b])]);
            let Some(w) = block.try_inverse() else {
                return Ok(None);
            };
            inv.push((0..k * k).map(|i| w[(i / k, i % k)]).collect());
        }
        let m = solver.terms();
        let rows = (0..lights.len())
            .flat_map(|i| solver.design_row(i).into_iter().map(|v| v as f32))
            .collect::<Vec<f32>>();
        debug_assert_eq!(rows.len(), lights.len() * m);
        Ok(Some(FoldIdentity { solver, rows, inv }))
    }
}

/// Squared held-out errors of the rungs of one basis (`maps`: their fits on
/// the validated texels, for the base colours), by the identity; indexed as
/// [`Layout::at`] with the rungs of `maps`.
fn held_out_sums(
    obs: &Observations,
    layout: &Layout,
    id: &FoldIdentity,
    k: &[f32],
    maps: &[&LadderMaps],
) -> Vec<f64> {
    let n = obs.lights().len();
    let m = id.solver.terms();
    let set = layout.set;
    let (cols, stride, width) = (set.cols(), set.stride.max(1) as usize, obs.width() as usize);
    let projectors: Vec<Rung> = maps.iter().map(|f| f.rung).collect();
    (0..set.rows())
        .into_par_iter()
        .map(|r| {
            let mut acc = layout.zero(maps.len());
            let y = set.y0 as usize + r * stride;
            let first = (y * width + set.x0 as usize) * 3;
            // observed values and all-lights residuals, [texel][light][channel]
            let mut obsv = vec![0f32; cols * n * 3];
            let mut res = vec![0f32; cols * n * 3];
            let k_row = &k[r * cols * 3 * m..(r + 1) * cols * 3 * m];
            for i in 0..n {
                let a = &id.rows[i * m..(i + 1) * m];
                let img = &obs.image(i)[first..];
                for c in 0..cols {
                    let kc = &k_row[c * 3 * m..(c + 1) * 3 * m];
                    for ch in 0..3 {
                        let v = img[c * stride * 3 + ch];
                        let fit: f32 = a.iter().zip(&kc[ch * m..(ch + 1) * m]).map(|(x, y)| x * y).sum();
                        obsv[(c * n + i) * 3 + ch] = v;
                        res[(c * n + i) * 3 + ch] = v - fit;
                    }
                }
            }
            // rung 4's held-out values y_f − (I − H_ff)⁻¹ r_f, [light][channel]
            let mut p4 = vec![[0f64; 3]; n];
            for c in 0..cols {
                let yv = &obsv[c * n * 3..(c + 1) * n * 3];
                let rv = &res[c * n * 3..(c + 1) * n * 3];
                for (held, w) in layout.folds.iter().zip(&id.inv) {
                    let kf = held.len();
                    for (a, &ia) in held.iter().enumerate() {
                        let mut e = [0f64; 3];
                        for (b, &ib) in held.iter().enumerate() {
                            let wab = w[a * kf + b];
                            for ch in 0..3 {
                                e[ch] += wab * f64::from(rv[ib * 3 + ch]);
                            }
                        }
                        p4[ia] = std::array::from_fn(|ch| f64::from(yv[ia * 3 + ch]) - e[ch]);
                    }
                }
                let tile = layout.tile_of(c, r);
                for (ri, (rung, fit)) in projectors.iter().zip(maps).enumerate() {
                    let q = match rung {
                        Rung::Rgb(_) => None,
                        _ => {
                            let b = &fit.texel(r * cols + c)[..3];
                            Some(colour_projector(*rung, [0, 1, 2].map(|i| f64::from(b[i]))))
                        }
                    };
                    for i in 0..n {
                        let p = match q {
                            None => p4[i],
                            Some(q) => std::array::from_fn(|ch| (0..3).map(|j| q[ch][j] * p4[i][j]).sum()),
                        };
                        let e: f64 = (0..3)
                            .map(|ch| (p[ch].max(0.0) - f64::from(yv[i * 3 + ch])).powi(2))
                            .sum();
                        acc[layout.at(ri, tile, i)] += e;
                    }
                }
            }
            acc
        })
        .reduce(|| layout.zero(maps.len()), add_into)
}

/// One tile of an `auto` fit.
#[derive(Clone, Debug)]
pub struct AutoTile {
    pub cv: TileCv,
    pub chosen: Rung,
    /// The chosen rung fitted on the tile's texels from every light.
    pub fit: LadderFit,
}

/// The per-tile ladder: CV, choice, and each tile fitted with its rung.
#[derive(Clone, Debug)]
pub struct AutoFit {
    pub tiles: Vec<AutoTile>,
}

impl AutoFit {
    /// Mean float coefficients per texel over the image.
    pub fn coefficients_per_texel(&self) -> f64 {
        let (mut coefs, mut texels) = (0f64, 0f64);
        for t in &self.tiles {
            let n = t.fit.maps.set.len() as f64;
            coefs += n * t.chosen.coefficients() as f64;
            texels += n;
        }
        coefs / texels.max(1.0)
    }
}

/// Cross-validates `rungs` (bottom-up), chooses per tile with `rule`, and
/// fits each tile with its rung from every light.
pub fn fit_auto(
    obs: &Observations,
    rungs: &[Rung],
    opts: &CvOptions,
    rule: &Chooser,
) -> Result<AutoFit, LadderError> {
    let cv = cross_validate(obs, rungs, opts)?;
    let all: Vec<usize> = (0..obs.lights().len()).collect();
    let tiles = cv
        .into_iter()
        .map(|cv| {
            let chosen = choose(&cv, rule).ok_or(LadderError::BadCv("no rungs".into()))?;
            let fit = fit_rungs(obs, &[chosen], &all, cv.tile, &opts.fit)?.remove(0);
            Ok(AutoTile { cv, chosen, fit })
        })
        .collect::<Result<Vec<_>, LadderError>>()?;
    Ok(AutoFit { tiles })
}
