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
//! the same bytes. Its writer needs `Write + Seek`: [`write_to_file`] writes
//! into a file (for an output file, an `atomic_file::AtomicFile`), and [`write`]
//! streams into an anonymous temporary file and copies it to any `Write`.

mod directory;
pub mod ladder;
pub mod manifest;
mod read;
mod stream;
mod write;
mod write_v2;

use std::io::{Seek, Write};
use std::ops::Range;

use pmtiles::{Compression, PmTilesWriter, TileCoord, TileId, TileType};
use rayon::prelude::*;

pub use manifest::{
    build_manifest, LadderModel, LevelInfo, LevelRungs, LevelStorage, Manifest, ManifestInput, PlaneInfo,
    StorageSummary, FORMAT_NAME, FORMAT_VERSION, FORMAT_VERSION_2, FORMAT_VERSION_3, NORMAL_PLANES, PER_TILE,
};

use crate::codec::tile::{self, GroupSet, TileGeometry};
use crate::model::{CaptureNormals, QuantMaps, QuantParams, Region, TERMS};
use directory::{Internal, TileRun};
pub use ladder::{
    decode_ladder_payload, ladder_manifest, read_ladder_tile, read_level_as_ptm, write_ladder,
    write_ladder_within, LadderBudget, LadderLevelStorage, WithinLadderBudget,
};
pub use read::{
    check_tile, decode_checked, normal_from_xy, open, read_level, read_normal_codes, read_normals,
    read_region, read_tile, read_values, tile_geometry, tile_values, RangeRead, StoredNormals, TileShape,
};
pub use stream::StreamWriter;
pub use write::{write, write_to_file, write_with_normals, write_with_stats, WriteOptions, WriteStats};
pub use write_v2::{
    added_squared_error, write_per_tile, write_per_tile_report, BudgetQuantiser, StorageReport,
    TileQuantiser, TileRanges, TileValues, BUDGET_ZSTD_LEVEL, NORMAL_MAX_ERROR, RESIDUAL_MAX_ERROR,
    RESIDUAL_STEP,
};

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
    /// A model-ladder texture (version 3) given to a path that reads the
    /// biquadratic only (an export, the viewer's raw tiles, the normals).
    #[error("model not supported: {0}")]
    ModelNotSupported(String),
    /// Reading or writing the underlying file failed.
    #[error("archive I/O: {0}")]
    Io(#[from] std::io::Error),
}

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
