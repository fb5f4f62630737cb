//! The sans-IO PMTiles v3 reader: the 127-byte header and the varint
//! directories (root and leaves), resolved into one sorted list of tile runs.
//!
//! Written here rather than taken from the `pmtiles` crate, whose reader is
//! async-only and hides its directory entries. Every number read from the file
//! is checked before it is used: ranges against the sections that hold them,
//! counts against the bytes that would encode them, decompressed sizes against
//! fixed caps (the reader stops inflating at the cap), leaf nesting against a
//! depth cap, and the total work against a budget, so a hostile file costs at
//! most those caps.

use std::io::Read;
use std::ops::Range;

use super::ArchiveError;

/// Spec: "the header and root directory MUST be within the first 16,384 bytes".
pub(crate) const ROOT_LIMIT: u64 = 16_384;
/// Cap on the metadata (the manifest JSON), compressed and decompressed.
pub(crate) const MAX_METADATA_BYTES: u64 = 16 << 20;
/// Cap on the whole leaf-directory section as stored.
pub(crate) const MAX_LEAF_SECTION_BYTES: u64 = 64 << 20;
/// Cap on one directory, decompressed.
pub(crate) const MAX_DIRECTORY_BYTES: u64 = 64 << 20;
/// Cap on all directories decompressed together (leaf entries may repeat).
pub(crate) const MAX_INDEX_BYTES: u64 = 256 << 20;
/// Cap on tile entries in the whole index.
pub(crate) const MAX_ENTRIES: usize = 1 << 22;
/// Leaves may point to leaves; deeper than this is refused.
pub(crate) const MAX_LEAF_DEPTH: u32 = 3;
/// The largest tile id PMTiles defines (the last tile of zoom 31).
const MAX_TILE_ID: u64 = 6_148_914_691_236_517_204;

/// Compression of the header's "internal" sections (directories, metadata).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Internal {
    None,
    Gzip,
}

/// One run of tiles: ids tile_id .. tile_id + run_length, all stored at
/// `offset` (relative to the tile data section), `length` bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct TileRun {
    pub tile_id: u64,
    pub run_length: u32,
    pub offset: u64,
    pub length: u32,
}

fn corrupt(msg: impl Into<String>) -> ArchiveError {
    ArchiveError::Corrupt(msg.into())
}

/// A checked range of `len` bytes at `offset` (the end must not overflow).
pub(crate) fn range(offset: u64, len: u64, what: &str) -> Result<Range<u64>, ArchiveError> {
    let end = offset
        .checked_add(len)
        .ok_or_else(|| corrupt(format!("{what} at offset {offset} with length {len} overflows")))?;
    Ok(offset..end)
}

/// Inflates an internal section, refusing more than `limit` bytes of output.
pub(crate) fn decompress(
    bytes: &[u8],
    compression: Internal,
    limit: u64,
    what: &str,
) -> Result<Vec<u8>, ArchiveError> {
    match compression {
        Internal::None => {
            if bytes.len() as u64 > limit {
                return Err(corrupt(format!(
                    "{what} is {} bytes (limit {limit})",
                    bytes.len()
                )));
            }
            Ok(bytes.to_vec())
        }
        Internal::Gzip => {
            let mut out = Vec::new();
            let mut decoder = flate2::bufread::GzDecoder::new(bytes);
            (&mut decoder)
                .take(limit + 1)
                .read_to_end(&mut out)
                .map_err(|e| corrupt(format!("{what} does not decompress: {e}")))?;
            if out.len() as u64 > limit {
                return Err(corrupt(format!("{what} decompresses to more than {limit} bytes")));
            }
            // one gzip member exactly filling the section: bytes after it
            // mean the section's length is wrong
            let rest = decoder.into_inner();
            if !rest.is_empty() {
                return Err(corrupt(format!(
                    "{what}: {} bytes after the gzip stream",
                    rest.len()
                )));
            }
            Ok(out)
        }
    }
}

/// Reads one LEB128 varint (at most 10 bytes, no overflow).
fn varint(buf: &mut &[u8]) -> Option<u64> {
    let mut value = 0u64;
    for i in 0..10 {
        let (&byte, rest) = buf.split_first()?;
        *buf = rest;
        let bits = (byte & 0x7f) as u64;
        if i == 9 && bits > 1 {
            return None; // beyond 64 bits
        }
        value |= bits << (7 * i);
        if byte & 0x80 == 0 {
            return Some(value);
        }
    }
    None
}

/// A directory entry: a run of tiles (run_length ≥ 1) or a leaf (run_length 0).
#[derive(Clone, Copy, Debug)]
struct DirEntry {
    tile_id: u64,
    run_length: u32,
    offset: u64,
    length: u32,
}

/// Parses one decompressed directory (spec §4: count, then the tile id deltas,
/// run lengths, lengths and offsets as four columns of varints).
fn parse_directory(bytes: &[u8], max_entries: usize, what: &str) -> Result<Vec<DirEntry>, ArchiveError> {
    let bad = |field: &str| corrupt(format!("{what}: bad {field} varint"));
    let mut buf = bytes;
    let n = varint(&mut buf).ok_or_else(|| bad("entry count"))?;
    // each entry takes at least one byte in each of its four columns
    if n > (buf.len() / 4) as u64 || n > max_entries as u64 {
        return Err(corrupt(format!(
            "{what} claims {n} entries in {} bytes (at most {} fit, {max_entries} allowed)",
            buf.len(),
            buf.len() / 4
        )));
    }
    let n = n as usize;
    let mut entries = vec![
        DirEntry {
            tile_id: 0,
            run_length: 0,
            offset: 0,
            length: 0
        };
        n
    ];
    let mut id = 0u64;
    for (i, e) in entries.iter_mut().enumerate() {
        let delta = varint(&mut buf).ok_or_else(|| bad("tile id"))?;
        if i > 0 && delta == 0 {
            return Err(corrupt(format!(
                "{what}: entries {} and {i} share a tile id",
                i - 1
            )));
        }
        id = id
            .checked_add(delta)
            .filter(|&v| v <= MAX_TILE_ID)
            .ok_or_else(|| bad("tile id"))?;
        e.tile_id = id;
    }
    for e in entries.iter_mut() {
        let run = varint(&mut buf).ok_or_else(|| bad("run length"))?;
        e.run_length = u32::try_from(run).map_err(|_| bad("run length"))?;
        if run > 0 && e.tile_id + (run - 1) > MAX_TILE_ID {
            return Err(corrupt(format!(
                "{what}: a run of {run} tiles from id {} ends past the last id",
                e.tile_id
            )));
        }
    }
    for e in entries.iter_mut() {
        let len = varint(&mut buf).ok_or_else(|| bad("length"))?;
        e.length = u32::try_from(len)
            .ok()
            .filter(|&l| l > 0)
            .ok_or_else(|| bad("length"))?;
    }
    for i in 0..n {
        let raw = varint(&mut buf).ok_or_else(|| bad("offset"))?;
        entries[i].offset = if raw == 0 {
            // 0 = right after the previous entry's bytes
            let prev = i
                .checked_sub(1)
                .map(|p| entries[p])
                .ok_or_else(|| bad("offset"))?;
            prev.offset
                .checked_add(prev.length as u64)
                .ok_or_else(|| bad("offset"))?
        } else {
            raw - 1
        };
    }
    if !buf.is_empty() {
        return Err(corrupt(format!(
            "{what}: {} bytes after the last entry",
            buf.len()
        )));
    }
    Ok(entries)
}

/// What resolving the directories may use.
pub(crate) struct Budget {
    pub entries: usize,
    pub bytes: u64,
}

/// Resolves the root directory and every leaf it reaches into one list of tile
/// runs, sorted by tile id and without overlaps. `leaves` is the whole leaf
/// section, `data_len` the length of the tile data section, `max_entries` the
/// most tile entries the texture can have (one per tile of its grid).
///
/// Leaf pointers cost entries of the budget too, and a writer's leaves each
/// hold at least one entry, so a valid index has at most as many leaf pointers
/// as tile entries: the budget is twice `max_entries`, and the tile entries
/// alone are held to `max_entries` at the end. (A budget of `max_entries` for
/// both refused every archive with leaf directories, i.e. from 16 384 tiles.)
pub(crate) fn resolve(
    root: &[u8],
    leaves: &[u8],
    compression: Internal,
    data_len: u64,
    max_entries: usize,
) -> Result<Vec<TileRun>, ArchiveError> {
    let mut budget = Budget {
        entries: max_entries.saturating_mul(2).min(MAX_ENTRIES),
        bytes: MAX_INDEX_BYTES,
    };
    let mut runs = Vec::new();
    walk(
        root,
        "root directory",
        0,
        leaves,
        compression,
        data_len,
        &mut budget,
        &mut runs,
    )?;
    if runs.len() > max_entries {
        return Err(corrupt(format!(
            "{} tile entries for a texture of {max_entries} tiles",
            runs.len()
        )));
    }
    if runs.windows(2).any(|w| w[0].tile_id > w[1].tile_id) {
        runs.sort_by_key(|r| r.tile_id);
    }
    for w in runs.windows(2) {
        if w[0].tile_id + w[0].run_length as u64 > w[1].tile_id {
            return Err(corrupt(format!(
                "tile runs from ids {} and {} overlap",
                w[0].tile_id, w[1].tile_id
            )));
        }
    }
    Ok(runs)
}

#[allow(clippy::too_many_arguments)]
fn walk(
    compressed: &[u8],
    what: &str,
    depth: u32,
    leaves: &[u8],
    compression: Internal,
    data_len: u64,
    budget: &mut Budget,
    runs: &mut Vec<TileRun>,
) -> Result<(), ArchiveError> {
    let limit = MAX_DIRECTORY_BYTES.min(budget.bytes);
    let bytes = decompress(compressed, compression, limit, what)?;
    budget.bytes -= bytes.len() as u64;
    // a leaf costs an entry of the budget too, so a directory of leaves pointing
    // back at the same bytes cannot multiply the work beyond it
    let entries = parse_directory(&bytes, budget.entries, what)?;
    budget.entries -= entries.len();
    for e in entries {
        if e.run_length == 0 {
            if depth >= MAX_LEAF_DEPTH {
                return Err(corrupt(format!(
                    "leaf directories nest deeper than {MAX_LEAF_DEPTH}"
                )));
            }
            let r = range(e.offset, e.length as u64, "leaf directory")?;
            if r.end > leaves.len() as u64 {
                return Err(corrupt(format!(
                    "leaf directory at {}..{} lies outside the {}-byte leaf section",
                    r.start,
                    r.end,
                    leaves.len()
                )));
            }
            let leaf = &leaves[r.start as usize..r.end as usize];
            let name = format!("leaf directory at {}", r.start);
            walk(
                leaf,
                &name,
                depth + 1,
                leaves,
                compression,
                data_len,
                budget,
                runs,
            )?;
        } else {
            let r = range(e.offset, e.length as u64, "tile")?;
            if r.end > data_len {
                return Err(corrupt(format!(
                    "tile {} at {}..{} lies outside the {data_len}-byte tile data",
                    e.tile_id, r.start, r.end
                )));
            }
            runs.push(TileRun {
                tile_id: e.tile_id,
                run_length: e.run_length,
                offset: e.offset,
                length: e.length,
            });
        }
    }
    Ok(())
}

/// The run holding `tile_id`, if any.
pub(crate) fn find(runs: &[TileRun], tile_id: u64) -> Option<&TileRun> {
    let i = runs.partition_point(|r| r.tile_id <= tile_id);
    let r = runs.get(i.checked_sub(1)?)?;
    (tile_id - r.tile_id < r.run_length as u64).then_some(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_decode_and_reject_overlong() {
        let mut b: &[u8] = &[0x96, 0x01, 0x05];
        assert_eq!(varint(&mut b), Some(150));
        assert_eq!(varint(&mut b), Some(5));
        assert_eq!(varint(&mut b), None);
        let mut max: &[u8] = &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01];
        assert_eq!(varint(&mut max), Some(u64::MAX));
        let mut over: &[u8] = &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x02];
        assert_eq!(varint(&mut over), None);
        let mut long: &[u8] = &[0x80; 11];
        assert_eq!(varint(&mut long), None);
    }

    #[test]
    fn leaf_pointers_do_not_count_against_the_tile_entries() {
        // a root of two leaves (ids 0 and 1, 5 bytes each), each holding one
        // tile of 10 bytes: 2 tile entries for a grid of 2 tiles
        let root = [2u8, 0, 1, 0, 0, 5, 5, 1, 0];
        let leaves = [1u8, 0, 1, 10, 1, 1, 1, 1, 10, 11];
        let runs = resolve(&root, &leaves, Internal::None, 20, 2).unwrap();
        assert_eq!(
            runs.iter().map(|r| (r.tile_id, r.offset)).collect::<Vec<_>>(),
            [(0, 0), (1, 10)]
        );
        // more tile entries than the grid has tiles is still refused
        assert!(matches!(
            resolve(&root, &leaves, Internal::None, 20, 1),
            Err(ArchiveError::Corrupt(_))
        ));
    }

    #[test]
    fn directory_columns_parse_with_implicit_offsets() {
        // 2 entries: ids 0, 5; runs 1, 2; lengths 10, 20; offsets 0 (+1), implicit
        let bytes = [2u8, 0, 5, 1, 2, 10, 20, 1, 0];
        let e = parse_directory(&bytes, 10, "test").unwrap();
        assert_eq!(
            (e[1].tile_id, e[1].run_length, e[1].offset, e[1].length),
            (5, 2, 10, 20)
        );
        let runs = resolve(&bytes, &[], Internal::None, 30, 10).unwrap();
        assert_eq!(find(&runs, 6).unwrap().offset, 10);
        assert!(find(&runs, 7).is_none() && find(&runs, 1).is_none());
        // tile bytes past the data section, count beyond the bytes, implicit first offset
        assert!(resolve(&bytes, &[], Internal::None, 29, 10).is_err());
        assert!(parse_directory(&[200, 1, 1, 1, 1], 1000, "t").is_err());
        assert!(parse_directory(&[1, 0, 1, 1, 0], 10, "t").is_err());
    }
}
