//! The raw tile form: a decoded tile's codes, unfiltered and uncompressed,
//! behind a 16-byte header, for clients that upload tiles straight to a GPU
//! (the web viewer puts the planes in the layers of an integer 2D texture
//! array). Compression is left to HTTP `Content-Encoding`, which browsers
//! undo natively, so a client needs no codec at all. The byte layout is
//! specified in docs/FORMAT.md §8; this module is its reference
//! implementation. A model-ladder tile (payload version 3) has its own raw
//! form, version 3 (§8.1): the rung, its basis and every plane's mode and
//! quantisation, then the rung's planes in storage order.

use super::tile::ladder::{basis_id, rung_id, rung_of_ids, MAX_LADDER_PLANES};
use super::tile::{
    Borders, DecodedTile, Group, LadderTile, PlaneCoding, MODE_ABSENT, MODE_CODED, MODE_CONSTANT,
};
use crate::model::ladder::Rung;
use crate::model::{Bits, PlaneQuant};

/// First bytes of every raw tile.
pub const RAW_MAGIC: [u8; 4] = *b"RLRW";
/// The raw form of a version-1 tile (the manifest's quantisation).
pub const RAW_VERSION: u8 = 1;
/// The raw form of a version-2 tile: each plane's scale and bias follow the
/// header (docs/FORMAT.md §8).
pub const RAW_VERSION_2: u8 = 2;
/// The raw form of a version-3 (model-ladder) tile (docs/FORMAT.md §8.1).
pub const RAW_VERSION_3: u8 = 3;
/// Version 3: bytes before the plane entries (the 16 of every version, then
/// the basis id and 3 reserved bytes).
pub const RAW_LADDER_FIXED_LEN: usize = 20;
/// Version 3: bytes of one plane entry (mode, 3 reserved, f32 scale, f32 bias).
pub const RAW_LADDER_ENTRY_LEN: usize = 12;
/// Bytes per plane of a version-2 raw tile's quantisation table (f32 scale, f32 bias).
pub const RAW_PLANE_QUANT_LEN: usize = 8;
/// Header length; the planes start here (a multiple of 4, so a client can view
/// 16-bit planes in place).
pub const RAW_HEADER_LEN: usize = 16;

/// Why a raw tile could not be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum RawTileError {
    /// Fewer bytes than the header, or than the planes the header announces.
    #[error("raw tile of {found} bytes, expected {expected}")]
    WrongLength { expected: usize, found: usize },
    /// The first four bytes are not "RLRW".
    #[error("not a raw tile (bad magic)")]
    BadMagic,
    /// A version this reader does not know.
    #[error("raw tile version {0} is not supported (expected 1, 2 or 3)")]
    BadVersion(u8),
    /// Bits other than 8 or 16, a group mask with unknown bits, or a plane
    /// count that does not match the groups.
    #[error("raw tile header is inconsistent: {0}")]
    BadHeader(String),
}

/// A parsed raw tile header.
#[derive(Clone, Debug, PartialEq)]
pub struct RawHeader {
    /// 1, or 2 with `quant`.
    pub version: u8,
    pub bits: Bits,
    pub planes: usize,
    /// Bit 0 colour, bit 1 coefficients, bit 2 residual, bit 3 normal.
    pub groups: u8,
    pub width: u32,
    pub height: u32,
    pub border: Borders,
    /// Version 2: each plane's quantisation, in plane order.
    pub quant: Option<Vec<PlaneQuant>>,
}

impl RawHeader {
    /// Where the planes start: 16, plus 8 per plane in version 2.
    pub fn planes_offset(&self) -> usize {
        RAW_HEADER_LEN + self.quant.as_ref().map_or(0, |q| q.len() * RAW_PLANE_QUANT_LEN)
    }
}

fn group_bit(g: Group) -> u8 {
    1 << g.id()
}

/// Writes the raw form of a decoded tile: every group it holds, in group
/// order (colour R, G, B; k0 … k5; residual; nx, ny, conf), each plane whole, row-major from
/// the stored rectangle's top-left; 8-bit codes as bytes, 16-bit as u16 LE.
/// A version-2 tile gives a version-2 raw form: its planes' scale and bias
/// (constant and absent planes as code 0 with scale 1 and bias −value) after
/// the header, every plane at the deepest depth of its groups.
pub fn encode_raw(tile: &DecodedTile) -> Vec<u8> {
    let n = tile.texels();
    let groups: Vec<(Group, &Vec<u16>)> = [
        (Group::Color, tile.color.as_ref()),
        (Group::Coef, tile.coef.as_ref()),
        (Group::Residual, tile.residual.as_ref()),
        (Group::Normal, tile.normal.as_ref()),
    ]
    .into_iter()
    .filter_map(|(g, p)| p.map(|p| (g, p)))
    .collect();
    let planes: usize = groups.iter().map(|(g, _)| g.planes()).sum();
    let v2 = tile.version >= 2;
    let bits = if v2 {
        // the deepest of the groups sent (8-bit codes widen exactly)
        if groups.iter().any(|(g, _)| tile.group_bits(*g) == Bits::B16) {
            Bits::B16
        } else {
            Bits::B8
        }
    } else {
        tile.bits
    };
    let bytes_per = bits.bytes();
    let table = if v2 { planes * RAW_PLANE_QUANT_LEN } else { 0 };
    let mut out = Vec::with_capacity(RAW_HEADER_LEN + table + planes * n * bytes_per);
    out.extend_from_slice(&RAW_MAGIC);
    out.push(if v2 { RAW_VERSION_2 } else { RAW_VERSION });
    out.push(bits.count() as u8);
    out.push(planes as u8);
    out.push(groups.iter().fold(0, |m, (g, _)| m | group_bit(*g)));
    // stored sides are at most 4096 + 2·255, well inside u16
    out.extend_from_slice(&(tile.width as u16).to_le_bytes());
    out.extend_from_slice(&(tile.height as u16).to_le_bytes());
    let b = tile.border;
    out.extend_from_slice(&[b.left as u8, b.top as u8, b.right as u8, b.bottom as u8]);
    if v2 {
        for (g, _) in &groups {
            for i in 0..g.planes() {
                let q = tile.plane_quant(*g, i).unwrap_or(PlaneQuant {
                    scale: 1.0,
                    bias: 0.0,
                });
                out.extend_from_slice(&q.scale.to_le_bytes());
                out.extend_from_slice(&q.bias.to_le_bytes());
            }
        }
    }
    for (_, codes) in groups {
        match bits {
            Bits::B8 => out.extend(codes.iter().map(|&q| q as u8)),
            Bits::B16 => {
                for &q in codes.iter() {
                    out.extend_from_slice(&q.to_le_bytes());
                }
            }
        }
    }
    out
}

/// Reads and checks a raw tile's header, including that the body holds
/// exactly the planes it announces.
pub fn parse_raw_header(bytes: &[u8]) -> Result<RawHeader, RawTileError> {
    if bytes.len() < RAW_HEADER_LEN {
        return Err(RawTileError::WrongLength {
            expected: RAW_HEADER_LEN,
            found: bytes.len(),
        });
    }
    if bytes[0..4] != RAW_MAGIC {
        return Err(RawTileError::BadMagic);
    }
    let version = bytes[4];
    if version == RAW_VERSION_3 {
        return Err(RawTileError::BadHeader(
            "version 3 is a model-ladder tile (parse_raw_ladder)".into(),
        ));
    }
    if version != RAW_VERSION && version != RAW_VERSION_2 {
        return Err(RawTileError::BadVersion(version));
    }
    let bits = match bytes[5] {
        8 => Bits::B8,
        16 => Bits::B16,
        other => return Err(RawTileError::BadHeader(format!("bits {other}"))),
    };
    let groups = bytes[7];
    if groups == 0 || groups & !15 != 0 {
        return Err(RawTileError::BadHeader(format!("group mask {groups:#04x}")));
    }
    let planes: usize = Group::ALL
        .iter()
        .filter(|g| groups & group_bit(**g) != 0)
        .map(|g| g.planes())
        .sum();
    if bytes[6] as usize != planes {
        return Err(RawTileError::BadHeader(format!(
            "{} planes for group mask {groups:#04x} (expected {planes})",
            bytes[6]
        )));
    }
    let width = u16::from_le_bytes([bytes[8], bytes[9]]) as u32;
    let height = u16::from_le_bytes([bytes[10], bytes[11]]) as u32;
    let mut header = RawHeader {
        version,
        bits,
        planes,
        groups,
        width,
        height,
        border: Borders {
            left: bytes[12] as u32,
            top: bytes[13] as u32,
            right: bytes[14] as u32,
            bottom: bytes[15] as u32,
        },
        quant: None,
    };
    let table = if version == RAW_VERSION_2 {
        planes * RAW_PLANE_QUANT_LEN
    } else {
        0
    };
    let expected = RAW_HEADER_LEN + table + planes * width as usize * height as usize * bits.bytes();
    if bytes.len() != expected {
        return Err(RawTileError::WrongLength {
            expected,
            found: bytes.len(),
        });
    }
    if version == RAW_VERSION_2 {
        let f = |at: usize| f32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
        let quant: Vec<PlaneQuant> = (0..planes)
            .map(|p| {
                let at = RAW_HEADER_LEN + p * RAW_PLANE_QUANT_LEN;
                PlaneQuant {
                    scale: f(at),
                    bias: f(at + 4),
                }
            })
            .collect();
        if let Some(p) = quant
            .iter()
            .position(|q| !(q.scale.is_finite() && q.bias.is_finite()))
        {
            return Err(RawTileError::BadHeader(format!(
                "plane {p} has a non-finite scale or bias"
            )));
        }
        header.quant = Some(quant);
    }
    Ok(header)
}

/// A parsed version-3 raw tile: a ladder tile's rung, geometry, per-plane
/// mode and quantisation, and where its planes start.
#[derive(Clone, Debug, PartialEq)]
pub struct RawLadder {
    pub rung: Rung,
    pub bits: Bits,
    pub width: u32,
    pub height: u32,
    pub border: Borders,
    /// Per plane, in storage order: the mode id (0 coded, 1 constant, 2
    /// absent) and the numbers (q − bias) · scale decodes it with.
    pub planes: Vec<(u8, PlaneQuant)>,
    /// Where the codes start: 20 + 12·P.
    pub planes_offset: usize,
}

/// Writes the raw form (version 3, docs/FORMAT.md §8.1) of a decoded
/// ladder tile: the rung's planes in storage order over the stored
/// rectangle at the tile's depth, each plane entry its mode and the
/// numbers it decodes with (constant and absent planes: code 0, scale 1,
/// bias −value, as the tile reads them).
pub fn encode_raw_ladder(tile: &LadderTile) -> Vec<u8> {
    let p = tile.planes.len();
    let n = tile.stored_texels();
    let bytes_per = tile.bits.bytes();
    let mut out = Vec::with_capacity(RAW_LADDER_FIXED_LEN + p * RAW_LADDER_ENTRY_LEN + p * n * bytes_per);
    out.extend_from_slice(&RAW_MAGIC);
    // P ≤ 48 (the decoder refuses more), well inside a byte
    out.extend_from_slice(&[
        RAW_VERSION_3,
        tile.bits.count() as u8,
        p as u8,
        rung_id(tile.rung),
    ]);
    out.extend_from_slice(&(tile.stored_width() as u16).to_le_bytes());
    out.extend_from_slice(&(tile.stored_height() as u16).to_le_bytes());
    let b = tile.border;
    out.extend_from_slice(&[b.left as u8, b.top as u8, b.right as u8, b.bottom as u8]);
    out.extend_from_slice(&[basis_id(tile.rung.basis()), 0, 0, 0]);
    for c in &tile.planes {
        let mode = match c {
            PlaneCoding::Coded(_) => MODE_CODED,
            PlaneCoding::Constant(_) => MODE_CONSTANT,
            PlaneCoding::Absent => MODE_ABSENT,
        };
        let q = c.as_quant();
        out.extend_from_slice(&[mode, 0, 0, 0]);
        out.extend_from_slice(&q.scale.to_le_bytes());
        out.extend_from_slice(&q.bias.to_le_bytes());
    }
    match tile.bits {
        Bits::B8 => out.extend(tile.codes.iter().map(|&q| q as u8)),
        Bits::B16 => {
            for &q in &tile.codes {
                out.extend_from_slice(&q.to_le_bytes());
            }
        }
    }
    out
}

/// Reads and checks a version-3 raw tile's header: the rung and basis
/// pair, P equal to the rung's coefficient count, the plane entries, and a
/// body of exactly the planes announced.
pub fn parse_raw_ladder(bytes: &[u8]) -> Result<RawLadder, RawTileError> {
    let short = |expected: usize| RawTileError::WrongLength {
        expected,
        found: bytes.len(),
    };
    if bytes.len() < RAW_LADDER_FIXED_LEN {
        return Err(short(RAW_LADDER_FIXED_LEN));
    }
    if bytes[0..4] != RAW_MAGIC {
        return Err(RawTileError::BadMagic);
    }
    if bytes[4] != RAW_VERSION_3 {
        return Err(RawTileError::BadVersion(bytes[4]));
    }
    let bits = match bytes[5] {
        8 => Bits::B8,
        16 => Bits::B16,
        other => return Err(RawTileError::BadHeader(format!("bits {other}"))),
    };
    let p = bytes[6] as usize;
    let rung = rung_of_ids(bytes[7], bytes[16]).ok_or_else(|| {
        RawTileError::BadHeader(format!("rung id {} with basis id {}", bytes[7], bytes[16]))
    })?;
    if p != rung.coefficients() || p > MAX_LADDER_PLANES {
        return Err(RawTileError::BadHeader(format!(
            "{p} planes for rung {} (expected {})",
            rung.name(),
            rung.coefficients()
        )));
    }
    if bytes[17..20] != [0, 0, 0] {
        return Err(RawTileError::BadHeader("reserved bytes 17..20 are not 0".into()));
    }
    let width = u16::from_le_bytes([bytes[8], bytes[9]]) as u32;
    let height = u16::from_le_bytes([bytes[10], bytes[11]]) as u32;
    if width == 0 || height == 0 {
        return Err(RawTileError::BadHeader(format!(
            "stored rectangle {width} × {height}"
        )));
    }
    let planes_offset = RAW_LADDER_FIXED_LEN + p * RAW_LADDER_ENTRY_LEN;
    let expected = planes_offset + p * width as usize * height as usize * bits.bytes();
    if bytes.len() != expected {
        return Err(short(expected));
    }
    let f = |at: usize| f32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let mut planes = Vec::with_capacity(p);
    for i in 0..p {
        let at = RAW_LADDER_FIXED_LEN + i * RAW_LADDER_ENTRY_LEN;
        let (mode, q) = (
            bytes[at],
            PlaneQuant {
                scale: f(at + 4),
                bias: f(at + 8),
            },
        );
        if mode > MODE_ABSENT
            || bytes[at + 1..at + 4] != [0, 0, 0]
            || !(q.scale.is_finite() && q.bias.is_finite())
        {
            return Err(RawTileError::BadHeader(format!(
                "plane {i}: mode {mode}, scale {}, bias {}",
                q.scale, q.bias
            )));
        }
        planes.push((mode, q));
    }
    Ok(RawLadder {
        rung,
        bits,
        width,
        height,
        border: Borders {
            left: bytes[12] as u32,
            top: bytes[13] as u32,
            right: bytes[14] as u32,
            bottom: bytes[15] as u32,
        },
        planes,
        planes_offset,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tile(bits: Bits, residual: bool) -> DecodedTile {
        let (w, h) = (5u32, 3u32);
        let n = (w * h) as usize;
        let top = bits.max_code() as u16;
        let plane = |p: usize| -> Vec<u16> { (0..n).map(|i| ((i * 37 + p * 1009) as u16) % top).collect() };
        DecodedTile {
            version: 1,
            bits,
            core_width: 4,
            core_height: 2,
            border: Borders {
                left: 1,
                top: 1,
                right: 0,
                bottom: 0,
            },
            width: w,
            height: h,
            color: Some((0..3).flat_map(plane).collect()),
            coef: Some((3..9).flat_map(plane).collect()),
            residual: residual.then(|| plane(9)),
            normal: None,
            quant: [None; 4],
        }
    }

    #[test]
    fn the_normal_group_follows_the_residual() {
        let mut t = tile(Bits::B8, true);
        let n = t.texels();
        t.normal = Some((0..3 * n).map(|i| (i * 7 % 251) as u16).collect());
        let raw = encode_raw(&t);
        assert_eq!(raw.len(), 16 + 13 * 15);
        assert_eq!((raw[6], raw[7]), (13, 15));
        // plane 11 (ny) texel 3
        assert_eq!(raw[16 + 11 * 15 + 3] as u16, t.normal.as_ref().unwrap()[15 + 3]);
        assert_eq!(parse_raw_header(&raw).unwrap().planes, 13);
    }

    #[test]
    fn eight_bit_layout_is_planar_after_the_header() {
        let t = tile(Bits::B8, true);
        let raw = encode_raw(&t);
        assert_eq!(raw.len(), 16 + 10 * 15);
        assert_eq!(&raw[..8], b"RLRW\x01\x08\x0a\x07");
        assert_eq!(&raw[8..16], &[5, 0, 3, 0, 1, 1, 0, 0]);
        let h = parse_raw_header(&raw).unwrap();
        assert_eq!((h.planes, h.width, h.height, h.groups), (10, 5, 3, 7));
        // plane 4 (k1) texel 7
        assert_eq!(raw[16 + 4 * 15 + 7] as u16, t.coef.as_ref().unwrap()[15 + 7]);
        assert_eq!(raw[16 + 9 * 15 + 14] as u16, t.residual.as_ref().unwrap()[14]);
    }

    #[test]
    fn sixteen_bit_codes_are_little_endian() {
        let t = tile(Bits::B16, false);
        let raw = encode_raw(&t);
        assert_eq!(raw.len(), 16 + 9 * 15 * 2);
        assert_eq!((raw[5], raw[6], raw[7]), (16, 9, 3));
        let q = t.coef.as_ref().unwrap()[2 * 15 + 4];
        let at = 16 + 2 * (5 * 15 + 4);
        assert_eq!(u16::from_le_bytes([raw[at], raw[at + 1]]), q);
        assert!(parse_raw_header(&raw).is_ok());
    }

    #[test]
    fn version_2_tiles_carry_each_planes_quantisation() {
        use crate::codec::tile::{GroupQuant, PlaneCoding, MAX_GROUP_PLANES};
        let mut t = tile(Bits::B8, true);
        let n = t.texels();
        t.version = 2;
        let coded = |s: f32, b: f32| PlaneCoding::Coded(PlaneQuant { scale: s, bias: b });
        let mut color = [PlaneCoding::Absent; MAX_GROUP_PLANES];
        color[..3].copy_from_slice(&[coded(0.5, 1.0), PlaneCoding::Constant(0.75), PlaneCoding::Absent]);
        let coef: [PlaneCoding; MAX_GROUP_PLANES] =
            std::array::from_fn(|j| coded(j as f32 + 1.0, -(j as f32)));
        let mut residual = [PlaneCoding::Absent; MAX_GROUP_PLANES];
        residual[0] = coded(0.25, 0.0);
        t.quant = [
            Some(GroupQuant {
                bits: Bits::B8,
                planes: color,
            }),
            Some(GroupQuant {
                bits: Bits::B16,
                planes: coef,
            }),
            Some(GroupQuant {
                bits: Bits::B8,
                planes: residual,
            }),
            None,
        ];
        let raw = encode_raw(&t);
        // 16-bit (the coefficients are), with a table of 10 planes
        assert_eq!(raw.len(), 16 + 10 * 8 + 10 * n * 2);
        assert_eq!(&raw[4..8], &[2, 16, 10, 7]);
        let h = parse_raw_header(&raw).unwrap();
        assert_eq!((h.version, h.planes_offset()), (2, 96));
        let q = h.quant.unwrap();
        assert_eq!(
            q[0],
            PlaneQuant {
                scale: 0.5,
                bias: 1.0
            }
        );
        assert_eq!(
            q[1],
            PlaneQuant {
                scale: 1.0,
                bias: -0.75
            },
            "constant: code 0 reads 0.75"
        );
        assert_eq!(
            q[2],
            PlaneQuant {
                scale: 1.0,
                bias: 0.0
            },
            "absent: code 0 reads 0"
        );
        assert_eq!(
            q[3 + 5],
            PlaneQuant {
                scale: 6.0,
                bias: -5.0
            }
        );
        assert_eq!(
            q[9],
            PlaneQuant {
                scale: 0.25,
                bias: 0.0
            }
        );
        // an 8-bit colour code widened to 16 bits: plane 0 texel 4
        let at = 96 + 2 * 4;
        assert_eq!(
            u16::from_le_bytes([raw[at], raw[at + 1]]),
            t.color.as_ref().unwrap()[4]
        );
        let mut bad = raw.clone();
        bad[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(parse_raw_header(&bad), Err(RawTileError::BadHeader(_))));
        assert!(matches!(
            parse_raw_header(&raw[..raw.len() - 2]),
            Err(RawTileError::WrongLength { .. })
        ));
    }

    #[test]
    fn bad_headers_are_refused() {
        let raw = encode_raw(&tile(Bits::B8, false));
        assert_eq!(
            parse_raw_header(&raw[..raw.len() - 1]),
            Err(RawTileError::WrongLength {
                expected: raw.len(),
                found: raw.len() - 1
            })
        );
        let mut bad = raw.clone();
        bad[0] = b'X';
        assert_eq!(parse_raw_header(&bad), Err(RawTileError::BadMagic));
        let mut bad = raw.clone();
        bad[4] = 4;
        assert_eq!(parse_raw_header(&bad), Err(RawTileError::BadVersion(4)));
        // version 3 has its own reader
        let mut bad = raw.clone();
        bad[4] = 3;
        assert!(matches!(parse_raw_header(&bad), Err(RawTileError::BadHeader(_))));
        // a version-1 body read as version 2 lacks its quantisation table
        let mut bad = raw.clone();
        bad[4] = 2;
        assert!(matches!(
            parse_raw_header(&bad),
            Err(RawTileError::WrongLength { .. })
        ));
        let mut bad = raw.clone();
        bad[6] = 10;
        assert!(matches!(parse_raw_header(&bad), Err(RawTileError::BadHeader(_))));
        let mut bad = raw;
        bad[7] = 17;
        assert!(matches!(parse_raw_header(&bad), Err(RawTileError::BadHeader(_))));
    }

    /// A 3 × 2 stored rectangle (core 2 × 2, border left 1) of `rung`, its
    /// planes coded but plane 1 constant and the last absent.
    fn ladder(rung: Rung, bits: Bits) -> LadderTile {
        let p = rung.coefficients();
        let n = 6;
        let top = bits.max_code();
        let planes: Vec<PlaneCoding> = (0..p)
            .map(|i| match i {
                1 => PlaneCoding::Constant(0.75),
                _ if i == p - 1 => PlaneCoding::Absent,
                _ => PlaneCoding::Coded(PlaneQuant {
                    scale: 0.5 + i as f32,
                    bias: -(i as f32) / 4.0,
                }),
            })
            .collect();
        let codes = (0..p * n)
            .map(|i| {
                let plane = i / n;
                if matches!(planes[plane], PlaneCoding::Coded(_)) {
                    ((i as u32 * 2654435761) % (top + 1)) as u16
                } else {
                    0
                }
            })
            .collect();
        LadderTile {
            rung,
            bits,
            core_width: 2,
            core_height: 2,
            border: Borders {
                left: 1,
                top: 0,
                right: 0,
                bottom: 0,
            },
            planes,
            codes,
        }
    }

    #[test]
    fn ladder_tiles_round_trip_every_rung_and_depth() {
        use crate::model::ladder::Basis;
        for rung in [
            Rung::Ptm,
            Rung::Lrgb(Basis::Hsh9),
            Rung::TwoLobe(Basis::Hsh16),
            Rung::Rgb(Basis::Hsh16),
            Rung::Rgb(Basis::Poly3),
            Rung::Lrgb(Basis::Poly4),
        ] {
            for bits in [Bits::B8, Bits::B16] {
                let t = ladder(rung, bits);
                let p = rung.coefficients();
                let raw = encode_raw_ladder(&t);
                assert_eq!(raw.len(), 20 + 12 * p + p * 6 * bits.bytes(), "{}", rung.name());
                assert_eq!(
                    &raw[..8],
                    &[
                        b'R',
                        b'L',
                        b'R',
                        b'W',
                        3,
                        bits.count() as u8,
                        p as u8,
                        rung.level()
                    ]
                );
                assert_eq!(
                    &raw[8..20],
                    &[3, 0, 2, 0, 1, 0, 0, 0, basis_id(rung.basis()), 0, 0, 0]
                );
                let h = parse_raw_ladder(&raw).unwrap();
                assert_eq!(
                    (h.rung, h.bits, h.width, h.height, h.border),
                    (rung, bits, 3, 2, t.border)
                );
                assert_eq!(h.planes_offset, 20 + 12 * p);
                assert_eq!(h.planes_offset % 4, 0);
                // each plane's mode and the numbers it decodes with
                let want: Vec<(u8, PlaneQuant)> = t
                    .planes
                    .iter()
                    .map(|c| {
                        let mode = match c {
                            PlaneCoding::Coded(_) => MODE_CODED,
                            PlaneCoding::Constant(_) => MODE_CONSTANT,
                            PlaneCoding::Absent => MODE_ABSENT,
                        };
                        (mode, c.as_quant())
                    })
                    .collect();
                assert_eq!(h.planes, want);
                assert_eq!(
                    h.planes[1].1,
                    PlaneQuant {
                        scale: 1.0,
                        bias: -0.75
                    }
                );
                assert_eq!(
                    h.planes[p - 1],
                    (
                        MODE_ABSENT,
                        PlaneQuant {
                            scale: 1.0,
                            bias: 0.0
                        }
                    )
                );
                // the codes, planar in storage order
                let codes: Vec<u16> = match bits {
                    Bits::B8 => raw[h.planes_offset..].iter().map(|&b| b as u16).collect(),
                    Bits::B16 => raw[h.planes_offset..]
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect(),
                };
                assert_eq!(codes, t.codes, "{} {bits:?}", rung.name());
            }
        }
    }

    #[test]
    fn bad_ladder_headers_are_refused() {
        use crate::model::ladder::Basis;
        let raw = encode_raw_ladder(&ladder(Rung::TwoLobe(Basis::Hsh9), Bits::B8));
        // 3 + 2·9 = 21 planes
        assert_eq!(raw[6], 21);
        let header = |bad: &[u8]| matches!(parse_raw_ladder(bad), Err(RawTileError::BadHeader(_)));
        assert_eq!(
            parse_raw_ladder(&raw[..19]),
            Err(RawTileError::WrongLength {
                expected: 20,
                found: 19
            })
        );
        assert_eq!(
            parse_raw_ladder(&raw[..raw.len() - 1]),
            Err(RawTileError::WrongLength {
                expected: raw.len(),
                found: raw.len() - 1
            })
        );
        let mut long = raw.clone();
        long.push(0);
        assert!(matches!(
            parse_raw_ladder(&long),
            Err(RawTileError::WrongLength { .. })
        ));
        let set = |at: usize, v: u8| {
            let mut b = raw.clone();
            b[at] = v;
            b
        };
        assert_eq!(parse_raw_ladder(&set(1, b'X')), Err(RawTileError::BadMagic));
        assert_eq!(parse_raw_ladder(&set(4, 2)), Err(RawTileError::BadVersion(2)));
        assert!(header(&set(5, 12)), "bits");
        assert!(header(&set(6, 20)), "a plane count the rung does not have");
        assert!(header(&set(7, 0)), "rung 0");
        assert!(header(&set(7, 5)), "rung 5");
        assert!(header(&set(16, 0)), "rung 3 with the biquadratic");
        assert!(header(&set(16, 5)), "basis 5");
        assert!(header(&set(17, 1)), "reserved header byte");
        assert!(header(&set(20, 3)), "plane 0 mode 3");
        assert!(header(&set(20 + 12 * 4 + 2, 1)), "plane 4 reserved byte");
        let mut nan = raw.clone();
        nan[20 + 12 * 2 + 4..20 + 12 * 2 + 8].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(header(&nan), "a NaN scale");
        let mut inf = raw.clone();
        inf[20 + 12 * 2 + 8..20 + 12 * 2 + 12].copy_from_slice(&f32::INFINITY.to_le_bytes());
        assert!(header(&inf), "an infinite bias");
        let mut empty = raw.clone();
        empty[8..10].copy_from_slice(&0u16.to_le_bytes());
        empty.truncate(20 + 12 * 21);
        assert!(header(&empty), "a stored width of 0");
        // rung 1 takes basis 0 only: a ptm tile claiming hsh9
        let ptm = encode_raw_ladder(&ladder(Rung::Ptm, Bits::B16));
        let mut bad = ptm.clone();
        bad[16] = 1;
        assert!(header(&bad));
        assert!(parse_raw_ladder(&ptm).is_ok());
        // the version-1/2 reader points at this one
        assert!(matches!(parse_raw_header(&raw), Err(RawTileError::BadHeader(_))));
    }
}
