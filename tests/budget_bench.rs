//! The error-budget benchmark (issue 17), run by hand:
//! `cargo test --release --test budget_bench -- --ignored --nocapture`
//! (`RELUME_BUDGET_SIZE` sets the side, default 1024; `RELUME_BUDGET_SVG` a
//! path for the Pareto plot, `relume bench sweep`'s `storage_pareto.svg`).
//! Prints a markdown table: bytes per texel of the whole archive against
//! held-out RMSE per storage setting, with encode/decode times against their
//! floors. Asserts nothing about times; the ignored test only checks the
//! rows are complete.

use relume::bench::sweep::{
    budget_markdown, budget_rows, ladder_rows, write_budget_pareto, BudgetScene, BUDGETS, LADDER_BUDGETS,
    PARETO_SCENES,
};
use relume::codec::tile::dct;
use relume::synth::Scene;

#[test]
#[ignore]
fn error_budget_table() {
    let size: u32 = std::env::var("RELUME_BUDGET_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1024);
    let scenes = [
        BudgetScene::Synth(Scene::Bumps),
        BudgetScene::Synth(Scene::Slippery),
        BudgetScene::HalfEmpty(Scene::Bumps),
        BudgetScene::FlatMatte,
    ];
    let mut all = Vec::new();
    let mut plotted = Vec::new();
    for scene in scenes {
        let mut rows = budget_rows(scene, size, 8, &BUDGETS, 3).unwrap();
        assert_eq!(rows.len(), 1 + BUDGETS.len());
        if let BudgetScene::Synth(s) = scene {
            if PARETO_SCENES.contains(&s) {
                // the model ladder's auto archives within budgets, as points beside them
                rows.extend(ladder_rows(s, size, 8, &LADDER_BUDGETS).unwrap());
                plotted.push((s, rows.clone()));
            }
        }
        all.extend(rows);
    }
    println!("{}", budget_markdown(&all));
    // RELUME_BUDGET_SVG=docs/bench/storage_pareto.svg: the README's plot
    if let Ok(path) = std::env::var("RELUME_BUDGET_SVG") {
        write_budget_pareto(std::path::Path::new(&path), size, &plotted).unwrap();
        println!("wrote {path}");
    }
}

/// Bytes per level-0 texel by plane group and depth, per budget (bumps).
#[test]
#[ignore]
fn error_budget_groups() {
    use relume::archive;
    use relume::bench::sweep::budget_scene_fit;
    use relume::pipeline::{self, FitOptions, Storage, TextureInfo};
    let size: u32 = std::env::var("RELUME_BUDGET_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(256);
    for scene in [
        BudgetScene::Synth(Scene::Bumps),
        BudgetScene::Synth(Scene::Slippery),
    ] {
        let (lights, fit) = budget_scene_fit(scene, size).unwrap();
        let pyr = relume::pyramid::build(&fit.maps, &fit.residual, relume::pyramid::MipFilter::Refactor);
        for e in BUDGETS {
            let opts = FitOptions {
                storage: Storage::Budget(e),
                normals: false,
                ..FitOptions::default()
            };
            let fitted = pipeline::quantise_pyramid(
                pyr.clone(),
                &opts,
                TextureInfo {
                    title: None,
                    lights: lights.clone(),
                    value_space: relume::model::ValueSpace::Encoded,
                    report: None,
                    imported_from: None,
                },
            )
            .unwrap();
            let mut bytes = Vec::new();
            pipeline::write_texture_report(&fitted, &opts, &mut bytes).unwrap();
            let index = archive::open(&bytes).unwrap();
            let mut by = std::collections::BTreeMap::new();
            let mut modes = std::collections::BTreeMap::new();
            let info = &index.manifest.levels[0];
            for ty in 0..info.tiles_y {
                for tx in 0..info.tiles_x {
                    let p = archive::read_tile(&index, &bytes, 0, tx, ty).unwrap();
                    let h = relume::codec::tile::parse_header(&p).unwrap();
                    for g in &h.groups {
                        *by.entry(format!("{:?}@{}", g.group, g.bits.count()))
                            .or_insert(0usize) += g.length as usize;
                    }
                    let d = relume::codec::tile::decode_tile(&p, index.manifest.max_tile_texels()).unwrap();
                    for g in [
                        relume::codec::tile::Group::Color,
                        relume::codec::tile::Group::Coef,
                    ] {
                        for i in 0..g.planes() {
                            let m = match d.plane_coding(g, i).unwrap() {
                                relume::codec::tile::PlaneCoding::Coded(q) => {
                                    format!("coded step {:.2e}", q.scale)
                                }
                                other => format!("{other:?}"),
                            };
                            modes.entry(format!("{g:?}{i}")).or_insert_with(Vec::new).push(m);
                        }
                    }
                }
            }
            let t = (size * size) as f64;
            let line: Vec<String> = by
                .iter()
                .map(|(k, v)| format!("{k}: {:.3}", *v as f64 / t))
                .collect();
            println!(
                "{} E={e}: total {:.3} B/texel; level 0 {}",
                scene.name(),
                bytes.len() as f64 / t,
                line.join(", ")
            );
            for (k, v) in &modes {
                println!("    {k}: {}", v[..v.len().min(2)].join(" | "));
            }
        }
    }
}

/// Mip levels and the residual (issue 17, "Mip levels get the same budget"):
/// what a coarser budget on levels ≥ 1, and a coarser residual, would save.
/// Per scene at E = 1: the archive's bytes per level-0 texel, the share of
/// levels ≥ 1 and of the residual group, for the writer as it is (every
/// level at E, residual in steps of one 8-bit unit), the residual alone in
/// steps of two and of four 8-bit units, levels ≥ 1 at 2E, and that with the
/// residual in steps of four. Level 0 is the same
/// in every variant, so its held-out error is too.
#[test]
#[ignore]
fn error_budget_mips() {
    use relume::archive::{self, BudgetQuantiser, TileQuantiser, TileValues};
    use relume::bench::sweep::budget_scene_fit;
    use relume::codec::tile::{Group, GroupCodes, PlaneChoice, TileError};
    use relume::model::Bits;
    use relume::pipeline::{self, FitOptions, Storage, TextureInfo};

    /// Levels ≥ 1 through `coarse`, the residual in steps of `residual_step`.
    struct Variant {
        fine: BudgetQuantiser,
        coarse: BudgetQuantiser,
        residual_step: Option<f32>,
    }
    impl TileQuantiser for Variant {
        fn quantise_tile(&self, tile: &TileValues) -> Result<Vec<GroupCodes>, TileError> {
            let q = if tile.level == 0 { &self.fine } else { &self.coarse };
            let mut codes = q.quantise_tile(tile)?;
            if let (Some(step), Some(values)) = (self.residual_step, tile.values(Group::Residual)) {
                let (lo, hi) = values
                    .iter()
                    .filter(|v| v.is_finite())
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                        (a.min(v), b.max(v))
                    });
                if lo < hi {
                    let step = step.max((hi - lo) / 254.0);
                    let at = tile
                        .groups
                        .iter()
                        .position(|(g, _)| *g == Group::Residual)
                        .unwrap();
                    codes[at] = GroupCodes::from_choices(
                        Group::Residual,
                        Bits::B8,
                        values,
                        tile.texels(),
                        &[PlaneChoice::Step { lo, step }],
                    )?;
                }
            }
            Ok(codes)
        }
        fn max_error(&self) -> Option<f32> {
            self.fine.max_error()
        }
    }

    let size: u32 = std::env::var("RELUME_BUDGET_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1024);
    let e = 1.0f32;
    println!("| scene | variant | B/texel | levels ≥ 1 | residual | added RMSE level 0 / 1 / 2 (G) |");
    println!("|---|---|---|---|---|---|");
    for scene in [
        BudgetScene::Synth(Scene::Bumps),
        BudgetScene::Synth(Scene::Slippery),
    ] {
        let (lights, fit) = budget_scene_fit(scene, size).unwrap();
        let pyr = relume::pyramid::build(&fit.maps, &fit.residual, relume::pyramid::MipFilter::Refactor);
        let opts = FitOptions {
            storage: Storage::Budget(e),
            normals: false,
            ..FitOptions::default()
        };
        let fitted = pipeline::quantise_pyramid(
            pyr,
            &opts,
            TextureInfo {
                title: None,
                lights,
                value_space: relume::model::ValueSpace::Encoded,
                report: None,
                imported_from: None,
            },
        )
        .unwrap();
        let manifest = fitted.manifest.clone().into_per_tile(Bits::B16);
        let wopts = archive::WriteOptions {
            tile_size: opts.tile_size,
            border: opts.border,
            zstd_level: opts.zstd_level,
        };
        let q = |x: f32| BudgetQuantiser::new(x, opts.bits).unwrap();
        for (name, variant) in [
            (
                "every level at E (as written)",
                Variant {
                    fine: q(e),
                    coarse: q(e),
                    residual_step: None,
                },
            ),
            (
                "residual step 2/255",
                Variant {
                    fine: q(e),
                    coarse: q(e),
                    residual_step: Some(2.0 / 255.0),
                },
            ),
            (
                "residual step 4/255",
                Variant {
                    fine: q(e),
                    coarse: q(e),
                    residual_step: Some(4.0 / 255.0),
                },
            ),
            (
                "levels ≥ 1 at 2E",
                Variant {
                    fine: q(e),
                    coarse: q(2.0 * e),
                    residual_step: None,
                },
            ),
            (
                "levels ≥ 1 at 2E, residual step 4/255",
                Variant {
                    fine: q(e),
                    coarse: q(2.0 * e),
                    residual_step: Some(4.0 / 255.0),
                },
            ),
        ] {
            let mut file = tempfile::tempfile().unwrap();
            let (stats, report) = archive::write_per_tile_report(
                &mut file,
                &manifest,
                &fitted.float_levels,
                &fitted.residual,
                &fitted.normals,
                &wopts,
                &variant,
            )
            .unwrap();
            let index = archive::open(&file).unwrap();
            let mut residual = 0u64;
            let mut seen = std::collections::HashSet::new();
            for info in &index.manifest.levels {
                for ty in 0..info.tiles_y {
                    for tx in 0..info.tiles_x {
                        let range = index.tile_range(info.level, tx, ty).unwrap().unwrap();
                        if !seen.insert((range.start, range.end)) {
                            continue;
                        }
                        let p = archive::read_tile(&index, &file, info.level, tx, ty).unwrap();
                        let h = relume::codec::tile::parse_header(&p).unwrap();
                        residual += h
                            .groups
                            .iter()
                            .filter(|g| g.group == Group::Residual)
                            .map(|g| g.length as u64)
                            .sum::<u64>();
                    }
                }
            }
            let texels0 = (size as f64).powi(2);
            let coarse: f64 = report.levels[1..]
                .iter()
                .zip(&index.manifest.levels[1..])
                .map(|(l, i)| l.bytes_per_texel * (i.width as f64 * i.height as f64))
                .sum();
            println!(
                "| {} | {name} | {:.3} | {:.1}% | {:.1}% | {:.2} / {:.2} / {:.2} |",
                scene.name(),
                stats.bytes as f64 / texels0,
                100.0 * coarse / stats.bytes as f64,
                100.0 * residual as f64 / stats.bytes as f64,
                report.levels[0].added_rmse,
                report.levels[1].added_rmse,
                report.levels[2].added_rmse,
            );
        }
    }
}

/// One scene at chosen budgets, for iterating on the writer:
/// `RELUME_BUDGET_SCENE` (bumps or slippery, default bumps),
/// `RELUME_BUDGET_E` (comma-separated budgets, default 1), `RELUME_BUDGET_RUNS`
/// (timing runs, default 3), `RELUME_BUDGET_SIZE` (default 1024). Prints the
/// rows as the table does (the lossless row first).
#[test]
#[ignore]
fn error_budget_one_scene() {
    let var = |k: &str| std::env::var(k).ok();
    let size: u32 = var("RELUME_BUDGET_SIZE")
        .and_then(|s| s.parse().ok())
        .unwrap_or(1024);
    let runs: usize = var("RELUME_BUDGET_RUNS")
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let scene = match var("RELUME_BUDGET_SCENE").as_deref() {
        Some("slippery") => Scene::Slippery,
        _ => Scene::Bumps,
    };
    let budgets: Vec<f32> = var("RELUME_BUDGET_E")
        .map(|s| s.split(',').map(|e| e.trim().parse().unwrap()).collect())
        .unwrap_or_else(|| vec![1.0]);
    let rows = budget_rows(BudgetScene::Synth(scene), size, 8, &budgets, runs).unwrap();
    assert_eq!(rows.len(), 1 + budgets.len());
    println!("{}", budget_markdown(&rows));
}

/// Where a budget archive's decode goes (bumps at `RELUME_BUDGET_E`, default
/// 1): every tile of every level decoded `RELUME_BUDGET_RUNS` times (default
/// 20) on this thread, CPU time of the thread (the machine is shared): the
/// whole decode (`decode_tile`, what the table's decode column times), the
/// relight groups to the core (`decode_relight_core`, what the server does),
/// and zstd alone on every block, each as MB/s of the decoded plane bytes.
#[test]
#[ignore]
fn error_budget_decode_profile() {
    use relume::bench::sweep::budget_scene_fit;
    use relume::codec::tile::{self, Group};
    use relume::pipeline::{self, FitOptions, Storage, TextureInfo};
    let var = |k: &str| std::env::var(k).ok();
    let size: u32 = var("RELUME_BUDGET_SIZE")
        .and_then(|s| s.parse().ok())
        .unwrap_or(1024);
    let runs: usize = var("RELUME_BUDGET_RUNS")
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let e: f32 = var("RELUME_BUDGET_E").and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let (lights, fit) = budget_scene_fit(BudgetScene::Synth(Scene::Bumps), size).unwrap();
    let pyr = relume::pyramid::build(&fit.maps, &fit.residual, relume::pyramid::MipFilter::Refactor);
    let opts = FitOptions {
        storage: Storage::Budget(e),
        normals: false,
        ..FitOptions::default()
    };
    let fitted = pipeline::quantise_pyramid(
        pyr,
        &opts,
        TextureInfo {
            title: None,
            lights,
            value_space: relume::model::ValueSpace::Encoded,
            report: None,
            imported_from: None,
        },
    )
    .unwrap();
    let mut bytes = Vec::new();
    pipeline::write_texture_report(&fitted, &opts, &mut bytes).unwrap();
    let index = relume::archive::open(&bytes).unwrap();
    let max = index.manifest.max_tile_texels();
    let mut payloads = Vec::new();
    for info in &index.manifest.levels {
        for ty in 0..info.tiles_y {
            for tx in 0..info.tiles_x {
                payloads.push(
                    relume::archive::read_tile(&index, &bytes, info.level, tx, ty)
                        .unwrap()
                        .to_vec(),
                );
            }
        }
    }
    let cpu = || -> f64 {
        let t = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap();
        t.split_whitespace().next().unwrap().parse::<f64>().unwrap() / 1e9
    };
    let (mut plane_bytes, mut core_bytes) = (0usize, 0usize);
    let mut codecs = std::collections::BTreeMap::new();
    for p in &payloads {
        let d = tile::decode_tile(p, max).unwrap();
        for g in [Group::Color, Group::Coef, Group::Residual, Group::Normal] {
            if d.plane(g, 0).is_some() {
                plane_bytes += d.texels() * g.planes() * d.group_bits(g).bytes();
            }
        }
        let c = tile::decode_relight_core(p, max).unwrap();
        core_bytes += match &c.planes {
            tile::CorePlanes::U8(v) => v.len(),
            tile::CorePlanes::U16(v) => 2 * v.len(),
        };
        for g in &tile::parse_header(p).unwrap().groups {
            *codecs
                .entry(format!("{}@{} codec {}", g.group.name(), g.bits.count(), g.codec))
                .or_insert(0usize) += g.length as usize;
        }
    }
    let time = |f: &dyn Fn(&[u8])| {
        let t0 = cpu();
        for _ in 0..runs {
            for p in &payloads {
                f(p);
            }
        }
        (cpu() - t0) / runs as f64
    };
    let whole = time(&|p| {
        std::hint::black_box(tile::decode_tile(p, max).unwrap());
    });
    let core = time(&|p| {
        std::hint::black_box(tile::decode_relight_core(p, max).unwrap());
    });
    let zstd_only = time(&|p| {
        for g in &tile::parse_header(p).unwrap().groups {
            if g.length > 0 {
                let block = &p[g.offset as usize..(g.offset + g.length) as usize];
                std::hint::black_box(zstd::bulk::decompress(block, 8 << 20).unwrap());
            }
        }
    });
    // the codec-1 blocks alone, the current decoder against the former one
    let mut blocks = Vec::new();
    for p in &payloads {
        let h = tile::parse_header(p).unwrap();
        for g in h.groups.iter().filter(|g| g.codec == dct::CODEC_ID) {
            let block = p[g.offset as usize..(g.offset + g.length) as usize].to_vec();
            blocks.push((
                block,
                g.coded_planes(),
                h.stored_width() as usize,
                h.stored_height() as usize,
                g.bits,
            ));
        }
    }
    for (block, planes, w, h, bits) in &blocks {
        let (mut a, mut b) = (vec![0u16; planes * w * h], vec![1u16; planes * w * h]);
        dct::decode_planes(block, *planes, *w, *h, *bits, "coef", &mut a).unwrap();
        former_decode_planes(block, *planes, *w, *h, *bits, "coef", &mut b).unwrap();
        assert!(a == b, "the former decoder gives the same codes");
    }
    let codes: usize = blocks.iter().map(|(_, p, w, h, _)| p * w * h).sum();
    let mut out = vec![0u16; blocks.iter().map(|(_, p, w, h, _)| p * w * h).max().unwrap_or(0)];
    let t0 = cpu();
    for _ in 0..runs {
        for (block, planes, w, h, bits) in &blocks {
            dct::decode_planes(block, *planes, *w, *h, *bits, "coef", &mut out[..planes * w * h]).unwrap();
        }
    }
    let current = (cpu() - t0) / runs as f64;
    let t0 = cpu();
    for _ in 0..runs {
        for (block, planes, w, h, bits) in &blocks {
            former_decode_planes(block, *planes, *w, *h, *bits, "coef", &mut out[..planes * w * h]).unwrap();
        }
    }
    let former = (cpu() - t0) / runs as f64;
    println!(
        "codec-1 blocks: {} blocks, {codes} codes: decode_planes {:.2} ms ({:.0} M codes/s), former decoder {:.2} ms ({:.0} M codes/s): {:.2} x",
        blocks.len(),
        current * 1e3,
        codes as f64 / current / 1e6,
        former * 1e3,
        codes as f64 / former / 1e6,
        former / current
    );
    println!(
        "bumps {size}² E={e}: {} payloads, {} bytes; block bytes by group: {codecs:?}",
        payloads.len(),
        bytes.len()
    );
    println!(
        "decode_tile {:.2} ms = {:.0} MB/s of {plane_bytes} plane bytes; decode_relight_core {:.2} ms = {:.0} MB/s of {core_bytes} core bytes; zstd alone {:.2} ms",
        whole * 1e3,
        plane_bytes as f64 / whole / 1e6,
        core * 1e3,
        core_bytes as f64 / core / 1e6,
        zstd_only * 1e3
    );
}

/// The codec-1 decoder as it was before the zero terms were skipped (every
/// block with an AC level through all 128 row sums, per-call zstd context):
/// the same codes, timed beside the current one in
/// [`error_budget_decode_profile`].
fn former_unzigzag(z: u32) -> i32 {
    ((z >> 1) as i32) ^ -((z & 1) as i32)
}
fn former_inverse(f: &[[f32; 8]; 8], m: &[[f32; 8]; 8], out: &mut [[f32; 8]; 8]) {
    let mut t = [[0f32; 8]; 8];
    for u in 0..8 {
        let mut acc = [0f32; 8];
        for v in 0..8 {
            let c = f[u][v];
            for x in 0..8 {
                acc[x] += c * m[v][x];
            }
        }
        t[u] = acc;
    }
    for (y, row) in out.iter_mut().enumerate() {
        let mut acc = [0f32; 8];
        for u in 0..8 {
            let c = m[u][y];
            for x in 0..8 {
                acc[x] += c * t[u][x];
            }
        }
        *row = acc;
    }
}
fn former_decode_planes(
    block: &[u8],
    planes: usize,
    w: usize,
    h: usize,
    bits: relume::model::Bits,
    group: &'static str,
    out: &mut [u16],
) -> Result<(), String> {
    let n = w * h;
    if out.len() != planes * n || n == 0 {
        return Err(format!("{} codes for {planes} planes of {w}×{h}", out.len()));
    }
    let limit = dct::max_stream_len(planes, w, h);
    let stream = zstd::bulk::decompress(block, limit).map_err(|e| e.to_string())?;
    let bad = |m: String| format!("{group} block (transform codec): {m}");
    if stream.len() < 5 * planes {
        return Err(bad(format!(
            "{} bytes cannot hold {planes} plane entries",
            stream.len()
        )));
    }
    let (bx, by) = (w.div_ceil(8), h.div_ceil(8));
    let nb = bx * by;
    let mut entries = Vec::with_capacity(planes);
    let mut expected = 5 * planes;
    for e in stream[..5 * planes].chunks_exact(5) {
        let step = f32::from_le_bytes([e[0], e[1], e[2], e[3]]);
        if !(step.is_finite() && step >= dct::MIN_STEP) {
            return Err(bad(format!(
                "step {step} is not a finite number ≥ {}",
                dct::MIN_STEP
            )));
        }
        if !(1..=3).contains(&e[4]) {
            return Err(bad(format!("{} bytes per coefficient (1, 2 or 3)", e[4])));
        }
        entries.push((step, e[4] as usize));
        expected += e[4] as usize * nb * 64;
    }
    if stream.len() != expected {
        return Err(bad(format!(
            "{} bytes of coefficients, the planes' widths need {}",
            stream.len() - 5 * planes,
            expected - 5 * planes
        )));
    }
    let m = dct::basis();
    let order = dct::frequency_order();
    let top = bits.max_code() as f32;
    let count = nb * 64;
    // frequency-major levels of one plane: level k of block b at k·nb + b
    let mut levels = vec![0i32; count];
    let mut at = 5 * planes;
    for (p, &(step, width)) in entries.iter().enumerate() {
        let bytes = &stream[at..at + width * count];
        at += width * count;
        match width {
            1 => levels
                .iter_mut()
                .zip(bytes)
                .for_each(|(l, &b0)| *l = former_unzigzag(b0 as u32)),
            2 => {
                let (lo, hi) = bytes.split_at(count);
                for ((l, &b0), &b1) in levels.iter_mut().zip(lo).zip(hi) {
                    *l = former_unzigzag(b0 as u32 | (b1 as u32) << 8);
                }
            }
            _ => {
                let (lo, rest) = bytes.split_at(count);
                let (mid, hi) = rest.split_at(count);
                for (((l, &b0), &b1), &b2) in levels.iter_mut().zip(lo).zip(mid).zip(hi) {
                    *l = former_unzigzag(b0 as u32 | (b1 as u32) << 8 | (b2 as u32) << 16);
                }
            }
        }
        // undo the DC prediction in raster order of the blocks
        let mut above = 0i32;
        for j in 0..by {
            let mut left = 0i32;
            for i in 0..bx {
                let b = j * bx + i;
                let pred = if i == 0 { above } else { left };
                let dc = levels[b] + pred; // both ≤ 2²¹ in magnitude: no overflow
                if dc.abs() > ((1 << 20) - 1) {
                    return Err(bad("a DC coefficient out of range".into()));
                }
                levels[b] = dc;
                if i == 0 {
                    above = dc;
                }
                left = dc;
            }
        }
        let plane = &mut out[p * n..(p + 1) * n];
        let mut f = [[0f32; 8]; 8];
        let mut b8 = [[0f32; 8]; 8];
        for j in 0..by {
            for i in 0..bx {
                let b = j * bx + i;
                let mut any_ac = 0i32;
                for (k, &(u, v)) in order.iter().enumerate() {
                    let q = levels[k * nb + b];
                    any_ac |= q * (k > 0) as i32;
                    f[u][v] = q as f32 * step;
                }
                if any_ac != 0 {
                    former_inverse(&f, &m, &mut b8);
                } else {
                    // the same sums with only F[0][0] non-zero: every other
                    // term is an exact zero, so this is bit-identical
                    let dc = f[0][0];
                    for (y, row) in b8.iter_mut().enumerate() {
                        for (x, v) in row.iter_mut().enumerate() {
                            *v = 0.0 + m[0][y] * (0.0 + dc * m[0][x]);
                        }
                    }
                }
                // round(v) clamped to the codes: floor(clamp(v) + ½), the
                // same as clamping floor(v + ½) since the bounds are integers
                let code = |v: f32| (v.clamp(0.0, top) + 0.5) as i32 as u16;
                let rows = 8.min(h - j * 8);
                let cols = 8.min(w - i * 8);
                for (y, row) in b8.iter().enumerate().take(rows) {
                    let dst = &mut plane[(j * 8 + y) * w + i * 8..][..cols];
                    if let Ok(dst) = <&mut [u16; 8]>::try_from(&mut *dst) {
                        for (d, &v) in dst.iter_mut().zip(row) {
                            *d = code(v);
                        }
                    } else {
                        for (d, &v) in dst.iter_mut().zip(row) {
                            *d = code(v);
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
