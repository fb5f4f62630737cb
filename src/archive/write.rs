//! Writing: every level of a texture's quantised pyramid into one PMTiles
//! archive, identical tiles stored once.

use super::*;

/// Tiles encoded in parallel per batch: bounds the encoded bytes held at once.
const WRITE_BATCH: usize = 64;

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
    write_with_normals(out, manifest, levels, residual, &[], opts)
}

/// As [`write_with_stats`], with the capture's normals: `normals[L]` is level
/// L's (empty: none stored). The manifest must list the normal planes exactly
/// when normals are given ([`Manifest::add_normal_planes`]).
pub fn write_with_normals(
    out: &mut dyn Write,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    normals: &[CaptureNormals],
    opts: &WriteOptions,
) -> Result<WriteStats, ArchiveError> {
    let mut tmp = tempfile::tempfile()?;
    let stats = write_file(&mut tmp, manifest, levels, residual, normals, opts)?;
    tmp.rewind()?;
    let copied = std::io::copy(&mut tmp, out)?;
    out.flush()?;
    debug_assert_eq!(copied, stats.bytes);
    Ok(stats)
}

pub(super) fn bad(msg: impl Into<String>) -> ArchiveError {
    ArchiveError::BadInput(msg.into())
}

/// Checks the writer's inputs against the manifest; returns whether a residual is stored.
pub(super) fn check_write_input(
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    normals: &[CaptureNormals],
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
    match (normals.is_empty(), manifest.has_normals()) {
        (false, false) => return Err(bad("normals given but the manifest has no normal planes")),
        (true, true) => return Err(bad("the manifest has normal planes but no normals were given")),
        _ => {}
    }
    if !normals.is_empty() {
        if normals.len() != levels.len() {
            return Err(bad(format!(
                "{} normal maps for {} levels",
                normals.len(),
                levels.len()
            )));
        }
        for (l, (n, q)) in normals.iter().zip(levels).enumerate() {
            let t = q.texels();
            if (n.width, n.height) != (q.width, q.height) || n.normals.len() != t || n.confidence.len() != t {
                return Err(bad(format!(
                    "normal map of level {l} is {}×{} with {} normals and {} confidences, the level {}×{}",
                    n.width,
                    n.height,
                    n.normals.len(),
                    n.confidence.len(),
                    q.width,
                    q.height
                )));
            }
        }
    }
    Ok(with_residual)
}

pub(super) fn pmtiles_error(e: pmtiles::PmtError) -> ArchiveError {
    match e {
        pmtiles::PmtError::Reading(io) => ArchiveError::Io(io),
        other => ArchiveError::Io(std::io::Error::other(format!("PMTiles writer: {other}"))),
    }
}

/// Writes the archive to a seekable file with the `pmtiles` crate's writer.
pub fn write_to_file(
    file: &mut std::fs::File,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    opts: &WriteOptions,
) -> Result<WriteStats, ArchiveError> {
    write_file(file, manifest, levels, residual, &[], opts)
}

/// The normal codes of one level, interleaved nx, ny, conf, quantised with
/// the manifest's planes.
fn normal_codes(n: &CaptureNormals, q: [crate::model::PlaneQuant; 3], bits: crate::model::Bits) -> Vec<u16> {
    n.normals
        .par_iter()
        .zip(n.confidence.par_iter())
        .flat_map_iter(|(v, &c)| {
            [
                q[0].encode(v[0], bits),
                q[1].encode(v[1], bits),
                q[2].encode(c, bits),
            ]
        })
        .collect()
}

fn write_file(
    file: &mut std::fs::File,
    manifest: &Manifest,
    levels: &[QuantMaps],
    residual: &[Vec<f32>],
    normals: &[CaptureNormals],
    opts: &WriteOptions,
) -> Result<WriteStats, ArchiveError> {
    let with_residual = check_write_input(manifest, levels, residual, normals, opts)?;
    let rq = manifest.residual_quant();
    let bits = manifest.bit_depth()?;
    write_tiles(
        file,
        manifest,
        |level| {
            // residual and normal codes of this level, quantised with the manifest's planes
            let codes: Option<Vec<u16>> = match rq {
                Some(q) if with_residual => {
                    Some(residual[level].par_iter().map(|&v| q.encode(v, bits)).collect())
                }
                _ => None,
            };
            let normal: Option<Vec<u16>> = match manifest.normal_quant() {
                Some(q) if !normals.is_empty() => Some(normal_codes(&normals[level], q, bits)),
                _ => None,
            };
            (codes, normal)
        },
        |level, (codes, normal), geom| {
            tile::encode_tile_planes(
                &levels[level],
                codes.as_deref(),
                normal.as_deref(),
                geom,
                opts.zstd_level,
                &tile::DEFAULT_FILTERS,
            )
        },
    )
}

/// Writes every tile of every level, zoom ascending (= tile ids ascending:
/// the archive stays clustered), in parallel batches: `prepare(level)` once
/// per level, then `encode(level, &prepared, geometry)` per tile.
pub(super) fn write_tiles<P: Sync>(
    file: &mut std::fs::File,
    manifest: &Manifest,
    prepare: impl Fn(usize) -> P,
    encode: impl Fn(usize, &P, &TileGeometry) -> Result<Vec<u8>, tile::TileError> + Sync,
) -> Result<WriteStats, ArchiveError> {
    let count = manifest.levels.len();
    let metadata = serde_json::to_string(manifest).map_err(|e| bad(format!("manifest JSON: {e}")))?;
    let mut writer = PmTilesWriter::new(TileType::Unknown)
        .precompressed(Compression::None)
        .internal_compression(Compression::Gzip)
        .min_zoom(0)
        .max_zoom((count - 1) as u8)
        .metadata(metadata)
        .create(&mut *file)
        .map_err(pmtiles_error)?;
    for z in 0..count {
        let level = count - 1 - z;
        let info = &manifest.levels[level];
        let prepared = prepare(level);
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
                    let geom = TileGeometry::for_tile(
                        info.width,
                        info.height,
                        manifest.tile_size,
                        manifest.border,
                        x,
                        y,
                    )
                    .expect("tile inside the grid");
                    encode(level, &prepared, &geom).map_err(|e| bad(format!("tile {level}/{x}/{y}: {e}")))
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
