//! The tile payload: a small fixed header, then one independently
//! zstd-compressed block per plane group (colour: 3 planes, coefficients: 6,
//! residual: 1), each holding its planes planar after a prediction filter chosen
//! per group by measured size. The byte layout is specified in docs/FORMAT.md;
//! this module is its reference implementation.
//!
//! Geometry: a tile covers its core (T × T, smaller at the right and bottom
//! edges of the level) plus a border of B texels copied from the neighbouring
//! tiles, so a client can filter bilinearly across tile seams. At the texture's
//! edges there is no neighbour, and the border is simply absent on that side
//! (0 in the header) rather than filled with replicated texels: nothing is
//! invented, and clamping is left to the client, which knows it is at the edge.
//! The header records the border of each side, so every tile is self-describing.
//! The header holds no tile coordinate, so identical tiles are identical bytes
//! and the archive stores them once.
//!
//! Decoding trusts nothing: every size is checked against the header and a
//! caller-given texel bound before anything is allocated, and each block must
//! decompress to exactly the bytes its planes need. A 32-bit check over the
//! header and zstd's content checksum on every block mean a corrupted payload
//! fails to decode rather than decoding to other values.

use crate::model::{Bits, QuantMaps, TERMS};

/// First bytes of every tile payload.
pub const MAGIC: [u8; 4] = *b"RLTL";
/// Version of the payload layout.
pub const VERSION: u8 = 1;
/// Bytes of the fixed part of the header (the last 4 are the header check).
pub const FIXED_HEADER_LEN: usize = 20;
/// Bytes of one group entry in the header.
pub const GROUP_ENTRY_LEN: usize = 12;
/// The largest core side the header can describe and the writer accepts.
pub const MAX_TILE_SIZE: u32 = 4096;
/// The largest border the header can describe.
pub const MAX_BORDER: u32 = 255;
/// zstd level used to choose the filter (the winner is then compressed at the
/// requested level): measuring every candidate at a high level would multiply
/// the encoding time for a choice that rarely differs.
const PROBE_LEVEL: i32 = 1;
/// Rows per band of the probe sample (see [`encode_tile_with`]).
const PROBE_ROWS: usize = 8;

/// Errors encoding, decoding or rewriting a tile payload.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum TileError {
    /// The payload ends before its header or blocks do.
    #[error("tile payload is truncated: {need} bytes needed, {have} present")]
    Truncated { need: usize, have: usize },
    /// The payload does not start with the tile magic.
    #[error("not a relume tile payload (bad magic)")]
    BadMagic,
    /// A payload layout version this reader does not know.
    #[error("tile payload version {0} is not supported (this reader knows version 1)")]
    UnsupportedVersion(u8),
    /// The header's check value does not match its bytes (a corrupted header).
    #[error("tile header check {stored:#010x} does not match its bytes ({computed:#010x})")]
    BadCheck { stored: u32, computed: u32 },
    /// A header field out of range: bits, sizes, group ids, filters, reserved bytes.
    #[error("bad tile header: {0}")]
    BadHeader(String),
    /// Group offsets and lengths do not tile the payload exactly.
    #[error("bad tile layout: {0}")]
    BadLayout(String),
    /// The stored texels exceed the caller's bound.
    #[error("tile of {texels} texels exceeds the limit of {max}")]
    TooLarge { texels: u64, max: u64 },
    /// A zstd block failed to decompress (corrupt, or larger than its planes).
    #[error("{group} block does not decompress: {message}")]
    Decompress { group: &'static str, message: String },
    /// A block decompressed to a different size than its planes need.
    #[error("{group} block holds {found} bytes, its planes need {expected}")]
    WrongLength {
        group: &'static str,
        expected: usize,
        found: usize,
    },
    /// A plane group was asked for that the payload does not hold.
    #[error("the tile has no {0} planes")]
    MissingGroup(&'static str),
    /// An empty set of plane groups.
    #[error("no plane groups selected")]
    NoGroups,
    /// A plane group name other than color, coef, residual.
    #[error("unknown plane group '{0}' (use color, coef, residual)")]
    UnknownGroup(String),
    /// Encoder input that does not fit: geometry outside the maps, wrong residual length.
    #[error("cannot encode tile: {0}")]
    BadInput(String),
    /// zstd failed to compress (out of memory or a bad level).
    #[error("zstd compression failed: {0}")]
    Compress(String),
}

/// A plane group: the unit a client fetches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Group {
    /// base_r, base_g, base_b.
    Color = 0,
    /// k0..k5.
    Coef = 1,
    /// The RMS residual of the fit.
    Residual = 2,
}

impl Group {
    /// All groups, in storage order.
    pub const ALL: [Group; 3] = [Group::Color, Group::Coef, Group::Residual];

    pub fn id(self) -> u8 {
        self as u8
    }

    pub fn from_id(id: u8) -> Option<Group> {
        Group::ALL.get(id as usize).copied()
    }

    /// Planes in the group: 3, 6, 1.
    pub fn planes(self) -> usize {
        match self {
            Group::Color => 3,
            Group::Coef => TERMS,
            Group::Residual => 1,
        }
    }

    /// `color`, `coef`, `residual` (as in the manifest and `?planes=`).
    pub fn name(self) -> &'static str {
        match self {
            Group::Color => "color",
            Group::Coef => "coef",
            Group::Residual => "residual",
        }
    }
}

/// A set of plane groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct GroupSet(u8);

impl GroupSet {
    pub const NONE: GroupSet = GroupSet(0);
    pub const COLOR: GroupSet = GroupSet(1);
    pub const COEF: GroupSet = GroupSet(2);
    pub const RESIDUAL: GroupSet = GroupSet(4);
    /// Colour and coefficients: what relighting needs.
    pub const RELIGHT: GroupSet = GroupSet(3);
    pub const ALL: GroupSet = GroupSet(7);

    pub fn of(group: Group) -> GroupSet {
        GroupSet(1 << group.id())
    }
    pub fn contains(self, group: Group) -> bool {
        self.0 & (1 << group.id()) != 0
    }
    pub fn with(self, group: Group) -> GroupSet {
        GroupSet(self.0 | 1 << group.id())
    }
    pub fn union(self, other: GroupSet) -> GroupSet {
        GroupSet(self.0 | other.0)
    }
    pub fn intersection(self, other: GroupSet) -> GroupSet {
        GroupSet(self.0 & other.0)
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// True when every group of `other` is in `self`.
    pub fn covers(self, other: GroupSet) -> bool {
        other.0 & !self.0 == 0
    }
    /// The groups, in storage order.
    pub fn iter(self) -> impl Iterator<Item = Group> {
        Group::ALL.into_iter().filter(move |g| self.contains(*g))
    }

    /// Parses a comma-separated list of group names (`color,coef`), or `all`.
    /// Whitespace and repeats are accepted; an empty list is an error.
    pub fn parse(text: &str) -> Result<GroupSet, TileError> {
        let mut set = GroupSet::NONE;
        for name in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            set = match name.to_ascii_lowercase().as_str() {
                "all" => set.union(GroupSet::ALL),
                "color" | "colour" => set.with(Group::Color),
                "coef" => set.with(Group::Coef),
                "residual" => set.with(Group::Residual),
                _ => return Err(TileError::UnknownGroup(name.to_string())),
            };
        }
        if set.is_empty() {
            return Err(TileError::NoGroups);
        }
        Ok(set)
    }
}

/// The prediction filter of a group's planes. Values are predicted from the
/// already-coded neighbours a = left, b = up, c = up-left of the same plane, and
/// the stored value is (v − prediction) mod 2^bits. On row 0 every filter but
/// `None` predicts from the left (0 at the very first texel), in column 0 from
/// above.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Filter {
    /// Prediction 0: the values themselves.
    None = 0,
    /// Prediction a.
    Left = 1,
    /// Prediction b.
    Up = 2,
    /// Prediction ⌊(a + b) / 2⌋.
    Average = 3,
    /// The LOCO-I median edge detector: min(a, b) if c ≥ max(a, b), max(a, b) if
    /// c ≤ min(a, b), else a + b − c.
    Gradient = 4,
}

impl Filter {
    pub const ALL: [Filter; 5] = [
        Filter::None,
        Filter::Left,
        Filter::Up,
        Filter::Average,
        Filter::Gradient,
    ];

    pub fn from_id(id: u8) -> Option<Filter> {
        Filter::ALL.get(id as usize).copied()
    }
}

/// Border widths of a tile, per side, in texels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Borders {
    pub left: u32,
    pub top: u32,
    pub right: u32,
    pub bottom: u32,
}

/// Where a tile lies in its level: core origin and size, and its borders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TileGeometry {
    /// Core origin in texels of the level.
    pub x: u32,
    pub y: u32,
    pub core_width: u32,
    pub core_height: u32,
    pub border: Borders,
}

impl TileGeometry {
    /// Tile (tx, ty) of a level_w × level_h level with tiles of `tile_size`
    /// and `border`: the core is the remaining texels at the right and bottom
    /// edges, and the border is cut to the texels that exist. None for a tile
    /// outside the grid or a zero tile size.
    pub fn for_tile(
        level_w: u32,
        level_h: u32,
        tile_size: u32,
        border: u32,
        tx: u32,
        ty: u32,
    ) -> Option<TileGeometry> {
        if tile_size == 0 {
            return None;
        }
        let x = tx.checked_mul(tile_size).filter(|&x| x < level_w)?;
        let y = ty.checked_mul(tile_size).filter(|&y| y < level_h)?;
        let core_width = tile_size.min(level_w - x);
        let core_height = tile_size.min(level_h - y);
        Some(TileGeometry {
            x,
            y,
            core_width,
            core_height,
            border: Borders {
                left: border.min(x),
                top: border.min(y),
                right: border.min(level_w - x - core_width),
                bottom: border.min(level_h - y - core_height),
            },
        })
    }

    /// Width of the stored rectangle (core + left and right borders).
    pub fn stored_width(&self) -> u32 {
        self.border.left + self.core_width + self.border.right
    }
    pub fn stored_height(&self) -> u32 {
        self.border.top + self.core_height + self.border.bottom
    }
    /// Top-left of the stored rectangle, in texels of the level.
    pub fn stored_origin(&self) -> (u32, u32) {
        (self.x - self.border.left, self.y - self.border.top)
    }
}

/// The number of tiles across `n` texels: ⌈n / tile_size⌉.
pub fn tiles_across(n: u32, tile_size: u32) -> u32 {
    n.div_ceil(tile_size.max(1))
}

/// One group's entry in the header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GroupEntry {
    pub group: Group,
    pub filter: Filter,
    /// Offset of the zstd block from the start of the payload.
    pub offset: u32,
    /// Length of the zstd block.
    pub length: u32,
}

/// The parsed header of a payload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TileHeader {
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
    /// Bytes of the header: 20 + 12 per group.
    pub fn len(&self) -> usize {
        FIXED_HEADER_LEN + GROUP_ENTRY_LEN * self.groups.len()
    }
    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    fn write(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&MAGIC);
        out.push(VERSION);
        out.push(self.bits.count() as u8);
        out.push(self.groups.len() as u8);
        out.push(0);
        out.extend_from_slice(&(self.core_width as u16).to_le_bytes());
        out.extend_from_slice(&(self.core_height as u16).to_le_bytes());
        let b = self.border;
        out.extend_from_slice(&[b.left as u8, b.top as u8, b.right as u8, b.bottom as u8]);
        let check_at = out.len();
        out.extend_from_slice(&[0; 4]);
        for e in &self.groups {
            out.extend_from_slice(&[e.group.id(), e.filter as u8, 0, 0]);
            out.extend_from_slice(&e.offset.to_le_bytes());
            out.extend_from_slice(&e.length.to_le_bytes());
        }
        let check = header_check(&out[check_at - 16..]);
        out[check_at..check_at + 4].copy_from_slice(&check.to_le_bytes());
    }
}

/// The header check: 32-bit FNV-1a over the header's bytes except the check
/// itself, i.e. bytes 0..16 then 20..(20 + 12n) of `header`. Any single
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

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Parses and validates a payload's header: magic, version, field ranges, and
/// that the groups' blocks follow the header contiguously, in order, and end
/// exactly at the end of the payload. Decompresses nothing.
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
    if payload[4] != VERSION {
        return Err(TileError::UnsupportedVersion(payload[4]));
    }
    let n = payload[6] as usize;
    if n == 0 || n > Group::ALL.len() {
        return Err(TileError::BadHeader(format!("{n} plane groups (must be 1 to 3)")));
    }
    let header_len = FIXED_HEADER_LEN + GROUP_ENTRY_LEN * n;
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
    let bits = match payload[5] {
        8 => Bits::B8,
        16 => Bits::B16,
        other => {
            return Err(TileError::BadHeader(format!(
                "bit depth {other} (must be 8 or 16)"
            )))
        }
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
    let mut groups = Vec::with_capacity(n);
    let mut expected_offset = header_len as u64;
    for i in 0..n {
        let e =
            &payload[FIXED_HEADER_LEN + GROUP_ENTRY_LEN * i..FIXED_HEADER_LEN + GROUP_ENTRY_LEN * (i + 1)];
        let group = Group::from_id(e[0]).ok_or_else(|| TileError::BadHeader(format!("group id {}", e[0])))?;
        if let Some(prev) = groups.last().map(|g: &GroupEntry| g.group) {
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
        if e[2] != 0 || e[3] != 0 {
            return Err(TileError::BadHeader(format!(
                "reserved bytes of the {} entry are not 0",
                group.name()
            )));
        }
        let offset = u32_at(e, 4);
        let length = u32_at(e, 8);
        if offset as u64 != expected_offset {
            return Err(TileError::BadLayout(format!(
                "{} block at offset {offset}, expected {expected_offset} (blocks follow the header contiguously)",
                group.name()
            )));
        }
        if length == 0 {
            return Err(TileError::BadLayout(format!("{} block is empty", group.name())));
        }
        expected_offset += length as u64;
        groups.push(GroupEntry {
            group,
            filter,
            offset,
            length,
        });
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
    Ok(TileHeader {
        bits,
        core_width,
        core_height,
        border,
        groups,
    })
}

/// The median edge detector, branch-free: a + b − c clamped to [min(a, b),
/// max(a, b)] is min(a, b) when c ≥ max(a, b), max(a, b) when c ≤ min(a, b),
/// else a + b − c.
#[inline(always)]
fn gradient(a: u16, b: u16, c: u16) -> u16 {
    let (a, b, c) = (a as i32, b as i32, c as i32);
    (a + b - c).clamp(a.min(b), a.max(b)) as u16
}

#[inline(always)]
fn average(a: u16, b: u16) -> u16 {
    ((a as u32 + b as u32) >> 1) as u16
}

/// Residuals of one w × h plane: dst = (src − prediction) mod 2^bits.
fn filter_plane(src: &[u16], dst: &mut [u16], w: usize, filter: Filter, mask: u16) {
    #[inline(always)]
    fn rows(src: &[u16], dst: &mut [u16], w: usize, mask: u16, pred: impl Fn(u16, u16, u16) -> u16) {
        // row 0 predicts from the left, column 0 from above
        dst[0] = src[0];
        for x in 1..w {
            dst[x] = src[x].wrapping_sub(src[x - 1]) & mask;
        }
        for (y, out) in dst.chunks_exact_mut(w).enumerate().skip(1) {
            let (prev, cur) = (&src[(y - 1) * w..y * w], &src[y * w..(y + 1) * w]);
            out[0] = cur[0].wrapping_sub(prev[0]) & mask;
            for x in 1..w {
                out[x] = cur[x].wrapping_sub(pred(cur[x - 1], prev[x], prev[x - 1])) & mask;
            }
        }
    }
    match filter {
        Filter::None => dst.copy_from_slice(src),
        Filter::Left => rows(src, dst, w, mask, |a, _, _| a),
        Filter::Up => rows(src, dst, w, mask, |_, b, _| b),
        Filter::Average => rows(src, dst, w, mask, |a, b, _| average(a, b)),
        Filter::Gradient => rows(src, dst, w, mask, gradient),
    }
}

/// Undoes [`filter_plane`] in place for every plane of a group (`n` values
/// each), in raster order: q = (d + prediction) mod 2^bits, the prediction
/// taken from already restored values. Two planes are walked in lockstep, and
/// the left neighbour stays in a register, so the serial dependency of each
/// plane's row does not set the pace alone.
fn unfilter_planes(buf: &mut [u16], n: usize, w: usize, filter: Filter, mask: u16) {
    #[inline(always)]
    fn rows<const K: usize>(
        planes: [&mut [u16]; K],
        w: usize,
        mask: u16,
        pred: impl Fn(u16, u16, u16) -> u16,
    ) {
        let h = planes[0].len() / w;
        let mut planes = planes;
        for p in planes.iter_mut() {
            let mut left = p[0];
            for v in p[1..w].iter_mut() {
                left = v.wrapping_add(left) & mask;
                *v = left;
            }
        }
        for y in 1..h {
            let mut split: [(&[u16], &mut [u16]); K] = {
                let mut it = planes.iter_mut().map(|p| {
                    let (done, rest) = p.split_at_mut(y * w);
                    (&done[(y - 1) * w..], &mut rest[..w])
                });
                std::array::from_fn(|_| it.next().expect("K planes"))
            };
            let mut left = [0u16; K];
            for k in 0..K {
                let (prev, cur) = &mut split[k];
                cur[0] = cur[0].wrapping_add(prev[0]) & mask;
                left[k] = cur[0];
            }
            for x in 1..w {
                for k in 0..K {
                    let (prev, cur) = &mut split[k];
                    let v = cur[x].wrapping_add(pred(left[k], prev[x], prev[x - 1])) & mask;
                    cur[x] = v;
                    left[k] = v;
                }
            }
        }
    }
    #[inline(always)]
    fn pairs(buf: &mut [u16], n: usize, w: usize, mask: u16, pred: impl Fn(u16, u16, u16) -> u16 + Copy) {
        let mut chunks = buf.chunks_exact_mut(2 * n);
        for pair in &mut chunks {
            let (a, b) = pair.split_at_mut(n);
            rows::<2>([a, b], w, mask, pred);
        }
        let rest = chunks.into_remainder();
        if !rest.is_empty() {
            rows::<1>([rest], w, mask, pred);
        }
    }
    match filter {
        Filter::None => {}
        Filter::Left => pairs(buf, n, w, mask, |a, _, _| a),
        Filter::Up => {
            // no dependency along the row: a plain (vectorisable) add of the row above
            for plane in buf.chunks_exact_mut(n) {
                for x in 1..w {
                    plane[x] = plane[x].wrapping_add(plane[x - 1]) & mask;
                }
                for y in 1..n / w {
                    let (done, rest) = plane.split_at_mut(y * w);
                    for (v, up) in rest[..w].iter_mut().zip(&done[(y - 1) * w..]) {
                        *v = v.wrapping_add(*up) & mask;
                    }
                }
            }
        }
        Filter::Average => pairs(buf, n, w, mask, |a, b, _| average(a, b)),
        Filter::Gradient => pairs(buf, n, w, mask, gradient),
    }
}

/// [`filter_plane`] over every plane (`n` values each) of a group.
fn filter_group(src: &[u16], dst: &mut [u16], n: usize, w: usize, filter: Filter, mask: u16) {
    for (s, d) in src.chunks_exact(n).zip(dst.chunks_exact_mut(n)) {
        filter_plane(s, d, w, filter, mask);
    }
}

/// Serialises planar values: bytes for 8 bits, u16 little-endian for 16.
fn to_bytes(values: &[u16], bits: Bits, out: &mut Vec<u8>) {
    out.clear();
    match bits {
        Bits::B8 => out.extend(values.iter().map(|&v| v as u8)),
        Bits::B16 => {
            out.reserve(values.len() * 2);
            for v in values {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
}

/// The planes of one group over the stored rectangle, planar.
fn gather(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    group: Group,
    geom: &TileGeometry,
) -> Result<Vec<u16>, TileError> {
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let (x0, y0) = geom.stored_origin();
    let (x0, y0, mw) = (x0 as usize, y0 as usize, maps.width as usize);
    let planes = group.planes();
    let mut out = vec![0u16; planes * sw * sh];
    let (source, stride): (&[u16], usize) = match group {
        Group::Color => (&maps.color, 3),
        Group::Coef => (&maps.coef, TERMS),
        Group::Residual => (
            residual.ok_or(TileError::BadInput("no residual codes given".into()))?,
            1,
        ),
    };
    for p in 0..planes {
        let plane = &mut out[p * sw * sh..(p + 1) * sw * sh];
        for y in 0..sh {
            let row = (y0 + y) * mw + x0;
            for x in 0..sw {
                plane[y * sw + x] = source[(row + x) * stride + p];
            }
        }
    }
    Ok(out)
}

/// A zstd compressor whose frames carry a checksum of their content (4 bytes),
/// so a corrupted block fails to decode instead of yielding other values.
fn zstd_compressor(level: i32) -> Result<zstd::bulk::Compressor<'static>, TileError> {
    let err = |e: std::io::Error| TileError::Compress(e.to_string());
    let mut c = zstd::bulk::Compressor::new(level).map_err(err)?;
    c.set_parameter(zstd::stream::raw::CParameter::ChecksumFlag(true))
        .map_err(err)?;
    Ok(c)
}

/// Encodes one tile of a level: colour and coefficient groups, plus the
/// residual group when residual codes (one per texel of the level, quantised
/// with the same bit depth) are given. `zstd_level` as in zstd (1..=22).
pub fn encode_tile(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    geom: &TileGeometry,
    zstd_level: i32,
) -> Result<Vec<u8>, TileError> {
    encode_tile_with(maps, residual, geom, zstd_level, &Filter::ALL)
}

/// As [`encode_tile`], choosing each group's filter among `filters` only
/// (e.g. one filter, to measure it or to favour fast decoding).
pub fn encode_tile_with(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
) -> Result<Vec<u8>, TileError> {
    if filters.is_empty() {
        return Err(TileError::BadInput("no prediction filter to choose from".into()));
    }
    let n = maps.texels();
    if maps.color.len() != n * 3 || maps.coef.len() != n * TERMS {
        return Err(TileError::BadInput(format!(
            "maps do not match their {}×{} size",
            maps.width, maps.height
        )));
    }
    if let Some(r) = residual {
        if r.len() != n {
            return Err(TileError::BadInput(format!(
                "{} residual codes for {n} texels",
                r.len()
            )));
        }
    }
    let b = geom.border;
    let inside = |o: u32, core: u32, before: u32, after: u32, max: u32| {
        before <= o && (o as u64 + core as u64 + after as u64) <= max as u64
    };
    if geom.core_width == 0
        || geom.core_height == 0
        || geom.core_width > MAX_TILE_SIZE
        || geom.core_height > MAX_TILE_SIZE
        || [b.left, b.top, b.right, b.bottom].iter().any(|&v| v > MAX_BORDER)
        || !inside(geom.x, geom.core_width, b.left, b.right, maps.width)
        || !inside(geom.y, geom.core_height, b.top, b.bottom, maps.height)
    {
        return Err(TileError::BadInput(format!(
            "tile {geom:?} does not fit the {}×{} level",
            maps.width, maps.height
        )));
    }
    let bits = maps.params.bits;
    let mask = bits.max_code() as u16;
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let mut groups = vec![Group::Color, Group::Coef];
    if residual.is_some() {
        groups.push(Group::Residual);
    }
    let mut blocks = Vec::with_capacity(groups.len());
    let mut bytes = Vec::new();
    let mut probe_zstd = zstd_compressor(PROBE_LEVEL)?;
    let mut final_zstd = zstd_compressor(zstd_level)?;
    for &group in &groups {
        let original = gather(maps, residual, group, geom)?;
        // Each candidate filter is judged by compressing a sample of its rows
        // (every fourth band of PROBE_ROWS rows of every plane), and only the
        // winner is compressed whole. (Compressing whole candidates took about
        // 20% longer for archives at most 0.6% smaller on the synthetic scenes; a
        // residual-magnitude or entropy estimate instead of zstd picked filters
        // up to 7% worse on smooth 8-bit maps, where zstd's matches decide.)
        let mut best: Option<(usize, Filter)> = None;
        let mut values = vec![0u16; original.len()];
        let mut sample = Vec::new();
        for &filter in filters {
            filter_group(&original, &mut values, sw * sh, sw, filter, mask);
            sample.clear();
            for plane in values.chunks_exact(sw * sh) {
                for (r, rows) in plane.chunks(sw * PROBE_ROWS).enumerate() {
                    if r % 4 == 0 || sh <= 2 * PROBE_ROWS {
                        sample.extend_from_slice(rows);
                    }
                }
            }
            to_bytes(&sample, bits, &mut bytes);
            let probe = probe_zstd
                .compress(&bytes)
                .map_err(|e| TileError::Compress(e.to_string()))?;
            if best.is_none_or(|(b, _)| probe.len() < b) {
                best = Some((probe.len(), filter));
            }
        }
        let (_, filter) = best.expect("filters is not empty");
        filter_group(&original, &mut values, sw * sh, sw, filter, mask);
        to_bytes(&values, bits, &mut bytes);
        let block = final_zstd
            .compress(&bytes)
            .map_err(|e| TileError::Compress(e.to_string()))?;
        blocks.push((group, filter, block));
    }
    let mut header = TileHeader {
        bits,
        core_width: geom.core_width,
        core_height: geom.core_height,
        border: b,
        groups: Vec::with_capacity(blocks.len()),
    };
    let mut offset = (FIXED_HEADER_LEN + GROUP_ENTRY_LEN * blocks.len()) as u64;
    for (group, filter, block) in &blocks {
        let length =
            u32::try_from(block.len()).map_err(|_| TileError::Compress("block over 4 GiB".into()))?;
        header.groups.push(GroupEntry {
            group: *group,
            filter: *filter,
            offset: u32::try_from(offset).map_err(|_| TileError::Compress("tile over 4 GiB".into()))?,
            length,
        });
        offset += length as u64;
    }
    let mut out = Vec::with_capacity(offset as usize);
    header.write(&mut out);
    for (_, _, block) in &blocks {
        out.extend_from_slice(block);
    }
    Ok(out)
}

/// A decoded tile: geometry and the planar codes of the groups decoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DecodedTile {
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
        }?;
        let n = self.texels();
        all.get(index * n..(index + 1) * n)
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
    let bytes_per = header.bits.bytes();
    let mask = header.bits.max_code() as u16;
    let mut tile = DecodedTile {
        bits: header.bits,
        core_width: header.core_width,
        core_height: header.core_height,
        border: header.border,
        width: w as u32,
        height: h as u32,
        color: None,
        coef: None,
        residual: None,
    };
    for e in header.groups.iter().filter(|e| groups.contains(e.group)) {
        let expected = e.group.planes() * n * bytes_per;
        let block = &payload[e.offset as usize..e.offset as usize + e.length as usize];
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
        let mut values: Vec<u16> = match header.bits {
            Bits::B8 => raw.iter().map(|&b| b as u16).collect(),
            Bits::B16 => raw
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
        };
        unfilter_planes(&mut values, n, w, e.filter, mask);
        match e.group {
            Group::Color => tile.color = Some(values),
            Group::Coef => tile.coef = Some(values),
            Group::Residual => tile.residual = Some(values),
        }
    }
    Ok(tile)
}

/// Rewrites a payload to hold only `groups`, copying their compressed blocks
/// unchanged (no recompression) and rewriting the header's offsets. Every group
/// asked for must be present.
pub fn select_groups(payload: &[u8], groups: GroupSet) -> Result<Vec<u8>, TileError> {
    if groups.is_empty() {
        return Err(TileError::NoGroups);
    }
    let header = parse_header(payload)?;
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
    let mut offset = (FIXED_HEADER_LEN + GROUP_ENTRY_LEN * kept.len()) as u32;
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

    #[test]
    fn filters_invert_exactly() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        for mask in [0xFFu16, 0xFFFF] {
            let (w, h) = (7, 5);
            let plane: Vec<u16> = (0..w * h).map(|_| rng.gen::<u16>() & mask).collect();
            for f in Filter::ALL {
                let mut v = vec![0; plane.len()];
                filter_plane(&plane, &mut v, w, f, mask);
                assert!(v.iter().all(|&x| x <= mask));
                // the documented predictions, texel by texel
                let at = |x: usize, y: usize| plane[y * w + x];
                for y in 0..h {
                    for x in 0..w {
                        let p = match (x, y) {
                            (0, 0) => 0,
                            (_, 0) => at(x - 1, 0),
                            (0, _) => at(0, y - 1),
                            _ => {
                                let (a, b, c) = (at(x - 1, y), at(x, y - 1), at(x - 1, y - 1));
                                match f {
                                    Filter::None => 0,
                                    Filter::Left => a,
                                    Filter::Up => b,
                                    Filter::Average => ((a as u32 + b as u32) / 2) as u16,
                                    Filter::Gradient => {
                                        let (a, b, c) = (a as i32, b as i32, c as i32);
                                        (a + b - c).clamp(a.min(b), a.max(b)) as u16
                                    }
                                }
                            }
                        };
                        let p = if f == Filter::None { 0 } else { p };
                        assert_eq!(v[y * w + x], at(x, y).wrapping_sub(p) & mask, "{f:?} ({x},{y})");
                    }
                }
                let n = v.len();
                unfilter_planes(&mut v, n, w, f, mask);
                assert_eq!(v, plane, "{f:?} mask {mask:#x}");
            }
        }
    }

    #[test]
    fn geometry_cuts_borders_at_the_edges() {
        // 10×7 level, tiles of 4, border 1: 3×2 tiles
        let g = TileGeometry::for_tile(10, 7, 4, 1, 0, 0).unwrap();
        assert_eq!((g.core_width, g.core_height), (4, 4));
        assert_eq!(
            g.border,
            Borders {
                left: 0,
                top: 0,
                right: 1,
                bottom: 1
            }
        );
        let g = TileGeometry::for_tile(10, 7, 4, 1, 2, 1).unwrap();
        assert_eq!((g.x, g.y, g.core_width, g.core_height), (8, 4, 2, 3));
        assert_eq!(
            g.border,
            Borders {
                left: 1,
                top: 1,
                right: 0,
                bottom: 0
            }
        );
        assert_eq!(
            (g.stored_width(), g.stored_height(), g.stored_origin()),
            (3, 4, (7, 3))
        );
        assert!(TileGeometry::for_tile(10, 7, 4, 1, 3, 0).is_none());
        assert!(TileGeometry::for_tile(10, 7, 4, 1, 0, 2).is_none());
        assert!(TileGeometry::for_tile(10, 7, 0, 1, 0, 0).is_none());
        assert!(TileGeometry::for_tile(10, 7, 4, 1, u32::MAX, 0).is_none());
    }

    #[test]
    fn group_sets_parse() {
        assert_eq!(GroupSet::parse("color, coef").unwrap(), GroupSet::RELIGHT);
        assert_eq!(GroupSet::parse("all").unwrap(), GroupSet::ALL);
        assert_eq!(GroupSet::parse("residual,residual").unwrap(), GroupSet::RESIDUAL);
        assert_eq!(GroupSet::parse(" , "), Err(TileError::NoGroups));
        assert_eq!(
            GroupSet::parse("color,alpha"),
            Err(TileError::UnknownGroup("alpha".into()))
        );
        assert_eq!(GroupSet::ALL.iter().collect::<Vec<_>>(), Group::ALL.to_vec());
    }
}
