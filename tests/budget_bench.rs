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
                r.empty_share.map_or(String::new(), |s| format!("{:.2}%", 100.0 * s)),
            );
        }
    }
}
