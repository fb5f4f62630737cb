//! `relume bench ladder` (issue 19): every rung of the model ladder and the
//! per-tile `auto` choice on the synth scenes, against the analytic truth.
//!
//! Each scene is rendered at `size`² under the 40 spread lights of `relume
//! synth` and quantised to 8 bits as its PNG capture is (held in memory, no
//! archive), then every rung is fitted from the float values of those codes
//! (`model::ladder`, in-memory, all cores) and relit at the 8 held-out lights
//! of the sweep (seed 1); the error is against the scene's float render,
//! both clamped to [0, 1], in 8-bit units, as `bench sweep` measures it.
//! The RMSE is of the float coefficients; the bytes are an estimate, with
//! the RMSE of the same estimate's dequantised coefficients beside it
//! ([`bytes_estimate`]): the archive format for rungs 2–4 is a later step.
//!
//! Times are medians of `reps` runs; the floor is one pass reading every
//! image value, in the same run. Nothing here asserts a time.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;

use super::median;
use super::sweep::{stability_sets, ErrorSum};
use crate::model::ladder::{
    self, Basis, BasisSolver, CostModel, CvOptions, FitOptions, LadderMaps, LightBasis, Observations, Rung,
    LADDER_BASIS,
};
use crate::model::LightDir;
use crate::synth::{held_out_lights, quantise8, spread_lights, Scene, SceneData};

/// Seed of the scenes and held-out lights (the sweep's).
const SEED: u64 = 1;

/// What to measure.
#[derive(Clone, Debug)]
pub struct LadderBench {
    pub size: u32,
    pub lights: usize,
    pub held: usize,
    pub scenes: Vec<Scene>,
    pub reps: usize,
    pub cv: CvOptions,
    pub cost: CostModel,
}

impl LadderBench {
    /// The setting at `size`²: bumps, slippery, Lambert; 40 lights,
    /// 8 held out, 3 repetitions.
    pub fn new(size: u32) -> LadderBench {
        LadderBench {
            size,
            lights: 40,
            held: 8,
            scenes: vec![Scene::Bumps, Scene::Slippery, Scene::Lambert],
            reps: 3,
            cv: CvOptions {
                tile: 256.min(size),
                ..CvOptions::default()
            },
            cost: CostModel::default(),
        }
    }
}

/// One measured model on one scene.
#[derive(Clone, Debug, Serialize)]
pub struct LadderRow {
    pub scene: String,
    /// `ptm`, `lrgb-hsh16`, …, or `auto`.
    pub model: String,
    /// 1–4 (0 for auto).
    pub level: u8,
    pub held_rmse: f64,
    /// Median fit time (s); for auto: CV, choice and the tiles' fits.
    pub fit_s: f64,
    /// Fit time over the ptm fit's in the same run.
    pub fit_over_ptm: f64,
    /// Fit time over the read floor's.
    pub fit_over_floor: f64,
    pub coefficients_per_texel: f64,
    /// Estimated stored bytes per texel, all mip levels ([`bytes_estimate`]).
    pub bytes_per_texel: f64,
    /// Held-out RMSE of the coefficients dequantised from that estimate.
    pub held_rmse_8bit: f64,
    /// auto only: tiles per rung 1–4.
    pub tiles_per_rung: Option<[usize; 4]>,
}

/// rung 2 with one candidate basis on one scene.
#[derive(Clone, Debug, Serialize)]
pub struct BasisRow {
    pub scene: String,
    pub basis: String,
    pub terms: usize,
    pub held_rmse: f64,
}

/// One candidate basis on one light set: conditioning of its light matrix.
#[derive(Clone, Debug, Serialize)]
pub struct ConditionRow {
    pub light_set: String,
    pub basis: String,
    pub rank: usize,
    pub terms: usize,
    pub condition_number: f64,
    pub dropped_terms: Vec<String>,
}

/// Everything a run measured.
#[derive(Clone, Debug, Serialize)]
pub struct LadderReport {
    pub machine: String,
    pub size: u32,
    pub lights: usize,
    pub held: usize,
    pub floor_s: f64,
    pub rows: Vec<LadderRow>,
    pub bases: Vec<BasisRow>,
    pub conditioning: Vec<ConditionRow>,
    pub wall_s: f64,
}

/// A scene's capture in memory: 8-bit codes as floats, one image per light.
struct SceneCapture {
    data: SceneData,
    lights: Vec<LightDir>,
    images: Vec<Vec<f32>>,
    held: Vec<LightDir>,
}

fn capture(scene: Scene, size: u32, lights: usize, held: usize) -> SceneCapture {
    let data = SceneData::new(scene, size, size, SEED);
    let lights = spread_lights(lights);
    let images = lights
        .iter()
        .map(|l| {
            data.render(l)
                .into_iter()
                .map(|v| f32::from(quantise8(v)) / 255.0)
                .collect()
        })
        .collect();
    let held = held_out_lights(held, SEED, &lights);
    SceneCapture {
        data,
        lights,
        images,
        held,
    }
}

/// Held-out error of a set of fitted tiles (covering the image) at `held`.
fn held_error(tiles: &[&LadderMaps], data: &SceneData, held: &[LightDir]) -> ErrorSum {
    let w = data.width as usize;
    let mut e = ErrorSum::default();
    let mut relit = vec![0f32; w * data.height as usize * 3];
    for l in held {
        for maps in tiles {
            let tile = maps.relight(l);
            let cols = maps.set.cols();
            for r in 0..maps.set.rows() {
                let (x, y) = maps.set.texel(0, r);
                let o = (y as usize * w + x as usize) * 3;
                relit[o..o + 3 * cols].copy_from_slice(&tile[r * cols * 3..(r + 1) * cols * 3]);
            }
        }
        e.add(&relit, &data.render(l));
    }
    e
}

/// Side of the blocks [`bytes_estimate`] quantises and compresses separately.
pub const ESTIMATE_BLOCK: u32 = 256;

/// Stored bytes per texel of `maps`, estimated, and the maps dequantised from
/// it: per 256² block and coefficient plane, codes = 8-bit uniform over the
/// plane's range in the block (8 bytes of range), left-neighbour differences
/// along each row, zstd level 3; × 4/3 for the mip pyramid. A simple,
/// reproducible stand-in for the archive's codec (which does better on
/// rung 1: docs/FORMAT.md), the same for every rung.
pub fn bytes_estimate(maps: &LadderMaps) -> Result<(f64, LadderMaps)> {
    let n = maps.rung.coefficients();
    let (cols, rows) = (maps.set.cols(), maps.set.rows());
    let blk = ESTIMATE_BLOCK as usize;
    let mut out = maps.clone();
    let mut bytes = 0usize;
    let mut codes = Vec::with_capacity(blk * blk);
    for by in (0..rows).step_by(blk) {
        for bx in (0..cols).step_by(blk) {
            let (bw, bh) = (blk.min(cols - bx), blk.min(rows - by));
            let idx = |x: usize, y: usize, p: usize| ((by + y) * cols + bx + x) * n + p;
            for p in 0..n {
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for y in 0..bh {
                    for x in 0..bw {
                        let v = maps.coefs[idx(x, y, p)];
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
                let step = if hi > lo { (hi - lo) / 255.0 } else { 1.0 };
                codes.clear();
                for y in 0..bh {
                    let mut prev = 0u8;
                    for x in 0..bw {
                        let i = idx(x, y, p);
                        let q = ((maps.coefs[i] - lo) / step).round().clamp(0.0, 255.0) as u8;
                        out.coefs[i] = lo + f32::from(q) * step;
                        codes.push(q.wrapping_sub(prev));
                        prev = q;
                    }
                }
                bytes += 8 + zstd::bulk::compress(&codes, 3)?.len();
            }
        }
    }
    Ok((bytes as f64 * 4.0 / 3.0 / maps.set.len() as f64, out))
}

/// Runs `f` `reps` times: the median time and the last result.
fn timed<T>(reps: usize, mut f: impl FnMut() -> Result<T>) -> Result<(Duration, T)> {
    let (mut times, mut last) = (Vec::new(), None);
    for _ in 0..reps.max(1) {
        let start = Instant::now();
        last = Some(f()?);
        times.push(start.elapsed());
    }
    Ok((median(times), last.expect("one run")))
}

/// The read floor: one pass summing every value of every image.
fn read_floor(images: &[Vec<f32>]) -> f64 {
    use rayon::prelude::*;
    images
        .par_iter()
        .map(|i| i.iter().map(|&v| f64::from(v)).sum::<f64>())
        .sum()
}

/// Runs the benchmark; `log` receives progress lines.
pub fn run(b: &LadderBench, log: &dyn Fn(&str)) -> Result<LadderReport> {
    let started = Instant::now();
    let ladder_rungs = Rung::ladder(LADDER_BASIS);
    let opts = FitOptions::default();
    let (mut rows, mut bases) = (Vec::new(), Vec::new());
    let mut floor_times = Vec::new();
    for &scene in &b.scenes {
        let cap = capture(scene, b.size, b.lights, b.held);
        let obs = Observations::new(
            b.size,
            b.size,
            &cap.lights,
            cap.images.iter().map(|i| i.as_slice()).collect(),
            None,
        )?;
        let (floor, _) = timed(b.reps, || Ok(read_floor(&cap.images)))?;
        floor_times.push(floor);
        let mut ptm_time = f64::NAN;
        for rung in ladder_rungs {
            let (t, f) = timed(b.reps, || Ok(ladder::fit(&obs, rung, &opts)?))?;
            let e = held_error(&[&f.maps], &cap.data, &cap.held);
            let (bytes, q) = bytes_estimate(&f.maps)?;
            let e8 = held_error(&[&q], &cap.data, &cap.held);
            if rung == Rung::Ptm {
                ptm_time = t.as_secs_f64();
            }
            rows.push(LadderRow {
                scene: scene.name().into(),
                model: rung.name(),
                level: rung.level(),
                held_rmse: e.rmse(),
                fit_s: t.as_secs_f64(),
                fit_over_ptm: t.as_secs_f64() / ptm_time,
                fit_over_floor: t.as_secs_f64() / floor.as_secs_f64(),
                coefficients_per_texel: rung.coefficients() as f64,
                bytes_per_texel: bytes,
                held_rmse_8bit: e8.rmse(),
                tiles_per_rung: None,
            });
            log(&format!(
                "{scene} {}: {:.3} ({:.3} at {bytes:.3} B/texel) in {:.3} s",
                rung.name(),
                e.rmse(),
                e8.rmse(),
                t.as_secs_f64()
            ));
        }
        let (t, auto) = timed(b.reps, || {
            Ok(ladder::fit_auto(&obs, &ladder_rungs, &b.cv, &b.cost)?)
        })?;
        let maps: Vec<&LadderMaps> = auto.tiles.iter().map(|t| &t.fit.maps).collect();
        let e = held_error(&maps, &cap.data, &cap.held);
        let (mut per, mut bytes, mut quant) = ([0usize; 4], 0f64, Vec::new());
        for tile in &auto.tiles {
            per[tile.chosen.level() as usize - 1] += 1;
            let (tile_bytes, q) = bytes_estimate(&tile.fit.maps)?;
            bytes += tile_bytes * tile.fit.maps.set.len() as f64;
            quant.push(q);
        }
        let bytes = bytes / (b.size as f64 * b.size as f64);
        let e8 = held_error(&quant.iter().collect::<Vec<_>>(), &cap.data, &cap.held);
        rows.push(LadderRow {
            scene: scene.name().into(),
            model: "auto".into(),
            level: 0,
            held_rmse: e.rmse(),
            fit_s: t.as_secs_f64(),
            fit_over_ptm: t.as_secs_f64() / ptm_time,
            fit_over_floor: t.as_secs_f64() / floor.as_secs_f64(),
            coefficients_per_texel: auto.coefficients_per_texel(),
            bytes_per_texel: bytes,
            held_rmse_8bit: e8.rmse(),
            tiles_per_rung: Some(per),
        });
        log(&format!(
            "{scene} auto: {:.3} ({:.3} at {bytes:.3} B/texel) in {:.3} s, tiles {per:?}",
            e.rmse(),
            e8.rmse(),
            t.as_secs_f64()
        ));
        for basis in Basis::HIGHER {
            let f = ladder::fit(&obs, Rung::Lrgb(basis), &opts)?;
            bases.push(BasisRow {
                scene: scene.name().into(),
                basis: basis.name().into(),
                terms: basis.terms(),
                held_rmse: held_error(&[&f.maps], &cap.data, &cap.held).rmse(),
            });
        }
    }
    let mut conditioning = Vec::new();
    let mut sets = vec![(format!("spread {}", b.lights), spread_lights(b.lights))];
    sets.extend(stability_sets());
    for (name, lights) in sets {
        for basis in Basis::ALL {
            let s = BasisSolver::new(&basis, &lights, opts.rcond)?;
            let c = s.conditioning();
            let mut dropped: Vec<String> = c.dropped.iter().flat_map(|d| d.terms.clone()).collect();
            dropped.sort();
            dropped.dedup();
            conditioning.push(ConditionRow {
                light_set: name.clone(),
                basis: basis.name().into(),
                rank: c.rank,
                terms: c.terms,
                condition_number: c.condition_number,
                dropped_terms: dropped,
            });
        }
    }
    Ok(LadderReport {
        machine: super::machine(),
        size: b.size,
        lights: b.lights,
        held: b.held,
        floor_s: median(floor_times).as_secs_f64(),
        rows,
        bases,
        conditioning,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// relight-cli's points, measured elsewhere (issue 19): scene, label, B/texel, RMSE.
pub const REFERENCE_POINTS: [(&str, &str, f64, f64); 2] = [
    ("bumps", "HSH-27 JPEG q95 (relight-cli)", 1.12, 1.82),
    ("slippery", "HSH-27 JPEG q95 (relight-cli)", 0.63, 6.10),
];

/// The report as Markdown: the ladder table with the reference points, the
/// basis candidates and their conditioning.
pub fn markdown(r: &LadderReport, b: &LadderBench) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# relume bench ladder\n\n{}; {}² synth scenes, seed {SEED}, {} lights, {} held out; \
         held-out RMSE in 8-bit units against the analytic render, of the float \
         coefficients and of the bytes estimate's (8-bit planes per 256² block, left \
         differences, zstd 3, × 4/3 for mips; not the archive codec); fit times are medians of {} runs, \
         in memory on all cores; read floor (one pass over every value) {:.3} s. \
         auto: {} folds, texel stride {}, {}² tiles, λ = {} per byte at {} byte/coefficient.\n",
        r.machine,
        r.size,
        r.lights,
        r.held,
        b.reps,
        r.floor_s,
        b.cv.folds,
        b.cv.stride,
        b.cv.tile,
        b.cost.lambda,
        b.cost.bytes_per_coefficient
    );
    let _ = writeln!(
        s,
        "| scene | model | held-out RMSE | est. B/texel | RMSE at est. | fit | × ptm | × floor | coefficients/texel | tiles per rung 1–4 |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        let tiles = row
            .tiles_per_rung
            .map(|t| format!("{}/{}/{}/{}", t[0], t[1], t[2], t[3]))
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.3} s | {:.2} | {:.1} | {:.1} | {} |",
            row.scene,
            row.model,
            row.held_rmse,
            row.bytes_per_texel,
            row.held_rmse_8bit,
            row.fit_s,
            row.fit_over_ptm,
            row.fit_over_floor,
            row.coefficients_per_texel,
            tiles
        );
    }
    for (scene, label, bytes, rmse) in REFERENCE_POINTS {
        let _ = writeln!(
            s,
            "| {scene} | {label}, measured elsewhere | | {bytes} | {rmse:.2} | | | | | |"
        );
    }
    let _ = writeln!(
        s,
        "| bumps / slippery | relume LRGB PTM today (`bench sweep` at 1024², issue 19), measured elsewhere | | | 4.53 / 8.90 | | | | | |"
    );
    let _ = writeln!(s, "\n## Rung 2's basis: held-out RMSE (LRGB)\n");
    let _ = writeln!(s, "| scene | basis | terms | held-out RMSE |\n|---|---|---|---|");
    for row in &r.bases {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2} |",
            row.scene, row.basis, row.terms, row.held_rmse
        );
    }
    let _ = writeln!(s, "\n## Conditioning (rcond {:e})\n", ladder::LADDER_RCOND);
    let _ = writeln!(
        s,
        "| light set | basis | rank / terms | condition number | dropped terms |\n|---|---|---|---|---|"
    );
    for c in &r.conditioning {
        let _ = writeln!(
            s,
            "| {} | {} | {} / {} | {:.3e} | {} |",
            c.light_set,
            c.basis,
            c.rank,
            c.terms,
            c.condition_number,
            c.dropped_terms.join(", ")
        );
    }
    let _ = writeln!(s, "\nwall time {:.1} s", r.wall_s);
    s
}
