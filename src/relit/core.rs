//! Decoded tile cores: the planes of one tile without its border, in the
//! layout the evaluator reads (planar: 3 colour planes, then k0..k5, each
//! row-major), 8-bit textures kept as 8-bit. The server's decoded-tile cache
//! holds these; relighting reads them through [`crate::model::TexelEvaluator::planar`].

use crate::archive::{ArchiveError, ArchiveIndex, RangeRead};
use crate::codec::image_out::to_u8_into;
use crate::codec::tile::{DecodedTile, Group, GroupSet, TileGeometry};
use crate::model::{Bits, Code, LightDir, PlaneQuant, Region, TexelEvaluator, ValueSpace, TERMS};

/// Planes of a core: 3 colour planes then 6 coefficient planes of
/// width × height codes each.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CorePlanes {
    U8(Vec<u8>),
    U16(Vec<u16>),
}

/// The decoded core of one tile.
#[derive(Clone, Debug, PartialEq)]
pub struct TileCore {
    /// Where the core lies in its level.
    pub region: Region,
    pub planes: CorePlanes,
    /// A version-2 tile's own quantisation (docs/FORMAT.md §7.5); None for
    /// version 1, where the manifest's applies.
    pub quant: Option<CoreQuant>,
}

/// The per-tile quantisation of a core's colour and coefficient planes,
/// constant and absent planes read as code 0 with scale 1 and bias −value
/// (docs/FORMAT.md §5.2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoreQuant {
    pub color: [PlaneQuant; 3],
    pub coef: [PlaneQuant; TERMS],
}

/// Planes of a core: colour then coefficients.
pub const CORE_PLANES: usize = 3 + TERMS;

impl TileCore {
    /// Bytes held (for cache budgets).
    pub fn bytes(&self) -> usize {
        match &self.planes {
            CorePlanes::U8(v) => v.len(),
            CorePlanes::U16(v) => v.len() * 2,
        }
    }

    /// The core of a decoded tile (both relight groups decoded) at `geom`.
    pub fn from_decoded(tile: &DecodedTile, geom: &TileGeometry) -> Option<TileCore> {
        let (color, coef) = (tile.color.as_deref()?, tile.coef.as_deref()?);
        let (cw, ch) = (geom.core_width as usize, geom.core_height as usize);
        let (sw, plane) = (tile.width as usize, tile.texels());
        let (bx, by) = (geom.border.left as usize, geom.border.top as usize);
        let n = cw * ch;
        // The core's rows of each plane, cropped and (8-bit) narrowed in one
        // pass straight into the core's buffer.
        let rows = |p: usize| {
            let src = if p < 3 {
                &color[p * plane..(p + 1) * plane]
            } else {
                &coef[(p - 3) * plane..(p - 2) * plane]
            };
            (0..ch).map(move |y| {
                let row = (y + by) * sw + bx;
                &src[row..row + cw]
            })
        };
        let quant = match (
            tile.quant[Group::Color.id() as usize],
            tile.quant[Group::Coef.id() as usize],
        ) {
            (Some(color), Some(coef)) => Some(CoreQuant {
                color: std::array::from_fn(|c| color.planes[c].as_quant()),
                coef: std::array::from_fn(|j| coef.planes[j].as_quant()),
            }),
            _ => None,
        };
        // version 2 groups may differ in depth: 8-bit only when both are
        let bits = match (tile.group_bits(Group::Color), tile.group_bits(Group::Coef)) {
            (Bits::B8, Bits::B8) => Bits::B8,
            _ => Bits::B16,
        };
        let planes = match bits {
            Bits::B8 => {
                let mut planes8 = Vec::with_capacity(n * CORE_PLANES);
                for p in 0..CORE_PLANES {
                    for row in rows(p) {
                        planes8.extend(row.iter().map(|&v| v as u8));
                    }
                }
                CorePlanes::U8(planes8)
            }
            Bits::B16 => {
                let mut planes16 = Vec::with_capacity(n * CORE_PLANES);
                for p in 0..CORE_PLANES {
                    for row in rows(p) {
                        planes16.extend_from_slice(row);
                    }
                }
                CorePlanes::U16(planes16)
            }
        };
        Some(TileCore {
            region: Region {
                x: geom.x,
                y: geom.y,
                w: geom.core_width,
                h: geom.core_height,
            },
            planes,
            quant,
        })
    }

    /// The evaluator for this core: `shared` (the texture's, once per light)
    /// for a version-1 tile, else one from the tile's own quantisation (once
    /// per light and tile, docs/FORMAT.md §7.5).
    pub fn evaluator(&self, shared: &TexelEvaluator, light: &LightDir, k: f32) -> TexelEvaluator {
        match &self.quant {
            None => *shared,
            Some(q) => TexelEvaluator::for_tile(&q.color, &q.coef, light, k),
        }
    }

    /// Relights the part `part` (texels of the level, inside this core) into
    /// `out`, the image of `target` (texels of the level, containing `part`).
    pub fn relight_into(&self, eval: &TexelEvaluator, part: Region, target: Region, out: &mut Output<'_>) {
        match &self.planes {
            CorePlanes::U8(p) => self.relight_planes(p, eval, part, target, out),
            CorePlanes::U16(p) => self.relight_planes(p, eval, part, target, out),
        }
    }

    fn relight_planes<T: Code>(
        &self,
        p: &[T],
        eval: &TexelEvaluator,
        part: Region,
        target: Region,
        out: &mut Output<'_>,
    ) {
        let n = self.region.texels();
        let cw = self.region.w as usize;
        let planes: [&[T]; CORE_PLANES] = std::array::from_fn(|i| &p[i * n..(i + 1) * n]);
        let (px, w) = ((part.x - self.region.x) as usize, part.w as usize);
        let mut scratch = Vec::new();
        for y in part.y..part.y + part.h {
            let row = (y - self.region.y) as usize * cw + px;
            let run = |i: usize| &planes[i][row..row + w];
            let color = [run(0), run(1), run(2)];
            let coef = std::array::from_fn(|j| run(3 + j));
            let dst = ((y - target.y) as usize * target.w as usize + (part.x - target.x) as usize) * 3;
            match out {
                Output::Values(values) => eval.planar(color, coef, &mut values[dst..dst + w * 3]),
                Output::Rgb8 { rgb, space } => {
                    // One row at a time through L1: the values never reach memory.
                    scratch.resize(w * 3, 0.0);
                    eval.planar(color, coef, &mut scratch);
                    to_u8_into(&scratch, *space, &mut rgb[dst..dst + w * 3]);
                }
            }
        }
    }
}

/// Where relit texels go: the values (a [`crate::model::RelitImage`]'s), or
/// the 8-bit samples an encoder takes ([`crate::codec::image_out::to_u8`] of
/// those values, produced row by row without a float image).
pub enum Output<'a> {
    Values(&'a mut [f32]),
    Rgb8 { rgb: &'a mut [u8], space: ValueSpace },
}

/// Decodes tile (level, x, y) of an archive's payload into its core, checking
/// that it is the tile the manifest says (bit depth and geometry).
pub fn decode_core(
    index: &ArchiveIndex,
    payload: &[u8],
    level: u32,
    x: u32,
    y: u32,
) -> Result<TileCore, ArchiveError> {
    // the one bit-depth and geometry check, shared with the archive's readers
    let (geom, decoded) = crate::archive::decode_checked(index, payload, level, x, y, GroupSet::RELIGHT)?;
    TileCore::from_decoded(&decoded, &geom).ok_or_else(|| {
        ArchiveError::Corrupt(format!(
            "tile {level}/{x}/{y} lacks its colour or coefficient planes"
        ))
    })
}

/// Reads and decodes the core of tile (level, x, y) from a range source.
pub fn read_core(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    level: u32,
    x: u32,
    y: u32,
) -> Result<TileCore, ArchiveError> {
    let payload = crate::archive::read_tile(index, src, level, x, y)?;
    decode_core(index, &payload, level, x, y)
}
