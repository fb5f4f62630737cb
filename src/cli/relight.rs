//! `relume relight`: relight a texture archive under one light into an image.

use super::*;

#[derive(clap::Args)]
pub(super) struct RelightArgs {
    /// Texture archive.
    texture: PathBuf,
    /// Light direction X,Y,Z (normalised) or AZIMUTH:ELEVATION in degrees.
    #[arg(long, allow_hyphen_values = true)]
    light: String,
    /// Brightness factor.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    k: f32,
    /// Region X,Y,W,H in level-0 texels.
    #[arg(long)]
    region: Option<String>,
    /// Mip level to relight (0 is full resolution).
    #[arg(long, conflicts_with_all = ["width", "height"])]
    level: Option<u32>,
    /// Output width: the coarsest level with at least this many texels is used,
    /// then resampled to exactly this size.
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// JPEG quality.
    #[arg(long, default_value_t = 90)]
    quality: u8,
    /// Write 16-bit PNG.
    #[arg(long)]
    png16: bool,
    /// Output image: .png, .jpg/.jpeg, .webp or .exr.
    #[arg(short, long)]
    output: PathBuf,
}

pub(super) fn relight(a: RelightArgs) -> Result<()> {
    let light = LightDir::parse(&a.light)?;
    let region = a.region.as_deref().map(Region::parse).transpose()?;
    let format = match OutputFormat::from_path(&a.output, a.png16)? {
        OutputFormat::Jpeg { .. } => OutputFormat::Jpeg { quality: a.quality },
        other => other,
    };
    let (index, file) = open_texture(&a.texture)?;
    // The server's planner and relit path (`relit`), without its limits.
    let size = relume::relit::SizeRequest::from_options(a.level, a.width, a.height)?;
    let plan = relume::relit::plan(
        &index.manifest,
        region,
        size,
        &relume::relit::RelightLimits::none(),
    )?;
    let img = relume::relit::render(&index, &file, &plan, &light, a.k)?;
    let space = index.manifest.value_space;
    write_atomically(&a.output, |file| {
        use std::io::Write;
        file.write_all(&image_out::encode(&img, space, format)?)?;
        Ok(())
    })?;
    eprintln!(
        "wrote {} ({}×{}, level {})",
        a.output.display(),
        img.width,
        img.height,
        plan.level
    );
    Ok(())
}
