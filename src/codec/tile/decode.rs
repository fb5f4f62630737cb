//! Decoding a tile (all or some groups) and selecting groups without
//! recompressing.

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
