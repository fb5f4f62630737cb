//! The payload header: its fields, its check, writing and validating parsing.

use super::*;

/// One group's entry in the header.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupEntry {
    pub group: Group,
    pub filter: Filter,
    /// The group's bit depth (version 1: the header's, the same for all).
    pub bits: Bits,
    /// Offset of the zstd block from the start of the payload.
    pub offset: u32,
    /// Length of the zstd block (version 2: 0 when no plane is coded).
    pub length: u32,
    /// Version 2: how the block codes the planes, [`CODEC_FILTER_ZSTD`] or
    /// [`dct::CODEC_ID`] (version 1: always the former).
    pub codec: u8,
    /// Version 2 only: the planes' modes and per-tile quantisation (the first
    /// `group.planes()` entries). Version 1 takes the manifest's.
    pub planes: Option<[PlaneCoding; MAX_GROUP_PLANES]>,
}

impl GroupEntry {
    /// Bytes of this entry in the header: 12, plus 12 per plane in version 2.
    pub fn len(&self) -> usize {
        GROUP_ENTRY_LEN + self.planes.map_or(0, |_| PLANE_ENTRY_LEN * self.group.planes())
    }
    pub fn is_empty(&self) -> bool {
        false
    }
    /// The group's planes' codings (version 2), in plane order.
    pub fn codings(&self) -> Option<&[PlaneCoding]> {
        self.planes.as_ref().map(|p| &p[..self.group.planes()])
    }
    /// Planes whose codes are in the block: all in version 1.
    pub fn coded_planes(&self) -> usize {
        self.codings()
            .map_or(self.group.planes(), |p| p.iter().filter(|c| c.is_coded()).count())
    }
}

/// The parsed header of a payload.
#[derive(Clone, Debug, PartialEq)]
pub struct TileHeader {
    /// Payload version: 1 (one bit depth, the manifest's quantisation) or 2
    /// (per-group depth, per-plane modes and quantisation).
    pub version: u8,
    /// Version 1: the depth of every group. Version 2: the deepest group's.
    pub bits: Bits,
    pub core_width: u32,
    pub core_height: u32,
    pub border: Borders,
    /// In storage order (ascending group id).
    pub groups: Vec<GroupEntry>,
}

impl TileHeader {
    pub fn stored_width(&self) -> u32 {
        self.border.left + self.core_width + self.border.right
    }
    pub fn stored_height(&self) -> u32 {
        self.border.top + self.core_height + self.border.bottom
    }
    pub fn stored_texels(&self) -> u64 {
        self.stored_width() as u64 * self.stored_height() as u64
    }
    pub fn group_set(&self) -> GroupSet {
        self.groups.iter().fold(GroupSet::NONE, |s, e| s.with(e.group))
    }
    /// Bytes of the header: 20 + 12 per group (+ 12 per plane in version 2).
    pub fn len(&self) -> usize {
        FIXED_HEADER_LEN + self.groups.iter().map(GroupEntry::len).sum::<usize>()
    }
    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    pub(super) fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&MAGIC);
        out.push(self.version);
        // version 2: each group has its own depth; byte 5 is reserved
        out.push(if self.version == VERSION_1 {
            self.bits.count() as u8
        } else {
            0
        });
        out.push(self.groups.len() as u8);
        out.push(0);
        out.extend_from_slice(&(self.core_width as u16).to_le_bytes());
        out.extend_from_slice(&(self.core_height as u16).to_le_bytes());
        let b = self.border;
        out.extend_from_slice(&[b.left as u8, b.top as u8, b.right as u8, b.bottom as u8]);
        let check_at = out.len();
        out.extend_from_slice(&[0; 4]);
        for e in &self.groups {
            match e.codings() {
                None => out.extend_from_slice(&[e.group.id(), e.filter as u8, 0, 0]),
                Some(_) => {
                    out.extend_from_slice(&[e.group.id(), e.filter as u8, e.bits.count() as u8, e.codec])
                }
            }
            out.extend_from_slice(&e.offset.to_le_bytes());
            out.extend_from_slice(&e.length.to_le_bytes());
            for p in e.codings().unwrap_or(&[]) {
                p.write(out);
            }
        }
        let check = header_check(&out[check_at - 16..]);
        out[check_at..check_at + 4].copy_from_slice(&check.to_le_bytes());
    }
}

/// The header check: 32-bit FNV-1a over the header's bytes except the check
/// itself, i.e. bytes 0..16 then 20..(end of the group entries) of `header`. Any single
/// changed byte changes it (each FNV-1a step is a bijection of the state).
pub fn header_check(header: &[u8]) -> u32 {
    const OFFSET_BASIS: u32 = 0x811c_9dc5;
    const PRIME: u32 = 0x0100_0193;
    let (fixed, rest) = (&header[..16.min(header.len())], header.get(20..).unwrap_or(&[]));
    fixed
        .iter()
        .chain(rest)
        .fold(OFFSET_BASIS, |h, &b| (h ^ b as u32).wrapping_mul(PRIME))
}

pub(super) fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
pub(super) fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn bits_of(byte: u8, what: &str) -> Result<Bits, TileError> {
    match byte {
        8 => Ok(Bits::B8),
        16 => Ok(Bits::B16),
        other => Err(TileError::BadHeader(format!(
            "{what}bit depth {other} (must be 8 or 16)"
        ))),
    }
}

/// Parses and validates a payload's header (version 1 or 2): magic, version,
/// field ranges, and that the groups' blocks follow the header contiguously,
/// in order, and end exactly at the end of the payload. Decompresses nothing.
pub fn parse_header(payload: &[u8]) -> Result<TileHeader, TileError> {
    if payload.len() < FIXED_HEADER_LEN {
        if !MAGIC.starts_with(&payload[..payload.len().min(4)]) {
            return Err(TileError::BadMagic);
        }
        return Err(TileError::Truncated {
            need: FIXED_HEADER_LEN,
            have: payload.len(),
        });
    }
    if payload[..4] != MAGIC {
        return Err(TileError::BadMagic);
    }
    let version = payload[4];
    if version != VERSION_1 && version != VERSION_2 {
        return Err(TileError::UnsupportedVersion(version));
    }
    let n = payload[6] as usize;
    if n == 0 || n > Group::ALL.len() {
        return Err(TileError::BadHeader(format!("{n} plane groups (must be 1 to 4)")));
    }
    // The header's length: fixed in version 1; in version 2 each entry's
    // length follows from its group id, read before the check can be verified
    // (an unknown id is refused here, a corrupted known one by the check).
    let mut header_len = FIXED_HEADER_LEN;
    for _ in 0..n {
        let mut len = GROUP_ENTRY_LEN;
        if version == VERSION_2 {
            let Some(&id) = payload.get(header_len) else {
                return Err(TileError::Truncated {
                    need: header_len + GROUP_ENTRY_LEN,
                    have: payload.len(),
                });
            };
            let group = Group::from_id(id).ok_or_else(|| TileError::BadHeader(format!("group id {id}")))?;
            len += PLANE_ENTRY_LEN * group.planes();
        }
        header_len += len;
    }
    if payload.len() < header_len {
        return Err(TileError::Truncated {
            need: header_len,
            have: payload.len(),
        });
    }
    let stored = u32_at(payload, 16);
    let computed = header_check(&payload[..header_len]);
    if stored != computed {
        return Err(TileError::BadCheck { stored, computed });
    }
    let header_bits = if version == VERSION_1 {
        Some(bits_of(payload[5], "")?)
    } else if payload[5] != 0 {
        return Err(TileError::BadHeader("reserved byte 5 is not 0".into()));
    } else {
        None
    };
    if payload[7] != 0 {
        return Err(TileError::BadHeader("reserved byte 7 is not 0".into()));
    }
    let core_width = u16_at(payload, 8) as u32;
    let core_height = u16_at(payload, 10) as u32;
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
    let mut groups: Vec<GroupEntry> = Vec::with_capacity(n);
    let mut expected_offset = header_len as u64;
    let mut at = FIXED_HEADER_LEN;
    for _ in 0..n {
        let e = &payload[at..at + GROUP_ENTRY_LEN];
        let group = Group::from_id(e[0]).ok_or_else(|| TileError::BadHeader(format!("group id {}", e[0])))?;
        if let Some(prev) = groups.last().map(|g| g.group) {
            if group <= prev {
                return Err(TileError::BadHeader(format!(
                    "group {} after {}: groups must be in ascending order, once each",
                    group.name(),
                    prev.name()
                )));
            }
        }
        let filter =
            Filter::from_id(e[1]).ok_or_else(|| TileError::BadHeader(format!("filter id {}", e[1])))?;
        let (bits, planes, codec) = match header_bits {
            Some(bits) => {
                if e[2] != 0 || e[3] != 0 {
                    return Err(TileError::BadHeader(format!(
                        "reserved bytes of the {} entry are not 0",
                        group.name()
                    )));
                }
                (bits, None, CODEC_FILTER_ZSTD)
            }
            None => {
                let bits = bits_of(e[2], &format!("{} group: ", group.name()))?;
                if e[3] != CODEC_FILTER_ZSTD && e[3] != dct::CODEC_ID {
                    return Err(TileError::UnknownCodec {
                        group: group.name(),
                        codec: e[3],
                    });
                }
                // the transform codec has no prediction filter
                if e[3] == dct::CODEC_ID && filter != Filter::None {
                    return Err(TileError::BadHeader(format!(
                        "{} group: the transform codec with filter {} (it takes none)",
                        group.name(),
                        filter as u8
                    )));
                }
                let mut planes = [PlaneCoding::Absent; MAX_GROUP_PLANES];
                for (i, p) in planes.iter_mut().take(group.planes()).enumerate() {
                    let from = at + GROUP_ENTRY_LEN + PLANE_ENTRY_LEN * i;
                    *p = PlaneCoding::parse(
                        &payload[from..from + PLANE_ENTRY_LEN],
                        &format!("plane {i} of the {} group", group.name()),
                    )?;
                }
                (bits, Some(planes), e[3])
            }
        };
        let offset = u32_at(e, 4);
        let length = u32_at(e, 8);
        let entry = GroupEntry {
            group,
            filter,
            bits,
            offset,
            length,
            codec,
            planes,
        };
        if offset as u64 != expected_offset {
            return Err(TileError::BadLayout(format!(
                "{} block at offset {offset}, expected {expected_offset} (blocks follow the header contiguously)",
                group.name()
            )));
        }
        let coded = entry.coded_planes();
        if coded > 0 && length == 0 {
            return Err(TileError::BadLayout(format!("{} block is empty", group.name())));
        }
        if coded == 0 && (length != 0 || filter != Filter::None) {
            return Err(TileError::BadLayout(format!(
                "{} group codes no plane but has a {length}-byte block and filter {}",
                group.name(),
                filter as u8
            )));
        }
        expected_offset += length as u64;
        at += entry.len();
        groups.push(entry);
    }
    if expected_offset > payload.len() as u64 {
        return Err(TileError::Truncated {
            need: usize::try_from(expected_offset).unwrap_or(usize::MAX),
            have: payload.len(),
        });
    }
    if expected_offset < payload.len() as u64 {
        return Err(TileError::BadLayout(format!(
            "{} trailing bytes after the last block",
            payload.len() as u64 - expected_offset
        )));
    }
    let bits = header_bits.unwrap_or_else(|| {
        if groups.iter().any(|g| g.bits == Bits::B16) {
            Bits::B16
        } else {
            Bits::B8
        }
    });
    Ok(TileHeader {
        version,
        bits,
        core_width,
        core_height,
        border,
        groups,
    })
}
