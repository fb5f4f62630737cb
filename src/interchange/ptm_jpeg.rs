//! The JPEG-compressed PTM variants, `PTM_FORMAT_JPEG_LRGB` and
//! `PTM_FORMAT_JPEG_RGB`: their extra header tables and the reconstruction of
//! the uncompressed body from the JPEG streams (see docs/INTERCHANGE.md §1).
//!
//! After the six biases the header holds, one whitespace-separated list each:
//! the compression parameter (the JPEG quality, one integer), then n integers
//! for each of: transform, motion vector x, motion vector y, order, reference
//! plane, compressed size, side-information size; n = 9 for JPEG_LRGB
//! (planes a0..a5, R, G, B) and 18 for JPEG_RGB (a0..a5 of R, then of G, then
//! of B). The body is, for plane 0, 1, … in turn, its grayscale JPEG stream
//! (compressed size bytes) followed by its side information (side size bytes).
//!
//! Planes are reconstructed in `order` (plane i is the order[i]-th decoded).
//! A plane with a reference r ≥ 0 was coded as a prediction residual:
//! value = (decoded + ref − 128) mod 256, with ref = 255 − ref when its
//! transform is 1 (plane inversion). Then its side information, records of 5
//! bytes (a big-endian u32 texel index in the JPEG's row order, and the byte),
//! overwrites single texels. JPEG rows run in the file's row order, i.e.
//! bottom row first like the uncompressed body. Transform 2 (motion
//! compensation) and non-zero motion vectors are refused: no public reader
//! defines how the shifted reference is formed.

use super::ptm::{PtmError, PtmFormat};
use image::ImageDecoder;

/// Largest accepted value of one compressed or side-information size.
pub const MAX_STREAM_BYTES: u64 = 1 << 36;

/// A stream may decode to at most this many texels per compressed byte.
/// Baseline JPEG needs at least 2 bits per 8×8 block (ratio 256); this bound
/// refuses decompression bombs before anything is allocated.
pub const MAX_TEXELS_PER_BYTE: u64 = 1024;

/// The per-plane tables of a JPEG PTM header.
#[derive(Clone, Debug, PartialEq)]
pub struct JpegTables {
    /// The compression parameter (the JPEG quality the writer used).
    pub quality: i32,
    /// Per plane: 0 = none, 1 = plane inversion of the reference.
    pub transforms: Vec<i32>,
    /// Per plane: the motion vector (x, y); only (0, 0) is supported.
    pub motion: Vec<(i32, i32)>,
    /// Per plane: its position in the decoding sequence (a permutation of 0..n).
    pub order: Vec<usize>,
    /// Per plane: the plane it is predicted from, if any.
    pub reference: Vec<Option<usize>>,
    /// Per plane: bytes of its JPEG stream.
    pub sizes: Vec<u64>,
    /// Per plane: bytes of its side information (a multiple of 5).
    pub side_sizes: Vec<u64>,
}

impl JpegTables {
    /// Bytes of the body these tables announce.
    pub fn body_len(&self) -> u64 {
        // each term ≤ 2^36 and n ≤ 18: no overflow
        self.sizes.iter().chain(&self.side_sizes).sum()
    }

    /// Checks the tables against each other (sizes are checked when parsed).
    pub fn validate(&self, format: PtmFormat, texels: u64) -> Result<(), PtmError> {
        let n = self.sizes.len();
        let bad = |plane: usize, problem: String| PtmError::StreamTable {
            plane: plane_name(format, plane),
            problem,
        };
        let mut seen = vec![false; n];
        for (i, &o) in self.order.iter().enumerate() {
            if o >= n {
                return Err(bad(i, format!("has order {o}, outside 0..{n}")));
            }
            if std::mem::replace(&mut seen[o], true) {
                return Err(bad(i, format!("has order {o}, which another plane has too")));
            }
        }
        for i in 0..n {
            match self.transforms[i] {
                0 | 1 => {}
                2 => {
                    return Err(PtmError::MotionCompensation {
                        plane: plane_name(format, i),
                    })
                }
                t => return Err(bad(i, format!("has transform {t} (0, 1 or 2 are defined)"))),
            }
            if self.motion[i] != (0, 0) {
                return Err(PtmError::MotionCompensation {
                    plane: plane_name(format, i),
                });
            }
            if let Some(r) = self.reference[i] {
                if r == i {
                    return Err(bad(i, "is predicted from itself".into()));
                }
                if self.order[r] > self.order[i] {
                    return Err(bad(
                        i,
                        format!("is predicted from plane {r}, which is decoded after it"),
                    ));
                }
            }
            if self.side_sizes[i] % 5 != 0 {
                return Err(bad(
                    i,
                    format!(
                        "has {} bytes of side information, not a multiple of 5",
                        self.side_sizes[i]
                    ),
                ));
            }
            if self.sizes[i] == 0 || texels > self.sizes[i].saturating_mul(MAX_TEXELS_PER_BYTE) {
                return Err(bad(
                    i,
                    format!(
                        "has a {}-byte JPEG stream for {texels} texels (more than {MAX_TEXELS_PER_BYTE} texels a byte)",
                        self.sizes[i]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Number of JPEG planes of a JPEG format (0 for the uncompressed ones).
pub fn plane_count(format: PtmFormat) -> usize {
    match format {
        PtmFormat::JpegLrgb => 9,
        PtmFormat::JpegRgb => 18,
        _ => 0,
    }
}

/// A plane's name for messages: "a3", "R", or "G a3".
pub fn plane_name(format: PtmFormat, i: usize) -> String {
    const LRGB: [&str; 9] = ["a0", "a1", "a2", "a3", "a4", "a5", "R", "G", "B"];
    match format {
        PtmFormat::JpegRgb => format!("{} a{} (plane {i})", ["R", "G", "B"][(i / 6).min(2)], i % 6),
        _ => format!("{} (plane {i})", LRGB.get(i).copied().unwrap_or("?")),
    }
}

/// Decodes one grayscale JPEG stream of exactly `width × height` samples.
fn decode_plane(stream: &[u8], width: u32, height: u32, plane: &str) -> Result<Vec<u8>, PtmError> {
    let fail = |problem: String| PtmError::Jpeg {
        plane: plane.to_string(),
        problem,
    };
    let decoder = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(stream))
        .map_err(|e| fail(e.to_string()))?;
    let (w, h) = decoder.dimensions();
    if (w, h) != (width, height) {
        return Err(fail(format!("it is {w}×{h}, the PTM is {width}×{height}")));
    }
    if decoder.color_type() != image::ColorType::L8 {
        return Err(fail(format!(
            "it holds {:?} samples, a PTM plane is one 8-bit grayscale channel",
            decoder.color_type()
        )));
    }
    let mut out = vec![0u8; width as usize * height as usize];
    decoder.read_image(&mut out).map_err(|e| fail(e.to_string()))?;
    Ok(out)
}

/// Reconstructs the uncompressed PTM body (the layout of PTM_FORMAT_LRGB or
/// PTM_FORMAT_RGB, rows bottom-up) from a JPEG PTM's body. `body` must be
/// exactly `tables.body_len()` bytes.
pub fn decode_body(
    format: PtmFormat,
    width: u32,
    height: u32,
    tables: &JpegTables,
    body: &[u8],
) -> Result<Vec<u8>, PtmError> {
    let n = plane_count(format);
    let texels = width as usize * height as usize;
    // where each plane's stream and side information start
    let mut starts = Vec::with_capacity(n);
    let mut pos = 0usize;
    for i in 0..n {
        let s = tables.sizes[i] as usize;
        let side = tables.side_sizes[i] as usize;
        starts.push((pos, pos + s, pos + s + side));
        pos += s + side;
    }
    debug_assert_eq!(pos, body.len());
    let mut sequence = vec![0usize; n];
    for (i, &o) in tables.order.iter().enumerate() {
        sequence[o] = i;
    }
    let mut planes: Vec<Vec<u8>> = vec![Vec::new(); n];
    for &i in &sequence {
        let name = plane_name(format, i);
        let (a, b, c) = starts[i];
        let mut plane = decode_plane(&body[a..b], width, height, &name)?;
        if let Some(r) = tables.reference[i] {
            let invert = tables.transforms[i] == 1;
            for (v, &rv) in plane.iter_mut().zip(&planes[r]) {
                let rv = if invert { 255 - rv } else { rv };
                *v = v.wrapping_add(rv).wrapping_sub(128);
            }
        }
        for rec in body[b..c].chunks_exact(5) {
            let at = u32::from_be_bytes([rec[0], rec[1], rec[2], rec[3]]) as usize;
            if at >= texels {
                return Err(PtmError::SideInformation {
                    plane: name,
                    index: at as u64,
                    texels: texels as u64,
                });
            }
            plane[at] = rec[4];
        }
        planes[i] = plane;
    }
    // interleave into the uncompressed layout
    let mut raw = vec![0u8; texels * n];
    match format {
        PtmFormat::JpegLrgb => {
            let (coef, rgb) = raw.split_at_mut(texels * 6);
            for t in 0..texels {
                for j in 0..6 {
                    coef[t * 6 + j] = planes[j][t];
                }
                for c in 0..3 {
                    rgb[t * 3 + c] = planes[6 + c][t];
                }
            }
        }
        _ => {
            for c in 0..3 {
                let block = &mut raw[c * texels * 6..(c + 1) * texels * 6];
                for t in 0..texels {
                    for j in 0..6 {
                        block[t * 6 + j] = planes[c * 6 + j][t];
                    }
                }
            }
        }
    }
    Ok(raw)
}

/// Writes maps as `PTM_FORMAT_JPEG_LRGB`: the `PTM_FORMAT_LRGB` quantisation
/// of [`super::ptm::write_lrgb`], each of the nine planes one grayscale JPEG
/// at `quality` (1..=100), no prediction and no side information.
pub fn write_jpeg_lrgb(maps: &crate::model::FloatMaps, quality: u8) -> Result<Vec<u8>, PtmError> {
    if !(1..=100).contains(&quality) {
        return Err(PtmError::BadMaps(format!(
            "JPEG quality {quality} is outside 1..=100"
        )));
    }
    if maps.width > u16::MAX as u32 || maps.height > u16::MAX as u32 {
        return Err(PtmError::BadMaps(format!(
            "{}×{} is larger than a JPEG plane can be (65535 on a side)",
            maps.width, maps.height
        )));
    }
    let raw = super::ptm::write_lrgb(maps)?;
    let header = super::ptm::read_header(&raw)?;
    let body = &raw[header.data_offset..];
    let texels = header.texels() as usize;
    let (w, h) = (maps.width as u16, maps.height as u16);
    let mut streams = Vec::with_capacity(9);
    let mut plane = vec![0u8; texels];
    for p in 0..9 {
        for (t, v) in plane.iter_mut().enumerate() {
            *v = if p < 6 {
                body[t * 6 + p]
            } else {
                body[texels * 6 + t * 3 + p - 6]
            };
        }
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, quality)
            .encode(&plane, w, h, jpeg_encoder::ColorType::Luma)
            .map_err(|e| PtmError::BadMaps(format!("JPEG encoding of plane {p} failed: {e}")))?;
        streams.push(out);
    }
    let join = |v: &mut dyn Iterator<Item = String>| v.collect::<Vec<_>>().join(" ");
    let zeros = join(&mut (0..9).map(|_| "0".to_string()));
    let text = format!(
        "{}PTM_FORMAT_JPEG_LRGB\n{}\n{}\n{}\n{}\n{quality}\n{zeros}\n{zeros}\n{zeros}\n{}\n{}\n{}\n{zeros}\n",
        "PTM_1.2\n",
        maps.width,
        maps.height,
        join(&mut header.scale.iter().map(|s| s.to_string())),
        join(&mut header.bias.iter().map(|b| b.to_string())),
        join(&mut (0..9).map(|i| i.to_string())),
        join(&mut (0..9).map(|_| "-1".to_string())),
        join(&mut streams.iter().map(|s| s.len().to_string())),
    );
    let mut out = text.into_bytes();
    for s in &streams {
        out.extend_from_slice(s);
    }
    Ok(out)
}
