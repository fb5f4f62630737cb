//! `relume from-normals`: a tangent-space normal map (+ an optional albedo map)
//! as a texture archive: per texel the least-squares biquadratic of Lambert
//! shading over a dense hemisphere of lights (`model::normals`), the colour map
//! the albedo's chromaticity. Encoding and conventions: docs/CONVENTIONS.md,
//! "Normals".

use super::*;
use relume::model::normals::LambertFitter;

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum NormalConvention {
    /// OpenGL: +Y up the image (relume's light frame).
    Gl,
    /// DirectX: +Y down the image; its green channel is flipped on reading.
    Dx,
}

#[derive(clap::Args)]
pub(super) struct FromNormalsArgs {
    /// The normal map: an 8- or 16-bit RGB(A) PNG, n = 2·rgb − 1 (alpha ignored).
    #[arg(long)]
    normal: PathBuf,
    /// The albedo map: an 8- or 16-bit grey, RGB or RGBA PNG of the same size (default white).
    #[arg(long)]
    albedo: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "gl")]
    normal_convention: NormalConvention,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 8)]
    bits: u32,
    #[arg(long, default_value_t = 256)]
    tile: u32,
}

/// Shortest encoded normal accepted before normalising: (128, 128, 128) in 8
/// bits is length 0.007, a "no normal" texel, not a direction.
const MIN_NORMAL_LENGTH: f32 = 0.5;

pub(super) fn from_normals(a: FromNormalsArgs) -> Result<()> {
    let bits = Bits::from_u32(a.bits)?;
    let (width, height, normal_rgb) = read_rgb(&a.normal, false)?;
    let flip_y = matches!(a.normal_convention, NormalConvention::Dx);
    let normals = decode_normals(width, &normal_rgb, flip_y)
        .with_context(|| format!("normal map {}", a.normal.display()))?;
    let albedo = match &a.albedo {
        None => None,
        Some(path) => {
            let (w, h, rgb) = read_rgb(path, true)?;
            if (w, h) != (width, height) {
                bail!(
                    "the albedo map {} is {w}×{h} but the normal map {} is {width}×{height}: they must be the same size",
                    path.display(),
                    a.normal.display()
                );
            }
            Some(rgb)
        }
    };
    let maps = LambertFitter::new().maps(width, height, &normals, albedo.as_deref())?;
    let opts = FitOptions {
        bits,
        tile_size: a.tile,
        ..FitOptions::default()
    };
    let title = a.normal.file_stem().map(|s| s.to_string_lossy().into_owned());
    super::import::write_imported(maps, &opts, title, "normals".to_string(), None, &a.output)
}

/// Reads an 8/16-bit PNG as RGB values in [0, 1] (alpha dropped). Grey is
/// accepted only where `grey_ok` (an albedo); a 1-channel normal map is refused.
fn read_rgb(path: &Path, grey_ok: bool) -> Result<(u32, u32, Vec<f32>)> {
    use image::{ColorType, ImageReader};
    let mut reader = ImageReader::open(path)
        .with_context(|| format!("cannot open {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read {}", path.display()))?;
    if reader.format() != Some(image::ImageFormat::Png) {
        bail!("{} is not a PNG image", path.display());
    }
    // The size is checked (from the header) before any pixel is allocated.
    let max_pixels = relume::capture::CaptureLimits::default().max_pixels_per_image;
    reader.limits(limits_for(max_pixels));
    let (w, h) = reader
        .into_dimensions()
        .with_context(|| format!("cannot read the size of {}", path.display()))?;
    if w as u64 * h as u64 > max_pixels {
        bail!("{} is {w}×{h}, more than {max_pixels} pixels", path.display());
    }
    let mut reader = ImageReader::open(path)?.with_guessed_format()?;
    reader.limits(limits_for(max_pixels));
    let img = reader
        .decode()
        .with_context(|| format!("cannot decode {}", path.display()))?;
    let grey = matches!(
        img.color(),
        ColorType::L8 | ColorType::La8 | ColorType::L16 | ColorType::La16
    );
    if grey && !grey_ok {
        bail!(
            "{} has one colour channel: a normal map needs three (R, G, B = x, y, z)",
            path.display()
        );
    }
    let values = match img.color() {
        ColorType::L8 | ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8 => img
            .to_rgb8()
            .into_raw()
            .into_iter()
            .map(|q| q as f32 / 255.0)
            .collect(),
        ColorType::L16 | ColorType::La16 | ColorType::Rgb16 | ColorType::Rgba16 => img
            .to_rgb16()
            .into_raw()
            .into_iter()
            .map(|q| q as f32 / 65535.0)
            .collect(),
        other => bail!(
            "{} has samples of kind {other:?}: use an 8- or 16-bit PNG",
            path.display()
        ),
    };
    Ok((w, h, values))
}

fn limits_for(max_pixels: u64) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels * 8);
    limits
}

/// n = 2·rgb − 1, green flipped for DirectX, then normalised; a texel shorter
/// than [`MIN_NORMAL_LENGTH`] (or not finite) is an error naming it.
fn decode_normals(width: u32, rgb: &[f32], flip_y: bool) -> Result<Vec<[f32; 3]>> {
    rgb.chunks_exact(3)
        .enumerate()
        .map(|(t, v)| {
            let mut n = [2.0 * v[0] - 1.0, 2.0 * v[1] - 1.0, 2.0 * v[2] - 1.0];
            if flip_y {
                n[1] = -n[1];
            }
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len.is_nan() || len < MIN_NORMAL_LENGTH {
                bail!(
                    "texel ({}, {}) holds no normal (length {len:.3} after n = 2·rgb − 1, at least {MIN_NORMAL_LENGTH} needed)",
                    t as u32 % width,
                    t as u32 / width
                );
            }
            Ok(n.map(|c| c / len))
        })
        .collect()
}
