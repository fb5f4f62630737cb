//! `relume export`: a texture as HP .ptm, multi-channel EXR, PNG maps, KTX2
//! (engines), a relight web-format folder (OpenLIME) or a tangent-space
//! normal map (docs/CONVENTIONS.md, "Normals").

use super::*;

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum ExportFormat {
    Ptm,
    Exr,
    Png,
    /// relight's web format: info.json + plane_0..2.jpg, or with --layout deepzoom plane_N.dzi + plane_N_files/ (OpenLIME's `rti` layer); normals.png when the texture stores normals. A model-ladder texture: type "hsh", 27 planes in plane_0..8.
    Relight,
    Ktx2,
    /// Tangent-space normals as an 8-bit RGB PNG (OpenGL, +Y up, n = 2·rgb − 1): the capture's stored normals, else from the coefficients.
    Normals,
}

#[derive(clap::Args)]
pub(super) struct ExportArgs {
    texture: PathBuf,
    #[arg(long, value_enum)]
    format: ExportFormat,
    #[arg(long, default_value_t = 0)]
    level: u32,
    /// Output file (.ptm, .exr, .ktx2, normals: .png) or folder (png, relight: a new or empty one). ktx2 writes --level and every coarser level.
    #[arg(short, long)]
    output: PathBuf,
    /// JPEG quality of the relight format's planes (1..=100).
    #[arg(long, default_value_t = 95, value_parser = clap::value_parser!(u8).range(1..=100))]
    quality: u8,
    /// Layout of the relight format's planes: one image each, or Deep Zoom tiles (relume's tile side and border as TileSize and Overlap, --level and every coarser level).
    #[arg(long, value_enum, default_value_t = WebLayout::Image)]
    layout: WebLayout,
}

#[derive(Copy, Clone, PartialEq, Eq, ValueEnum)]
pub(super) enum WebLayout {
    /// plane_N.jpg
    Image,
    /// plane_N.dzi + plane_N_files/{level}/{x}_{y}.jpg (OpenLIME layout `deepzoom1px`)
    Deepzoom,
}

pub(super) fn export(a: ExportArgs) -> Result<()> {
    let (index, file) = open_texture(&a.texture)?;
    let m = &index.manifest;
    if m.is_ladder() && matches!(a.format, ExportFormat::Relight) {
        return export_ladder_web(&index, &file, &a);
    }
    let info = m
        .levels
        .get(a.level as usize)
        .with_context(|| format!("level {} is outside 0..{}", a.level, m.levels.len()))?;
    // version 2 in the Deep Zoom layout: tile by tile from the stored tiles,
    // no level read first
    if matches!((a.format, a.layout), (ExportFormat::Relight, WebLayout::Deepzoom))
        && m.per_tile_quantisation()
    {
        if let Some(params) = m.single_quant()? {
            return export_deepzoom_from_tiles(&index, &file, &a, info, params);
        }
    }
    let region = Region::full(info.width, info.height);
    // version 2: the values as its tiles decode them, each with its own
    // quantisation; the float formats take them as they are, the others
    // quantise them again (`read_region` at the manifest's depth); a
    // model-ladder texture: its rung-1 fall-back (docs/INTERCHANGE.md)
    let (maps, mut values) = if m.is_ladder() {
        let (values, report) = archive::read_level_as_ptm(&index, &file, a.level)?;
        eprintln!("{}", fallback_note(&report, a.level, a.format));
        (values.quantise(m.bit_depth()?), Some(values))
    } else if m.per_tile_quantisation() {
        let values = archive::read_values(&index, &file, a.level, region)?;
        (values.quantise(m.bit_depth()?), Some(values))
    } else {
        (archive::read_region(&index, &file, a.level, region)?, None)
    };
    // the float values, for one format (version 1: the codes dequantised)
    let mut floats = |maps: &relume::model::QuantMaps| values.take().unwrap_or_else(|| maps.dequantise());
    match a.format {
        ExportFormat::Ptm => {
            let bytes = relume::interchange::ptm::write_lrgb(&floats(&maps))?;
            write_atomically(&a.output, |f| {
                use std::io::Write;
                f.write_all(&bytes)?;
                Ok(())
            })?;
        }
        ExportFormat::Exr => relume::interchange::exr_maps::write_exr(&floats(&maps), &a.output)?,
        ExportFormat::Png => relume::interchange::png_maps::write_png_maps(&maps, &a.output)?,
        ExportFormat::Relight => {
            let normals = web_normals(&index, &file, &a, info)?;
            match a.layout {
                WebLayout::Image => relume::interchange::relight_web::write_folder(
                    &floats(&maps),
                    normals.as_deref(),
                    a.quality,
                    &m.lights,
                    &a.output,
                )?,
                WebLayout::Deepzoom => {
                    let levels = levels_from(&index, &file, a.level, maps, None)?;
                    relume::interchange::relight_web::write_deepzoom_folder(
                        &levels,
                        normals.as_deref(),
                        m.tile_size,
                        m.border,
                        a.quality,
                        &m.lights,
                        &a.output,
                    )?
                }
            }
        }
        ExportFormat::Ktx2 => export_ktx2(&index, &file, a.level, maps, values.take(), &a.output)?,
        ExportFormat::Normals => {
            use relume::model::normals;
            let (rgb, report) = if m.has_normals() {
                let stored =
                    archive::read_normals(&index, &file, a.level, Region::full(info.width, info.height))?;
                let rgb: Vec<u8> = stored
                    .normals
                    .iter()
                    .flat_map(|&n| normals::encode_normal_rgb8(n))
                    .collect();
                (
                    rgb,
                    "normals from the capture (photometric stereo, stored)".to_string(),
                )
            } else {
                let map = normals::normals_of_quant(&maps);
                let report = format!(
                    "normals from the coefficients: {} of {} texels fell back to the linear terms (no concave maximum on the unit disc)",
                    map.fallbacks,
                    map.normals.len()
                );
                (normals::normals_rgb8(&map), report)
            };
            let png = image_out::encode_rgb8(&rgb, info.width, info.height, OutputFormat::Png8)?;
            write_atomically(&a.output, |f| {
                use std::io::Write;
                f.write_all(&png)?;
                Ok(())
            })?;
            eprintln!("{report}");
        }
    }
    eprintln!("wrote {}", a.output.display());
    Ok(())
}

/// The relight web format's refusal of a linear-light texture, and the
/// capture's stored normals of level `a.level` as relight-cli's normals.png.
fn web_normals(
    index: &archive::ArchiveIndex,
    file: &std::fs::File,
    a: &ExportArgs,
    info: &relume::archive::LevelInfo,
) -> Result<Option<Vec<[f32; 3]>>> {
    let m = &index.manifest;
    if m.value_space == ValueSpace::Linear {
        bail!(
            "{} was fitted in linear light; the web format's viewers relight \
             the stored values as they are, without encoding: export it as --format exr",
            a.texture.display()
        );
    }
    if !m.has_normals() {
        return Ok(None);
    }
    let stored = archive::read_normals(index, file, a.level, Region::full(info.width, info.height))?;
    eprintln!(
        "{}: the stored normals",
        relume::interchange::relight_web::NORMALS_FILE
    );
    Ok(Some(stored.normals))
}

/// The Deep Zoom layout of a version-2 texture with the storage summary's
/// one range per plane `params`: each Deep Zoom tile from its stored tile,
/// border as the overlap, what the server's live folder serves.
fn export_deepzoom_from_tiles(
    index: &archive::ArchiveIndex,
    file: &std::fs::File,
    a: &ExportArgs,
    info: &relume::archive::LevelInfo,
    params: relume::model::QuantParams,
) -> Result<()> {
    let m = &index.manifest;
    let normals = web_normals(index, file, a, info)?;
    let dz = relume::interchange::relight_web::DeepZoom::new(info.width, info.height, m.tile_size, m.border)?;
    let top = dz.top_level();
    relume::interchange::relight_web::write_deepzoom_folder_tiles(
        &dz,
        &params,
        normals.as_deref(),
        a.quality,
        &m.lights,
        &a.output,
        |dz_level, x, y| {
            let stored = a.level + (top - dz_level);
            let source = |e: archive::ArchiveError| {
                relume::interchange::relight_web::RelightWebError::Source(e.to_string())
            };
            let payload = archive::read_tile(index, file, stored, x, y).map_err(source)?;
            let (_, tile) = archive::decode_checked(
                index,
                &payload,
                stored,
                x,
                y,
                relume::codec::tile::GroupSet::RELIGHT,
            )
            .map_err(source)?;
            Ok(archive::tile_values(&tile, &params)
                .map_err(source)?
                .quantise_with(params)
                .dequantise())
        },
    )?;
    Ok(())
}

/// Every stored level from `level` down to 1×1, as read (not re-filtered), to
/// one KTX2 file; `first_values`: level `level`'s values when already read.
fn export_ktx2(
    index: &archive::ArchiveIndex,
    file: &std::fs::File,
    level: u32,
    first: relume::model::QuantMaps,
    first_values: Option<relume::model::FloatMaps>,
    output: &Path,
) -> Result<()> {
    use relume::interchange::ktx2;
    // version 2 (tiles up to 16 bits each): the values at 8 bits over the
    // texture's one range per plane, KTX2's depth
    let first = if index.manifest.per_tile_quantisation() || index.manifest.is_ladder() {
        relume::model::QuantMaps {
            params: relume::model::QuantParams {
                bits: relume::model::Bits::B8,
                ..first.params
            },
            ..first
        }
    } else {
        first
    };
    ktx2::require_8_bit(first.params.bits, output)?;
    let levels = levels_from(index, file, level, first, first_values)?;
    // the capture's stored normals ride along in layer 2 (docs/ENGINE.md §3)
    let normals = match index.manifest.normal_quant() {
        // version 2: each tile quantises its normals on its own; the stored
        // values at 8 bits over nx, ny ∈ [−1, 1] and conf ∈ [0, 1]
        Some(_) if index.manifest.per_tile_quantisation() => {
            let quant = [(-1.0, 1.0), (-1.0, 1.0), (0.0, 1.0)]
                .map(|(lo, hi)| relume::model::PlaneQuant::for_range(lo, hi, relume::model::Bits::B8));
            let levels = levels
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    let n = archive::read_normals(
                        index,
                        file,
                        level + i as u32,
                        Region::full(m.width, m.height),
                    )?;
                    Ok(n.normals
                        .iter()
                        .zip(&n.confidence)
                        .flat_map(|(v, &c)| {
                            [v[0], v[1], c]
                                .into_iter()
                                .zip(quant)
                                .map(|(x, q)| q.encode(x, relume::model::Bits::B8))
                        })
                        .collect())
                })
                .collect::<Result<_, archive::ArchiveError>>()?;
            Some(ktx2::KtxNormals { levels, quant })
        }
        Some(quant) => Some(ktx2::KtxNormals {
            levels: levels
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    archive::read_normal_codes(index, file, level + i as u32, Region::full(m.width, m.height))
                })
                .collect::<Result<_, _>>()?,
            quant,
        }),
        None => None,
    };
    ktx2::write_ktx2(
        &levels,
        normals.as_ref(),
        index.manifest.value_space,
        ktx2::DEFAULT_ZSTD_LEVEL,
        output,
    )?;
    Ok(())
}

/// What `--format` says of a model-ladder texture read through the rung-1
/// fall-back, with the error the fall-back adds.
fn fallback_note(
    report: &relume::model::ladder::project::ProjectionReport,
    level: u32,
    f: ExportFormat,
) -> String {
    format!(
        "--format {} stores the paper's model (rung 1) only: every tile of this model-ladder texture \
         is projected onto it (docs/INTERCHANGE.md, the rung-1 fall-back), adding RMSE {:.2} (worst \
         texel {:.2}) in 8-bit units over lights of elevation >= 10 deg on the {} texels of level {level}",
        format_name(f),
        report.rmse(),
        report.worst_rmse,
        report.texels
    )
}

/// A model-ladder texture in the web format: `type: "hsh"`, per-channel HSH
/// of order 3, every tile projected onto it (docs/INTERCHANGE.md), with the
/// error the projection leaves printed.
fn export_ladder_web(index: &archive::ArchiveIndex, file: &std::fs::File, a: &ExportArgs) -> Result<()> {
    let m = &index.manifest;
    if m.value_space == ValueSpace::Linear {
        bail!(
            "{} was fitted in linear light; the web format's viewers relight \
             the stored values as they are, without encoding",
            a.texture.display()
        );
    }
    m.level(a.level)
        .with_context(|| format!("level {} is outside 0..{}", a.level, m.levels.len()))?;
    let report = relume::interchange::relight_hsh::write_folder(
        index,
        file,
        a.level,
        a.quality,
        a.layout == WebLayout::Deepzoom,
        &a.output,
    )?;
    eprintln!(
        "type \"hsh\" (HSH order 3 per channel, 27 planes): every tile projected onto it; \
         the projection adds RMSE {:.2} (worst texel {:.2}) in 8-bit units over lights of \
         elevation >= 10 deg, on the {} texels of level {}, before JPEG q{}",
        report.rmse(),
        report.worst_rmse,
        report.texels,
        a.level,
        a.quality
    );
    Ok(())
}

/// `first` (the maps of `level`) and every coarser stored level, as read
/// (not re-filtered); `first_values`: a ladder texture's level `level`
/// through the fall-back, when already read.
fn levels_from(
    index: &archive::ArchiveIndex,
    file: &std::fs::File,
    level: u32,
    first: relume::model::QuantMaps,
    first_values: Option<relume::model::FloatMaps>,
) -> Result<Vec<relume::model::QuantMaps>> {
    if index.manifest.is_ladder() {
        // the rung-1 fall-back of every level, quantised with one range per
        // plane over all of them, as version 2's below
        let mut values: Vec<_> = first_values.into_iter().collect();
        for info in &index.manifest.levels[level as usize + values.len()..] {
            values.push(archive::read_level_as_ptm(index, file, info.level)?.0);
        }
        let params =
            relume::model::QuantParams::fit(values.iter().map(|v| v.coef.as_slice()), first.params.bits);
        return Ok(values.iter().map(|v| v.quantise_with(params)).collect());
    }
    if index.manifest.per_tile_quantisation() {
        // version 2: every tile has its own ranges; these formats want one
        // per plane over all levels, so dequantise and quantise again with
        // the manifest's (docs/FORMAT.md §5.5; the server's, so the live
        // relight web format is the same), else fitted to the values read
        let values = index.manifest.levels[level as usize..]
            .iter()
            .map(|info| archive::read_values(index, file, info.level, Region::full(info.width, info.height)))
            .collect::<Result<Vec<_>, _>>()?;
        let bits = first.params.bits;
        let params = index.manifest.single_quant_at(bits).unwrap_or_else(|| {
            relume::model::QuantParams::fit(values.iter().map(|v| v.coef.as_slice()), bits)
        });
        return Ok(values.iter().map(|v| v.quantise_with(params)).collect());
    }
    let mut levels = vec![first];
    for info in &index.manifest.levels[level as usize + 1..] {
        levels.push(archive::read_region(
            index,
            file,
            info.level,
            Region::full(info.width, info.height),
        )?);
    }
    Ok(levels)
}

/// The `--format` value, for messages.
fn format_name(f: ExportFormat) -> &'static str {
    match f {
        ExportFormat::Ptm => "ptm",
        ExportFormat::Exr => "exr",
        ExportFormat::Png => "png",
        ExportFormat::Relight => "relight",
        ExportFormat::Ktx2 => "ktx2",
        ExportFormat::Normals => "normals",
    }
}
