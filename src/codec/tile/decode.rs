//! Decoding a tile (all or some groups) and selecting groups without
//! recompressing.

use std::cell::RefCell;

use super::filter::{unfilter_group, Sample};
use super::*;
use crate::model::PlaneQuant;

/// A decoded tile: geometry and the planar codes of the groups decoded.
/// Every plane of a decoded group has its codes, in version 2 too: a constant
/// or absent plane holds code 0 everywhere, which its [`DecodedTile::plane_quant`]
/// maps to the implied value.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodedTile {
    /// Payload version, 1 or 2.
    pub version: u8,
    /// Version 1: the depth of every group. Version 2: the deepest group's
    /// (see [`DecodedTile::group_bits`]).
    pub bits: Bits,
    pub core_width: u32,
    pub core_height: u32,
    pub border: Borders,
    /// Stored size: core plus borders.
    pub width: u32,
    pub height: u32,
    /// 3 planes of width × height codes, one after the other.
    pub color: Option<Vec<u16>>,
    /// 6 planes (k0..k5).
    pub coef: Option<Vec<u16>>,
    /// 1 plane.
    pub residual: Option<Vec<u16>>,
    /// 3 planes (nx, ny, conf).
    pub normal: Option<Vec<u16>>,
    /// Version 2: each decoded group's depth and plane codings, by group id.
    /// None in version 1 (the manifest's quantisation applies).
    pub quant: [Option<GroupQuant>; 4],
}

impl DecodedTile {
    pub fn texels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Plane `index` of `group`, if decoded.
    pub fn plane(&self, group: Group, index: usize) -> Option<&[u16]> {
        let all = match group {
            Group::Color => self.color.as_ref(),
            Group::Coef => self.coef.as_ref(),
            Group::Residual => self.residual.as_ref(),
            Group::Normal => self.normal.as_ref(),
        }?;
        let n = self.texels();
        all.get(index * n..(index + 1) * n)
    }

    /// The bit depth of `group`'s codes (version 1: the tile's).
    pub fn group_bits(&self, group: Group) -> Bits {
        self.quant[group.id() as usize].map_or(self.bits, |q| q.bits)
    }

    /// Version 2: how plane `index` of `group` is stored in this tile. None in
    /// version 1 (the manifest says) or for a group not decoded.
    pub fn plane_coding(&self, group: Group, index: usize) -> Option<PlaneCoding> {
        let q = self.quant[group.id() as usize]?;
        (index < group.planes()).then(|| q.planes[index])
    }

    /// Version 2: the quantisation of plane `index` of `group` in this tile,
    /// value = (q − bias) · scale, constant and absent planes included
    /// ([`PlaneCoding::as_quant`]). None in version 1.
    pub fn plane_quant(&self, group: Group, index: usize) -> Option<PlaneQuant> {
        self.plane_coding(group, index).map(|c| c.as_quant())
    }
}

/// Decodes every group of a payload. `max_texels` bounds the stored size
/// (core plus borders) before anything is allocated.
pub fn decode_tile(payload: &[u8], max_texels: usize) -> Result<DecodedTile, TileError> {
    decode_tile_groups(payload, max_texels, GroupSet::ALL, false)
}

/// Decodes the groups of `groups` that the payload holds; with `require`, a
/// group asked for but absent is an error.
pub fn decode_tile_groups(
    payload: &[u8],
    max_texels: usize,
    groups: GroupSet,
    require: bool,
) -> Result<DecodedTile, TileError> {
    let header = parse_header(payload)?;
    let texels = header.stored_texels();
    if texels > max_texels as u64 {
        return Err(TileError::TooLarge {
            texels,
            max: max_texels as u64,
        });
    }
    if require {
        if let Some(missing) = groups.iter().find(|g| !header.group_set().contains(*g)) {
            return Err(TileError::MissingGroup(missing.name()));
        }
    }
    let (w, h) = (header.stored_width() as usize, header.stored_height() as usize);
    let n = w * h;
    let mut tile = DecodedTile {
        version: header.version,
        bits: header.bits,
        core_width: header.core_width,
        core_height: header.core_height,
        border: header.border,
        width: w as u32,
        height: h as u32,
        color: None,
        coef: None,
        residual: None,
        normal: None,
        quant: [None; 4],
    };
    for e in header.groups.iter().filter(|e| groups.contains(e.group)) {
        let coded = e.coded_planes();
        let mut values = if coded == 0 {
            Vec::new()
        } else {
            let expected = coded * n * e.bits.bytes();
            let block = &payload[e.offset as usize..e.offset as usize + e.length as usize];
            if e.codec == dct::CODEC_ID {
                // the transform codec decodes straight to codes (no filter)
                let mut values = vec![0u16; coded * n];
                dct::decode_planes(block, coded, w, h, e.bits, e.group.name(), &mut values)?;
                values
            } else {
                // bulk decompression into a buffer of exactly the size the planes
                // need: a frame claiming more fails instead of allocating it.
                let raw = zstd::bulk::decompress(block, expected).map_err(|err| TileError::Decompress {
                    group: e.group.name(),
                    message: err.to_string(),
                })?;
                if raw.len() != expected {
                    return Err(TileError::WrongLength {
                        group: e.group.name(),
                        expected,
                        found: raw.len(),
                    });
                }
                let mut values: Vec<u16> = match e.bits {
                    Bits::B8 => raw.iter().map(|&b| b as u16).collect(),
                    Bits::B16 => raw
                        .chunks_exact(2)
                        .map(|c| u16::from_le_bytes([c[0], c[1]]))
                        .collect(),
                };
                unfilter_planes(&mut values, n, w, e.filter, e.bits.max_code() as u16);
                values
            }
        };
        if let Some(codings) = e.planes {
            tile.quant[e.group.id() as usize] = Some(GroupQuant {
                bits: e.bits,
                planes: codings,
            });
            // spread the coded planes to their places; the others read code 0
            if coded < e.group.planes() {
                let mut all = vec![0u16; e.group.planes() * n];
                let coded_at = (0..e.group.planes()).filter(|&i| codings[i].is_coded());
                for (src, dst) in values.chunks_exact(n).zip(coded_at) {
                    all[dst * n..(dst + 1) * n].copy_from_slice(src);
                }
                values = all;
            }
        }
        match e.group {
            Group::Color => tile.color = Some(values),
            Group::Coef => tile.coef = Some(values),
            Group::Residual => tile.residual = Some(values),
            Group::Normal => tile.normal = Some(values),
        }
    }
    Ok(tile)
}

/// The relight planes of a tile's core, border cropped: 3 colour planes then
/// 6 coefficient planes of core_width × core_height codes each, row-major.
/// 8-bit when both groups are 8-bit, else 16-bit (a version-2 tile may mix
/// depths; the 8-bit group's codes are then widened).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CorePlanes {
    U8(Vec<u8>),
    U16(Vec<u16>),
}

/// What [`decode_relight_core`] gives: the header's geometry and depth, the
/// core's planes and (version 2) the two groups' codings.
#[derive(Clone, Debug, PartialEq)]
pub struct RelightCore {
    /// Payload version, 1 or 2.
    pub version: u8,
    /// As [`DecodedTile::bits`]: the deepest group's depth.
    pub bits: Bits,
    pub core_width: u32,
    pub core_height: u32,
    pub border: Borders,
    pub planes: CorePlanes,
    /// Version 2: the colour and coefficient groups' depths and plane codings
    /// (constant and absent planes hold code 0 in `planes`). None in version 1.
    pub quant: Option<(GroupQuant, GroupQuant)>,
}

/// Per-thread decoding state reused across tiles: one zstd context and the
/// buffers of one group's stored planes. Buffers above [`RETAINED_BYTES`]
/// are dropped after use, so a thread keeps at most a 256² tile's worth.
struct Scratch {
    zstd: zstd::bulk::Decompressor<'static>,
    raw: Vec<u8>,
    wide: Vec<u16>,
}

/// Bytes of scratch a thread keeps between tiles (a 256² tile with border 1
/// needs 6 · 258² · 2 ≈ 0.8 MB for its 16-bit coefficient block, twice that
/// with its widened copy).
const RETAINED_BYTES: usize = 2 << 20;

thread_local! {
    static SCRATCH: RefCell<Option<Scratch>> = const { RefCell::new(None) };
}

/// Decodes the colour and coefficient groups of a payload straight into the
/// core's planar layout: zstd into a reused per-thread buffer of exactly the
/// bytes the coded planes need (a frame claiming more fails, as in
/// [`decode_tile_groups`]), the prediction filter undone at the group's own
/// depth (8-bit codes as bytes) with all its planes in lockstep, then each
/// core row copied into place. The result equals
/// `decode_tile_groups(payload, max_texels, GroupSet::RELIGHT, true)` cropped
/// to the core, and every error is the one that call gives.
pub fn decode_relight_core(payload: &[u8], max_texels: usize) -> Result<RelightCore, TileError> {
    decode_relight_core_into(payload, max_texels, |_| None)
}

/// The shape of a core's planes: 8-bit or 16-bit codes, and how many (9 ×
/// core width × core height). What a buffer must be to take a decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PlanesShape {
    pub eight_bit: bool,
    pub len: usize,
}

impl PlanesShape {
    /// The shape of `planes`.
    pub fn of(planes: &CorePlanes) -> PlanesShape {
        match planes {
            CorePlanes::U8(v) => PlanesShape {
                eight_bit: true,
                len: v.len(),
            },
            CorePlanes::U16(v) => PlanesShape {
                eight_bit: false,
                len: v.len(),
            },
        }
    }

    /// Bytes of such planes.
    pub fn bytes(&self) -> usize {
        self.len * if self.eight_bit { 1 } else { 2 }
    }

    /// New zeroed planes of this shape.
    pub fn zeroed(&self) -> CorePlanes {
        if self.eight_bit {
            CorePlanes::U8(vec![0; self.len])
        } else {
            CorePlanes::U16(vec![0; self.len])
        }
    }
}

/// As [`decode_relight_core`], into planes `buffer` offers for the core's
/// shape (any contents: every code is written, uncoded planes as 0), else
/// into new memory. The server offers already-touched spare buffers
/// (`relit::SparePlanes`), so that a tile decoded for the first time does
/// not fault its core's pages in while a request waits. A buffer of another
/// shape is dropped.
pub fn decode_relight_core_into(
    payload: &[u8],
    max_texels: usize,
    buffer: impl FnOnce(PlanesShape) -> Option<CorePlanes>,
) -> Result<RelightCore, TileError> {
    let header = parse_header(payload)?;
    let texels = header.stored_texels();
    if texels > max_texels as u64 {
        return Err(TileError::TooLarge {
            texels,
            max: max_texels as u64,
        });
    }
    let entry = |g: Group| {
        header
            .groups
            .iter()
            .find(|e| e.group == g)
            .copied()
            .ok_or(TileError::MissingGroup(g.name()))
    };
    let (color, coef) = (entry(Group::Color)?, entry(Group::Coef)?);
    let (cw, ch) = (header.core_width as usize, header.core_height as usize);
    let m = cw * ch;
    let shape = PlanesShape {
        eight_bit: color.bits == Bits::B8 && coef.bits == Bits::B8,
        len: m * 9,
    };
    let mut planes = match buffer(shape) {
        Some(mut given) if PlanesShape::of(&given) == shape => {
            // every coded plane is written whole below; the others read as 0
            for (e, first) in [(&color, 0), (&coef, 3)] {
                for p in 0..e.group.planes() {
                    if !e.codings().is_none_or(|c| c[p].is_coded()) {
                        let plane = (first + p) * m..(first + p + 1) * m;
                        match &mut given {
                            CorePlanes::U8(v) => v[plane].fill(0),
                            CorePlanes::U16(v) => v[plane].fill(0),
                        }
                    }
                }
            }
            given
        }
        _ => shape.zeroed(),
    };
    SCRATCH.with(|cell| {
        let mut slot = cell.borrow_mut();
        let mut scratch = match slot.take() {
            Some(s) => s,
            None => Scratch {
                zstd: zstd::bulk::Decompressor::new().map_err(|err| TileError::Decompress {
                    group: Group::Color.name(),
                    message: err.to_string(),
                })?,
                raw: Vec::new(),
                wide: Vec::new(),
            },
        };
        let result = decode_group_into(&mut scratch, payload, &header, &color, 0, &mut planes)
            .and_then(|()| decode_group_into(&mut scratch, payload, &header, &coef, 3, &mut planes));
        if scratch.raw.capacity() > RETAINED_BYTES {
            scratch.raw = Vec::new();
        }
        if scratch.wide.capacity() * 2 > RETAINED_BYTES {
            scratch.wide = Vec::new();
        }
        *slot = Some(scratch);
        result
    })?;
    let quant = match (color.planes, coef.planes) {
        (Some(c), Some(k)) => Some((
            GroupQuant {
                bits: color.bits,
                planes: c,
            },
            GroupQuant {
                bits: coef.bits,
                planes: k,
            },
        )),
        _ => None,
    };
    Ok(RelightCore {
        version: header.version,
        bits: header.bits,
        core_width: header.core_width,
        core_height: header.core_height,
        border: header.border,
        planes,
        quant,
    })
}

/// Decompresses and un-filters group `e` and copies its core rows to planes
/// `first..` of `out` (uncoded planes stay code 0).
fn decode_group_into(
    s: &mut Scratch,
    payload: &[u8],
    header: &TileHeader,
    e: &GroupEntry,
    first: usize,
    out: &mut CorePlanes,
) -> Result<(), TileError> {
    let coded = e.coded_planes();
    if coded == 0 {
        return Ok(());
    }
    let (w, h) = (header.stored_width() as usize, header.stored_height() as usize);
    let n = w * h;
    // plane i of the block goes to plane slot_of[i] of the group
    let mut slot_of = [0usize; MAX_GROUP_PLANES];
    match e.codings() {
        Some(codings) => {
            let coded_at = (0..e.group.planes()).filter(|&i| codings[i].is_coded());
            for (slot, i) in slot_of.iter_mut().zip(coded_at) {
                *slot = i;
            }
        }
        None => slot_of.iter_mut().enumerate().for_each(|(i, s)| *s = i),
    }
    let crop = Crop {
        w,
        n,
        bx: header.border.left as usize,
        by: header.border.top as usize,
        cw: header.core_width as usize,
        ch: header.core_height as usize,
    };
    let block = &payload[e.offset as usize..e.offset as usize + e.length as usize];
    if e.codec == dct::CODEC_ID {
        // the transform codec decodes straight to codes (docs/FORMAT.md §5.4)
        s.wide.clear();
        s.wide.resize(coded * n, 0);
        dct::decode_planes(block, coded, w, h, e.bits, e.group.name(), &mut s.wide)?;
        match out {
            CorePlanes::U8(dst) => crop.copy(&s.wide, &slot_of[..coded], first, dst, |v| v as u8),
            CorePlanes::U16(dst) => crop.copy(&s.wide, &slot_of[..coded], first, dst, |v| v),
        }
        return Ok(());
    }
    let expected = coded * n * e.bits.bytes();
    if s.raw.len() < expected {
        s.raw.resize(expected, 0);
    }
    let raw = &mut s.raw[..expected];
    // a destination of exactly the planes' bytes: a frame claiming more fails
    let found = s
        .zstd
        .decompress_to_buffer(block, raw)
        .map_err(|err| TileError::Decompress {
            group: e.group.name(),
            message: err.to_string(),
        })?;
    if found != expected {
        return Err(TileError::WrongLength {
            group: e.group.name(),
            expected,
            found,
        });
    }
    match e.bits {
        Bits::B8 => {
            unfilter_group::<u8>(raw, n, w, e.filter);
            match out {
                CorePlanes::U8(dst) => crop.copy(raw, &slot_of[..coded], first, dst, |v| v),
                CorePlanes::U16(dst) => crop.copy(raw, &slot_of[..coded], first, dst, u16::from),
            }
        }
        Bits::B16 => {
            s.wide.clear();
            s.wide
                .extend(raw.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])));
            unfilter_group::<u16>(&mut s.wide, n, w, e.filter);
            match out {
                CorePlanes::U16(dst) => crop.copy(&s.wide, &slot_of[..coded], first, dst, |v| v),
                // not reached: a 16-bit group makes the core 16-bit
                CorePlanes::U8(_) => {}
            }
        }
    }
    Ok(())
}

/// The core's place in a group's stored planes.
struct Crop {
    /// Stored width and texels per stored plane.
    w: usize,
    n: usize,
    /// Left and top border.
    bx: usize,
    by: usize,
    /// Core size.
    cw: usize,
    ch: usize,
}

impl Crop {
    /// Copies the core rows of each stored plane `i` to core plane
    /// `first + slots[i]` of `dst`, converting each code with `conv`.
    fn copy<S: Sample, D: Copy>(
        &self,
        src: &[S],
        slots: &[usize],
        first: usize,
        dst: &mut [D],
        conv: impl Fn(S) -> D,
    ) {
        let m = self.cw * self.ch;
        if m == 0 {
            return;
        }
        for (plane, &slot) in src.chunks_exact(self.n).zip(slots) {
            let out = &mut dst[(first + slot) * m..(first + slot + 1) * m];
            let rows = plane[self.by * self.w..].chunks_exact(self.w);
            for (o, row) in out.chunks_exact_mut(self.cw).zip(rows) {
                for (d, &v) in o.iter_mut().zip(&row[self.bx..self.bx + self.cw]) {
                    *d = conv(v);
                }
            }
        }
    }
}

/// Rewrites a payload to hold only `groups`, copying their compressed blocks
/// and (version 2) their plane entries unchanged (no recompression) and
/// rewriting the header's offsets. Every group
/// asked for must be present, except that [`GroupSet::ALL`] (`all`) means
/// every group the payload holds.
pub fn select_groups(payload: &[u8], groups: GroupSet) -> Result<Vec<u8>, TileError> {
    if groups.is_empty() {
        return Err(TileError::NoGroups);
    }
    let header = parse_header(payload)?;
    let groups = if groups == GroupSet::ALL {
        header.group_set()
    } else {
        groups
    };
    if let Some(missing) = groups.iter().find(|g| !header.group_set().contains(*g)) {
        return Err(TileError::MissingGroup(missing.name()));
    }
    let kept: Vec<GroupEntry> = header
        .groups
        .iter()
        .filter(|e| groups.contains(e.group))
        .copied()
        .collect();
    let mut out_header = TileHeader {
        groups: Vec::with_capacity(kept.len()),
        ..header
    };
    let mut offset = (FIXED_HEADER_LEN + kept.iter().map(GroupEntry::len).sum::<usize>()) as u32;
    for e in &kept {
        out_header.groups.push(GroupEntry { offset, ..*e });
        offset += e.length; // no overflow: the kept blocks fit in the original payload
    }
    let mut out = Vec::with_capacity(offset as usize);
    out_header.write(&mut out);
    for e in &kept {
        out.extend_from_slice(&payload[e.offset as usize..(e.offset + e.length) as usize]);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn maps(bits: Bits, w: u32, h: u32, seed: u64) -> QuantMaps {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        let max = bits.max_code() as u16;
        let n = (w * h) as usize;
        QuantMaps {
            width: w,
            height: h,
            params: crate::model::QuantParams::fit([&[0.0f32, 1.0, 0.0, 1.0, 0.0, 1.0][..]], bits),
            color: (0..n * 3).map(|i| (i as u16 / 3).wrapping_mul(7) & max).collect(),
            coef: (0..n * TERMS).map(|_| rng.gen::<u16>() & max).collect(),
        }
    }

    /// The reference's result cropped to the core, as the direct decode gives it.
    fn reference(payload: &[u8], max: usize) -> Result<RelightCore, TileError> {
        let t = decode_tile_groups(payload, max, GroupSet::RELIGHT, true)?;
        let (cw, ch) = (t.core_width as usize, t.core_height as usize);
        let (sw, n) = (t.width as usize, t.texels());
        let (color, coef) = (t.color.as_deref().unwrap(), t.coef.as_deref().unwrap());
        let mut all = Vec::new();
        for p in 0..9 {
            let plane = if p < 3 {
                &color[p * n..(p + 1) * n]
            } else {
                &coef[(p - 3) * n..(p - 2) * n]
            };
            for y in 0..ch {
                let row = (y + t.border.top as usize) * sw + t.border.left as usize;
                all.extend_from_slice(&plane[row..row + cw]);
            }
        }
        let eight = t.group_bits(Group::Color) == Bits::B8 && t.group_bits(Group::Coef) == Bits::B8;
        let planes = if eight {
            CorePlanes::U8(all.iter().map(|&v| v as u8).collect())
        } else {
            CorePlanes::U16(all)
        };
        let quant = t.quant[0].zip(t.quant[1]);
        Ok(RelightCore {
            version: t.version,
            bits: t.bits,
            core_width: t.core_width,
            core_height: t.core_height,
            border: t.border,
            planes,
            quant,
        })
    }

    /// Rebuilds a payload from its header with `edit` applied to the blocks
    /// (offsets and lengths recomputed, the header check rewritten), so the
    /// header stays valid and only the blocks lie.
    fn rebuild(payload: &[u8], edit: impl Fn(Group, Vec<u8>) -> Vec<u8>) -> Vec<u8> {
        let header = parse_header(payload).unwrap();
        let blocks: Vec<Vec<u8>> = header
            .groups
            .iter()
            .map(|e| {
                edit(
                    e.group,
                    payload[e.offset as usize..(e.offset + e.length) as usize].to_vec(),
                )
            })
            .collect();
        let mut out_header = header.clone();
        let mut offset = header.len() as u32;
        for (e, b) in out_header.groups.iter_mut().zip(&blocks) {
            e.offset = offset;
            e.length = b.len() as u32;
            offset += e.length;
        }
        let mut out = Vec::new();
        out_header.write(&mut out);
        for b in &blocks {
            out.extend_from_slice(b);
        }
        out
    }

    #[test]
    fn hostile_payloads_give_the_reference_errors() {
        for (bits, filter) in [
            (Bits::B8, Filter::Gradient),
            (Bits::B16, Filter::Gradient),
            (Bits::B8, Filter::Plane),
            (Bits::B16, Filter::Plane),
        ] {
            let m = maps(bits, 11, 9, 5);
            let geom = TileGeometry::for_tile(11, 9, 8, 1, 1, 0).unwrap();
            let max = 100;
            let n = (geom.stored_width() * geom.stored_height()) as usize;
            let payload = encode_tile_with(&m, None, &geom, 1, &[filter]).unwrap();
            let same = |p: &[u8], max: usize, what: &str| {
                let (got, want) = (decode_relight_core(p, max), reference(p, max));
                assert_eq!(got, want, "{bits:?}: {what}");
                got
            };
            assert!(same(&payload, max, "intact").is_ok());
            for len in 0..payload.len() {
                assert!(same(&payload[..len], max, &format!("truncated to {len}")).is_err());
            }
            for at in 0..payload.len() {
                let mut p = payload.clone();
                p[at] ^= 0x55;
                let _ = same(&p, max, &format!("byte {at} flipped"));
            }
            assert!(matches!(
                same(&payload, 20, "too large"),
                Err(TileError::TooLarge { texels: 36, max: 20 })
            ));
            let color_only = select_groups(&payload, GroupSet::COLOR).unwrap();
            assert_eq!(
                same(&color_only, max, "no coef"),
                Err(TileError::MissingGroup("coef"))
            );
            // blocks that decompress to more, or fewer, bytes than the planes need
            let expected = 6 * n * bits.bytes();
            let longer = rebuild(&payload, |g, b| match g {
                Group::Coef => zstd::bulk::compress(&vec![1u8; expected + 7], 1).unwrap(),
                _ => b,
            });
            assert!(matches!(
                same(&longer, max, "longer"),
                Err(TileError::Decompress { group: "coef", .. })
            ));
            let shorter = rebuild(&payload, |g, b| match g {
                Group::Color => zstd::bulk::compress(&vec![1u8; 3 * n * bits.bytes() - 5], 1).unwrap(),
                _ => b,
            });
            assert_eq!(
                same(&shorter, max, "shorter"),
                Err(TileError::WrongLength {
                    group: "color",
                    expected: 3 * n * bits.bytes(),
                    found: 3 * n * bits.bytes() - 5
                })
            );
            let garbage = rebuild(&payload, |g, b| match g {
                Group::Coef => b.iter().map(|v| v.wrapping_add(1)).collect(),
                _ => b,
            });
            assert!(matches!(
                same(&garbage, max, "garbage"),
                Err(TileError::Decompress { group: "coef", .. })
            ));
            // after an error, the thread's reused context still decodes
            assert!(same(&payload, max, "intact again").is_ok());
        }
    }
}
