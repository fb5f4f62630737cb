//! `relume fit --model lrgb|twolobe|rgb|auto`: a model-ladder archive
//! (version 3, docs/FORMAT.md §9) from a capture.
//!
//! The photos are read a row of tiles at a time by the biquadratic fit's
//! band readers and fitted band by band: every texel's fit reads its own
//! samples only and `auto`'s choice its tile's, so nothing needs the whole
//! image but the fitted maps (one band of every photo in f32 is held: N ×
//! W × tile size × 12 bytes, 126 MB for 40 photos 1024 wide). Level 0 stores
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
use crate::model::{FloatMaps, LightDir, PlaneQuant, QuantParams, TERMS};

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
    /// Where a fit's base colour came from (none for an import).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base: Option<BaseColour>,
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
    /// Photos left out of the fit as black or saturated nearly everywhere
    /// (as the biquadratic fit leaves them out, docs/CAPTURES.md).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub left_out_photos: Vec<crate::model::fit::LeftOutPhoto>,
}

/// Level 0 of a ladder fit and the ptm rung the levels above are filtered
/// from, filled a band of whole tile rows at a time
/// ([`LadderLevel0::add_band`]) before the archive is written.
struct LadderLevel0 {
    width: u32,
    tile_size: u32,
    /// Per level-0 tile, row-major: its rung, its cross-validated RMSE
    /// (8-bit units, `auto` only) and which of `maps` holds its coefficients.
    rungs: Vec<Rung>,
    cv_rmse: Vec<Option<f64>>,
    maps_of: Vec<Option<usize>>,
    /// Fitted maps, each over a rectangle of the image (their sets in image
    /// coordinates): one per band for a fixed rung, one per tile for `auto`.
    maps: Vec<LadderMaps>,
    /// The ptm rung of the whole image as the biquadratic's float maps.
    ptm: FloatMaps,
}

impl LadderLevel0 {
    /// Refuses a tile size the archive cannot hold (as its manifest would,
    /// but before anything is divided by it).
    fn new(width: u32, height: u32, tile_size: u32) -> Result<LadderLevel0, PipelineError> {
        use crate::codec::tile::MAX_TILE_SIZE;
        if tile_size == 0 || tile_size > MAX_TILE_SIZE {
            return Err(bad_ladder(&format!(
                "tile size {tile_size} (must be 1 to {MAX_TILE_SIZE})"
            )));
        }
        let tiles = (width.div_ceil(tile_size) * height.div_ceil(tile_size)) as usize;
        Ok(LadderLevel0 {
            width,
            tile_size,
            rungs: vec![Rung::Ptm; tiles],
            cv_rmse: vec![None; tiles],
            maps_of: vec![None; tiles],
            maps: Vec::new(),
            ptm: FloatMaps::zeros(width, height),
        })
    }

    /// Fits rows `y0 .. y0 + obs.height()` of the image (`obs` holds those
    /// rows; `y0` a multiple of the tile size, the rows whole tile rows or
    /// the image's last). Every texel's fit depends on its own samples only,
    /// and `auto`'s choice on its tile's, so a band's fit is the whole
    /// image's restricted to it.
    fn add_band(
        &mut self,
        obs: &Observations,
        y0: u32,
        choice: ModelChoice,
        fit_opts: &ladder::FitOptions,
    ) -> Result<(), PipelineError> {
        let ts = self.tile_size;
        let tiles_x = self.width.div_ceil(ts);
        if obs.width() != self.width || y0 % ts != 0 || y0 + obs.height() > self.ptm.height {
            return Err(bad_ladder("a band of the ladder fit is not whole rows of tiles"));
        }
        let mut place = |mut maps: LadderMaps| -> usize {
            maps.set.y0 += y0;
            self.maps.push(maps);
            self.maps.len() - 1
        };
        match choice {
            ModelChoice::Ptm => return Err(bad_ladder("the ptm model is written by the biquadratic fit")),
            ModelChoice::Rung(rung) => {
                let fit = ladder::fit(obs, rung, fit_opts).map_err(ladder_error)?;
                let at = place(fit.maps);
                for ty in y0 / ts..(y0 + obs.height()).div_ceil(ts) {
                    for tx in 0..tiles_x {
                        let i = (ty * tiles_x + tx) as usize;
                        self.rungs[i] = rung;
                        self.maps_of[i] = Some(at);
                    }
                }
            }
            ModelChoice::Auto => {
                let cv = CvOptions {
                    tile: ts,
                    fit: *fit_opts,
                    ..CvOptions::default()
                };
                let auto = ladder::fit_auto(obs, &Rung::ladder(LADDER_BASIS), &cv, &Chooser::default())
                    .map_err(ladder_error)?;
                for t in auto.tiles {
                    let set = t.fit.maps.set;
                    let i = (((y0 + set.y0) / ts) * tiles_x + set.x0 / ts) as usize;
                    if set.x0 % ts != 0 || set.y0 % ts != 0 || i >= self.rungs.len() || set.stride != 1 {
                        return Err(bad_ladder("the cross-validation's tiles are not the archive's"));
                    }
                    self.rungs[i] = t.chosen;
                    self.cv_rmse[i] =
                        t.cv.errors
                            .iter()
                            .find(|(r, _)| *r == t.chosen)
                            .map(|(_, e)| e * 255.0);
                    self.maps_of[i] = Some(place(t.fit.maps));
                }
            }
        }
        // levels ≥ 1: the ptm rung, filtered as a ptm texture's levels are
        let ptm = ladder::fit(obs, Rung::Ptm, fit_opts).map_err(ladder_error)?;
        let first = y0 as usize * self.width as usize;
        let texels = obs.width() as usize * obs.height() as usize;
        for t in 0..texels {
            let (c, at) = (ptm.maps.texel(t), first + t);
            self.ptm.color[at * 3..at * 3 + 3].copy_from_slice(&c[..3]);
            self.ptm.coef[at * TERMS..(at + 1) * TERMS].copy_from_slice(&c[3..3 + TERMS]);
        }
        Ok(())
    }
}

/// The ladder fit's bands: one row of tiles each.
struct TileRows {
    tile_size: u32,
    height: u32,
    done: u32,
}

impl BandRows for TileRows {
    fn next_rows(&self) -> u32 {
        self.tile_size.min(self.height - self.done)
    }
    fn rows_done(&self) -> u32 {
        self.done
    }
}

/// Fits the capture at `capture` with the ladder and writes a version-3
/// archive into `file`. `choice` must not be [`ModelChoice::Ptm`] (that is
/// [`fit_to_archive`]). The archive has border 0 (§9.1).
///
/// The photos are read a row of tiles at a time by the band readers of the
/// biquadratic fit ([`run_bands`]): what is held is one band of every photo
/// in f32 (N × W × tile size × 12 bytes) and the fitted maps. Photos black
/// or saturated nearly everywhere are left out as the biquadratic fit leaves
/// them out ([`fit_leaving_out`]).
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
    let mut cap = open_capture(capture, opts, progress)?;
    if opts.color == ColorMode::Ambient && cap.ambient_name().is_none() {
        return Err(bad_ladder("colour mode 'ambient' needs an ambient photo"));
    }
    let base = if fits_with_ambient(&cap, opts) {
        BaseColour::Ambient
    } else {
        BaseColour::Fitted
    };
    let fit_opts = ladder::FitOptions {
        base,
        ..ladder::FitOptions::default()
    };
    let level0 = fit_leaving_out(&mut cap, |cap| {
        fit_ladder_bands(cap, opts, choice, &fit_opts, progress)
    })?;
    let title = opts.title.clone().or_else(|| cap.title().map(str::to_string));
    let space = opts.space_for(cap.sample_kind());
    let mut fitted = write_ladder(
        level0,
        cap.lights(),
        Some(base),
        space,
        title,
        None,
        opts,
        choice,
        progress,
        file,
        started,
    )?;
    fitted.1.left_out_photos = cap.left_out().to_vec();
    Ok(fitted)
}

/// Level 0 and the ptm rung of `cap`, read and fitted a row of tiles at a
/// time; a clipped photo ends it with [`PipelineError::ClippedPhotos`].
fn fit_ladder_bands(
    cap: &Capture,
    opts: &FitOptions,
    choice: ModelChoice,
    fit_opts: &ladder::FitOptions,
    progress: &dyn Progress,
) -> Result<LadderLevel0, PipelineError> {
    let (w, h, ts) = (cap.width(), cap.height(), opts.tile_size);
    let values = ValueMap::new(opts.space_for(cap.sample_kind()));
    let mut level0 = LadderLevel0::new(w, h, ts)?;
    let mut bands = TileRows {
        tile_size: ts,
        height: h,
        done: 0,
    };
    // the band's photos in f32, reused band after band
    let mut rgb: Vec<Vec<f32>> = Vec::new();
    let counts = run_bands(
        cap,
        opts,
        progress,
        &mut bands,
        &mut |bands, refs, ambient, clock| {
            let rows = bands.next_rows();
            let len = w as usize * rows as usize * 3;
            let photos = refs.len() + ambient.is_some() as usize;
            rgb.resize_with(photos, Vec::new);
            {
                use rayon::prelude::*;
                let images: Vec<&Image> = refs.iter().map(|(_, img)| *img).chain(ambient).collect();
                rgb.par_iter_mut().zip(images).for_each(|(out, img)| {
                    out.resize(len, 0.0);
                    values.rgb_into(img, 0, out);
                });
            }
            clock.lap("accumulate");
            let (lights, amb) = rgb.split_at(refs.len());
            let obs = Observations::new(
                w,
                rows,
                cap.lights(),
                lights.iter().map(Vec::as_slice).collect(),
                amb.first().map(Vec::as_slice),
            )
            .map_err(ladder_error)?;
            level0.add_band(&obs, bands.done, choice, fit_opts)?;
            clock.lap("solve");
            bands.done += rows;
            Ok(())
        },
    )?;
    clipped_photos(cap, &counts)?;
    if level0.maps_of.iter().any(Option::is_none) {
        return Err(bad_ladder("a level-0 tile has no fit"));
    }
    Ok(level0)
}

/// The ladder fit and archive of observations already in memory (what
/// [`fit_ladder_to_file`] does band by band; `relume bench ladder` calls
/// it on its synthetic scenes). `base` must be the one the observations
/// support (ambient only with an ambient photo).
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
    let fit_opts = ladder::FitOptions {
        base,
        ..ladder::FitOptions::default()
    };
    let mut level0 = LadderLevel0::new(obs.width(), obs.height(), opts.tile_size)?;
    level0.add_band(obs, 0, choice, &fit_opts)?;
    write_ladder(
        level0,
        obs.lights(),
        Some(base),
        space,
        title,
        None,
        opts,
        choice,
        progress,
        file,
        started,
    )
}

/// The mips (the ptm rung, reduced by the fit's mip filter), the manifest
/// and the version-3 archive of a fitted level 0.
#[allow(clippy::too_many_arguments)]
fn write_ladder(
    level0: LadderLevel0,
    lights: &[LightDir],
    base: Option<BaseColour>,
    space: ValueSpace,
    title: Option<String>,
    imported_from: Option<String>,
    opts: &FitOptions,
    choice: ModelChoice,
    progress: &dyn Progress,
    file: &mut std::fs::File,
    started: std::time::Instant,
) -> Result<(Manifest, LadderFitReport), PipelineError> {
    if !progress.report("mips", 0.9) {
        return Err(PipelineError::Cancelled);
    }
    let LadderLevel0 {
        width: w,
        tile_size: ts,
        rungs: rungs0,
        cv_rmse,
        maps_of,
        maps,
        ptm,
    } = level0;
    let h = ptm.height;
    let n = w as usize * h as usize;
    let tiles_x = w.div_ceil(ts);
    let mut mips = vec![ptm];
    while mips.last().is_some_and(|m| m.width > 1 || m.height > 1) {
        let next = crate::pyramid::reduce_maps(mips.last().expect("one level"), opts.mip_filter);
        mips.push(next);
    }
    let mut base_manifest = crate::archive::build_manifest(ManifestInput {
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
        lights: lights.to_vec(),
        fit: None,
        title,
        source_sha256: opts.source_sha256.clone(),
        mip_filter: opts.mip_filter,
    })?;
    base_manifest.imported_from = imported_from;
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
        match choice {
            ModelChoice::Rung(rung) => rung.basis(),
            _ => LADDER_BASIS,
        },
        &rungs,
        bits,
        max_error,
    )?;
    if !progress.report("write", 0.95) {
        return Err(PipelineError::Cancelled);
    }
    let tile_values = |level: usize, geom: &TileGeometry| -> Result<(Rung, Vec<f32>), String> {
        if level > 0 {
            return Ok((Rung::Ptm, ptm_values(&mips[level], geom)));
        }
        let i = ((geom.y / ts) * tiles_x + geom.x / ts) as usize;
        let tile = maps_of
            .get(i)
            .copied()
            .flatten()
            .map(|m| &maps[m])
            .ok_or_else(|| format!("level-0 tile {i} has no fit"))?;
        Ok((tile.rung, ladder_values(tile, geom)))
    };
    let (stats, storage) =
        write_ladder_within(file, &manifest, opts.zstd_level, budget.as_ref(), tile_values)?;
    let model = manifest.model.clone().expect("a ladder manifest");
    let auto = choice == ModelChoice::Auto;
    let tile_reports = (0..rungs[0].len())
        .map(|i| LadderTileReport {
            x: i as u32 % tiles_x,
            y: i as u32 / tiles_x,
            rung: rungs[0][i].name(),
            cv_rmse: if auto { cv_rmse[i] } else { None },
        })
        .collect();
    progress.report("done", 1.0);
    Ok((
        manifest,
        LadderFitReport {
            model,
            tiles: tile_reports,
            lights: lights.len(),
            base,
            archive_bytes: stats.bytes,
            bytes_per_texel: stats.bytes as f64 / n as f64,
            fit_seconds: started.elapsed().as_secs_f64(),
            max_error,
            storage: max_error.map(|_| storage),
            left_out_photos: Vec::new(),
        },
    ))
}

/// What [`import_hsh`] did: the archive's report, and the error its
/// coarser levels' rung-1 fall-back adds (RMSE over the hemisphere above
/// 10°, every level-0 texel and channel, 8-bit units; docs/INTERCHANGE.md §5).
#[derive(Clone, Debug, serde::Serialize)]
pub struct HshImportReport {
    #[serde(flatten)]
    pub archive: LadderFitReport,
    pub mip_fallback_rmse: f64,
}

/// Imports per-channel hemispherical harmonics (an HSH `.rti`, a web-format
/// `type: "hsh"` folder) as a version-3 archive that keeps them as they are:
/// every level-0 tile is rung 4 (`rgb`) in the source's HSH basis, stored
/// as a fit's tiles are (`--bits`, or within `--max-error`); the coarser
/// levels are the ptm rung, each texel's rung-1 fall-back (`PtmFallback`),
/// filtered by the mip filter as a fit's levels are. No lights are fitted
/// and none are needed; the manifest's `imported_from` names the source.
pub fn import_hsh(
    texels: crate::interchange::HshTexels,
    opts: &FitOptions,
    title: Option<String>,
    progress: &dyn Progress,
    file: &mut std::fs::File,
) -> Result<(Manifest, HshImportReport), PipelineError> {
    use crate::model::ladder::TexelSet;
    let started = std::time::Instant::now();
    let crate::interchange::HshTexels {
        width: w,
        height: h,
        basis,
        coefs,
        lights,
        origin,
    } = texels;
    let rung = hsh_rung(basis, w, h, &coefs)?;
    let mut level0 = LadderLevel0::new(w, h, opts.tile_size)?;
    // levels ≥ 1: each texel's rung-1 fall-back, as a ptm texture's level 0
    let (ptm, mip_fallback_rmse) = fallback_maps(rung, w, h, &coefs)?;
    level0.ptm = ptm;
    level0.maps.push(LadderMaps {
        rung,
        set: TexelSet::full(w, h),
        coefs,
    });
    level0.rungs.iter_mut().for_each(|r| *r = rung);
    level0.maps_of.iter_mut().for_each(|m| *m = Some(0));
    if !progress.report("import", 0.5) {
        return Err(PipelineError::Cancelled);
    }
    let (manifest, archive) = write_ladder(
        level0,
        &lights,
        None,
        ValueSpace::Encoded,
        title,
        Some(origin),
        opts,
        ModelChoice::Rung(rung),
        progress,
        file,
        started,
    )?;
    Ok((
        manifest,
        HshImportReport {
            archive,
            mip_fallback_rmse,
        },
    ))
}

/// Per-channel HSH as the paper's model: each texel's rung-1 fall-back
/// (`PtmFallback`, docs/INTERCHANGE.md §5), and the RMSE it adds over the
/// hemisphere above 10° (every texel and channel, 8-bit units): what
/// `relume import --model ptm` stores of an HSH folder.
pub fn hsh_as_ptm(texels: &crate::interchange::HshTexels) -> Result<(FloatMaps, f64), PipelineError> {
    let rung = hsh_rung(texels.basis, texels.width, texels.height, &texels.coefs)?;
    fallback_maps(rung, texels.width, texels.height, &texels.coefs)
}

/// The rung of imported HSH (rung 4 in its basis), once its basis, its
/// coefficient count for w × h texels and their finiteness are checked.
fn hsh_rung(basis: ladder::Basis, w: u32, h: u32, coefs: &[f32]) -> Result<Rung, PipelineError> {
    if !matches!(basis, ladder::Basis::Hsh9 | ladder::Basis::Hsh16) {
        return Err(bad_ladder("an HSH import holds HSH of order 3 or 4"));
    }
    let rung = Rung::Rgb(basis);
    let n = w as usize * h as usize;
    if n == 0 || coefs.len() != n * rung.coefficients() {
        return Err(bad_ladder("the HSH coefficients do not match the texture's size"));
    }
    if coefs.iter().any(|v| !v.is_finite()) {
        return Err(bad_ladder("an HSH coefficient is not finite"));
    }
    Ok(rung)
}

/// The rung-1 fall-back of every texel of `rung` (`coefs` in storage order,
/// row-major, w × h) as the biquadratic's float maps, with its RMSE.
fn fallback_maps(rung: Rung, w: u32, h: u32, coefs: &[f32]) -> Result<(FloatMaps, f64), PipelineError> {
    use crate::model::ladder::project::PtmFallback;
    use rayon::prelude::*;
    let fallback = PtmFallback::shared().map_err(ladder_error)?;
    let per_texel = rung.coefficients();
    let mut maps = FloatMaps::zeros(w, h);
    let row = w as usize;
    let sum_mse: f64 = maps
        .color
        .par_chunks_mut(3 * row)
        .zip(maps.coef.par_chunks_mut(TERMS * row))
        .zip(coefs.par_chunks(per_texel * row))
        .map(|((color, coef), src)| {
            let mut sum = 0.0;
            let mut values = vec![0f64; per_texel];
            let (mut c3, mut k6) = ([0f64; 3], [0f64; TERMS]);
            for (t, texel) in src.chunks_exact(per_texel).enumerate() {
                values.iter_mut().zip(texel).for_each(|(d, &v)| *d = f64::from(v));
                sum += fallback.texel(rung, &values, &mut c3, &mut k6);
                for c in 0..3 {
                    color[t * 3 + c] = c3[c] as f32;
                }
                for j in 0..TERMS {
                    coef[t * TERMS + j] = k6[j] as f32;
                }
            }
            sum
        })
        .sum();
    let n = (w as usize * h as usize).max(1);
    Ok((maps, (sum_mse.max(0.0) / n as f64).sqrt()))
}

fn bad_ladder(message: &str) -> PipelineError {
    PipelineError::Archive(crate::archive::ArchiveError::BadInput(message.into()))
}

fn ladder_error(e: ladder::LadderError) -> PipelineError {
    PipelineError::Archive(crate::archive::ArchiveError::BadInput(format!(
        "model ladder: {e}"
    )))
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
