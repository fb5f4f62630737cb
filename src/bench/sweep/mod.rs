//! The settings sweep (issue 5, `relume bench sweep`): what each setting costs
//! (time or bytes) against what it loses (error on analytic ground truth), in
//! six sections, written as `results.csv`, `results.md` and PNG plots with the
//! Pareto fronts marked.
//!
//! - **fit**: colour mode × value space × bits × light count × size on the synth
//!   scenes. Captures are real PNG archives read through `Capture`, fitted with
//!   `pipeline::fit_maps`; the floor is decoding the same images (all cores) in
//!   the same run. Error: held-out lights, relit from the quantised level 0 and
//!   compared (in the encoded output space, 8-bit units) with the scene's
//!   analytic render; plus the fit's own training RMSE.
//! - **storage**: bits × zstd level × prediction filters (all, or one fixed):
//!   bytes per texel of level 0's tiles against the error quantisation adds
//!   (compression is lossless) relative to the float fit; floor: one zstd-1
//!   pass over the level's raw codes.
//! - **mip**: refactor / naive filter against `pyramid::mip_error` at levels 1–4;
//!   floor: building the naive pyramid.
//! - **serve**: a relit 256² tile in each output format; floor: encoding the
//!   same relit tile alone; error of the decoded output against the float
//!   evaluator.
//! - **stability**: light families (uniform, ring, zenith, half-plane, 6 and
//!   400 lights) on an exactly rank-1 (Lambert) float capture: condition
//!   number, rank used, and the f32 fit's held-out error against an
//!   independent f64 per-texel least squares.
//! - **normals**: the angular error of the stored capture normals and of the
//!   normals from the 8-bit coefficients against the scenes' analytic
//!   normals, per scene and light count of the first grid (`normals.rs`).
//!
//! Times are medians of `reps` repetitions; nothing here asserts a time.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::plot::{self, Series};
use super::{median, pareto};
use crate::capture::{Capture, CaptureLimits};
use crate::codec::image_out::{self, OutputFormat};
use crate::codec::tile::{self, Filter, TileGeometry};
use crate::model::evaluate::{relight, relight_float};
use crate::model::image::linear_to_srgb;
use crate::model::{
    fit_images, Bits, ColorMode, FloatMaps, Image, LightDir, QuantMaps, Region, ValueSpace, DEFAULT_RCOND,
    TERMS,
};
use crate::pipeline::{self, FitOptions, NoProgress};
use crate::pyramid::{self, MipFilter};
use crate::synth::{
    self, held_out_lights, spread_lights, ImageFormat, LightFamily, Scene, SceneData, SynthOptions,
};

mod fit;
mod mip;
mod normals;
mod output;
mod plots;
mod serving;
mod stability;
mod storage;

use fit::fit_section;
use mip::mip_section;
use normals::normals_section;
pub use normals::{angular_error, as_stored};
pub use output::{csv, markdown, pareto_groups, CSV_COLUMNS};
use plots::write_plots;
use serving::serve_section;
use stability::stability_section;
pub use stability::stability_sets;
use storage::storage_section;
pub use storage::{
    budget_markdown, budget_rows, budget_scene_fit, ladder_rows, write_budget_pareto, BudgetRow, BudgetScene,
    BUDGETS, BUDGET_TARGETS, LADDER_BUDGETS, PARETO_SCENES, PARETO_SVG, RELIGHT_CLI_HSH_POINTS,
    RELIGHT_CLI_POINTS,
};

/// Seed of every synthetic scene and held-out light set of the sweep.
const SEED: u64 = 1;

/// One grid of fits: every scene × light count at one size.
#[derive(Clone, Debug)]
pub struct FitGrid {
    pub size: u32,
    pub scenes: Vec<Scene>,
    pub lights: Vec<usize>,
}

/// What to sweep.
#[derive(Clone, Debug)]
pub struct SweepOptions {
    /// Grids of the fit section; the first grid's size is also the size of the
    /// storage, mip and serve sections.
    pub fit: Vec<FitGrid>,
    /// Light count of the reference fit (bumps, `fit` mode, encoded) used by the
    /// storage, mip and serve sections.
    pub reference_lights: usize,
    pub zstd_levels: Vec<i32>,
    /// Side of the float captures of the stability section.
    pub stability_size: u32,
    /// Held-out lights per error figure.
    pub held: usize,
    /// Repetitions per timing (the median is reported).
    pub reps: usize,
    /// Side of the served tile.
    pub tile: u32,
    /// Folder for the synthetic captures (kept and reused between runs).
    pub work: PathBuf,
    /// Folder for results.csv, results.md and the plots.
    pub out: PathBuf,
}

impl SweepOptions {
    /// `--quick`: 256², light counts 12, 40 and 80, zstd 1/3/9/19; under 2 minutes
    /// on 2 cores.
    pub fn quick(work: PathBuf, out: PathBuf) -> SweepOptions {
        SweepOptions {
            fit: vec![FitGrid {
                size: 256,
                scenes: vec![Scene::Slippery, Scene::Bumps, Scene::Lambert],
                lights: vec![12, 40, 80],
            }],
            reference_lights: 40,
            zstd_levels: vec![1, 3, 9, 19],
            stability_size: 32,
            held: 8,
            reps: 3,
            tile: 256,
            work,
            out,
        }
    }

    /// The full sweep: 512² over every scene and light count 12, 24, 40, 80,
    /// and `large` (2048 unless the machine cannot afford it) for bumps at 40
    /// and 80 lights.
    pub fn full(work: PathBuf, out: PathBuf, large: Option<u32>) -> SweepOptions {
        let mut fit = vec![FitGrid {
            size: 512,
            scenes: vec![Scene::Slippery, Scene::Bumps, Scene::Lambert],
            lights: vec![12, 24, 40, 80],
        }];
        if let Some(size) = large {
            fit.push(FitGrid {
                size,
                scenes: vec![Scene::Bumps],
                lights: vec![40, 80],
            });
        }
        SweepOptions {
            fit,
            stability_size: 64,
            ..SweepOptions::quick(work, out)
        }
    }

    /// A tiny sweep for the test suite: one small size, two scenes, 12 lights,
    /// one repetition, zstd 1 and 3.
    pub fn tiny(size: u32, work: PathBuf, out: PathBuf) -> SweepOptions {
        SweepOptions {
            fit: vec![FitGrid {
                size,
                scenes: vec![Scene::Bumps, Scene::Lambert],
                lights: vec![12],
            }],
            reference_lights: 12,
            zstd_levels: vec![1, 3],
            stability_size: size.min(16),
            held: 3,
            reps: 1,
            tile: size.min(256),
            work,
            out,
        }
    }
}

/// One result row; every section fills the columns that apply to it and
/// leaves the others NaN (empty in the CSV).
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// fit, storage, mip, serve or stability.
    pub section: &'static str,
    pub scene: String,
    pub size: u32,
    pub lights: usize,
    /// The setting, as `key=value` pairs.
    pub setting: String,
    /// Median time of the measured work (s).
    pub time_s: f64,
    /// What the floor is.
    pub floor: &'static str,
    /// Median time of the floor in the same run (s).
    pub floor_s: f64,
    pub ratio: f64,
    pub bytes_per_texel: f64,
    /// The section's error in 8-bit units (see the module doc).
    pub rmse: f64,
    pub psnr_db: f64,
    /// Training RMSE of the fit (8-bit units of the fit's value space).
    pub train_rmse: f64,
    pub condition: f64,
    pub rank: f64,
    /// Held-out RMSE against the analytic truth (stability section).
    pub truth_rmse: f64,
    /// Mean and 95th-percentile angle to the analytic normals, degrees
    /// (normals section).
    pub normal_mean_deg: f64,
    pub normal_p95_deg: f64,
    pub reps: usize,
    /// On the Pareto front of its group (see [`pareto_groups`]).
    pub pareto: bool,
}

impl Row {
    fn new(section: &'static str, scene: &str, size: u32, lights: usize, setting: String) -> Row {
        Row {
            section,
            scene: scene.to_string(),
            size,
            lights,
            setting,
            time_s: f64::NAN,
            floor: "",
            floor_s: f64::NAN,
            ratio: f64::NAN,
            bytes_per_texel: f64::NAN,
            rmse: f64::NAN,
            psnr_db: f64::NAN,
            train_rmse: f64::NAN,
            condition: f64::NAN,
            rank: f64::NAN,
            truth_rmse: f64::NAN,
            normal_mean_deg: f64::NAN,
            normal_p95_deg: f64::NAN,
            reps: 0,
            pareto: false,
        }
    }

    fn timed(mut self, floor: &'static str, time: Duration, floor_time: Duration, reps: usize) -> Row {
        self.time_s = time.as_secs_f64();
        self.floor = floor;
        self.floor_s = floor_time.as_secs_f64();
        self.ratio = self.time_s / self.floor_s;
        self.reps = reps;
        self
    }

    fn error(mut self, e: &ErrorSum) -> Row {
        self.rmse = e.rmse();
        self.psnr_db = e.psnr();
        self
    }
}

/// Pooled squared error of values clamped to [0, 1], as 8-bit output is:
/// RMSE in 8-bit units (× 255) and PSNR = 20 log10(255 / RMSE).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorSum {
    sum: f64,
    count: u64,
}

impl ErrorSum {
    /// Adds the differences of two equally long images.
    pub fn add(&mut self, a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len(), "images differ in size");
        self.sum += a
            .iter()
            .zip(b)
            .map(|(&x, &y)| {
                let d = x.clamp(0.0, 1.0) as f64 - y.clamp(0.0, 1.0) as f64;
                d * d
            })
            .sum::<f64>();
        self.count += a.len() as u64;
    }

    /// RMSE × 255; 0 when nothing was added.
    pub fn rmse(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum / self.count as f64).sqrt() * 255.0
        }
    }

    /// PSNR in dB for a peak of 255; infinite for a zero error.
    pub fn psnr(&self) -> f64 {
        20.0 * (255.0 / self.rmse()).log10()
    }
}

/// Converts relit values of `space` to the encoded output space (linear fits
/// are written sRGB-encoded, as `codec::image_out` does), in place.
pub fn to_encoded(rgb: &mut [f32], space: ValueSpace) {
    if space == ValueSpace::Linear {
        for v in rgb {
            *v = linear_to_srgb(v.clamp(0.0, 1.0));
        }
    }
}

/// Held-out error of quantised maps of value space `space` against `truth`
/// (encoded values) at `lights`.
pub fn held_out_error(
    maps: &QuantMaps,
    space: ValueSpace,
    truth: impl Fn(&LightDir) -> Vec<f32>,
    lights: &[LightDir],
) -> ErrorSum {
    let mut e = ErrorSum::default();
    for l in lights {
        let mut relit = relight(maps, Region::full(maps.width, maps.height), l, 1.0)
            .expect("full region")
            .rgb;
        to_encoded(&mut relit, space);
        e.add(&relit, &truth(l));
    }
    e
}

/// Error of quantised maps against the float maps they came from, at `lights`.
pub fn quantisation_error(float: &FloatMaps, quant: &QuantMaps, lights: &[LightDir]) -> ErrorSum {
    let region = Region::full(float.width, float.height);
    let mut e = ErrorSum::default();
    for l in lights {
        let a = relight(quant, region, l, 1.0).expect("full region");
        let b = relight_float(float, region, l, 1.0).expect("full region");
        e.add(&a.rgb, &b.rgb);
    }
    e
}

/// Relights, at `held`, the independent f64 reference fit of float RGB images
/// (interleaved, one per light of `lights`): per texel and channel, the
/// least-squares coefficients of A k = y from the SVD of A in f64, singular
/// values below `rcond · σ_max` dropped (the minimum-norm solution, as the
/// model's solver does). Values clamped at 0 like the model's relighter.
pub fn f64_reference_relight(
    lights: &[LightDir],
    images: &[Vec<f32>],
    held: &[LightDir],
    rcond: f64,
) -> Vec<Vec<f32>> {
    let n = lights.len();
    let a = DMatrix::from_fn(n.max(TERMS), TERMS, |i, j| {
        if i < n {
            lights[i].basis()[j]
        } else {
            0.0
        }
    });
    let svd = a.svd(true, true);
    let sigma_max = svd.singular_values.max();
    let texels = images.first().map_or(0, |i| i.len() / 3);
    let bases: Vec<[f64; TERMS]> = held.iter().map(|l| l.basis()).collect();
    let mut out = vec![vec![0f32; texels * 3]; held.len()];
    let mut y = DVector::zeros(n.max(TERMS));
    for t in 0..texels {
        for c in 0..3 {
            for (i, img) in images.iter().enumerate() {
                y[i] = img[t * 3 + c] as f64;
            }
            let k = svd.solve(&y, rcond * sigma_max).expect("U and V were computed");
            for (h, b) in bases.iter().enumerate() {
                let v: f64 = (0..TERMS).map(|j| b[j] * k[j]).sum();
                out[h][t * 3 + c] = v.max(0.0) as f32;
            }
        }
    }
    out
}

/// Makes (or reuses) the 8-bit PNG capture, with its ambient photo, of `scene`
/// at `size` with `lights` spread lights.
fn capture_for(work: &Path, scene: Scene, size: u32, lights: usize) -> Result<PathBuf> {
    std::fs::create_dir_all(work).with_context(|| format!("creating {}", work.display()))?;
    let path = work.join(format!("sweep_{scene}_{size}_{lights}.zip"));
    if !path.exists() {
        synth::write_capture(
            &SynthOptions {
                scene,
                size,
                lights: Some(lights),
                held: 0,
                ambient: true,
                seed: SEED,
                format: ImageFormat::Png8,
            },
            &path,
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(path)
}

/// What the fit section keeps of the reference fits for the other sections.
struct Reference {
    scene: Scene,
    maps: FloatMaps,
    residual: Vec<f32>,
}

/// Runs `f` `reps` times; the median time and the last result.
fn timed<T>(reps: usize, mut f: impl FnMut() -> Result<T>) -> Result<(Duration, T)> {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..reps.max(1) {
        let start = Instant::now();
        last = Some(f()?);
        times.push(start.elapsed());
    }
    Ok((median(times), last.expect("at least one run")))
}

/// Everything a run produced.
pub struct SweepReport {
    pub machine: String,
    pub rows: Vec<Row>,
    pub wall_s: f64,
    /// Plot files written (names inside `out`).
    pub plots: Vec<String>,
}

/// Runs the sweep and writes `results.csv`, `results.md` and the plots into
/// `o.out`. `log` receives progress lines.
pub fn run(o: &SweepOptions, log: &dyn Fn(&str)) -> Result<SweepReport> {
    let started = Instant::now();
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    let mut rows = Vec::new();
    let mut refs = Vec::new();
    fit_section(o, &mut rows, &mut refs, log)?;
    normals_section(o, &mut rows, log)?;
    let reference = refs
        .iter()
        .find(|r| r.scene == Scene::Bumps)
        .or(refs.first())
        .context("no reference fit: the first fit grid needs reference_lights among its light counts")?;
    storage_section(o, reference, &mut rows)?;
    log("storage done");
    mip_section(o, &refs, &mut rows)?;
    log("mip done");
    serve_section(o, reference, &mut rows)?;
    log("serve done");
    stability_section(o, &mut rows)?;
    log("stability done");
    pareto_groups(&mut rows);
    let plots = write_plots(&o.out, &rows)?;
    let report = SweepReport {
        machine: super::machine(),
        rows,
        wall_s: started.elapsed().as_secs_f64(),
        plots,
    };
    crate::atomic_file::write_bytes(&o.out.join("results.csv"), csv(&report.rows).as_bytes())?;
    crate::atomic_file::write_bytes(&o.out.join("results.md"), markdown(&report).as_bytes())?;
    Ok(report)
}

#[cfg(test)]
mod tests;
