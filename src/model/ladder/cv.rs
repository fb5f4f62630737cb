//! Leave-k-lights-out cross-validation per tile, and the per-tile choice of
//! a rung by error against bytes (docs/MODEL.md §5).
//!
//! The capture's lights are split into F folds (light i in fold i mod F; for
//! a Fibonacci or dome ordering each fold is spread over the hemisphere).
//! For each fold every rung is fitted from the other lights, one
//! pseudo-inverse per fold and basis shared by all texels, on every
//! `stride`-th texel in each direction, and relit at the fold's lights; the
//! squared differences to the captured values are summed per tile. A tile's
//! CV error of a rung is the RMSE over its sampled texels, held-out lights
//! and channels.
//!
//! The chooser minimises J = (unit · e_CV)² + λ · bytes: a rung costs
//! `bytes_per_coefficient` × its coefficients per texel, so a tile climbs
//! only when the drop in squared held-out error pays for the extra bytes.
//! The full rate–distortion coupling (quantised, compressed bytes) is the
//! rate–distortion issue's; this is its placeholder with a documented price.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::fit::{basis_row_f32, eval_texel, fit_rungs, FitOptions, LadderFit, Observations, TexelSet};
use super::{LadderError, Rung};

/// Cross-validation settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CvOptions {
    /// Folds F (each leaves out about N/F lights); 2 ≤ F ≤ N.
    pub folds: usize,
    /// Every `stride`-th texel in each direction is validated (1: all).
    pub stride: u32,
    /// Side of the square tiles the choice is made for.
    pub tile: u32,
    pub fit: FitOptions,
}

impl Default for CvOptions {
    /// 5 folds (8 of 40 lights held out each), every 2nd texel each way, 256² tiles.
    fn default() -> Self {
        CvOptions {
            folds: 5,
            stride: 2,
            tile: 256,
            fit: FitOptions::default(),
        }
    }
}

/// The price of bytes in squared error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CostModel {
    /// Bytes one coefficient costs per texel (1: an 8-bit code, before
    /// entropy coding).
    pub bytes_per_coefficient: f64,
    /// λ: squared error (in `unit`s²) one byte per texel is worth.
    pub lambda: f64,
    /// Scale of the error: 255 for values in [0, 1] (8-bit units).
    pub unit: f64,
}

/// λ of [`CostModel::default`], in 8-bit units² per byte per texel: climbing
/// from rung 1 (9 coefficients) to rung 3 with HSH-16 (35) must cut the
/// held-out MSE by 26 · 0.05 = 1.3 (e.g. an RMSE of 1.6 to 0.3), well above
/// what 8-bit rounding lets a higher rung "gain" on a matte (rung-1) tile
/// (tests/model_ladder.rs). A placeholder until the rate–distortion issue's
/// error budget prices the bytes (docs/MODEL.md §5).
pub const DEFAULT_LAMBDA: f64 = 0.05;

impl Default for CostModel {
    fn default() -> Self {
        CostModel {
            bytes_per_coefficient: 1.0,
            lambda: DEFAULT_LAMBDA,
            unit: 255.0,
        }
    }
}

impl CostModel {
    /// J of a rung with CV RMSE `rmse` (value units).
    pub fn cost(&self, rung: Rung, rmse: f64) -> f64 {
        let e = self.unit * rmse;
        e * e + self.lambda * self.bytes_per_coefficient * rung.coefficients() as f64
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
}

/// The rung of least J; on a tie the earlier one (list the ladder bottom-up).
/// None for an empty list.
pub fn choose(errors: &[(Rung, f64)], cost: &CostModel) -> Option<Rung> {
    let mut best: Option<(Rung, f64)> = None;
    for &(rung, e) in errors {
        let j = cost.cost(rung, if e.is_finite() { e } else { f64::INFINITY });
        if best.is_none_or(|(_, bj)| j < bj) {
            best = Some((rung, j));
        }
    }
    best.map(|(r, _)| r)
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

/// Leave-k-lights-out CV error of every rung on every tile (see the module docs).
pub fn cross_validate(
    obs: &Observations,
    rungs: &[Rung],
    opts: &CvOptions,
) -> Result<Vec<TileCv>, LadderError> {
    let n = obs.lights().len();
    if opts.folds < 2 || opts.folds > n {
        return Err(LadderError::BadCv(format!(
            "{} folds for {n} lights (need 2 ≤ folds ≤ lights)",
            opts.folds
        )));
    }
    if opts.tile == 0 {
        return Err(LadderError::BadCv("tile side 0".into()));
    }
    let (w, h) = (obs.width(), obs.height());
    let tile_sets = tiles(w, h, opts.tile);
    let tiles_x = w.div_ceil(opts.tile) as usize;
    let set = TexelSet::full(w, h).strided(opts.stride);
    let cols = set.cols();
    let tile_of = |c: usize, r: usize| {
        let (x, y) = set.texel(c, r);
        (y / opts.tile) as usize * tiles_x + (x / opts.tile) as usize
    };
    // squared-error sums [rung][tile] and value counts per tile
    let mut sums = vec![vec![0f64; tile_sets.len()]; rungs.len()];
    let mut counts = vec![0u64; tile_sets.len()];
    for fold in 0..opts.folds {
        let train: Vec<usize> = (0..n).filter(|i| i % opts.folds != fold).collect();
        let held: Vec<usize> = (0..n).filter(|i| i % opts.folds == fold).collect();
        let fits = fit_rungs(obs, rungs, &train, set, &opts.fit)?;
        for (ri, f) in fits.iter().enumerate() {
            for &li in &held {
                let b = basis_row_f32(f.maps.rung, &obs.lights()[li]);
                let img = obs.image(li);
                let per_tile = (0..set.rows())
                    .into_par_iter()
                    .map(|r| {
                        let mut acc = vec![0f64; tile_sets.len()];
                        for c in 0..cols {
                            let (x, y) = set.texel(c, r);
                            let i = (y as usize * w as usize + x as usize) * 3;
                            let p = eval_texel(f.maps.rung, f.maps.texel(r * cols + c), &b);
                            let e: f64 = (0..3).map(|ch| f64::from(p[ch] - img[i + ch]).powi(2)).sum();
                            acc[tile_of(c, r)] += e;
                        }
                        acc
                    })
                    .reduce(
                        || vec![0f64; tile_sets.len()],
                        |mut a, b| {
                            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                            a
                        },
                    );
                sums[ri].iter_mut().zip(per_tile).for_each(|(s, v)| *s += v);
            }
        }
        for r in 0..set.rows() {
            for c in 0..cols {
                counts[tile_of(c, r)] += 3 * held.len() as u64;
            }
        }
    }
    Ok(tile_sets
        .into_iter()
        .enumerate()
        .map(|(t, tile)| TileCv {
            tile,
            texels: (counts[t] / (3 * n as u64)) as usize,
            errors: rungs
                .iter()
                .enumerate()
                .map(|(ri, &r)| (r, (sums[ri][t] / counts[t].max(1) as f64).sqrt()))
                .collect(),
        })
        .collect())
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

/// Cross-validates `rungs` (bottom-up), chooses per tile with `cost`, and fits
/// each tile with its rung from every light.
pub fn fit_auto(
    obs: &Observations,
    rungs: &[Rung],
    opts: &CvOptions,
    cost: &CostModel,
) -> Result<AutoFit, LadderError> {
    let cv = cross_validate(obs, rungs, opts)?;
    let all: Vec<usize> = (0..obs.lights().len()).collect();
    let tiles = cv
        .into_iter()
        .map(|cv| {
            let chosen = choose(&cv.errors, cost).ok_or(LadderError::BadCv("no rungs".into()))?;
            let fit = fit_rungs(obs, &[chosen], &all, cv.tile, &opts.fit)?.remove(0);
            Ok(AutoTile { cv, chosen, fit })
        })
        .collect::<Result<Vec<_>, LadderError>>()?;
    Ok(AutoFit { tiles })
}
