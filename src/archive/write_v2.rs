//! Writing a version-2 archive (docs/FORMAT.md §5.2): every tile quantised
//! on its own from the unquantised levels, so the writer needs no pass over
//! the whole texture for ranges, and a flat tile gets a narrow range. How a
//! tile's groups are quantised (depths, constant and dropped planes) is the
//! [`TileQuantiser`]'s choice.

use super::write::{bad, write_tiles};
use super::*;
use crate::codec::tile::{Group, GroupCodes, TileError};
use crate::model::{Bits, FloatMaps};

/// Chooses the codes of a tile's groups.
pub trait TileQuantiser: Sync {
    /// The codes of `group` for one tile of `level`: `values` holds the
    /// group's planes over the tile's stored rectangle, planar, `texels` each.
    fn quantise(
        &self,
        level: u32,
        group: Group,
        values: &[f32],
        texels: usize,
    ) -> Result<GroupCodes, TileError>;
}

/// Per-tile ranges at a fixed depth per group: a plane whose values are all
/// equal is stored as a constant (absent when 0), any other maps its tile's
/// [min, max] onto the full code range ([`GroupCodes::quantise`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TileRanges {
    pub color: Bits,
    pub coef: Bits,
    pub residual: Bits,
    pub normal: Bits,
}

impl TileRanges {
    /// Every group at `bits`.
    pub fn uniform(bits: Bits) -> TileRanges {
        TileRanges {
            color: bits,
            coef: bits,
            residual: bits,
            normal: bits,
        }
    }
}

impl TileQuantiser for TileRanges {
    fn quantise(
        &self,
        _level: u32,
        group: Group,
        values: &[f32],
        texels: usize,
    ) -> Result<GroupCodes, TileError> {
        let bits = match group {
            Group::Color => self.color,
            Group::Coef => self.coef,
            Group::Residual => self.residual,
            Group::Normal => self.normal,
        };
        GroupCodes::quantise(group, bits, values, texels)
    }
}

impl Manifest {
    /// This manifest as version 2 (per-tile quantisation, docs/FORMAT.md §3):
    /// `bits` the deepest depth a tile's group may use, the planes' scale and
    /// bias 1 and 0 (unused).
    pub fn into_per_tile(mut self, deepest: Bits) -> Manifest {
        self.version = FORMAT_VERSION_2;
        self.quantisation = Some(manifest::PER_TILE.into());
        self.bits = deepest.count();
        for p in &mut self.planes {
            p.scale = 1.0;
            p.bias = 0.0;
        }
        self
    }
}

/// The values of `group` over the stored rectangle of `geom`, planar.
fn gather_values(
    maps: &FloatMaps,
    residual: Option<&[f32]>,
    normals: Option<&CaptureNormals>,
    group: Group,
    geom: &TileGeometry,
) -> Vec<f32> {
    let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
    let (x0, y0) = geom.stored_origin();
    let (x0, y0, mw) = (x0 as usize, y0 as usize, maps.width as usize);
    let n = sw * sh;
    let mut out = vec![0f32; group.planes() * n];
    for y in 0..sh {
        for x in 0..sw {
            let t = (y0 + y) * mw + x0 + x;
            let at = y * sw + x;
            match group {
                Group::Color => (0..3).for_each(|c| out[c * n + at] = maps.color[t * 3 + c]),
                Group::Coef => (0..TERMS).for_each(|j| out[j * n + at] = maps.coef[t * TERMS + j]),
                Group::Residual => out[at] = residual.map_or(0.0, |r| r[t]),
                Group::Normal => {
                    if let Some(nm) = normals {
                        out[at] = nm.normals[t][0];
                        out[n + at] = nm.normals[t][1];
                        out[2 * n + at] = nm.confidence[t];
                    }
                }
            }
        }
    }
    out
}

/// Writes a version-2 archive to a seekable file: `levels[L]` the
/// unquantised maps of level L, `residual[L]` its residual map (all empty:
/// none stored), `normals[L]` its normals (empty: none stored), each tile's
/// groups quantised by `quantiser`. The manifest must be version 2
/// ([`Manifest::into_per_tile`]) and list the residual and normal planes
/// exactly when they are given.
pub fn write_per_tile(
    file: &mut std::fs::File,
    manifest: &Manifest,
    levels: &[FloatMaps],
    residual: &[Vec<f32>],
    normals: &[CaptureNormals],
    opts: &WriteOptions,
    quantiser: &dyn TileQuantiser,
) -> Result<WriteStats, ArchiveError> {
    manifest
        .check()
        .map_err(manifest::ManifestProblem::when_writing)?;
    if !manifest.per_tile_quantisation() {
        return Err(bad("a per-tile writer needs a version-2 manifest"));
    }
    if opts.tile_size != manifest.tile_size || opts.border != manifest.border {
        return Err(bad("the options' tile size or border differ from the manifest's"));
    }
    let deepest = manifest.bit_depth()?;
    if levels.len() != manifest.levels.len() {
        return Err(bad(format!(
            "{} levels given, the manifest lists {}",
            levels.len(),
            manifest.levels.len()
        )));
    }
    let with_residual = residual.iter().any(|r| !r.is_empty());
    if with_residual != manifest.residual_quant().is_some() || normals.is_empty() == manifest.has_normals() {
        return Err(bad(
            "the residual and normal maps given differ from the manifest's planes",
        ));
    }
    for (l, (maps, info)) in levels.iter().zip(&manifest.levels).enumerate() {
        let n = maps.texels();
        let sized = (maps.width, maps.height) == (info.width, info.height)
            && maps.color.len() == n * 3
            && maps.coef.len() == n * TERMS
            && (!with_residual || residual.get(l).is_some_and(|r| r.len() == n))
            && (normals.is_empty()
                || normals
                    .get(l)
                    .is_some_and(|v| v.normals.len() == n && v.confidence.len() == n));
        if !sized {
            return Err(bad(format!(
                "level {l}'s maps do not match its {}×{} size",
                info.width, info.height
            )));
        }
    }
    let mut groups = vec![Group::Color, Group::Coef];
    if with_residual {
        groups.push(Group::Residual);
    }
    if !normals.is_empty() {
        groups.push(Group::Normal);
    }
    write_tiles(
        file,
        manifest,
        |_| (),
        |level, _, geom| {
            let texels = geom.stored_width() as usize * geom.stored_height() as usize;
            let mut codes = Vec::with_capacity(groups.len());
            for &group in &groups {
                let values = gather_values(
                    &levels[level],
                    residual.get(level).map(Vec::as_slice),
                    normals.get(level),
                    group,
                    geom,
                );
                let c = quantiser.quantise(level as u32, group, &values, texels)?;
                if c.group != group || c.bits.count() > deepest.count() {
                    return Err(TileError::BadInput(format!(
                        "the quantiser gave {} codes at {} bits for the {} group (at most {})",
                        c.group.name(),
                        c.bits.count(),
                        group.name(),
                        deepest.count()
                    )));
                }
                codes.push(c);
            }
            tile::encode_tile_v2(&codes, geom, opts.zstd_level, &tile::Filter::ALL)
        },
    )
}
