//! Model-ladder archives (version 3, docs/FORMAT.md §9): the manifest's
//! `model`, the writer of version-3 tiles and the reader of one tile.
//!
//! The writer takes each tile's rung and its planes from a callback, so the
//! caller decides where they come from (a whole-image fit, per-tile fits);
//! the rung counts must be known first because the manifest is written
//! before the tiles.

use super::manifest::{self, LadderModel, LevelRungs, FORMAT_VERSION_3, PER_TILE};
use super::write::write_tiles;
use super::{read_tile, ArchiveError, ArchiveIndex, Manifest, RangeRead, WriteStats};
use crate::codec::tile::{self, LadderTile, TileGeometry, DEFAULT_FILTERS};
use crate::model::ladder::{Basis, Rung};
use crate::model::Bits;

/// The formula of a version-3 manifest, for humans (docs/MODEL.md §3 is exact).
pub const LADDER_FORMULA: &str = "per tile, one rung of the model ladder (docs/MODEL.md §3): \
ptm C_c = base_c · Σ k_j b_j; lrgb C_c = base_c · Σ k_j b_j; twolobe C_c = base_c · Σ d_j b_j + Σ s_j b_j; \
rgb C_c = Σ k_cj b_j; b the rung's basis at (lu, lv); every plane (q − bias) · scale with the tile's numbers";

/// Turns a manifest built for the texture (`build_manifest`, version 1) into
/// a version-3 ladder manifest: `choice` is `auto` or the rung asked for,
/// `rungs[L][i]` the rung of tile i (row-major) of level L, `bits` the depth
/// of every tile's coded planes. The planes list keeps the nine names of
/// colour and k0…k5 with scale 1 and bias 0 (unused: each tile lists its own
/// planes, §9).
pub fn ladder_manifest(
    mut m: Manifest,
    choice: &str,
    basis: Basis,
    rungs: &[Vec<Rung>],
    bits: Bits,
) -> Result<Manifest, ArchiveError> {
    m.version = FORMAT_VERSION_3;
    m.quantisation = Some(PER_TILE.into());
    m.bits = bits.count();
    m.planes.truncate(9);
    for p in &mut m.planes {
        p.scale = 1.0;
        p.bias = 0.0;
    }
    m.formula = LADDER_FORMULA.into();
    m.storage = None;
    let levels = rungs
        .iter()
        .enumerate()
        .map(|(level, tiles)| {
            let mut r = LevelRungs {
                level: level as u32,
                ..LevelRungs::default()
            };
            tiles.iter().for_each(|&t| r.add(t));
            r
        })
        .collect();
    m.model = Some(LadderModel {
        choice: choice.into(),
        basis: basis.name().into(),
        levels,
    });
    m.check().map_err(manifest::ManifestProblem::when_writing)?;
    Ok(m)
}

/// Writes a version-3 archive: `tile(level, geom)` gives the tile's rung
/// and its planes over the stored rectangle of `geom` (planar, the rung's
/// coefficients in MODEL.md §3's order), which must be the rung the
/// manifest counted (checked by count per level).
pub fn write_ladder(
    file: &mut std::fs::File,
    manifest: &Manifest,
    zstd_level: i32,
    tile: impl Fn(usize, &TileGeometry) -> Result<(Rung, Vec<f32>), String> + Sync,
) -> Result<WriteStats, ArchiveError> {
    manifest
        .check()
        .map_err(manifest::ManifestProblem::when_writing)?;
    if !manifest.is_ladder() {
        return Err(ArchiveError::BadInput(
            "a ladder writer needs a version-3 manifest".into(),
        ));
    }
    let bits = manifest.bit_depth()?;
    let counts: Vec<std::sync::Mutex<LevelRungs>> = manifest
        .levels
        .iter()
        .map(|_| std::sync::Mutex::new(LevelRungs::default()))
        .collect();
    let stats = write_tiles(
        file,
        manifest,
        |_| (),
        |level, _, geom| {
            let (rung, values) = tile(level, geom).map_err(tile::TileError::BadInput)?;
            counts[level].lock().expect("no tile writer panicked").add(rung);
            tile::encode_ladder_tile(rung, &values, geom, bits, zstd_level, &DEFAULT_FILTERS)
        },
    )?;
    let model = manifest.model.as_ref().expect("a checked version-3 manifest");
    for (want, got) in model.levels.iter().zip(counts) {
        let got = got.into_inner().expect("no tile writer panicked");
        if (want.ptm, want.lrgb, want.twolobe, want.rgb) != (got.ptm, got.lrgb, got.twolobe, got.rgb) {
            return Err(ArchiveError::BadInput(format!(
                "level {}: the tiles' rungs {got:?} differ from the manifest's {want:?}",
                want.level
            )));
        }
    }
    Ok(stats)
}

/// Reads and decodes one version-3 tile, checking its geometry against the
/// manifest's (a payload of another tile's shape is corrupt).
pub fn read_ladder_tile(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    x: u32,
    y: u32,
) -> Result<LadderTile, ArchiveError> {
    let payload = read_tile(index, src, level, x, y)?;
    decode_ladder_payload(index, &payload, level, x, y)
}

/// Decodes one version-3 payload of tile (level, x, y) of `index`.
pub fn decode_ladder_payload(
    index: &ArchiveIndex,
    payload: &[u8],
    level: u32,
    x: u32,
    y: u32,
) -> Result<LadderTile, ArchiveError> {
    let m = &index.manifest;
    if !m.is_ladder() {
        return Err(ArchiveError::Corrupt(format!(
            "a ladder tile read from a version-{} texture",
            m.version
        )));
    }
    let geom = super::tile_geometry(index, level, x, y)?;
    let t = tile::decode_ladder_tile(payload, m.max_tile_texels())
        .map_err(|e| ArchiveError::Corrupt(format!("tile {level}/{x}/{y}: {e}")))?;
    if (t.core_width, t.core_height, t.border) != (geom.core_width, geom.core_height, geom.border) {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y}: its header's geometry differs from the manifest's"
        )));
    }
    if t.bits.count() > m.bits {
        return Err(ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y}: {}-bit planes in a {}-bit texture",
            t.bits.count(),
            m.bits
        )));
    }
    Ok(t)
}
