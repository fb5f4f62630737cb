//! HP Polynomial Texture Maps (`.ptm`, version `PTM_1.2`): export as
//! `PTM_FORMAT_LRGB`, import of `PTM_FORMAT_LRGB`, `PTM_FORMAT_RGB`,
//! `PTM_FORMAT_LUM` and the JPEG-compressed `PTM_FORMAT_JPEG_LRGB` and
//! `PTM_FORMAT_JPEG_RGB` (their tables and streams: [`super::ptm_jpeg`]).
//!
//! # File layout
//! An ASCII header of whitespace-separated tokens (on one line or several):
//! `PTM_1.2`, the format name, width, height, six scale floats, six bias
//! integers; the last bias is followed by optional spaces/tabs and one line
//! break (`\n` or `\r\n`), then the binary body, whose length must match
//! exactly:
//! - `PTM_FORMAT_LRGB`: w·h·6 coefficient bytes (a0..a5 per pixel), then w·h·3
//!   RGB bytes;
//! - `PTM_FORMAT_RGB`: three blocks of w·h·6 coefficient bytes, for R, then G,
//!   then B (the layout RTIViewer and the PTM 1.2 format document use);
//! - `PTM_FORMAT_LUM`: w·h·6 coefficient bytes, luminance only (imported with
//!   a white colour map);
//! - `PTM_FORMAT_JPEG_LRGB` / `PTM_FORMAT_JPEG_RGB`: more header tables, then
//!   one grayscale JPEG stream per plane (see [`super::ptm_jpeg`]); decoded,
//!   they give exactly the LRGB / RGB body above.
//!
//! In every block **rows are stored bottom row first**: the first row in the
//! file is relume's row h − 1, the last row is relume's row 0 (the top).
//! Coefficients decode as a_j = (raw_j − bias_j) · scale_j.
//!
//! # Units
//! PTM viewers (RTIViewer, the HP and PTMlib tools) evaluate the polynomial in
//! 8-bit units: for LRGB, output byte = L · rgb / 255 with L = Σ a_j basis_j, so
//! L = 255 means "full brightness"; for RGB each channel's polynomial is the
//! output byte directly. relume works in [0, 1], with C = base · f. Hence on
//! export rgb = round(255 · base) and a_j = 255 · k_j (so L · rgb/255 = 255 ·
//! base · f, the 8-bit value of C), and on import k_j = a_j / 255.
//!
//! # Quantisation on export
//! PTM needs 8-bit codes and an INTEGER bias per plane, where relume's own
//! quantisation uses a real bias. With value = (q − β)·s and β an integer, the
//! 256 codes are the multiples n·s, n ∈ [−β, 255 − β], so a plane of range
//! [min, max] needs span/s + 1 ≤ 255 in the worst alignment: the scale is
//! span/255 when the lattice happens to fit and span/254 otherwise, i.e. the
//! step is at most 0.4 % coarser than with a real bias. Each coefficient then
//! moves by at most s/2 (in 8-bit units; s/510 in relume's units), the colour
//! by at most 1/510. β is kept within ±2^23 (so q − β is exact in f32 readers),
//! which only matters for planes whose span is below 2^-15 of their magnitude.
//! Colour maps are renormalised per texel to max channel 1 before writing
//! (relume's convention already; this only changes maps that break it).
//!
//! # Import
//! LRGB: base = rgb / max(rgb) (max channel 1), k = a/255 · max(rgb)/255, so
//! base · f equals the viewer's output exactly; black texels keep k = a/255.
//! RGB: the per-channel 6×3 coefficient matrix K is reduced to relume's
//! colour × luminance form by its best rank-1 factor over the hemisphere of
//! lights (metric G = [`hemisphere_gram`]): base ∝ the top eigenvector of KᵀGK
//! (max channel 1, negative channels clipped to 0), k = K·base / |base|².
//!
//! # Untrusted input
//! Header tokens are limited to 64 bytes; width and height must be non-zero
//! with w·h ≤ [`MAX_TEXELS`]; scales must be finite and scale × bias may not
//! push any decoded coefficient past f32::MAX/4; the file length must equal
//! header + body before anything is allocated. Errors name the header field or
//! the byte count; file-level wrappers in [`super`] add the file name.

use std::path::Path;

use crate::model::basis::TERMS;
use crate::model::fit::top_eigenvector;
use crate::model::lightset::hemisphere_gram;
use crate::model::quantise::{encode_color, Bits, PlaneQuant};
use crate::model::FloatMaps;

/// The largest accepted texel count, 2^28 (a 16384 × 16384 map).
pub const MAX_TEXELS: u64 = 1 << 28;

/// Longest header token accepted (numbers and names are far shorter).
const MAX_TOKEN: usize = 64;

/// The header must end within this many bytes (real headers are ~100 bytes).
pub const MAX_HEADER: usize = 4096;

/// The version token every supported file starts with.
pub const PTM_VERSION: &str = "PTM_1.2";

/// Errors of PTM parsing and writing (the caller adds the file name).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PtmError {
    /// A JPEG PTM's per-plane tables that contradict each other or the size.
    #[error("the PTM's JPEG plane {plane} {problem}")]
    StreamTable { plane: String, problem: String },
    /// A JPEG plane that uses motion compensation (transform 2 or a motion vector).
    #[error("the PTM's JPEG plane {plane} uses motion compensation, which relume does not support (no public reader defines it)")]
    MotionCompensation { plane: String },
    /// A JPEG stream that does not decode, or not to one w×h grayscale plane.
    #[error("the PTM's JPEG stream for plane {plane} is not usable: {problem}")]
    Jpeg { plane: String, problem: String },
    /// A side-information record pointing outside the plane.
    #[error(
        "the PTM's side information of JPEG plane {plane} names texel {index}, but the plane has {texels}"
    )]
    SideInformation { plane: String, index: u64, texels: u64 },
    /// The data does not start with the `PTM_1.2` token.
    #[error("not a PTM_1.2 file (it starts with '{found}')")]
    NotPtm { found: String },
    /// A PTM format other than LRGB, RGB, LUM, JPEG_LRGB and JPEG_RGB (e.g. JPEGLS or LUT).
    #[error(
        "PTM format '{0}' is not supported (only PTM_FORMAT_LRGB, _RGB, _LUM, _JPEG_LRGB and _JPEG_RGB)"
    )]
    UnsupportedFormat(String),
    /// The header ends before the named field.
    #[error("the PTM header ends before the {field}")]
    TruncatedHeader { field: &'static str },
    /// A header token longer than any valid field.
    #[error("the PTM header token for the {field} at byte {offset} is longer than {MAX_TOKEN} bytes")]
    TokenTooLong { field: &'static str, offset: usize },
    /// A header field that does not parse as what it must be.
    #[error("the PTM {field} '{token}' at byte {offset} is not {expected}")]
    BadNumber {
        field: &'static str,
        token: String,
        offset: usize,
        expected: &'static str,
    },
    /// Width or height is zero.
    #[error("the PTM is {width}×{height}: width and height must be at least 1")]
    EmptySize { width: u32, height: u32 },
    /// More than [`MAX_TEXELS`] texels.
    #[error("the PTM is {width}×{height}, more than the {MAX_TEXELS} texels accepted")]
    TooLarge { width: u32, height: u32 },
    /// More texels than the caller's limit (e.g. the service's pixels per image).
    #[error("the PTM is {width}×{height}, more than the {limit} texels allowed here")]
    TooManyTexels { width: u32, height: u32, limit: u64 },
    /// A scale/bias pair that decodes to coefficients beyond f32::MAX/4.
    #[error("PTM scale {scale} and bias {bias} of coefficient a{term} give out-of-range values")]
    CoefficientRange { term: usize, scale: f32, bias: i32 },
    /// No complete header within the first [`MAX_HEADER`] bytes.
    #[error("the PTM header is longer than {MAX_HEADER} bytes")]
    HeaderTooLong,
    /// The last bias is not followed by a line break.
    #[error("the PTM header does not end with a line break after the biases (byte {offset})")]
    NoHeaderEnd { offset: usize },
    /// The data after the header is not exactly the size the header implies.
    #[error("the PTM body is {found} bytes, but a {width}×{height} {format} needs exactly {expected}")]
    BodyLength {
        width: u32,
        height: u32,
        format: &'static str,
        expected: u64,
        found: u64,
    },
    /// Maps to export that are empty, too large or whose buffers disagree with their size.
    #[error("cannot export these maps as PTM: {0}")]
    BadMaps(String),
}

/// The coefficient layouts understood.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PtmFormat {
    /// Six luminance coefficients per pixel plus an RGB colour.
    Lrgb,
    /// Six coefficients per pixel for each of R, G, B.
    Rgb,
    /// Six luminance coefficients per pixel, no colour.
    Lum,
    /// LRGB as nine grayscale JPEG planes.
    JpegLrgb,
    /// RGB as eighteen grayscale JPEG planes.
    JpegRgb,
}

impl PtmFormat {
    pub fn name(self) -> &'static str {
        match self {
            PtmFormat::Lrgb => "PTM_FORMAT_LRGB",
            PtmFormat::Rgb => "PTM_FORMAT_RGB",
            PtmFormat::Lum => "PTM_FORMAT_LUM",
            PtmFormat::JpegLrgb => "PTM_FORMAT_JPEG_LRGB",
            PtmFormat::JpegRgb => "PTM_FORMAT_JPEG_RGB",
        }
    }

    /// Body bytes per texel of the uncompressed layout.
    fn bytes_per_texel(self) -> u64 {
        match self {
            PtmFormat::Lrgb | PtmFormat::JpegLrgb => 9,
            PtmFormat::Rgb | PtmFormat::JpegRgb => 18,
            PtmFormat::Lum => 6,
        }
    }
}

/// A parsed, validated PTM header.
#[derive(Clone, Debug, PartialEq)]
pub struct PtmHeader {
    pub format: PtmFormat,
    pub width: u32,
    pub height: u32,
    /// scale_j of a_j = (raw_j − bias_j) · scale_j.
    pub scale: [f32; TERMS],
    pub bias: [i32; TERMS],
    /// The JPEG formats' per-plane tables (None for the uncompressed ones).
    pub jpeg: Option<super::ptm_jpeg::JpegTables>,
    /// Byte offset of the body (just after the header's final line break).
    pub data_offset: usize,
}

impl PtmHeader {
    pub fn texels(&self) -> u64 {
        self.width as u64 * self.height as u64
    }

    /// Length of the body the header announces.
    pub fn body_len(&self) -> u64 {
        match &self.jpeg {
            Some(tables) => tables.body_len(),
            None => self.texels() * self.format.bytes_per_texel(),
        }
    }

    /// Total file length the header announces.
    pub fn file_len(&self) -> u64 {
        self.data_offset as u64 + self.body_len()
    }

    /// Coefficient j of a raw byte, in the PTM's 8-bit units.
    #[inline]
    fn decode(&self, j: usize, raw: u8) -> f64 {
        (raw as f64 - self.bias[j] as f64) * self.scale[j] as f64
    }
}

/// Parses and validates the header of a PTM. `bytes` may be the whole file or
/// just its first [`MAX_HEADER`] bytes; the body length is checked by [`read`],
/// not here.
pub fn read_header(bytes: &[u8]) -> Result<PtmHeader, PtmError> {
    let view = &bytes[..bytes.len().min(MAX_HEADER)];
    match parse_header(view) {
        Err(PtmError::TruncatedHeader { .. } | PtmError::NoHeaderEnd { .. }) if bytes.len() > MAX_HEADER => {
            Err(PtmError::HeaderTooLong)
        }
        other => other,
    }
}

fn parse_header(bytes: &[u8]) -> Result<PtmHeader, PtmError> {
    let mut tokens = Tokens { bytes, pos: 0 };
    let (version, _) = match tokens.next("version") {
        Ok(t) => t,
        Err(PtmError::TokenTooLong { .. }) | Err(PtmError::TruncatedHeader { .. }) => {
            return Err(PtmError::NotPtm {
                found: printable_prefix(bytes),
            })
        }
        Err(e) => return Err(e),
    };
    if version != PTM_VERSION.as_bytes() {
        return Err(PtmError::NotPtm {
            found: printable_prefix(bytes),
        });
    }
    let (name, _) = tokens.next("format name")?;
    let format = match name {
        b"PTM_FORMAT_LRGB" => PtmFormat::Lrgb,
        b"PTM_FORMAT_RGB" => PtmFormat::Rgb,
        b"PTM_FORMAT_LUM" => PtmFormat::Lum,
        b"PTM_FORMAT_JPEG_LRGB" => PtmFormat::JpegLrgb,
        b"PTM_FORMAT_JPEG_RGB" => PtmFormat::JpegRgb,
        other => {
            return Err(PtmError::UnsupportedFormat(
                String::from_utf8_lossy(other).into_owned(),
            ))
        }
    };
    let width: u32 = tokens.number("width", "a whole number")?;
    let height: u32 = tokens.number("height", "a whole number")?;
    if width == 0 || height == 0 {
        return Err(PtmError::EmptySize { width, height });
    }
    if width as u64 * height as u64 > MAX_TEXELS {
        return Err(PtmError::TooLarge { width, height });
    }
    const SCALE: [&str; TERMS] = [
        "scale a0", "scale a1", "scale a2", "scale a3", "scale a4", "scale a5",
    ];
    const BIAS: [&str; TERMS] = ["bias a0", "bias a1", "bias a2", "bias a3", "bias a4", "bias a5"];
    let mut scale = [0f32; TERMS];
    for (j, s) in scale.iter_mut().enumerate() {
        let offset = tokens.peek_offset();
        let v: f32 = tokens.number(SCALE[j], "a finite number")?;
        if !v.is_finite() {
            return Err(PtmError::BadNumber {
                field: SCALE[j],
                token: v.to_string(),
                offset,
                expected: "a finite number",
            });
        }
        *s = v;
    }
    let mut bias = [0i32; TERMS];
    for (j, b) in bias.iter_mut().enumerate() {
        *b = tokens.number(BIAS[j], "an integer")?;
    }
    for j in 0..TERMS {
        let reach = (bias[j] as f64).abs().max((255.0 - bias[j] as f64).abs()) * (scale[j] as f64).abs();
        if reach > f32::MAX as f64 / 4.0 {
            return Err(PtmError::CoefficientRange {
                term: j,
                scale: scale[j],
                bias: bias[j],
            });
        }
    }
    let jpeg = match super::ptm_jpeg::plane_count(format) {
        0 => None,
        n => {
            let tables = jpeg_tables(&mut tokens, format, n)?;
            tables.validate(format, width as u64 * height as u64)?;
            Some(tables)
        }
    };
    // The header ends at the line break after the last bias (or JPEG table).
    let mut p = tokens.pos;
    while p < bytes.len() && (bytes[p] == b' ' || bytes[p] == b'\t') {
        p += 1;
    }
    let data_offset = match (bytes.get(p), bytes.get(p + 1)) {
        (Some(b'\n'), _) => p + 1,
        (Some(b'\r'), Some(b'\n')) => p + 2,
        _ => return Err(PtmError::NoHeaderEnd { offset: p }),
    };
    Ok(PtmHeader {
        format,
        width,
        height,
        scale,
        bias,
        jpeg,
        data_offset,
    })
}

/// The JPEG formats' tables after the biases (layout: [`super::ptm_jpeg`]).
fn jpeg_tables(
    tokens: &mut Tokens,
    format: PtmFormat,
    n: usize,
) -> Result<super::ptm_jpeg::JpegTables, PtmError> {
    use super::ptm_jpeg::MAX_STREAM_BYTES;
    let quality: i32 = tokens.number("compression parameter", "an integer")?;
    let mut ints = |field: &'static str| -> Result<Vec<i32>, PtmError> {
        (0..n).map(|_| tokens.number(field, "an integer")).collect()
    };
    let transforms = ints("transform")?;
    let mx = ints("motion vector x")?;
    let my = ints("motion vector y")?;
    let order = ints("order")?;
    let reference = ints("reference plane")?;
    let sizes = ints("compressed size")?;
    let side = ints("side information size")?;
    let range = |field: &'static str, v: &[i32], lo: i64, hi: i64| -> Result<(), PtmError> {
        match v.iter().position(|&x| (x as i64) < lo || x as i64 > hi) {
            Some(i) => Err(PtmError::StreamTable {
                plane: super::ptm_jpeg::plane_name(format, i),
                problem: format!("has {field} {}, outside {lo}..={hi}", v[i]),
            }),
            None => Ok(()),
        }
    };
    range("order", &order, 0, n as i64 - 1)?;
    range("reference plane", &reference, -1, n as i64 - 1)?;
    range("compressed size", &sizes, 0, MAX_STREAM_BYTES as i64)?;
    range("side information size", &side, 0, MAX_STREAM_BYTES as i64)?;
    Ok(super::ptm_jpeg::JpegTables {
        quality,
        transforms,
        motion: mx.into_iter().zip(my).collect(),
        order: order.into_iter().map(|o| o as usize).collect(),
        reference: reference.into_iter().map(|r| usize::try_from(r).ok()).collect(),
        sizes: sizes.into_iter().map(|s| s as u64).collect(),
        side_sizes: side.into_iter().map(|s| s as u64).collect(),
    })
}

/// Reads a whole PTM (any supported format) into relume's maps (row 0 at the top).
pub fn read(bytes: &[u8]) -> Result<FloatMaps, PtmError> {
    let header = read_header(bytes)?;
    let found = (bytes.len() - header.data_offset) as u64;
    if found != header.body_len() {
        return Err(PtmError::BodyLength {
            width: header.width,
            height: header.height,
            format: header.format.name(),
            expected: header.body_len(),
            found,
        });
    }
    let body = &bytes[header.data_offset..];
    let decoded;
    let body = match &header.jpeg {
        Some(tables) => {
            decoded = super::ptm_jpeg::decode_body(header.format, header.width, header.height, tables, body)?;
            &decoded[..]
        }
        None => body,
    };
    Ok(match header.format {
        PtmFormat::Lrgb | PtmFormat::JpegLrgb => decode_lrgb(&header, body),
        PtmFormat::Rgb | PtmFormat::JpegRgb => decode_rgb(&header, body),
        PtmFormat::Lum => decode_lum(&header, body),
    })
}

/// Luminance only: a white colour map (max channel 1) and k = a / 255.
fn decode_lum(header: &PtmHeader, body: &[u8]) -> FloatMaps {
    let (w, h) = (header.width as usize, header.height as usize);
    let mut maps = FloatMaps::zeros(header.width, header.height);
    maps.color.fill(1.0);
    for r in 0..h {
        for x in 0..w {
            let t = texel_of_file_row(header, r, x);
            let raw = &body[(r * w + x) * TERMS..(r * w + x + 1) * TERMS];
            for j in 0..TERMS {
                maps.coef[t * TERMS + j] = (header.decode(j, raw[j]) / 255.0) as f32;
            }
        }
    }
    maps
}

/// The texel index in relume's frame of pixel x of the r-th row in the file.
#[inline]
fn texel_of_file_row(header: &PtmHeader, r: usize, x: usize) -> usize {
    let (w, h) = (header.width as usize, header.height as usize);
    (h - 1 - r) * w + x
}

fn decode_lrgb(header: &PtmHeader, body: &[u8]) -> FloatMaps {
    let (w, h) = (header.width as usize, header.height as usize);
    let n = w * h;
    let mut maps = FloatMaps::zeros(header.width, header.height);
    let (coef_block, rgb_block) = body.split_at(n * TERMS);
    for r in 0..h {
        for x in 0..w {
            let t = texel_of_file_row(header, r, x);
            let src = r * w + x;
            let rgb = &rgb_block[src * 3..src * 3 + 3];
            let raw = &coef_block[src * TERMS..src * TERMS + TERMS];
            let top = rgb.iter().copied().max().unwrap_or(0);
            // k = a/255 · max/255, base = rgb/max: base · f = (a · basis) · rgb / 255²
            let gain = if top > 0 {
                top as f64 / (255.0 * 255.0)
            } else {
                1.0 / 255.0
            };
            for j in 0..TERMS {
                maps.coef[t * TERMS + j] = (header.decode(j, raw[j]) * gain) as f32;
            }
            if top > 0 {
                for c in 0..3 {
                    maps.color[t * 3 + c] = rgb[c] as f32 / top as f32;
                }
            }
        }
    }
    maps
}

fn decode_rgb(header: &PtmHeader, body: &[u8]) -> FloatMaps {
    let (w, h) = (header.width as usize, header.height as usize);
    let n = w * h;
    let g = hemisphere_gram();
    let mut maps = FloatMaps::zeros(header.width, header.height);
    for r in 0..h {
        for x in 0..w {
            let t = texel_of_file_row(header, r, x);
            let src = r * w + x;
            // K[c][j], relume units ([0, 1] output)
            let k: [[f64; TERMS]; 3] = std::array::from_fn(|c| {
                let raw = &body[c * n * TERMS + src * TERMS..c * n * TERMS + src * TERMS + TERMS];
                std::array::from_fn(|j| header.decode(j, raw[j]) / 255.0)
            });
            let (base, kf) = rank1_factor(&k, &g);
            for c in 0..3 {
                maps.color[t * 3 + c] = base[c] as f32;
            }
            for j in 0..TERMS {
                maps.coef[t * TERMS + j] = kf[j] as f32;
            }
        }
    }
    maps
}

/// Best rank-1 factor K ≈ k · baseᵀ in the metric G: base ∝ top eigenvector of
/// KᵀGK with max channel 1 (negative channels clipped), k = K·base / |base|².
/// A texel with no positive colour direction gets base 0 and k 0.
pub(crate) fn rank1_factor(
    k: &[[f64; TERMS]; 3],
    g: &nalgebra::SMatrix<f64, TERMS, TERMS>,
) -> ([f64; 3], [f64; TERMS]) {
    let gk: [[f64; TERMS]; 3] =
        std::array::from_fn(|c| std::array::from_fn(|i| (0..TERMS).map(|j| g[(i, j)] * k[c][j]).sum()));
    let s: [[f64; 3]; 3] =
        std::array::from_fn(|c| std::array::from_fn(|d| (0..TERMS).map(|j| k[c][j] * gk[d][j]).sum()));
    let base = match top_eigenvector(&s) {
        Some(u) => {
            let m = u[0].max(u[1]).max(u[2]);
            if m > 0.0 {
                u.map(|v| (v / m).max(0.0))
            } else {
                [0.0; 3]
            }
        }
        None => [0.0; 3],
    };
    let n2 = base.iter().map(|b| b * b).sum::<f64>();
    if n2 <= 0.0 {
        return ([0.0; 3], [0.0; TERMS]);
    }
    let kf = std::array::from_fn(|j| (0..3).map(|c| base[c] * k[c][j]).sum::<f64>() / n2);
    (base, kf)
}

/// The PTM quantisation of one plane of values (8-bit units): scale and integer
/// bias such that every value in [min, max] is within scale/2 of a code.
/// Returns (scale, bias); an empty or non-finite range gives (1, 0).
pub fn plane_quant(min: f64, max: f64) -> (f32, i32) {
    if !(min.is_finite() && max.is_finite()) || max < min {
        return (1.0, 0);
    }
    let span = max - min;
    let mag = min.abs().max(max.abs());
    if mag == 0.0 {
        return (1.0, 0);
    }
    // |value / scale| ≤ 2^23 keeps the bias within ±2^23.
    let floor = mag / f64::from(1u32 << 23);
    let fits = |s: f64| (max / s).ceil() - (min / s).floor() <= 255.0;
    for divisor in [255.0, 254.0, 253.0] {
        let mut s = (span / divisor).max(floor) as f32;
        if s <= 0.0 || !s.is_finite() {
            continue;
        }
        // The f32 scale is what readers use: check the lattice with it, widen by ulps.
        for _ in 0..4 {
            if fits(s as f64) {
                let bias = -(min / s as f64).floor();
                return (s, bias as i32);
            }
            s = f32::from_bits(s.to_bits() + 1);
        }
    }
    // Unreachable for finite inputs (span/253 always fits); keep a safe answer.
    ((mag / 127.0) as f32, 128)
}

/// Writes maps as a `PTM_FORMAT_LRGB` file (bytes). See the module docs for
/// the units, the integer-bias quantisation and its error.
pub fn write_lrgb(maps: &FloatMaps) -> Result<Vec<u8>, PtmError> {
    let n = check_maps(maps)?;
    let (w, h) = (maps.width as usize, maps.height as usize);

    // Per texel: base with max channel 1, and a = 255 · k · max (8-bit units).
    let mut base = vec![0f32; n * 3];
    let mut a = vec![0f64; n * TERMS];
    for t in 0..n {
        let c = &maps.color[t * 3..t * 3 + 3];
        let m = c.iter().copied().filter(|v| v.is_finite()).fold(0f32, f32::max);
        let gain = if m > 0.0 { m as f64 } else { 1.0 };
        for ch in 0..3 {
            base[t * 3 + ch] = if m > 0.0 && c[ch].is_finite() {
                c[ch] / m
            } else {
                0.0
            };
        }
        for j in 0..TERMS {
            a[t * TERMS + j] = 255.0 * gain * maps.coef[t * TERMS + j] as f64;
        }
    }
    let mut quant = [(1f32, 0i32); TERMS];
    for (j, q) in quant.iter_mut().enumerate() {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in a.iter().skip(j).step_by(TERMS).filter(|v| v.is_finite()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        *q = plane_quant(lo, hi);
    }

    let mut out = Vec::with_capacity(256 + n * 9);
    let scales: Vec<String> = quant.iter().map(|(s, _)| s.to_string()).collect();
    let biases: Vec<String> = quant.iter().map(|(_, b)| b.to_string()).collect();
    out.extend_from_slice(
        format!(
            "{PTM_VERSION}\nPTM_FORMAT_LRGB\n{w}\n{h}\n{}\n{}\n",
            scales.join(" "),
            biases.join(" ")
        )
        .as_bytes(),
    );
    let planes: [PlaneQuant; TERMS] = std::array::from_fn(|j| PlaneQuant {
        scale: quant[j].0,
        bias: quant[j].1 as f32,
    });
    for r in 0..h {
        let y = h - 1 - r;
        for t in y * w..y * w + w {
            for j in 0..TERMS {
                let v = a[t * TERMS + j];
                // NaN coefficients map to the code of 0, like relume's own quantiser.
                out.push(planes[j].encode(v as f32, Bits::B8) as u8);
            }
        }
    }
    for r in 0..h {
        let y = h - 1 - r;
        for t in y * w..y * w + w {
            for c in 0..3 {
                out.push(encode_color(base[t * 3 + c], Bits::B8) as u8);
            }
        }
    }
    Ok(out)
}

/// Checks that maps can be exported; returns their texel count.
fn check_maps(maps: &FloatMaps) -> Result<usize, PtmError> {
    if maps.width == 0 || maps.height == 0 {
        return Err(PtmError::BadMaps(format!(
            "they are empty ({}×{})",
            maps.width, maps.height
        )));
    }
    let texels = maps.width as u64 * maps.height as u64;
    if texels > MAX_TEXELS {
        return Err(PtmError::BadMaps(format!(
            "{}×{} is more than the {MAX_TEXELS} texels a PTM may have here",
            maps.width, maps.height
        )));
    }
    let n = texels as usize;
    if maps.color.len() != n * 3 || maps.coef.len() != n * TERMS {
        return Err(PtmError::BadMaps(format!(
            "{}×{} maps hold {} colour and {} coefficient values (expected {} and {})",
            maps.width,
            maps.height,
            maps.color.len(),
            maps.coef.len(),
            n * 3,
            n * TERMS
        )));
    }
    Ok(n)
}

/// The start of `bytes` as printable text, for "not a PTM" messages.
fn printable_prefix(bytes: &[u8]) -> String {
    bytes
        .iter()
        .take(16)
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '?'
            }
        })
        .collect()
}

/// Whitespace-separated header tokens with their byte offsets.
struct Tokens<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Tokens<'a> {
    fn skip_space(&mut self) {
        while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn peek_offset(&mut self) -> usize {
        self.skip_space();
        self.pos
    }

    fn next(&mut self, field: &'static str) -> Result<(&'a [u8], usize), PtmError> {
        self.skip_space();
        let start = self.pos;
        if start >= self.bytes.len() {
            return Err(PtmError::TruncatedHeader { field });
        }
        while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
            if self.pos - start > MAX_TOKEN {
                return Err(PtmError::TokenTooLong { field, offset: start });
            }
        }
        Ok((&self.bytes[start..self.pos], start))
    }

    fn number<T: std::str::FromStr>(
        &mut self,
        field: &'static str,
        expected: &'static str,
    ) -> Result<T, PtmError> {
        let (token, offset) = self.next(field)?;
        std::str::from_utf8(token)
            .ok()
            .and_then(|s| s.parse::<T>().ok())
            .ok_or_else(|| PtmError::BadNumber {
                field,
                token: String::from_utf8_lossy(token).into_owned(),
                offset,
                expected,
            })
    }
}

/// Reads a PTM file: the header first (from the file's first bytes), the file
/// length checked against it, then the whole file.
pub fn read_file(path: &Path) -> Result<FloatMaps, super::InterchangeError> {
    let ptm = |source| super::InterchangeError::Ptm {
        file: super::file_name(path),
        source,
    };
    let check = |head: &[u8], len: u64| -> Result<(), PtmError> {
        let header = read_header(head)?;
        if len != header.file_len() {
            return Err(PtmError::BodyLength {
                width: header.width,
                height: header.height,
                format: header.format.name(),
                expected: header.body_len(),
                found: len.saturating_sub(header.data_offset as u64),
            });
        }
        Ok(())
    };
    let bytes = super::read_sized(path, MAX_HEADER as u64 + 1, check, ptm)?;
    read(&bytes).map_err(ptm)
}

/// Writes maps as a `PTM_FORMAT_LRGB` file, through a temporary file and a rename.
pub fn write_lrgb_file(maps: &FloatMaps, path: &Path) -> Result<(), super::InterchangeError> {
    let bytes = write_lrgb(maps).map_err(|source| super::InterchangeError::Ptm {
        file: super::file_name(path),
        source,
    })?;
    super::write_file(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_quant_covers_the_range_with_an_integer_bias() {
        for (lo, hi) in [
            (0.0, 255.0),
            (-3.0, 7.5),
            (0.2, 1.0),
            (-1e-3, -1e-4),
            (100.0, 100.0),
            (-5.0, -5.0),
            (1e6, 1e6 + 1e-3),
            (-1e30, 1e30),
        ] {
            let (s, b) = plane_quant(lo, hi);
            assert!(s > 0.0 && s.is_finite(), "{lo}..{hi}: {s}");
            let q = PlaneQuant {
                scale: s,
                bias: b as f32,
            };
            for i in 0..=200 {
                let v = lo + (hi - lo) * i as f64 / 200.0;
                let back = q.decode(q.encode(v as f32, Bits::B8)) as f64;
                let tol = s as f64 * 0.5 * (1.0 + 1e-5) + v.abs() * 1e-6;
                assert!(
                    (back - v).abs() <= tol,
                    "{lo}..{hi}: {v} -> {back} (scale {s}, bias {b})"
                );
            }
            // no more than 0.4 % coarser than the real-bias step
            if hi > lo && (hi - lo) > lo.abs().max(hi.abs()) * 1e-6 {
                assert!(s as f64 <= (hi - lo) / 253.99, "{lo}..{hi}: {s}");
            }
        }
        assert_eq!(plane_quant(f64::INFINITY, f64::INFINITY), (1.0, 0));
        assert_eq!(plane_quant(0.0, 0.0), (1.0, 0));
    }

    #[test]
    fn rank1_factor_of_an_exact_product() {
        let g = hemisphere_gram();
        let kf = [0.1, -0.2, 0.05, 0.3, -0.1, 0.6];
        let base = [0.5, 1.0, 0.25];
        let k: [[f64; TERMS]; 3] = std::array::from_fn(|c| std::array::from_fn(|j| base[c] * kf[j]));
        let (b, f) = rank1_factor(&k, &g);
        for c in 0..3 {
            assert!((b[c] - base[c]).abs() < 1e-12, "{b:?}");
        }
        for j in 0..TERMS {
            assert!((f[j] - kf[j]).abs() < 1e-12, "{f:?}");
        }
        assert_eq!(rank1_factor(&[[0.0; TERMS]; 3], &g), ([0.0; 3], [0.0; TERMS]));
    }
}
