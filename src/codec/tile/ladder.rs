//! Payload version 3: one tile of a model-ladder texture (docs/FORMAT.md §9).
//!
//! A ladder tile stores one rung of the ladder (docs/MODEL.md §3) for its
//! texels: the rung and its basis in the header, then one plane entry per
//! coefficient of the rung in MODEL.md's storage order (rung 4 has no colour
//! planes, so none are stored), each with version 2's modes and per-tile
//! quantisation (coded / constant / absent, [`PlaneCoding`]), and one block
//! of the coded planes through a prediction filter and zstd, exactly as a
//! version-2 codec-0 group stores its planes, or through the transform codec
//! (codec 1, [`super::dct`], the stream of a version-2 codec-1 group) when
//! the error budget's writer found it smaller. One block and one bit depth
//! per tile, because a rung's planes are read together (every one of them
//! enters every relit texel).

use super::encode::{check_geometry, GroupCompressor};
use super::filter::unfilter_group;
use super::*;
use crate::model::ladder::{Basis, Rung};
use crate::model::PlaneQuant;

/// Payload layout version 3: a model-ladder tile.
pub const VERSION_3: u8 = 3;
/// Bytes before the plane entries: the 20 of every version, then filter,
/// codec, the plane count (u16) and the block length (u32).
pub const LADDER_FIXED_LEN: usize = 28;
/// The most planes a rung has (rung 4 of `hsh16`: 3 × 16).
pub const MAX_LADDER_PLANES: usize = 48;

/// The rung id of the header (1 … 4, MODEL.md's rung number).
pub fn rung_id(rung: Rung) -> u8 {
    rung.level()
}

/// The basis id of the header: 0 `ptm`, 1 `hsh9`, 2 `hsh16`, 3 `poly3`, 4 `poly4`.
pub fn basis_id(basis: Basis) -> u8 {
    match basis {
        Basis::Biquadratic => 0,
        Basis::Hsh9 => 1,
        Basis::Hsh16 => 2,
        Basis::Poly3 => 3,
        Basis::Poly4 => 4,
    }
}

/// The rung of a header's rung and basis ids: rung 1 takes basis 0 only,
/// rungs 2–4 any other basis; None for any other pair.
pub fn rung_of_ids(rung: u8, basis: u8) -> Option<Rung> {
    let basis = Basis::ALL.into_iter().find(|&b| basis_id(b) == basis)?;
    match (rung, basis) {
        (1, Basis::Biquadratic) => Some(Rung::Ptm),
        (_, Basis::Biquadratic) => None,
        (2, b) => Some(Rung::Lrgb(b)),
        (3, b) => Some(Rung::TwoLobe(b)),
        (4, b) => Some(Rung::Rgb(b)),
        _ => None,
    }
}

/// A decoded ladder tile: its rung, geometry, quantisation and codes.
#[derive(Clone, Debug, PartialEq)]
pub struct LadderTile {
    pub rung: Rung,
    /// The depth of the coded planes.
    pub bits: Bits,
    pub core_width: u32,
    pub core_height: u32,
    pub border: Borders,
    /// One per plane of the rung, in storage order.
    pub planes: Vec<PlaneCoding>,
    /// Every plane's codes over the stored rectangle, planar, row-major;
    /// constant and absent planes read as code 0 (with [`PlaneCoding::as_quant`]
    /// they decode to their value).
    pub codes: Vec<u16>,
}

impl LadderTile {
    pub fn stored_width(&self) -> u32 {
        self.border.left + self.core_width + self.border.right
    }
    pub fn stored_height(&self) -> u32 {
        self.border.top + self.core_height + self.border.bottom
    }
    /// Texels of the stored rectangle (the length of each plane of `codes`).
    pub fn stored_texels(&self) -> usize {
        self.stored_width() as usize * self.stored_height() as usize
    }
    /// Plane `p`'s codes over the stored rectangle.
    pub fn plane(&self, p: usize) -> &[u16] {
        let n = self.stored_texels();
        &self.codes[p * n..(p + 1) * n]
    }
    /// Every plane's quantisation, constant and absent planes as code 0
    /// with scale 1 and bias −value (docs/FORMAT.md §5.2).
    pub fn quants(&self) -> Vec<PlaneQuant> {
        self.planes.iter().map(PlaneCoding::as_quant).collect()
    }
    /// Stored texel `t`'s plane values in f64, (q − bias)·scale, in storage
    /// order, into `out` (one per plane); `quants` is [`Self::quants`].
    #[inline]
    pub fn texel_values(&self, quants: &[PlaneQuant], t: usize, out: &mut [f64]) {
        let n = self.stored_texels();
        for (p, (v, q)) in out.iter_mut().zip(quants).enumerate() {
            *v = (f64::from(self.codes[p * n + t]) - f64::from(q.bias)) * f64::from(q.scale);
        }
    }
}

/// A ladder tile as a quantiser chose it, ready to encode: the rung, the
/// depth, every plane's mode, the codes of the coded planes and, for codec 1,
/// the transform block that decodes to exactly those codes.
#[derive(Clone, Debug, PartialEq)]
pub struct LadderCodes {
    pub rung: Rung,
    pub bits: Bits,
    /// One per plane of the rung, in storage order.
    pub planes: Vec<PlaneCoding>,
    /// The coded planes only, in plane order, each stored-width ×
    /// stored-height codes row-major (planar).
    pub codes: Vec<u16>,
    /// A block of the transform codec (docs/FORMAT.md §5.4) of the coded
    /// planes, decoding to exactly `codes`: stored as codec 1. None: the
    /// codes through a prediction filter and zstd (codec 0).
    pub transform: Option<Vec<u8>>,
}

impl LadderCodes {
    /// Each plane of `values` (the rung's planes over `texels` texels,
    /// planar) over its own range at `bits`, as [`encode_ladder_tile`] does.
    pub fn quantise(rung: Rung, values: &[f32], texels: usize, bits: Bits) -> Result<LadderCodes, TileError> {
        let p = rung.coefficients();
        if texels == 0 || values.len() != p * texels {
            return Err(TileError::BadInput(format!(
                "{} values for the {p} planes of rung {} over {texels} texels",
                values.len(),
                rung.name()
            )));
        }
        let (planes, codes) = super::coding::quantise_planes(values, texels, bits);
        Ok(LadderCodes {
            rung,
            bits,
            planes,
            codes,
            transform: None,
        })
    }

    /// Number of coded planes.
    pub fn coded_planes(&self) -> usize {
        self.planes.iter().filter(|p| p.is_coded()).count()
    }

    /// The value every texel of plane `plane` reads back as (implied values
    /// for constant and absent planes): `out[t]` for the `texels` texels.
    pub fn decoded_plane(&self, plane: usize, texels: usize, out: &mut [f32]) {
        let coding = self.planes[plane];
        let q = coding.as_quant();
        if coding.is_coded() {
            let index = self.planes[..plane].iter().filter(|p| p.is_coded()).count();
            let codes = &self.codes[index * texels..(index + 1) * texels];
            for (o, &c) in out.iter_mut().zip(codes) {
                *o = q.decode(c);
            }
        } else {
            out[..texels].fill(q.decode(0));
        }
    }
}

/// Quantises a rung's planes over a tile's stored rectangle (`values`: the
/// rung's coefficients planar, `stored texels` each) with the tile's own
/// ranges at `bits` (as [`GroupCodes::quantise`]: equal values make a
/// constant plane, zeros an absent one) and encodes the version-3 payload,
/// the block's filter chosen among `filters` by measured size.
pub fn encode_ladder_tile(
    rung: Rung,
    values: &[f32],
    geom: &TileGeometry,
    bits: Bits,
    zstd_level: i32,
    filters: &[Filter],
) -> Result<Vec<u8>, TileError> {
    check_geometry(geom)?;
    let n = geom.stored_width() as usize * geom.stored_height() as usize;
    let codes = LadderCodes::quantise(rung, values, n, bits)?;
    encode_ladder_codes(&codes, geom, zstd_level, filters)
}

/// Encodes a version-3 payload from a quantiser's codes: codec 1 (the
/// transform block as given, no filter) when `codes.transform` is set, else
/// codec 0 with the filter chosen among `filters` by measured size.
pub fn encode_ladder_codes(
    codes: &LadderCodes,
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
) -> Result<Vec<u8>, TileError> {
    check_geometry(geom)?;
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let n = sw * sh;
    let rung = codes.rung;
    let p = rung.coefficients();
    let coded = codes.coded_planes();
    if codes.planes.len() != p || codes.codes.len() != coded * n {
        return Err(TileError::BadInput(format!(
            "{} plane entries and {} codes for rung {} ({p} planes) with {coded} coded over {n} texels",
            codes.planes.len(),
            codes.codes.len(),
            rung.name()
        )));
    }
    let (filter, codec, block) = match &codes.transform {
        Some(_) if coded == 0 => {
            return Err(TileError::BadInput(
                "a transform block for a ladder tile without coded planes".into(),
            ))
        }
        Some(block) => (Filter::None, super::dct::CODEC_ID, block.clone()),
        None if coded == 0 => (Filter::None, CODEC_FILTER_ZSTD, Vec::new()),
        None => {
            let (f, b) = GroupCompressor::new(zstd_level, DECODE_SLACK)?.compress(
                &codes.codes,
                sw,
                sh,
                codes.bits,
                filters,
            )?;
            (f, CODEC_FILTER_ZSTD, b)
        }
    };
    let length = u32::try_from(block.len()).map_err(|_| TileError::Compress("block over 4 GiB".into()))?;
    let mut out = Vec::with_capacity(LADDER_FIXED_LEN + PLANE_ENTRY_LEN * p + block.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[
        VERSION_3,
        rung_id(rung),
        basis_id(rung.basis()),
        codes.bits.count() as u8,
    ]);
    out.extend_from_slice(&(geom.core_width as u16).to_le_bytes());
    out.extend_from_slice(&(geom.core_height as u16).to_le_bytes());
    let b = geom.border;
    out.extend_from_slice(&[b.left as u8, b.top as u8, b.right as u8, b.bottom as u8]);
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&[filter as u8, codec]);
    out.extend_from_slice(&(p as u16).to_le_bytes());
    out.extend_from_slice(&length.to_le_bytes());
    for c in &codes.planes {
        c.write(&mut out);
    }
    let check = header_check(&out);
    out[16..20].copy_from_slice(&check.to_le_bytes());
    out.extend_from_slice(&block);
    Ok(out)
}

/// Is this payload a version-3 (ladder) tile? (Magic and version byte only.)
pub fn is_ladder_payload(payload: &[u8]) -> bool {
    payload.len() > 4 && payload[..4] == MAGIC && payload[4] == VERSION_3
}

/// Decodes a version-3 payload, checking every field before allocating
/// (docs/FORMAT.md §9 "Decoding safely"): the stored rectangle must hold at
/// most `max_texels` texels.
pub fn decode_ladder_tile(payload: &[u8], max_texels: usize) -> Result<LadderTile, TileError> {
    if payload.len() < 5 || payload[..4] != MAGIC {
        return Err(if MAGIC.starts_with(&payload[..payload.len().min(4)]) {
            TileError::Truncated {
                need: LADDER_FIXED_LEN,
                have: payload.len(),
            }
        } else {
            TileError::BadMagic
        });
    }
    if payload[4] != VERSION_3 {
        return Err(TileError::UnsupportedVersion(payload[4]));
    }
    if payload.len() < LADDER_FIXED_LEN {
        return Err(TileError::Truncated {
            need: LADDER_FIXED_LEN,
            have: payload.len(),
        });
    }
    let count = super::header::u16_at(payload, 22) as usize;
    let header_len = LADDER_FIXED_LEN + PLANE_ENTRY_LEN * count;
    if count > MAX_LADDER_PLANES {
        return Err(TileError::BadHeader(format!(
            "{count} planes (a rung has at most {MAX_LADDER_PLANES})"
        )));
    }
    if payload.len() < header_len {
        return Err(TileError::Truncated {
            need: header_len,
            have: payload.len(),
        });
    }
    let stored = super::header::u32_at(payload, 16);
    let computed = header_check(&payload[..header_len]);
    if stored != computed {
        return Err(TileError::BadCheck { stored, computed });
    }
    let rung = rung_of_ids(payload[5], payload[6]).ok_or_else(|| {
        TileError::BadHeader(format!(
            "rung id {} with basis id {} (rungs are 1 ptm with basis 0; 2 lrgb, 3 twolobe, 4 rgb with bases 1 to 4)",
            payload[5], payload[6]
        ))
    })?;
    if count != rung.coefficients() {
        return Err(TileError::BadHeader(format!(
            "{count} planes for rung {}, which has {}",
            rung.name(),
            rung.coefficients()
        )));
    }
    let bits = match payload[7] {
        8 => Bits::B8,
        16 => Bits::B16,
        other => {
            return Err(TileError::BadHeader(format!(
                "bit depth {other} (must be 8 or 16)"
            )))
        }
    };
    let core_width = super::header::u16_at(payload, 8) as u32;
    let core_height = super::header::u16_at(payload, 10) as u32;
    if core_width == 0 || core_height == 0 || core_width > MAX_TILE_SIZE || core_height > MAX_TILE_SIZE {
        return Err(TileError::BadHeader(format!(
            "core {core_width}×{core_height} (each side must be 1 to {MAX_TILE_SIZE})"
        )));
    }
    let border = Borders {
        left: payload[12] as u32,
        top: payload[13] as u32,
        right: payload[14] as u32,
        bottom: payload[15] as u32,
    };
    let filter = Filter::from_id(payload[20])
        .ok_or_else(|| TileError::BadHeader(format!("filter id {}", payload[20])))?;
    let codec = payload[21];
    if codec != CODEC_FILTER_ZSTD && codec != super::dct::CODEC_ID {
        return Err(TileError::UnknownCodec {
            group: "ladder",
            codec,
        });
    }
    if codec == super::dct::CODEC_ID && filter != Filter::None {
        return Err(TileError::BadHeader(format!(
            "the transform codec with filter {} (it takes none)",
            filter as u8
        )));
    }
    let length = super::header::u32_at(payload, 24) as u64;
    let mut planes = Vec::with_capacity(count);
    for i in 0..count {
        let at = LADDER_FIXED_LEN + PLANE_ENTRY_LEN * i;
        planes.push(PlaneCoding::parse(
            &payload[at..at + PLANE_ENTRY_LEN],
            &format!("plane {i} of rung {}", rung.name()),
        )?);
    }
    let coded = planes.iter().filter(|p| p.is_coded()).count();
    if coded > 0 && length == 0 {
        return Err(TileError::BadLayout("the block is empty".into()));
    }
    if coded == 0 && (length != 0 || filter != Filter::None || codec != CODEC_FILTER_ZSTD) {
        return Err(TileError::BadLayout(format!(
            "no plane is coded but the tile has a {length}-byte block, filter {} and codec {codec}",
            filter as u8
        )));
    }
    let end = header_len as u64 + length;
    if end > payload.len() as u64 {
        return Err(TileError::Truncated {
            need: usize::try_from(end).unwrap_or(usize::MAX),
            have: payload.len(),
        });
    }
    if end < payload.len() as u64 {
        return Err(TileError::BadLayout(format!(
            "{} trailing bytes after the block",
            payload.len() as u64 - end
        )));
    }
    let (sw, sh) = (
        (border.left + core_width + border.right) as u64,
        (border.top + core_height + border.bottom) as u64,
    );
    let texels = sw * sh;
    if texels > max_texels as u64 {
        return Err(TileError::TooLarge {
            texels,
            max: max_texels as u64,
        });
    }
    let n = texels as usize;
    let mut codes = vec![0u16; count * n];
    if coded > 0 && codec == super::dct::CODEC_ID {
        // the transform codec decodes straight to codes (docs/FORMAT.md §5.4;
        // its frame is refused above its bound before it is inflated)
        // straight into the coded planes' places
        let mut coded_planes: Vec<&mut [u16]> = codes
            .chunks_exact_mut(n)
            .zip(&planes)
            .filter(|(_, p)| p.is_coded())
            .map(|(c, _)| c)
            .collect();
        super::dct::decode_planes_to(
            &payload[header_len..],
            sw as usize,
            sh as usize,
            bits,
            "ladder",
            &mut coded_planes,
        )?;
    } else if coded > 0 {
        let expected = coded * n * bits.bytes();
        let mut raw = vec![0u8; expected];
        let found = zstd::bulk::Decompressor::new()
            .and_then(|mut d| d.decompress_to_buffer(&payload[header_len..], &mut raw))
            .map_err(|err| TileError::Decompress {
                group: "ladder",
                message: err.to_string(),
            })?;
        if found != expected {
            return Err(TileError::WrongLength {
                group: "ladder",
                expected,
                found,
            });
        }
        // each plane un-filtered on its own at the codes' width (the fast
        // inverse of version 1 and 2; one plane per call, so a hostile
        // filter id never meets more planes than the lockstep inverse holds)
        let sw = sw as usize;
        let block: Vec<u16> = match bits {
            Bits::B8 => {
                for plane in raw.chunks_exact_mut(n) {
                    unfilter_group::<u8>(plane, n, sw, filter);
                }
                raw.iter().map(|&v| u16::from(v)).collect()
            }
            Bits::B16 => {
                let mut wide: Vec<u16> = raw
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                for plane in wide.chunks_exact_mut(n) {
                    unfilter_group::<u16>(plane, n, sw, filter);
                }
                wide
            }
        };
        let coded_at = (0..count).filter(|&i| planes[i].is_coded());
        for (src, i) in block.chunks_exact(n).zip(coded_at) {
            codes[i * n..(i + 1) * n].copy_from_slice(src);
        }
    }
    Ok(LadderTile {
        rung,
        bits,
        core_width,
        core_height,
        border,
        planes,
        codes,
    })
}
