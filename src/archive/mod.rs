//! The texture archive: one immutable PMTiles v3 file per texture version
//! (header, JSON metadata = [`Manifest`], tile directory, tiles), readable tile
//! by tile with byte-range reads from a local file or an object store.
//!
//! Reading is sans-IO so that sync (files) and async (object_store) callers share
//! it: parse the fixed header, fetch the ranges it names, build the index, then
//! fetch any tile with one ranged read.
//!
//! Layout (docs/FORMAT.md): level L is stored at zoom z = (levels − 1) − L, tile
//! (x, y) = (column, row) of the level's grid, which always fits 2^z × 2^z. The
//! PMTiles tile type is 0 ("unknown": our payload is described by the metadata),
//! the tile compression 1 ("none": each payload compresses its own plane groups,
//! see [`crate::codec::tile`]), the internal compression gzip. Identical tiles
//! (e.g. empty background) are stored once: the `pmtiles` crate's writer
//! deduplicates by a 128-bit content hash and points the directory entries at
//! the same bytes. Its writer needs `Write + Seek`, so [`write`] streams into an
//! anonymous temporary file and copies it to the output; [`write_to_path`]
//! writes a named temporary beside the target and renames it into place.

mod directory;
pub mod manifest;

use std::io::{Seek, Write};
use std::ops::Range;
use std::path::Path;

use pmtiles::{Compression, PmTilesWriter, TileCoord, TileId, TileType};
use rayon::prelude::*;

pub use manifest::{
    build_manifest, LevelInfo, Manifest, ManifestInput, PlaneInfo, FORMAT_NAME, FORMAT_VERSION,
};

use crate::codec::tile::{self, GroupSet, TileGeometry};
use crate::model::{QuantMaps, QuantParams, Region, TERMS};
use directory::{Internal, TileRun};

/// Errors reading or writing a texture archive.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    /// The bytes are not a PMTiles v3 archive of relume (bad magic, version, tile type).
    #[error("not a relume texture archive: {0}")]
    NotAnArchive(String),
    /// An offset, length, count or size in the file is inconsistent or out of bounds.
    #[error("corrupt texture archive: {0}")]
    Corrupt(String),
    /// A level or tile coordinate outside the texture's grid.
    #[error("no tile {level}/{x}/{y} in this texture")]
    NoSuchTile { level: u32, x: u32, y: u32 },
    /// A level outside the pyramid.
    #[error("level {0} is outside the pyramid")]
    NoSuchLevel(u32),
    /// A region that is not inside the level it is read from.
    #[error("bad region: {0}")]
    BadRegion(String),
    /// The manifest, maps or options given to the writer disagree or are out of range.
    #[error("cannot write texture archive: {0}")]
    BadInput(String),
    /// Reading or writing the underlying file failed.
    #[error("archive I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// Tiles encoded in parallel per batch: bounds the encoded bytes held at once.
const WRITE_BATCH: usize = 64;

/// The fixed-size header, parsed: it names the byte ranges of the index.
#[derive(Clone, Debug)]
pub struct Header {
    root: Range<u64>,
    metadata: Range<u64>,
    leaves: Range<u64>,
    data: Range<u64>,
    addressed_tiles: u64,
    tile_entries: u64,
    tile_contents: u64,
    clustered: bool,
    internal: Internal,
    min_zoom: u8,
    max_zoom: u8,
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

impl Header {
    /// Bytes to read first (the PMTiles v3 header).
    pub const LEN: u64 = 127;

    /// Parses and checks the 127-byte header (longer input is fine: only the
    /// first 127 bytes are read). Sections must not overflow, the root must lie
    /// in the first 16 KiB, the metadata and leaves within their caps.
    pub fn parse(bytes: &[u8]) -> Result<Header, ArchiveError> {
        let not = |m: String| ArchiveError::NotAnArchive(m);
        if bytes.len() < 7 || &bytes[..7] != b"PMTiles" {
            return Err(not("no PMTiles magic at the start".into()));
        }
        if bytes.len() < Self::LEN as usize {
            return Err(not(format!(
                "the header is truncated ({} of 127 bytes)",
                bytes.len()
            )));
        }
        if bytes[7] != 3 {
            return Err(not(format!("PMTiles version {} (only 3 is read)", bytes[7])));
        }
        let internal = match bytes[97] {
            1 => Internal::None,
            2 => Internal::Gzip,
            c => {
                return Err(not(format!(
                    "internal compression {c} (only none and gzip are read)"
                )))
            }
        };
        if bytes[98] != 1 {
            return Err(not(format!(
                "tile compression {} (relume tiles are stored as 1, none)",
                bytes[98]
            )));
        }
        if bytes[99] != 0 {
            return Err(not(format!(
                "tile type {} (relume tiles are type 0, unknown)",
                bytes[99]
            )));
        }
        let section =
            |at: usize, what: &str| directory::range(le_u64(bytes, at), le_u64(bytes, at + 8), what);
        let root = section(8, "root directory")?;
        let metadata = section(24, "metadata")?;
        let leaves = section(40, "leaf directories")?;
        let data = section(56, "tile data")?;
        let corrupt = |m: String| ArchiveError::Corrupt(m);
        if root.start < Self::LEN || root.end > directory::ROOT_LIMIT || root.is_empty() {
            return Err(corrupt(format!(
                "root directory at {}..{} (must be non-empty, after the header, within the first 16 KiB)",
                root.start, root.end
            )));
        }
        if metadata.end - metadata.start > directory::MAX_METADATA_BYTES {
            return Err(corrupt(format!(
                "metadata of {} bytes",
                metadata.end - metadata.start
            )));
        }
        if metadata.is_empty() {
            return Err(corrupt(
                "no metadata (relume archives carry their manifest there)".into(),
            ));
        }
        if leaves.end - leaves.start > directory::MAX_LEAF_SECTION_BYTES {
            return Err(corrupt(format!(
                "leaf directories of {} bytes",
                leaves.end - leaves.start
            )));
        }
        let (min_zoom, max_zoom) = (bytes[100], bytes[101]);
        if min_zoom > max_zoom || max_zoom > 31 {
            return Err(corrupt(format!("zoom range {min_zoom}..={max_zoom}")));
        }
        Ok(Header {
            root,
            metadata,
            leaves: if leaves.is_empty() { 0..0 } else { leaves },
            data,
            addressed_tiles: le_u64(bytes, 72),
            tile_entries: le_u64(bytes, 80),
            tile_contents: le_u64(bytes, 88),
            clustered: bytes[96] == 1,
            internal,
            min_zoom,
            max_zoom,
        })
    }

    /// Ranges to fetch next: root directory, metadata, leaf directories (possibly empty).
    pub fn index_ranges(&self) -> [Range<u64>; 3] {
        [self.root.clone(), self.metadata.clone(), self.leaves.clone()]
    }

    /// The tile data section; tile offsets are relative to its start.
    pub fn data_range(&self) -> Range<u64> {
        self.data.clone()
    }
    /// Tiles addressed (sum of all run lengths), as the writer recorded it.
    pub fn addressed_tiles(&self) -> u64 {
        self.addressed_tiles
    }
    /// Directory entries for tiles, as the writer recorded it.
    pub fn tile_entries(&self) -> u64 {
        self.tile_entries
    }
    /// Distinct tile contents stored, as the writer recorded it.
    pub fn tile_contents(&self) -> u64 {
        self.tile_contents
    }
    /// Whether tiles are stored in tile-id order.
    pub fn clustered(&self) -> bool {
        self.clustered
    }
    pub fn zoom_range(&self) -> (u8, u8) {
        (self.min_zoom, self.max_zoom)
    }
}

/// The in-memory index of an archive: manifest and tile directory.
#[derive(Clone, Debug)]
pub struct ArchiveIndex {
    pub manifest: Manifest,
    header: Header,
    quant: QuantParams,
    runs: Vec<TileRun>,
}

impl ArchiveIndex {
    /// Builds the index from the header and the three ranges it named. It
    /// checks every tile entry against the data section the header declares;
    /// a caller that knows the file size (as [`open`] does) should also check
    /// that [`Header::data_range`] and the index ranges end within it.
    pub fn from_parts(
        header: &Header,
        root: &[u8],
        metadata: &[u8],
        leaves: &[u8],
    ) -> Result<ArchiveIndex, ArchiveError> {
        let [r, m, l] = header.index_ranges();
        for (what, got, want) in [
            ("root directory", root.len() as u64, r.end - r.start),
            ("metadata", metadata.len() as u64, m.end - m.start),
            ("leaf directories", leaves.len() as u64, l.end - l.start),
        ] {
            if got != want {
                return Err(ArchiveError::Corrupt(format!(
                    "{what} is {got} bytes, the header says {want}"
                )));
            }
        }
        let json = directory::decompress(
            metadata,
            header.internal,
            directory::MAX_METADATA_BYTES,
            "metadata",
        )?;
        let manifest: Manifest = serde_json::from_slice(&json)
            .map_err(|e| ArchiveError::NotAnArchive(format!("the metadata is not a relume manifest: {e}")))?;
        manifest.validate()?;
        let quant = manifest.quant_params()?;
        // Every entry addresses at least one tile of the grid.
        let grid_tiles = manifest
            .levels
            .iter()
            .fold(0u64, |n, l| n.saturating_add(l.tiles_x as u64 * l.tiles_y as u64));
        let max_entries = usize::try_from(grid_tiles).unwrap_or(usize::MAX);
        let data_len = header.data.end - header.data.start;
        let runs = directory::resolve(root, leaves, header.internal, data_len, max_entries)?;
        let levels = manifest.levels.len();
        let id_end = pmtiles::PYRAMID_SIZE_BY_ZOOM
            .get(levels)
            .copied()
            .unwrap_or(u64::MAX);
        if let Some(r) = runs.iter().find(|r| r.tile_id + r.run_length as u64 > id_end) {
            return Err(ArchiveError::Corrupt(format!(
                "tile id {} lies beyond the {levels} zoom levels of the texture",
                r.tile_id
            )));
        }
        Ok(ArchiveIndex {
            manifest,
            header: header.clone(),
            quant,
            runs,
        })
    }

    /// Byte range of tile (level, x, y). Err for coordinates outside the grid;
    /// Ok(None) cannot happen for a complete archive but is kept for sparse ones.
    pub fn tile_range(&self, level: u32, x: u32, y: u32) -> Result<Option<Range<u64>>, ArchiveError> {
        let info = self
            .manifest
            .level(level)
            .ok_or(ArchiveError::NoSuchLevel(level))?;
        if x >= info.tiles_x || y >= info.tiles_y {
            return Err(ArchiveError::NoSuchTile { level, x, y });
        }
        let coord = TileCoord::new(info.zoom, x, y).map_err(|_| ArchiveError::NoSuchTile { level, x, y })?;
        let id = TileId::from(coord).value();
        Ok(directory::find(&self.runs, id).map(|r| {
            // from_parts checked offset + length ≤ data length, and the data
            // range does not overflow
            let start = self.header.data.start + r.offset;
            start..start + r.length as u64
        }))
    }

    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The coefficient quantisation of every level.
    pub fn quant_params(&self) -> QuantParams {
        self.quant
    }

    /// Tiles the directory addresses (sum of run lengths).
    pub fn addressed_tiles(&self) -> u64 {
        self.runs.iter().map(|r| r.run_length as u64).sum()
    }

    /// Distinct stored tile payloads (distinct byte ranges).
    pub fn unique_tiles(&self) -> usize {
        let mut starts: Vec<(u64, u32)> = self.runs.iter().map(|r| (r.offset, r.length)).collect();
        starts.sort_unstable();
        starts.dedup();
        starts.len()
    }
}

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

fn out_of_bounds(range: &Range<u64>, size: u64) -> std::io::Error {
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
fn fetch(src: &dyn RangeRead, range: Range<u64>, what: &str) -> Result<Vec<u8>, ArchiveError> {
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
fn decode_checked(
    index: &ArchiveIndex,
    payload: &[u8],
    level: u32,
    x: u32,
    y: u32,
    groups: GroupSet,
) -> Result<(TileGeometry, tile::DecodedTile), ArchiveError> {
    let m = &index.manifest;
    let info = &m.levels[level as usize];
    let geom = TileGeometry::for_tile(info.width, info.height, m.tile_size, m.border, x, y)
        .ok_or(ArchiveError::NoSuchTile { level, x, y })?;
    let decoded = tile::decode_tile_groups(payload, m.max_tile_texels(), groups, true)
        .map_err(|e| ArchiveError::Corrupt(format!("tile {level}/{x}/{y}: {e}")))?;
    if decoded.bits != index.quant.bits
        || decoded.core_width != geom.core_width
        || decoded.core_height != geom.core_height
        || decoded.border != geom.border
    {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y} is a {}×{} core with borders {:?} at {} bits, expected {}×{} with {:?} at {}",
            decoded.core_width,
            decoded.core_height,
            decoded.border,
            decoded.bits.count(),
            geom.core_width,
            geom.core_height,
            geom.border,
            index.quant.bits.count()
        )));
    }
    Ok((geom, decoded))
}

/// Reads the quantised maps of a region of one level, touching only the tiles
/// under it. `region` is in texels of that level.
pub fn read_region(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    region: crate::model::Region,
) -> Result<QuantMaps, ArchiveError> {
    let m = &index.manifest;
    let info = m.level(level).ok_or(ArchiveError::NoSuchLevel(level))?;
    region
        .check_inside(info.width, info.height)
        .map_err(|e| ArchiveError::BadRegion(format!("level {level}: {e}")))?;
    let t = m.tile_size;
    let n = region.texels();
    let mut out = QuantMaps {
        width: region.w,
        height: region.h,
        params: index.quant,
        color: vec![0; n * 3],
        coef: vec![0; n * TERMS],
    };
    let (x_end, y_end) = (region.x + region.w, region.y + region.h);
    let tiles_x = region.x / t..=(x_end - 1) / t;
    for ty in region.y / t..=(y_end - 1) / t {
        // one row of tiles at a time: fetch in order, decode in parallel
        let payloads = tiles_x
            .clone()
            .map(|tx| read_tile(index, src, level, tx, ty).map(|p| (tx, p)))
            .collect::<Result<Vec<_>, _>>()?;
        let decoded = payloads
            .into_par_iter()
            .map(|(tx, p)| decode_checked(index, &p, level, tx, ty, GroupSet::RELIGHT))
            .collect::<Result<Vec<_>, _>>()?;
        for (geom, tile) in decoded {
            let (color, coef) = (tile.color.as_deref(), tile.coef.as_deref());
            let (color, coef) = color.zip(coef).expect("decode_checked requires both groups");
            let (sx0, sy0) = geom.stored_origin();
            let (sw, plane) = (tile.width as usize, tile.texels());
            let xs = geom.x.max(region.x)..(geom.x + geom.core_width).min(x_end);
            let ys = geom.y.max(region.y)..(geom.y + geom.core_height).min(y_end);
            for y in ys {
                let src_row = (y - sy0) as usize * sw;
                let dst_row = (y - region.y) as usize * region.w as usize;
                for x in xs.clone() {
                    let s = src_row + (x - sx0) as usize;
                    let d = dst_row + (x - region.x) as usize;
                    for c in 0..3 {
                        out.color[d * 3 + c] = color[c * plane + s];
                    }
                    for j in 0..TERMS {
                        out.coef[d * TERMS + j] = coef[j * plane + s];
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Reads a whole level's quantised maps.
pub fn read_level(index: &ArchiveIndex, src: &dyn RangeRead, level: u32) -> Result<QuantMaps, ArchiveError> {
    let info = index
        .manifest
        .level(level)
        .ok_or(ArchiveError::NoSuchLevel(level))?;
    read_region(index, src, level, Region::full(info.width, info.height))
}

/// Options for writing.
#[derive(Clone, Debug)]
pub struct WriteOptions {
    pub tile_size: u32,
    pub border: u32,
    pub zstd_level: i32,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            tile_size: 256,
            border: 1,
            zstd_level: 9,
        }
    }
}

impl WriteOptions {
    /// Tile size and border of `manifest`, default zstd level.
    pub fn for_manifest(manifest: &Manifest) -> WriteOptions {
        WriteOptions {
            tile_size: manifest.tile_size,
            border: manifest.border,
            ..WriteOptions::default()
        }
    }
}

/// What a write produced.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WriteStats {
    /// Bytes of the whole archive.
    pub bytes: u64,
    /// Tiles addressed (every tile of every level).
    pub tiles: u64,
    /// Distinct tile payloads stored.
    pub unique_tiles: u64,
    /// Bytes of the tile data section (the distinct payloads).
    pub tile_bytes: u64,
}

/// Writes a complete archive sequentially to `out`. `levels[L]` is level L,
/// all with the same quantisation; `residual[L]` its RMS-residual map (may be empty).
pub fn write(
    out: &mut dyn Write,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    opts: &WriteOptions,
) -> Result<u64, ArchiveError> {
    write_with_stats(out, manifest, levels, residual, opts).map(|s| s.bytes)
}

/// As [`write`], returning what was stored.
pub fn write_with_stats(
    out: &mut dyn Write,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    opts: &WriteOptions,
) -> Result<WriteStats, ArchiveError> {
    let mut tmp = tempfile::tempfile()?;
    let stats = write_seekable(&mut tmp, manifest, levels, residual, opts)?;
    tmp.rewind()?;
    let copied = std::io::copy(&mut tmp, out)?;
    out.flush()?;
    debug_assert_eq!(copied, stats.bytes);
    Ok(stats)
}

/// Writes the archive to `path` atomically: a temporary file in the same
/// folder, renamed over `path` once complete (no partial file is ever visible).
pub fn write_to_path(
    path: &Path,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    opts: &WriteOptions,
) -> Result<WriteStats, ArchiveError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::Builder::new()
        .prefix(".relume-")
        .suffix(".tmp")
        .tempfile_in(dir)?;
    let stats = write_seekable(tmp.as_file_mut(), manifest, levels, residual, opts)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| ArchiveError::Io(e.error))?;
    Ok(stats)
}

fn bad(msg: impl Into<String>) -> ArchiveError {
    ArchiveError::BadInput(msg.into())
}

/// Checks the writer's inputs against the manifest; returns whether a residual is stored.
fn check_write_input(
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    opts: &WriteOptions,
) -> Result<bool, ArchiveError> {
    manifest
        .check()
        .map_err(manifest::ManifestProblem::when_writing)?;
    if opts.tile_size != manifest.tile_size || opts.border != manifest.border {
        return Err(bad(format!(
            "options say tiles of {} with border {}, the manifest {} with border {}",
            opts.tile_size, opts.border, manifest.tile_size, manifest.border
        )));
    }
    if !zstd::compression_level_range().contains(&opts.zstd_level) {
        return Err(bad(format!("zstd level {}", opts.zstd_level)));
    }
    let params = manifest.quant_params()?;
    if levels.len() != manifest.levels.len() {
        return Err(bad(format!(
            "{} levels given, the manifest lists {}",
            levels.len(),
            manifest.levels.len()
        )));
    }
    for (q, info) in levels.iter().zip(&manifest.levels) {
        let n = q.texels();
        if (q.width, q.height) != (info.width, info.height)
            || q.color.len() != n * 3
            || q.coef.len() != n * TERMS
        {
            return Err(bad(format!(
                "level {} is {}×{} with {} colour and {} coefficient codes, the manifest says {}×{}",
                info.level,
                q.width,
                q.height,
                q.color.len(),
                q.coef.len(),
                info.width,
                info.height
            )));
        }
        if q.params != params {
            return Err(bad(format!(
                "level {} is quantised differently from the manifest's planes",
                info.level
            )));
        }
    }
    let with_residual = residual.iter().any(|r| !r.is_empty());
    match (with_residual, manifest.residual_quant().is_some()) {
        (true, false) => return Err(bad("residual maps given but the manifest has no residual plane")),
        (false, true) => {
            return Err(bad(
                "the manifest has a residual plane but no residual maps were given",
            ))
        }
        _ => {}
    }
    if with_residual {
        if residual.len() != levels.len() {
            return Err(bad(format!(
                "{} residual maps for {} levels",
                residual.len(),
                levels.len()
            )));
        }
        if let Some((l, r)) = residual
            .iter()
            .enumerate()
            .find(|(l, r)| r.len() != levels[*l].texels())
        {
            return Err(bad(format!(
                "residual map of level {l} has {} values for {} texels",
                r.len(),
                levels[l].texels()
            )));
        }
    }
    Ok(with_residual)
}

fn pmtiles_error(e: pmtiles::PmtError) -> ArchiveError {
    match e {
        pmtiles::PmtError::Reading(io) => ArchiveError::Io(io),
        other => ArchiveError::Io(std::io::Error::other(format!("PMTiles writer: {other}"))),
    }
}

/// Writes the archive to a seekable file with the `pmtiles` crate's writer.
fn write_seekable(
    file: &mut std::fs::File,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    opts: &WriteOptions,
) -> Result<WriteStats, ArchiveError> {
    let with_residual = check_write_input(manifest, levels, residual, opts)?;
    let count = levels.len();
    let metadata = serde_json::to_string(manifest).map_err(|e| bad(format!("manifest JSON: {e}")))?;
    let mut writer = PmTilesWriter::new(TileType::Unknown)
        .precompressed(Compression::None)
        .internal_compression(Compression::Gzip)
        .min_zoom(0)
        .max_zoom((count - 1) as u8)
        .metadata(metadata)
        .create(&mut *file)
        .map_err(pmtiles_error)?;
    let rq = manifest.residual_quant();
    let bits = manifest.bit_depth()?;
    // zoom ascending = tile ids ascending: the archive stays clustered
    for z in 0..count {
        let level = count - 1 - z;
        let info = &manifest.levels[level];
        let maps = &levels[level];
        // residual codes of this level, quantised with the manifest's plane
        let codes: Option<Vec<u16>> = match rq {
            Some(q) if with_residual => {
                Some(residual[level].par_iter().map(|&v| q.encode(v, bits)).collect())
            }
            _ => None,
        };
        let mut coords: Vec<(u64, u32, u32)> = (0..info.tiles_y)
            .flat_map(|y| (0..info.tiles_x).map(move |x| (x, y)))
            .map(|(x, y)| {
                let coord = TileCoord::new(info.zoom, x, y).expect("the grid fits 2^zoom (manifest checked)");
                (TileId::from(coord).value(), x, y)
            })
            .collect();
        coords.sort_unstable();
        for batch in coords.chunks(WRITE_BATCH) {
            let payloads = batch
                .par_iter()
                .map(|&(_, x, y)| {
                    let geom =
                        TileGeometry::for_tile(info.width, info.height, opts.tile_size, opts.border, x, y)
                            .expect("tile inside the grid");
                    tile::encode_tile(maps, codes.as_deref(), &geom, opts.zstd_level)
                        .map_err(|e| bad(format!("tile {level}/{x}/{y}: {e}")))
                })
                .collect::<Result<Vec<_>, _>>()?;
            for (&(_, x, y), payload) in batch.iter().zip(&payloads) {
                let coord = TileCoord::new(info.zoom, x, y).expect("checked above");
                writer.add_tile(coord, payload).map_err(pmtiles_error)?;
            }
        }
    }
    writer.finalize().map_err(pmtiles_error)?;
    let bytes = file.seek(std::io::SeekFrom::End(0))?;
    // read our own header back: a self-check, and the writer's counts
    let mut head = [0u8; Header::LEN as usize];
    std::os::unix::fs::FileExt::read_exact_at(&*file, &mut head, 0)?;
    let header = Header::parse(&head)?;
    Ok(WriteStats {
        bytes,
        tiles: header.addressed_tiles(),
        unique_tiles: header.tile_contents(),
        tile_bytes: header.data.end - header.data.start,
    })
}
