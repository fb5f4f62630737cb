//! `relume fit`: fit a capture into a texture archive.

use super::*;

#[derive(clap::Args)]
pub(super) struct FitArgs {
    /// Capture directory or archive.
    capture: PathBuf,
    /// Texture archive to write.
    #[arg(short, long)]
    output: PathBuf,
    /// Bits per stored value: 8 or 16, for --lossless and --per-tile (and
    /// the stored normals); an error budget picks 8 or 16 per tile and group.
    #[arg(long, default_value_t = 8)]
    bits: u32,
    /// Colour map: auto (ambient if the capture has a photo), ambient, fit.
    #[arg(long, default_value = "auto")]
    color: ColorMode,
    /// Decode sRGB to linear before fitting.
    #[arg(long)]
    linear: bool,
    /// Print the fit report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Tile size in texels.
    #[arg(long, default_value_t = 256)]
    tile: u32,
    /// Tile border in texels.
    #[arg(long, default_value_t = 1)]
    border: u32,
    /// Relative tolerance below which singular values of the light matrix are dropped.
    #[arg(long, default_value_t = relume::model::DEFAULT_RCOND)]
    rcond: f64,
    /// Mip filter: refactor (colour × luminance re-fitted per level) or naive.
    #[arg(long, default_value = "refactor")]
    mip: MipFilter,
    /// Highlight RTI (a capture without .lp): a sphere in the frame as X,Y,R
    /// pixels; repeat for more spheres. Without it the spheres are found.
    #[arg(long)]
    sphere: Vec<relume::capture::sphere::Circle>,
    /// Highlight RTI: the camera's horizontal field of view in degrees
    /// (default: an orthographic camera, docs/CAPTURES.md).
    #[arg(long)]
    fov: Option<f64>,
    /// Highlight RTI: keep the spheres' pixels in the texture (default: black).
    #[arg(long)]
    keep_sphere: bool,
    /// Do not estimate and store the capture's normals (photometric stereo;
    /// stored by default when the lights span three directions).
    #[arg(long)]
    no_normals: bool,
    /// Write a version-2 archive (every tile quantised on its own at --bits,
    /// docs/FORMAT.md §5.2) through the streamed fit: tiles are cut and
    /// compressed as their rows are solved, no whole-image map is held.
    #[arg(long, conflicts_with_all = ["max_error", "lossless"])]
    per_tile: bool,
    #[command(flatten)]
    storage: StorageArgs,
    /// Print wall time and peak RSS as JSON on stdout (for benchmarks).
    #[arg(long, hide = true)]
    stats: bool,
    /// The model: ptm (the paper's biquadratic, default), lrgb, twolobe or
    /// rgb (one rung of the model ladder with its hsh16 basis for every
    /// tile) or auto (a rung per tile by cross-validation). Any but ptm
    /// writes a version-3 ladder archive (docs/FORMAT.md §9) with border 0,
    /// holding every photo in memory.
    #[arg(long, default_value = "ptm")]
    model: String,
}

pub(super) fn fit(a: FitArgs) -> Result<()> {
    let opts = FitOptions {
        bits: Bits::from_u32(a.bits)?,
        color: a.color,
        space: if a.linear {
            ValueSpace::Linear
        } else {
            ValueSpace::Encoded
        },
        tile_size: a.tile,
        border: a.border,
        rcond: a.rcond,
        mip_filter: a.mip,
        spheres: relume::capture::sphere::SphereOptions {
            circles: a.sphere.clone(),
            fov_deg: a.fov,
            keep_pixels: a.keep_sphere,
        },
        normals: !a.no_normals,
        storage: a.storage.choice()?,
        per_tile: a.per_tile,
        ..FitOptions::default()
    };
    if a.tile < 16 || a.tile > 4096 {
        bail!("--tile {} is outside 16..4096", a.tile);
    }
    let Some(model) = pipeline::ladder::ModelChoice::parse(&a.model) else {
        bail!("--model {} is not ptm, lrgb, twolobe, rgb or auto", a.model);
    };
    if model != pipeline::ladder::ModelChoice::Ptm {
        return fit_ladder(&a, &opts, model);
    }
    let started = std::time::Instant::now();
    let progress = BarProgress::new();
    let (manifest, report, storage) = write_atomically(&a.output, |file| {
        let mut out = std::io::BufWriter::new(file);
        let r = if opts.per_tile {
            let ranges = relume::archive::TileRanges::uniform(opts.bits);
            pipeline::fit_to_archive_streamed(&a.capture, &opts, &ranges, &progress, &mut out)
                .map(|(manifest, report)| (manifest, report, None))
        } else {
            pipeline::fit_to_archive_report(&a.capture, &opts, &progress, &mut out)
        }
        .with_context(|| format!("fitting {}", a.capture.display()))?;
        use std::io::Write;
        out.flush()?;
        Ok(r)
    })?;
    drop(progress);
    if a.stats {
        let cpu: serde_json::Map<String, serde_json::Value> = pipeline::stage_cpu::seconds()
            .into_iter()
            .map(|(stage, s)| (stage.to_string(), s.into()))
            .collect();
        let stats = serde_json::json!({
            "wall_s": started.elapsed().as_secs_f64(),
            "peak_rss_bytes": relume::bench::peak_rss_bytes(),
            "cpu_s": cpu,
        });
        println!("{stats}");
    } else if a.json {
        // the fit report as before; a budgeted archive adds its storage report
        let mut json = serde_json::to_value(&report)?;
        if let (Some(s), Some(obj)) = (&storage, json.as_object_mut()) {
            obj.insert("storage".into(), serde_json::to_value(s)?);
        }
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        let c = &report.conditioning;
        eprintln!(
            "fitted {}×{} from {} lights: rank {}/6, condition {:.3e}, training RMSE {:.3} ({}), colour {:?}",
            report.width,
            report.height,
            c.lights,
            c.rank,
            c.condition_number,
            report.training_rmse,
            if report.rmse_unit == 255.0 {
                "8-bit units"
            } else {
                "linear units"
            },
            report.color_mode
        );
        for w in &report.warnings {
            eprintln!("warning: {w}");
        }
        if report.black_texels > 0 {
            // not a warning: a black background is usual; they are counted, not solved
            eprintln!(
                "black texels: {} (below the noise floor in every photo: not solved, stored as zero)",
                report.black_texels
            );
        }
        eprintln!(
            "normals from the capture: {}",
            if manifest.has_normals() {
                "stored (plane group normal)"
            } else if a.no_normals {
                "not stored (--no-normals)"
            } else {
                "not stored (the lights do not span three directions)"
            }
        );
        if let Some(s) = &storage {
            eprintln!(
                "stored within --max-error {}: {:.4} bytes/texel (every level)",
                s.max_error.unwrap_or(f32::NAN),
                s.bytes_per_texel
            );
            for l in &s.levels {
                eprintln!(
                    "  level {}: {:.4} bytes/texel, added RMSE {:.4} (8-bit units, G-metric)",
                    l.level, l.bytes_per_texel, l.added_rmse
                );
            }
        }
        if let Some(d) = &report.light_detection {
            eprintln!(
                "lights from {}: {} of {} photos fitted (camera {})",
                d.source,
                d.photos.iter().filter(|p| p.light.is_some()).count(),
                d.photos.len(),
                d.camera
            );
        }
    }
    Ok(())
}

/// `relume fit --model lrgb|twolobe|rgb|auto`: a version-3 ladder archive.
fn fit_ladder(a: &FitArgs, opts: &pipeline::FitOptions, model: pipeline::ladder::ModelChoice) -> Result<()> {
    if a.per_tile {
        bail!(
            "--model {} writes a ladder archive (docs/FORMAT.md §9): --per-tile applies to --model ptm only",
            a.model
        );
    }
    let progress = BarProgress::new();
    let (_, report) = write_atomically(&a.output, |file| {
        pipeline::ladder::fit_ladder_to_file(&a.capture, opts, model, &progress, file)
            .with_context(|| format!("fitting {}", a.capture.display()))
    })?;
    drop(progress);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        eprintln!(
            "fitted the model ladder '{}' (basis {}) from {} lights in {:.2} s: {:.4} bytes/texel (every level)",
            report.model.choice, report.model.basis, report.lights, report.fit_seconds, report.bytes_per_texel
        );
        for l in &report.model.levels {
            eprintln!(
                "  level {}: tiles ptm {}, lrgb {}, twolobe {}, rgb {}",
                l.level, l.ptm, l.lrgb, l.twolobe, l.rgb
            );
        }
        if let (Some(e), Some(levels)) = (report.max_error, &report.storage) {
            eprintln!("stored within --max-error {e} (G-metric, 8-bit units, per tile and level):");
            for l in levels {
                eprintln!(
                    "  level {}: {} tile bytes, added RMSE {:.4} (largest tile {:.4}), {} of {} tiles transform-coded",
                    l.level, l.tile_bytes, l.added_rmse, l.max_tile_rmse, l.transform_tiles, l.tiles
                );
            }
        }
        for p in &report.left_out_photos {
            eprintln!("warning: {}", p.warning());
        }
        if a.no_normals {
            eprintln!("normals: not stored (a ladder archive stores none yet)");
        }
    }
    Ok(())
}

/// How the maps are stored: `--max-error E` or `--lossless` (neither: the
/// default); the same flags for `fit`, `import` and `from-normals`.
#[derive(clap::Args)]
pub(super) struct StorageArgs {
    /// Store within an error budget: the RMSE (8-bit units, per channel, over
    /// the hemisphere of lights above 10°) that storage may add to the relit
    /// image, per tile and level; default 1 (`pipeline::DEFAULT_STORAGE`).
    /// Writes a version-2 archive (per-tile planes dropped, constant or
    /// quantised; docs/FORMAT.md §5.3); `fit --model` other than ptm: the
    /// version-3 ladder archive's tiles within E (docs/FORMAT.md §9.5).
    #[arg(
        long,
        value_name = "E",
        conflicts_with = "lossless",
        allow_negative_numbers = true
    )]
    max_error: Option<f32>,
    /// Store as a version-1 archive with one quantisation at --bits (what
    /// relume wrote before the error budget became the default); `fit
    /// --model` other than ptm: each ladder tile's planes at --bits over the
    /// tile's range.
    #[arg(long)]
    lossless: bool,
}

impl StorageArgs {
    /// The storage the flags ask for.
    pub(super) fn choice(&self) -> Result<pipeline::Storage> {
        storage_choice(self.max_error, self.lossless)
    }
}

/// The storage `--max-error` and `--lossless` ask for (neither: the default).
fn storage_choice(max_error: Option<f32>, lossless: bool) -> Result<pipeline::Storage> {
    match (max_error, lossless) {
        (Some(_), true) => bail!("--max-error and --lossless exclude each other"),
        (Some(e), false) if !(e.is_finite() && e >= 0.0) => {
            bail!("--max-error {e} is not a finite number ≥ 0 (8-bit units)")
        }
        (Some(e), false) => Ok(pipeline::Storage::Budget(e)),
        (None, true) => Ok(pipeline::Storage::Lossless),
        (None, false) => Ok(pipeline::DEFAULT_STORAGE),
    }
}
