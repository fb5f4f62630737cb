//! The texture archive: one immutable PMTiles v3 file per texture version
//! (header, JSON metadata = [`Manifest`], tile directory, tiles), readable tile
//! by tile with byte-range reads from a local file or an object store.
//!
//! Reading is sans-IO so that sync (files) and async (object_store) callers share
//! it: parse the fixed header, fetch the ranges it names, build the index, then
//! fetch any tile with one ranged read.
//!
//! STUB: the public signatures below are the contract other modules build on;
//! the bodies are being implemented.

pub mod manifest;

use std::io::Write;
use std::ops::Range;

pub use manifest::{LevelInfo, Manifest, PlaneInfo, FORMAT_NAME, FORMAT_VERSION};

use crate::model::QuantMaps;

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
    /// Reading or writing the underlying file failed.
    #[error("archive I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// The fixed-size header, parsed: it names the byte ranges of the index.
#[derive(Clone, Debug)]
pub struct Header {
    _private: (),
}

impl Header {
    /// Bytes to read first (the PMTiles v3 header).
    pub const LEN: u64 = 127;

    pub fn parse(_bytes: &[u8]) -> Result<Header, ArchiveError> {
        todo!("archive helper")
    }

    /// Ranges to fetch next: root directory, metadata, leaf directories (possibly empty).
    pub fn index_ranges(&self) -> [Range<u64>; 3] {
        todo!("archive helper")
    }
}

/// The in-memory index of an archive: manifest and tile directory.
#[derive(Clone, Debug)]
pub struct ArchiveIndex {
    pub manifest: Manifest,
}

impl ArchiveIndex {
    /// Builds the index from the header and the three ranges it named.
    pub fn from_parts(
        _header: &Header,
        _root: &[u8],
        _metadata: &[u8],
        _leaves: &[u8],
    ) -> Result<ArchiveIndex, ArchiveError> {
        todo!("archive helper")
    }

    /// Byte range of tile (level, x, y). Err for coordinates outside the grid;
    /// Ok(None) cannot happen for a complete archive but is kept for sparse ones.
    pub fn tile_range(&self, _level: u32, _x: u32, _y: u32) -> Result<Option<Range<u64>>, ArchiveError> {
        todo!("archive helper")
    }
}

/// Random-access byte source (local file, in-memory bytes).
pub trait RangeRead {
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>>;
}

/// Opens an archive from any range source: header, index ranges, index.
pub fn open(_src: &dyn RangeRead) -> Result<ArchiveIndex, ArchiveError> {
    todo!("archive helper")
}

/// Reads the quantised maps of a region of one level, touching only the tiles
/// under it. `region` is in texels of that level.
pub fn read_region(
    _index: &ArchiveIndex,
    _src: &dyn RangeRead,
    _level: u32,
    _region: crate::model::Region,
) -> Result<QuantMaps, ArchiveError> {
    todo!("archive helper")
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

/// Writes a complete archive sequentially to `out`. `levels[L]` is level L,
/// all with the same quantisation; `residual[L]` its RMS-residual map (may be empty).
pub fn write(
    _out: &mut dyn Write,
    _manifest: &Manifest,
    _levels: &[QuantMaps],
    _residual: &[Vec<f32>],
    _opts: &WriteOptions,
) -> Result<u64, ArchiveError> {
    todo!("archive helper")
}
