//! The tile payload: a small fixed header, then one independently
//! zstd-compressed block per plane group (colour: 3 planes, coefficients: 6,
//! residual: 1, and the capture's normals: 3, nx, ny and a confidence), each holding its planes planar after a prediction filter chosen
//! per group by measured size. The byte layout is specified in docs/FORMAT.md;
//! this module is its reference implementation. Version 1 takes one bit depth
//! and the manifest's quantisation for every tile; version 2 (`coding`) carries
//! each group's depth and each plane's mode and quantisation in the tile.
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

mod coding;
pub mod dct;
mod decode;
mod encode;
mod filter;
mod header;
pub mod ladder;
mod layout;

pub use coding::{
    GroupCodes, GroupQuant, PlaneChoice, PlaneCoding, CODEC_FILTER_ZSTD, MAX_GROUP_PLANES, MODE_ABSENT,
    MODE_CODED, MODE_CONSTANT,
};
pub use decode::{
    decode_relight_core, decode_relight_core_into, decode_tile, decode_tile_groups, select_groups,
    CorePlanes, DecodedTile, PlanesShape, RelightCore,
};
pub use encode::{
    encode_tile, encode_tile_planes, encode_tile_slack, encode_tile_v2, encode_tile_with, DECODE_SLACK,
    DEFAULT_FILTERS,
};
pub use filter::Filter;
use filter::{filter_group, unfilter_planes};
pub use header::{header_check, parse_header, GroupEntry, TileHeader};
pub use ladder::{
    decode_ladder_tile, encode_ladder_codes, encode_ladder_tile, is_ladder_payload, LadderCodes, LadderTile,
    VERSION_3,
};
pub use layout::{tiles_across, Borders, TileGeometry};

/// First bytes of every tile payload.
pub const MAGIC: [u8; 4] = *b"RLTL";
/// Payload layout version 1: one bit depth, the manifest's quantisation.
pub const VERSION_1: u8 = 1;
/// Payload layout version 2: per-group depth, per-plane mode and quantisation.
pub const VERSION_2: u8 = 2;
/// Bytes of the fixed part of the header (the last 4 are the header check).
pub const FIXED_HEADER_LEN: usize = 20;
/// Bytes of one group entry in the header (version 2 adds the plane entries).
pub const GROUP_ENTRY_LEN: usize = 12;
/// Bytes of one plane entry of a version-2 group entry.
pub const PLANE_ENTRY_LEN: usize = 12;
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
    #[error("tile payload version {0} is not supported (this reader knows versions 1 and 2)")]
    UnsupportedVersion(u8),
    /// A version-2 group whose block uses a codec this reader does not know
    /// (0 is filter + zstd, 1 the transform codec; others are reserved).
    #[error("{group} group uses codec {codec}, which this reader does not know (0, filter + zstd, or 1, the transform codec)")]
    UnknownCodec { group: &'static str, codec: u8 },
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
    /// A plane group name other than color, coef, residual, normal.
    #[error("unknown plane group '{0}' (use color, coef, residual, normal)")]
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
    /// The capture's photometric-stereo normals: nx, ny (codes mapping
    /// [−1, 1] linearly) and a confidence in [0, 1] (docs/FORMAT.md §5).
    Normal = 3,
}

impl Group {
    /// All groups, in storage order.
    pub const ALL: [Group; 4] = [Group::Color, Group::Coef, Group::Residual, Group::Normal];

    pub fn id(self) -> u8 {
        self as u8
    }

    pub fn from_id(id: u8) -> Option<Group> {
        Group::ALL.get(id as usize).copied()
    }

    /// Planes in the group: 3, 6, 1, 3.
    pub fn planes(self) -> usize {
        match self {
            Group::Color => 3,
            Group::Coef => TERMS,
            Group::Residual => 1,
            Group::Normal => 3,
        }
    }

    /// `color`, `coef`, `residual`, `normal` (as in the manifest and `?planes=`).
    pub fn name(self) -> &'static str {
        match self {
            Group::Color => "color",
            Group::Coef => "coef",
            Group::Residual => "residual",
            Group::Normal => "normal",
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
    pub const NORMAL: GroupSet = GroupSet(8);
    /// Colour and coefficients: what relighting needs.
    pub const RELIGHT: GroupSet = GroupSet(3);
    pub const ALL: GroupSet = GroupSet(15);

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
                "normal" => set.with(Group::Normal),
                _ => return Err(TileError::UnknownGroup(name.to_string())),
            };
        }
        if set.is_empty() {
            return Err(TileError::NoGroups);
        }
        Ok(set)
    }
}

#[cfg(test)]
mod tests {
    use super::filter::filter_plane;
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
                                    Filter::Plane => {
                                        ((a as u32 + b as u32 + (mask as u32 + 1) - c as u32) & mask as u32)
                                            as u16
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

    /// The un-filter at the codes' own width (blocks of 32 or 16 codes for
    /// Left and Plane, with tails) equals the reference on u16 with a mask,
    /// for every width from 1 to 70 and 1 to 6 planes.
    #[test]
    fn the_fast_unfilter_equals_the_reference() {
        use super::filter::unfilter_group;
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(2);
        for w in 1..=70usize {
            let h = 1 + w % 5;
            let planes = 1 + w % 6;
            let n = w * h;
            for mask in [0xFFu16, 0xFFFF] {
                let original: Vec<u16> = (0..n * planes).map(|_| rng.gen::<u16>() & mask).collect();
                for f in Filter::ALL {
                    let mut d = vec![0; original.len()];
                    filter_group(&original, &mut d, n, w, f, mask);
                    if mask == 0xFF {
                        let mut fast: Vec<u8> = d.iter().map(|&v| v as u8).collect();
                        unfilter_group::<u8>(&mut fast, n, w, f);
                        assert!(
                            fast.iter().zip(&original).all(|(&a, &b)| a as u16 == b),
                            "{f:?} w {w} u8"
                        );
                    } else {
                        let mut fast = d.clone();
                        unfilter_group::<u16>(&mut fast, n, w, f);
                        assert_eq!(fast, original, "{f:?} w {w} u16");
                    }
                    unfilter_planes(&mut d, n, w, f, mask);
                    assert_eq!(d, original, "{f:?} w {w} reference");
                }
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
        assert_eq!(GroupSet::parse("normal").unwrap(), GroupSet::NORMAL);
        assert_eq!(Group::from_id(3), Some(Group::Normal));
        assert_eq!(Group::from_id(4), None);
        assert_eq!(GroupSet::parse(" , "), Err(TileError::NoGroups));
        assert_eq!(
            GroupSet::parse("color,alpha"),
            Err(TileError::UnknownGroup("alpha".into()))
        );
        assert_eq!(GroupSet::ALL.iter().collect::<Vec<_>>(), Group::ALL.to_vec());
    }
}
