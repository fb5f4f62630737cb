//! `relume import`: an HP .ptm (every variant) or a relight web-format
//! folder (type ptm, colorspace lrgb) as a texture archive (no fit report,
//! no residual; the manifest's `imported_from` names the source format).

use super::*;

#[derive(clap::Args)]
pub(super) struct ImportArgs {
    /// An HP .ptm file, or a relight web-format folder (or its info.json).
    input: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 8)]
    bits: u32,
    #[arg(long, default_value_t = 256)]
    tile: u32,
}

pub(super) fn import(a: ImportArgs) -> Result<()> {
    let is_web = a.input.is_dir()
        || a.input
            .file_name()
            .is_some_and(|n| n.eq_ignore_ascii_case("info.json"));
    // (maps, the source format for the manifest's `imported_from`, a title)
    let (maps, origin, title) = if is_web {
        let folder = if a.input.is_dir() {
            a.input.clone()
        } else {
            a.input.parent().map(Path::to_path_buf).unwrap_or_default()
        };
        let maps = relume::interchange::relight_web::read_folder(&a.input)?;
        let title = folder.file_name().map(|s| s.to_string_lossy().into_owned());
        (maps, "relight:ptm/lrgb".to_string(), title)
    } else {
        let bytes = std::fs::read(&a.input).with_context(|| format!("cannot read {}", a.input.display()))?;
        let maps = relume::interchange::ptm::read(&bytes)
            .with_context(|| format!("reading {}", a.input.display()))?;
        let title = a.input.file_stem().map(|s| s.to_string_lossy().into_owned());
        (maps, pipeline::ptm_origin(&bytes)?, title)
    };
    let opts = FitOptions {
        bits: Bits::from_u32(a.bits)?,
        tile_size: a.tile,
        ..FitOptions::default()
    };
    let fitted = pipeline::maps_to_texture(
        maps,
        &opts,
        pipeline::TextureInfo {
            title,
            lights: vec![],
            value_space: ValueSpace::Encoded,
            report: None,
            imported_from: Some(origin),
        },
    )?;
    write_atomically(&a.output, |f| {
        let mut out = std::io::BufWriter::new(f);
        pipeline::write_texture(&fitted, &opts, &mut out)?;
        use std::io::Write;
        out.flush()?;
        Ok(())
    })?;
    eprintln!("wrote {}", a.output.display());
    Ok(())
}
