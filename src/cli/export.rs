//! `relume export`: a texture as HP .ptm, multi-channel EXR, PNG maps or a
//! relight web-format folder (OpenLIME).

use super::*;

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum ExportFormat {
    Ptm,
    Exr,
    Png,
    /// relight's web format: info.json + plane_0..2.jpg (OpenLIME's `rti` layer).
    Relight,
}

#[derive(clap::Args)]
pub(super) struct ExportArgs {
    texture: PathBuf,
    #[arg(long, value_enum)]
    format: ExportFormat,
    #[arg(long, default_value_t = 0)]
    level: u32,
    /// Output file (.ptm, .exr) or folder (png, relight; a new or empty one).
    #[arg(short, long)]
    output: PathBuf,
    /// JPEG quality of the relight format's planes (1..=100).
    #[arg(long, default_value_t = 95, value_parser = clap::value_parser!(u8).range(1..=100))]
    quality: u8,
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
        ExportFormat::Relight => {
            if m.value_space == ValueSpace::Linear {
                bail!(
                    "{} was fitted in linear light; the web format's viewers relight \
                     the stored values as they are, without encoding: export it as --format exr",
                    a.texture.display()
                );
            }
            relume::interchange::relight_web::write_folder(
                &maps.dequantise(),
                a.quality,
                &m.lights,
                &a.output,
            )?
        }
    }
    eprintln!("wrote {}", a.output.display());
    Ok(())
}
