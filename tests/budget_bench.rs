//! The error-budget benchmark (issue 17), run by hand:
//! `cargo test --release --test budget_bench -- --ignored --nocapture`
//! (`RELUME_BUDGET_SIZE` sets the side, default 1024; `RELUME_BUDGET_SVG` a
//! path for the Pareto plot, `relume bench sweep`'s `storage_pareto.svg`).
//! Prints a markdown table: bytes per texel of the whole archive against
//! held-out RMSE per storage setting, with encode/decode times against their
//! floors. Asserts nothing about times; the ignored test only checks the
//! rows are complete.

use relume::bench::sweep::{
    budget_markdown, budget_rows, write_budget_pareto, BudgetScene, BUDGETS, PARETO_SCENES,
};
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
        let rows = budget_rows(scene, size, 8, &BUDGETS, 3).unwrap();
        assert_eq!(rows.len(), 1 + BUDGETS.len());
        if let BudgetScene::Synth(s) = scene {
            if PARETO_SCENES.contains(&s) {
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
