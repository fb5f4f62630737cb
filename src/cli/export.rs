//! `relume export`: a texture as HP .ptm, multi-channel EXR, PNG maps or KTX2.

use super::*;

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum ExportFormat {
    Ptm,
    Exr,
    Png,
    Ktx2,
}

#[derive(clap::Args)]
pub(super) struct ExportArgs {
    texture: PathBuf,
    #[arg(long, value_enum)]
    format: ExportFormat,
    #[arg(long, default_value_t = 0)]
    level: u32,
    /// Output file (.ptm, .exr, .ktx2) or folder (png). ktx2 writes --level and every coarser level.
    #[arg(short, long)]
    output: PathBuf,
}

pub(super) fn export(a: ExportArgs) -> Result<()> {
    let (index, file) = open_texture(&a.texture)?;
    let m = &index.manifest;
    let info = m
        .levels
        .get(a.level as usize)
        .with_context(|| format!("level {} is outside 0..{}", a.level, m.levels.len()))?;
    let maps = archive::read_region(&index, &file, a.level, Region::full(info.width, info.height))?;
    match a.format {
        ExportFormat::Ptm => {
            let bytes = relume::interchange::ptm::write_lrgb(&maps.dequantise())?;
            write_atomically(&a.output, |f| {
                use std::io::Write;
                f.write_all(&bytes)?;
                Ok(())
            })?;
        }
        ExportFormat::Exr => relume::interchange::exr_maps::write_exr(&maps.dequantise(), &a.output)?,
        ExportFormat::Png => relume::interchange::png_maps::write_png_maps(&maps, &a.output)?,
        ExportFormat::Ktx2 => export_ktx2(&index, &file, a.level, maps, &a.output)?,
    }
    eprintln!("wrote {}", a.output.display());
    Ok(())
}

/// Every stored level from `level` down to 1×1, as read (not re-filtered), to one KTX2 file.
fn export_ktx2(
    index: &archive::ArchiveIndex,
    file: &std::fs::File,
    level: u32,
    first: relume::model::QuantMaps,
    output: &Path,
) -> Result<()> {
    use relume::interchange::ktx2;
    ktx2::require_8_bit(first.params.bits, output)?;
    let mut levels = vec![first];
    for info in &index.manifest.levels[level as usize + 1..] {
        levels.push(archive::read_region(
            index,
            file,
            info.level,
            Region::full(info.width, info.height),
        )?);
    }
    ktx2::write_ktx2(
        &levels,
        index.manifest.value_space,
        ktx2::DEFAULT_ZSTD_LEVEL,
        output,
    )?;
    Ok(())
}
