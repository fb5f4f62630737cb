//! `relume fit --model lrgb|twolobe|rgb|auto`: a model-ladder archive
//! (version 3, docs/FORMAT.md §9) from a capture.
//!
//! Whole-image memory: every photo is decoded into f32 RGB and held (N ×
//! W × H × 12 bytes, 480 MB for 40 photos of 1024²), because the ladder's
//! fit and cross-validation (`model::ladder`) read the images as a whole;
//! the streamed fit of the biquadratic is not used here. Level 0 stores
//! the rung asked for (or each tile's `auto` choice); levels ≥ 1 store the
//! ptm rung (rung 1), fitted from the same photos and filtered by the fit's
//! mip filter exactly as a ptm texture's levels are (§9.3). With
//! `Storage::Budget(E)` every tile is stored within E (§9.5).

use super::*;
use crate::archive::{ladder_manifest, write_ladder_within, LadderLevelStorage, ManifestInput};
use crate::codec::tile::TileGeometry;
use crate::model::image::ValueMap;
use crate::model::ladder::{
    self, BaseColour, Chooser, CvOptions, LadderMaps, Observations, Rung, LADDER_BASIS,
};
use crate::model::{FloatMaps, PlaneQuant, QuantParams, TERMS};

/// What `--model` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelChoice {
    /// Today's biquadratic path (the default), unchanged.
    Ptm,
    /// One rung of the ladder for every level-0 tile.
    Rung(Rung),
    /// Each level-0 tile's rung chosen by cross-validation (`ladder::fit_auto`).
    Auto,
}

impl ModelChoice {
    /// `ptm`, `lrgb`, `twolobe`, `rgb` (rungs 2–4 with the ladder's basis) or `auto`.
    pub fn parse(text: &str) -> Option<ModelChoice> {
        Some(match text.trim() {
            "ptm" => ModelChoice::Ptm,
            "lrgb" => ModelChoice::Rung(Rung::Lrgb(LADDER_BASIS)),
            "twolobe" => ModelChoice::Rung(Rung::TwoLobe(LADDER_BASIS)),
            "rgb" => ModelChoice::Rung(Rung::Rgb(LADDER_BASIS)),
            "auto" => ModelChoice::Auto,
            _ => return None,
        })
    }

    /// The name a manifest records (`auto`, `lrgb-hsh16`, …).
    pub fn name(self) -> String {
        match self {
            ModelChoice::Ptm => "ptm".into(),
            ModelChoice::Rung(r) => r.name(),
            ModelChoice::Auto => "auto".into(),
        }
    }
}

/// One level-0 tile of a ladder fit's report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LadderTileReport {
    pub x: u32,
    pub y: u32,
    pub rung: String,
    /// `auto` only: the chosen rung's cross-validated RMSE (8-bit units).
    pub cv_rmse: Option<f64>,
}

/// What a ladder fit did: the choice, the rung counts per level (as in the
/// manifest's `model`), each level-0 tile's rung, and the archive's bytes.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LadderFitReport {
    pub model: crate::archive::LadderModel,
    pub tiles: Vec<LadderTileReport>,
    pub lights: usize,
    pub base: BaseColour,
    pub archive_bytes: u64,
    /// Archive bytes per level-0 texel (every level, headers and directories).
    pub bytes_per_texel: f64,
    pub fit_seconds: f64,
    /// The error budget E the tiles were stored within (`--max-error`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_error: Option<f32>,
    /// Within a budget: per level, the tile bytes and the added error
    /// measured in the G-metric (docs/FORMAT.md §9.5).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub storage: Option<Vec<LadderLevelStorage>>,
}

/// Level 0's tiles: the rung and fitted maps of each, row-major.
enum Level0 {
    /// One fit of the whole image.
    Whole(LadderMaps),
    /// One fit per tile (`auto`), each on the tile's texels.
    Tiles(Vec<LadderMaps>),
}

/// Fits the capture at `capture` with the ladder and writes a version-3
/// archive into `file`. `choice` must not be [`ModelChoice::Ptm`] (that is
/// [`fit_to_archive`]). The archive has border 0 (§9.1).
pub fn fit_ladder_to_file(
    capture: &Path,
    opts: &FitOptions,
    choice: ModelChoice,
    progress: &dyn Progress,
    file: &mut std::fs::File,
) -> Result<(Manifest, LadderFitReport), PipelineError> {
    if choice == ModelChoice::Ptm {
        return Err(bad_ladder("the ptm model is written by the biquadratic fit"));
    }
    let started = std::time::Instant::now();
    let cap = open_capture(capture, opts, progress)?;
    let (w, h) = (cap.width(), cap.height());
    let space = opts.space_for(cap.sample_kind());
    let values = ValueMap::new(space);
    let n = w as usize * h as usize;
    let to_rgb = |img: &Image| {
        let mut out = vec![0f32; n * 3];
        values.rgb_into(img, 0, &mut out);
        out
    };
    // every photo decoded on all cores (in .lp order in `images`), as the
    // biquadratic fit's decode pass does
    let count = cap.lights().len();
    let decoded = std::sync::atomic::AtomicUsize::new(0);
    let cancelled = std::sync::atomic::AtomicBool::new(false);
    let images: Vec<Vec<f32>> = {
        use rayon::prelude::*;
        use std::sync::atomic::Ordering::Relaxed;
        (0..count)
            .into_par_iter()
            .map(|i| {
                if cancelled.load(Relaxed) {
                    return Err(PipelineError::Cancelled);
                }
                let rgb = to_rgb(&cap.decode(i)?);
                let done = decoded.fetch_add(1, Relaxed) + 1;
                if !progress.report("decode", 0.5 * done as f64 / count as f64) {
                    cancelled.store(true, Relaxed);
                    return Err(PipelineError::Cancelled);
                }
                Ok(rgb)
            })
            .collect::<Result<_, _>>()?
    };
    let ambient = match opts.color {
        ColorMode::Fit => None,
        ColorMode::Auto | ColorMode::Ambient => cap.decode_ambient()?.map(|a| to_rgb(&a)),
    };
    if opts.color == ColorMode::Ambient && ambient.is_none() {
        return Err(bad_ladder("colour mode 'ambient' needs an ambient photo"));
    }
    let base = if ambient.is_some() {
        BaseColour::Ambient
    } else {
        BaseColour::Fitted
    };
    let obs = Observations::new(
        w,
        h,
        cap.lights(),
        images.iter().map(Vec::as_slice).collect(),
        ambient.as_deref(),
    )
    .map_err(ladder_error)?;
    let title = opts.title.clone().or_else(|| cap.title().map(str::to_string));
    fit_ladder_observations(&obs, base, space, title, opts, choice, progress, file, started)
}

/// The ladder fit and archive of observations already in memory (what
/// [`fit_ladder_to_file`] does once it has decoded the photos; `relume
/// bench ladder` calls it on its synthetic scenes). `base` must be the one
/// the observations support (ambient only with an ambient photo).
#[allow(clippy::too_many_arguments)]
pub fn fit_ladder_observations(
    obs: &Observations,
    base: BaseColour,
    space: ValueSpace,
    title: Option<String>,
    opts: &FitOptions,
    choice: ModelChoice,
    progress: &dyn Progress,
    file: &mut std::fs::File,
    started: std::time::Instant,
) -> Result<(Manifest, LadderFitReport), PipelineError> {
    if choice == ModelChoice::Ptm {
        return Err(bad_ladder("the ptm model is written by the biquadratic fit"));
    }
    let (w, h) = (obs.width(), obs.height());
    let n = w as usize * h as usize;
    let fit_opts = ladder::FitOptions {
        base,
        ..ladder::FitOptions::default()
    };
    let ts = opts.tile_size;
    let (tiles_x, tiles_y) = (w.div_ceil(ts), h.div_ceil(ts));
    let mut tiles = Vec::with_capacity((tiles_x * tiles_y) as usize);
    let (level0, rungs0): (Level0, Vec<Rung>) = match choice {
        ModelChoice::Rung(rung) => {
            let fit = ladder::fit(obs, rung, &fit_opts).map_err(ladder_error)?;
            (Level0::Whole(fit.maps), vec![rung; (tiles_x * tiles_y) as usize])
        }
        _ => {
            let cv = CvOptions {
                tile: ts,
                fit: fit_opts,
                ..CvOptions::default()
            };
            let auto = ladder::fit_auto(obs, &Rung::ladder(LADDER_BASIS), &cv, &Chooser::default())
                .map_err(ladder_error)?;
            let mut maps: Vec<Option<LadderMaps>> = vec![None; (tiles_x * tiles_y) as usize];
            let mut rungs = vec![Rung::Ptm; maps.len()];
            let mut cv_rmse = vec![None; maps.len()];
            for t in auto.tiles {
                let set = t.fit.maps.set;
                let i = ((set.y0 / ts) * tiles_x + set.x0 / ts) as usize;
                if set.x0 % ts != 0 || set.y0 % ts != 0 || i >= maps.len() || set.stride != 1 {
                    return Err(bad_ladder("the cross-validation's tiles are not the archive's"));
                }
                rungs[i] = t.chosen;
                cv_rmse[i] =
                    t.cv.errors
                        .iter()
                        .find(|(r, _)| *r == t.chosen)
                        .map(|(_, e)| e * 255.0);
                maps[i] = Some(t.fit.maps);
            }
            let maps = maps
                .into_iter()
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| bad_ladder("a level-0 tile has no fit"))?;
            for (i, e) in cv_rmse.into_iter().enumerate() {
                tiles.push((i, e));
            }
            (Level0::Tiles(maps), rungs)
        }
    };
    if !progress.report("mips", 0.75) {
        return Err(PipelineError::Cancelled);
    }
    // levels ≥ 1: the ptm rung, filtered as a ptm texture's levels are
    let ptm = ladder::fit(obs, Rung::Ptm, &fit_opts).map_err(ladder_error)?;
    let mut mips = vec![ptm_float_maps(&ptm.maps, w, h)];
    while mips.last().is_some_and(|m| m.width > 1 || m.height > 1) {
        let next = crate::pyramid::reduce_maps(mips.last().expect("one level"), opts.mip_filter);
        mips.push(next);
    }
    let base_manifest = crate::archive::build_manifest(ManifestInput {
        width: w,
        height: h,
        tile_size: ts,
        border: 0,
        value_space: space,
        quant: QuantParams {
            bits: opts.bits,
            coef: [PlaneQuant {
                scale: 1.0,
                bias: 0.0,
            }; TERMS],
        },
        residual: None,
        lights: obs.lights().to_vec(),
        fit: None,
        title,
        source_sha256: opts.source_sha256.clone(),
        mip_filter: opts.mip_filter,
    })?;
    let mut rungs = vec![rungs0];
    for info in &base_manifest.levels[1..] {
        rungs.push(vec![Rung::Ptm; (info.tiles_x * info.tiles_y) as usize]);
    }
    // within a budget a tile may need 16-bit codes (docs/FORMAT.md §9.5)
    let budget = match opts.storage {
        Storage::Budget(e) => Some(crate::archive::LadderBudget::new(e)?),
        _ => None,
    };
    let bits = if budget.is_some() { Bits::B16 } else { opts.bits };
    let max_error = budget.as_ref().map(|b| b.max_error());
    let manifest = ladder_manifest(
        base_manifest,
        &choice.name(),
        LADDER_BASIS,
        &rungs,
        bits,
        max_error,
    )?;
    if !progress.report("write", 0.85) {
        return Err(PipelineError::Cancelled);
    }
    let tile_values = |level: usize, geom: &TileGeometry| -> Result<(Rung, Vec<f32>), String> {
        if level > 0 {
            return Ok((Rung::Ptm, ptm_values(&mips[level], geom)));
        }
        let i = ((geom.y / ts) * tiles_x + geom.x / ts) as usize;
        Ok(match &level0 {
            Level0::Whole(maps) => (maps.rung, ladder_values(maps, geom)),
            Level0::Tiles(tiles) => (tiles[i].rung, ladder_values(&tiles[i], geom)),
        })
    };
    let (stats, storage) =
        write_ladder_within(file, &manifest, opts.zstd_level, budget.as_ref(), tile_values)?;
    let model = manifest.model.clone().expect("a ladder manifest");
    let tile_reports = (0..tiles_x * tiles_y)
        .map(|i| LadderTileReport {
            x: i % tiles_x,
            y: i / tiles_x,
            rung: rungs[0][i as usize].name(),
            cv_rmse: tiles.get(i as usize).and_then(|t| t.1),
        })
        .collect();
    progress.report("done", 1.0);
    Ok((
        manifest,
        LadderFitReport {
            model,
            tiles: tile_reports,
            lights: obs.lights().len(),
            base,
            archive_bytes: stats.bytes,
            bytes_per_texel: stats.bytes as f64 / n as f64,
            fit_seconds: started.elapsed().as_secs_f64(),
            max_error,
            storage: max_error.map(|_| storage),
        },
    ))
}

fn bad_ladder(message: &str) -> PipelineError {
    PipelineError::Archive(crate::archive::ArchiveError::BadInput(message.into()))
}

fn ladder_error(e: ladder::LadderError) -> PipelineError {
    PipelineError::Archive(crate::archive::ArchiveError::BadInput(format!(
        "model ladder: {e}"
    )))
}

/// A whole-image ptm rung as the biquadratic's float maps (base, k0…k5).
fn ptm_float_maps(maps: &LadderMaps, w: u32, h: u32) -> FloatMaps {
    let n = w as usize * h as usize;
    let mut out = FloatMaps::zeros(w, h);
    for t in 0..n {
        let c = maps.texel(t);
        out.color[t * 3..t * 3 + 3].copy_from_slice(&c[..3]);
        out.coef[t * TERMS..(t + 1) * TERMS].copy_from_slice(&c[3..3 + TERMS]);
    }
    out
}

/// The nine planes of a ptm level over the stored rectangle of `geom`, planar.
fn ptm_values(maps: &FloatMaps, geom: &TileGeometry) -> Vec<f32> {
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let (x0, y0) = geom.stored_origin();
    let n = sw * sh;
    let mut out = vec![0f32; 9 * n];
    for y in 0..sh {
        for x in 0..sw {
            let t = (y0 as usize + y) * maps.width as usize + x0 as usize + x;
            let at = y * sw + x;
            (0..3).for_each(|c| out[c * n + at] = maps.color[t * 3 + c]);
            (0..TERMS).for_each(|j| out[(3 + j) * n + at] = maps.coef[t * TERMS + j]);
        }
    }
    out
}

/// A rung's planes over the stored rectangle of `geom`, planar, from maps
/// fitted on a texel set (stride 1) that covers it.
fn ladder_values(maps: &LadderMaps, geom: &TileGeometry) -> Vec<f32> {
    let p = maps.rung.coefficients();
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let (x0, y0) = geom.stored_origin();
    let n = sw * sh;
    let cols = maps.set.cols();
    let mut out = vec![0f32; p * n];
    for y in 0..sh {
        for x in 0..sw {
            let (sx, sy) = (
                x0 as usize + x - maps.set.x0 as usize,
                y0 as usize + y - maps.set.y0 as usize,
            );
            let c = maps.texel(sy * cols + sx);
            let at = y * sw + x;
            for (j, &v) in c.iter().enumerate() {
                out[j * n + at] = v;
            }
        }
    }
    out
}
