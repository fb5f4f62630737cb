//! The settings sweep (issue 5, `relume bench sweep`): what each setting costs
//! (time or bytes) against what it loses (error on analytic ground truth), in
//! five sections, written as `results.csv`, `results.md` and PNG plots with the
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
use crate::capture::{Capture, Limits};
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

/// The CSV columns, in order.
pub const CSV_COLUMNS: [&str; 18] = [
    "section",
    "scene",
    "size",
    "lights",
    "setting",
    "time_s",
    "floor",
    "floor_s",
    "ratio",
    "bytes_per_texel",
    "rmse",
    "psnr_db",
    "train_rmse",
    "condition",
    "rank",
    "truth_rmse",
    "reps",
    "pareto",
];

fn csv_number(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:.6e}")
    }
}

/// The rows as CSV (header first). Settings contain no commas; they are
/// quoted anyway so the file stays valid if one ever does.
pub fn csv(rows: &[Row]) -> String {
    let mut s = CSV_COLUMNS.join(",") + "\n";
    for r in rows {
        let fields = [
            r.section.to_string(),
            r.scene.clone(),
            r.size.to_string(),
            r.lights.to_string(),
            format!("\"{}\"", r.setting.replace('"', "\"\"")),
            csv_number(r.time_s),
            r.floor.to_string(),
            csv_number(r.floor_s),
            csv_number(r.ratio),
            csv_number(r.bytes_per_texel),
            csv_number(r.rmse),
            csv_number(r.psnr_db),
            csv_number(r.train_rmse),
            csv_number(r.condition),
            csv_number(r.rank),
            csv_number(r.truth_rmse),
            r.reps.to_string(),
            r.pareto.to_string(),
        ];
        s += &fields.join(",");
        s.push('\n');
    }
    s
}

/// Which rows compete with each other, and on what cost: fit rows of one
/// scene and size on fit time, storage rows on bytes per texel, serve rows on
/// tile time, each against `rmse`. Mip and stability rows have no front.
fn cost_of(r: &Row) -> Option<(String, f64)> {
    match r.section {
        "fit" => Some((format!("fit {} {}", r.scene, r.size), r.time_s)),
        "storage" => Some(("storage".into(), r.bytes_per_texel)),
        "serve" => Some(("serve".into(), r.time_s)),
        _ => None,
    }
}

/// Sets `pareto` on every row that is on the front of its group (see [`cost_of`]).
pub fn pareto_groups(rows: &mut [Row]) {
    let mut groups: Vec<String> = rows.iter().filter_map(|r| cost_of(r).map(|c| c.0)).collect();
    groups.sort();
    groups.dedup();
    for g in groups {
        let idx: Vec<usize> = (0..rows.len())
            .filter(|&i| cost_of(&rows[i]).is_some_and(|c| c.0 == g))
            .collect();
        let pts: Vec<(f64, f64)> = idx
            .iter()
            .map(|&i| (cost_of(&rows[i]).expect("in a group").1, rows[i].rmse))
            .collect();
        for (&i, on) in idx.iter().zip(pareto::front(&pts)) {
            rows[i].pareto = on;
        }
    }
}

fn mode_name(m: ColorMode) -> &'static str {
    match m {
        ColorMode::Auto => "auto",
        ColorMode::Ambient => "ambient",
        ColorMode::Fit => "fit",
    }
}

fn space_name(s: ValueSpace) -> &'static str {
    match s {
        ValueSpace::Encoded => "encoded",
        ValueSpace::Linear => "linear",
    }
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

fn fit_section(
    o: &SweepOptions,
    rows: &mut Vec<Row>,
    refs: &mut Vec<Reference>,
    log: &dyn Fn(&str),
) -> Result<()> {
    let modes = [ColorMode::Fit, ColorMode::Ambient];
    let spaces = [ValueSpace::Encoded, ValueSpace::Linear];
    for (g, grid) in o.fit.iter().enumerate() {
        for &scene in &grid.scenes {
            let truth_scene = SceneData::new(scene, grid.size, grid.size, SEED);
            for &n in &grid.lights {
                let path = capture_for(&o.work, scene, grid.size, n)?;
                let cap = Capture::open(&path, &Limits::default())?;
                let held = held_out_lights(o.held, SEED, &spread_lights(n));
                // Rendered when needed, not kept: at 2048² each truth image is 50 MB.
                let truth = |l: &LightDir| truth_scene.render(l);
                for (&mode, &space) in modes.iter().flat_map(|m| spaces.iter().map(move |s| (m, s))) {
                    let opts = FitOptions {
                        color: mode,
                        space,
                        ..FitOptions::default()
                    };
                    // Each rep measures the floor right before the fit, so both
                    // see the same machine state.
                    let (mut floor, mut fit_times, mut last) = (Vec::new(), Vec::new(), None);
                    for _ in 0..o.reps.max(1) {
                        floor.push(super::fit::decode_only(&path)?);
                        let start = Instant::now();
                        let r = pipeline::fit_maps(&cap, &opts, &NoProgress)?;
                        fit_times.push(start.elapsed());
                        last = Some(r);
                    }
                    let r = last.expect("at least one rep");
                    let (fit_time, floor) = (median(fit_times), median(floor));
                    for bits in [Bits::B8, Bits::B16] {
                        let q = r.maps.quantise(bits);
                        let e = held_out_error(&q, space, truth, &held);
                        let mut row = Row::new(
                            "fit",
                            scene.name(),
                            grid.size,
                            n,
                            format!(
                                "mode={} space={} bits={}",
                                mode_name(mode),
                                space_name(space),
                                bits.count()
                            ),
                        )
                        .timed("decode-only", fit_time, floor, o.reps.max(1))
                        .error(&e);
                        row.train_rmse = r.report.training_rmse;
                        row.condition = r.report.conditioning.condition_number;
                        row.rank = r.report.conditioning.rank as f64;
                        rows.push(row);
                    }
                    if g == 0
                        && n == o.reference_lights
                        && mode == ColorMode::Fit
                        && space == ValueSpace::Encoded
                    {
                        refs.push(Reference {
                            scene,
                            maps: r.maps,
                            residual: r.residual,
                        });
                    }
                }
                log(&format!("fit {scene} {}² {n} lights done", grid.size));
            }
        }
    }
    Ok(())
}

/// Level 0's codes as the bytes a tile stores (little-endian for 16-bit).
fn raw_code_bytes(q: &QuantMaps) -> Vec<u8> {
    let codes = q.color.iter().chain(&q.coef);
    match q.params.bits {
        Bits::B8 => codes.map(|&c| c as u8).collect(),
        Bits::B16 => codes.flat_map(|c| c.to_le_bytes()).collect(),
    }
}

/// Encodes every tile of level 0; total bytes.
fn encode_level(q: &QuantMaps, tile_size: u32, zstd_level: i32, filters: &[Filter]) -> Result<usize> {
    let mut total = 0;
    for ty in 0..tile::tiles_across(q.height, tile_size) {
        for tx in 0..tile::tiles_across(q.width, tile_size) {
            let geom = TileGeometry::for_tile(q.width, q.height, tile_size, 1, tx, ty).expect("tile in grid");
            total += tile::encode_tile_with(q, None, &geom, zstd_level, filters)?.len();
        }
    }
    Ok(total)
}

fn storage_section(o: &SweepOptions, r: &Reference, rows: &mut Vec<Row>) -> Result<()> {
    let held = held_out_lights(o.held, SEED, &spread_lights(o.reference_lights));
    let size = r.maps.width;
    let filter_sets: [(&str, &[Filter]); 2] = [("all", &Filter::ALL), ("gradient", &[Filter::Gradient])];
    for bits in [Bits::B8, Bits::B16] {
        let q = r.maps.quantise(bits);
        let e = quantisation_error(&r.maps, &q, &held);
        let raw = raw_code_bytes(&q);
        for &level in &o.zstd_levels {
            for (name, filters) in filter_sets {
                let mut floor = Vec::new();
                let mut enc = Vec::new();
                let mut bytes = 0;
                for _ in 0..o.reps.max(1) {
                    let start = Instant::now();
                    std::hint::black_box(zstd::bulk::compress(&raw, 1)?);
                    floor.push(start.elapsed());
                    let start = Instant::now();
                    bytes = encode_level(&q, 256, level, filters)?;
                    enc.push(start.elapsed());
                }
                let mut row = Row::new(
                    "storage",
                    r.scene.name(),
                    size,
                    o.reference_lights,
                    format!("bits={} zstd={level} filters={name}", bits.count()),
                )
                .timed("zstd-1 raw", median(enc), median(floor), o.reps.max(1))
                .error(&e);
                row.bytes_per_texel = bytes as f64 / q.texels() as f64;
                rows.push(row);
            }
        }
    }
    Ok(())
}

fn mip_section(o: &SweepOptions, refs: &[Reference], rows: &mut Vec<Row>) -> Result<()> {
    let held = held_out_lights(o.held, SEED, &spread_lights(o.reference_lights));
    for r in refs {
        // Interleaved, so neither filter alone pays for a cold cache or allocator.
        let (mut naive_t, mut refactor_t) = (Vec::new(), Vec::new());
        let (mut naive, mut refactor) = (None, None);
        for _ in 0..o.reps.max(1) {
            let (t, p) = timed(1, || Ok(pyramid::build(&r.maps, &r.residual, MipFilter::Naive)))?;
            naive_t.push(t);
            naive = Some(p);
            let (t, p) = timed(1, || {
                Ok(pyramid::build(&r.maps, &r.residual, MipFilter::Refactor))
            })?;
            refactor_t.push(t);
            refactor = Some(p);
        }
        let (naive_t, refactor_t) = (median(naive_t), median(refactor_t));
        let (naive, refactor) = (naive.expect("a rep"), refactor.expect("a rep"));
        for (filter, t, pyr) in [
            (MipFilter::Refactor, refactor_t, &refactor),
            (MipFilter::Naive, naive_t, &naive),
        ] {
            for level in 1..=4u32.min(pyr.levels.len() as u32 - 1) {
                let rmse = pyramid::mip_error(&pyr.levels, level, &held);
                let mut row = Row::new(
                    "mip",
                    r.scene.name(),
                    r.maps.width,
                    o.reference_lights,
                    format!("filter={filter} level={level}"),
                )
                .timed("naive pyramid", t, naive_t, o.reps.max(1));
                row.rmse = rmse;
                row.psnr_db = 20.0 * (255.0 / rmse).log10();
                rows.push(row);
            }
        }
    }
    Ok(())
}

fn serve_section(o: &SweepOptions, r: &Reference, rows: &mut Vec<Row>) -> Result<()> {
    let q = r.maps.quantise(Bits::B8);
    let region = Region {
        x: 0,
        y: 0,
        w: o.tile.min(q.width),
        h: o.tile.min(q.height),
    };
    let light = held_out_lights(1, SEED + 1, &spread_lights(o.reference_lights))[0];
    let float = relight_float(&r.maps, region, &light, 1.0)?;
    let relit = relight(&q, region, &light, 1.0)?;
    let formats = [
        ("png", OutputFormat::Png8),
        ("jpeg q75", OutputFormat::Jpeg { quality: 75 }),
        ("jpeg q90", OutputFormat::Jpeg { quality: 90 }),
        ("jpeg q95", OutputFormat::Jpeg { quality: 95 }),
        ("webp lossless", OutputFormat::Webp),
    ];
    // Cheap work: more repetitions steady the medians.
    let reps = (o.reps * 3).max(1);
    for (name, format) in formats {
        let mut full = Vec::new();
        let mut floor = Vec::new();
        let mut bytes = Vec::new();
        for _ in 0..reps {
            let start = Instant::now();
            std::hint::black_box(image_out::encode(&relit, ValueSpace::Encoded, format)?);
            floor.push(start.elapsed());
            let start = Instant::now();
            let img = relight(&q, region, &light, 1.0)?;
            bytes = image_out::encode(&img, ValueSpace::Encoded, format)?;
            full.push(start.elapsed());
        }
        let decoded = image::load_from_memory(&bytes)
            .with_context(|| format!("decoding the {name} tile"))?
            .to_rgb8();
        let out: Vec<f32> = decoded.as_raw().iter().map(|&v| v as f32 / 255.0).collect();
        let mut e = ErrorSum::default();
        e.add(&out, &float.rgb);
        let mut row = Row::new(
            "serve",
            r.scene.name(),
            q.width,
            o.reference_lights,
            format!("format={name} tile={}x{}", region.w, region.h),
        )
        .timed("encode-only", median(full), median(floor), reps)
        .error(&e);
        row.bytes_per_texel = bytes.len() as f64 / region.texels() as f64;
        rows.push(row);
    }
    Ok(())
}

/// The light sets of the stability section: name and lights.
pub fn stability_sets() -> Vec<(String, Vec<LightDir>)> {
    let family = |f: LightFamily, n: usize| {
        (
            format!("{} {n}", f.name()),
            f.lights(n, SEED).expect("valid count"),
        )
    };
    vec![
        family(LightFamily::Uniform, 40),
        family(LightFamily::Ring, 40),
        family(LightFamily::Zenith, 40),
        family(LightFamily::HalfPlane, 40),
        family(LightFamily::Uniform, 6),
        family(LightFamily::Uniform, 400),
    ]
}

fn stability_section(o: &SweepOptions, rows: &mut Vec<Row>) -> Result<()> {
    let size = o.stability_size;
    // Lambert is albedo · shading: exactly rank 1 in colour, so the f32 fit's
    // base · f and the per-channel f64 least squares are the same model.
    let scene = SceneData::new(Scene::Lambert, size, size, SEED);
    for (name, lights) in stability_sets() {
        let held = held_out_lights(o.held, SEED, &lights);
        let rendered: Vec<Vec<f32>> = lights.iter().map(|l| scene.render(l)).collect();
        let images: Vec<Image> = rendered
            .iter()
            .map(|d| Image::rgb_f32(size, size, d.clone()))
            .collect();
        let fit = fit_images(
            &lights,
            &images,
            None,
            ColorMode::Fit,
            ValueSpace::Linear,
            DEFAULT_RCOND,
        )?;
        let reference = f64_reference_relight(&lights, &rendered, &held, DEFAULT_RCOND);
        let (mut vs_ref, mut vs_truth) = (ErrorSum::default(), ErrorSum::default());
        for (l, r) in held.iter().zip(&reference) {
            let relit = relight_float(&fit.maps, Region::full(size, size), l, 1.0)?;
            vs_ref.add(&relit.rgb, r);
            vs_truth.add(&relit.rgb, &scene.render(l));
        }
        let mut row = Row::new(
            "stability",
            "lambert",
            size,
            lights.len(),
            format!("family={name}"),
        )
        .error(&vs_ref);
        row.condition = fit.report.conditioning.condition_number;
        row.rank = fit.report.conditioning.rank as f64;
        row.truth_rmse = vs_truth.rmse();
        row.train_rmse = fit.report.training_rmse * 255.0;
        rows.push(row);
    }
    Ok(())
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
    std::fs::write(o.out.join("results.csv"), csv(&report.rows))?;
    std::fs::write(o.out.join("results.md"), markdown(&report))?;
    Ok(report)
}

fn write_plots(out: &Path, rows: &[Row]) -> Result<Vec<String>> {
    let mut written = Vec::new();
    let mut sizes: Vec<u32> = rows
        .iter()
        .filter(|r| r.section == "fit")
        .map(|r| r.size)
        .collect();
    sizes.sort();
    sizes.dedup();
    for size in sizes {
        let mut scenes: Vec<&str> = rows
            .iter()
            .filter(|r| r.section == "fit" && r.size == size)
            .map(|r| r.scene.as_str())
            .collect();
        scenes.dedup();
        let series: Vec<Series> = scenes
            .iter()
            .map(|s| Series {
                name: s.to_string(),
                points: rows
                    .iter()
                    .filter(|r| r.section == "fit" && r.size == size && r.scene == *s)
                    .map(|r| (r.time_s, r.rmse))
                    .collect(),
            })
            .collect();
        let name = format!("fit_time_vs_error_{size}.png");
        plot::scatter(
            &out.join(&name),
            &format!("Fit {size}²: wall time vs held-out RMSE"),
            "fit wall time (s)",
            "held-out RMSE (8-bit units)",
            &series,
        )?;
        written.push(name);
    }
    let section_series = |section: &str, x: fn(&Row) -> f64| -> Vec<Series> {
        vec![Series {
            name: section.to_string(),
            points: rows
                .iter()
                .filter(|r| r.section == section)
                .map(|r| (x(r), r.rmse))
                .collect(),
        }]
    };
    // (file, section, title, x axis, x of a row)
    type PlotSpec = (
        &'static str,
        &'static str,
        &'static str,
        &'static str,
        fn(&Row) -> f64,
    );
    let specs: [PlotSpec; 3] = [
        (
            "storage_bytes_vs_error.png",
            "storage",
            "Storage: bytes per texel vs error added (relit vs float fit)",
            "bytes per texel (level 0 tiles)",
            |r| r.bytes_per_texel,
        ),
        (
            "storage_time_vs_bytes.png",
            "storage",
            "Storage: encode time vs bytes per texel",
            "encode time (s)",
            |r| r.time_s,
        ),
        (
            "serve_time_vs_error.png",
            "serve",
            "Serving: relit tile time vs error added (vs float evaluator)",
            "relight + encode time (s)",
            |r| r.time_s,
        ),
    ];
    for (name, section, title, x_desc, x) in specs {
        let mut series = section_series(section, x);
        let y_desc = if name == "storage_time_vs_bytes.png" {
            // Time against bytes: the trade the zstd level makes.
            for (p, r) in series[0]
                .points
                .iter_mut()
                .zip(rows.iter().filter(|r| r.section == section))
            {
                p.1 = r.bytes_per_texel;
            }
            "bytes per texel"
        } else {
            "RMSE added (8-bit units)"
        };
        plot::scatter(&out.join(name), title, x_desc, y_desc, &series)?;
        written.push(name.to_string());
    }
    Ok(written)
}

fn fmt_num(v: f64, digits: usize) -> String {
    if v.is_nan() {
        "–".into()
    } else if v.is_infinite() {
        "∞".into()
    } else {
        format!("{v:.digits$}")
    }
}

fn fmt_time(s: f64) -> String {
    if s.is_nan() {
        "–".into()
    } else if s < 0.01 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.3} s")
    }
}

fn star(r: &Row) -> &'static str {
    if r.pareto {
        " ★"
    } else {
        ""
    }
}

/// The report as Markdown: the machine, then one table per section. ★ marks
/// the Pareto front of each group.
pub fn markdown(rep: &SweepReport) -> String {
    let rows = &rep.rows;
    let reps = rows
        .iter()
        .filter(|r| r.section == "fit")
        .map(|r| r.reps)
        .max()
        .unwrap_or(0);
    let mut s = format!(
        "Machine: {}. Sweep wall time {:.0} s. Times are medians of {reps} runs (serve: of {} runs); \
         every ratio is against the floor measured in the same run. Errors are RMSE in 8-bit units \
         (values clamped to [0, 1] as 8-bit output is), PSNR for a peak of 255. ★ = on the Pareto front \
         of its group (fit: per scene and size, on fit time; storage: on bytes; serve: on time).\n\n",
        rep.machine,
        rep.wall_s,
        rows.iter()
            .filter(|r| r.section == "serve")
            .map(|r| r.reps)
            .max()
            .unwrap_or(0),
    );
    s += "### Fit\n\nHeld-out: lights not in the capture, relit from the quantised level 0 and compared \
          with the analytic render in the encoded output space. Training RMSE is the fit's own, in its \
          value space. Captures are 8-bit PNG with an ambient photo.\n\n\
          | scene | size | lights | setting | fit wall | decode-only | ratio | held-out RMSE | PSNR dB | training RMSE |\n\
          |---|---|---|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "fit") {
        let _ = writeln!(
            s,
            "| {} | {}² | {} | {}{} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.size,
            r.lights,
            r.setting,
            star(r),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2),
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1),
            fmt_num(r.train_rmse, 3)
        );
    }
    s += "\n### Storage\n\nLevel 0 of the reference fit (bumps, mode fit, encoded) cut into 256² tiles \
          (border 1, colour and coefficient groups). Compression is lossless: the error is what \
          quantisation adds, relit against the float fit at held-out lights. Floor: one zstd-1 pass \
          over the level's raw codes.\n\n\
          | setting | bytes/texel | encode | floor | ratio | RMSE added | PSNR dB |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "storage") {
        let _ = writeln!(
            s,
            "| {}{} | {} | {} | {} | {} | {} | {} |",
            r.setting,
            star(r),
            fmt_num(r.bytes_per_texel, 3),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 1),
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1)
        );
    }
    s += "\n### Mip\n\nRelit level L against level 0 relit and block-averaged (`pyramid::mip_error`, \
          held-out lights). Time: building the whole pyramid; floor: the naive pyramid.\n\n\
          | scene | setting | RMSE | PSNR dB | pyramid build | naive build | ratio |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "mip") {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.setting,
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2)
        );
    }
    s += "\n### Serving\n\nOne relit tile from the 8-bit reference texture at a held-out light: \
          evaluate (`model::relight`) and encode; floor: encoding the same relit tile alone. Error: the \
          decoded output against the float evaluator (`relight_float`), i.e. quantisation plus format.\n\n\
          | setting | relight + encode | encode-only | ratio | bytes/pixel | RMSE added | PSNR dB |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "serve") {
        let _ = writeln!(
            s,
            "| {}{} | {} | {} | {} | {} | {} | {} |",
            r.setting,
            star(r),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2),
            fmt_num(r.bytes_per_texel, 3),
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1)
        );
    }
    s += "\n### Numerical stability\n\nFloat (unquantised) Lambert capture, which is exactly colour × \
          shading, fitted in f32 (`fit_images`) and by an independent f64 per-texel least squares \
          (nalgebra SVD, same relative tolerance). f32 vs f64: held-out RMSE between the two \
          (8-bit units); vs truth: the f32 fit against the analytic render, which shows what \
          the light set itself costs (a biquadratic cannot fit Lambert exactly).\n\n\
          | light set | lights | condition number | rank | f32 vs f64 RMSE | vs truth RMSE | training RMSE |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "stability") {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2e} | {} | {} |",
            r.setting.trim_start_matches("family="),
            r.lights,
            if r.condition.is_finite() {
                format!("{:.3e}", r.condition)
            } else {
                fmt_num(r.condition, 0)
            },
            fmt_num(r.rank, 0),
            r.rmse,
            fmt_num(r.truth_rmse, 3),
            fmt_num(r.train_rmse, 3)
        );
    }
    if !rep.plots.is_empty() {
        s += "\n### Plots\n\n";
        for p in &rep.plots {
            let _ = writeln!(s, "![{p}]({p})");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::basis::eval_f32;

    /// Known per-texel biquadratic maps.
    fn biquadratic_maps(w: u32, h: u32) -> FloatMaps {
        let mut m = FloatMaps::zeros(w, h);
        for t in 0..m.texels() {
            let s = t as f32 / m.texels() as f32;
            m.color[t * 3..t * 3 + 3].copy_from_slice(&[0.9, 0.6 + 0.2 * s, 0.4]);
            m.coef[t * 6..t * 6 + 6].copy_from_slice(&[-0.2 * s, -0.1, 0.05, 0.2, 0.1 * s, 0.6]);
        }
        m
    }

    fn render(m: &FloatMaps, l: &LightDir) -> Vec<f32> {
        let b = l.basis_f32();
        (0..m.texels())
            .flat_map(|t| {
                let f = eval_f32(&m.coef[t * 6..t * 6 + 6], &b);
                [0, 1, 2].map(|c| m.color[t * 3 + c] * f)
            })
            .collect()
    }

    #[test]
    fn a_capture_rendered_from_a_biquadratic_has_no_held_out_error() {
        let truth = biquadratic_maps(6, 5);
        let lights = spread_lights(24);
        let images: Vec<Image> = lights
            .iter()
            .map(|l| Image::rgb_f32(6, 5, render(&truth, l)))
            .collect();
        let fit = fit_images(
            &lights,
            &images,
            None,
            ColorMode::Fit,
            ValueSpace::Linear,
            DEFAULT_RCOND,
        )
        .unwrap();
        let held = held_out_lights(10, 3, &lights);
        let region = Region::full(6, 5);
        let mut e = ErrorSum::default();
        for l in &held {
            e.add(
                &relight_float(&fit.maps, region, l, 1.0).unwrap().rgb,
                &render(&truth, l),
            );
        }
        assert!(e.rmse() < 1e-3, "{}", e.rmse());
        // Through 16-bit quantisation the error stays far below one 8-bit step.
        let q = fit.maps.quantise(Bits::B16);
        let e = held_out_error(&q, ValueSpace::Encoded, |l| render(&truth, l), &held);
        assert!(e.rmse() < 0.02, "{}", e.rmse());
        // The f64 reference agrees with the truth too.
        let rendered: Vec<Vec<f32>> = lights.iter().map(|l| render(&truth, l)).collect();
        let reference = f64_reference_relight(&lights, &rendered, &held, DEFAULT_RCOND);
        let mut e = ErrorSum::default();
        for (l, r) in held.iter().zip(&reference) {
            e.add(r, &render(&truth, l));
        }
        assert!(e.rmse() < 1e-3, "{}", e.rmse());
    }

    #[test]
    fn a_constant_offset_gives_the_known_rmse_and_psnr() {
        let a = vec![0.5f32; 300];
        let b = vec![0.5f32 + 4.0 / 255.0; 300];
        let mut e = ErrorSum::default();
        e.add(&a, &b);
        assert!((e.rmse() - 4.0).abs() < 1e-4, "{}", e.rmse());
        assert!((e.psnr() - 20.0 * (255.0f64 / 4.0).log10()).abs() < 1e-4);
        // Values are clamped to [0, 1] first: 1.5 vs 1.0 is no error.
        let mut e = ErrorSum::default();
        e.add(&[1.5, 0.0], &[1.0, -3.0]);
        assert_eq!(e.rmse(), 0.0);
        assert!(e.psnr().is_infinite());
        assert_eq!(ErrorSum::default().rmse(), 0.0);
    }

    #[test]
    fn linear_output_is_compared_encoded() {
        let mut v = vec![0.0f32, 0.2140, 1.0];
        to_encoded(&mut v, ValueSpace::Linear);
        assert!((v[1] - 0.5).abs() < 1e-3 && v[0] == 0.0 && (v[2] - 1.0).abs() < 1e-6);
        let mut w = vec![0.3f32];
        to_encoded(&mut w, ValueSpace::Encoded);
        assert_eq!(w, vec![0.3]);
    }

    #[test]
    fn pareto_groups_compare_only_within_a_group() {
        let mut a = Row::new("fit", "bumps", 64, 12, "a".into());
        a.time_s = 1.0;
        a.rmse = 5.0;
        let mut b = a.clone();
        b.time_s = 2.0;
        b.rmse = 6.0; // dominated by a
        let mut c = a.clone();
        c.scene = "lambert".into();
        c.time_s = 9.0;
        c.rmse = 9.0; // alone in its group
        let mut d = Row::new("mip", "bumps", 64, 12, "m".into());
        d.rmse = 0.1;
        let mut rows = vec![a, b, c, d];
        pareto_groups(&mut rows);
        let on: Vec<bool> = rows.iter().map(|r| r.pareto).collect();
        assert_eq!(on, vec![true, false, true, false]);
    }

    #[test]
    fn csv_has_the_columns_and_empty_cells_for_nan() {
        let mut r = Row::new("serve", "bumps", 64, 12, "format=png tile=64x64".into());
        r.rmse = 0.5;
        let text = csv(&[r]);
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap(), CSV_COLUMNS.join(","));
        let fields: Vec<&str> = lines.next().unwrap().split(',').collect();
        assert_eq!(fields.len(), CSV_COLUMNS.len());
        assert_eq!(fields[0], "serve");
        assert_eq!(fields[4], "\"format=png tile=64x64\"");
        assert_eq!(fields[5], ""); // time NaN
        assert_eq!(fields[10].parse::<f64>().unwrap(), 0.5);
        assert_eq!(fields[17], "false");
    }

    #[test]
    fn stability_sets_have_their_families_and_counts() {
        let sets = stability_sets();
        let counts: Vec<usize> = sets.iter().map(|s| s.1.len()).collect();
        assert_eq!(counts, vec![40, 40, 40, 40, 6, 400]);
        // One elevation ring is rank deficient by construction.
        let ring = crate::model::LightSolver::new(&sets[1].1, DEFAULT_RCOND).unwrap();
        assert!(ring.conditioning().rank < TERMS);
    }

    #[test]
    fn tiny_sweep_writes_csv_markdown_and_plots() {
        let dir = tempfile::tempdir().unwrap();
        let o = SweepOptions::tiny(32, dir.path().join("work"), dir.path().join("out"));
        let rep = run(&o, &|_| {}).unwrap();
        for section in ["fit", "storage", "mip", "serve", "stability"] {
            assert!(rep.rows.iter().any(|r| r.section == section), "{section}");
        }
        // 2 scenes × 1 light count × 2 modes × 2 spaces × 2 bits.
        assert_eq!(rep.rows.iter().filter(|r| r.section == "fit").count(), 16);
        let text = std::fs::read_to_string(o.out.join("results.csv")).unwrap();
        assert_eq!(text.lines().count(), rep.rows.len() + 1);
        assert!(text.lines().all(|l| l.split(',').count() == CSV_COLUMNS.len()));
        let md = std::fs::read_to_string(o.out.join("results.md")).unwrap();
        assert!(md.contains("### Fit") && md.contains("Machine:"));
        for p in &rep.plots {
            assert!(o.out.join(p).exists(), "{p}");
        }
        // Every timing row carries its floor and the ratio to it.
        for r in rep.rows.iter().filter(|r| !r.time_s.is_nan()) {
            assert!(r.floor_s > 0.0 && (r.ratio - r.time_s / r.floor_s).abs() < 1e-9);
        }
        // Errors are finite and sane: 16-bit storage adds less than 8-bit.
        let storage = |bits: &str| {
            rep.rows
                .iter()
                .find(|r| r.section == "storage" && r.setting.starts_with(bits))
                .unwrap()
                .rmse
        };
        assert!(storage("bits=16") < storage("bits=8"));
        // Stability: the f32 fit agrees with the f64 reference on the uniform set.
        let uniform = rep
            .rows
            .iter()
            .find(|r| r.setting == "family=uniform 40")
            .unwrap();
        assert!(uniform.rmse < 0.05, "{}", uniform.rmse);
        assert_eq!(uniform.rank, 6.0);
    }
}
