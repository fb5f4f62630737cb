//! Relit images to file bytes: PNG (8 or 16-bit), JPEG, WebP and float OpenEXR.
//!
//! A [`RelitImage`] holds RGB values ≥ 0 in the texture's value space. Integer
//! formats quantise them as `q = round(clamp(v, 0, 1) · (2^b − 1))`, after
//! encoding with the sRGB transfer function when the space is
//! [`ValueSpace::Linear`] (integer image files are expected to be sRGB-encoded;
//! in the default `Encoded` space the values already are). [`to_u8`] returns
//! exactly the 8-bit samples every 8-bit format is given.
//!
//! EXR is written as 32-bit float R, G, B with the values as they are, in the
//! model's value space: linear for `--linear` and EXR captures, the file's
//! encoded values otherwise (EXR readers assume linear, so an `Encoded` texture
//! looks as its source photos did only in 8/16-bit outputs).
//!
//! Encoders: PNG by the `image` crate's `PngEncoder` (the `png` crate, fast
//! deflate, adaptive filter); JPEG by the pure-Rust `jpeg-encoder` crate
//! (AVX2), or with the `libjpeg-turbo` feature by libjpeg-turbo (the
//! `turbojpeg` crate, built from its vendored source; baseline, SIMD; 2.5×
//! faster on a relit tile, but its build needs cmake and nasm), with the given
//! quality, 4:2:0 chroma below quality 95 and 4:4:4 from 95; WebP by `image`'s `WebPEncoder`
//! (`image-webp`), which in image 0.25 is **lossless only**, so WebP has no
//! quality setting; EXR by the `exr` crate (RLE, lossless).
//!
//! This module only makes bytes; files are written by the callers through
//! `atomic_file`.

use std::io::Cursor;
use std::path::Path;
use std::str::FromStr;
use std::sync::OnceLock;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::codecs::webp::WebPEncoder;
use image::{ExtendedColorType, ImageEncoder};

use crate::model::image::linear_to_srgb;
use crate::model::{RelitImage, ValueSpace};

/// JPEG quality used when a format is chosen by name or extension alone.
pub const DEFAULT_JPEG_QUALITY: u8 = 90;

/// Errors of relit-image output.
#[derive(Debug, thiserror::Error)]
pub enum ImageOutError {
    /// A format name or file extension that is not png, jpg/jpeg, webp or exr.
    #[error("unknown image format '{0}' (use png, jpg, jpeg, webp or exr)")]
    UnknownFormat(String),
    /// A JPEG quality outside 1..=100.
    #[error("JPEG quality {0} is outside 1..=100")]
    BadQuality(u8),
    /// The image has zero width or height.
    #[error("the image is empty ({width}×{height})")]
    EmptyImage { width: u32, height: u32 },
    /// The sample buffer does not hold width × height × 3 values.
    #[error("the image is {width}×{height} but holds {values} values (expected {expected})")]
    SizeMismatch {
        width: u32,
        height: u32,
        values: usize,
        expected: usize,
    },
    /// The image is larger than the format can hold (JPEG: 65535 per side, WebP: 16383).
    #[error("a {width}×{height} image is too large for {format}")]
    TooLarge {
        width: u32,
        height: u32,
        format: &'static str,
    },
    /// The `image` crate's encoder failed.
    #[error("{format} encoding failed: {source}")]
    Encode {
        format: &'static str,
        #[source]
        source: image::ImageError,
    },
    /// libjpeg-turbo (the `turbojpeg` crate) refused or failed.
    #[cfg(feature = "libjpeg-turbo")]
    #[error("JPEG encoding failed: {0}")]
    Jpeg(#[source] turbojpeg::Error),
    /// The `jpeg-encoder` crate refused or failed.
    #[cfg(not(feature = "libjpeg-turbo"))]
    #[error("JPEG encoding failed: {0}")]
    Jpeg(#[source] jpeg_encoder::EncodingError),
    /// The `exr` crate's encoder failed.
    #[error("EXR encoding failed: {0}")]
    Exr(#[source] exr::error::Error),
}

#[cfg(feature = "libjpeg-turbo")]
thread_local! {
    /// One libjpeg-turbo compressor per thread (CPU-pool threads encode many
    /// tiles; creating a compressor costs about as much as a small encode).
    static JPEG: std::cell::RefCell<Option<turbojpeg::Compressor>> = const { std::cell::RefCell::new(None) };
}

/// Baseline JPEG of interleaved RGB8 by libjpeg-turbo: 4:2:0 chroma
/// (libjpeg's default, half the encoder's work) except at quality ≥ 95,
/// where whoever asks wants the colour edges kept. `quality` and the size
/// are checked by the caller.
#[cfg(feature = "libjpeg-turbo")]
fn encode_jpeg(rgb: &[u8], w: u32, h: u32, quality: u8) -> Result<Vec<u8>, ImageOutError> {
    JPEG.with(|cell| {
        let mut slot = cell.borrow_mut();
        let compressor = match slot.as_mut() {
            Some(c) => c,
            None => slot.insert(turbojpeg::Compressor::new().map_err(ImageOutError::Jpeg)?),
        };
        compressor
            .set_quality(quality as i32)
            .map_err(ImageOutError::Jpeg)?;
        compressor
            .set_subsamp(if quality >= 95 {
                turbojpeg::Subsamp::None
            } else {
                turbojpeg::Subsamp::Sub2x2
            })
            .map_err(ImageOutError::Jpeg)?;
        let image = turbojpeg::Image {
            pixels: rgb,
            width: w as usize,
            pitch: w as usize * 3,
            height: h as usize,
            format: turbojpeg::PixelFormat::RGB,
        };
        compressor.compress_to_vec(image).map_err(ImageOutError::Jpeg)
    })
}

/// Baseline JPEG of interleaved RGB8 by `jpeg-encoder`, with the same chroma
/// choice as the libjpeg-turbo path. `quality` and the size are checked by the
/// caller.
#[cfg(not(feature = "libjpeg-turbo"))]
fn encode_jpeg(rgb: &[u8], w: u32, h: u32, quality: u8) -> Result<Vec<u8>, ImageOutError> {
    let mut out = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut out, quality);
    enc.set_sampling_factor(if quality >= 95 {
        jpeg_encoder::SamplingFactor::F_1_1
    } else {
        jpeg_encoder::SamplingFactor::F_2_2
    });
    enc.encode(rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .map_err(ImageOutError::Jpeg)?;
    Ok(out)
}

/// An output image format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum OutputFormat {
    /// 8-bit RGB PNG.
    Png8,
    /// 16-bit RGB PNG.
    Png16,
    /// Baseline JPEG, quality 1..=100.
    Jpeg { quality: u8 },
    /// Lossless 8-bit RGB WebP (the only WebP the pure-Rust encoder writes).
    Webp,
    /// 32-bit float RGB OpenEXR, values unquantised in the model's space.
    Exr,
}

impl OutputFormat {
    /// The format of a file extension (case-insensitive, without the dot):
    /// png (8-bit), jpg/jpeg (quality [`DEFAULT_JPEG_QUALITY`]), webp, exr.
    pub fn from_extension(ext: &str) -> Option<OutputFormat> {
        match ext.to_ascii_lowercase().as_str() {
            "png" => Some(OutputFormat::Png8),
            "jpg" | "jpeg" => Some(OutputFormat::Jpeg {
                quality: DEFAULT_JPEG_QUALITY,
            }),
            "webp" => Some(OutputFormat::Webp),
            "exr" => Some(OutputFormat::Exr),
            _ => None,
        }
    }

    /// The format for an output path by its extension; `bits16` selects 16-bit
    /// PNG and is ignored by the other formats (JPEG and WebP are 8-bit, EXR float).
    pub fn from_path(path: &Path, bits16: bool) -> Result<OutputFormat, ImageOutError> {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        match OutputFormat::from_extension(ext) {
            Some(OutputFormat::Png8) if bits16 => Ok(OutputFormat::Png16),
            Some(f) => Ok(f),
            None => Err(ImageOutError::UnknownFormat(path.display().to_string())),
        }
    }

    /// The MIME type of the encoded bytes.
    pub fn content_type(self) -> &'static str {
        match self {
            OutputFormat::Png8 | OutputFormat::Png16 => "image/png",
            OutputFormat::Jpeg { .. } => "image/jpeg",
            OutputFormat::Webp => "image/webp",
            OutputFormat::Exr => "image/x-exr",
        }
    }

    /// The usual file extension.
    pub fn extension(self) -> &'static str {
        match self {
            OutputFormat::Png8 | OutputFormat::Png16 => "png",
            OutputFormat::Jpeg { .. } => "jpg",
            OutputFormat::Webp => "webp",
            OutputFormat::Exr => "exr",
        }
    }

    fn name(self) -> &'static str {
        match self {
            OutputFormat::Png8 | OutputFormat::Png16 => "PNG",
            OutputFormat::Jpeg { .. } => "JPEG",
            OutputFormat::Webp => "WebP",
            OutputFormat::Exr => "EXR",
        }
    }
}

impl FromStr for OutputFormat {
    type Err = ImageOutError;

    /// Parses png, png16, jpg, jpeg, webp, exr (case-insensitive).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let name = s.trim();
        if name.eq_ignore_ascii_case("png16") {
            return Ok(OutputFormat::Png16);
        }
        OutputFormat::from_extension(name).ok_or_else(|| ImageOutError::UnknownFormat(name.to_string()))
    }
}

/// The 8-bit samples written for `img` (RGB interleaved, row 0 at the top):
/// `round(clamp(v, 0, 1) · 255)` of the value, sRGB-encoded first when `space`
/// is `Linear`. NaN maps to 0.
pub fn to_u8(img: &RelitImage, space: ValueSpace) -> Vec<u8> {
    let mut out = vec![0u8; img.rgb.len()];
    to_u8_into(&img.rgb, space, &mut out);
    out
}

/// [`to_u8`] of a run of values into `out` (of the same length), for
/// producers that write 8-bit samples without a float image.
pub fn to_u8_into(values: &[f32], space: ValueSpace, out: &mut [u8]) {
    match space {
        ValueSpace::Encoded => {
            for (o, &v) in out.iter_mut().zip(values) {
                *o = encoded_u8(v);
            }
        }
        ValueSpace::Linear => {
            let to_u8 = linear_u8();
            for (o, &v) in out.iter_mut().zip(values) {
                *o = to_u8(v);
            }
        }
    }
}

/// The 8-bit sample of one `Encoded` value, as [`to_u8`] writes it:
/// round(clamp(v, 0, 1) · 255), NaN to 0. Branch-free (selects, min, a
/// truncating conversion), so a loop of it vectorises; for producers that
/// fuse it into their own loop (the relighter, row by row).
#[inline(always)]
pub fn encoded_u8(v: f32) -> u8 {
    quantise_u8(v)
}

/// The 8-bit sample of one `Linear` value, as [`to_u8`] writes it (sRGB
/// encoded through the exact table), for producers that fuse it into their
/// own loop.
pub fn linear_u8() -> impl Fn(f32) -> u8 + Copy {
    let table = srgb_u8_table();
    move |v| linear_to_srgb_u8(v, table)
}

/// The 16-bit samples written for `img`, as [`to_u8`] with 65535 for 255.
pub fn to_u16(img: &RelitImage, space: ValueSpace) -> Vec<u16> {
    let top = 65535.0f32;
    img.rgb
        .iter()
        .map(|&v| {
            let v = clamp01(v);
            let v = match space {
                ValueSpace::Encoded => v,
                ValueSpace::Linear => clamp01(linear_to_srgb(v)),
            };
            round_non_negative(v * top) as u16
        })
        .collect()
}

/// Encodes `img` (values in `space`) as the bytes of a `format` file.
pub fn encode(img: &RelitImage, space: ValueSpace, format: OutputFormat) -> Result<Vec<u8>, ImageOutError> {
    check_image(img)?;
    let (w, h) = (img.width, img.height);
    match format {
        OutputFormat::Png16 => {
            // PngEncoder takes 16-bit samples in native byte order.
            let bytes: Vec<u8> = to_u16(img, space).iter().flat_map(|q| q.to_ne_bytes()).collect();
            let mut out = Vec::new();
            let enc = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
            enc.write_image(&bytes, w, h, ExtendedColorType::Rgb16)
                .map_err(|source| ImageOutError::Encode {
                    format: format.name(),
                    source,
                })?;
            Ok(out)
        }
        OutputFormat::Exr => encode_exr(img),
        OutputFormat::Png8 | OutputFormat::Jpeg { .. } | OutputFormat::Webp => {
            encode_rgb8(&to_u8(img, space), w, h, format)
        }
    }
}

/// Encodes 8-bit RGB samples (interleaved, row 0 at the top; what [`to_u8`]
/// gives) as a PNG, JPEG or WebP file; the 16-bit and float formats need the
/// values ([`encode`]).
pub fn encode_rgb8(rgb: &[u8], w: u32, h: u32, format: OutputFormat) -> Result<Vec<u8>, ImageOutError> {
    if w == 0 || h == 0 {
        return Err(ImageOutError::EmptyImage { width: w, height: h });
    }
    let expected = (w as usize)
        .checked_mul(h as usize)
        .and_then(|n| n.checked_mul(3));
    if expected != Some(rgb.len()) {
        return Err(ImageOutError::SizeMismatch {
            width: w,
            height: h,
            values: rgb.len(),
            expected: expected.unwrap_or(usize::MAX),
        });
    }
    let mut out = Vec::new();
    let image_err = |source| ImageOutError::Encode {
        format: format.name(),
        source,
    };
    match format {
        OutputFormat::Png8 => {
            let enc = PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive);
            enc.write_image(rgb, w, h, ExtendedColorType::Rgb8)
                .map_err(image_err)?;
        }
        OutputFormat::Jpeg { quality } => {
            if !(1..=100).contains(&quality) {
                return Err(ImageOutError::BadQuality(quality));
            }
            if w > 65535 || h > 65535 {
                return Err(ImageOutError::TooLarge {
                    width: w,
                    height: h,
                    format: "JPEG",
                });
            }
            out = encode_jpeg(rgb, w, h, quality)?;
        }
        OutputFormat::Webp => {
            if w > 16383 || h > 16383 {
                return Err(ImageOutError::TooLarge {
                    width: w,
                    height: h,
                    format: "WebP",
                });
            }
            let enc = WebPEncoder::new_lossless(&mut out);
            enc.encode(rgb, w, h, ExtendedColorType::Rgb8)
                .map_err(image_err)?;
        }
        OutputFormat::Png16 | OutputFormat::Exr => {
            return Err(ImageOutError::UnknownFormat(format!(
                "{} from 8-bit samples",
                format.name()
            )))
        }
    }
    Ok(out)
}

fn check_image(img: &RelitImage) -> Result<(), ImageOutError> {
    if img.width == 0 || img.height == 0 {
        return Err(ImageOutError::EmptyImage {
            width: img.width,
            height: img.height,
        });
    }
    let expected = (img.width as usize)
        .checked_mul(img.height as usize)
        .and_then(|n| n.checked_mul(3));
    if expected != Some(img.rgb.len()) {
        return Err(ImageOutError::SizeMismatch {
            width: img.width,
            height: img.height,
            values: img.rgb.len(),
            expected: expected.unwrap_or(usize::MAX),
        });
    }
    Ok(())
}

fn encode_exr(img: &RelitImage) -> Result<Vec<u8>, ImageOutError> {
    use exr::prelude::*;
    let w = img.width as usize;
    let rgb = &img.rgb;
    let channels = SpecificChannels::rgb(|pos: Vec2<usize>| {
        let i = (pos.y() * w + pos.x()) * 3;
        (rgb[i], rgb[i + 1], rgb[i + 2])
    });
    let image = Image::from_encoded_channels((w, img.height as usize), Encoding::FAST_LOSSLESS, channels);
    let mut cursor = Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut cursor)
        .map_err(ImageOutError::Exr)?;
    Ok(cursor.into_inner())
}

#[inline(always)]
fn clamp01(v: f32) -> f32 {
    if v > 0.0 {
        v.min(1.0)
    } else {
        0.0 // also NaN
    }
}

/// `x.round()` for finite x ≥ 0 (halves away from zero), without the libm call
/// `f32::round` compiles to on baseline x86-64, so loops vectorise. Exact: the
/// fractional part x − trunc(x) of an f32 is itself an f32.
#[inline(always)]
fn round_non_negative(x: f32) -> u32 {
    let t = x as u32;
    t + ((x - t as f32) >= 0.5) as u32
}

/// round(clamp01(v) · 255), halves up, as [`round_non_negative`] rounds, in
/// a form that vectorises to a few AVX2 instructions: AVX2 has no f32 → u32
/// conversion, and the saturating `as u32` costs more than the rest of the
/// relighting (measured 3.4× slower over a 256² tile). Here floor(x) and the
/// half-up step stay in f32 (exact: x − floor(x) is an f32), and the integer
/// r ∈ [0, 255] is read from the low mantissa bits of r + 2^23, which is exact
/// for integers below 2^23.
#[inline(always)]
fn quantise_u8(v: f32) -> u8 {
    let x = clamp01(v) * 255.0;
    let t = x.floor();
    let r = t + if x - t >= 0.5 { 1.0 } else { 0.0 };
    (r + 8_388_608.0).to_bits() as u8
}

/// The direct definition of a Linear-space 8-bit sample.
#[inline]
fn linear_to_srgb_u8_direct(v: f32) -> u8 {
    quantise_u8(linear_to_srgb(clamp01(v)))
}

/// Exact table form of [`linear_to_srgb_u8_direct`], replacing a `powf` per
/// sample by a lookup and at most a couple of compares.
struct SrgbTable {
    /// thresholds[q] is the smallest f32 in [0, 1] whose direct code is ≥ q + 1
    /// (q = 0..254), found by bisection on the bit pattern of the direct
    /// function itself, so the table reproduces it exactly (it is monotone:
    /// powf, scaling and rounding are).
    thresholds: [f32; 255],
    /// start[i] = the code of i / BUCKETS: a lower bound for every v in the bucket.
    start: Vec<u8>,
}

/// Buckets of [0, 1]; more than the steepest code density (12.92 · 255 per
/// unit), so a bucket spans at most two codes.
const BUCKETS: usize = 4096;

fn srgb_u8_table() -> &'static SrgbTable {
    static TABLE: OnceLock<SrgbTable> = OnceLock::new();
    TABLE.get_or_init(|| {
        let thresholds: [f32; 255] = std::array::from_fn(|q| {
            let want = q as u8 + 1;
            // invariant: code(lo) < want <= code(hi), on bit patterns of [0, 1]
            let (mut lo, mut hi) = (0u32, 1.0f32.to_bits());
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if linear_to_srgb_u8_direct(f32::from_bits(mid)) >= want {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            f32::from_bits(hi)
        });
        let start = (0..=BUCKETS)
            .map(|i| {
                let v = i as f32 / BUCKETS as f32;
                thresholds.partition_point(|&t| t <= v) as u8
            })
            .collect();
        SrgbTable { thresholds, start }
    })
}

#[inline]
fn linear_to_srgb_u8(v: f32, table: &SrgbTable) -> u8 {
    let v = clamp01(v);
    // v · 4096 is exact (a power of two), so the bucket's start is ≤ v.
    let mut q = table.start[(v * BUCKETS as f32) as usize];
    while q < 255 && v >= table.thresholds[q as usize] {
        q += 1;
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorisable 8-bit rounding equals its definition,
    /// round_non_negative(clamp01(v) · 255), on every f32 within 256 ulps of
    /// each rounding step (k + ½) / 255 and of 0 and 1, and on a stride
    /// through all bit patterns (NaN, infinities, negatives, subnormals).
    /// Checked over all 2^32 patterns once while writing it.
    #[test]
    fn encoded_u8_equals_its_definition() {
        let direct = |v: f32| round_non_negative(clamp01(v) * 255.0) as u8;
        let mut near: Vec<f32> = (0..=255).map(|k| (k as f32 + 0.5) / 255.0).collect();
        near.extend([0.0, 1.0, f32::MIN_POSITIVE]);
        for t in near {
            let bits = t.to_bits();
            for d in 0..256u32 {
                for b in [bits.saturating_sub(d), bits + d] {
                    let v = f32::from_bits(b);
                    assert_eq!(encoded_u8(v), direct(v), "{v:e}");
                    assert_eq!(encoded_u8(-v), direct(-v), "{:e}", -v);
                }
            }
        }
        for b in (0..=u32::MAX).step_by(4099) {
            let v = f32::from_bits(b);
            assert_eq!(encoded_u8(v), direct(v), "{v:e} ({b:#x})");
        }
        for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, -0.0] {
            assert_eq!(encoded_u8(v), direct(v), "{v:e}");
        }
    }

    #[test]
    fn srgb_table_equals_the_direct_formula_around_every_step() {
        let table = srgb_u8_table();
        for &t in table.thresholds.iter() {
            let bits = t.to_bits();
            for d in 0..64u32 {
                for b in [bits.saturating_sub(d), bits + d] {
                    let v = f32::from_bits(b);
                    if v <= 1.0 {
                        assert_eq!(linear_to_srgb_u8(v, table), linear_to_srgb_u8_direct(v), "{v:e}");
                    }
                }
            }
        }
        for i in 0..=1_000_000 {
            let v = i as f32 / 1_000_000.0;
            assert_eq!(linear_to_srgb_u8(v, table), linear_to_srgb_u8_direct(v), "{v}");
        }
        for v in [-1.0, 0.0, f32::NAN, 1.0, 2.0, f32::INFINITY] {
            assert_eq!(linear_to_srgb_u8(v, table), linear_to_srgb_u8_direct(v), "{v}");
        }
    }

    #[test]
    fn fast_rounding_equals_round() {
        let mut x = 0.0f32;
        while x <= 65535.5 {
            for v in [
                x,
                f32::from_bits(x.to_bits() + 1),
                f32::from_bits(x.to_bits().saturating_sub(1)),
            ] {
                assert_eq!(round_non_negative(v), v.round() as u32, "{v:e}");
            }
            x += 0.25;
        }
        assert_eq!(round_non_negative(0.5 - f32::EPSILON / 4.0), 0);
        assert_eq!(round_non_negative(0.5), 1);
    }

    #[test]
    fn format_names_and_extensions() {
        assert_eq!("PNG".parse::<OutputFormat>().unwrap(), OutputFormat::Png8);
        assert_eq!("png16".parse::<OutputFormat>().unwrap(), OutputFormat::Png16);
        assert_eq!(
            "jpeg".parse::<OutputFormat>().unwrap(),
            OutputFormat::Jpeg {
                quality: DEFAULT_JPEG_QUALITY
            }
        );
        assert!(matches!(
            "tiff".parse::<OutputFormat>(),
            Err(ImageOutError::UnknownFormat(n)) if n == "tiff"
        ));
        assert_eq!(
            OutputFormat::from_path(Path::new("a/b.PNG"), true).unwrap(),
            OutputFormat::Png16
        );
        assert_eq!(
            OutputFormat::from_path(Path::new("x.exr"), true).unwrap(),
            OutputFormat::Exr
        );
        assert!(OutputFormat::from_path(Path::new("noext"), false).is_err());
    }

    /// The luma sampling factors of a baseline JPEG's frame header (SOF0).
    fn luma_sampling(jpeg: &[u8]) -> u8 {
        let sof = jpeg
            .windows(2)
            .position(|m| m == [0xFF, 0xC0])
            .expect("a SOF0 marker");
        // marker, length (2), precision, height (2), width (2), components,
        // then the first component's id and its sampling factors
        jpeg[sof + 2 + 2 + 1 + 4 + 1 + 1]
    }

    #[test]
    fn jpeg_decodes_to_its_samples_with_chroma_by_quality() {
        let (w, h) = (67u32, 45u32); // not a multiple of the 16-texel MCU
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                [(x * 3) as u8, (y * 5) as u8, ((x + y) * 2) as u8]
            })
            .collect();
        for (quality, sampling, mean_limit) in [(90u8, 0x22u8, 1.5f64), (95, 0x11, 1.0)] {
            let jpeg = encode_rgb8(&rgb, w, h, OutputFormat::Jpeg { quality }).unwrap();
            assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
            assert_eq!(luma_sampling(&jpeg), sampling, "quality {quality}");
            let back = image::load_from_memory_with_format(&jpeg, image::ImageFormat::Jpeg)
                .unwrap()
                .to_rgb8();
            assert_eq!(back.dimensions(), (w, h));
            let mean = back
                .as_raw()
                .iter()
                .zip(&rgb)
                .map(|(a, b)| a.abs_diff(*b) as f64)
                .sum::<f64>()
                / rgb.len() as f64;
            assert!(mean <= mean_limit, "quality {quality}: mean error {mean}");
        }
        assert!(matches!(
            encode_rgb8(&rgb, w, h, OutputFormat::Jpeg { quality: 0 }),
            Err(ImageOutError::BadQuality(0))
        ));
    }

    /// Not a test: encode time of a relit 256² tile, libjpeg-turbo against
    /// the pure-Rust `jpeg-encoder` crate (AVX2), the default (run with
    /// `--features libjpeg-turbo -- --ignored --nocapture`).
    #[cfg(feature = "libjpeg-turbo")]
    #[test]
    #[ignore]
    fn measure_jpeg_encoders() {
        let (w, h) = (256u32, 256u32);
        let img = RelitImage {
            width: w,
            height: h,
            rgb: (0..w * h * 3)
                .map(|i| ((i * 7919) % 256) as f32 / 255.0 * 0.3 + (i % 768) as f32 / 768.0 * 0.6)
                .collect(),
        };
        let rgb = to_u8(&img, ValueSpace::Encoded);
        let time = |f: &dyn Fn() -> usize| {
            let mut v: Vec<f64> = (0..50)
                .map(|_| {
                    let t = std::time::Instant::now();
                    std::hint::black_box(f());
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            v.sort_by(f64::total_cmp);
            v[25]
        };
        let ours = time(&|| {
            encode_rgb8(&rgb, w, h, OutputFormat::Jpeg { quality: 90 })
                .unwrap()
                .len()
        });
        let theirs = time(&|| {
            let mut out = Vec::new();
            let mut enc = jpeg_encoder::Encoder::new(&mut out, 90);
            enc.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
            enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                .unwrap();
            out.len()
        });
        println!(
            "256² JPEG q90 4:2:0: libjpeg-turbo {ours:.3} ms, jpeg-encoder {theirs:.3} ms (medians of 50)"
        );
    }
}
