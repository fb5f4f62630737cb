//! The error budget (docs/FORMAT.md §5.3, issue 17): a version-2 archive
//! written by `BudgetQuantiser` adds at most E (RMSE, 8-bit units, the
//! G-metric over the hemisphere above 10°) to every tile of every level,
//! checked exactly on the decoded values and by sampling relit images;
//! black and flat tiles store absent and constant planes that relight as
//! their implied values; `Storage::Lossless` writes today's version-1
//! archive byte for byte.

// Planes are indexed c = 0 … 2 and j = 0 … 5 as in FORMAT.md.
#![allow(clippy::needless_range_loop)]

mod archive_common;

use rand::{Rng, SeedableRng};
use relume::archive::{self, build_manifest, BudgetQuantiser, ManifestInput, StorageReport, WriteOptions};
use relume::capture::{Capture, CaptureLimits};
use relume::codec::tile::{decode_tile, Group, PlaneCoding};
use relume::model::budget::{gram, MIN_ELEVATION_DEG};
use relume::model::fit::{normal_mips, CaptureNormals};
use relume::model::{relight_float, Bits, FloatMaps, LightDir, Region, ValueSpace, TERMS};
use relume::pipeline::{self, FitOptions, NoProgress, Storage};
use relume::pyramid::{self, MipFilter};
use relume::relit::{self, RelightLimits, SizeRequest};

const T: u32 = 16;

/// 48 × 40 bumps (colour and shading scaled by `gain`) whose top-left tile is
/// black and whose next tile is one flat matte colour.
fn maps(seed: u64, gain: f32) -> FloatMaps {
    let mut m = archive_common::bump_maps(48, 40, seed, true);
    m.coef.iter_mut().for_each(|k| *k *= gain);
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
    report: StorageReport,
}

fn write_budget(m: &FloatMaps, max_error: f32, border: u32) -> Written {
    let residual: Vec<f32> = (0..m.texels()).map(|t| (t % 13) as f32 * 0.002).collect();
    write_budget_residual(m, max_error, border, &residual)
}

fn write_budget_residual(m: &FloatMaps, max_error: f32, border: u32, residual: &[f32]) -> Written {
    write_budget_with(m, max_error, border, Some(residual), &[])
}

/// `m` within `max_error`, with the residual when given and the normals'
/// levels when there are any.
fn write_budget_with(
    m: &FloatMaps,
    max_error: f32,
    border: u32,
    residual: Option<&[f32]>,
    normals: &[CaptureNormals],
) -> Written {
    let zero = vec![0f32; m.texels()];
    let pyr = pyramid::build(m, residual.unwrap_or(&zero), MipFilter::Refactor);
    let mut manifest = build_manifest(ManifestInput {
        width: m.width,
        height: m.height,
        tile_size: T,
        border,
        value_space: ValueSpace::Encoded,
        quant: pyr.quant_params(Bits::B8),
        residual: residual.and(pyr.residual_quant(Bits::B8)),
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: None,
        source_sha256: None,
        mip_filter: MipFilter::Refactor,
    })
    .unwrap();
    if !normals.is_empty() {
        manifest.add_normal_planes().unwrap();
    }
    let manifest = manifest.into_per_tile(Bits::B16);
    let opts = WriteOptions {
        tile_size: T,
        border,
        zstd_level: 3,
    };
    let quantiser = BudgetQuantiser::new(max_error, Bits::B8).unwrap();
    let mut file = tempfile::tempfile().unwrap();
    let (stats, report) = archive::write_per_tile_report(
        &mut file,
        &manifest,
        &pyr.levels,
        if residual.is_some() { &pyr.residual } else { &[] },
        normals,
        &opts,
        &quantiser,
    )
    .unwrap();
    let index = archive::open(&file).unwrap();
    assert_eq!(report.max_error, Some(max_error));
    assert_eq!(report.levels.len(), pyr.levels.len());
    assert!((report.bytes_per_texel * m.texels() as f64 - stats.bytes as f64).abs() < 1e-6);
    Written {
        pyramid: pyr,
        file,
        index,
        report,
    }
}

/// The G-metric written out from docs/FORMAT.md §5.3: per-channel MSE in
/// 8-bit units² between relighting (base, k) and (base2, k2).
fn metric_mse(g: &[[f64; TERMS]; TERMS], a: &FloatMaps, b: &FloatMaps, t: usize) -> f64 {
    let mut s = 0.0;
    for c in 0..3 {
        let d: Vec<f64> = (0..TERMS)
            .map(|j| {
                b.color[t * 3 + c] as f64 * b.coef[t * TERMS + j] as f64
                    - a.color[t * 3 + c] as f64 * a.coef[t * TERMS + j] as f64
            })
            .collect();
        for i in 0..TERMS {
            for j in 0..TERMS {
                s += d[i] * g[i][j] * d[j];
            }
        }
    }
    s * 255.0 * 255.0 / 3.0
}

/// Per tile of level `l`: the tile's core texels.
fn tiles(w: u32, h: u32) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    for ty in 0..h.div_ceil(T) {
        for tx in 0..w.div_ceil(T) {
            let mut core = Vec::new();
            for y in ty * T..((ty + 1) * T).min(h) {
                for x in tx * T..((tx + 1) * T).min(w) {
                    core.push((y * w + x) as usize);
                }
            }
            out.push(core);
        }
    }
    out
}

/// Random lights uniform in solid angle above 10°.
fn hemisphere(n: usize, seed: u64) -> Vec<LightDir> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let a = MIN_ELEVATION_DEG.to_radians().sin();
    (0..n)
        .map(|_| {
            let z = a + (1.0 - a) * rng.gen::<f64>();
            let phi = rng.gen::<f64>() * std::f64::consts::TAU;
            let r = (1.0 - z * z).sqrt();
            LightDir::new(r * phi.cos(), r * phi.sin(), z).unwrap()
        })
        .collect()
}

#[test]
fn every_tile_of_every_level_stays_within_the_budget() {
    let g = gram();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(17);
    // groups stored by the transform codec (docs/FORMAT.md §5.4), over all rounds
    let mut transformed = 0;
    for round in 0..6 {
        let seed = rng.gen_range(0..1000);
        let gain = rng.gen_range(0.3..2.0);
        let budget = [0.25f32, 0.5, 1.0, 2.0, 4.0, 8.0][round];
        let border = round as u32 % 2;
        let m = maps(seed, gain);
        let w = write_budget(&m, budget, border);
        for (l, want) in w.pyramid.levels.iter().enumerate() {
            let got =
                archive::read_values(&w.index, &w.file, l as u32, Region::full(want.width, want.height))
                    .unwrap();
            let mut level_sum = 0.0;
            for core in tiles(want.width, want.height) {
                let sum: f64 = core.iter().map(|&t| metric_mse(&g, want, &got, t)).sum();
                let mse = sum / core.len() as f64;
                level_sum += sum;
                // exact: the bound the quantiser verified, up to the f64 sums' order
                assert!(
                    mse <= (budget as f64).powi(2) * (1.0 + 1e-9),
                    "seed {seed} E {budget} level {l}: tile RMSE {}",
                    mse.sqrt()
                );
            }
            let info = &w.index.manifest.levels[l];
            for (x, y) in (0..info.tiles_y).flat_map(|y| (0..info.tiles_x).map(move |x| (x, y))) {
                let payload = archive::read_tile(&w.index, &w.file, l as u32, x, y).unwrap();
                let header = relume::codec::tile::parse_header(&payload).unwrap();
                transformed += header
                    .groups
                    .iter()
                    .filter(|e| e.codec == relume::codec::tile::dct::CODEC_ID)
                    .count();
            }
            let rmse = (level_sum / want.texels() as f64).sqrt();
            let reported = w.report.levels[l].added_rmse;
            assert!(
                (reported - rmse).abs() <= 1e-6 * rmse.max(1e-3),
                "level {l}: reported {reported} vs measured {rmse}"
            );
            assert!(w.report.levels[l].bytes_per_texel > 0.0);
        }
        // a coarser budget stores no more at level 0 than a finer one
        if budget >= 1.0 {
            let finer = write_budget(&m, budget / 4.0, border);
            assert!(
                w.report.levels[0].bytes_per_texel <= finer.report.levels[0].bytes_per_texel,
                "E {budget}: {} vs E/4: {}",
                w.report.levels[0].bytes_per_texel,
                finer.report.levels[0].bytes_per_texel
            );
            assert!(w.report.levels[0].added_rmse > finer.report.levels[0].added_rmse);
        }
    }
    // the bound above held for transform-coded tiles too: some were chosen
    assert!(transformed > 0, "no group used the transform codec");
}

/// The relit images through the serving path (`relit::render`, §7.5), at
/// random lights of the hemisphere, against the unquantised level: their
/// MSE is the metric's within the sampling error (400 lights: 10%), and
/// below it where relighting clamps negative values to 0.
#[test]
fn sampled_relit_images_agree_with_the_metric() {
    let g = gram();
    let lights = hemisphere(400, 3);
    for budget in [0.5f32, 2.0] {
        let m = maps(5, 1.0);
        let w = write_budget(&m, budget, 1);
        for level in [0u32, 1] {
            let want = &w.pyramid.levels[level as usize];
            let region = Region::full(want.width, want.height);
            let got = archive::read_values(&w.index, &w.file, level, region).unwrap();
            let metric: f64 = (0..want.texels())
                .map(|t| metric_mse(&g, want, &got, t))
                .sum::<f64>()
                / want.texels() as f64;
            let plan = relit::plan(
                &w.index.manifest,
                None,
                SizeRequest::Level(level),
                &RelightLimits::default(),
            )
            .unwrap();
            let mut sampled = 0.0;
            for light in &lights {
                let a = relit::render(&w.index, &w.file, &plan, light, 1.0).unwrap();
                let b = relight_float(want, region, light, 1.0).unwrap();
                sampled += a
                    .rgb
                    .iter()
                    .zip(&b.rgb)
                    .map(|(&x, &y)| ((x as f64 - y as f64) * 255.0).powi(2))
                    .sum::<f64>();
            }
            let sampled = sampled / (lights.len() * want.texels() * 3) as f64;
            assert!(
                sampled <= metric * 1.1 && sampled >= metric * 0.5,
                "E {budget} level {level}: sampled MSE {sampled} vs metric {metric}"
            );
            assert!(sampled.sqrt() <= budget as f64 * 1.05);
        }
    }
}

#[test]
fn black_and_flat_tiles_relight_as_their_implied_values() {
    let w = write_budget(&maps(5, 1.0), 1.0, 0);
    let max = w.index.manifest.max_tile_texels();
    let black = decode_tile(&archive::read_tile(&w.index, &w.file, 0, 0, 0).unwrap(), max).unwrap();
    for g in [Group::Color, Group::Coef] {
        for i in 0..g.planes() {
            assert_eq!(black.plane_coding(g, i), Some(PlaneCoding::Absent), "{g:?} {i}");
        }
    }
    let flat = decode_tile(&archive::read_tile(&w.index, &w.file, 0, 1, 0).unwrap(), max).unwrap();
    let want_color = [1.0f32, 0.5, 0.25];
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
    assert_eq!(w.index.manifest.version, archive::FORMAT_VERSION_2);
    // relit: black exactly 0, flat k · base · f of the constants (f32)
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
    for light in hemisphere(20, 9) {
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
                        assert!((px[c] as f64 - want).abs() <= 1e-6, "flat ({x}, {y}) {c}");
                    }
                }
            }
        }
    }
    // the black tile's payload is headers (176 bytes) and the residual's block
    let black_len = archive::read_tile(&w.index, &w.file, 0, 0, 0).unwrap().len();
    let residual_block = black.residual.as_ref().map(|_| ()).and(
        relume::codec::tile::parse_header(&archive::read_tile(&w.index, &w.file, 0, 0, 0).unwrap())
            .unwrap()
            .groups
            .iter()
            .find(|g| g.group == Group::Residual)
            .map(|g| g.length as usize),
    );
    assert_eq!(Some(black_len), residual_block.map(|r| 176 + r), "black tile");
}

/// The residual is stored within its own bound (docs/FORMAT.md §5.3): at
/// E > 0 every tile's decoded residual is within `RESIDUAL_MAX_ERROR` RMSE
/// (8-bit units, over its core texels) of the unquantised level's, the
/// manifest says so, and a smooth residual takes the transform codec; at
/// E = 0 it stays in uniform steps (half a step per texel, no bound stated).
#[test]
fn the_residual_stays_within_its_own_bound() {
    let m = maps(5, 1.0);
    // smooth, a few 8-bit units of range, with a little noise
    let mut rng = rand::rngs::SmallRng::seed_from_u64(4);
    let residual: Vec<f32> = (0..m.texels())
        .map(|t| {
            let (x, y) = ((t % 48) as f32, (t / 48) as f32);
            (0.02 + 0.015 * (x * 0.21).sin() * (y * 0.17).cos() + rng.gen_range(0.0..0.002)).max(0.0)
        })
        .collect();
    let w = write_budget_residual(&m, 1.0, 1, &residual);
    let bound = archive::RESIDUAL_MAX_ERROR;
    assert_eq!(w.report.residual_max_error, Some(bound));
    let storage = w.index.manifest.storage.as_ref().unwrap();
    assert_eq!(storage.residual_max_error, Some(bound));
    let max = w.index.manifest.max_tile_texels();
    let mut transformed = 0;
    for (l, info) in w.index.manifest.levels.iter().enumerate() {
        let want = &w.pyramid.residual[l];
        let cores = tiles(info.width, info.height);
        for ty in 0..info.tiles_y {
            for tx in 0..info.tiles_x {
                let p = archive::read_tile(&w.index, &w.file, l as u32, tx, ty).unwrap();
                let header = relume::codec::tile::parse_header(&p).unwrap();
                let entry = header.groups.iter().find(|g| g.group == Group::Residual).unwrap();
                transformed += (entry.codec == relume::codec::tile::dct::CODEC_ID) as usize;
                let d = decode_tile(&p, max).unwrap();
                let q = d.plane_quant(Group::Residual, 0).unwrap();
                let codes = d.plane(Group::Residual, 0).unwrap();
                let (sw, bl, bt) = (d.width as usize, d.border.left as usize, d.border.top as usize);
                let core = &cores[(ty * info.tiles_x + tx) as usize];
                let se: f64 = core
                    .iter()
                    .map(|&t| {
                        let (x, y) = (t % info.width as usize, t / info.width as usize);
                        let (sx, sy) = (
                            x - tx as usize * T as usize + bl,
                            y - ty as usize * T as usize + bt,
                        );
                        let got = q.decode(codes[sy * sw + sx]) as f64;
                        ((got - want[t] as f64) * 255.0).powi(2)
                    })
                    .sum();
                let rmse = (se / core.len() as f64).sqrt();
                assert!(
                    rmse <= bound as f64,
                    "level {l} tile ({tx}, {ty}): residual RMSE {rmse}"
                );
            }
        }
    }
    assert!(transformed > 0, "no residual took the transform codec");
    // E = 0: uniform steps, no bound stated
    let w = write_budget_residual(&m, 0.0, 1, &residual);
    assert_eq!(w.report.residual_max_error, None);
    assert_eq!(
        w.index.manifest.storage.as_ref().unwrap().residual_max_error,
        None
    );
}

/// The normals are stored within their own bound (docs/FORMAT.md §5.3): at
/// E > 0 every tile's decoded n_x, n_y and conf are within
/// `NORMAL_MAX_ERROR` 8-bit steps RMS (2/255, 2/255, 1/255) of the
/// unquantised level's over its core texels, the manifest says so, and
/// smooth normals take the transform codec in fewer bytes than uniform
/// codes; at E = 0 they stay in uniform codes (no bound stated).
#[test]
fn the_normals_stay_within_their_own_bound() {
    let m = maps(5, 1.0);
    let (w, h) = (m.width, m.height);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
    let mut level0 = CaptureNormals {
        width: w,
        height: h,
        normals: Vec::new(),
        albedo: vec![0.5; m.texels()],
        confidence: Vec::new(),
        fallbacks: 0,
    };
    for t in 0..m.texels() {
        let (x, y) = ((t % w as usize) as f32, (t / w as usize) as f32);
        let (nx, ny) = (
            0.4 * (x * 0.19).sin() + rng.gen_range(-0.01..0.01),
            0.3 * (y * 0.23).cos(),
        );
        let nz = (1.0 - nx * nx - ny * ny).sqrt();
        level0.normals.push([nx, ny, nz]);
        level0
            .confidence
            .push((0.8 + 0.1 * (x * 0.1).cos() + rng.gen_range(0.0..0.02)).min(1.0));
    }
    let normals: Vec<CaptureNormals> = std::iter::once(level0.clone())
        .chain(normal_mips(&level0))
        .collect();
    let write = |max_error: f32| write_budget_with(&m, max_error, 1, None, &normals);
    let w = write(1.0);
    let (file, index, report) = (&w.file, &w.index, &w.report);
    let bound = archive::NORMAL_MAX_ERROR;
    assert_eq!(report.normal_max_error, Some(bound));
    assert_eq!(
        index.manifest.storage.as_ref().unwrap().normal_max_error,
        Some(bound)
    );
    assert_eq!(report.residual_max_error, None, "no residual stored");
    let max = index.manifest.max_tile_texels();
    let steps = [2.0 / 255.0, 2.0 / 255.0, 1.0 / 255.0];
    let (mut transformed, mut worst) = (0, 0f64);
    for (l, info) in index.manifest.levels.iter().enumerate() {
        let want = &normals[l];
        let cores = tiles(info.width, info.height);
        for ty in 0..info.tiles_y {
            for tx in 0..info.tiles_x {
                let p = archive::read_tile(index, file, l as u32, tx, ty).unwrap();
                let header = relume::codec::tile::parse_header(&p).unwrap();
                let entry = header.groups.iter().find(|g| g.group == Group::Normal).unwrap();
                transformed += (entry.codec == relume::codec::tile::dct::CODEC_ID) as usize;
                let d = decode_tile(&p, max).unwrap();
                let (sw, bl, bt) = (d.width as usize, d.border.left as usize, d.border.top as usize);
                let core = &cores[(ty * info.tiles_x + tx) as usize];
                let mut se = 0f64;
                for (i, step) in steps.iter().enumerate() {
                    let q = d.plane_quant(Group::Normal, i).unwrap();
                    let codes = d.plane(Group::Normal, i).unwrap();
                    for &t in core {
                        let (x, y) = (t % info.width as usize, t / info.width as usize);
                        let (sx, sy) = (
                            x - tx as usize * T as usize + bl,
                            y - ty as usize * T as usize + bt,
                        );
                        let exact = match i {
                            2 => want.confidence[t],
                            _ => want.normals[t][i],
                        };
                        se += ((q.decode(codes[sy * sw + sx]) - exact) as f64 / step).powi(2);
                    }
                }
                let rms = (se / (3 * core.len()) as f64).sqrt();
                worst = worst.max(rms);
                assert!(
                    rms <= bound as f64,
                    "level {l} tile ({tx}, {ty}): normals RMS {rms} steps"
                );
            }
        }
    }
    assert!(transformed > 0, "no normal group took the transform codec");
    assert!(worst > 0.3, "the bound is spent, not idle: worst {worst}");
    // E = 0: uniform codes, no bound stated, more bytes
    let w0 = write(0.0);
    assert_eq!(w0.report.normal_max_error, None);
    assert_eq!(w0.index.manifest.storage.as_ref().unwrap().normal_max_error, None);
    let p = archive::read_tile(&w0.index, &w0.file, 0, 1, 1).unwrap();
    let header = relume::codec::tile::parse_header(&p).unwrap();
    assert_eq!(
        header
            .groups
            .iter()
            .find(|g| g.group == Group::Normal)
            .unwrap()
            .codec,
        0
    );
}

#[test]
fn a_budget_must_be_finite_and_not_negative() {
    for bad in [-0.1f32, f32::NAN, f32::INFINITY] {
        assert!(BudgetQuantiser::new(bad, Bits::B8).is_err(), "{bad}");
    }
    assert!(BudgetQuantiser::new(0.0, Bits::B8).is_ok());
}

/// A zero budget: planes that cost nothing to drop are dropped, the others
/// coded at 16 bits over the tile's range (the finest the format holds).
#[test]
fn a_zero_budget_codes_at_sixteen_bits() {
    let m = maps(3, 1.0);
    let w = write_budget(&m, 0.0, 1);
    let max = w.index.manifest.max_tile_texels();
    let coded = decode_tile(&archive::read_tile(&w.index, &w.file, 0, 2, 1).unwrap(), max).unwrap();
    assert_eq!(coded.group_bits(Group::Coef), Bits::B16);
    assert_eq!(coded.group_bits(Group::Color), Bits::B16);
    assert_eq!(coded.group_bits(Group::Residual), Bits::B8);
    // the residual (range 0.024 here) is coarse: steps of one 8-bit unit, read
    // back within half of one
    let Some(PlaneCoding::Coded(rq)) = coded.plane_coding(Group::Residual, 0) else {
        panic!("{:?}", coded.plane_coding(Group::Residual, 0))
    };
    assert_eq!(rq.scale, archive::RESIDUAL_STEP);
    let codes = coded.plane(Group::Residual, 0).unwrap();
    let (sw, x0, y0) = (coded.width as usize, 2 * T as usize - 1, T as usize - 1);
    for (i, &q) in codes.iter().enumerate() {
        let t = (y0 + i / sw) * 48 + x0 + i % sw;
        let want = (t % 13) as f32 * 0.002;
        assert!(
            (rq.decode(q) - want).abs() <= archive::RESIDUAL_STEP / 2.0 + 1e-6,
            "texel {t}"
        );
    }
    assert!(w.report.levels[0].added_rmse < 0.02, "{:?}", w.report.levels[0]);
}

fn synth_capture(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("bumps.zip");
    relume::synth::write_capture(
        &relume::synth::SynthOptions {
            scene: relume::synth::Scene::Bumps,
            size: 64,
            lights: Some(16),
            held: 0,
            ambient: false,
            seed: 1,
            format: relume::synth::ImageFormat::Png8,
        },
        &path,
    )
    .unwrap();
    path
}

/// `Storage::Lossless` (`relume fit --lossless`) is the version-1 writer of
/// before the budget, byte for byte.
#[test]
fn lossless_storage_is_the_version_1_archive_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let capture = synth_capture(dir.path());
    let opts = FitOptions {
        storage: Storage::Lossless,
        ..FitOptions::default()
    };
    let mut lossless = Vec::new();
    let (manifest, _) = pipeline::fit_to_archive(&capture, &opts, &NoProgress, &mut lossless).unwrap();
    assert_eq!(manifest.version, archive::FORMAT_VERSION);
    // today's path, spelled out: fit, then the version-1 writer
    let cap = Capture::open(&capture, &CaptureLimits::default()).unwrap();
    let (fitted, _) = pipeline::fit_capture(&cap, &opts, &NoProgress).unwrap();
    assert!(
        fitted.float_levels.is_empty(),
        "no float levels kept for version 1"
    );
    let mut v1 = Vec::new();
    archive::write_with_normals(
        &mut v1,
        &fitted.manifest,
        &fitted.levels,
        &fitted.residual,
        &fitted.normals,
        &WriteOptions {
            tile_size: opts.tile_size,
            border: opts.border,
            zstd_level: opts.zstd_level,
        },
    )
    .unwrap();
    assert_eq!(lossless, v1);
    // the default is the error budget of 1: its archive, not version 1
    assert_eq!(pipeline::DEFAULT_STORAGE, Storage::Budget(1.0));
    let mut default = Vec::new();
    pipeline::fit_to_archive(&capture, &FitOptions::default(), &NoProgress, &mut default).unwrap();
    let mut one = Vec::new();
    let budget_one = FitOptions {
        storage: Storage::Budget(1.0),
        ..FitOptions::default()
    };
    pipeline::fit_to_archive(&capture, &budget_one, &NoProgress, &mut one).unwrap();
    assert!(default == one, "the default archive differs from --max-error 1's");
    assert!(default != v1);
}

/// A budgeted fit (`fit_to_archive_report`) goes through the streamed fit,
/// and writes the same archive, report included, as the whole-image fit's
/// pyramid through `write_texture_report` (what it wrote before), with the
/// normals.
#[test]
fn the_budgeted_fit_streams_the_whole_image_archive() {
    let dir = tempfile::tempdir().unwrap();
    let capture = synth_capture(dir.path());
    let opts = FitOptions {
        storage: Storage::Budget(0.7),
        tile_size: 32,
        ..FitOptions::default()
    };
    let mut streamed = Vec::new();
    let (manifest, _, report) =
        pipeline::fit_to_archive_report(&capture, &opts, &NoProgress, &mut streamed).unwrap();
    let cap = Capture::open(&capture, &CaptureLimits::default()).unwrap();
    let (fitted, _) = pipeline::fit_capture(&cap, &opts, &NoProgress).unwrap();
    let mut whole = Vec::new();
    let (bytes, whole_manifest, whole_report) =
        pipeline::write_texture_report(&fitted, &opts, &mut whole).unwrap();
    assert_eq!(bytes as usize, whole.len());
    assert!(streamed == whole, "the streamed budget archive differs");
    assert_eq!(report, whole_report);
    assert_eq!(via_json(&manifest), via_json(&whole_manifest));
    assert!(manifest.has_normals());
}

#[test]
fn a_budgeted_fit_writes_version_2_and_reports_each_level() {
    let dir = tempfile::tempdir().unwrap();
    let capture = synth_capture(dir.path());
    let opts = FitOptions {
        storage: Storage::Budget(1.0),
        ..FitOptions::default()
    };
    let mut bytes = Vec::new();
    let (manifest, _, report) =
        pipeline::fit_to_archive_report(&capture, &opts, &NoProgress, &mut bytes).unwrap();
    let report = report.expect("a budget reports its storage");
    assert_eq!(manifest.version, archive::FORMAT_VERSION_2);
    assert_eq!(manifest.quantisation.as_deref(), Some("per_tile"));
    assert_eq!(report.levels.len(), manifest.levels.len());
    assert!(
        report.levels.iter().all(|l| l.added_rmse <= 1.0 + 1e-9),
        "{report:?}"
    );
    assert!((report.bytes_per_texel * 64.0 * 64.0 - bytes.len() as f64).abs() < 1e-6);
    let index = archive::open(&bytes as &dyn archive::RangeRead).unwrap();
    assert_eq!(
        (
            index.manifest.version,
            &index.manifest.levels,
            &index.manifest.planes
        ),
        (manifest.version, &manifest.levels, &manifest.planes)
    );
    assert!(index.manifest.has_normals(), "the normals are stored as before");
}

/// The CLI: `--lossless` and the default write the version-1 archive of the
/// library's writer; `--max-error E` a version-2 one with its storage report
/// in `--json`; bad budgets are refused before anything is fitted.
#[test]
fn the_cli_chooses_the_storage() {
    let dir = tempfile::tempdir().unwrap();
    let capture = synth_capture(dir.path());
    let fit = |out: &str, extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
            .arg("fit")
            .arg(&capture)
            .arg("-o")
            .arg(dir.path().join(out))
            .args(extra)
            .output()
            .unwrap()
    };
    let mut library = Vec::new();
    let lossless = FitOptions {
        storage: Storage::Lossless,
        ..FitOptions::default()
    };
    pipeline::fit_to_archive(&capture, &lossless, &NoProgress, &mut library).unwrap();
    let run = fit("lossless.relume", &["--lossless"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(
        std::fs::read(dir.path().join("lossless.relume")).unwrap(),
        library
    );
    // neither flag: the default budget of 1, as `--max-error 1`
    assert!(fit("default.relume", &[]).status.success());
    assert!(fit("one.relume", &["--max-error", "1"]).status.success());
    let default = std::fs::read(dir.path().join("default.relume")).unwrap();
    assert!(default == std::fs::read(dir.path().join("one.relume")).unwrap());
    assert!(default != library);
    let run = fit("budget.relume", &["--max-error", "2", "--json"]);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let json: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(json["storage"]["max_error"], 2.0);
    assert!(json["training_rmse"].is_number(), "the fit report is kept");
    let levels = json["storage"]["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 7);
    assert!(levels.iter().all(|l| l["added_rmse"].as_f64().unwrap() <= 2.0));
    let file = std::fs::File::open(dir.path().join("budget.relume")).unwrap();
    assert_eq!(
        archive::open(&file).unwrap().manifest.version,
        archive::FORMAT_VERSION_2
    );
    for bad in [
        &["--max-error", "-1"][..],
        &["--max-error", "nan"],
        &["--max-error", "1", "--lossless"],
    ] {
        let run = fit("bad.relume", bad);
        assert!(!run.status.success(), "{bad:?}");
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(
            err.contains("max-error") || err.contains("lossless"),
            "{bad:?}: {err}"
        );
    }
    assert!(!dir.path().join("bad.relume").exists());
}

/// `v` serialised and parsed again, as a manifest read back from an archive
/// is (serde_json's f64 parse may differ from the value by an ulp).
fn via_json<T: serde::Serialize + serde::de::DeserializeOwned>(v: &T) -> T {
    serde_json::from_slice(&serde_json::to_vec(v).unwrap()).unwrap()
}

/// The manifest's storage summary (docs/FORMAT.md §5.5) is the report's,
/// and every number in it is recomputed here from the archive alone (its
/// tiles' byte ranges, coarsest level first, and their decoded values
/// against the unquantised levels).
#[test]
fn the_manifest_carries_the_storage_summary_recomputed_from_the_tiles() {
    let g = gram();
    for (budget, border) in [(1.0f32, 1u32), (4.0, 0)] {
        let m = maps(11, 1.3);
        let w = write_budget(&m, budget, border);
        let s = w
            .index
            .manifest
            .storage
            .clone()
            .expect("a version-2 manifest carries its storage summary");
        assert_eq!(s.max_error, Some(budget));
        // the manifest is JSON, whose f64 parse may be an ulp off
        // (serde_json without float_roundtrip): the report as read back
        assert_eq!(s, via_json(&w.report.summary()));
        let mut seen = std::collections::HashSet::new();
        let mut total = 0u64;
        for (l, want) in w.pyramid.levels.iter().enumerate().rev() {
            let info = &w.index.manifest.levels[l];
            let mut bytes = 0u64;
            for y in 0..info.tiles_y {
                for x in 0..info.tiles_x {
                    let r = w.index.tile_range(l as u32, x, y).unwrap().unwrap();
                    if seen.insert((r.start, r.end)) {
                        bytes += r.end - r.start;
                    }
                }
            }
            total += bytes;
            let texels = want.texels() as f64;
            assert_eq!(s.levels[l].level, l as u32);
            assert_eq!(
                s.levels[l].bytes_per_texel,
                via_json(&(bytes as f64 / texels)),
                "level {l}"
            );
            let got =
                archive::read_values(&w.index, &w.file, l as u32, Region::full(want.width, want.height))
                    .unwrap();
            let (mut sum, mut worst) = (0.0f64, 0.0f64);
            for core in tiles(want.width, want.height) {
                let tile: f64 = core.iter().map(|&t| metric_mse(&g, want, &got, t)).sum();
                sum += tile;
                worst = worst.max(tile / core.len() as f64);
            }
            let (rmse, max) = ((sum / texels).sqrt(), worst.sqrt());
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * b.max(1e-3);
            assert!(
                close(s.levels[l].added_rmse, rmse),
                "level {l}: {:?} vs {rmse}",
                s.levels[l]
            );
            assert!(
                close(s.levels[l].added_rmse_max, max),
                "level {l}: {:?} vs {max}",
                s.levels[l]
            );
            assert!(max <= budget as f64 * (1.0 + 1e-9) && rmse <= max + 1e-12);
        }
        // the distinct ranges are the whole tile data section
        let data = w.index.header().data_range();
        assert_eq!(total, data.end - data.start);
        assert_eq!(
            s.tile_bytes_per_texel,
            via_json(&(total as f64 / m.texels() as f64))
        );
    }
}

/// A version-1 manifest has no `storage` key (its JSON is as before);
/// a summary in a version-1 manifest, or one with the wrong level count,
/// is refused.
#[test]
fn a_storage_summary_belongs_to_version_2_only() {
    let w = write_budget(&maps(2, 1.0), 2.0, 1);
    let summary = w.index.manifest.storage.clone().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let capture = synth_capture(dir.path());
    let opts = FitOptions {
        storage: Storage::Lossless,
        ..FitOptions::default()
    };
    let mut bytes = Vec::new();
    let (v1, _) = pipeline::fit_to_archive(&capture, &opts, &NoProgress, &mut bytes).unwrap();
    assert!(v1.storage.is_none());
    let json = serde_json::to_value(&v1).unwrap();
    assert!(json.get("storage").is_none(), "version 1 writes no storage key");
    let mut bad = v1.clone();
    bad.storage = Some(summary.clone());
    assert!(bad.validate().is_err(), "a summary in a version-1 manifest");
    let mut short = w.index.manifest.clone();
    short.storage.as_mut().unwrap().levels.pop();
    assert!(short.validate().is_err(), "a summary missing a level");
    // a version-2 manifest written before the summary existed still parses
    let mut old = serde_json::to_value(&w.index.manifest).unwrap();
    assert!(old.as_object_mut().unwrap().remove("storage").is_some());
    let old: archive::Manifest = serde_json::from_value(old).unwrap();
    assert!(old.storage.is_none() && old.validate().is_ok());
    assert_eq!(
        old.single_quant().unwrap(),
        None,
        "no range per plane to serve from"
    );
    let mut negative = w.index.manifest.clone();
    negative.storage.as_mut().unwrap().levels[0].added_rmse = -1.0;
    assert!(negative.validate().is_err());
    assert!(w.index.manifest.validate().is_ok());
}

/// The streamed writer (`fit_capture_streamed`, a `StreamWriter` with the
/// budget) writes the same archive as the whole-pyramid one, storage
/// summary included, and returns the manifest it wrote.
#[test]
fn the_streamed_budget_writer_carries_the_same_summary() {
    let dir = tempfile::tempdir().unwrap();
    let capture = synth_capture(dir.path());
    let cap = Capture::open(&capture, &CaptureLimits::default()).unwrap();
    let opts = FitOptions {
        tile_size: 16,
        ..FitOptions::default()
    };
    let quantiser = BudgetQuantiser::new(1.5, opts.bits).unwrap();
    let mut streamed = tempfile::tempfile().unwrap();
    let (ms, _, stats, report) =
        pipeline::fit_capture_streamed(&cap, &opts, &quantiser, &NoProgress, &mut streamed).unwrap();
    let mut whole = tempfile::tempfile().unwrap();
    let (mw, _, _) =
        pipeline::fit_capture_per_tile_whole(&cap, &opts, &quantiser, &NoProgress, &mut whole).unwrap();
    let summary = ms.storage.clone().expect("the streamed manifest has the summary");
    assert_eq!(ms.storage, mw.storage);
    assert_eq!(summary.max_error, Some(1.5));
    assert_eq!(summary.levels.len(), ms.levels.len());
    assert!(summary.levels.iter().all(|l| l.added_rmse_max <= 1.5 + 1e-9));
    assert_eq!(
        report.summary(),
        summary,
        "the report returned is the summary written"
    );
    let read = |f: &std::fs::File| {
        let mut v = Vec::new();
        use std::io::{Read, Seek};
        let mut f = f.try_clone().unwrap();
        f.rewind().unwrap();
        f.read_to_end(&mut v).unwrap();
        v
    };
    let (a, b) = (read(&streamed), read(&whole));
    assert_eq!(a.len() as u64, stats.bytes);
    assert!(a == b, "streamed and whole archives differ");
    let index = archive::open(&streamed).unwrap();
    assert_eq!(
        index.manifest,
        via_json(&ms),
        "the manifest returned is the one written"
    );
}
