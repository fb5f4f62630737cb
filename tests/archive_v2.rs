//! Version-2 archives (docs/FORMAT.md §3, §5.2, §7.5): written tile by tile
//! with each tile's own quantisation, read back within each tile's half step,
//! relit by the one relighting path with per-tile weights, and constant and
//! absent planes relit exactly as their implied values.

// Planes are indexed c = 0 … 2 and j = 0 … 5 as in FORMAT.md.
#![allow(clippy::needless_range_loop)]

mod archive_common;

use relume::archive::{self, build_manifest, ManifestInput, TileRanges, WriteOptions, FORMAT_VERSION_2};
use relume::codec::tile::{decode_tile, Group, PlaneCoding};
use relume::model::{relight_float, Bits, FloatMaps, LightDir, Region, ValueSpace, TERMS};
use relume::pyramid::{self, MipFilter};
use relume::relit::{self, RelightLimits, SizeRequest};

const T: u32 = 16;

/// 48 × 40 bumps whose top-left tile is black (no colour, no shading) and
/// whose next tile is one flat matte colour.
fn maps() -> FloatMaps {
    let mut m = archive_common::bump_maps(48, 40, 5, true);
    for y in 0..T as usize {
        for x in 0..2 * T as usize {
            let t = y * 48 + x;
            let (color, coef) = if x < T as usize {
                ([0.0; 3], [0.0; TERMS])
            } else {
                ([1.0, 0.5, 0.25], [-0.25, -0.25, 0.0, 0.0, 0.0, 0.75])
            };
            m.color[t * 3..t * 3 + 3].copy_from_slice(&color);
            m.coef[t * TERMS..t * TERMS + TERMS].copy_from_slice(&coef);
        }
    }
    m
}

struct Written {
    pyramid: pyramid::Pyramid,
    file: std::fs::File,
    index: archive::ArchiveIndex,
}

fn write_v2(ranges: TileRanges, deepest: Bits) -> Written {
    let m = maps();
    let residual: Vec<f32> = (0..m.texels()).map(|t| (t % 13) as f32 * 0.002).collect();
    // border 0: the black and flat tiles then hold only their own texels
    let pyr = pyramid::build(&m, &residual, MipFilter::Refactor);
    let manifest = build_manifest(ManifestInput {
        width: m.width,
        height: m.height,
        tile_size: T,
        border: 0,
        value_space: ValueSpace::Encoded,
        quant: pyr.quant_params(Bits::B8),
        residual: pyr.residual_quant(Bits::B8),
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: None,
        source_sha256: None,
        mip_filter: MipFilter::Refactor,
    })
    .unwrap()
    .into_per_tile(deepest);
    let opts = WriteOptions {
        tile_size: T,
        border: 0,
        zstd_level: 3,
    };
    let mut file = tempfile::tempfile().unwrap();
    archive::write_per_tile(
        &mut file,
        &manifest,
        &pyr.levels,
        &pyr.residual,
        &[],
        &opts,
        &ranges,
    )
    .unwrap();
    let index = archive::open(&file).unwrap();
    Written {
        pyramid: pyr,
        file,
        index,
    }
}

#[test]
fn manifest_says_version_2_and_per_tile() {
    let w = write_v2(TileRanges::uniform(Bits::B8), Bits::B8);
    let m = &w.index.manifest;
    assert_eq!(
        (m.version, m.quantisation.as_deref()),
        (FORMAT_VERSION_2, Some("per_tile"))
    );
    assert!(m.per_tile_quantisation());
    assert_eq!(m.planes.len(), 10, "names and groups kept, the residual included");
    assert!(m.planes.iter().all(|p| p.scale == 1.0 && p.bias == 0.0));
    let json = serde_json::to_value(m).unwrap();
    assert_eq!(json["quantisation"], "per_tile");
    // a version-1 manifest does not gain the field
    let v1 = serde_json::to_value(build_v1_manifest()).unwrap();
    assert!(v1.get("quantisation").is_none());
}

fn build_v1_manifest() -> archive::Manifest {
    let m = FloatMaps::zeros(4, 4);
    let pyr = pyramid::build(&m, &[], MipFilter::Refactor);
    build_manifest(ManifestInput {
        width: 4,
        height: 4,
        tile_size: 4,
        border: 0,
        value_space: ValueSpace::Encoded,
        quant: pyr.quant_params(Bits::B8),
        residual: None,
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: None,
        source_sha256: None,
        mip_filter: MipFilter::Refactor,
    })
    .unwrap()
}

#[test]
fn values_read_back_within_each_tiles_half_step() {
    for (ranges, deepest) in [
        (TileRanges::uniform(Bits::B8), Bits::B8),
        (
            TileRanges {
                color: Bits::B8,
                coef: Bits::B16,
                residual: Bits::B8,
                normal: Bits::B8,
            },
            Bits::B16,
        ),
    ] {
        let w = write_v2(ranges, deepest);
        for (l, want) in w.pyramid.levels.iter().enumerate() {
            let got =
                archive::read_values(&w.index, &w.file, l as u32, Region::full(want.width, want.height))
                    .unwrap();
            // per tile and plane: at most half of that tile's step, itself at
            // most the whole level's range over the group's largest code
            let step = |values: &[f32], stride: usize, p: usize, bits: Bits| {
                let (lo, hi) = values
                    .chunks_exact(stride)
                    .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v[p]), b.max(v[p])));
                (hi - lo) / bits.max_code() as f32
            };
            for p in 0..3 {
                let s = step(&want.color, 3, p, ranges.color);
                let worst = (0..want.texels())
                    .map(|t| (got.color[t * 3 + p] - want.color[t * 3 + p]).abs())
                    .fold(0f32, f32::max);
                assert!(
                    worst <= 0.5 * s * 1.001 + 1e-6,
                    "level {l} colour {p}: {worst} vs step {s}"
                );
            }
            for j in 0..TERMS {
                let s = step(&want.coef, TERMS, j, ranges.coef);
                let worst = (0..want.texels())
                    .map(|t| (got.coef[t * TERMS + j] - want.coef[t * TERMS + j]).abs())
                    .fold(0f32, f32::max);
                assert!(
                    worst <= 0.5 * s * 1.001 + 1e-6,
                    "level {l} k{j}: {worst} vs step {s}"
                );
            }
        }
    }
}

#[test]
fn black_and_flat_tiles_store_absent_and_constant_planes() {
    let w = write_v2(TileRanges::uniform(Bits::B8), Bits::B8);
    let max = w.index.manifest.max_tile_texels();
    let black = decode_tile(&archive::read_tile(&w.index, &w.file, 0, 0, 0).unwrap(), max).unwrap();
    for g in [Group::Color, Group::Coef] {
        for i in 0..g.planes() {
            assert_eq!(black.plane_coding(g, i), Some(PlaneCoding::Absent), "{g:?} {i}");
        }
    }
    let flat = decode_tile(&archive::read_tile(&w.index, &w.file, 0, 1, 0).unwrap(), max).unwrap();
    let want_color = [1.0, 0.5, 0.25];
    for (c, v) in want_color.iter().enumerate() {
        assert_eq!(
            flat.plane_coding(Group::Color, c),
            Some(PlaneCoding::Constant(*v))
        );
    }
    let want_coef = [-0.25f32, -0.25, 0.0, 0.0, 0.0, 0.75];
    for (j, v) in want_coef.iter().enumerate() {
        let want = if *v == 0.0 {
            PlaneCoding::Absent
        } else {
            PlaneCoding::Constant(*v)
        };
        assert_eq!(flat.plane_coding(Group::Coef, j), Some(want), "k{j}");
    }
    // a black tile of 256 texels costs its header alone (plus the residual's block)
    let black_len = archive::read_tile(&w.index, &w.file, 0, 0, 0).unwrap().len();
    let coded_len = archive::read_tile(&w.index, &w.file, 0, 2, 1).unwrap().len();
    assert!(
        black_len * 3 < coded_len,
        "black {black_len} bytes vs {coded_len}"
    );

    // relit: black exactly 0, flat exactly k · base · f of the constants (f32)
    for light in ["0,0,1", "0.6,-0.2,0.7", "-0.3,0.8,0.2"] {
        let light = LightDir::parse(light).unwrap();
        let region = Region {
            x: 0,
            y: 0,
            w: 2 * T,
            h: T,
        };
        let plan = relit::plan(
            &w.index.manifest,
            Some(region),
            SizeRequest::Native,
            &RelightLimits::default(),
        )
        .unwrap();
        let img = relit::render(&w.index, &w.file, &plan, &light, 1.0).unwrap();
        let b = light.basis();
        let f: f64 = (0..TERMS).map(|j| want_coef[j] as f64 * b[j]).sum();
        for y in 0..T as usize {
            for x in 0..2 * T as usize {
                let px = &img.rgb[(y * 2 * T as usize + x) * 3..][..3];
                if x < T as usize {
                    assert_eq!(px, &[0.0; 3], "black texel ({x}, {y})");
                } else {
                    for c in 0..3 {
                        let want = (want_color[c] as f64 * f).max(0.0);
                        assert!(
                            (px[c] as f64 - want).abs() <= 1e-6,
                            "flat texel ({x}, {y}) channel {c}: {} vs {want}",
                            px[c]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn relighting_uses_each_tiles_own_weights() {
    let w = write_v2(
        TileRanges {
            color: Bits::B8,
            coef: Bits::B16,
            residual: Bits::B8,
            normal: Bits::B8,
        },
        Bits::B16,
    );
    for level in [0u32, 1, 2] {
        let info = w.index.manifest.level(level).unwrap().clone();
        let region = Region::full(info.width, info.height);
        // the relit path against relighting the per-tile dequantised values
        let values = archive::read_values(&w.index, &w.file, level, region).unwrap();
        let plan = relit::plan(
            &w.index.manifest,
            None,
            SizeRequest::Level(level),
            &RelightLimits::default(),
        )
        .unwrap();
        for light in ["0,0,1", "0.5,-0.3,0.8", "-0.9,0.1,0.2"] {
            let light = LightDir::parse(light).unwrap();
            let got = relit::render(&w.index, &w.file, &plan, &light, 1.3).unwrap();
            let want = relight_float(&values, region, &light, 1.3).unwrap();
            let worst = got
                .rgb
                .iter()
                .zip(&want.rgb)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            // the same numbers in another f32 order: a few ulps of values ≤ ~2
            assert!(worst <= 2e-5, "level {level}: {worst}");
        }
    }
}

#[test]
fn raw_tiles_of_version_2_decode_by_their_table() {
    use relume::codec::raw_tile::{encode_raw, parse_raw_header};
    let ranges = TileRanges {
        color: Bits::B8,
        coef: Bits::B16,
        residual: Bits::B8,
        normal: Bits::B8,
    };
    let w = write_v2(ranges, Bits::B16);
    let values = archive::read_values(&w.index, &w.file, 0, Region::full(48, 40)).unwrap();
    let max = w.index.manifest.max_tile_texels();
    for (tx, ty) in [(0, 0), (1, 0), (2, 1), (1, 2)] {
        let tile = decode_tile(&archive::read_tile(&w.index, &w.file, 0, tx, ty).unwrap(), max).unwrap();
        let raw = encode_raw(&tile);
        let h = parse_raw_header(&raw).unwrap();
        assert_eq!((h.version, h.planes, h.bits), (2, 10, Bits::B16));
        let q = h.quant.clone().unwrap();
        let (sw, sh) = (h.width as usize, h.height as usize);
        let code = |p: usize, i: usize| {
            let at = h.planes_offset() + 2 * (p * sw * sh + i);
            u16::from_le_bytes([raw[at], raw[at + 1]])
        };
        for y in 0..sh {
            for x in 0..sw {
                let t = (ty as usize * T as usize + y) * 48 + tx as usize * T as usize + x;
                let i = y * sw + x;
                for c in 0..3 {
                    assert_eq!(q[c].decode(code(c, i)), values.color[t * 3 + c], "tile {tx},{ty}");
                }
                for j in 0..TERMS {
                    assert_eq!(q[3 + j].decode(code(3 + j, i)), values.coef[t * TERMS + j]);
                }
            }
        }
    }
}
