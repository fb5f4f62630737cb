//! The error-budget benchmark (issue 17), run by hand:
//! `cargo test --release --test budget_bench -- --ignored --nocapture`
//! (`RELUME_BUDGET_SIZE` sets the side, default 1024). Prints a markdown
//! table: bytes per texel of the whole archive against held-out RMSE per
//! storage setting, with encode/decode times against their floors. Asserts
//! nothing about times; the ignored test only checks the rows are complete.

use relume::bench::sweep::{budget_rows, BudgetScene, BUDGETS};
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
    println!("| scene | setting | B/texel | held-out RMSE | added RMSE (held-out) | added RMSE (G, level 0) | encode s (× floor) | decode s (× floor) | decode MB/s | empty half |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for scene in scenes {
        let rows = budget_rows(scene, size, 8, &BUDGETS, 3).unwrap();
        assert_eq!(rows.len(), 1 + BUDGETS.len());
        for r in rows {
            println!(
                "| {} | {} | {:.3} | {:.2} | {:.2} | {:.2} | {:.3} ({:.1}) | {:.3} ({:.1}) | {:.0} | {} |",
                r.scene,
                r.setting,
                r.bytes_per_texel,
                r.heldout_rmse,
                r.added_rmse,
                r.g_rmse,
                r.encode_s,
                r.encode_s / r.encode_floor_s,
                r.decode_s,
                r.decode_s / r.decode_floor_s,
                r.decode_mb_s,
                r.empty_share
                    .map_or(String::new(), |s| format!("{:.2}%", 100.0 * s)),
            );
        }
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
