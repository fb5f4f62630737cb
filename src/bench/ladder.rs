//! `relume bench ladder` (issue 19): every rung of the model ladder and the
//! per-tile `auto` choice on the synth scenes, against the analytic truth.
//!
//! Each scene is rendered at `size`² under the 40 spread lights of `relume
//! synth` and quantised to 8 bits as its PNG capture is (held in memory, no
//! archive), then every rung is fitted from the float values of those codes
//! (`model::ladder`, in-memory, all cores) and relit at the 8 held-out lights
//! of the sweep (seed 1); the error is against the scene's float render,
//! both clamped to [0, 1], in 8-bit units, as `bench sweep` measures it.
//! The RMSE is of the float coefficients; the bytes are those of the
//! ladder's plane coder (the one the chooser prices with, 8-bit planes and
//! zstd), with the RMSE of its dequantised coefficients beside it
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
    self, Basis, BasisSolver, Chooser, CvOptions, FitOptions, LadderMaps, LightBasis, Observations, Rung,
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
    pub rule: Chooser,
    /// The archives' error budget (`fit --max-error`); None: lossless
    /// (8-bit planes per tile range).
    pub max_error: Option<f32>,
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
            rule: Chooser::default(),
            max_error: None,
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
    /// Coded bytes per texel, all mip levels ([`bytes_estimate`]).
    pub bytes_per_texel: f64,
    /// Held-out RMSE of the coefficients dequantised from those codes.
    pub held_rmse_8bit: f64,
    /// auto only: tiles per rung 1–4.
    pub tiles_per_rung: Option<[usize; 4]>,
    /// auto only: median over tiles of the chosen rung's CV noise (8-bit
    /// units, [`ladder::TileCv::noise`]).
    pub cv_noise: Option<f64>,
    /// ptm and auto only: bytes of the version-3 archive `relume fit
    /// --model` writes from the same images (every level, headers and
    /// directories; 8-bit planes per tile, docs/FORMAT.md §9) per texel.
    pub archive_bytes_per_texel: Option<f64>,
    /// ptm and auto only: held-out RMSE of that archive's level-0 tiles as
    /// stored (decoded codes; within the budget when one is set).
    pub archive_held_rmse: Option<f64>,
    /// auto only: bytes per texel of that archive's relight web-format
    /// export (`type: "hsh"`, quality 95, level 0 only as relight-cli writes).
    pub web_hsh_bytes_per_texel: Option<f64>,
    /// auto only: held-out RMSE of that export as a viewer relights it.
    pub web_hsh_held_rmse: Option<f64>,
}

/// The ladder archive of `choice` for these observations, lossless or
/// within `max_error` (`fit --model X --max-error E`): its bytes per texel
/// (every level) and the held-out RMSE of its level-0 tiles as stored.
pub(crate) fn archive_bytes(
    obs: &Observations,
    choice: crate::pipeline::ladder::ModelChoice,
    max_error: Option<f32>,
    data: &SceneData,
    held: &[LightDir],
) -> Result<ArchivePoint> {
    let mut file = tempfile::tempfile()?;
    let opts = crate::pipeline::FitOptions {
        storage: max_error.map_or(
            crate::pipeline::Storage::Lossless,
            crate::pipeline::Storage::Budget,
        ),
        ..crate::pipeline::FitOptions::default()
    };
    let (_, report) = crate::pipeline::ladder::fit_ladder_observations(
        obs,
        ladder::BaseColour::Fitted,
        crate::model::ValueSpace::Encoded,
        None,
        &opts,
        choice,
        &crate::pipeline::NoProgress,
        &mut file,
        Instant::now(),
    )?;
    let index = crate::archive::open(&file)?;
    let level = &index.manifest.levels[0];
    let ts = index.manifest.tile_size;
    let mut tiles = Vec::with_capacity((level.tiles_x * level.tiles_y) as usize);
    for ty in 0..level.tiles_y {
        for tx in 0..level.tiles_x {
            let t = crate::archive::read_ladder_tile(&index, &file, 0, tx, ty)?;
            let (p, n) = (t.rung.coefficients(), t.stored_texels());
            let mut coefs = vec![0f32; p * n];
            for (i, coding) in t.planes.iter().enumerate() {
                let q = coding.as_quant();
                for (texel, &code) in t.plane(i).iter().enumerate() {
                    coefs[texel * p + i] = q.decode(code);
                }
            }
            // border 0 (§9.1): the stored rectangle is the core
            tiles.push(LadderMaps {
                rung: t.rung,
                set: ladder::TexelSet::region(tx * ts, ty * ts, t.core_width, t.core_height),
                coefs,
            });
        }
    }
    let stored = held_error(&tiles.iter().collect::<Vec<_>>(), data, held);
    Ok(ArchivePoint {
        bytes_per_texel: report.bytes_per_texel,
        held_rmse: stored.rmse(),
        web_hsh: web_hsh_point(&index, &file, data, held)?,
    })
}

/// An archive's bytes and error, and those of its web-format export.
pub(crate) struct ArchivePoint {
    pub(crate) bytes_per_texel: f64,
    pub(crate) held_rmse: f64,
    /// The relight web format's `type: "hsh"` export of level 0 at quality
    /// 95 (`relume export --format relight`): (bytes per texel of info.json
    /// and the 9 JPEGs, held-out RMSE of what a viewer shows); None for a
    /// biquadratic archive (its export is type "ptm").
    pub(crate) web_hsh: Option<(f64, f64)>,
}

/// The web-format (`type: "hsh"`) point of a ladder archive: the folder in
/// memory, its planes decoded and relit as a viewer does at the held-out
/// lights.
fn web_hsh_point(
    index: &crate::archive::ArchiveIndex,
    file: &std::fs::File,
    data: &SceneData,
    held: &[LightDir],
) -> Result<Option<(f64, f64)>> {
    use crate::interchange::relight_hsh;
    if !index.manifest.is_ladder() {
        return Ok(None);
    }
    let (folder, _) = relight_hsh::encode(index, file, 0, 95)?;
    let bytes = serde_json::to_vec_pretty(&folder.info)?.len()
        + folder.files.iter().map(|(_, b)| b.len()).sum::<usize>();
    let planes = relight_hsh::decode_planes(&folder)?;
    let mut e = ErrorSum::default();
    for l in held {
        e.add(
            &relight_hsh::relight_planes(&folder.info, &planes, l),
            &data.render(l),
        );
    }
    let texels = f64::from(data.width) * f64::from(data.height);
    Ok(Some((bytes as f64 / texels, e.rmse())))
}

/// The hat-matrix CV against the refit CV on one scene.
#[derive(Clone, Debug, Serialize)]
pub struct CvCheckRow {
    pub scene: String,
    /// Median times (s) of `cross_validate` (no refit) and `cross_validate_refit`.
    pub fast_s: f64,
    pub refit_s: f64,
    /// The fast path fell back to refits.
    pub fell_back: bool,
    /// Largest |e_fast − e_refit| / e_refit over tiles and rungs.
    pub max_rel_diff: f64,
    /// Tiles whose chosen rung differs between the two.
    pub choice_differs: usize,
    pub tiles: usize,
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
    pub cv_check: Vec<CvCheckRow>,
    pub wall_s: f64,
}

/// A scene's capture in memory: 8-bit codes as floats, one image per light.
/// A scene rendered as its 8-bit capture, with the truth and the held-out lights.
pub(crate) struct SceneCapture {
    pub(crate) data: SceneData,
    pub(crate) lights: Vec<LightDir>,
    pub(crate) images: Vec<Vec<f32>>,
    pub(crate) held: Vec<LightDir>,
}

pub(crate) fn capture(scene: Scene, size: u32, lights: usize, held: usize) -> SceneCapture {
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

/// Stored bytes per texel of `maps` and the maps dequantised from them:
/// [`ladder::code_planes`] per 256² block (8-bit planes, left differences,
/// zstd 3), × 4/3 for the mip pyramid. The coder the chooser prices with,
/// the same for every rung; the archive's codec does better on rung 1
/// (docs/FORMAT.md) but has no layout for rungs 2–4 yet.
pub fn bytes_estimate(maps: &LadderMaps) -> Result<(f64, LadderMaps)> {
    let (bytes, out) = ladder::code_planes(maps, ESTIMATE_BLOCK)?;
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
    let mut cv_check = Vec::new();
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
            let archive = if rung == Rung::Ptm {
                ptm_time = t.as_secs_f64();
                Some(archive_bytes(
                    &obs,
                    crate::pipeline::ladder::ModelChoice::Rung(Rung::Ptm),
                    b.max_error,
                    &cap.data,
                    &cap.held,
                )?)
            } else {
                None
            };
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
                cv_noise: None,
                archive_bytes_per_texel: archive.as_ref().map(|a| a.bytes_per_texel),
                archive_held_rmse: archive.as_ref().map(|a| a.held_rmse),
                web_hsh_bytes_per_texel: None,
                web_hsh_held_rmse: None,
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
            Ok(ladder::fit_auto(&obs, &ladder_rungs, &b.cv, &b.rule)?)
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
        for t in &auto.tiles {
            let errors: Vec<String> =
                t.cv.errors
                    .iter()
                    .map(|(_, e)| format!("{:.2}", 255.0 * e))
                    .collect();
            let tile_bytes: Vec<String> = t.cv.bytes.iter().map(|v| format!("{v:.2}")).collect();
            log(&format!(
                "{scene} tile ({}, {}): CV {} B/texel {} → {}",
                t.cv.tile.x0,
                t.cv.tile.y0,
                errors.join("/"),
                tile_bytes.join("/"),
                t.chosen.name()
            ));
        }
        let mut noise: Vec<f64> = auto
            .tiles
            .iter()
            .map(|t| {
                let i =
                    t.cv.errors
                        .iter()
                        .position(|(r, _)| *r == t.chosen)
                        .expect("chosen");
                255.0 * t.cv.noise(i)
            })
            .collect();
        noise.sort_by(f64::total_cmp);
        let cv_noise = noise.get(noise.len() / 2).copied();
        let e8 = held_error(&quant.iter().collect::<Vec<_>>(), &cap.data, &cap.held);
        let archive = archive_bytes(
            &obs,
            crate::pipeline::ladder::ModelChoice::Auto,
            b.max_error,
            &cap.data,
            &cap.held,
        )?;
        log(&format!(
            "{scene} auto archive{}: {:.3} B/texel, held-out RMSE {:.3} as stored",
            b.max_error
                .map(|e| format!(" within E = {e}"))
                .unwrap_or_default(),
            archive.bytes_per_texel,
            archive.held_rmse
        ));
        if let Some((wb, we)) = archive.web_hsh {
            log(&format!(
                "{scene} auto as the web format (type hsh, q95, level 0): {wb:.3} B/texel, held-out RMSE {we:.3}"
            ));
        }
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
            cv_noise,
            archive_bytes_per_texel: Some(archive.bytes_per_texel),
            archive_held_rmse: Some(archive.held_rmse),
            web_hsh_bytes_per_texel: archive.web_hsh.map(|w| w.0),
            web_hsh_held_rmse: archive.web_hsh.map(|w| w.1),
        });
        log(&format!(
            "{scene} auto: {:.3} ({:.3} at {bytes:.3} B/texel) in {:.3} s, tiles {per:?}",
            e.rmse(),
            e8.rmse(),
            t.as_secs_f64()
        ));
        cv_check.push(check_cv(scene.name(), &obs, &ladder_rungs, b)?);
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
        cv_check,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The hat-matrix CV against the refit one on a scene (one run each).
fn check_cv(scene: &str, obs: &Observations, rungs: &[Rung], b: &LadderBench) -> Result<CvCheckRow> {
    let start = Instant::now();
    let fast = ladder::cross_validate(obs, rungs, &b.cv)?;
    let fast_s = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let refit = ladder::cross_validate_refit(obs, rungs, &b.cv)?;
    let refit_s = start.elapsed().as_secs_f64();
    let mut max_rel_diff = 0f64;
    let mut choice_differs = 0;
    for (f, r) in fast.iter().zip(&refit) {
        for ((_, ef), (_, er)) in f.errors.iter().zip(&r.errors) {
            max_rel_diff = max_rel_diff.max((ef - er).abs() / er.max(1e-12));
        }
        choice_differs += usize::from(ladder::choose(f, &b.rule) != ladder::choose(r, &b.rule));
    }
    Ok(CvCheckRow {
        scene: scene.into(),
        fast_s,
        refit_s,
        fell_back: fast.iter().any(|t| t.refit),
        max_rel_diff,
        choice_differs,
        tiles: fast.len(),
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
         coefficients and of the coded planes' (8-bit planes per 256² block, left \
         differences, zstd 3, × 4/3 for mips; not the archive codec); fit times are medians of {} runs, \
         in memory on all cores; read floor (one pass over every value) {:.3} s. \
         auto: {} folds (0: leave-one-out), texel stride {}, {}² tiles; chooser: the fewest coded bytes among the rungs \
         within the budget E = {} or within {}% of the best CV error (docs/MODEL.md §5). \
         Archives (ptm, auto): {}; archive RMSE is the held-out RMSE of their level-0 tiles as stored.\n",
        r.machine,
        r.size,
        r.lights,
        r.held,
        b.reps,
        r.floor_s,
        b.cv.folds,
        b.cv.stride,
        b.cv.tile,
        b.rule.budget,
        100.0 * b.rule.tolerance,
        b.max_error
            .map(|e| format!("tiles within the error budget E = {e} (`fit --max-error`, docs/FORMAT.md §9.5)"))
            .unwrap_or_else(|| "lossless (8-bit planes per tile range)".into())
    );
    let _ = writeln!(
        s,
        "| scene | model | held-out RMSE | coded B/texel | RMSE coded | fit | × ptm | × floor | coefficients/texel | tiles per rung 1–4 | CV noise | archive B/texel | archive RMSE |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        let tiles = row
            .tiles_per_rung
            .map(|t| format!("{}/{}/{}/{}", t[0], t[1], t[2], t[3]))
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.3} s | {:.2} | {:.1} | {:.1} | {} | {} | {} | {} |",
            row.scene,
            row.model,
            row.held_rmse,
            row.bytes_per_texel,
            row.held_rmse_8bit,
            row.fit_s,
            row.fit_over_ptm,
            row.fit_over_floor,
            row.coefficients_per_texel,
            tiles,
            row.cv_noise.map(|n| format!("{n:.2}")).unwrap_or_default(),
            row.archive_bytes_per_texel
                .map(|b| format!("{b:.3}"))
                .unwrap_or_default(),
            row.archive_held_rmse
                .map(|e| format!("{e:.2}"))
                .unwrap_or_default()
        );
    }
    for row in &r.rows {
        if let (Some(bytes), Some(rmse)) = (row.web_hsh_bytes_per_texel, row.web_hsh_held_rmse) {
            let _ = writeln!(
                s,
                "| {} | {} exported as the web format (type hsh, HSH-27 JPEG q95, level 0) | | {bytes:.3} | {rmse:.2} | | | | 27.0 | | | | |",
                row.scene, row.model
            );
        }
    }
    for (scene, label, bytes, rmse) in REFERENCE_POINTS {
        let _ = writeln!(
            s,
            "| {scene} | {label}, measured elsewhere | | {bytes} | {rmse:.2} | | | | | | | | |"
        );
    }
    let _ = writeln!(
        s,
        "| bumps / slippery | relume LRGB PTM today (`bench sweep` at 1024², issue 19), measured elsewhere | | | 4.53 / 8.90 | | | | | | | | |"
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
    let _ = writeln!(
        s,
        "\n## Cross-validation without refits\n\nThe hat-matrix identity against a refit per fold \
         (base colours refitted per fold), one run each, same options.\n"
    );
    let _ = writeln!(
        s,
        "| scene | no refit | refit | ratio | fell back | max rel. diff of tile CV errors | tiles choosing differently |\n|---|---|---|---|---|---|---|"
    );
    for c in &r.cv_check {
        let _ = writeln!(
            s,
            "| {} | {:.3} s | {:.3} s | {:.2} | {} | {:.2e} | {} / {} |",
            c.scene,
            c.fast_s,
            c.refit_s,
            c.fast_s / c.refit_s,
            c.fell_back,
            c.max_rel_diff,
            c.choice_differs,
            c.tiles
        );
    }
    let _ = writeln!(s, "\nwall time {:.1} s", r.wall_s);
    s
}
