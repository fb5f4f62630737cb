//! `relume import`: an HP .ptm (every variant), a relight web-format
//! folder (type ptm, colorspace lrgb; its `normals.png`, when it has one,
//! stored as the texture's normals) or an RTIBuilder HSH `.rti` (resampled
//! into the biquadratic; its RMSE is printed and kept in the manifest's
//! `import_rmse`) as a texture archive (no fit report, no residual; the
//! manifest's `imported_from` names the source format). HSH sources (`.rti`,
//! a web folder of type hsh) are kept as they are with `--model rgb`: a
//! model-ladder archive whose level 0 is rung 4 in their HSH basis.

use super::*;

#[derive(clap::Args)]
pub(super) struct ImportArgs {
    /// An HP .ptm file, an HSH .rti file, or a relight web-format folder, image or Deep Zoom layout (or its info.json).
    input: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 8)]
    bits: u32,
    #[arg(long, default_value_t = 256)]
    tile: u32,
    #[command(flatten)]
    storage: super::fit::StorageArgs,
    /// What an HSH source (`.rti`, a web folder of type hsh) becomes: `ptm`
    /// resamples it into the paper's model (a texture every reader knows);
    /// `rgb` keeps it as it is, rung 4 of the model ladder in its HSH basis
    /// (a version-3 archive, docs/FORMAT.md §9; its coarser levels are the
    /// ptm rung). PTM sources are the paper's model already: `ptm` only.
    #[arg(long, default_value = "ptm", value_parser = ["ptm", "rgb"])]
    model: String,
}

pub(super) fn import(a: ImportArgs) -> Result<()> {
    let is_web = a.input.is_dir()
        || a.input
            .file_name()
            .is_some_and(|n| n.eq_ignore_ascii_case("info.json"));
    let is_rti = !is_web
        && (a.input.extension().is_some_and(|e| e.eq_ignore_ascii_case("rti")) || starts_like_rti(&a.input));
    if a.tile < 16 || a.tile > 4096 {
        bail!("--tile {} is outside 16..4096", a.tile);
    }
    let keep_hsh = a.model == "rgb";
    let web_hsh = is_web && {
        let (_, _, info) = relume::interchange::relight_web::read_info(&a.input)?;
        relume::interchange::relight_web::is_hsh(&info)
    };
    if keep_hsh && !(is_rti || web_hsh) {
        bail!(
            "--model rgb keeps an HSH source as it is; {} holds the paper's model (import it with --model ptm)",
            a.input.display()
        );
    }
    let opts = FitOptions {
        bits: Bits::from_u32(a.bits)?,
        tile_size: a.tile,
        storage: a.storage.choice()?,
        ..FitOptions::default()
    };
    let folder_title = |p: &Path| -> Option<String> {
        let folder = if p.is_dir() {
            p
        } else {
            p.parent().unwrap_or(Path::new(""))
        };
        folder.file_name().map(|s| s.to_string_lossy().into_owned())
    };
    if web_hsh || (is_rti && keep_hsh) {
        let (texels, title) = if web_hsh {
            let texels = relume::interchange::relight_web::read_hsh_folder(&a.input)?;
            (texels, folder_title(&a.input))
        } else {
            let texels = relume::interchange::rti::read_file_coefficients(&a.input)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            (
                texels,
                a.input.file_stem().map(|s| s.to_string_lossy().into_owned()),
            )
        };
        if keep_hsh {
            return import_hsh_ladder(texels, &opts, title, &a.output);
        }
        // a web folder's HSH in the paper's model: its rung-1 fall-back
        let (maps, rmse) = pipeline::ladder::hsh_as_ptm(&texels)?;
        eprintln!(
            "HSH of order 3 as the paper's model (its rung-1 fall-back over the hemisphere above 10°): RMSE {rmse:.3} (8-bit units); --model rgb keeps it as it is"
        );
        return write_imported_in(
            maps,
            &opts,
            title,
            texels.origin,
            Some(rmse),
            ValueSpace::Encoded,
            None,
            &a.output,
        );
    }
    // the resampling RMSE of an .rti, for the manifest's `import_rmse`
    let mut import_rmse = None;
    // normals that come with the source (a web folder's normals.png)
    let mut normals = None;
    // (maps, the source format for the manifest's `imported_from`, a title)
    let (maps, origin, title) = if is_rti {
        // its message already names the file and the problem; `{:#}` would
        // print the source a second time
        let hsh = relume::interchange::rti::read_file(&a.input).map_err(|e| anyhow::anyhow!("{e}"))?;
        eprintln!(
            "resampled HSH ({} terms) to the biquadratic over {} lights above {}° elevation: RMSE {:.3} (8-bit units)",
            hsh.terms,
            relume::interchange::rti::RESAMPLE_LIGHTS,
            relume::interchange::rti::MIN_ELEVATION_DEG,
            hsh.rmse_8bit
        );
        import_rmse = Some(hsh.rmse_8bit);
        let title = a.input.file_stem().map(|s| s.to_string_lossy().into_owned());
        let origin = hsh.origin();
        (hsh.maps, origin, title)
    } else if is_web {
        let (maps, web_normals) = relume::interchange::relight_web::read_folder_with_normals(&a.input)?;
        if web_normals.is_some() {
            eprintln!(
                "{}: stored as the texture's normals",
                relume::interchange::relight_web::NORMALS_FILE
            );
        }
        normals = web_normals;
        let title = folder_title(&a.input);
        (maps, "relight:ptm/lrgb".to_string(), title)
    } else {
        let bytes = std::fs::read(&a.input).with_context(|| format!("cannot read {}", a.input.display()))?;
        let maps = relume::interchange::ptm::read(&bytes)
            .with_context(|| format!("reading {}", a.input.display()))?;
        let title = a.input.file_stem().map(|s| s.to_string_lossy().into_owned());
        (maps, pipeline::ptm_origin(&bytes)?, title)
    };
    let normals = normals.map(|n| imported_normals(maps.width, maps.height, n));
    write_imported_in(
        maps,
        &opts,
        title,
        origin,
        import_rmse,
        ValueSpace::Encoded,
        normals,
        &a.output,
    )
}

/// An HSH source kept as it is: a version-3 archive whose level 0 is rung
/// 4 in its HSH basis (`pipeline::ladder::import_hsh`).
fn import_hsh_ladder(
    texels: relume::interchange::HshTexels,
    opts: &FitOptions,
    title: Option<String>,
    output: &Path,
) -> Result<()> {
    let (origin, basis) = (texels.origin.clone(), texels.basis);
    let (_, report) = write_atomically(output, |file| {
        pipeline::ladder::import_hsh(texels, opts, title, &pipeline::NoProgress, file)
            .with_context(|| format!("importing {origin}"))
    })?;
    eprintln!(
        "kept {origin} as it is (rung 4, basis {}): {:.4} bytes/texel (every level); the coarser levels' rung-1 fall-back adds RMSE {:.3} (8-bit units)",
        basis.name(),
        report.archive.bytes_per_texel,
        report.mip_fallback_rmse
    );
    if let (Some(e), Some(levels)) = (report.archive.max_error, &report.archive.storage) {
        let added = levels.first().map_or(0.0, |l| l.added_rmse);
        eprintln!("stored within --max-error {e}: level 0 adds RMSE {added:.4} (G-metric, 8-bit units)");
    }
    eprintln!("wrote {}", output.display());
    Ok(())
}

/// Imported unit normals as the archive's normal group: z made ≥ 0 (the
/// archive stores nx, ny and rebuilds z ≥ 0), confidence 1 (no stereo
/// behind them to grade), no albedo.
fn imported_normals(width: u32, height: u32, normals: Vec<[f32; 3]>) -> relume::model::CaptureNormals {
    let n = normals.len();
    relume::model::CaptureNormals {
        width,
        height,
        normals: normals.into_iter().map(|v| [v[0], v[1], v[2].abs()]).collect(),
        albedo: vec![0.0; n],
        confidence: vec![1.0; n],
        fallbacks: 0,
    }
}

/// Writes imported maps (no fit: no residual, no report) whose values live
/// in `value_space` as a texture at `output`, recording what they came from,
/// with the level-0 `normals` stored when given; shared by `import` and
/// `from-normals`.
#[allow(clippy::too_many_arguments)]
pub(super) fn write_imported_in(
    maps: relume::model::FloatMaps,
    opts: &FitOptions,
    title: Option<String>,
    origin: String,
    import_rmse: Option<f64>,
    value_space: ValueSpace,
    normals: Option<relume::model::CaptureNormals>,
    output: &Path,
) -> Result<()> {
    let mut fitted = pipeline::maps_to_texture(
        maps,
        opts,
        pipeline::TextureInfo {
            title,
            lights: vec![],
            value_space,
            report: None,
            imported_from: Some(origin),
        },
    )?;
    fitted.manifest.import_rmse = import_rmse;
    if let Some(level0) = normals {
        pipeline::attach_normals(&mut fitted, level0)?;
    }
    write_atomically(output, |f| {
        let mut out = std::io::BufWriter::new(f);
        pipeline::write_texture(&fitted, opts, &mut out)?;
        use std::io::Write;
        out.flush()?;
        Ok(())
    })?;
    eprintln!("wrote {}", output.display());
    Ok(())
}

/// True when the file starts with `#HSH` (RTIBuilder's first comment), for
/// `.rti` files under another name.
fn starts_like_rti(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 4];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|_| relume::interchange::rti::has_rti_magic(&head))
}
