//! `relume from-normals`: a tangent-space normal map (+ optional albedo and
//! specular maps) as a texture archive, converted by
//! `interchange::normal_maps` (per texel the least-squares biquadratic of
//! Lambert, or Lambert + Blinn-Phong, shading over a dense hemisphere of
//! lights). Encoding and conventions: docs/CONVENTIONS.md, "Normals".

use super::*;
use relume::interchange::normal_maps::{self, MapSource, NormalMapsInput, SpecularSource};

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum NormalConvention {
    /// OpenGL: +Y up the image (relume's light frame).
    Gl,
    /// DirectX: +Y down the image; its green channel is flipped on reading.
    Dx,
}

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum NormalEncoding {
    /// n = 2·v − 1 (every PNG; EXR maps from bakers: Blender, Substance).
    Unsigned,
    /// n = v, values in [−1, 1] (EXR normal passes of renderers).
    Signed,
}

#[derive(clap::Args)]
pub(super) struct FromNormalsArgs {
    /// The normal map: an 8- or 16-bit RGB(A) PNG or a float RGB(A) OpenEXR (alpha ignored).
    #[arg(long)]
    normal: PathBuf,
    /// The albedo map: an 8- or 16-bit grey, RGB or RGBA PNG, or an RGB / Y
    /// OpenEXR (linear), of the same size (default white).
    #[arg(long)]
    albedo: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "gl")]
    normal_convention: NormalConvention,
    #[arg(long, value_enum, default_value = "unsigned")]
    normal_encoding: NormalEncoding,
    /// A Blinn-Phong lobe's weight: a number in [0, 1] or a grey/RGB map
    /// (PNG or EXR, same size; the mean of its channels). Needs --shininess.
    #[arg(long, requires = "shininess")]
    specular: Option<String>,
    /// The Blinn-Phong exponent P > 0 of the specular lobe.
    #[arg(long, requires = "specular")]
    shininess: Option<f64>,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 8)]
    bits: u32,
    #[arg(long, default_value_t = 256)]
    tile: u32,
    #[command(flatten)]
    storage: super::fit::StorageArgs,
}

pub(super) fn from_normals(a: FromNormalsArgs) -> Result<()> {
    let bits = Bits::from_u32(a.bits)?;
    let max_pixels = relume::capture::CaptureLimits::default().max_pixels_per_image;
    let read = |path: &Path| -> Result<(String, Vec<u8>)> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Ok((path.display().to_string(), bytes))
    };
    let normal = read(&a.normal)?;
    let albedo = a.albedo.as_deref().map(read).transpose()?;
    // A number, or else a file.
    let specular = match a.specular.as_deref() {
        None => None,
        Some(text) => match text.parse::<f32>() {
            Ok(v) => Some(Err(v)),
            Err(_) => Some(Ok(read(Path::new(text))?)),
        },
    };
    fn src((file, bytes): &(String, Vec<u8>)) -> MapSource<'_> {
        MapSource {
            file: file.as_str(),
            bytes: bytes.as_slice(),
        }
    }
    let input = NormalMapsInput {
        normal: src(&normal),
        albedo: albedo.as_ref().map(src),
        specular: specular.as_ref().map(|s| match s {
            Err(v) => SpecularSource::Value(*v),
            Ok(m) => SpecularSource::Map(src(m)),
        }),
        shininess: a.shininess,
        convention: match a.normal_convention {
            NormalConvention::Gl => normal_maps::NormalConvention::Gl,
            NormalConvention::Dx => normal_maps::NormalConvention::Dx,
        },
        encoding: match a.normal_encoding {
            NormalEncoding::Unsigned => normal_maps::NormalEncoding::Unsigned,
            NormalEncoding::Signed => normal_maps::NormalEncoding::Signed,
        },
    };
    let converted = normal_maps::convert(&input, max_pixels)?;
    let opts = FitOptions {
        bits,
        tile_size: a.tile,
        storage: a.storage.choice()?,
        ..FitOptions::default()
    };
    let title = a.normal.file_stem().map(|s| s.to_string_lossy().into_owned());
    super::import::write_imported_in(
        converted.maps,
        &opts,
        title,
        "normals".to_string(),
        None,
        converted.value_space,
        None,
        &a.output,
    )
}
