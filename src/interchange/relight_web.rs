//! The relight "web format" (relight-cli, RelightLab; shown by OpenLIME's
//! `rti` layer), both ways, for LRGB PTMs: a folder with `info.json` and
//! three images, described in docs/INTERCHANGE.md.
//!
//! - `plane_0`: the colour, (R, G, B) with scale 1 and bias 0;
//! - `plane_1`: the luminance coefficients of (1, lu, lv);
//! - `plane_2`: those of (lu², lu·lv, lv²): not relume's order (lu², lv²,
//!   lu·lv, lu, lv, 1, docs/CONVENTIONS.md).
//!
//! A stored byte q of plane value j dequantises as (q/255 − bias_j)·scale_j;
//! a viewer relights as L = Σ w_k·coef_{3+k} with w = (1, lu, lv, lu²,
//! lu·lv, lv²) and shows L·colour, on the stored (sRGB-encoded) values, rows
//! top-down, light y up the image: relume's own frame and units (C = 1 is
//! full scale), so the exported maps are relume's with the colour scaled to
//! a maximum channel of 1 and the luminance scaled by the same factor.
//!
//! The planes are JPEGs whose three components are the plane's three values
//! as they are (an Adobe APP14 marker with transform 0, no JFIF marker, so
//! decoders do not convert from YCbCr), at full resolution in every
//! component and with the luminance quantisation table for all three: a
//! YCbCr 4:2:0 JPEG would mix and blur coefficients that have nothing to do
//! with each other. Pure functions on bytes; the file-level wrappers write
//! a folder through a temporary one and a rename.
//!
//! Two layouts: `image` (one `plane_N.jpg` each) and `deepzoom` (per plane a
//! `plane_N.dzi` and its `plane_N_files/{level}/{x}_{y}.jpg` tiles, Deep Zoom
//! level 0 being 1×1: relume's mip chain read upside down, with relume's tile
//! side as TileSize and its border as Overlap; [`DeepZoom`]).
//!
//! Normals: relight-cli writes the photometric-stereo normals it computes as
//! [`NORMALS_FILE`] beside the planes (not listed in info.json), an 8-bit RGB
//! PNG, rgb = 255·(n + 1)/2, rows top-down, in the frame of its lights (y up
//! the image: OpenGL). relume writes a texture's stored normals there, in
//! either layout (one image at the exported level's size), and reads the
//! file back when a folder has one ([`read_folder_with_normals`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::InterchangeError;
use crate::model::{FloatMaps, TERMS};

/// The largest texel count read or written, as for the other interchange formats.
pub const MAX_TEXELS: u64 = super::MAX_TEXELS;

/// Planes of an LRGB PTM in the web format: 3 colour + 6 luminance.
const NPLANES: usize = 9;

/// relume's term index (docs/CONVENTIONS.md order) of each web luminance
/// plane 3..8, whose weights are (1, lu, lv, lu², lu·lv, lv²).
const WEB_TO_RELUME: [usize; TERMS] = [5, 3, 4, 0, 2, 1];

/// The largest plane image file read (a 16384² JPEG at quality 100 is far below).
const MAX_PLANE_BYTES: u64 = 1 << 30;

/// The largest `info.json` read.
const MAX_INFO_BYTES: u64 = 16 << 20;

/// The normal map of a web-format folder, as relight-cli names it.
pub const NORMALS_FILE: &str = "normals.png";

/// Unit normals, one per texel, rows top first.
pub type UnitNormals = Vec<[f32; 3]>;

/// What a web-format folder can be refused for.
#[derive(Debug, thiserror::Error)]
pub enum RelightWebError {
    /// `info.json` is not JSON of the expected shape.
    #[error("info.json: {0}")]
    BadInfo(String),
    /// A kind of web-format folder relume does not read.
    #[error("info.json: {0}; relume reads type \"ptm\" with colorspace \"lrgb\" and 9 planes")]
    Unsupported(String),
    /// A size of zero, or more texels than [`MAX_TEXELS`].
    #[error("{width}×{height} texels: the size must be 1..={MAX_TEXELS} texels")]
    BadSize { width: u64, height: u64 },
    /// A plane image that cannot be decoded, or of another size than info.json says.
    #[error("{file}: {reason}")]
    BadPlane { file: String, reason: String },
    /// The maps hold a value that is not finite.
    #[error("the maps hold a non-finite value: nothing to export")]
    NonFinite,
    /// The JPEG encoder failed.
    #[error("JPEG encoder: {0}")]
    Encode(String),
    /// A `plane_N.dzi` that is not a Deep Zoom descriptor relume reads.
    #[error("{file}: {reason}")]
    BadDzi { file: String, reason: String },
    /// A Deep Zoom tile side of zero or above 4096, or an overlap above the side.
    #[error("Deep Zoom tiles of side {tile_size} with overlap {overlap}: the side must be 1..=4096 and the overlap at most the side")]
    BadTiling { tile_size: u32, overlap: u32 },
    /// Deep Zoom levels that are not the 2×2 reductions of the first one down to 1×1.
    #[error("{0}")]
    BadLevels(String),
    /// A `normals.png` that is not a normal map of info.json's size (its
    /// message names the file and the problem).
    #[error("{0}")]
    BadNormals(String),
    /// A `type: "hsh"` export asked of a texture of the paper's model.
    #[error(
        "type \"hsh\" is written for model-ladder textures; a biquadratic texture exports as type \"ptm\""
    )]
    NotLadder,
    /// The texture being exported could not be read (its message names the
    /// tile and the problem).
    #[error("reading the texture: {0}")]
    Source(String),
}

/// `info.json` of the web format (the fields relume writes and reads;
/// unknown fields are ignored on reading).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RelightInfo {
    pub width: u64,
    pub height: u64,
    pub format: String,
    #[serde(rename = "type")]
    pub kind: String,
    pub colorspace: String,
    pub nplanes: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<u8>,
    pub materials: Vec<Material>,
    /// Light directions as a flat x, y, z list (informative).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lights: Vec<f64>,
}

/// The dequantisation of every plane: value = (q/255 − bias)·scale.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Material {
    pub scale: Vec<f32>,
    pub bias: Vec<f32>,
}

/// An exported folder in memory: `info.json` and the plane files, by name.
pub struct RelightFolder {
    pub info: RelightInfo,
    pub files: Vec<(String, Vec<u8>)>,
}

/// The nine plane values of every texel (colour, then the web order of the
/// luminance terms), row-major.
fn web_planes(maps: &FloatMaps) -> Result<Vec<[f32; NPLANES]>, RelightWebError> {
    let n = maps.width as usize * maps.height as usize;
    let mut planes = Vec::with_capacity(n);
    for t in 0..n {
        let c = &maps.color[t * 3..t * 3 + 3];
        let k = &maps.coef[t * TERMS..t * TERMS + TERMS];
        if c.iter().chain(k).any(|v| !v.is_finite()) {
            return Err(RelightWebError::NonFinite);
        }
        // colour with a maximum channel of 1, the gain moved into L: the
        // product is unchanged and the colour uses all 8 bits
        let m = c.iter().copied().fold(0f32, f32::max);
        let (gain, base) = if m > 0.0 {
            (m, [c[0] / m, c[1] / m, c[2] / m])
        } else {
            (0.0, [0.0; 3])
        };
        let mut p = [0f32; NPLANES];
        p[..3].copy_from_slice(&base);
        for (w, &r) in WEB_TO_RELUME.iter().enumerate() {
            p[3 + w] = k[r] * gain;
        }
        planes.push(p);
    }
    Ok(planes)
}

/// scale and bias so that [lo, hi] maps onto 0..=255: q = 255·(v/scale + bias).
pub(super) fn plane_material(lo: f32, hi: f32) -> (f32, f32) {
    let span = hi - lo;
    let scale = if span > 0.0 { span } else { 1.0 };
    (scale, -lo / scale)
}

/// The IJG scaling of the Annex K luminance table for `quality` (1..=100).
fn luma_table(quality: u8) -> [u16; 64] {
    const ANNEX_K_LUMA: [u16; 64] = [
        16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14,
        17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49,
        64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
    ];
    let q = u32::from(quality.clamp(1, 100));
    let s = if q < 50 { 5000 / q } else { 200 - 2 * q };
    ANNEX_K_LUMA.map(|t| ((u32::from(t) * s + 50) / 100).clamp(1, 255) as u16)
}

/// One plane image: three components stored as they are (see the module doc).
pub(super) fn encode_rgb_plane(
    samples: &[u8],
    width: u16,
    height: u16,
    quality: u8,
) -> Result<Vec<u8>, RelightWebError> {
    use jpeg_encoder::{ColorType, Encoder, QuantizationTableType, SamplingFactor};
    let err = |e: jpeg_encoder::EncodingError| RelightWebError::Encode(e.to_string());
    let mut out = Vec::new();
    let mut enc = Encoder::new(&mut out, quality);
    enc.set_sampling_factor(SamplingFactor::F_1_1);
    let table = luma_table(quality);
    enc.set_quantization_tables(
        QuantizationTableType::Custom(Box::new(table)),
        QuantizationTableType::Custom(Box::new(table)),
    );
    // Adobe APP14: version 100, no flags, transform 0 (components are not YCbCr)
    enc.add_app_segment(14, b"Adobe\x00\x64\x00\x00\x00\x00\x00")
        .map_err(err)?;
    // Ycbcr input: the encoder stores the samples without colour conversion
    enc.encode(samples, width, height, ColorType::Ycbcr)
        .map_err(err)?;
    strip_jfif(&mut out);
    Ok(out)
}

/// One plane image of three correlated values (a term's R, G and B, the
/// `type: "hsh"` export): a standard YCbCr JPEG at full resolution in every
/// component, as relight-cli writes its planes (`setJpegColorSpace(JCS_YCbCr)`
/// without chroma subsampling); decoders convert it back to RGB.
pub(super) fn encode_ycc_plane(
    samples: &[u8],
    width: u16,
    height: u16,
    quality: u8,
) -> Result<Vec<u8>, RelightWebError> {
    use jpeg_encoder::{ColorType, Encoder, SamplingFactor};
    let err = |e: jpeg_encoder::EncodingError| RelightWebError::Encode(e.to_string());
    let mut out = Vec::new();
    let mut enc = Encoder::new(&mut out, quality);
    enc.set_sampling_factor(SamplingFactor::F_1_1);
    // Huffman tables fitted to the plane: smaller, and every baseline
    // decoder reads them
    enc.set_optimized_huffman_tables(true);
    enc.encode(samples, width, height, ColorType::Rgb).map_err(err)?;
    Ok(out)
}

/// Removes the JFIF APP0 segment that follows SOI: with it, decoders take the
/// components for YCbCr whatever the Adobe marker says.
fn strip_jfif(jpeg: &mut Vec<u8>) {
    if jpeg.get(2..4) == Some(&[0xFF, 0xE0][..]) && jpeg.get(6..10) == Some(&b"JFIF"[..]) {
        let len = u16::from_be_bytes([jpeg[4], jpeg[5]]) as usize;
        jpeg.drain(2..4 + len);
    }
}

/// The web-format folder of `maps` (level 0 of a texture, or any level), JPEG
/// planes at `quality`, with `lights` listed in info.json when given.
pub fn encode(
    maps: &FloatMaps,
    quality: u8,
    lights: &[crate::model::LightDir],
) -> Result<RelightFolder, RelightWebError> {
    let (w, h) = (maps.width, maps.height);
    let texels = u64::from(w) * u64::from(h);
    if texels == 0 || texels > MAX_TEXELS || w > u32::from(u16::MAX) || h > u32::from(u16::MAX) {
        return Err(RelightWebError::BadSize {
            width: w.into(),
            height: h.into(),
        });
    }
    if !(1..=100).contains(&quality) {
        return Err(RelightWebError::Encode(format!(
            "quality {quality} is outside 1..=100"
        )));
    }
    let planes = web_planes(maps)?;
    let mut scale = vec![1f32; NPLANES];
    let mut bias = vec![0f32; NPLANES];
    for j in 3..NPLANES {
        let (lo, hi) = planes
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[j]), hi.max(p[j]))
            });
        (scale[j], bias[j]) = plane_material(lo, hi);
    }
    let material = Material { scale, bias };
    let mut files = Vec::with_capacity(3);
    for image in 0..NPLANES / 3 {
        let samples = plane_samples(&planes, &material, image);
        files.push((
            format!("plane_{image}.jpg"),
            encode_rgb_plane(&samples, w as u16, h as u16, quality)?,
        ));
    }
    Ok(RelightFolder {
        info: info_for(w, h, quality, material, lights),
        files,
    })
}

fn info_for(
    w: u32,
    h: u32,
    quality: u8,
    material: Material,
    lights: &[crate::model::LightDir],
) -> RelightInfo {
    RelightInfo {
        width: w.into(),
        height: h.into(),
        format: "jpg".into(),
        kind: "ptm".into(),
        colorspace: "lrgb".into(),
        nplanes: NPLANES,
        quality: Some(quality),
        materials: vec![material],
        lights: lights.iter().flat_map(|l| [l.x, l.y, l.z]).collect(),
    }
}

/// The bytes of plane image `image` (0..3): q = 255·(v/scale + bias), rounded and clamped.
fn plane_samples(planes: &[[f32; NPLANES]], material: &Material, image: usize) -> Vec<u8> {
    let mut samples = Vec::with_capacity(planes.len() * 3);
    for p in planes {
        for c in 0..3 {
            let j = image * 3 + c;
            let q = 255.0 * (p[j] / material.scale[j] + material.bias[j]);
            samples.push(q.round().clamp(0.0, 255.0) as u8);
        }
    }
    samples
}

/// The Deep Zoom geometry of one plane: level `top_level()` is `width`×`height`,
/// level l below it is ⌈size / 2^(top − l)⌉ (the 2×2 reduction, as relume's
/// mips, docs/CONVENTIONS.md), level 0 is 1×1. Tile (x, y) of a level has its
/// core at (x·T, y·T), at most T×T, and `overlap` texels of the neighbours on
/// every side that has one (none at the image's edges): relume's tile
/// geometry with the border as the overlap (docs/FORMAT.md §4).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeepZoom {
    pub width: u32,
    pub height: u32,
    pub tile_size: u32,
    pub overlap: u32,
}

/// The XML namespace of a Deep Zoom descriptor.
pub const DZI_NAMESPACE: &str = "http://schemas.microsoft.com/deepzoom/2008";

/// The largest `plane_N.dzi` read.
const MAX_DZI_BYTES: u64 = 64 << 10;

impl DeepZoom {
    /// Checks the sizes: 1..=[`MAX_TEXELS`] texels, a side of 1..=4096, overlap ≤ side.
    pub fn new(width: u32, height: u32, tile_size: u32, overlap: u32) -> Result<DeepZoom, RelightWebError> {
        let texels = u64::from(width) * u64::from(height);
        if texels == 0 || texels > MAX_TEXELS {
            return Err(RelightWebError::BadSize {
                width: width.into(),
                height: height.into(),
            });
        }
        if !(1..=4096).contains(&tile_size) || overlap > tile_size {
            return Err(RelightWebError::BadTiling { tile_size, overlap });
        }
        Ok(DeepZoom {
            width,
            height,
            tile_size,
            overlap,
        })
    }

    /// The full-resolution level: ⌈log2 max(width, height)⌉.
    pub fn top_level(&self) -> u32 {
        crate::pyramid::level_count(self.width, self.height) - 1
    }

    /// The size of `level`, or None above the top.
    pub fn level_size(&self, level: u32) -> Option<(u32, u32)> {
        let top = self.top_level();
        (level <= top).then(|| crate::pyramid::level_size(self.width, self.height, top - level))
    }

    /// Columns and rows of tiles of `level`.
    pub fn tile_counts(&self, level: u32) -> Option<(u32, u32)> {
        let (w, h) = self.level_size(level)?;
        Some((w.div_ceil(self.tile_size), h.div_ceil(self.tile_size)))
    }

    /// The texels of tile (x, y) of `level`, overlap included, in that level's
    /// texels; None outside the level.
    pub fn tile_region(&self, level: u32, x: u32, y: u32) -> Option<crate::model::Region> {
        let (w, h) = self.level_size(level)?;
        let (cols, rows) = self.tile_counts(level)?;
        if x >= cols || y >= rows {
            return None;
        }
        let t = self.tile_size;
        let span = |i: u32, n: u32| {
            let start = i * t;
            let end = (start + t).min(n);
            let lo = start - self.overlap.min(start);
            let hi = end + self.overlap.min(n - end);
            (lo, hi - lo)
        };
        let (rx, rw) = span(x, w);
        let (ry, rh) = span(y, h);
        Some(crate::model::Region {
            x: rx,
            y: ry,
            w: rw,
            h: rh,
        })
    }

    /// The `plane_N.dzi` descriptor of tiles in `format` ("jpg").
    pub fn dzi(&self, format: &str) -> String {
        format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
             <Image xmlns=\"{DZI_NAMESPACE}\" Format=\"{format}\" Overlap=\"{}\" TileSize=\"{}\">\n\
             \x20 <Size Width=\"{}\" Height=\"{}\"/>\n\
             </Image>\n",
            self.overlap, self.tile_size, self.width, self.height
        )
    }

    /// Reads a descriptor: its geometry and tile format ("jpg" or "png").
    pub fn parse_dzi(text: &[u8], file: &str) -> Result<(DeepZoom, String), RelightWebError> {
        use quick_xml::events::Event;
        let bad = |reason: String| RelightWebError::BadDzi {
            file: file.to_string(),
            reason,
        };
        let mut reader = quick_xml::Reader::from_reader(text);
        let (mut image, mut size) = (None, None);
        loop {
            match reader.read_event().map_err(|e| bad(format!("not XML: {e}")))? {
                Event::Start(e) | Event::Empty(e) => {
                    let mut attrs = std::collections::HashMap::new();
                    for a in e.attributes() {
                        let a = a.map_err(|e| bad(format!("not XML: {e}")))?;
                        let value = a
                            .unescape_value()
                            .map_err(|e| bad(format!("not XML: {e}")))?
                            .into_owned();
                        attrs.insert(String::from_utf8_lossy(a.key.as_ref()).into_owned(), value);
                    }
                    match e.local_name().as_ref() {
                        b"Image" if image.is_none() => image = Some(attrs),
                        b"Size" if image.is_some() => size = Some(attrs),
                        _ => {}
                    }
                }
                Event::Eof => break,
                _ => {}
            }
        }
        let image = image.ok_or_else(|| bad("no <Image> element".into()))?;
        let size = size.ok_or_else(|| bad("no <Size> element in <Image>".into()))?;
        let number = |attrs: &std::collections::HashMap<String, String>, name: &str| {
            let v = attrs
                .get(name)
                .ok_or_else(|| bad(format!("no {name} attribute")))?;
            v.trim()
                .parse::<u32>()
                .map_err(|_| bad(format!("{name}=\"{}\" is not a whole number", short(v))))
        };
        let format = image
            .get("Format")
            .ok_or_else(|| bad("no Format attribute".into()))?
            .to_ascii_lowercase();
        let format = match format.as_str() {
            "jpg" | "jpeg" => "jpg".to_string(),
            "png" => "png".to_string(),
            other => {
                return Err(bad(format!(
                    "tile format \"{}\"; relume reads jpg and png",
                    short(other)
                )))
            }
        };
        let dz = DeepZoom::new(
            number(&size, "Width")?,
            number(&size, "Height")?,
            number(&image, "TileSize")?,
            number(&image, "Overlap")?,
        )
        .map_err(|e| bad(e.to_string()))?;
        Ok((dz, format))
    }
}

/// A material for every level of a texture quantised with `params`: colour
/// planes scale 1, bias 0; each luminance plane spans its term's code range
/// (docs/FORMAT.md: all levels share it) widened to include 0, since the web
/// value is the term times a colour maximum in [0, 1]. It depends on the
/// manifest alone, so a tile served live needs no other level.
pub fn material_for_params(params: &crate::model::QuantParams) -> Material {
    let top = params.bits.max_code();
    let mut scale = vec![1f32; NPLANES];
    let mut bias = vec![0f32; NPLANES];
    for (w, &r) in WEB_TO_RELUME.iter().enumerate() {
        let q = params.coef[r];
        let (a, b) = (q.decode(0), q.decode(top as u16));
        let (lo, hi) = (a.min(b).min(0.0), a.max(b).max(0.0));
        (scale[3 + w], bias[3 + w]) = plane_material(lo, hi);
    }
    Material { scale, bias }
}

/// `info.json` of the Deep Zoom folder of a texture of geometry `dz`
/// quantised with `params` (the export and the live route write the same).
pub fn deepzoom_info(
    dz: &DeepZoom,
    params: &crate::model::QuantParams,
    quality: u8,
    lights: &[crate::model::LightDir],
) -> RelightInfo {
    info_for(dz.width, dz.height, quality, material_for_params(params), lights)
}

/// The tile image (JPEG at `quality`) of plane image `image` (0..3) of
/// `maps`, the texels of one Deep Zoom tile, overlap included.
pub fn encode_tile(
    maps: &FloatMaps,
    material: &Material,
    image: usize,
    quality: u8,
) -> Result<Vec<u8>, RelightWebError> {
    if image >= NPLANES / 3 {
        return Err(RelightWebError::Encode(format!("no plane image {image}")));
    }
    if maps.width == 0
        || maps.height == 0
        || maps.width > u32::from(u16::MAX)
        || maps.height > u32::from(u16::MAX)
    {
        return Err(RelightWebError::BadSize {
            width: maps.width.into(),
            height: maps.height.into(),
        });
    }
    let planes = web_planes(maps)?;
    let samples = plane_samples(&planes, material, image);
    encode_rgb_plane(&samples, maps.width as u16, maps.height as u16, quality)
}

/// The `plane_N.dzi` file name and the path of tile (level, x, y) of plane image N.
pub fn dzi_name(image: usize) -> String {
    format!("plane_{image}.dzi")
}

/// `plane_N_files/{level}/{x}_{y}.{format}`.
pub fn tile_path(image: usize, level: u32, x: u32, y: u32, format: &str) -> String {
    format!("plane_{image}_files/{level}/{x}_{y}.{format}")
}

/// The Deep Zoom folder of a mip chain as stored: `levels[0]` the finest
/// (any relume level), each next one its 2×2 reduction, down to 1×1, all of
/// one quantisation; the material is [`material_for_params`] of it, and each
/// tile is its codes dequantised, as a server does with one stored tile.
pub fn encode_deepzoom(
    levels: &[crate::model::QuantMaps],
    tile_size: u32,
    overlap: u32,
    quality: u8,
    lights: &[crate::model::LightDir],
) -> Result<RelightFolder, RelightWebError> {
    let first = levels
        .first()
        .ok_or_else(|| RelightWebError::BadLevels("no levels to export".into()))?;
    let dz = DeepZoom::new(first.width, first.height, tile_size, overlap)?;
    let top = dz.top_level();
    if levels.len() != top as usize + 1 {
        return Err(RelightWebError::BadLevels(format!(
            "{} levels given, a {}×{} image has {} Deep Zoom levels",
            levels.len(),
            dz.width,
            dz.height,
            top + 1
        )));
    }
    for (i, maps) in levels.iter().enumerate() {
        let level = top - i as u32;
        let expected = dz.level_size(level).expect("level ≤ top");
        if (maps.width, maps.height) != expected || maps.params != first.params {
            return Err(RelightWebError::BadLevels(format!(
                "Deep Zoom level {level} is {}×{}, expected {}×{} of the same quantisation",
                maps.width, maps.height, expected.0, expected.1
            )));
        }
    }
    encode_deepzoom_tiles(&dz, &first.params, quality, lights, |level, x, y| {
        let region = dz.tile_region(level, x, y).expect("inside the level");
        Ok(levels[(top - level) as usize]
            .crop(region)
            .map_err(|e| RelightWebError::BadLevels(e.to_string()))?
            .dequantise())
    })
}

/// The Deep Zoom folder of `dz`, each tile's values (overlap included, the
/// size of `dz.tile_region`) given by `tile(level, x, y)` for Deep Zoom
/// level `level`, of the one quantisation `params` the material is made of.
/// A version-2 texture's export gives its stored tiles here, border as the
/// overlap, as the server's live folder does, so the two are the same bytes.
pub fn encode_deepzoom_tiles(
    dz: &DeepZoom,
    params: &crate::model::QuantParams,
    quality: u8,
    lights: &[crate::model::LightDir],
    mut tile: impl FnMut(u32, u32, u32) -> Result<FloatMaps, RelightWebError>,
) -> Result<RelightFolder, RelightWebError> {
    if !(1..=100).contains(&quality) {
        return Err(RelightWebError::Encode(format!(
            "quality {quality} is outside 1..=100"
        )));
    }
    let material = &material_for_params(params);
    let mut files = Vec::new();
    for image in 0..NPLANES / 3 {
        files.push((dzi_name(image), dz.dzi("jpg").into_bytes()));
    }
    for level in (0..=dz.top_level()).rev() {
        let (cols, rows) = dz.tile_counts(level).expect("level ≤ top");
        for y in 0..rows {
            for x in 0..cols {
                let values = tile(level, x, y)?;
                let region = dz.tile_region(level, x, y).expect("inside the level");
                if (values.width, values.height) != (region.w, region.h) {
                    return Err(RelightWebError::BadLevels(format!(
                        "Deep Zoom tile {level}/{x}_{y} is {}×{}, expected {}×{}",
                        values.width, values.height, region.w, region.h
                    )));
                }
                for image in 0..NPLANES / 3 {
                    files.push((
                        tile_path(image, level, x, y, "jpg"),
                        encode_tile(&values, material, image, quality)?,
                    ));
                }
            }
        }
    }
    Ok(RelightFolder {
        info: deepzoom_info(dz, params, quality, lights),
        files,
    })
}

/// `normals.png` of unit normals (`width`×`height`, rows top first): 8-bit
/// RGB, rgb = round(255·(n + 1)/2), as `relume export --format normals`.
pub fn encode_normals_png(normals: &[[f32; 3]], width: u32, height: u32) -> Result<Vec<u8>, RelightWebError> {
    use image::ImageEncoder;
    if normals.len() as u64 != u64::from(width) * u64::from(height) || normals.is_empty() {
        return Err(RelightWebError::BadSize {
            width: width.into(),
            height: height.into(),
        });
    }
    if normals.iter().flatten().any(|c| !c.is_finite()) {
        return Err(RelightWebError::NonFinite);
    }
    let rgb: Vec<u8> = normals
        .iter()
        .flat_map(|&n| crate::model::normals::encode_normal_rgb8(n))
        .collect();
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| RelightWebError::Encode(e.to_string()))?;
    Ok(out)
}

/// Adds `normals.png` of `normals` (the size of the folder's info.json) to an
/// encoded folder.
pub fn add_normals(folder: &mut RelightFolder, normals: &[[f32; 3]]) -> Result<(), RelightWebError> {
    let (w, h) = (folder.info.width as u32, folder.info.height as u32);
    folder
        .files
        .push((NORMALS_FILE.into(), encode_normals_png(normals, w, h)?));
    Ok(())
}

/// The unit normals of a folder's `normals.png` bytes, which must be a
/// `width`×`height` RGB(A) PNG (8 or 16 bits) decoding, by n = 2·rgb − 1
/// (OpenGL convention), to vectors of length ≥ 0.5 before normalising
/// (interchange::normal_maps' reader and checks).
pub fn decode_normals_png(bytes: &[u8], width: u32, height: u32) -> Result<Vec<[f32; 3]>, RelightWebError> {
    use super::normal_maps::{self as nm, NormalConvention, NormalEncoding};
    let problem = |e: nm::NormalMapError| RelightWebError::BadNormals(e.to_string());
    let header = nm::map_header(bytes, NORMALS_FILE).map_err(problem)?;
    if header.format != nm::MapFormat::Png {
        return Err(RelightWebError::BadNormals(format!("{NORMALS_FILE}: not a PNG")));
    }
    if (header.width, header.height) != (width, height) {
        return Err(RelightWebError::BadNormals(format!(
            "{NORMALS_FILE}: it is {}×{}, info.json says {width}×{height}",
            header.width, header.height
        )));
    }
    let map = nm::read_map(bytes, NORMALS_FILE, MAX_TEXELS).map_err(problem)?;
    nm::decode_normals(&map, NORMALS_FILE, NormalConvention::Gl, NormalEncoding::Unsigned).map_err(problem)
}

/// Reads a file of a web-format folder by name, at most the given bytes.
pub type ReadFolderFile<'a> = dyn FnMut(&str, u64) -> Result<Vec<u8>, InterchangeError> + 'a;

/// The maps of a Deep Zoom folder's full-resolution level, assembled from
/// the tile cores: `read(name)` gives the bytes of a file of the folder
/// (`plane_N.dzi`, `plane_N_files/...`). Each descriptor must match info.json's
/// size; each tile must have its geometry's size.
pub fn decode_deepzoom(
    info: &RelightInfo,
    read: &mut ReadFolderFile<'_>,
) -> Result<FloatMaps, InterchangeError> {
    let wrap = |file: &str| {
        let file = file.to_string();
        move |source: RelightWebError| InterchangeError::RelightWeb {
            file: file.clone(),
            source,
        }
    };
    let (w, h, material) = check_info(info).map_err(wrap("info.json"))?;
    let mut maps = FloatMaps::zeros(w, h);
    for image in 0..NPLANES / 3 {
        let rgb = deepzoom_plane(w, h, image, read)?;
        put_samples(&mut maps, &material, image, &rgb);
    }
    Ok(maps)
}

/// Plane image `image` of a Deep Zoom folder (w × h × 3 bytes), assembled
/// from its full-resolution level's tile cores; its descriptor must say
/// w × h and each tile must have its geometry's size.
fn deepzoom_plane(
    w: u32,
    h: u32,
    image: usize,
    read: &mut ReadFolderFile<'_>,
) -> Result<Vec<u8>, InterchangeError> {
    let wrap = |file: &str| {
        let file = file.to_string();
        move |source: RelightWebError| InterchangeError::RelightWeb {
            file: file.clone(),
            source,
        }
    };
    let name = dzi_name(image);
    let text = read(&name, MAX_DZI_BYTES)?;
    let (dz, format) = DeepZoom::parse_dzi(&text, &name).map_err(wrap(&name))?;
    if (dz.width, dz.height) != (w, h) {
        return Err(wrap(&name)(RelightWebError::BadDzi {
            file: name.clone(),
            reason: format!("its size is {}×{}, info.json says {w}×{h}", dz.width, dz.height),
        }));
    }
    let top = dz.top_level();
    let (cols, rows) = dz.tile_counts(top).expect("top level");
    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    for y in 0..rows {
        for x in 0..cols {
            let region = dz.tile_region(top, x, y).expect("inside the level");
            let path = tile_path(image, top, x, y, &format);
            let bytes = read(&path, MAX_PLANE_BYTES)?;
            let tile =
                decode_image(&bytes, format == "jpg", region.w, region.h, &path).map_err(wrap(&path))?;
            // copy the core: the overlap is the neighbours' texels again
            let (cx, cy) = (x * dz.tile_size, y * dz.tile_size);
            let cw = dz.tile_size.min(w - cx);
            let ch = dz.tile_size.min(h - cy);
            for row in 0..ch {
                let src_row = (cy + row - region.y) as usize;
                let src = (src_row * region.w as usize + (cx - region.x) as usize) * 3;
                let dst = ((cy + row) as usize * w as usize + cx as usize) * 3;
                let len = cw as usize * 3;
                rgb[dst..dst + len].copy_from_slice(&tile[src..src + len]);
            }
        }
    }
    Ok(rgb)
}

/// Checks `info.json` (already parsed) and returns its size and dequantisation.
pub fn check_info(info: &RelightInfo) -> Result<(u32, u32, Material), RelightWebError> {
    if info.kind != "ptm" || info.colorspace != "lrgb" || info.nplanes != NPLANES {
        return Err(RelightWebError::Unsupported(format!(
            "type \"{}\", colorspace \"{}\", {} planes",
            short(&info.kind),
            short(&info.colorspace),
            info.nplanes
        )));
    }
    check_planes(info, NPLANES, MAX_TEXELS)
}

/// Whether `info.json` describes per-channel HSH of order 3 (`type: "hsh"`,
/// `colorspace: "rgb"`, 27 planes), what [`read_hsh_folder`] reads.
pub fn is_hsh(info: &RelightInfo) -> bool {
    info.kind == "hsh"
}

/// Checks a `type: "hsh"` `info.json`: `colorspace: "rgb"` and 27 planes (the
/// format's order-3 HSH, the one its viewers evaluate), at most
/// [`MAX_HSH_TEXELS`] texels.
pub fn check_hsh_info(info: &RelightInfo) -> Result<(u32, u32, Material), RelightWebError> {
    use super::relight_hsh::HSH_PLANES;
    if info.kind != "hsh" || info.colorspace != "rgb" || info.nplanes != HSH_PLANES {
        return Err(RelightWebError::Unsupported(format!(
            "type \"{}\", colorspace \"{}\", {} planes (an HSH folder is type \"hsh\", colorspace \"rgb\", {HSH_PLANES} planes)",
            short(&info.kind),
            short(&info.colorspace),
            info.nplanes
        )));
    }
    check_planes(info, HSH_PLANES, MAX_HSH_TEXELS)
}

/// The largest `type: "hsh"` folder read: 2^26 texels (8192²), as its 27
/// coefficients per texel are held in f32 (108 bytes per texel).
pub const MAX_HSH_TEXELS: u64 = 1 << 26;

/// The checks every layout shares: the plane format, the size (at most
/// `max_texels`) and one material of `nplanes` finite scales and biases.
fn check_planes(
    info: &RelightInfo,
    nplanes: usize,
    max_texels: u64,
) -> Result<(u32, u32, Material), RelightWebError> {
    if !matches!(info.format.as_str(), "jpg" | "png") {
        return Err(RelightWebError::Unsupported(format!(
            "plane format \"{}\"",
            short(&info.format)
        )));
    }
    let texels = info.width.saturating_mul(info.height);
    if texels == 0 || texels > max_texels {
        return Err(RelightWebError::BadSize {
            width: info.width,
            height: info.height,
        });
    }
    let material = info
        .materials
        .first()
        .ok_or_else(|| RelightWebError::BadInfo("no materials".into()))?;
    if material.scale.len() != nplanes || material.bias.len() != nplanes {
        return Err(RelightWebError::BadInfo(format!(
            "materials[0] has {} scales and {} biases, {nplanes} planes need {nplanes} of each",
            material.scale.len(),
            material.bias.len()
        )));
    }
    if material
        .scale
        .iter()
        .chain(&material.bias)
        .any(|v| !v.is_finite())
    {
        return Err(RelightWebError::BadInfo("a scale or bias is not finite".into()));
    }
    Ok((info.width as u32, info.height as u32, material.clone()))
}

/// Input echoed in errors, cut to 40 characters.
fn short(s: &str) -> String {
    s.chars().take(40).collect()
}

/// The maps of a web-format folder: its `info.json` and the bytes of
/// `plane_0`..`plane_2` (in the info's `format`). Every plane must decode to
/// info.json's size.
pub fn decode(info: &RelightInfo, planes: &[Vec<u8>]) -> Result<FloatMaps, RelightWebError> {
    let (w, h, material) = check_info(info)?;
    if planes.len() != NPLANES / 3 {
        return Err(RelightWebError::BadInfo(format!(
            "{} plane images, expected 3",
            planes.len()
        )));
    }
    let mut maps = FloatMaps::zeros(w, h);
    for (image, bytes) in planes.iter().enumerate() {
        let file = format!("plane_{image}.{}", info.format);
        let rgb = decode_image_sized(bytes, info.format == "jpg", (w, h, "info.json says"), &file)?;
        put_samples(&mut maps, &material, image, &rgb);
    }
    Ok(maps)
}

/// Stores the dequantised values of plane image `image` (w·h·3 bytes) in `maps`.
fn put_samples(maps: &mut FloatMaps, material: &Material, image: usize, rgb: &[u8]) {
    let n = maps.width as usize * maps.height as usize;
    for t in 0..n {
        for c in 0..3 {
            let j = image * 3 + c;
            let v = (f32::from(rgb[t * 3 + c]) / 255.0 - material.bias[j]) * material.scale[j];
            if j < 3 {
                maps.color[t * 3 + j] = v;
            } else {
                maps.coef[t * TERMS + WEB_TO_RELUME[j - 3]] = v;
            }
        }
    }
}

/// Decodes one plane or tile image (JPEG or PNG) that must be `w`×`h`, to RGB bytes.
fn decode_image(bytes: &[u8], jpeg: bool, w: u32, h: u32, file: &str) -> Result<Vec<u8>, RelightWebError> {
    decode_image_sized(bytes, jpeg, (w, h, "expected"), file)
}

/// [`decode_image`], the size's source named in the error (`info.json says`).
fn decode_image_sized(
    bytes: &[u8],
    jpeg: bool,
    (w, h, says): (u32, u32, &str),
    file: &str,
) -> Result<Vec<u8>, RelightWebError> {
    let bad = |reason: String| RelightWebError::BadPlane {
        file: file.to_string(),
        reason,
    };
    if jpeg && !ends_with_eoi(bytes) {
        return Err(bad("truncated JPEG (no end-of-image marker)".into()));
    }
    let open = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| bad(e.to_string()))
    };
    // the header first: an image of another size is refused before decoding
    let (pw, ph) = open()?.into_dimensions().map_err(|e| bad(e.to_string()))?;
    if (pw, ph) != (w, h) {
        return Err(bad(format!("it is {pw}×{ph}, {says} {w}×{h}")));
    }
    if jpeg && bytes.starts_with(&[0xFF, 0xD8]) {
        return super::decode_jpeg_rgb(bytes, w, h).map_err(bad);
    }
    let mut reader = open()?;
    reader.limits(limits_for(w as usize * h as usize));
    Ok(reader
        .decode()
        .map_err(|e| bad(e.to_string()))?
        .into_rgb8()
        .into_raw())
}

/// A whole JPEG ends with its end-of-image marker (trailing zero padding
/// aside); the decoder would fill a truncated scan with grey instead of failing.
fn ends_with_eoi(bytes: &[u8]) -> bool {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    end >= 2 && bytes[end - 2..end] == [0xFF, 0xD9]
}

fn limits_for(texels: usize) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(texels as u64 * 4 + (64 << 20));
    limits
}

fn io(file: &Path) -> impl Fn(std::io::Error) -> InterchangeError + '_ {
    move |source| InterchangeError::Io {
        file: file.display().to_string(),
        source,
    }
}

fn web(file: &Path) -> impl Fn(RelightWebError) -> InterchangeError + '_ {
    move |source| InterchangeError::RelightWeb {
        file: file.display().to_string(),
        source,
    }
}

/// Reads at most `limit` bytes of `path`, refusing a larger file before reading it.
fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>, InterchangeError> {
    let len = std::fs::metadata(path).map_err(io(path))?.len();
    if len > limit {
        return Err(InterchangeError::Io {
            file: path.display().to_string(),
            source: std::io::Error::other(format!("{len} bytes, more than the limit of {limit}")),
        });
    }
    std::fs::read(path).map_err(io(path))
}

/// Reads a web-format folder (the folder, or its `info.json`).
pub fn read_folder(path: &Path) -> Result<FloatMaps, InterchangeError> {
    read_folder_with_normals(path).map(|(maps, _)| maps)
}

/// Reads a web-format folder (the folder, or its `info.json`) and its
/// `normals.png` when it has one: the maps and the unit normals.
pub fn read_folder_with_normals(path: &Path) -> Result<(FloatMaps, Option<UnitNormals>), InterchangeError> {
    let dir = if path.is_dir() {
        path.to_path_buf()
    } else {
        path.parent().unwrap_or(Path::new(".")).to_path_buf()
    };
    let maps = read_planes(path)?;
    let file = dir.join(NORMALS_FILE);
    if !file.exists() {
        return Ok((maps, None));
    }
    let bytes = read_limited(&file, MAX_PLANE_BYTES)?;
    let normals = decode_normals_png(&bytes, maps.width, maps.height).map_err(web(&dir))?;
    Ok((maps, Some(normals)))
}

/// The maps of a web-format folder's planes (either layout).
fn read_planes(path: &Path) -> Result<FloatMaps, InterchangeError> {
    let (dir, info_path, info) = read_info(path)?;
    check_info(&info).map_err(web(&info_path))?;
    // the image layout has plane_0.jpg; the Deep Zoom layout plane_0.dzi
    if is_deepzoom(&dir, &info) {
        return decode_deepzoom(&info, &mut |name, limit| read_limited(&dir.join(name), limit));
    }
    let mut planes = Vec::with_capacity(3);
    for image in 0..NPLANES / 3 {
        let file = dir.join(format!("plane_{image}.{}", info.format));
        planes.push(read_limited(&file, MAX_PLANE_BYTES)?);
    }
    decode(&info, &planes).map_err(web(&dir))
}

/// Whether a folder is in the Deep Zoom layout: it has `plane_0.dzi` and
/// not the image layout's `plane_0.jpg` (or `.png`).
fn is_deepzoom(dir: &Path, info: &RelightInfo) -> bool {
    !dir.join(format!("plane_0.{}", info.format)).exists() && dir.join(dzi_name(0)).exists()
}

/// A web-format folder's (the folder, or its `info.json`) folder, the
/// path of its `info.json`, and the parsed `info.json` (not yet checked).
pub fn read_info(path: &Path) -> Result<(PathBuf, PathBuf, RelightInfo), InterchangeError> {
    let (dir, info_path): (PathBuf, PathBuf) = if path.is_dir() {
        (path.to_path_buf(), path.join("info.json"))
    } else {
        (
            path.parent().unwrap_or(Path::new(".")).to_path_buf(),
            path.to_path_buf(),
        )
    };
    let text = read_limited(&info_path, MAX_INFO_BYTES)?;
    let info: RelightInfo = serde_json::from_slice(&text)
        .map_err(|e| RelightWebError::BadInfo(e.to_string()))
        .map_err(web(&info_path))?;
    Ok((dir, info_path, info))
}

/// Reads a `type: "hsh"` folder (either layout; the folder or its
/// `info.json`) as it is: every texel's 27 coefficients, term j of channel
/// c being plane 3·j + c, value = (q/255 − bias)·scale, in relume's units
/// and order (rung 4 in HSH order 3, docs/INTERCHANGE.md §2). The plane
/// images are decoded one at a time (each checked against info.json's
/// size before it is decoded).
pub fn read_hsh_folder(path: &Path) -> Result<super::HshTexels, InterchangeError> {
    use super::relight_hsh::{HSH_PLANES, HSH_TERMS};
    let (dir, info_path, info) = read_info(path)?;
    let (w, h, material) = check_hsh_info(&info).map_err(web(&info_path))?;
    let deepzoom = is_deepzoom(&dir, &info);
    let n = w as usize * h as usize;
    let mut coefs = vec![0f32; n * HSH_PLANES];
    let mut read = |name: &str, limit: u64| read_limited(&dir.join(name), limit);
    for j in 0..HSH_TERMS {
        let rgb = if deepzoom {
            deepzoom_plane(w, h, j, &mut read)?
        } else {
            let name = format!("plane_{j}.{}", info.format);
            let bytes = read(&name, MAX_PLANE_BYTES)?;
            decode_image_sized(&bytes, info.format == "jpg", (w, h, "info.json says"), &name)
                .map_err(web(&dir))?
        };
        for (texel, q) in coefs.chunks_exact_mut(HSH_PLANES).zip(rgb.chunks_exact(3)) {
            for c in 0..3 {
                let p = 3 * j + c;
                texel[c * HSH_TERMS + j] = (f32::from(q[c]) / 255.0 - material.bias[p]) * material.scale[p];
            }
        }
    }
    Ok(super::HshTexels {
        width: w,
        height: h,
        basis: crate::model::ladder::Basis::Hsh9,
        coefs,
        lights: Vec::new(),
        origin: "relight:hsh/rgb".into(),
    })
}

/// Writes the web-format folder of `maps` to `dir`, which must not exist or
/// be empty: written into a temporary folder beside it (files 0644 under the
/// umask, the folder 0755), then renamed, so a failed export leaves nothing.
/// With `normals` (unit, the size of `maps`), `normals.png` too.
pub fn write_folder(
    maps: &FloatMaps,
    normals: Option<&[[f32; 3]]>,
    quality: u8,
    lights: &[crate::model::LightDir],
    dir: &Path,
) -> Result<(), InterchangeError> {
    let mut folder = encode(maps, quality, lights).map_err(web(dir))?;
    if let Some(n) = normals {
        add_normals(&mut folder, n).map_err(web(dir))?;
    }
    write_encoded(&folder, dir)
}

/// Writes the Deep Zoom folder of a stored mip chain (see [`encode_deepzoom`])
/// to `dir`, as [`write_folder`] does; `normals` (unit, the size of
/// `levels[0]`) as one `normals.png`.
pub fn write_deepzoom_folder(
    levels: &[crate::model::QuantMaps],
    normals: Option<&[[f32; 3]]>,
    tile_size: u32,
    overlap: u32,
    quality: u8,
    lights: &[crate::model::LightDir],
    dir: &Path,
) -> Result<(), InterchangeError> {
    let mut folder = encode_deepzoom(levels, tile_size, overlap, quality, lights).map_err(web(dir))?;
    if let Some(n) = normals {
        add_normals(&mut folder, n).map_err(web(dir))?;
    }
    write_encoded(&folder, dir)
}

/// Writes the Deep Zoom folder [`encode_deepzoom_tiles`] makes of `tile`,
/// with `normals.png` when `normals` are given (the finest level's size).
#[allow(clippy::too_many_arguments)]
pub fn write_deepzoom_folder_tiles(
    dz: &DeepZoom,
    params: &crate::model::QuantParams,
    normals: Option<&[[f32; 3]]>,
    quality: u8,
    lights: &[crate::model::LightDir],
    dir: &Path,
    tile: impl FnMut(u32, u32, u32) -> Result<FloatMaps, RelightWebError>,
) -> Result<(), InterchangeError> {
    let mut folder = encode_deepzoom_tiles(dz, params, quality, lights, tile).map_err(web(dir))?;
    if let Some(n) = normals {
        add_normals(&mut folder, n).map_err(web(dir))?;
    }
    write_encoded(&folder, dir)
}

/// Writes an encoded folder (file names may hold `/`) through a temporary
/// folder and a rename; `dir` must not exist or be empty.
pub(super) fn write_encoded(folder: &RelightFolder, dir: &Path) -> Result<(), InterchangeError> {
    if dir.exists() {
        let empty = std::fs::read_dir(dir).map_err(io(dir))?.next().is_none();
        if !empty {
            return Err(InterchangeError::Io {
                file: dir.display().to_string(),
                source: std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "the folder exists and is not empty; remove it or name another",
                ),
            });
        }
    }
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".relume-web-")
        .tempdir_in(&parent)
        .map_err(io(&parent))?;
    let info = serde_json::to_vec_pretty(&folder.info).map_err(|e| io(dir)(std::io::Error::other(e)))?;
    // files by the crate's one writer and file mode (docs: `atomic_file`)
    crate::atomic_file::write_bytes(&tmp.path().join("info.json"), &info).map_err(io(tmp.path()))?;
    for (name, bytes) in &folder.files {
        let path = tmp.path().join(name);
        if let Some(parent) = path.parent().filter(|p| !p.exists()) {
            std::fs::create_dir_all(parent).map_err(io(parent))?;
        }
        crate::atomic_file::write_bytes(&path, bytes).map_err(io(tmp.path()))?;
    }
    // a temporary folder is private (0700); the export is readable like its files
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o755))
            .map_err(io(tmp.path()))?;
    }
    if dir.exists() {
        std::fs::remove_dir(dir).map_err(io(dir))?;
    }
    let kept = tmp.keep();
    std::fs::rename(&kept, dir).map_err(|e| {
        let _ = std::fs::remove_dir_all(&kept);
        io(dir)(e)
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_reorder_relume_terms_into_the_web_order() {
        let mut maps = FloatMaps::zeros(1, 1);
        maps.color.copy_from_slice(&[0.5, 0.25, 0.125]);
        // relume order (lu², lv², lu·lv, lu, lv, 1)
        maps.coef.copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let p = web_planes(&maps).unwrap()[0];
        assert_eq!(&p[..3], &[1.0, 0.5, 0.25]);
        // web order (1, lu, lv, lu², lu·lv, lv²), times the colour's max 0.5
        assert_eq!(&p[3..], &[3.0, 2.0, 2.5, 0.5, 1.5, 1.0]);
    }

    #[test]
    fn quality_tables_follow_the_ijg_scaling() {
        assert_eq!(luma_table(50)[0], 16);
        assert_eq!(luma_table(100), [1; 64]);
        assert_eq!(luma_table(95)[0], 2); // 16 · 10 / 100 rounded
        assert_eq!(luma_table(1)[63], 255);
    }

    #[test]
    fn the_jpeg_planes_are_not_colour_converted() {
        // Three unrelated values per texel survive almost unchanged only when
        // the decoder does not treat them as YCbCr.
        let (w, h) = (16u16, 8u16);
        let samples: Vec<u8> = (0..w as usize * h as usize)
            .flat_map(|t| [(t * 7 % 256) as u8, 200, 10])
            .collect();
        let jpeg = encode_rgb_plane(&samples, w, h, 100).unwrap();
        assert!(!jpeg.windows(4).any(|x| x == b"JFIF"));
        let rgb = image::load_from_memory(&jpeg).unwrap().into_rgb8();
        let worst = rgb
            .as_raw()
            .iter()
            .zip(&samples)
            .map(|(&a, &b)| (i32::from(a) - i32::from(b)).abs())
            .max()
            .unwrap();
        assert!(worst <= 3, "worst difference {worst}");
    }

    #[test]
    fn bad_info_is_refused_with_its_reason() {
        let good = RelightInfo {
            width: 4,
            height: 2,
            format: "jpg".into(),
            kind: "ptm".into(),
            colorspace: "lrgb".into(),
            nplanes: 9,
            quality: Some(95),
            materials: vec![Material {
                scale: vec![1.0; 9],
                bias: vec![0.0; 9],
            }],
            lights: vec![],
        };
        assert!(check_info(&good).is_ok());
        let hsh = RelightInfo {
            kind: "hsh".into(),
            ..good.clone()
        };
        assert!(matches!(check_info(&hsh), Err(RelightWebError::Unsupported(m)) if m.contains("hsh")));
        let huge = RelightInfo {
            width: 1 << 20,
            height: 1 << 20,
            ..good.clone()
        };
        assert!(matches!(check_info(&huge), Err(RelightWebError::BadSize { .. })));
        let short_material = RelightInfo {
            materials: vec![Material {
                scale: vec![1.0; 3],
                bias: vec![0.0; 9],
            }],
            ..good.clone()
        };
        assert!(
            matches!(check_info(&short_material), Err(RelightWebError::BadInfo(m)) if m.contains("3 scales"))
        );
        let none = RelightInfo {
            materials: vec![],
            ..good
        };
        assert!(matches!(check_info(&none), Err(RelightWebError::BadInfo(_))));
    }
}
