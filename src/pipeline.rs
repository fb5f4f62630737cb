//! capture → fit → pyramid → archive, and archive → relit image: the work the
//! CLI and the job workers share. Synchronous; async callers run it on a
//! blocking thread.
//!
//! The fit streams a band of rows at a time ([`fit_maps`]): every photo is
//! read by its own band reader (`Capture::photo_rows`), the readers spread
//! over one thread per core; each band's rows of all photos are accumulated,
//! solved and, with normals, refined by the robust stereo passes
//! ([`BandedFit`]) before the next band is read. So every photo is decoded
//! once, and besides the output maps (40 bytes per texel, 60 with normals)
//! only the band is alive: about [`BAND_BUDGET_BYTES`] of photo rows and
//! their accumulators, whatever the photo count or size. Photos that cannot
//! stream are decoded whole (see `capture::bands`).
//!
//! A version-2 archive streams everything after the solve too
//! ([`fit_to_archive_streamed`]): each band's solved rows go straight to an
//! [`archive::StreamWriter`], which cuts, quantises and compresses the tiles
//! they complete and reduces them into the mips, so not even the output maps
//! are held whole.

pub mod ladder;

use std::io::Write;
use std::path::Path;

use crate::archive::{self, ArchiveError, ArchiveIndex, Manifest, RangeRead, TileQuantiser};
use crate::capture::sphere::SphereOptions;
use crate::capture::{Capture, CaptureError, CaptureLimits};
use crate::model::fit::{
    normal_mips, normals_possible, BandedFit, LeftOutPhoto, StereoRefiner, STEREO_REFINEMENTS,
};
use crate::model::image::ClipCount;
use crate::model::image::SampleKind;
use crate::model::{
    Accumulator, Bits, CaptureNormals, ColorMode, FitReport, FitResult, Image, LightSolver, ModelError,
    QuantMaps, Region, RelitImage, ValueSpace,
};
use crate::pyramid::{self, MipFilter};
use crate::relit::{RelightLimits, RelightPlan, RelitError, SizeRequest};

/// Errors of the pipeline: each wraps the module that failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The capture could not be read or failed its checks.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The fit itself refused the data (see the model error).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The texture archive could not be written or read.
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// An uploaded `.ptm` that cannot be read (header, sizes, JPEG streams).
    #[error("the uploaded PTM: {0}")]
    Ptm(#[from] crate::interchange::PtmError),
    /// An uploaded HSH `.rti` that cannot be read (header, sizes, tables).
    #[error("the uploaded RTI: {0}")]
    Rti(#[from] crate::interchange::rti::RtiError),
    /// Uploaded normal (+ albedo, specular) maps that cannot be converted.
    #[error(transparent)]
    NormalMaps(#[from] crate::interchange::normal_maps::NormalMapError),
    /// The fit's decode pass found these light photos (index in `.lp`
    /// order) clipped, black or saturated almost everywhere: they are to be
    /// left out of the light matrix ([`Capture::leave_out`]) and the capture
    /// fitted again. [`fit_to_archive`] and [`fit_to_archive_streamed`] do
    /// so ([`fit_leaving_out`]); a caller of [`fit_capture`] or [`fit_maps`]
    /// sees it.
    #[error("photos to leave out of the fit (clipped): {}", .0.iter().map(|(_, p)| p.name.as_str()).collect::<Vec<_>>().join(", "))]
    ClippedPhotos(Vec<(usize, LeftOutPhoto)>),
    /// The job was cancelled through its progress sink.
    #[error("cancelled")]
    Cancelled,
}

/// Settings of one fit. What a client chooses at upload (bits, colour mode,
/// value space, tile size, border) is stored with the job and names the
/// texture (`jobs::params`); the rest is the caller's (CLI flags, server defaults).
#[derive(Clone, Debug)]
pub struct FitOptions {
    pub bits: Bits,
    pub color: ColorMode,
    pub space: ValueSpace,
    pub tile_size: u32,
    pub border: u32,
    pub rcond: f64,
    pub mip_filter: MipFilter,
    /// zstd level of the tile payloads: 1 measured 0.6% larger than 9 and 3× faster
    /// to encode (archive helper's 512² measurement), so the fit uses 1.
    pub zstd_level: i32,
    pub title: Option<String>,
    pub source_sha256: Option<String>,
    pub limits: CaptureLimits,
    /// Images decoded per accumulation pass of [`fit_maps_whole`] (memory:
    /// one batch is alive; each pass reads and writes the whole accumulator once).
    pub batch: usize,
    /// Bytes a band of the band-streamed fit holds at most, all photos' rows
    /// and the band's accumulators ([`fit_maps`]; at least 8 rows are read
    /// at a time).
    pub band_bytes: usize,
    /// Spheres, camera and masking for captures without a light file
    /// (override capture.json; docs/CAPTURES.md).
    pub spheres: SphereOptions,
    /// Estimate the capture's normals by photometric stereo and store them
    /// (the `normal` plane group) when the lights span three directions.
    pub normals: bool,
    /// How the maps are stored: today's version-1 archive, or version 2
    /// within an error budget (docs/FORMAT.md §5.3).
    pub storage: Storage,
    /// Write a version-2 archive, every tile quantised on its own at `bits`
    /// ([`archive::TileRanges`]), through the streamed fit
    /// ([`fit_to_archive_streamed`]): no whole-image map is held. Takes
    /// precedence over `storage` (a budget is streamed the same way, by
    /// [`fit_to_archive_report`]).
    pub per_tile: bool,
    /// The model (`relume fit --model`, the upload's `model`): the paper's
    /// biquadratic (the default, versions 1 and 2), or a model-ladder
    /// archive (version 3, docs/FORMAT.md §9) written by
    /// [`ladder::fit_ladder_to_file`] ([`upload_to_file`] dispatches).
    pub model: ladder::ModelChoice,
}

/// How a texture's maps are stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Storage {
    /// A version-1 archive at `bits` with one quantisation for the whole
    /// texture: exactly what relume wrote before the budget (`--lossless`).
    Lossless,
    /// A version-2 archive whose tiles add at most this RMSE (8-bit units,
    /// per channel, G-metric over the hemisphere; finite, ≥ 0) to the relit
    /// image, per tile and level (`--max-error E`, `archive::BudgetQuantiser`);
    /// for a model-ladder fit, a version-3 archive whose tiles keep the same
    /// bound in their rung's metric (`archive::LadderBudget`, docs/FORMAT.md §9.5).
    Budget(f32),
}

/// The storage of `relume fit`, `relume import` and of uploads that do not
/// choose one: the error budget of 1 (8-bit units), a version-2 archive
/// (version 3 for a model ladder); `--lossless` / `max_error=lossless`
/// asks for version 1. One constant, so the default changes in one place
/// (the README's "Error budget" says why it is E = 1).
pub const DEFAULT_STORAGE: Storage = Storage::Budget(1.0);

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            bits: Bits::B8,
            color: ColorMode::Auto,
            space: ValueSpace::Encoded,
            tile_size: 256,
            border: 1,
            rcond: crate::model::DEFAULT_RCOND,
            mip_filter: MipFilter::Refactor,
            zstd_level: 1,
            title: None,
            source_sha256: None,
            limits: CaptureLimits::default(),
            batch: 4,
            band_bytes: BAND_BUDGET_BYTES,
            spheres: SphereOptions::default(),
            normals: true,
            storage: DEFAULT_STORAGE,
            per_tile: false,
            model: ladder::ModelChoice::Ptm,
        }
    }
}

/// Where progress goes: stage name and fraction in [0, 1]. Returning false cancels.
pub trait Progress: Sync {
    fn report(&self, stage: &str, fraction: f64) -> bool;
}

/// A progress sink that ignores everything.
pub struct NoProgress;

impl Progress for NoProgress {
    fn report(&self, _stage: &str, _fraction: f64) -> bool {
        true
    }
}

/// A texture ready to write: fitted from a capture or imported.
pub struct FittedTexture {
    pub manifest: Manifest,
    pub levels: Vec<QuantMaps>,
    /// The residual map per level; empty for an imported texture (no fit, no residual).
    pub residual: Vec<Vec<f32>>,
    /// The capture's normals per level; empty when none are stored.
    pub normals: Vec<CaptureNormals>,
    /// The fit's report; None for an imported texture.
    pub report: Option<FitReport>,
    /// The unquantised levels, kept only for a budgeted storage
    /// ([`Storage::Budget`]: each tile is quantised from them); else empty.
    pub float_levels: Vec<crate::model::FloatMaps>,
}

/// Stores `level0` (unit normals of level 0, z ≥ 0 as the archive keeps
/// them) and its renormalised block-average mips as the texture's `normal`
/// group: the capture's normals after a fit, or imported ones.
pub fn attach_normals(fitted: &mut FittedTexture, level0: CaptureNormals) -> Result<(), PipelineError> {
    let mut levels = Vec::with_capacity(pyramid::level_count(level0.width, level0.height) as usize);
    let mips = normal_mips(&level0);
    levels.push(level0);
    levels.extend(mips);
    fitted.manifest.add_normal_planes()?;
    fitted.normals = levels;
    Ok(())
}

/// Fits the capture at `capture` (directory or archive file) and writes the
/// texture archive to `out`. Returns the manifest written and the fit report.
pub fn fit_to_archive(
    capture: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<(Manifest, FitReport), PipelineError> {
    fit_to_archive_report(capture, opts, progress, out).map(|(m, r, _)| (m, r))
}

/// As [`fit_to_archive`], with what the storage costs and adds per level
/// when it is budgeted (None for [`Storage::Lossless`]). A budget is
/// written by the streamed fit ([`fit_to_archive_streamed_report`] with a
/// [`archive::BudgetQuantiser`]): its tiles are quantised on their own, so
/// nothing needs the whole image's maps, and the archive is the same to the
/// byte as the whole pyramid's ([`write_texture_report`]).
pub fn fit_to_archive_report(
    capture: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<(Manifest, FitReport, Option<archive::StorageReport>), PipelineError> {
    if let Storage::Budget(max_error) = opts.storage {
        let quantiser = budget_quantiser(max_error, opts)?;
        return fit_to_archive_streamed_report(capture, opts, &quantiser, progress, out);
    }
    let mut cap = open_capture(capture, opts, progress)?;
    let (fitted, report) = fit_leaving_out(&mut cap, |cap| fit_capture(cap, opts, progress))?;
    if !progress.report("write", 0.95) {
        return Err(PipelineError::Cancelled);
    }
    let started = std::time::Instant::now();
    let mut clock = stage_cpu::Clock::new();
    let (_, manifest, storage) = write_texture_report(&fitted, opts, out)?;
    clock.lap("write");
    tracing::debug!(seconds = started.elapsed().as_secs_f64(), "archive written");
    progress.report("done", 1.0);
    Ok((manifest, report, storage))
}

/// Opens the capture at `path` for a fit: checked (`Capture::open_with`
/// with the fit's limits and sphere settings) and, without a light file, its
/// lights found from the spheres. The one handle the fit decodes from.
pub fn open_capture(
    path: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<Capture, PipelineError> {
    let mut cap = Capture::open_with(path, &opts.limits, &opts.spheres)?;
    if cap.needs_lights() {
        if !progress.report("lights", 0.0) {
            return Err(PipelineError::Cancelled);
        }
        cap.locate_lights()?;
    }
    Ok(cap)
}

/// Runs `fit` on `cap`; when its decode pass finds clipped photos
/// ([`PipelineError::ClippedPhotos`]), leaves them out of the capture (at
/// least [`crate::model::TERMS`] photos must remain, else
/// `CaptureError::TooFewUsablePhotos` names them) and runs it once more on the
/// rest, whose counts are the same: the second pass finds none. What a clean
/// capture costs is the counting of each photo's first band or so
/// (`ClipTally`); a capture with clipped photos is
/// decoded twice. Why not less: the light matrix's pseudo-inverse weighs
/// every photo into every texel's sums before the last row of any photo is
/// decoded, and a photo's share of clipped texels is known only then.
pub fn fit_leaving_out<T>(
    cap: &mut Capture,
    mut fit: impl FnMut(&Capture) -> Result<T, PipelineError>,
) -> Result<T, PipelineError> {
    match fit(cap) {
        Err(PipelineError::ClippedPhotos(photos)) => {
            for (_, p) in &photos {
                // debug: the report's warnings say it (`relume fit` prints them; the
                // service keeps them in the texture's manifest)
                tracing::debug!(photo = %p.name, black = p.black, saturated = p.saturated, "photo left out of the fit");
            }
            cap.leave_out(&photos, crate::model::TERMS)?;
            fit(cap)
        }
        other => other,
    }
}

/// The light photos whose [`ClipCount`] (`counts`, in `.lp` order) says
/// they are to be left out ([`LeftOutPhoto::judge`]).
fn clipped_photos(cap: &Capture, counts: &[ClipCount]) -> Result<(), PipelineError> {
    let texels = cap.width() as u64 * cap.height() as u64;
    let names = cap.image_names();
    let clipped: Vec<(usize, LeftOutPhoto)> = counts
        .iter()
        .enumerate()
        .filter_map(|(i, &c)| LeftOutPhoto::judge(&names[i], c, texels).map(|p| (i, p)))
        .collect();
    if clipped.is_empty() {
        Ok(())
    } else {
        Err(PipelineError::ClippedPhotos(clipped))
    }
}

/// Whether a file starts like an HP PTM (`PTM_1.2`), the one upload that is
/// not a capture archive.
pub fn is_ptm_file(path: &Path) -> std::io::Result<bool> {
    use std::io::Read;
    let mut head = [0u8; 7];
    let mut file = std::fs::File::open(path)?;
    let mut got = 0;
    while got < head.len() {
        match file.read(&mut head[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(&head[..got] == crate::interchange::ptm::PTM_VERSION.as_bytes())
}

/// What the service does with an upload: a capture archive is fitted
/// ([`fit_to_archive`]); a `.ptm` or an HSH `.rti` is imported without a fit
/// ([`ptm_to_archive`], [`rti_to_archive`]), and so is a bundle of normal maps
/// ([`normals_to_archive`]).
pub fn upload_to_archive(
    upload: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<Manifest, PipelineError> {
    if is_ptm_file(upload).map_err(ArchiveError::Io)? {
        ptm_to_archive(upload, opts, progress, out)
    } else if is_rti_file(upload).map_err(ArchiveError::Io)? {
        rti_to_archive(upload, opts, progress, out)
    } else if is_normal_bundle(upload).map_err(ArchiveError::Io)? {
        normals_to_archive(upload, opts, progress, out)
    } else if opts.per_tile {
        let ranges = archive::TileRanges::uniform(opts.bits);
        Ok(fit_to_archive_streamed(upload, opts, &ranges, progress, out)?.0)
    } else {
        Ok(fit_to_archive(upload, opts, progress, out)?.0)
    }
}

/// [`upload_to_archive`] into a file, or, when `opts.model` is a ladder
/// model, the ladder fit of a capture ([`ladder::fit_ladder_to_file`]; an
/// imported `.ptm`, `.rti` or normal-map bundle holds no photos to fit a
/// ladder from, so it is refused, but for an `.rti` with model `rgb`,
/// which keeps its HSH as it is: [`ladder::import_hsh`]). `file` must be open for reading as well
/// as writing (the archive writer behind the ladder's reads the file back).
pub fn upload_to_file(
    upload: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    file: &mut std::fs::File,
) -> Result<Manifest, PipelineError> {
    if opts.model == ladder::ModelChoice::Ptm {
        let mut out = std::io::BufWriter::new(&mut *file);
        let manifest = upload_to_archive(upload, opts, progress, &mut out)?;
        out.flush().map_err(ArchiveError::Io)?;
        return Ok(manifest);
    }
    let rti = is_rti_file(upload).map_err(ArchiveError::Io)?;
    if rti
        && matches!(
            opts.model,
            ladder::ModelChoice::Rung(crate::model::ladder::Rung::Rgb(_))
        )
    {
        // model=rgb keeps an HSH .rti as it is (rung 4 in its HSH basis)
        let bytes = std::fs::read(upload).map_err(ArchiveError::Io)?;
        let texels = crate::interchange::rti::read_coefficients(&bytes)?;
        drop(bytes);
        return Ok(ladder::import_hsh(texels, opts, opts.title.clone(), progress, file)?.0);
    }
    let imported = rti
        || is_ptm_file(upload).map_err(ArchiveError::Io)?
        || is_normal_bundle(upload).map_err(ArchiveError::Io)?;
    if imported {
        return Err(PipelineError::Archive(ArchiveError::BadInput(format!(
            "model '{}' fits a model ladder from a capture's photos: an imported PTM, RTI or \
             normal-map bundle has none (upload it with model=ptm; model=rgb keeps an HSH .rti \
             as it is)",
            opts.model.name()
        ))));
    }
    Ok(ladder::fit_ladder_to_file(upload, opts, opts.model, progress, file)?.0)
}

/// Imports an HP PTM (any format [`crate::interchange::ptm`] reads) as a
/// texture: its maps become level 0, the pyramid is built from them; no fit,
/// no capture lights, no residual, and the manifest says what it came from
/// (`imported_from`, [`ptm_origin`]).
pub fn ptm_to_archive(
    ptm: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<Manifest, PipelineError> {
    let bytes = std::fs::read(ptm).map_err(ArchiveError::Io)?;
    if !progress.report("decode", 0.1) {
        return Err(PipelineError::Cancelled);
    }
    let imported_from = ptm_origin(&bytes)?;
    let maps = crate::interchange::ptm::read(&bytes)?;
    drop(bytes);
    let fitted = maps_to_texture(
        maps,
        opts,
        TextureInfo {
            title: opts.title.clone(),
            lights: vec![],
            value_space: ValueSpace::Encoded,
            report: None,
            imported_from: Some(imported_from),
        },
    )?;
    if !progress.report("write", 0.8) {
        return Err(PipelineError::Cancelled);
    }
    let manifest = write_texture(&fitted, opts, out)?;
    progress.report("done", 1.0);
    Ok(manifest)
}

/// True when the file starts like an RTIBuilder HSH `.rti` (`#HSH`).
pub fn is_rti_file(path: &Path) -> std::io::Result<bool> {
    use std::io::Read;
    let mut head = Vec::with_capacity(4);
    std::fs::File::open(path)?.take(4).read_to_end(&mut head)?;
    Ok(crate::interchange::rti::has_rti_magic(&head))
}

/// Imports an RTIBuilder HSH `.rti` as a texture, as `relume import` does:
/// resampled into the biquadratic (docs/INTERCHANGE.md §4), the resampling's
/// RMSE kept as the manifest's `import_rmse`; no fit, no lights, no residual.
pub fn rti_to_archive(
    rti: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<Manifest, PipelineError> {
    let bytes = std::fs::read(rti).map_err(ArchiveError::Io)?;
    if !progress.report("decode", 0.1) {
        return Err(PipelineError::Cancelled);
    }
    let hsh = crate::interchange::rti::read(&bytes)?;
    drop(bytes);
    let imported_from = hsh.origin();
    let mut fitted = maps_to_texture(
        hsh.maps,
        opts,
        TextureInfo {
            title: opts.title.clone(),
            lights: vec![],
            value_space: ValueSpace::Encoded,
            report: None,
            imported_from: Some(imported_from),
        },
    )?;
    fitted.manifest.import_rmse = Some(hsh.rmse_8bit);
    if !progress.report("write", 0.8) {
        return Err(PipelineError::Cancelled);
    }
    let manifest = write_texture(&fitted, opts, out)?;
    progress.report("done", 1.0);
    Ok(manifest)
}

/// True when the file starts like a bundle of normal maps (the server's form
/// of a `POST /v1/textures` maps form, `interchange::normal_maps`).
pub fn is_normal_bundle(path: &Path) -> std::io::Result<bool> {
    use std::io::Read;
    let magic = crate::interchange::normal_maps::BUNDLE_MAGIC;
    let mut head = Vec::with_capacity(magic.len());
    std::fs::File::open(path)?
        .take(magic.len() as u64)
        .read_to_end(&mut head)?;
    Ok(crate::interchange::normal_maps::is_bundle(&head))
}

/// Converts a bundle of normal (+ albedo, specular) maps into a texture, as
/// `relume from-normals` does: no fit, no lights, no residual;
/// `imported_from` is `normals`.
pub fn normals_to_archive(
    bundle: &Path,
    opts: &FitOptions,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<Manifest, PipelineError> {
    let bytes = std::fs::read(bundle).map_err(ArchiveError::Io)?;
    if !progress.report("decode", 0.1) {
        return Err(PipelineError::Cancelled);
    }
    let (converted, name) =
        crate::interchange::normal_maps::convert_bundle(&bytes, opts.limits.max_pixels_per_image)?;
    drop(bytes);
    let title = opts.title.clone().or_else(|| {
        Path::new(&name)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
    });
    let fitted = maps_to_texture(
        converted.maps,
        opts,
        TextureInfo {
            title,
            lights: vec![],
            value_space: converted.value_space,
            report: None,
            imported_from: Some("normals".to_string()),
        },
    )?;
    if !progress.report("write", 0.8) {
        return Err(PipelineError::Cancelled);
    }
    let manifest = write_texture(&fitted, opts, out)?;
    progress.report("done", 1.0);
    Ok(manifest)
}

/// The `imported_from` of a texture imported from the PTM `bytes`:
/// `ptm:` and the header's format, e.g. `ptm:PTM_FORMAT_JPEG_LRGB`.
pub fn ptm_origin(bytes: &[u8]) -> Result<String, PipelineError> {
    let header = crate::interchange::ptm::read_header(bytes)?;
    Ok(format!("ptm:{}", header.format.name()))
}

/// Imported maps as level 0 of a texture ready to write, with no residual
/// group (an import has no fit to measure one by).
pub fn maps_to_texture(
    maps: crate::model::FloatMaps,
    opts: &FitOptions,
    info: TextureInfo,
) -> Result<FittedTexture, PipelineError> {
    let pyr = pyramid::build_from(maps, Vec::new(), opts.mip_filter);
    quantise_pyramid(pyr, opts, info)
}

/// Writes a fitted texture as an archive; returns the manifest written
/// (for a budget, version 2 with its storage summary: not `fitted.manifest`).
pub fn write_texture(
    fitted: &FittedTexture,
    opts: &FitOptions,
    out: &mut dyn Write,
) -> Result<Manifest, PipelineError> {
    write_texture_report(fitted, opts, out).map(|(_, manifest, _)| manifest)
}

/// Writes a fitted texture as `opts.storage` says: a version-1 archive
/// ([`Storage::Lossless`], byte for byte what relume always wrote), or a
/// version-2 one within the error budget (every coded group at most 16 bits;
/// the residual 8-bit, the normals at `opts.bits`, per tile). Returns the
/// bytes, the manifest written and, for a budget, the storage report.
pub fn write_texture_report(
    fitted: &FittedTexture,
    opts: &FitOptions,
    out: &mut dyn Write,
) -> Result<(u64, Manifest, Option<archive::StorageReport>), PipelineError> {
    let wopts = archive::WriteOptions {
        tile_size: opts.tile_size,
        border: opts.border,
        zstd_level: opts.zstd_level,
    };
    match opts.storage {
        Storage::Lossless => {
            let bytes = archive::write_with_normals(
                out,
                &fitted.manifest,
                &fitted.levels,
                &fitted.residual,
                &fitted.normals,
                &wopts,
            )?
            .bytes;
            Ok((bytes, fitted.manifest.clone(), None))
        }
        Storage::Budget(max_error) => {
            if fitted.float_levels.len() != fitted.levels.len() {
                return Err(ArchiveError::BadInput(
                    "a budgeted archive needs the unquantised levels (built with Storage::Budget)".into(),
                )
                .into());
            }
            let quantiser = budget_quantiser(max_error, opts)?;
            let mut manifest = fitted.manifest.clone().into_per_tile(Bits::B16);
            let mut tmp = tempfile::tempfile().map_err(ArchiveError::from)?;
            let (stats, report) = archive::write_per_tile_report(
                &mut tmp,
                &manifest,
                &fitted.float_levels,
                &fitted.residual,
                &fitted.normals,
                &wopts,
                &quantiser,
            )?;
            use std::io::Seek;
            tmp.rewind().map_err(ArchiveError::from)?;
            std::io::copy(&mut tmp, out).map_err(ArchiveError::from)?;
            out.flush().map_err(ArchiveError::from)?;
            // the manifest as written: with the storage summary
            manifest.storage = Some(report.summary());
            Ok((stats.bytes, manifest, Some(report)))
        }
    }
}

/// Bytes one band holds at most by default: all photos' rows and the band's
/// accumulators ([`FitOptions::band_bytes`]; the band's height is this over
/// a row's bytes, in whole [`BandedFit`] steps of 8 rows): 24 rows of 40
/// 8-bit RGB photos 2048 wide, 16 of 160.
pub const BAND_BUDGET_BYTES: usize = 16 << 20;

/// A band's rows of the photos one decoding thread owns, or the error that
/// stopped it.
type DecodedBand = Result<Vec<(usize, Image)>, CaptureError>;

/// Decodes and accumulates every image of an opened capture a band of rows at
/// a time and solves every texel: the float maps, the residual map, the
/// normals and the report (module docs). The result is the same, bit for
/// bit, as [`fit_maps_whole`]'s for photos both decode alike (PNG, TIFF,
/// OpenEXR; a JPEG through libjpeg here and `image`'s decoder there differs
/// by the decoders' rounding).
pub fn fit_maps(
    cap: &Capture,
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<FitResult, PipelineError> {
    let solver = LightSolver::new(cap.lights(), opts.rcond)?;
    let mut fit = banded_fit(cap, opts, &solver, true)?;
    let counts = run_bands(cap, opts, progress, &mut fit, &mut |fit, refs, ambient, clock| {
        fit.add_band_with(refs, ambient, &mut |phase| clock.lap(phase))?;
        Ok(())
    })?;
    clipped_photos(cap, &counts)?;
    Ok(fit.finish(rmse_unit(cap))?)
}

/// The per-light RMSE's unit: 255 for integer photos, 1 for float ones.
fn rmse_unit(cap: &Capture) -> f64 {
    match cap.sample_kind() {
        SampleKind::F32 => 1.0,
        _ => 255.0,
    }
}

/// Whether the fit of `cap` takes its colour from the ambient photo.
fn fits_with_ambient(cap: &Capture, opts: &FitOptions) -> bool {
    opts.color != ColorMode::Fit && cap.ambient_name().is_some()
}

/// The band-streamed fit of `cap` (kept: whole maps at the end; else
/// streamed, [`BandedFit::streamed`]), its bands as high as
/// [`FitOptions::band_bytes`] allows.
fn banded_fit<'s>(
    cap: &Capture,
    opts: &FitOptions,
    solver: &'s LightSolver,
    keep: bool,
) -> Result<BandedFit<'s>, PipelineError> {
    let lights = cap.lights();
    let (width, height) = (cap.width(), cap.height());
    let with_normals = opts.normals && normals_possible(lights);
    // n·l is linear in radiance: the stereo sums take linear samples whatever
    // the fit's value space (the fit itself is unchanged). sRGB photos are
    // linearised; photos declared linear (capture.json) are taken as they are.
    let stereo_space = if cap.linear_photos() {
        ValueSpace::Encoded
    } else {
        ValueSpace::Linear
    };
    let photos = lights.len() + fits_with_ambient(cap, opts) as usize;
    let sample_bytes = match cap.sample_kind() {
        SampleKind::U8 => 1,
        SampleKind::U16 => 2,
        SampleKind::F32 => 4,
    };
    let row_bytes = width as usize * (3 * sample_bytes * photos + crate::model::fit::BAND_BYTES_PER_TEXEL);
    let band_rows = (opts.band_bytes / row_bytes.max(1)).clamp(1, height as usize) as u32;
    let make = if keep { BandedFit::new } else { BandedFit::streamed };
    Ok(make(
        solver,
        width,
        height,
        opts.space_for(cap.sample_kind()),
        with_normals.then_some(stereo_space),
        opts.color,
        band_rows,
    )?)
}

/// Who sets the bands of [`run_bands`]: the banded biquadratic fit, or the
/// ladder fit (bands of one row of tiles, `pipeline::ladder`).
pub(crate) trait BandRows {
    /// Rows of the next band: 0 when every row was handed out.
    fn next_rows(&self) -> u32;
    /// Rows handed out so far.
    fn rows_done(&self) -> u32;
}

impl BandRows for BandedFit<'_> {
    fn next_rows(&self) -> u32 {
        BandedFit::next_rows(self)
    }
    fn rows_done(&self) -> u32 {
        BandedFit::rows_done(self)
    }
}

/// What [`run_bands`] does with each band: the fit, every light's rows, the
/// ambient photo's rows when the colour comes from it, and a clock to lap
/// each stage on.
type OnBand<'a, S> = dyn FnMut(&mut S, &[(usize, &Image)], Option<&Image>, &mut stage_cpu::Clock) -> Result<(), PipelineError>
    + 'a;

/// The band loop of the fit: every photo read by its own band reader, the
/// readers spread over one thread per core, and each band's rows of all
/// photos handed to `on_band` before the next band is read. Returns every
/// light photo's clipped texels, counted by the decoding threads.
pub(crate) fn run_bands<S: BandRows>(
    cap: &Capture,
    opts: &FitOptions,
    progress: &dyn Progress,
    fit: &mut S,
    on_band: &mut OnBand<'_, S>,
) -> Result<Vec<ClipCount>, PipelineError> {
    let lights = cap.lights();
    let height = cap.height();
    let with_ambient = fits_with_ambient(cap, opts);
    let photos = lights.len() + with_ambient as usize;
    if !progress.report("decode", 0.0) {
        return Err(PipelineError::Cancelled);
    }
    let threads = rayon::current_num_threads().clamp(1, photos);
    let started = std::time::Instant::now();
    // one per light photo (the ambient one is not judged), each owned by one thread
    let tallies: Vec<std::sync::Mutex<ClipTally>> = (0..lights.len()).map(|_| Default::default()).collect();
    let tallies = &tallies;
    std::thread::scope(|scope| -> Result<(), PipelineError> {
        use std::sync::mpsc;
        let (done_tx, done_rx) = mpsc::channel::<(usize, DecodedBand)>();
        let mut jobs = Vec::with_capacity(threads);
        let mut workers = Vec::with_capacity(threads);
        for t in 0..threads {
            let (job_tx, job_rx) = mpsc::channel::<(u32, Vec<Image>)>();
            jobs.push(job_tx);
            let done = done_tx.clone();
            let mine: Vec<usize> = (t..photos).step_by(threads).collect();
            workers.push(scope.spawn(move || decode_rows(cap, t, &mine, tallies, job_rx, done)));
        }
        drop(done_tx);
        // Waits for one answer per thread; a thread that ended without one
        // panicked (the scope re-raises the panic once this returns).
        let collect = |band: &mut Vec<Option<Image>>| -> Result<(), PipelineError> {
            let mut answered = vec![false; threads];
            while answered.iter().any(|a| !a) {
                match done_rx.recv_timeout(std::time::Duration::from_millis(200)) {
                    Ok((t, decoded)) => {
                        for (p, img) in decoded? {
                            band[p] = Some(img);
                        }
                        answered[t] = true;
                    }
                    Err(mpsc::RecvTimeoutError::Timeout)
                        if !workers.iter().zip(&answered).any(|(w, a)| !a && w.is_finished()) => {}
                    Err(_) => return Err(PipelineError::Cancelled),
                }
            }
            Ok(())
        };
        let mut spare: Vec<Vec<Image>> = (0..threads).map(|_| Vec::new()).collect();
        let mut band: Vec<Option<Image>> = (0..photos).map(|_| None).collect();
        loop {
            let rows = fit.next_rows();
            for (job, spare) in jobs.iter().zip(spare.iter_mut()) {
                // a thread that stopped has sent its error, which collect returns
                let _ = job.send((rows, std::mem::take(spare)));
            }
            collect(&mut band)?;
            if rows == 0 {
                break; // the readers checked what follows their last row
            }
            {
                let image = |p: usize| band[p].as_ref().expect("every photo's band was decoded");
                let refs: Vec<(usize, &Image)> = (0..lights.len()).map(|i| (i, image(i))).collect();
                let mut clock = stage_cpu::Clock::new();
                on_band(fit, &refs, with_ambient.then(|| image(lights.len())), &mut clock)?;
            }
            for (p, img) in band.iter_mut().enumerate() {
                spare[p % threads].extend(img.take());
            }
            if !progress.report("fit", 0.85 * fit.rows_done() as f64 / height as f64) {
                return Err(PipelineError::Cancelled);
            }
        }
        Ok(())
    })?;
    tracing::debug!(
        seconds = started.elapsed().as_secs_f64(),
        threads,
        "decoded and fitted in bands"
    );
    Ok(tallies
        .iter()
        .map(|t| t.lock().unwrap_or_else(|p| p.into_inner()).counts)
        .collect())
}

/// One photo's clipped texels as its bands are decoded, until enough are
/// not clipped for it to be kept whatever its other rows hold (then its
/// count stops: a clean photo costs the counting of its first band or so).
#[derive(Default)]
struct ClipTally {
    counts: ClipCount,
    /// Texels counted so far.
    seen: u64,
}

impl ClipTally {
    /// Counts `band` unless the photo (of `texels` texels) is known to be
    /// kept: more than 1 − [`crate::model::fit::CLIPPED_PHOTO_SHARE`] of it
    /// is not clipped, so its share of clipped texels, counted or not, stays
    /// below the share that leaves a photo out.
    fn add(&mut self, band: &Image, texels: u64) {
        let unclipped = self.seen - self.counts.black - self.counts.saturated;
        if unclipped as f64 > (1.0 - crate::model::fit::CLIPPED_PHOTO_SHARE) * texels as f64 {
            return;
        }
        let c = band.clip_count();
        self.counts.black += c.black;
        self.counts.saturated += c.saturated;
        self.seen += band.texels() as u64;
    }
}

/// Fits the capture at `capture` and writes it as a version-2 archive
/// (every tile quantised on its own by `quantiser`, docs/FORMAT.md §5.2) to
/// `out`, everything after the solve streamed ([`fit_capture_streamed`]).
/// Returns the manifest written and the fit report.
pub fn fit_to_archive_streamed(
    capture: &Path,
    opts: &FitOptions,
    quantiser: &dyn TileQuantiser,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<(Manifest, FitReport), PipelineError> {
    fit_to_archive_streamed_report(capture, opts, quantiser, progress, out).map(|(m, r, _)| (m, r))
}

/// As [`fit_to_archive_streamed`], with the storage report when the
/// quantiser keeps an error budget.
pub fn fit_to_archive_streamed_report(
    capture: &Path,
    opts: &FitOptions,
    quantiser: &dyn TileQuantiser,
    progress: &dyn Progress,
    out: &mut dyn Write,
) -> Result<(Manifest, FitReport, Option<archive::StorageReport>), PipelineError> {
    let mut cap = open_capture(capture, opts, progress)?;
    // the PMTiles writer needs to seek: into a temporary file, then copied
    let mut tmp = tempfile::tempfile().map_err(ArchiveError::Io)?;
    let (manifest, report, _, storage) = fit_leaving_out(&mut cap, |cap| {
        // a pass that found clipped photos may have written; start afresh
        tmp.set_len(0).map_err(ArchiveError::Io)?;
        std::io::Seek::rewind(&mut tmp).map_err(ArchiveError::Io)?;
        fit_capture_streamed(cap, opts, quantiser, progress, &mut tmp)
    })?;
    let mut clock = stage_cpu::Clock::new();
    (|| -> std::io::Result<()> {
        use std::io::Seek;
        tmp.rewind()?;
        std::io::copy(&mut tmp, out)?;
        out.flush()
    })()
    .map_err(ArchiveError::Io)?;
    clock.lap("write");
    progress.report("done", 1.0);
    Ok((manifest, report, quantiser.max_error().map(|_| storage)))
}

/// Fits an opened capture a band at a time and writes its version-2 archive
/// to `file` as the bands are solved: each band's rows go to an
/// [`archive::StreamWriter`], which cuts, quantises (`quantiser`) and
/// compresses the tiles they complete and reduces them into the mips, so no
/// whole-image map is ever held. The archive is the same to the byte as
/// [`fit_capture_per_tile_whole`]'s. Returns the manifest, the report and
/// what was written.
pub fn fit_capture_streamed(
    cap: &Capture,
    opts: &FitOptions,
    quantiser: &dyn TileQuantiser,
    progress: &dyn Progress,
    file: &mut std::fs::File,
) -> Result<(Manifest, FitReport, archive::WriteStats, archive::StorageReport), PipelineError> {
    let solver = LightSolver::new(cap.lights(), opts.rcond)?;
    let mut fit = banded_fit(cap, opts, &solver, false)?;
    let deepest = deepest_bits(opts, quantiser);
    let wopts = write_options(opts);
    let mut writer: Option<archive::StreamWriter> = None;
    let counts = run_bands(cap, opts, progress, &mut fit, &mut |fit, refs, ambient, clock| {
        let rows = fit.solve_band_with(refs, ambient, &mut |phase| clock.lap(phase))?;
        if writer.is_none() {
            // the normal group is stored when the fit gives normals (the
            // lights decide, so every band gives them or none does)
            writer = Some(archive::StreamWriter::new(
                cap.width(),
                cap.height(),
                &wopts,
                opts.mip_filter,
                true,
                rows.normals.is_some(),
                deepest,
                quantiser,
            )?);
        }
        let w = writer.as_mut().expect("made above");
        w.push_owned(rows.maps, rows.residual, rows.normals, &mut |phase| {
            clock.lap(phase)
        })?;
        Ok(())
    })?;
    clipped_photos(cap, &counts)?;
    let mut report = fit.finish_streamed(rmse_unit(cap))?;
    add_light_detection(cap, &mut report);
    if !progress.report("write", 0.95) {
        return Err(PipelineError::Cancelled);
    }
    let writer = writer.expect("a capture has at least one row");
    let manifest = per_tile_manifest(cap, opts, deepest, &report, None, writer.stores_normals())?;
    let mut clock = stage_cpu::Clock::new();
    // the manifest as written: with the tiles' storage summary
    let (manifest, stats, storage) = writer.finish_report(file, &manifest)?;
    clock.lap("write");
    Ok((manifest, report, stats, storage))
}

/// The reference of [`fit_capture_streamed`]: the fit's whole maps
/// ([`fit_maps`]), their pyramid ([`pyramid::build_from`]) and the normals'
/// mips, written by [`archive::write_per_tile`]. Returns the manifest, the
/// report and what was written.
pub fn fit_capture_per_tile_whole(
    cap: &Capture,
    opts: &FitOptions,
    quantiser: &dyn TileQuantiser,
    progress: &dyn Progress,
    file: &mut std::fs::File,
) -> Result<(Manifest, FitReport, archive::WriteStats), PipelineError> {
    let result = fit_maps(cap, opts, progress)?;
    let mut report = result.report;
    add_light_detection(cap, &mut report);
    let pyr = pyramid::build_from(result.maps, result.residual, opts.mip_filter);
    let quant = (pyr.quant_params(opts.bits), pyr.residual_quant(opts.bits));
    let deepest = deepest_bits(opts, quantiser);
    let manifest = per_tile_manifest(cap, opts, deepest, &report, Some(quant), result.normals.is_some())?;
    let normals = match result.normals {
        Some(level0) => {
            let mips = normal_mips(&level0);
            std::iter::once(level0).chain(mips).collect()
        }
        None => Vec::new(),
    };
    let (stats, storage) = archive::write_per_tile_report(
        file,
        &manifest,
        &pyr.levels,
        &pyr.residual,
        &normals,
        &write_options(opts),
        quantiser,
    )?;
    let mut manifest = manifest;
    manifest.storage = Some(storage.summary());
    Ok((manifest, report, stats))
}

/// The quantiser of a budget of `max_error` (the normals at `opts.bits`).
fn budget_quantiser(max_error: f32, opts: &FitOptions) -> Result<archive::BudgetQuantiser, ArchiveError> {
    archive::BudgetQuantiser::new(max_error, opts.bits).map_err(|e| ArchiveError::BadInput(e.to_string()))
}

/// The deepest codes a version-2 fit's tiles may hold: a budget may code a
/// group at 16 bits whatever `bits` is (docs/FORMAT.md §5.3); fixed depths
/// are `bits`.
fn deepest_bits(opts: &FitOptions, quantiser: &dyn TileQuantiser) -> Bits {
    match quantiser.max_error() {
        Some(_) => Bits::B16,
        None => opts.bits,
    }
}

/// The archive writer's options of a fit.
fn write_options(opts: &FitOptions) -> archive::WriteOptions {
    archive::WriteOptions {
        tile_size: opts.tile_size,
        border: opts.border,
        zstd_level: opts.zstd_level,
    }
}

/// What the capture says beyond the fit, added to its report: the light
/// detection's warnings and record, and the photos left out as clipped.
fn add_light_detection(cap: &Capture, report: &mut FitReport) {
    if let Some(d) = cap.light_detection() {
        report.warnings.extend(d.warnings.iter().cloned());
        report.light_detection = Some(d.clone());
    }
    report
        .warnings
        .extend(cap.left_out().iter().map(LeftOutPhoto::warning));
    report.left_out_photos = cap.left_out().to_vec();
}

/// The version-2 manifest of a fit of `cap` with a residual (and the normal
/// group when `normals`). Version 2 keeps no global ranges (the planes'
/// scale and bias become 1 and 0), so the whole pyramid's quantisation
/// (`quant`, when known) changes nothing: the streamed fit passes None.
fn per_tile_manifest(
    cap: &Capture,
    opts: &FitOptions,
    deepest: Bits,
    report: &FitReport,
    quant: Option<(crate::model::QuantParams, Option<crate::model::PlaneQuant>)>,
    normals: bool,
) -> Result<Manifest, PipelineError> {
    let (quant, residual) = quant.unwrap_or_else(|| {
        (
            crate::model::QuantParams::fit(std::iter::empty(), opts.bits),
            Some(crate::model::PlaneQuant::for_range(0.0, 0.0, opts.bits)),
        )
    });
    let mut manifest = archive::build_manifest(archive::manifest::ManifestInput {
        width: cap.width(),
        height: cap.height(),
        tile_size: opts.tile_size,
        border: opts.border,
        value_space: opts.space_for(cap.sample_kind()),
        quant,
        residual,
        lights: cap.lights().to_vec(),
        fit: Some(report.clone()),
        title: opts.title.clone().or_else(|| cap.title().map(str::to_string)),
        source_sha256: opts.source_sha256.clone(),
        mip_filter: opts.mip_filter,
    })?;
    if normals {
        manifest.add_normal_planes()?;
    }
    Ok(manifest.into_per_tile(deepest))
}

/// One decoding thread: opens the band readers of its photos (here, as a
/// libjpeg reader must stay on its thread), then for every band asked for
/// (its rows and spare images to decode into) sends the photos' rows back;
/// 0 rows: every row was read, the readers are finished.
fn decode_rows(
    cap: &Capture,
    thread: usize,
    mine: &[usize],
    tallies: &[std::sync::Mutex<ClipTally>],
    jobs: std::sync::mpsc::Receiver<(u32, Vec<Image>)>,
    done: std::sync::mpsc::Sender<(usize, DecodedBand)>,
) {
    let mut readers = Vec::with_capacity(mine.len());
    while let Ok((rows, mut spare)) = jobs.recv() {
        let mut band = || -> DecodedBand {
            if readers.is_empty() {
                for &p in mine {
                    readers.push(cap.photo_rows(p)?);
                }
            }
            if rows == 0 {
                for r in readers.drain(..) {
                    r.finish()?;
                }
                return Ok(Vec::new());
            }
            let mut out = Vec::with_capacity(mine.len());
            for (r, &p) in readers.iter_mut().zip(mine) {
                let mut img = spare.pop().unwrap_or(Image {
                    width: 0,
                    height: 0,
                    channels: 3,
                    data: crate::model::image::PixelData::U8(Vec::new()),
                });
                r.read_band(rows, &mut img)?;
                if let Some(tally) = tallies.get(p) {
                    // counted here, on the decoding thread, while the rows are in cache
                    let texels = cap.width() as u64 * cap.height() as u64;
                    tally.lock().unwrap_or_else(|e| e.into_inner()).add(&img, texels);
                }
                out.push((p, img));
            }
            Ok(out)
        };
        let cpu = stage_cpu::thread_ns();
        let result = band();
        stage_cpu::add("decode", stage_cpu::thread_ns().saturating_sub(cpu));
        let failed = result.is_err() || rows == 0;
        if done.send((thread, result)).is_err() || failed {
            return;
        }
    }
}

/// The whole-image fit [`fit_maps`] replaced, kept as its reference: the
/// photos decoded whole a batch at a time into an accumulator of the whole
/// image, and with normals the capture decoded [`STEREO_REFINEMENTS`] more
/// times for the robust stereo passes.
pub fn fit_maps_whole(
    cap: &Capture,
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<FitResult, PipelineError> {
    let lights = cap.lights();
    let solver = LightSolver::new(lights, opts.rcond)?;
    let mut acc = Accumulator::new(
        cap.width(),
        cap.height(),
        lights.len(),
        opts.space_for(cap.sample_kind()),
    )?;
    let with_normals = opts.normals && normals_possible(lights);
    // n·l is linear in radiance: the stereo sums take linear samples whatever
    // the fit's value space (the fit itself is unchanged). sRGB photos are
    // linearised; photos declared linear (capture.json) are taken as they are.
    let stereo_space = if cap.linear_photos() {
        ValueSpace::Encoded
    } else {
        ValueSpace::Linear
    };
    if with_normals {
        acc = acc.with_normals_in(stereo_space);
    }
    let fit_share = if with_normals { 0.6 } else { 0.85 };
    let batch = opts.batch.max(1);
    let indices: Vec<usize> = (0..lights.len()).collect();
    let batches: Vec<&[usize]> = indices.chunks(batch).collect();
    // Each batch decodes into the previous batch's buffers (see
    // Capture::decode_reusing): without it a 2048² fit spent a third of its
    // time in the kernel, faulting in and unmapping a fresh buffer per photo.
    let decode = |ids: &[usize], spare: Vec<Image>| -> Result<Vec<(usize, Image)>, CaptureError> {
        use rayon::prelude::*;
        let mut spare: Vec<Option<Image>> = spare.into_iter().map(Some).collect();
        spare.resize_with(ids.len(), || None);
        ids.par_iter()
            .zip(spare.into_par_iter())
            .map(|(&i, reuse)| cap.decode_reusing(i, reuse).map(|img| (i, img)))
            .collect()
    };
    if !progress.report("decode", 0.0) {
        return Err(PipelineError::Cancelled);
    }
    // One batch is alive at a time: decoding and accumulating each use every
    // core, so overlapping them (which needs a second batch in memory) measured
    // no faster, and the second batch pushed peak RSS from 380 to 440 MB at 2048².
    let mut spare = Vec::new();
    for (n, ids) in batches.iter().enumerate() {
        let current = decode(ids, std::mem::take(&mut spare))?;
        let refs: Vec<(usize, &Image)> = current.iter().map(|(i, img)| (*i, img)).collect();
        acc.add_batch(&solver, &refs)?;
        spare = current.into_iter().map(|(_, img)| img).collect();
        if !progress.report("fit", fit_share * (n + 1) as f64 / batches.len() as f64) {
            return Err(PipelineError::Cancelled);
        }
    }
    let started = std::time::Instant::now();
    let ambient = match opts.color {
        ColorMode::Fit => None,
        _ => cap.decode_ambient()?,
    };
    let unit = match cap.sample_kind() {
        SampleKind::F32 => 1.0,
        _ => 255.0,
    };
    let mut r = acc.finish(&solver, opts.color, ambient.as_ref(), unit)?;
    tracing::debug!(seconds = started.elapsed().as_secs_f64(), "texels solved");
    // the robust stereo passes: each decodes the capture once more
    for pass in 0..STEREO_REFINEMENTS {
        let Some(previous) = &r.normals else { break };
        let mut refiner = StereoRefiner::new(previous, lights, stereo_space)?;
        for (n, ids) in batches.iter().enumerate() {
            let current = decode(ids, std::mem::take(&mut spare))?;
            let refs: Vec<(usize, &Image)> = current.iter().map(|(i, img)| (*i, img)).collect();
            refiner.add_batch(&refs)?;
            spare = current.into_iter().map(|(_, img)| img).collect();
            let done = (pass * batches.len() + n + 1) as f64 / (STEREO_REFINEMENTS * batches.len()) as f64;
            if !progress.report("normals", fit_share + (0.85 - fit_share) * done) {
                return Err(PipelineError::Cancelled);
            }
        }
        r.normals = Some(refiner.finish()?);
    }
    Ok(r)
}

/// Fits an opened capture and builds the quantised pyramid and its manifest;
/// returns them with the fit's report.
pub fn fit_capture(
    cap: &Capture,
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<(FittedTexture, FitReport), PipelineError> {
    let started = std::time::Instant::now();
    let result = fit_maps(cap, opts, progress)?;
    tracing::debug!(seconds = started.elapsed().as_secs_f64(), "decoded and fitted");
    let started = std::time::Instant::now();
    let mut clock = stage_cpu::Clock::new();
    if !progress.report("pyramid", 0.88) {
        return Err(PipelineError::Cancelled);
    }
    let mut report = result.report;
    add_light_detection(cap, &mut report);
    let pyr = pyramid::build_from(result.maps, result.residual, opts.mip_filter);
    let mut fitted = quantise_pyramid(
        pyr,
        opts,
        TextureInfo {
            title: opts.title.clone().or_else(|| cap.title().map(str::to_string)),
            lights: cap.lights().to_vec(),
            value_space: opts.space_for(cap.sample_kind()),
            report: Some(report.clone()),
            imported_from: None,
        },
    )?;
    if let Some(level0) = result.normals {
        attach_normals(&mut fitted, level0)?;
    }
    clock.lap("pyramid");
    tracing::debug!(
        seconds = started.elapsed().as_secs_f64(),
        "pyramid built and quantised"
    );
    Ok((fitted, report))
}

impl FitOptions {
    /// EXR input is linear whatever was asked.
    fn space_for(&self, kind: SampleKind) -> ValueSpace {
        match kind {
            SampleKind::F32 => ValueSpace::Linear,
            _ => self.space,
        }
    }
}

/// What the manifest says about a texture besides its maps.
pub struct TextureInfo {
    pub title: Option<String>,
    pub lights: Vec<crate::model::LightDir>,
    pub value_space: ValueSpace,
    /// The fit's report; None for an imported texture.
    pub report: Option<FitReport>,
    /// What an imported texture was read from (`ptm:PTM_FORMAT_…`); None for a fit.
    pub imported_from: Option<String>,
}

/// Quantises every level with one set of per-plane parameters (covering all
/// levels, so an engine needs one scale/bias per plane) and builds the manifest.
pub fn quantise_pyramid(
    pyr: pyramid::Pyramid,
    opts: &FitOptions,
    info: TextureInfo,
) -> Result<FittedTexture, PipelineError> {
    let quant = pyr.quant_params(opts.bits);
    let levels = pyr.quantise(opts.bits);
    let level0 = &levels[0];
    let manifest = archive::build_manifest(archive::manifest::ManifestInput {
        width: level0.width,
        height: level0.height,
        tile_size: opts.tile_size,
        border: opts.border,
        value_space: info.value_space,
        quant,
        residual: pyr.residual_quant(opts.bits),
        lights: info.lights.clone(),
        fit: info.report.clone(),
        title: info.title.clone(),
        source_sha256: opts.source_sha256.clone(),
        mip_filter: opts.mip_filter,
    })?;
    let mut manifest = manifest;
    manifest.imported_from = info.imported_from;
    Ok(FittedTexture {
        manifest,
        levels,
        residual: pyr.residual,
        normals: Vec::new(),
        report: info.report,
        float_levels: match opts.storage {
            Storage::Budget(_) => pyr.levels,
            Storage::Lossless => Vec::new(),
        },
    })
}

pub use crate::relit::{output_size, resample};

/// What part of which level a relight request reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LevelPick {
    pub level: u32,
    /// The region in texels of that level.
    pub region: Region,
}

/// Picks the level for `relume relight`'s options with the one planner
/// ([`crate::relit::plan`]): an explicit `level`, else the coarsest level
/// whose copy of the region is at least `width` × `height` texels (a missing
/// side keeps the region's aspect), else level 0.
pub fn pick_level(
    manifest: &Manifest,
    region0: Option<Region>,
    level: Option<u32>,
    width: Option<u32>,
    height: Option<u32>,
) -> Result<LevelPick, RelitError> {
    let size = SizeRequest::from_options(level, width, height)?;
    let plan = crate::relit::plan(manifest, region0, size, &RelightLimits::none())?;
    Ok(LevelPick {
        level: plan.level,
        region: plan.source,
    })
}

/// Relights a region of an archive from a range source: reads only the tiles
/// under the region of the picked level, at that region's size.
pub fn relight_archive(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    pick: LevelPick,
    light: &crate::model::LightDir,
    k: f32,
) -> Result<RelitImage, RelitError> {
    let plan = RelightPlan {
        level: pick.level,
        source: pick.region,
        width: pick.region.w,
        height: pick.region.h,
    };
    crate::relit::render(index, src, &plan, light, k)
}

/// CPU time by stage of the fits this process ran, for `relume fit --stats`
/// and `relume bench fit`: nanoseconds from the kernel's per-thread
/// accounting (`/proc/.../schedstat`, Linux; nothing is counted elsewhere).
pub mod stage_cpu {
    use std::sync::atomic::{AtomicU64, Ordering};

    /// The stages, in the order they run (`write` is the tiles' compression
    /// and the archive's writing, one step of the archive writer).
    pub const STAGES: [&str; 6] = ["decode", "accumulate", "solve", "normals", "pyramid", "write"];
    static NS: [AtomicU64; 6] = [const { AtomicU64::new(0) }; 6];

    /// Adds `ns` to `stage` (a name of [`STAGES`]; others are ignored).
    pub fn add(stage: &str, ns: u64) {
        if let Some(i) = STAGES.iter().position(|s| *s == stage) {
            NS[i].fetch_add(ns, Ordering::Relaxed);
        }
    }

    /// Seconds per stage so far.
    pub fn seconds() -> Vec<(&'static str, f64)> {
        STAGES
            .iter()
            .zip(&NS)
            .map(|(s, n)| (*s, n.load(Ordering::Relaxed) as f64 / 1e9))
            .collect()
    }

    fn schedstat_ns(path: &str) -> u64 {
        std::fs::read_to_string(path)
            .ok()
            .and_then(|t| t.split_whitespace().next()?.parse().ok())
            .unwrap_or(0)
    }

    /// CPU time of the calling thread.
    pub fn thread_ns() -> u64 {
        schedstat_ns("/proc/thread-self/schedstat")
    }

    /// CPU time of every thread of the process.
    pub fn process_ns() -> u64 {
        let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
            return 0;
        };
        tasks
            .flatten()
            .map(|t| schedstat_ns(&format!("{}/schedstat", t.path().display())))
            .sum()
    }

    /// Counts the process's CPU time since the last call (or since `new`)
    /// against a stage.
    pub struct Clock(u64);

    impl Clock {
        pub fn new() -> Clock {
            Clock(process_ns())
        }

        pub fn lap(&mut self, stage: &str) {
            let now = process_ns();
            add(stage, now.saturating_sub(self.0));
            self.0 = now;
        }
    }

    impl Default for Clock {
        fn default() -> Self {
            Clock::new()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(w: u32, h: u32) -> Manifest {
        let maps = crate::model::FloatMaps::zeros(w, h);
        let pyr = pyramid::build(&maps, &[], pyramid::MipFilter::Refactor);
        archive::build_manifest(archive::manifest::ManifestInput {
            width: w,
            height: h,
            tile_size: 32,
            border: 1,
            value_space: ValueSpace::Encoded,
            quant: pyr.quant_params(crate::model::Bits::B8),
            residual: None,
            lights: vec![crate::model::LightDir::new(0.0, 0.0, 1.0).unwrap()],
            fit: None,
            title: None,
            source_sha256: None,
            mip_filter: pyramid::MipFilter::Refactor,
        })
        .unwrap()
    }

    #[test]
    fn a_missing_side_keeps_the_region_aspect_for_size_and_level() {
        let m = manifest(64, 64);
        let tall = Region {
            x: 0,
            y: 0,
            w: 3,
            h: 64,
        };
        // width 2 implies height round(2·64/3) = 43: level 1 (2×32) is too short
        assert_eq!(output_size(tall, Some(2), None), Some((2, 43)));
        let pick = pick_level(&m, Some(tall), None, Some(2), None).unwrap();
        assert_eq!((pick.level, pick.region), (0, tall));
        // height 16 implies width round(16·3/64) = 1: level 2 (1×16) is the coarsest
        assert_eq!(output_size(tall, None, Some(16)), Some((1, 16)));
        let pick = pick_level(&m, Some(tall), None, None, Some(16)).unwrap();
        assert_eq!(
            (pick.level, pick.region),
            (
                2,
                Region {
                    x: 0,
                    y: 0,
                    w: 1,
                    h: 16
                }
            )
        );
        // the whole texture at 16 wide: level 2 exactly
        let pick = pick_level(&m, None, None, Some(16), None).unwrap();
        assert_eq!((pick.level, pick.region.w, pick.region.h), (2, 16, 16));
        assert_eq!(output_size(tall, None, None), None);
    }
}
