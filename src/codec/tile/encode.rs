//! Encoding a tile: gathering each group's planes, choosing its filter by
//! measured size and decode cost ([`DECODE_SLACK`]), compressing the blocks.

use super::*;

/// Serialises planar values: bytes for 8 bits, u16 little-endian for 16.
pub(super) fn to_bytes(values: &[u16], bits: Bits, out: &mut Vec<u8>) {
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
pub(super) fn gather(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    normal: Option<&[u16]>,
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
        Group::Normal => (
            normal.ok_or(TileError::BadInput("no normal codes given".into()))?,
            3,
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

/// `data` as a zstd frame carrying a checksum of its content (4 bytes), so
/// a corrupted block fails to decode instead of yielding other values (the
/// thread's pooled context for `level`).
fn compress_checked(data: &[u8], level: i32) -> Result<Vec<u8>, TileError> {
    crate::codec::zstd_pool::compress(data, level, true).map_err(|e| TileError::Compress(e.to_string()))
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
    encode_tile_with(maps, residual, geom, zstd_level, &DEFAULT_FILTERS)
}

/// The filters the archive writers probe for every group: the four whose
/// inverse is a vector add or a running sum (readers still decode all six).
/// `relume bench archive --size 1024 --runs 5` (README, "Archive size"):
/// Plane alone stores the bumps scene in 101.2% of the bytes of the best
/// choice among all six (Gradient alone 107.8%), and these four within
/// [`DECODE_SLACK`] stay at most 1.8% above that best on every scene × depth
/// (the five filters before Plane: up to 7.8%), while dropping Average and
/// Gradient, whose serial non-linear inverses were the slowest decode
/// (bumps 8-bit to core: 466 MB/s as the five chose, 866 with these four).
pub const DEFAULT_FILTERS: [Filter; 4] = [Filter::None, Filter::Left, Filter::Up, Filter::Plane];

/// How much larger than the smallest a group's block may be, as a fraction
/// of the smallest candidate's probe, for a filter that decodes faster to be
/// chosen instead (the cheapest by [`Filter::decode_rank`] within the slack
/// wins; 0: by size, equal sizes to the cheaper inverse). 3%, measured by
/// `relume bench archive` on the synthetic scenes (README, "Serving"): at
/// most 1.5% more bytes (0.0–0.3% on six of eight scene × depth rows) for a
/// decode to core 1.0–1.9× as fast, Gradient's serial inverse giving way to
/// Up or None where they nearly tie; past 5% the quarter-row probe
/// misjudges (10%: 7.8% more bytes on the 16-bit bumps).
pub const DECODE_SLACK: f64 = 0.03;

/// As [`encode_tile`], choosing each group's filter among `filters` only
/// (e.g. one filter, to measure it or to favour fast decoding).
pub fn encode_tile_with(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
) -> Result<Vec<u8>, TileError> {
    encode_tile_planes(maps, residual, None, geom, zstd_level, filters)
}

/// As [`encode_tile_with`] with a decode-cost slack of its own instead of
/// [`DECODE_SLACK`] (to measure the trade of bytes for decode speed).
pub fn encode_tile_slack(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
    slack: f64,
) -> Result<Vec<u8>, TileError> {
    encode_v1(maps, residual, None, geom, zstd_level, filters, slack)
}

/// As [`encode_tile_with`], plus the normal group when normal codes are given:
/// three per texel of the level, interleaved (nx, ny, conf), quantised with the
/// same bit depth (docs/FORMAT.md §5).
pub fn encode_tile_planes(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    normal: Option<&[u16]>,
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
) -> Result<Vec<u8>, TileError> {
    encode_v1(maps, residual, normal, geom, zstd_level, filters, DECODE_SLACK)
}

fn encode_v1(
    maps: &QuantMaps,
    residual: Option<&[u16]>,
    normal: Option<&[u16]>,
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
    slack: f64,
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
    if let Some(v) = normal {
        if v.len() != n * 3 {
            return Err(TileError::BadInput(format!(
                "{} normal codes for {n} texels (3 each)",
                v.len()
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
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let mut groups = vec![Group::Color, Group::Coef];
    if residual.is_some() {
        groups.push(Group::Residual);
    }
    if normal.is_some() {
        groups.push(Group::Normal);
    }
    let mut blocks = Vec::with_capacity(groups.len());
    let mut coder = GroupCompressor::new(zstd_level, slack)?;
    for &group in &groups {
        let original = gather(maps, residual, normal, group, geom)?;
        let (filter, block) = coder.compress(&original, sw, sh, bits, filters)?;
        blocks.push((group, filter, block));
    }
    let blocks = blocks
        .into_iter()
        .map(|(group, filter, block)| (group, filter, bits, None, CODEC_FILTER_ZSTD, block))
        .collect();
    assemble(VERSION_1, bits, geom, blocks)
}

/// A group's block, its filter and depth, and (version 2) its plane codings.
type Block = (
    Group,
    Filter,
    Bits,
    Option<[PlaneCoding; MAX_GROUP_PLANES]>,
    u8,
    Vec<u8>,
);

/// Writes the header (offsets from the blocks' lengths) and the blocks.
fn assemble(version: u8, bits: Bits, geom: &TileGeometry, blocks: Vec<Block>) -> Result<Vec<u8>, TileError> {
    let mut header = TileHeader {
        version,
        bits,
        core_width: geom.core_width,
        core_height: geom.core_height,
        border: geom.border,
        groups: Vec::with_capacity(blocks.len()),
    };
    for (group, filter, bits, planes, codec, _) in &blocks {
        header.groups.push(GroupEntry {
            group: *group,
            filter: *filter,
            bits: *bits,
            offset: 0,
            length: 0,
            codec: *codec,
            planes: *planes,
        });
    }
    let mut offset = header.len() as u64;
    for (entry, (.., block)) in header.groups.iter_mut().zip(&blocks) {
        entry.length =
            u32::try_from(block.len()).map_err(|_| TileError::Compress("block over 4 GiB".into()))?;
        entry.offset = u32::try_from(offset).map_err(|_| TileError::Compress("tile over 4 GiB".into()))?;
        offset += entry.length as u64;
    }
    let mut out = Vec::with_capacity(offset as usize);
    header.write(&mut out);
    for (.., block) in &blocks {
        out.extend_from_slice(block);
    }
    Ok(out)
}

/// Chooses a group's prediction filter by measured size (and decode cost,
/// within `slack`) and compresses it.
pub(super) struct GroupCompressor {
    /// zstd levels of the filter probes and of the block kept.
    probe_level: i32,
    level: i32,
    slack: f64,
    values: Vec<u16>,
    sample: Vec<u16>,
    bytes: Vec<u8>,
    probes: Vec<(usize, Filter)>,
}

impl GroupCompressor {
    pub(super) fn new(zstd_level: i32, slack: f64) -> Result<GroupCompressor, TileError> {
        Ok(GroupCompressor {
            probe_level: PROBE_LEVEL,
            level: zstd_level,
            slack: slack.max(0.0),
            values: Vec::new(),
            sample: Vec::new(),
            bytes: Vec::new(),
            probes: Vec::new(),
        })
    }

    /// `original`: whole planes of sw × sh codes of `bits`, planar.
    pub(super) fn compress(
        &mut self,
        original: &[u16],
        sw: usize,
        sh: usize,
        bits: Bits,
        filters: &[Filter],
    ) -> Result<(Filter, Vec<u8>), TileError> {
        let mask = bits.max_code() as u16;
        // Each candidate filter is judged by compressing a sample of its rows
        // (every fourth band of PROBE_ROWS rows of every plane), and only the
        // winner is compressed whole. (Compressing whole candidates took about
        // 20% longer for archives at most 0.6% smaller on the synthetic scenes; a
        // residual-magnitude or entropy estimate instead of zstd picked filters
        // up to 7% worse on smooth 8-bit maps, where zstd's matches decide.)
        self.probes.clear();
        let values = &mut self.values;
        values.clear();
        values.resize(original.len(), 0);
        for &filter in filters {
            filter_group(original, values, sw * sh, sw, filter, mask);
            self.sample.clear();
            for plane in values.chunks_exact(sw * sh) {
                for (r, rows) in plane.chunks(sw * PROBE_ROWS).enumerate() {
                    if r % 4 == 0 || sh <= 2 * PROBE_ROWS {
                        self.sample.extend_from_slice(rows);
                    }
                }
            }
            to_bytes(&self.sample, bits, &mut self.bytes);
            let probe = compress_checked(&self.bytes, self.probe_level)?;
            self.probes.push((probe.len(), filter));
        }
        let filter = choose(&self.probes, self.slack)
            .ok_or(TileError::BadInput("no prediction filter to choose from".into()))?;
        filter_group(original, values, sw * sh, sw, filter, mask);
        to_bytes(values, bits, &mut self.bytes);
        let block = compress_checked(&self.bytes, self.level)?;
        Ok((filter, block))
    }
}

/// The filter of the smallest probe (the first such in `probes`' order),
/// unless one that decodes faster ([`Filter::decode_rank`]) is within
/// `slack` of that size: then the fastest of those.
fn choose(probes: &[(usize, Filter)], slack: f64) -> Option<Filter> {
    let (smallest, first) =
        probes
            .iter()
            .fold(None, |best: Option<(usize, Filter)>, &(len, f)| match best {
                Some((b, _)) if b <= len => best,
                _ => Some((len, f)),
            })?;
    let limit = smallest as f64 * (1.0 + slack);
    Some(
        probes
            .iter()
            .filter(|&&(len, f)| len as f64 <= limit && f.decode_rank() < first.decode_rank())
            .min_by_key(|&&(_, f)| f.decode_rank())
            .map_or(first, |&(_, f)| f),
    )
}

/// Checks that a tile's geometry can be described by a header.
pub(super) fn check_geometry(geom: &TileGeometry) -> Result<(), TileError> {
    let b = geom.border;
    if geom.core_width == 0
        || geom.core_height == 0
        || geom.core_width > MAX_TILE_SIZE
        || geom.core_height > MAX_TILE_SIZE
        || [b.left, b.top, b.right, b.bottom].iter().any(|&v| v > MAX_BORDER)
    {
        return Err(TileError::BadInput(format!(
            "tile {geom:?} cannot be described by a header"
        )));
    }
    Ok(())
}

/// Encodes a version-2 tile (docs/FORMAT.md §5.2) from its groups' codes and
/// plane codings, each over the stored rectangle of `geom`: groups in
/// ascending id, once each, every group with one coding per plane and the
/// codes of its coded planes (at most its depth's largest code). A group that
/// codes no plane has no block. Each coded group's filter is chosen among
/// `filters` by measured size, as in version 1; a group with a `transform`
/// block stores that block instead (codec 1, no filter, docs/FORMAT.md §5.4;
/// its `codes` must be what the block decodes to, which is not re-checked).
pub fn encode_tile_v2(
    groups: &[GroupCodes],
    geom: &TileGeometry,
    zstd_level: i32,
    filters: &[Filter],
) -> Result<Vec<u8>, TileError> {
    check_geometry(geom)?;
    if groups.is_empty() {
        return Err(TileError::NoGroups);
    }
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let n = sw * sh;
    let mut coder = GroupCompressor::new(zstd_level, DECODE_SLACK)?;
    let mut blocks = Vec::with_capacity(groups.len());
    let mut deepest = Bits::B8;
    for (i, g) in groups.iter().enumerate() {
        if i > 0 && g.group <= groups[i - 1].group {
            return Err(TileError::BadInput(format!(
                "group {} after {}: groups must be in ascending order, once each",
                g.group.name(),
                groups[i - 1].group.name()
            )));
        }
        if g.planes.len() != g.group.planes() {
            return Err(TileError::BadInput(format!(
                "{} codings for the {} planes of the {} group",
                g.planes.len(),
                g.group.planes(),
                g.group.name()
            )));
        }
        let mut planes = [PlaneCoding::Absent; MAX_GROUP_PLANES];
        for (slot, p) in planes.iter_mut().zip(&g.planes) {
            let finite = match *p {
                PlaneCoding::Coded(q) => q.scale.is_finite() && q.bias.is_finite(),
                PlaneCoding::Constant(v) => v.is_finite(),
                PlaneCoding::Absent => true,
            };
            if !finite {
                return Err(TileError::BadInput(format!(
                    "{} group: a plane coding {p:?} that is not finite",
                    g.group.name()
                )));
            }
            *slot = *p;
        }
        let coded = g.coded_planes();
        if let Some(block) = &g.transform {
            if coded == 0 || block.is_empty() {
                return Err(TileError::BadInput(format!(
                    "{} group: a transform block for {coded} coded planes",
                    g.group.name()
                )));
            }
            if g.bits == Bits::B16 {
                deepest = Bits::B16;
            }
            blocks.push((
                g.group,
                Filter::None,
                g.bits,
                Some(planes),
                dct::CODEC_ID,
                block.clone(),
            ));
            continue;
        }
        if g.codes.len() != coded * n {
            return Err(TileError::BadInput(format!(
                "{} codes for {coded} coded {} planes of {n} texels",
                g.codes.len(),
                g.group.name()
            )));
        }
        if let Some(big) = g.codes.iter().find(|&&q| q as u32 > g.bits.max_code()) {
            return Err(TileError::BadInput(format!(
                "{} group: code {big} does not fit {} bits",
                g.group.name(),
                g.bits.count()
            )));
        }
        if g.bits == Bits::B16 {
            deepest = Bits::B16;
        }
        let (filter, block) = if coded == 0 {
            (Filter::None, Vec::new())
        } else {
            coder.compress(&g.codes, sw, sh, g.bits, filters)?
        };
        blocks.push((g.group, filter, g.bits, Some(planes), CODEC_FILTER_ZSTD, block));
    }
    assemble(VERSION_2, deepest, geom, blocks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::QuantParams;

    #[test]
    fn the_fastest_filter_within_the_slack_is_chosen() {
        use Filter::*;
        let probes = [(100, None), (90, Left), (80, Gradient), (82, Up), (81, Average)];
        assert_eq!(choose(&probes, 0.0), Some(Gradient));
        // 82 ≤ 80 · 1.03 = 82.4: Up, the cheapest inverse within 3%
        assert_eq!(choose(&probes, 0.03), Some(Up));
        assert_eq!(choose(&probes, 0.02), Some(Average));
        assert_eq!(choose(&probes, 0.2), Some(Up));
        assert_eq!(choose(&probes, 0.25), Some(None));
        // equal sizes: the faster one
        assert_eq!(choose(&[(80, Gradient), (80, Left)], 0.0), Some(Left));
        assert_eq!(choose(&[(80, Left), (81, Gradient)], 0.5), Some(Left));
        assert_eq!(choose(&[], 0.5), Option::None);
    }

    /// A smooth 8-bit level with texture: each filter compresses it
    /// differently, every choice must decode to the same codes.
    fn smooth_maps(w: u32, h: u32) -> QuantMaps {
        let code = |p: u32, x: u32, y: u32| {
            let v = 128.0
                + 60.0 * ((x as f64 * 0.11 + p as f64).sin() * (y as f64 * 0.07).cos())
                + ((x * 7 + y * 13 + p * 5) % 5) as f64;
            v.round() as u16
        };
        let (mut color, mut coef) = (Vec::new(), Vec::new());
        for y in 0..h {
            for x in 0..w {
                color.extend((0..3).map(|c| code(c, x, y)));
                coef.extend((0..TERMS as u32).map(|j| code(3 + j, x, y)));
            }
        }
        QuantMaps {
            width: w,
            height: h,
            params: QuantParams::fit([&[-1.0f32, 1.0, -0.5, 0.5, 0.0, 1.0][..]], Bits::B8),
            color,
            coef,
        }
    }

    #[test]
    fn any_slack_stays_lossless_and_trades_bytes_for_cheaper_filters() {
        let maps = smooth_maps(40, 40);
        let geom = TileGeometry::for_tile(40, 40, 32, 1, 0, 0).unwrap();
        let max = geom.stored_width() as usize * geom.stored_height() as usize;
        let reference = decode_tile(&encode_tile(&maps, None, &geom, 1).unwrap(), max).unwrap();
        let mut last_rank = u8::MAX;
        for slack in [0.0, 0.05, 0.5, f64::INFINITY] {
            let payload = encode_tile_slack(&maps, None, &geom, 1, &Filter::ALL, slack).unwrap();
            let decoded = decode_tile(&payload, max).unwrap();
            assert_eq!(decoded.color, reference.color, "slack {slack}");
            assert_eq!(decoded.coef, reference.coef, "slack {slack}");
            let header = parse_header(&payload).unwrap();
            let rank = header
                .groups
                .iter()
                .map(|e| e.filter.decode_rank())
                .max()
                .unwrap();
            assert!(rank <= last_rank, "slack {slack}: rank {rank} after {last_rank}");
            last_rank = rank;
        }
        // unbounded slack: None everywhere, the cheapest inverse
        assert_eq!(last_rank, Filter::None.decode_rank());
    }
}
