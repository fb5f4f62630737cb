//! `relume export`: a texture as HP .ptm, multi-channel EXR or PNG maps.

use super::*;

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum ExportFormat {
    Ptm,
    Exr,
    Png,
}

#[derive(clap::Args)]
pub(super) struct ExportArgs {
    texture: PathBuf,
    #[arg(long, value_enum)]
    format: ExportFormat,
    #[arg(long, default_value_t = 0)]
    level: u32,
    /// Output file (.ptm, .exr) or folder (png).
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
    }
    eprintln!("wrote {}", a.output.display());
    Ok(())
}
