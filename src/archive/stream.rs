//! Writing a version-2 archive (docs/FORMAT.md §5.2) as the rows of level 0
//! arrive, a band at a time, so that nothing image-sized is ever held: the
//! writer keeps a rolling window of rows per level, cuts a row of tiles as
//! soon as its rows (core and border) are in, quantises each tile on its own
//! with a [`TileQuantiser`] and compresses it, keeping only the payload; pairs
//! of rows of a level are reduced into a row of the level above with the
//! pyramid's own kernels ([`pyramid::reduce_maps`], [`pyramid::reduce_residual`],
//! and the normals' sums as [`crate::model::fit::normal_mips`] adds them), so
//! every value is the same to the bit as `pyramid::build`'s and the archive
//! the same to the byte as [`super::write_per_tile`]'s of the whole pyramid.
//! [`StreamWriter::finish`] then writes the archive once from the payloads.
//!
//! Memory: per level, about `tile_size + 2·border` rows plus the band being
//! added (the levels above 0 together about as many again), and the
//! compressed payloads.

use std::sync::Mutex;

use super::write::bad;
use super::write_v2::{write_encoded, EncodedTile};
use super::*;
use crate::codec::tile::{Group, TileError};
use crate::model::budget::Metric;
use crate::model::{Bits, FloatMaps};
use crate::pyramid::{self, MipFilter};

/// Rows of a level handed to it, from the caller (level 0) or reduced from
/// the level below, kept as they came: a level's window is a queue of
/// chunks, so adding rows never moves the rows already held, and rows are
/// freed a chunk at a time.
struct Chunk {
    /// The chunk's first row in its level.
    y0: u32,
    rows: u32,
    color: Vec<f32>,
    coef: Vec<f32>,
    residual: Vec<f32>,
    normals: Vec<[f32; 3]>,
    conf: Vec<f32>,
    /// Per texel Σn (3), Σconfidence and the level-0 texels summed (levels
    /// above 0 only, with normals): what the next level's normals are made of.
    sums: Vec<[f64; 5]>,
}

impl Chunk {
    fn end(&self) -> u32 {
        self.y0 + self.rows
    }
}

/// The rows of a level held in memory, in order.
#[derive(Default)]
struct Window {
    chunks: std::collections::VecDeque<Chunk>,
}

impl Window {
    /// The chunk holding row `y` (which must be held) and the row's first
    /// texel in it.
    fn row(&self, y: u32, width: usize) -> (&Chunk, usize) {
        let c = self.chunks.iter().find(|c| y < c.end()).expect("the row is held");
        (c, (y - c.y0) as usize * width)
    }
}

/// One level of the pyramid being streamed.
struct Level {
    width: u32,
    height: u32,
    tiles_x: u32,
    tiles_y: u32,
    rows: Window,
    /// The next row of tiles to cut.
    next_tile_row: u32,
    /// Rows added so far.
    have: u32,
    /// Rows already reduced into the level above (always even until the last).
    reduced: u32,
    /// The compressed tiles and their added errors, row by row; taken by
    /// [`StreamWriter::finish`].
    payloads: Vec<Mutex<EncodedTile>>,
}

/// A version-2 archive written from level 0's rows as they arrive (module docs).
pub struct StreamWriter<'q> {
    tile_size: u32,
    border: u32,
    zstd_level: i32,
    filter: MipFilter,
    residual: bool,
    normals: bool,
    deepest: Bits,
    quantiser: &'q dyn TileQuantiser,
    metric: Metric,
    levels: Vec<Level>,
}

impl<'q> StreamWriter<'q> {
    /// A writer of a `width × height` texture with `opts`' tiles, mips by
    /// `filter`, the residual and normal groups when asked for, and every
    /// tile's groups quantised by `quantiser` at most `deepest` bits deep.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        width: u32,
        height: u32,
        opts: &WriteOptions,
        filter: MipFilter,
        residual: bool,
        normals: bool,
        deepest: Bits,
        quantiser: &'q dyn TileQuantiser,
    ) -> Result<StreamWriter<'q>, ArchiveError> {
        if width == 0 || height == 0 || width > manifest::MAX_SIDE || height > manifest::MAX_SIDE {
            return Err(bad(format!(
                "texture size {width}×{height} (each side must be 1 to 2^31)"
            )));
        }
        if opts.tile_size == 0 || opts.tile_size > tile::MAX_TILE_SIZE || opts.border > tile::MAX_BORDER {
            return Err(bad(format!(
                "tiles of {} with border {} (tiles of 1 to {}, borders of at most {})",
                opts.tile_size,
                opts.border,
                tile::MAX_TILE_SIZE,
                tile::MAX_BORDER
            )));
        }
        if !zstd::compression_level_range().contains(&opts.zstd_level) {
            return Err(bad(format!("zstd level {}", opts.zstd_level)));
        }
        let levels = pyramid::levels(width, height)
            .map(|l| {
                let tiles_x = tile::tiles_across(l.width, opts.tile_size);
                let tiles_y = tile::tiles_across(l.height, opts.tile_size);
                Level {
                    width: l.width,
                    height: l.height,
                    tiles_x,
                    tiles_y,
                    rows: Window::default(),
                    next_tile_row: 0,
                    have: 0,
                    reduced: 0,
                    payloads: (0..tiles_x as usize * tiles_y as usize)
                        .map(|_| Mutex::new(EncodedTile::default()))
                        .collect(),
                }
            })
            .collect();
        Ok(StreamWriter {
            tile_size: opts.tile_size,
            border: opts.border,
            zstd_level: opts.zstd_level,
            filter,
            residual,
            normals,
            deepest,
            quantiser,
            metric: Metric::new(),
            levels,
        })
    }

    /// Whether the normal group is stored.
    pub fn stores_normals(&self) -> bool {
        self.normals
    }

    /// Rows of level 0 added so far.
    pub fn rows_done(&self) -> u32 {
        self.levels[0].have
    }

    /// Adds the next rows of level 0: `maps` (the texture's width, any number
    /// of rows), their residual (one per texel; empty when the writer stores
    /// none) and normals (when it stores them). Cuts the tiles and reduces the
    /// rows they complete, calling `phase("write")` after cutting and
    /// `phase("pyramid")` after reducing: how a caller times them.
    pub fn push_rows(
        &mut self,
        maps: &FloatMaps,
        residual: &[f32],
        normals: Option<&CaptureNormals>,
        phase: &mut dyn FnMut(&'static str),
    ) -> Result<(), ArchiveError> {
        self.push_owned(maps.clone(), residual.to_vec(), normals.cloned(), phase)
    }

    /// As [`StreamWriter::push_rows`], taking the rows by value (no copy).
    pub fn push_owned(
        &mut self,
        maps: FloatMaps,
        residual: Vec<f32>,
        normals: Option<CaptureNormals>,
        phase: &mut dyn FnMut(&'static str),
    ) -> Result<(), ArchiveError> {
        let level0 = &self.levels[0];
        let n = maps.texels();
        let rows = maps.height;
        if maps.width != level0.width || rows == 0 || level0.have + rows > level0.height {
            return Err(bad(format!(
                "{}×{} rows after {} of a {}×{} texture",
                maps.width, rows, level0.have, level0.width, level0.height
            )));
        }
        if maps.color.len() != n * 3 || maps.coef.len() != n * TERMS {
            return Err(bad(format!(
                "rows of {n} texels with {} colour and {} coefficient values",
                maps.color.len(),
                maps.coef.len()
            )));
        }
        if (self.residual && residual.len() != n) || (!self.residual && !residual.is_empty()) {
            return Err(bad(format!(
                "{} residual values for {n} texels (the writer {} a residual)",
                residual.len(),
                if self.residual { "stores" } else { "stores no" }
            )));
        }
        let (nv, cv) = match (self.normals, normals) {
            (true, Some(m)) if m.normals.len() == n && m.confidence.len() == n => (m.normals, m.confidence),
            (false, None) => (Vec::new(), Vec::new()),
            _ => {
                return Err(bad(format!(
                    "the rows' normals do not match {n} texels of a writer {} normals",
                    if self.normals { "with" } else { "without" }
                )))
            }
        };
        let chunk = Chunk {
            y0: level0.have,
            rows,
            color: maps.color,
            coef: maps.coef,
            residual,
            normals: nv,
            conf: cv,
            sums: Vec::new(),
        };
        self.add(0, chunk, phase)
    }

    fn add(
        &mut self,
        l: usize,
        chunk: Chunk,
        phase: &mut dyn FnMut(&'static str),
    ) -> Result<(), ArchiveError> {
        let lv = &mut self.levels[l];
        lv.have += chunk.rows;
        lv.rows.chunks.push_back(chunk);
        self.cut_ready(l)?;
        phase("write");
        if l + 1 < self.levels.len() {
            if let Some(parent) = self.reduce_ready(l) {
                phase("pyramid");
                self.add(l + 1, parent, phase)?;
            }
        }
        self.trim(l);
        Ok(())
    }

    /// Cuts, quantises and compresses every row of tiles of level `l` whose
    /// stored rows are all in.
    fn cut_ready(&mut self, l: usize) -> Result<(), ArchiveError> {
        let lv = &self.levels[l];
        let mut ty = lv.next_tile_row;
        while ty < lv.tiles_y {
            let geom = self.geometry(lv, 0, ty);
            let (_, oy) = geom.stored_origin();
            if oy + geom.stored_height() > lv.have {
                break;
            }
            (0..lv.tiles_x).into_par_iter().try_for_each(|tx| {
                let geom = self.geometry(lv, tx, ty);
                let payload = self
                    .encode(l as u32, lv, &geom)
                    .map_err(|e| bad(format!("tile {l}/{tx}/{ty}: {e}")))?;
                *lv.payloads[(ty * lv.tiles_x + tx) as usize]
                    .lock()
                    .expect("no tile encoder panicked") = payload;
                Ok::<(), ArchiveError>(())
            })?;
            ty += 1;
        }
        self.levels[l].next_tile_row = ty;
        Ok(())
    }

    fn geometry(&self, lv: &Level, tx: u32, ty: u32) -> TileGeometry {
        TileGeometry::for_tile(lv.width, lv.height, self.tile_size, self.border, tx, ty)
            .expect("tile inside the grid")
    }

    /// One tile's groups, gathered from the window as `write_per_tile`
    /// gathers them from the whole level, quantised and encoded.
    fn encode(&self, level: u32, lv: &Level, geom: &TileGeometry) -> Result<EncodedTile, TileError> {
        let (sw, sh) = (geom.stored_width() as usize, geom.stored_height() as usize);
        let (x0, y0) = geom.stored_origin();
        let (x0, mw) = (x0 as usize, lv.width as usize);
        let n = sw * sh;
        let mut groups = vec![Group::Color, Group::Coef];
        if self.residual {
            groups.push(Group::Residual);
        }
        if self.normals {
            groups.push(Group::Normal);
        }
        let mut gathered = Vec::with_capacity(groups.len());
        for &group in &groups {
            let mut values = vec![0f32; group.planes() * n];
            for y in 0..sh {
                let (c, row) = lv.rows.row(y0 + y as u32, mw);
                for x in 0..sw {
                    let t = row + x0 + x;
                    let at = y * sw + x;
                    match group {
                        Group::Color => (0..3).for_each(|k| values[k * n + at] = c.color[t * 3 + k]),
                        Group::Coef => (0..TERMS).for_each(|j| values[j * n + at] = c.coef[t * TERMS + j]),
                        Group::Residual => values[at] = c.residual[t],
                        Group::Normal => {
                            values[at] = c.normals[t][0];
                            values[n + at] = c.normals[t][1];
                            values[2 * n + at] = c.conf[t];
                        }
                    }
                }
            }
            gathered.push((group, values));
        }
        let tile = TileValues {
            level,
            geom,
            groups: &gathered,
        };
        super::write_v2::encode_tile(&self.metric, self.quantiser, &tile, self.deepest, self.zstd_level)
    }

    /// Reduces the rows of level `l` not yet reduced, in pairs (all of them
    /// once the level is complete): the next rows of level `l + 1`.
    fn reduce_ready(&mut self, l: usize) -> Option<Chunk> {
        let lv = &mut self.levels[l];
        let have = lv.have;
        let end = if have == lv.height { have } else { have & !1 };
        if end <= lv.reduced {
            return None;
        }
        let w = lv.width as usize;
        let rows = end - lv.reduced;
        let texels = rows as usize * w;
        let mut child = FloatMaps {
            width: lv.width,
            height: rows,
            color: Vec::with_capacity(texels * 3),
            coef: Vec::with_capacity(texels * TERMS),
        };
        let mut residual = Vec::with_capacity(if self.residual { texels } else { 0 });
        // per texel Σn, Σconfidence and count: of the values at level 0, the
        // kept sums above (normal_mips carries the sums up, not the means)
        let mut sums: Vec<[f64; 5]> = Vec::with_capacity(if self.normals { texels } else { 0 });
        for y in lv.reduced..end {
            let (c, t) = lv.rows.row(y, w);
            child.color.extend_from_slice(&c.color[t * 3..(t + w) * 3]);
            child.coef.extend_from_slice(&c.coef[t * TERMS..(t + w) * TERMS]);
            if self.residual {
                residual.extend_from_slice(&c.residual[t..t + w]);
            }
            if self.normals {
                if l == 0 {
                    sums.extend(
                        c.normals[t..t + w]
                            .iter()
                            .zip(&c.conf[t..t + w])
                            .map(|(nv, &cf)| [nv[0] as f64, nv[1] as f64, nv[2] as f64, cf as f64, 1.0]),
                    );
                } else {
                    sums.extend_from_slice(&c.sums[t..t + w]);
                }
            }
        }
        // the sums are needed for this reduction only: a level's rows are
        // reduced as soon as they pair up, so they are not kept for the tiles
        for c in lv.rows.chunks.iter_mut().filter(|c| c.end() <= end) {
            c.sums = Vec::new();
        }
        let parent = pyramid::reduce_maps(&child, self.filter);
        drop(child);
        let residual = if self.residual {
            pyramid::reduce_residual(&residual, lv.width, rows)
        } else {
            Vec::new()
        };
        let (pw, prow) = (w.div_ceil(2), rows.div_ceil(2) as usize);
        let (mut normals, mut conf, mut parent_sums) = (Vec::new(), Vec::new(), Vec::new());
        if self.normals {
            // the order normal_mips adds the children in: row by row, left to right
            parent_sums = vec![[0f64; 5]; pw * prow];
            for y in 0..rows as usize {
                for x in 0..w {
                    let s = &sums[y * w + x];
                    let p = &mut parent_sums[(y / 2) * pw + x / 2];
                    for k in 0..5 {
                        p[k] += s[k];
                    }
                }
            }
            normals.reserve(parent_sums.len());
            conf.reserve(parent_sums.len());
            for p in &parent_sums {
                let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                normals.push(if len > 1e-12 {
                    [(p[0] / len) as f32, (p[1] / len) as f32, (p[2] / len) as f32]
                } else {
                    [0.0, 0.0, 1.0]
                });
                conf.push((p[3] / p[4]) as f32);
            }
        }
        let y0 = lv.reduced / 2;
        lv.reduced = end;
        Some(Chunk {
            y0,
            rows: parent.height,
            color: parent.color,
            coef: parent.coef,
            residual,
            normals,
            conf,
            sums: parent_sums,
        })
    }

    /// Drops the chunks of level `l` that no tile still to cut and no
    /// reduction still to run needs.
    fn trim(&mut self, l: usize) {
        let top = l + 1 == self.levels.len();
        let lv = &self.levels[l];
        let for_tiles = if lv.next_tile_row < lv.tiles_y {
            self.geometry(lv, 0, lv.next_tile_row).stored_origin().1
        } else {
            lv.have
        };
        let for_reduce = if top { lv.have } else { lv.reduced };
        let keep_from = for_tiles.min(for_reduce);
        let chunks = &mut self.levels[l].rows.chunks;
        while chunks.front().is_some_and(|c| c.end() <= keep_from) {
            chunks.pop_front();
        }
    }

    /// Writes the archive to a seekable file once every row was added:
    /// `manifest` must be the version-2 manifest of this texture
    /// ([`Manifest::into_per_tile`]) with exactly the groups written; the
    /// archive's manifest is it with the tiles' storage summary
    /// ([`StreamWriter::finish_report`]).
    pub fn finish(self, file: &mut std::fs::File, manifest: &Manifest) -> Result<WriteStats, ArchiveError> {
        self.finish_report(file, manifest).map(|(_, stats, _)| stats)
    }

    /// As [`StreamWriter::finish`]: the manifest written (`manifest` with
    /// the storage summary, docs/FORMAT.md §5.5), what was stored and the
    /// storage report, as [`super::write_per_tile_report`] gives them.
    pub fn finish_report(
        self,
        file: &mut std::fs::File,
        manifest: &Manifest,
    ) -> Result<(Manifest, WriteStats, StorageReport), ArchiveError> {
        manifest
            .check()
            .map_err(manifest::ManifestProblem::when_writing)?;
        if !manifest.per_tile_quantisation() {
            return Err(bad("a per-tile writer needs a version-2 manifest"));
        }
        if (manifest.tile_size, manifest.border) != (self.tile_size, self.border) {
            return Err(bad("the manifest's tile size or border differ from the writer's"));
        }
        if manifest.bit_depth()? != self.deepest {
            return Err(bad("the manifest's depth differs from the writer's"));
        }
        let sized = manifest.levels.len() == self.levels.len()
            && manifest.levels.iter().zip(&self.levels).all(|(i, l)| {
                (i.width, i.height, i.tiles_x, i.tiles_y) == (l.width, l.height, l.tiles_x, l.tiles_y)
            });
        if !sized {
            return Err(bad("the manifest's levels differ from the writer's"));
        }
        if manifest.residual_quant().is_some() != self.residual || manifest.has_normals() != self.normals {
            return Err(bad(
                "the manifest's residual and normal planes differ from the writer's",
            ));
        }
        if let Some((l, lv)) = self
            .levels
            .iter()
            .enumerate()
            .find(|(_, lv)| lv.next_tile_row < lv.tiles_y)
        {
            return Err(bad(format!(
                "level {l} has {} of its {} rows: the texture is not complete",
                lv.have, lv.height
            )));
        }
        let tiles = self.levels.into_iter().map(|lv| lv.payloads).collect();
        write_encoded(file, manifest, tiles, self.quantiser)
    }
}
