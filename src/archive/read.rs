//! Reading: random-access byte sources, opening an archive's index, and
//! reading (checked) tiles, regions and whole levels.

use super::*;
use crate::codec::tile::Group;
use crate::model::{FloatMaps, PlaneQuant};

/// Random-access byte source (local file, in-memory bytes). A range past the
/// end is an `UnexpectedEof` error (which `open` and `read_tile` report as a
/// corrupt archive).
pub trait RangeRead {
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>>;

    /// Total size in bytes, when known cheaply: lets `open` check every range
    /// against the end of the file before reading it.
    fn size(&self) -> Option<u64> {
        None
    }
}

pub(super) fn out_of_bounds(range: &Range<u64>, size: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::UnexpectedEof,
        format!(
            "bytes {}..{} are beyond the end ({size} bytes)",
            range.start, range.end
        ),
    )
}

impl RangeRead for [u8] {
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>> {
        if range.start > range.end || range.end > self.len() as u64 {
            return Err(out_of_bounds(&range, self.len() as u64));
        }
        Ok(self[range.start as usize..range.end as usize].to_vec())
    }
    fn size(&self) -> Option<u64> {
        Some(self.len() as u64)
    }
}

impl RangeRead for Vec<u8> {
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>> {
        self.as_slice().read_range(range)
    }
    fn size(&self) -> Option<u64> {
        Some(self.len() as u64)
    }
}

impl<T: RangeRead + ?Sized> RangeRead for &T {
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>> {
        (**self).read_range(range)
    }
    fn size(&self) -> Option<u64> {
        (**self).size()
    }
}

impl RangeRead for std::fs::File {
    /// Positioned read (no shared cursor), checked against the file's length
    /// before the buffer is allocated.
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>> {
        use std::os::unix::fs::FileExt;
        let size = self.metadata()?.len();
        if range.start > range.end || range.end > size {
            return Err(out_of_bounds(&range, size));
        }
        let mut buf = vec![0u8; (range.end - range.start) as usize];
        self.read_exact_at(&mut buf, range.start)?;
        Ok(buf)
    }
    fn size(&self) -> Option<u64> {
        self.metadata().ok().map(|m| m.len())
    }
}

/// Reads `range`, naming `what` when it lies past the end of the source.
pub(super) fn fetch(src: &dyn RangeRead, range: Range<u64>, what: &str) -> Result<Vec<u8>, ArchiveError> {
    let want = range.end - range.start;
    let bytes = src.read_range(range.clone()).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            ArchiveError::Corrupt(format!(
                "{what} at bytes {}..{} lies beyond the end of the file",
                range.start, range.end
            ))
        } else {
            ArchiveError::Io(e)
        }
    })?;
    if bytes.len() as u64 != want {
        return Err(ArchiveError::Corrupt(format!(
            "{what}: read {} bytes of {want}",
            bytes.len()
        )));
    }
    Ok(bytes)
}

/// Opens an archive from any range source: header, index ranges, index.
pub fn open(src: &dyn RangeRead) -> Result<ArchiveIndex, ArchiveError> {
    let size = src.size();
    if let Some(size) = size {
        if size < Header::LEN {
            return Err(ArchiveError::NotAnArchive(format!(
                "{size} bytes is shorter than a PMTiles header"
            )));
        }
    }
    let head = src.read_range(0..Header::LEN).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            ArchiveError::NotAnArchive("shorter than a PMTiles header".into())
        } else {
            ArchiveError::Io(e)
        }
    })?;
    let header = Header::parse(&head)?;
    let [root, metadata, leaves] = header.index_ranges();
    if let Some(size) = size {
        for (what, r) in [
            ("root directory", &root),
            ("metadata", &metadata),
            ("leaf directories", &leaves),
            ("tile data", &header.data),
        ] {
            if r.end > size {
                return Err(ArchiveError::Corrupt(format!(
                    "{what} at bytes {}..{} lies beyond the end of the {size}-byte file",
                    r.start, r.end
                )));
            }
        }
    }
    let root = fetch(src, root, "root directory")?;
    let metadata = fetch(src, metadata, "metadata")?;
    let leaves = if leaves.is_empty() {
        Vec::new()
    } else {
        fetch(src, leaves, "leaf directories")?
    };
    ArchiveIndex::from_parts(&header, &root, &metadata, &leaves)
}

/// The raw payload of tile (level, x, y) (see [`crate::codec::tile`]).
pub fn read_tile(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    x: u32,
    y: u32,
) -> Result<Vec<u8>, ArchiveError> {
    let range = index.tile_range(level, x, y)?.ok_or_else(|| {
        ArchiveError::Corrupt(format!("the directory has no entry for tile {level}/{x}/{y}"))
    })?;
    fetch(src, range, &format!("tile {level}/{x}/{y}"))
}

/// Decodes tile (level, x, y) and checks that it is the tile the manifest
/// says: bit depth and geometry.
pub fn decode_checked(
    index: &ArchiveIndex,
    payload: &[u8],
    level: u32,
    x: u32,
    y: u32,
    groups: GroupSet,
) -> Result<(TileGeometry, tile::DecodedTile), ArchiveError> {
    // every reader of version 1 and 2 tiles comes here: a ladder texture's
    // tiles (version 3) are refused by name, not misread
    index.manifest.require_ptm("this reader")?;
    let geom = tile_geometry(index, level, x, y)?;
    let decoded = tile::decode_tile_groups(payload, index.manifest.max_tile_texels(), groups, true)
        .map_err(|e| ArchiveError::Corrupt(format!("tile {level}/{x}/{y}: {e}")))?;
    check_tile(
        index,
        (level, x, y),
        &geom,
        TileShape {
            version: decoded.version,
            bits: decoded.bits,
            core_width: decoded.core_width,
            core_height: decoded.core_height,
            border: decoded.border,
        },
    )?;
    Ok((geom, decoded))
}

/// The geometry of tile (level, x, y) by the manifest, or which of the two
/// does not exist.
pub fn tile_geometry(index: &ArchiveIndex, level: u32, x: u32, y: u32) -> Result<TileGeometry, ArchiveError> {
    let m = &index.manifest;
    let info = m.level(level).ok_or(ArchiveError::NoSuchLevel(level))?;
    TileGeometry::for_tile(info.width, info.height, m.tile_size, m.border, x, y)
        .ok_or(ArchiveError::NoSuchTile { level, x, y })
}

/// What a decoded payload's header says of itself, checked by [`check_tile`].
#[derive(Clone, Copy, Debug)]
pub struct TileShape {
    pub version: u8,
    pub bits: crate::model::Bits,
    pub core_width: u32,
    pub core_height: u32,
    pub border: tile::Borders,
}

/// Checks that a decoded tile is the one the manifest says at (level, x, y):
/// the archive's payload version, its bit depth (version 2: no deeper than
/// the manifest's) and `geom`. Shared by every decoder of archive tiles.
pub fn check_tile(
    index: &ArchiveIndex,
    (level, x, y): (u32, u32, u32),
    geom: &TileGeometry,
    shape: TileShape,
) -> Result<(), ArchiveError> {
    let m = &index.manifest;
    if shape.version as u32 != m.version {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y} is a version-{} payload in a version-{} archive",
            shape.version, m.version
        )));
    }
    // version 2: groups may be shallower than the manifest's deepest depth
    let bits_ok = if m.per_tile_quantisation() {
        shape.bits.count() <= index.quant.bits.count()
    } else {
        shape.bits == index.quant.bits
    };
    if !bits_ok
        || shape.core_width != geom.core_width
        || shape.core_height != geom.core_height
        || shape.border != geom.border
    {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y} is a {}×{} core with borders {:?} at {} bits, expected {}×{} with {:?} at {}",
            shape.core_width,
            shape.core_height,
            shape.border,
            shape.bits.count(),
            geom.core_width,
            geom.core_height,
            geom.border,
            index.quant.bits.count()
        )));
    }
    Ok(())
}

/// Reads the quantised maps of a region of one level, touching only the tiles
/// under it. `region` is in texels of that level. A version-2 archive's tiles
/// each have their own quantisation: they are dequantised ([`read_values`])
/// and quantised again with ranges fitted to the region, at the manifest's
/// depth, for callers that need one quantisation (the exports).
pub fn read_region(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    region: crate::model::Region,
) -> Result<QuantMaps, ArchiveError> {
    if index.manifest.per_tile_quantisation() {
        return Ok(read_values(index, src, level, region)?.quantise(index.quant.bits));
    }
    let n = region.texels();
    let mut out = QuantMaps {
        width: region.w,
        height: region.h,
        params: index.quant,
        color: vec![0; n * 3],
        coef: vec![0; n * TERMS],
    };
    for_each_run(
        index,
        src,
        level,
        region,
        GroupSet::RELIGHT,
        |tile, s0, d0, len| {
            let (color, coef) = (tile.color.as_deref(), tile.coef.as_deref());
            let (color, coef) = color.zip(coef).expect("decode_checked requires both groups");
            let plane = tile.texels();
            for (s, d) in (s0..s0 + len).zip(d0..) {
                for c in 0..3 {
                    out.color[d * 3 + c] = color[c * plane + s];
                }
                for j in 0..TERMS {
                    out.coef[d * TERMS + j] = coef[j * plane + s];
                }
            }
        },
    )?;
    Ok(out)
}

/// Reads the colour and coefficient values of a region of one level,
/// dequantised with each tile's own quantisation (version 2) or the manifest's
/// (version 1; colour as q / (2^bits − 1)).
pub fn read_values(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    region: crate::model::Region,
) -> Result<FloatMaps, ArchiveError> {
    let mut out = FloatMaps::zeros(region.w, region.h);
    let params = index.quant;
    for_each_run(
        index,
        src,
        level,
        region,
        GroupSet::RELIGHT,
        |tile, s0, d0, len| {
            let tile = TileReading::new(tile, &params).expect("decode_checked requires both groups");
            for (s, d) in (s0..s0 + len).zip(d0..) {
                tile.put(s, d, &mut out);
            }
        },
    )?;
    Ok(out)
}

/// The values of a decoded tile's whole stored rectangle (borders included),
/// read as [`read_values`] reads them: each plane with the tile's own
/// quantisation (version 2) or `params` (version 1). A tile without its
/// colour or coefficient group is corrupt.
pub fn tile_values(tile: &tile::DecodedTile, params: &QuantParams) -> Result<FloatMaps, ArchiveError> {
    let values = TileReading::new(tile, params)
        .ok_or_else(|| ArchiveError::Corrupt("a tile lacks a plane group".into()))?;
    let mut out = FloatMaps::zeros(tile.width, tile.height);
    for t in 0..tile.texels() {
        values.put(t, t, &mut out);
    }
    Ok(out)
}

/// A decoded tile's colour and coefficient codes with the quantisation
/// each plane is read with: the one place codes become values.
struct TileReading<'t> {
    color: &'t [u16],
    coef: &'t [u16],
    plane: usize,
    color_q: [Option<PlaneQuant>; 3],
    coef_q: [PlaneQuant; TERMS],
    bits: crate::model::Bits,
}

impl<'t> TileReading<'t> {
    /// None when the tile lacks its colour or coefficient group.
    fn new(tile: &'t tile::DecodedTile, params: &QuantParams) -> Option<Self> {
        let (color, coef) = tile.color.as_deref().zip(tile.coef.as_deref())?;
        Some(TileReading {
            color,
            coef,
            plane: tile.texels(),
            color_q: std::array::from_fn(|c| tile.plane_quant(Group::Color, c)),
            coef_q: std::array::from_fn(|j| tile.plane_quant(Group::Coef, j).unwrap_or(params.coef[j])),
            bits: params.bits,
        })
    }

    /// Texel `s` of the stored planes into texel `d` of `out`.
    #[inline]
    fn put(&self, s: usize, d: usize, out: &mut FloatMaps) {
        for c in 0..3 {
            let q = self.color[c * self.plane + s];
            out.color[d * 3 + c] = match self.color_q[c] {
                Some(cq) => cq.decode(q),
                None => crate::model::quantise::decode_color(q, self.bits),
            };
        }
        for j in 0..TERMS {
            out.coef[d * TERMS + j] = self.coef_q[j].decode(self.coef[j * self.plane + s]);
        }
    }
}

/// Walks the tiles of `level` under `region` (checked inside the level), one
/// row of tiles at a time (fetched in order, decoded in parallel with
/// `groups` required), and calls `put(tile, s, d, len)` for every run of
/// texels of the region along a tile row: `len` texels from index `s` of the
/// tile's stored planes to index `d` of the region.
fn for_each_run(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    region: crate::model::Region,
    groups: GroupSet,
    mut put: impl FnMut(&tile::DecodedTile, usize, usize, usize),
) -> Result<(), ArchiveError> {
    let m = &index.manifest;
    let info = m.level(level).ok_or(ArchiveError::NoSuchLevel(level))?;
    region
        .check_inside(info.width, info.height)
        .map_err(|e| ArchiveError::BadRegion(format!("level {level}: {e}")))?;
    let t = m.tile_size;
    let (x_end, y_end) = (region.x + region.w, region.y + region.h);
    let tiles_x = region.x / t..=(x_end - 1) / t;
    for ty in region.y / t..=(y_end - 1) / t {
        let payloads = tiles_x
            .clone()
            .map(|tx| read_tile(index, src, level, tx, ty).map(|p| (tx, p)))
            .collect::<Result<Vec<_>, _>>()?;
        let decoded = payloads
            .into_par_iter()
            .map(|(tx, p)| decode_checked(index, &p, level, tx, ty, groups))
            .collect::<Result<Vec<_>, _>>()?;
        for (geom, tile) in decoded {
            let (sx0, sy0) = geom.stored_origin();
            let sw = tile.width as usize;
            let xs = geom.x.max(region.x)..(geom.x + geom.core_width).min(x_end);
            let ys = geom.y.max(region.y)..(geom.y + geom.core_height).min(y_end);
            let len = xs.len();
            for y in ys {
                let s = (y - sy0) as usize * sw + (xs.start - sx0) as usize;
                let d = (y - region.y) as usize * region.w as usize + (xs.start - region.x) as usize;
                put(&tile, s, d, len);
            }
        }
    }
    Ok(())
}

/// Reads a whole level's quantised maps.
pub fn read_level(index: &ArchiveIndex, src: &dyn RangeRead, level: u32) -> Result<QuantMaps, ArchiveError> {
    let info = index
        .manifest
        .level(level)
        .ok_or(ArchiveError::NoSuchLevel(level))?;
    read_region(index, src, level, Region::full(info.width, info.height))
}

/// The capture's normals as stored (the `normal` group), decoded: unit
/// normals and confidences of a region, rows top first.
#[derive(Clone, Debug, PartialEq)]
pub struct StoredNormals {
    pub width: u32,
    pub height: u32,
    /// Unit normals in the light frame, z ≥ 0.
    pub normals: Vec<[f32; 3]>,
    /// Per texel in [0, 1] (docs/FORMAT.md §1).
    pub confidence: Vec<f32>,
}

/// The unit normal of stored (nx, ny) values (docs/FORMAT.md §1):
/// z = sqrt(max(0, 1 − x² − y²)), then normalised (x² + y² may exceed 1 by
/// the rounding to codes).
pub fn normal_from_xy(x: f32, y: f32) -> [f32; 3] {
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    let len = (x * x + y * y + z * z).sqrt();
    if len > 1e-6 && len.is_finite() {
        [x / len, y / len, z / len]
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Reads the stored normal codes of a region of one level as they are in the
/// tiles, interleaved nx, ny, conf per texel, rows top first (for writers
/// that carry the codes on unchanged, as the KTX2 export does);
/// [`ArchiveError::BadInput`] when the texture stores none.
pub fn read_normal_codes(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    region: crate::model::Region,
) -> Result<Vec<u16>, ArchiveError> {
    if !index.manifest.has_normals() {
        return Err(ArchiveError::BadInput("the texture stores no normals".into()));
    }
    if index.manifest.per_tile_quantisation() {
        // The codes of a version-2 tile mean its own scale and bias, so codes
        // of different tiles cannot be put side by side (read_normals instead).
        return Err(ArchiveError::BadInput(
            "the normals' codes of a per-tile-quantised (version 2) texture differ in meaning between tiles"
                .into(),
        ));
    }
    let mut out = vec![0u16; region.texels() * 3];
    for_each_run(
        index,
        src,
        level,
        region,
        GroupSet::NORMAL,
        |tile, s0, d0, len| {
            let codes = tile.normal.as_deref().expect("decode_checked requires the group");
            let plane = tile.texels();
            for (s, d) in (s0..s0 + len).zip(d0..) {
                for c in 0..3 {
                    out[d * 3 + c] = codes[c * plane + s];
                }
            }
        },
    )?;
    Ok(out)
}

/// Reads the stored normals of a region of one level (the `normal` group),
/// touching only the tiles under it; [`ArchiveError::BadInput`] when the
/// texture stores none (the caller falls back to normals from coefficients).
pub fn read_normals(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    region: crate::model::Region,
) -> Result<StoredNormals, ArchiveError> {
    let q = index
        .manifest
        .normal_quant()
        .ok_or_else(|| ArchiveError::BadInput("the texture stores no normals".into()))?;
    let n = region.texels();
    let mut out = StoredNormals {
        width: region.w,
        height: region.h,
        normals: vec![[0.0, 0.0, 1.0]; n],
        confidence: vec![0.0; n],
    };
    for_each_run(
        index,
        src,
        level,
        region,
        GroupSet::NORMAL,
        |tile, s0, d0, len| {
            let codes = tile.normal.as_deref().expect("decode_checked requires the group");
            let plane = tile.texels();
            // version 2: the tile's own quantisation
            let q: [PlaneQuant; 3] =
                std::array::from_fn(|i| tile.plane_quant(Group::Normal, i).unwrap_or(q[i]));
            for (s, d) in (s0..s0 + len).zip(d0..) {
                out.normals[d] = normal_from_xy(q[0].decode(codes[s]), q[1].decode(codes[plane + s]));
                out.confidence[d] = q[2].decode(codes[2 * plane + s]);
            }
        },
    )?;
    Ok(out)
}
