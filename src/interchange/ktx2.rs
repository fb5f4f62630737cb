//! KTX 2.0 export for engines (docs/ENGINE.md): the colour and coefficient
//! planes of every stored mip level as one 2D array texture of three RGBA8
//! UNORM layers, Zstandard-supercompressed, as the Khronos KTX 2.0
//! specification lays it out.
//!
//! Layout (the web viewer's layer order, so one shader reads both):
//!
//! | layer | R       | G       | B       | A  |
//! |-------|---------|---------|---------|----|
//! | 0     | color_r | color_g | color_b | k0 |
//! | 1     | k1      | k2      | k3      | k4 |
//! | 2     | k5      | 0       | nx      | ny |
//!
//! nx and ny are the capture's stored normals (the archive's `normal` group,
//! docs/FORMAT.md §1) when the texture has them, else 0 and absent from the
//! JSON; layer 2's G is the raw tiles' residual slot, left 0, so nx and ny
//! sit where the raw tile of `?planes=all` puts them. The layer count and
//! sizes are the same with or without normals: a reader of the three-layer
//! layout reads both. `conf` is not exported (it would need a fourth layer).
//!
//! Channels hold relume's 8-bit codes q unchanged (a sampler returns q/255);
//! every plane's scale and bias (value = (q − bias)·scale) is in the
//! key/value entry [`PLANES_KEY`] as JSON. The levels are relume's own
//! coefficient-space mips, not re-filtered. KTX levels are
//! max(1, ⌊P/2^l⌋) while relume's are max(1, ⌈W/2^l⌉) (docs/CONVENTIONS.md),
//! so a side that is not a power of two is padded to the next one, P:
//! relume's level l fills the top-left ⌈W/2^l⌉ × ⌈H/2^l⌉ texels of KTX
//! level l, and the rest repeats the last column and row. A texel of level l
//! covers the same 2^l × 2^l level-0 texels in both pyramids, so one UV
//! scale (W/P, H/P) serves every level. Only 8-bit textures are exported: a
//! 16-bit one is refused (no silent loss of precision).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{file_name, write_file, InterchangeError, MAX_TEXELS};
use crate::model::{Bits, PlaneQuant, QuantMaps, ValueSpace, TERMS};

/// The KTX 2.0 file identifier, «KTX 20»\r\n\x1A\n.
pub const IDENTIFIER: [u8; 12] = [
    0xAB, 0x4B, 0x54, 0x58, 0x20, 0x32, 0x30, 0xBB, 0x0D, 0x0A, 0x1A, 0x0A,
];
/// `VK_FORMAT_R8G8B8A8_UNORM`.
pub const VK_FORMAT_R8G8B8A8_UNORM: u32 = 37;
/// Supercompression scheme 2, Zstandard.
pub const SUPERCOMPRESSION_ZSTD: u32 = 2;
/// Array layers of the texture.
pub const LAYERS: u32 = 3;
/// Key of the JSON [`PlanesInfo`] in the key/value data.
pub const PLANES_KEY: &str = "relume.planes";
/// Version of the [`PlanesInfo`] JSON.
pub const PLANES_VERSION: u32 = 1;
/// The zstd level the CLI uses.
pub const DEFAULT_ZSTD_LEVEL: i32 = 9;

/// (plane, layer, channel index) of every plane stored, in relume's plane order.
pub const PLANE_SLOTS: [(&str, u32, usize); 3 + TERMS] = [
    ("color_r", 0, 0),
    ("color_g", 0, 1),
    ("color_b", 0, 2),
    ("k0", 0, 3),
    ("k1", 1, 0),
    ("k2", 1, 1),
    ("k3", 1, 2),
    ("k4", 1, 3),
    ("k5", 2, 0),
];

/// (plane, layer, channel index) of the stored normals' planes, when exported.
pub const NORMAL_SLOTS: [(&str, u32, usize); 2] = [("nx", 2, 2), ("ny", 2, 3)];

/// How [`PlanesInfo::normal`] says the normal is rebuilt.
pub const NORMAL_FORMULA: &str = "n = (nx, ny, sqrt(max(0, 1 − nx² − ny²))) / |…|, nx and ny = (q − bias) · scale: \
the capture's photometric-stereo normal in the texture's frame (x right, y up the image, z out of the surface; OpenGL convention)";

/// The capture's stored normals for the export: per exported level (the
/// same levels as the coefficient maps) the codes interleaved nx, ny, conf,
/// as `archive::read_normal_codes` gives them, and the planes' quantisation.
#[derive(Clone, Debug, PartialEq)]
pub struct KtxNormals {
    pub levels: Vec<Vec<u16>>,
    /// nx, ny, conf.
    pub quant: [PlaneQuant; 3],
}

const CHANNEL_NAMES: [&str; 4] = ["r", "g", "b", "a"];
const HEADER_LEN: usize = 80;
const LEVEL_INDEX_ENTRY: usize = 24;

/// The JSON under [`PLANES_KEY`]: what an engine needs to dequantise and to
/// map its UVs onto the padded texture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanesInfo {
    pub version: u32,
    /// The bit depth of the codes (always 8).
    pub bits: u32,
    pub value_space: ValueSpace,
    /// Size of the relume texture (level 0 of the file) in texels.
    pub content_width: u32,
    pub content_height: u32,
    /// pixelWidth × pixelHeight of the KTX (the next powers of two).
    pub pixel_width: u32,
    pub pixel_height: u32,
    /// The relighting formula with the dequantisation.
    pub formula: String,
    /// [`NORMAL_FORMULA`] when the file carries the capture's normals (then
    /// `planes` lists `nx` and `ny`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<String>,
    pub planes: Vec<PlaneSlot>,
}

/// Where one plane is and how its codes dequantise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneSlot {
    /// `color_r`, `color_g`, `color_b`, `k0` … `k5`, then `nx`, `ny` when exported.
    pub name: String,
    pub layer: u32,
    /// `r`, `g`, `b` or `a`.
    pub channel: String,
    /// value = (q − bias) · scale, q = 255 · (the UNORM sample).
    pub scale: f32,
    pub bias: f32,
}

/// The formula recorded in [`PlanesInfo::formula`].
pub const FORMULA: &str = "C_c = base_c · f(lu, lv); f = k0·lu² + k1·lv² + k2·lu·lv + k3·lu + k4·lv + k5; \
value = (q − bias) · scale per plane, q = 255 · sample (base_c = q_c / 255)";

/// Side of level `l` in relume's pyramid whose level 0 is `side`.
fn relume_side(side: u32, l: u32) -> u32 {
    if l >= 32 {
        return 1;
    }
    side.div_ceil(1u32 << l).max(1)
}

/// Side of level `l` in a KTX whose level 0 is `side`.
fn ktx_side(side: u32, l: u32) -> u32 {
    side.checked_shr(l).unwrap_or(0).max(1)
}

/// Refuses codes of any depth but 8 bits (the CLI checks before reading levels).
pub fn require_8_bit(bits: Bits, file: &Path) -> Result<(), InterchangeError> {
    if bits == Bits::B8 {
        return Ok(());
    }
    Err(InterchangeError::BadMaps {
        file: file_name(file),
        problem: format!(
            "the texture stores {}-bit codes; KTX2 export writes 8-bit UNORM planes only (fit or import with --bits 8)",
            bits.count()
        ),
    })
}

/// Encodes `levels` (relume's level L, L+1, … of one texture, all with the
/// same quantisation) as a KTX 2.0 file; `file` names the output in errors.
pub fn encode_ktx2(
    levels: &[QuantMaps],
    value_space: ValueSpace,
    zstd_level: i32,
    file: &Path,
) -> Result<Vec<u8>, InterchangeError> {
    encode_ktx2_with_normals(levels, None, value_space, zstd_level, file)
}

/// As [`encode_ktx2`], with the capture's stored normals in layer 2's B and
/// A when `normals` is given (module docs).
pub fn encode_ktx2_with_normals(
    levels: &[QuantMaps],
    normals: Option<&KtxNormals>,
    value_space: ValueSpace,
    zstd_level: i32,
    file: &Path,
) -> Result<Vec<u8>, InterchangeError> {
    let bad = |problem: String| InterchangeError::BadMaps {
        file: file_name(file),
        problem,
    };
    let first = levels
        .first()
        .ok_or_else(|| bad("no mip levels to export".into()))?;
    require_8_bit(first.params.bits, file)?;
    let (w0, h0) = (first.width, first.height);
    let (pw, ph) = (w0.checked_next_power_of_two(), h0.checked_next_power_of_two());
    let (pw, ph) = pw.zip(ph).ok_or_else(|| bad(format!("{w0}×{h0} is too large")))?;
    if w0 == 0 || h0 == 0 || pw as u64 * ph as u64 > MAX_TEXELS {
        return Err(bad(format!(
            "{w0}×{h0} (padded to {pw}×{ph}) is empty or more than the {MAX_TEXELS} texels accepted"
        )));
    }
    let full_chain = 1 + pw.max(ph).trailing_zeros();
    if levels.len() as u32 > full_chain {
        return Err(bad(format!(
            "{} levels for a {w0}×{h0} texture (at most {full_chain})",
            levels.len()
        )));
    }
    for (l, m) in levels.iter().enumerate() {
        let l32 = l as u32;
        let (ew, eh) = (relume_side(w0, l32), relume_side(h0, l32));
        if (m.width, m.height) != (ew, eh) {
            return Err(bad(format!(
                "level {l} is {}×{}, expected {ew}×{eh}",
                m.width, m.height
            )));
        }
        if m.params != first.params {
            return Err(bad(format!("level {l} has another quantisation than level 0")));
        }
        super::check_sizes(file, m.width, m.height, m.color.len(), m.coef.len())?;
        if let Some(q) = m.color.iter().chain(&m.coef).find(|&&q| q > 255) {
            return Err(bad(format!(
                "level {l} holds code {q}, above the 8-bit maximum 255"
            )));
        }
    }
    if let Some(n) = normals {
        if n.levels.len() != levels.len() {
            return Err(bad(format!(
                "{} levels of normals for {} levels of coefficients",
                n.levels.len(),
                levels.len()
            )));
        }
        for (l, (codes, m)) in n.levels.iter().zip(levels).enumerate() {
            if codes.len() != m.texels() * 3 {
                return Err(bad(format!(
                    "level {l} has {} normal codes for {}×{} texels (3 per texel)",
                    codes.len(),
                    m.width,
                    m.height
                )));
            }
            if let Some(q) = codes.iter().find(|&&q| q > 255) {
                return Err(bad(format!(
                    "level {l} holds normal code {q}, above the 8-bit maximum 255"
                )));
            }
        }
    }

    // Level images, largest first (the index order), each one zstd frame.
    let mut frames = Vec::with_capacity(levels.len());
    for (l, m) in levels.iter().enumerate() {
        let normal_codes = normals.map(|n| n.levels[l].as_slice());
        let raw = level_image(m, normal_codes, ktx_side(pw, l as u32), ktx_side(ph, l as u32));
        let frame = zstd::bulk::compress(&raw, zstd_level).map_err(|source| InterchangeError::Io {
            file: file_name(file),
            source,
        })?;
        frames.push((frame, raw.len() as u64));
    }

    let info = PlanesInfo {
        version: PLANES_VERSION,
        bits: 8,
        value_space,
        content_width: w0,
        content_height: h0,
        pixel_width: pw,
        pixel_height: ph,
        formula: FORMULA.into(),
        normal: normals.map(|_| NORMAL_FORMULA.to_string()),
        planes: PLANE_SLOTS
            .iter()
            .enumerate()
            .map(|(i, &(name, layer, channel))| {
                let (scale, bias) = if i < 3 {
                    (1.0 / 255.0, 0.0)
                } else {
                    let p = first.params.coef[i - 3];
                    (p.scale, p.bias)
                };
                (name, layer, channel, scale, bias)
            })
            .chain(normals.into_iter().flat_map(|n| {
                NORMAL_SLOTS
                    .iter()
                    .zip(n.quant)
                    .map(|(&(name, layer, channel), q)| (name, layer, channel, q.scale, q.bias))
            }))
            .map(|(name, layer, channel, scale, bias)| PlaneSlot {
                name: name.into(),
                layer,
                channel: CHANNEL_NAMES[channel].into(),
                scale,
                bias,
            })
            .collect(),
    };
    let json = serde_json::to_string(&info).expect("PlanesInfo serialises");
    let writer = format!("relume {}", env!("CARGO_PKG_VERSION"));
    // sorted by key (code points): "KTXorientation" < "KTXwriter" < "relume.planes"
    let kvd = key_value_data(&[
        ("KTXorientation", "rd"),
        ("KTXwriter", &writer),
        (PLANES_KEY, &json),
    ]);
    let dfd = dfd_rgba8_unorm();

    let n = levels.len();
    let dfd_offset = HEADER_LEN + n * LEVEL_INDEX_ENTRY;
    let kvd_offset = dfd_offset + dfd.len();
    let data_offset = kvd_offset + kvd.len();
    let total = data_offset + frames.iter().map(|f| f.0.len()).sum::<usize>();

    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&IDENTIFIER);
    for v in [
        VK_FORMAT_R8G8B8A8_UNORM,
        1, // typeSize: one byte per component
        pw,
        ph,
        0, // pixelDepth: 2D
        LAYERS,
        1, // faceCount
        n as u32,
        SUPERCOMPRESSION_ZSTD,
        dfd_offset as u32,
        dfd.len() as u32,
        kvd_offset as u32,
        kvd.len() as u32,
    ] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&0u64.to_le_bytes()); // sgdByteOffset: Zstandard has no global data
    out.extend_from_slice(&0u64.to_le_bytes()); // sgdByteLength

    // Stored smallest first; with supercompression the alignment is 1, so no mipPadding.
    let mut offsets = vec![0u64; n];
    let mut at = data_offset as u64;
    for l in (0..n).rev() {
        offsets[l] = at;
        at += frames[l].0.len() as u64;
    }
    for (l, (frame, raw_len)) in frames.iter().enumerate() {
        out.extend_from_slice(&offsets[l].to_le_bytes());
        out.extend_from_slice(&(frame.len() as u64).to_le_bytes());
        out.extend_from_slice(&raw_len.to_le_bytes());
    }
    out.extend_from_slice(&dfd);
    out.extend_from_slice(&kvd);
    for (frame, _) in frames.iter().rev() {
        out.extend_from_slice(frame);
    }
    debug_assert_eq!(out.len(), total);
    Ok(out)
}

/// Encodes as [`encode_ktx2`] and writes `path` atomically: on any error no
/// file is left.
pub fn write_ktx2(
    levels: &[QuantMaps],
    normals: Option<&KtxNormals>,
    value_space: ValueSpace,
    zstd_level: i32,
    path: &Path,
) -> Result<(), InterchangeError> {
    let bytes = encode_ktx2_with_normals(levels, normals, value_space, zstd_level, path)?;
    write_file(path, &bytes)
}

/// One level's uncompressed image: 3 layers of pw × ph RGBA8 texels, rows top
/// first, the content repeated past its last column and row; `normals` (nx,
/// ny, conf per texel) fill the [`NORMAL_SLOTS`].
fn level_image(m: &QuantMaps, normals: Option<&[u16]>, pw: u32, ph: u32) -> Vec<u8> {
    let (pw, ph, w, h) = (pw as usize, ph as usize, m.width as usize, m.height as usize);
    let layer_len = pw * ph * 4;
    let mut out = vec![0u8; layer_len * LAYERS as usize];
    for (i, &(_, layer, channel)) in PLANE_SLOTS.iter().enumerate() {
        let base = layer as usize * layer_len + channel;
        for y in 0..ph {
            let row = y.min(h - 1) * w;
            for x in 0..pw {
                let t = row + x.min(w - 1);
                // codes were checked to be ≤ 255
                let q = if i < 3 {
                    m.color[t * 3 + i]
                } else {
                    m.coef[t * TERMS + i - 3]
                };
                out[base + (y * pw + x) * 4] = q as u8;
            }
        }
    }
    if let Some(codes) = normals {
        for (i, &(_, layer, channel)) in NORMAL_SLOTS.iter().enumerate() {
            let base = layer as usize * layer_len + channel;
            for y in 0..ph {
                let row = y.min(h - 1) * w;
                for x in 0..pw {
                    let t = row + x.min(w - 1);
                    out[base + (y * pw + x) * 4] = codes[t * 3 + i] as u8;
                }
            }
        }
    }
    out
}

/// The Data Format Descriptor (dfdTotalSize + one basic block) of
/// `VK_FORMAT_R8G8B8A8_UNORM`: colour model RGBSDA, primaries BT.709, transfer
/// linear (the planes are codes, not sRGB colours), straight alpha, 1×1 texel
/// blocks, bytesPlane0 = 4 (the pre-deflation value, as the current KTX
/// revision requires for supercompressed files), and four 8-bit samples
/// R, G, B, A with range 0 … 255.
pub fn dfd_rgba8_unorm() -> Vec<u8> {
    const SAMPLES: u32 = 4;
    let block_size = 24 + 16 * SAMPLES;
    let mut words: Vec<u32> = vec![
        4 + block_size,           // dfdTotalSize
        0,                        // vendorId 0 (Khronos) | descriptorType 0 (basic) << 17
        2 | (block_size << 16),   // versionNumber 2 (KDF 1.3) | descriptorBlockSize
        1 | (1 << 8) | (1 << 16), // colorModel RGBSDA, primaries BT709, transfer LINEAR, flags 0
        0,                        // texelBlockDimension0..3 = 1 (stored minus one)
        4,                        // bytesPlane0 = 4, bytesPlane1..3 = 0
        0,                        // bytesPlane4..7
    ];
    // channel ids: R 0, G 1, B 2, A 15; bitLength stored minus one
    for (i, channel) in [0u32, 1, 2, 15].into_iter().enumerate() {
        words.push((i as u32 * 8) | (7 << 16) | (channel << 24));
        words.push(0); // samplePosition0..3
        words.push(0); // sampleLower
        words.push(255); // sampleUpper
    }
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

/// Key/value data: per pair u32 length, key NUL value NUL, zero padding to 4.
fn key_value_data(pairs: &[(&str, &str)]) -> Vec<u8> {
    let mut out = Vec::new();
    for (key, value) in pairs {
        let len = key.len() + 1 + value.len() + 1;
        out.extend_from_slice(&(len as u32).to_le_bytes());
        out.extend_from_slice(key.as_bytes());
        out.push(0);
        out.extend_from_slice(value.as_bytes());
        out.push(0);
        out.resize(out.len().next_multiple_of(4), 0);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_sides_follow_each_pyramid() {
        assert_eq!(
            (0..4).map(|l| relume_side(5, l)).collect::<Vec<_>>(),
            [5, 3, 2, 1]
        );
        assert_eq!((0..4).map(|l| ktx_side(8, l)).collect::<Vec<_>>(), [8, 4, 2, 1]);
        assert_eq!(relume_side(5, 40), 1);
        assert_eq!(ktx_side(8, 40), 1);
    }

    #[test]
    fn key_values_are_padded_to_four() {
        let kvd = key_value_data(&[("ab", "c"), ("d", "")]);
        // "ab\0c\0" = 5 bytes, padded to 8; "d\0\0" = 3, padded to 4
        assert_eq!(kvd.len(), 4 + 8 + 4 + 4);
        assert_eq!(&kvd[..4], &5u32.to_le_bytes());
        assert_eq!(&kvd[4..9], b"ab\0c\0");
        assert_eq!(&kvd[9..12], &[0, 0, 0]);
        assert_eq!(&kvd[12..16], &3u32.to_le_bytes());
    }
}
