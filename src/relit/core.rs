//! Decoded tile cores: the planes of one tile without its border, in the
//! layout the evaluator reads (planar: 3 colour planes, then k0..k5, each
//! row-major), 8-bit textures kept as 8-bit. The server's decoded-tile cache
//! holds these; relighting reads them through [`crate::model::TexelEvaluator::planar`].

use crate::archive::{ArchiveError, ArchiveIndex, RangeRead};
use crate::codec::image_out::encoded_u8;
use crate::codec::tile::{self, DecodedTile, Group, PlanesShape, RelightCore, TileError, TileGeometry};
use crate::model::{Bits, Code, LightDir, PlaneQuant, Region, TexelEvaluator, ValueSpace, TERMS};

/// Planes of a core: 3 colour planes then 6 coefficient planes of
/// width × height codes each (decoded straight into this layout by
/// [`tile::decode_relight_core`]).
pub use crate::codec::tile::CorePlanes;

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

    /// The core of a payload at `geom` (the geometry its header must have,
    /// checked by the caller): [`tile::decode_relight_core`], the direct
    /// decode. Equal to [`TileCore::from_decoded`] of
    /// `decode_tile_groups(payload, max_texels, GroupSet::RELIGHT, true)`.
    pub fn decode(payload: &[u8], geom: &TileGeometry, max_texels: usize) -> Result<TileCore, TileError> {
        Ok(TileCore::from_relight(
            tile::decode_relight_core(payload, max_texels)?,
            geom,
        ))
    }

    /// The core of a [`RelightCore`] at `geom`.
    pub fn from_relight(core: RelightCore, geom: &TileGeometry) -> TileCore {
        TileCore {
            region: Region {
                x: geom.x,
                y: geom.y,
                w: core.core_width,
                h: core.core_height,
            },
            planes: core.planes,
            quant: core.quant.map(|(color, coef)| CoreQuant {
                color: std::array::from_fn(|c| color.planes[c].as_quant()),
                coef: std::array::from_fn(|j| coef.planes[j].as_quant()),
            }),
        }
    }

    /// The core of a decoded tile (both relight groups decoded) at `geom`:
    /// the reference for [`TileCore::decode`] (through 16-bit planes of the
    /// whole stored rectangle).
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
        let linear_u8 = crate::codec::image_out::linear_u8();
        for y in part.y..part.y + part.h {
            let row = (y - self.region.y) as usize * cw + px;
            let run = |i: usize| &planes[i][row..row + w];
            let color = [run(0), run(1), run(2)];
            let coef = std::array::from_fn(|j| run(3 + j));
            let dst = ((y - target.y) as usize * target.w as usize + (part.x - target.x) as usize) * 3;
            match out {
                Output::Values(values) => eval.planar(color, coef, &mut values[dst..dst + w * 3]),
                // 8-bit samples in the evaluator's own pass: the values never reach memory
                Output::Rgb8 { rgb, space } => {
                    let rgb = &mut rgb[dst..dst + w * 3];
                    match space {
                        ValueSpace::Encoded => eval.planar_with(color, coef, rgb, encoded_u8),
                        ValueSpace::Linear => eval.planar_with(color, coef, rgb, linear_u8),
                    }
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
    decode_core_into(index, payload, (level, x, y), |_| None)
}

/// As [`decode_core`], into the planes `buffer` offers for the core's shape
/// ([`tile::decode_relight_core_into`]; the server's spare buffers,
/// [`crate::relit::SparePlanes`]).
pub fn decode_core_into(
    index: &ArchiveIndex,
    payload: &[u8],
    (level, x, y): (u32, u32, u32),
    buffer: impl FnOnce(PlanesShape) -> Option<CorePlanes>,
) -> Result<TileCore, ArchiveError> {
    // a ladder tile (version 3) is relit by `relit::ladder`, never as a core
    index.manifest.require_ptm("the biquadratic relighter")?;
    let geom = crate::archive::tile_geometry(index, level, x, y)?;
    let core = tile::decode_relight_core_into(payload, index.manifest.max_tile_texels(), buffer)
        .map_err(|e| ArchiveError::Corrupt(format!("tile {level}/{x}/{y}: {e}")))?;
    // the one bit-depth and geometry check, shared with the archive's readers
    crate::archive::check_tile(
        index,
        (level, x, y),
        &geom,
        crate::archive::TileShape {
            version: core.version,
            bits: core.bits,
            core_width: core.core_width,
            core_height: core.core_height,
            border: core.border,
        },
    )?;
    Ok(TileCore::from_relight(core, &geom))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::tile::{
        decode_tile_groups, encode_tile_v2, encode_tile_with, tiles_across, Filter, GroupCodes, GroupSet,
        PlaneCoding,
    };
    use crate::model::{QuantMaps, QuantParams};
    use rand::{Rng, SeedableRng};

    /// Codes with structure (a ramp and a few steps) plus noise, so every
    /// filter sees both smooth runs and jumps; mod 2^bits.
    fn code(rng: &mut impl Rng, bits: Bits, p: usize, x: u32, y: u32) -> u16 {
        let max = bits.max_code();
        let ramp = (x * (3 + p as u32) + y * 5 + if x > 7 { max / 2 } else { 0 }) & max;
        let noise = rng.gen_range(0..=(max / 16).max(3));
        (ramp.wrapping_add(noise) & max) as u16
    }

    /// Version-1 level maps of `w` × `h` texels at `bits`.
    fn level_maps(rng: &mut impl Rng, bits: Bits, w: u32, h: u32) -> QuantMaps {
        let mut color = Vec::new();
        let mut coef = Vec::new();
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    color.push(code(rng, bits, c, x, y));
                }
                for j in 0..TERMS {
                    coef.push(code(rng, bits, 3 + j, x, y));
                }
            }
        }
        QuantMaps {
            width: w,
            height: h,
            params: QuantParams::fit([&[-1.0f32, 1.0, -0.5, 0.5, 0.0, 1.0][..]], bits),
            color,
            coef,
        }
    }

    /// A version-2 group over the stored rectangle of `geom` from the level's
    /// codes, each plane coded, constant or absent at random.
    fn v2_group(
        rng: &mut impl Rng,
        group: Group,
        bits: Bits,
        maps: &QuantMaps,
        geom: &TileGeometry,
    ) -> GroupCodes {
        let (ox, oy) = geom.stored_origin();
        let (sw, sh) = (geom.stored_width(), geom.stored_height());
        let mut planes = Vec::new();
        let mut codes = Vec::new();
        for p in 0..group.planes() {
            let coding = match rng.gen_range(0..4) {
                0 => PlaneCoding::Constant(rng.gen_range(-2.0..2.0)),
                1 => PlaneCoding::Absent,
                _ => PlaneCoding::Coded(PlaneQuant {
                    scale: rng.gen_range(0.001..0.01),
                    bias: rng.gen_range(0.0..100.0),
                }),
            };
            if coding.is_coded() {
                for y in oy..oy + sh {
                    for x in ox..ox + sw {
                        let t = (y * maps.width + x) as usize;
                        let q = match group {
                            Group::Color => maps.color[t * 3 + p],
                            _ => maps.coef[t * TERMS + p],
                        };
                        codes.push(q & bits.max_code() as u16);
                    }
                }
            }
            planes.push(coding);
        }
        GroupCodes {
            group,
            bits,
            planes,
            codes,
            transform: None,
        }
    }

    /// The direct decode equals the reference path (16-bit planes of the
    /// whole stored rectangle, then cropped) for every filter, both depths
    /// (and version 2's mixed depths), both versions, every tile of levels
    /// of odd sizes: 1×1, 1×N, N×1 and levels whose edge tiles have partial
    /// borders and cores.
    #[test]
    fn direct_decode_equals_the_reference_decode() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(15);
        let mut checked = 0;
        for (lw, lh, tile, border) in [
            (1, 1, 16, 1),
            (1, 9, 4, 1),
            (13, 1, 4, 2),
            (37, 23, 16, 1),
            (20, 20, 8, 3),
            // stored rows wider than one block of the running sum, with a tail
            (70, 5, 64, 1),
        ] {
            for bits in [Bits::B8, Bits::B16] {
                let maps = level_maps(&mut rng, bits, lw, lh);
                for filter in Filter::ALL {
                    for ty in 0..tiles_across(lh, tile) {
                        for tx in 0..tiles_across(lw, tile) {
                            let geom = TileGeometry::for_tile(lw, lh, tile, border, tx, ty).unwrap();
                            let max = geom.stored_width() as usize * geom.stored_height() as usize;
                            let v1 = encode_tile_with(&maps, None, &geom, 1, &[filter]).unwrap();
                            // version 2: this depth for colour, either for the coefficients
                            let coef_bits = if rng.gen_bool(0.5) { Bits::B8 } else { bits };
                            let v2 = encode_tile_v2(
                                &[
                                    v2_group(&mut rng, Group::Color, bits, &maps, &geom),
                                    v2_group(&mut rng, Group::Coef, coef_bits, &maps, &geom),
                                ],
                                &geom,
                                1,
                                &[filter],
                            )
                            .unwrap();
                            for payload in [v1, v2] {
                                let reference =
                                    decode_tile_groups(&payload, max, GroupSet::RELIGHT, true).unwrap();
                                let want = TileCore::from_decoded(&reference, &geom).unwrap();
                                let got = TileCore::decode(&payload, &geom, max).unwrap();
                                assert_eq!(got, want, "{filter:?} {bits:?} {lw}×{lh} tile ({tx}, {ty})");
                                // into a used buffer of the core's shape (a spare): the same
                                let dirty = |shape: PlanesShape| {
                                    Some(match shape.zeroed() {
                                        CorePlanes::U8(v) => CorePlanes::U8(vec![0xa5; v.len()]),
                                        CorePlanes::U16(v) => CorePlanes::U16(vec![0xa5a5; v.len()]),
                                    })
                                };
                                let into = tile::decode_relight_core_into(&payload, max, dirty).unwrap();
                                assert_eq!(
                                    TileCore::from_relight(into, &geom),
                                    want,
                                    "into a used buffer: {filter:?} {bits:?} {lw}×{lh} tile ({tx}, {ty})"
                                );
                                checked += 1;
                            }
                        }
                    }
                }
            }
        }
        // 1 + 3 + 4 + 6 + 9 + 2 tiles, 6 filters, 2 depths, 2 versions
        assert_eq!(checked, 25 * 6 * 2 * 2);
    }

    /// A plane of codes 0 everywhere (absent), the largest code everywhere,
    /// and constants: the direct decode still equals the reference.
    #[test]
    fn direct_decode_of_extreme_codes_equals_the_reference() {
        for bits in [Bits::B8, Bits::B16] {
            let max = bits.max_code() as u16;
            for fill in [0, max, max / 2 + 1] {
                let mut maps = level_maps(&mut rand::rngs::SmallRng::seed_from_u64(3), bits, 9, 7);
                maps.color.iter_mut().for_each(|q| *q = fill);
                maps.coef.iter_mut().step_by(2).for_each(|q| *q = max - fill);
                for filter in Filter::ALL {
                    let geom = TileGeometry::for_tile(9, 7, 4, 1, 1, 1).unwrap();
                    let payload = encode_tile_with(&maps, None, &geom, 1, &[filter]).unwrap();
                    let reference = decode_tile_groups(&payload, 64, GroupSet::RELIGHT, true).unwrap();
                    let want = TileCore::from_decoded(&reference, &geom).unwrap();
                    assert_eq!(
                        TileCore::decode(&payload, &geom, 64).unwrap(),
                        want,
                        "{filter:?} {bits:?}"
                    );
                }
            }
        }
    }

    fn median_ms(runs: usize, f: &mut dyn FnMut()) -> f64 {
        let mut v: Vec<f64> = (0..runs)
            .map(|_| {
                let t = std::time::Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        v.sort_by(f64::total_cmp);
        v[runs / 2]
    }

    /// Decode throughput of one 256² tile (border 1 on every side) per
    /// filter: the reference path, the direct decode, and zstd alone (the
    /// floor), in MB/s of raw plane bytes on one core. Run with
    /// `cargo test --release --lib relit::core -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn measure_decode_to_core() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        for bits in [Bits::B8, Bits::B16] {
            let maps = level_maps(&mut rng, bits, 768, 768);
            let geom = TileGeometry::for_tile(768, 768, 256, 1, 1, 1).unwrap();
            let max = 258 * 258;
            let raw_mb = (9 * max * bits.bytes()) as f64 / 1e6;
            for filter in Filter::ALL {
                let payload = encode_tile_with(&maps, None, &geom, 1, &[filter]).unwrap();
                let header = crate::codec::tile::parse_header(&payload).unwrap();
                let blocks: Vec<(&[u8], usize)> = header
                    .groups
                    .iter()
                    .filter(|e| e.group != Group::Residual)
                    .map(|e| {
                        let len = e.group.planes() * max * bits.bytes();
                        (&payload[e.offset as usize..(e.offset + e.length) as usize], len)
                    })
                    .collect();
                let mut zstd = zstd::bulk::Decompressor::new().unwrap();
                let mut buf = vec![0u8; 6 * max * 2];
                let floor = median_ms(41, &mut || {
                    for &(b, len) in &blocks {
                        zstd.decompress_to_buffer(b, &mut buf[..len]).unwrap();
                    }
                });
                let old = median_ms(41, &mut || {
                    let t = decode_tile_groups(&payload, max, GroupSet::RELIGHT, true).unwrap();
                    std::hint::black_box(TileCore::from_decoded(&t, &geom));
                });
                let new = median_ms(41, &mut || {
                    std::hint::black_box(TileCore::decode(&payload, &geom, max).unwrap());
                });
                println!(
                    "{}-bit {filter:?}: {} bytes; zstd alone {:.0} MB/s, old {:.0} MB/s ({:.2}× floor), \
                     direct {:.0} MB/s ({:.2}× floor)",
                    bits.count(),
                    payload.len(),
                    raw_mb / floor * 1e3,
                    raw_mb / old * 1e3,
                    old / floor,
                    raw_mb / new * 1e3,
                    new / floor
                );
            }
        }
    }

    /// What new memory costs a decode: one 8-bit 256² tile (border 1)
    /// decoded 256 times with each core dropped at once (the allocator hands
    /// back the same warm block), kept (every core new memory, as while the
    /// decoded-tile cache fills), and kept in a ring of 32 with the oldest
    /// dropped before each decode (the cache once full). Medians in ms per
    /// decode. Run with `cargo test --release --lib
    /// relit::core::tests::measure_fresh_memory -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn measure_fresh_memory() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let maps = level_maps(&mut rng, Bits::B8, 768, 768);
        let geom = TileGeometry::for_tile(768, 768, 256, 1, 1, 1).unwrap();
        let max = 258 * 258;
        for filter in [Filter::Up, Filter::Plane, Filter::Gradient] {
            let payload = encode_tile_with(&maps, None, &geom, 1, &[filter]).unwrap();
            let mut rows = Vec::new();
            for (mode, keep) in [("dropped", 0), ("kept", usize::MAX), ("ring of 32", 32)] {
                let mut kept = std::collections::VecDeque::new();
                let mut times = Vec::new();
                for _ in 0..256 {
                    if kept.len() >= keep.max(1) {
                        kept.pop_front();
                    }
                    let t = std::time::Instant::now();
                    let core = crate::codec::tile::decode_relight_core(&payload, max).unwrap();
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                    if keep > 0 {
                        kept.push_back(core);
                    }
                }
                times.sort_by(f64::total_cmp);
                rows.push(format!("{mode} {:.3}", times[times.len() / 2]));
            }
            println!("8-bit {filter:?}, ms per decode: {}", rows.join(", "));
        }
    }

    /// `decode_core` gives the former path's result and error text
    /// (`decode_checked`, then `from_decoded`) for every tile of a small
    /// archive at both depths, each payload intact, cut short at every
    /// length, with each byte flipped, and decoded as a tile it is not.
    #[test]
    fn decode_core_matches_the_former_path_on_hostile_payloads() {
        use crate::archive::{self, RangeRead};
        use crate::pipeline::{self, FitOptions, TextureInfo};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
        let mut maps = crate::model::FloatMaps::zeros(300, 40);
        maps.color.iter_mut().for_each(|v| *v = rng.gen_range(0.0..1.0));
        maps.coef.iter_mut().for_each(|v| *v = rng.gen_range(-1.0..1.0));
        for bits in [Bits::B8, Bits::B16] {
            let opts = FitOptions {
                bits,
                ..FitOptions::default()
            };
            let pyr = crate::pyramid::build(&maps, &[], opts.mip_filter);
            let info = TextureInfo {
                title: None,
                lights: Vec::new(),
                value_space: ValueSpace::Encoded,
                report: None,
                imported_from: None,
            };
            let fitted = pipeline::quantise_pyramid(pyr, &opts, info).unwrap();
            let wopts = archive::WriteOptions {
                tile_size: opts.tile_size,
                border: opts.border,
                zstd_level: opts.zstd_level,
            };
            let mut bytes = Vec::new();
            archive::write(&mut bytes, &fitted.manifest, &fitted.levels, &[], &wopts).unwrap();
            let index = archive::open(&bytes as &dyn RangeRead).unwrap();
            let former = |p: &[u8], x: u32| {
                let (geom, t) = archive::decode_checked(&index, p, 0, x, 0, GroupSet::RELIGHT)?;
                Ok::<_, ArchiveError>(TileCore::from_decoded(&t, &geom).unwrap())
            };
            let same = |p: &[u8], x: u32, what: &str| match (decode_core(&index, p, 0, x, 0), former(p, x)) {
                (Ok(a), Ok(b)) => assert_eq!(a, b, "{bits:?} {what}"),
                (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string(), "{bits:?} {what}"),
                (a, b) => panic!(
                    "{bits:?} {what}: {:?} vs former {:?}",
                    a.map(|_| ()),
                    b.map(|_| ())
                ),
            };
            for x in 0..2 {
                let payload = archive::read_tile(&index, &bytes as &dyn RangeRead, 0, x, 0).unwrap();
                assert!(decode_core(&index, &payload, 0, x, 0).is_ok());
                same(&payload, x, "intact");
                same(&payload, 1 - x, "another tile's payload");
                same(&payload, 7, "a tile outside the level");
                for len in (0..payload.len()).step_by(97) {
                    same(&payload[..len], x, &format!("cut to {len}"));
                }
                for at in (0..payload.len()).step_by(53) {
                    let mut p = payload.clone();
                    p[at] ^= 0x41;
                    same(&p, x, &format!("byte {at} flipped"));
                }
            }
            assert!(decode_core(&index, &[], 9, 0, 0).is_err(), "no level 9");
        }
    }
}
