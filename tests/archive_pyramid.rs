//! Mip pyramid: level maths, the odd-size box filter, and the accuracy of the
//! coefficient-space filters measured by relighting.

#![allow(clippy::needless_range_loop)]

mod archive_common;

use relume::model::FloatMaps;
use relume::pyramid::{self, level_count, level_size, levels, mip_error, reduce_maps, MipFilter};

fn sizes(w: u32, h: u32) -> Vec<(u32, u32)> {
    levels(w, h).map(|l| (l.width, l.height)).collect()
}

#[test]
fn level_sizes_are_exact() {
    assert_eq!(sizes(1, 1), vec![(1, 1)]);
    assert_eq!(sizes(3, 5), vec![(3, 5), (2, 3), (1, 2), (1, 1)]);
    assert_eq!(
        sizes(1000, 17),
        vec![
            (1000, 17),
            (500, 9),
            (250, 5),
            (125, 3),
            (63, 2),
            (32, 1),
            (16, 1),
            (8, 1),
            (4, 1),
            (2, 1),
            (1, 1)
        ]
    );
    assert_eq!(sizes(2, 1), vec![(2, 1), (1, 1)]);
    assert_eq!(
        (
            level_count(1, 1),
            level_count(3, 5),
            level_count(1000, 17),
            level_count(2, 1)
        ),
        (1, 4, 11, 2)
    );
    assert_eq!(level_size(1000, 17, 3), (125, 3));
    let l: Vec<u32> = levels(3, 5).map(|l| l.level).collect();
    assert_eq!(l, vec![0, 1, 2, 3]);
}

/// Colour constant, so K = base·kᵀ is rank 1 and both filters are linear in k.
fn linear_field(w: u32, h: u32) -> FloatMaps {
    let mut m = FloatMaps::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let t = (y * w + x) as usize;
            m.color[t * 3..t * 3 + 3].copy_from_slice(&[1.0, 0.5, 0.25]);
            let (fx, fy) = (x as f32, y as f32);
            m.coef[t * 6..t * 6 + 6].copy_from_slice(&[
                0.1 * fx,
                -0.2 * fy,
                0.05,
                fx + 10.0 * fy,
                3.0,
                100.0 + fx,
            ]);
        }
    }
    m
}

#[test]
fn odd_sizes_count_every_texel_once() {
    for filter in [MipFilter::Refactor, MipFilter::Naive] {
        for (w, h) in [(5, 3), (7, 1), (1, 6), (2, 2), (9, 9)] {
            let child = linear_field(w, h);
            let parent = reduce_maps(&child, filter);
            assert_eq!((parent.width, parent.height), (w.div_ceil(2), h.div_ceil(2)));
            // children of parent (px, py): columns 2px, 2px+1 and rows 2py, 2py+1 that exist
            let mut weight_sum = 0usize;
            let mut weighted = [0f64; 6];
            for py in 0..parent.height {
                for px in 0..parent.width {
                    let nx = (2 * px + 2).min(w) - 2 * px;
                    let ny = (2 * py + 2).min(h) - 2 * py;
                    let n = (nx * ny) as usize;
                    weight_sum += n;
                    let t = (py * parent.width + px) as usize;
                    assert_eq!(
                        &parent.color[t * 3..t * 3 + 3],
                        &[1.0, 0.5, 0.25],
                        "{filter:?} {w}×{h}"
                    );
                    for j in 0..6 {
                        weighted[j] += n as f64 * parent.coef[t * 6 + j] as f64;
                    }
                    // a field linear in x, y averages to its value at the children's centroid
                    let cx = 2.0 * px as f32 + (nx as f32 - 1.0) / 2.0;
                    let cy = 2.0 * py as f32 + (ny as f32 - 1.0) / 2.0;
                    let k3 = parent.coef[t * 6 + 3];
                    assert!(
                        (k3 - (cx + 10.0 * cy)).abs() < 1e-4,
                        "{filter:?} {w}×{h} ({px},{py}): {k3}"
                    );
                }
            }
            assert_eq!(weight_sum, (w * h) as usize);
            for j in 0..6 {
                let total: f64 = child.coef.iter().skip(j).step_by(6).map(|&v| v as f64).sum();
                assert!(
                    (weighted[j] - total).abs() <= 1e-4 * total.abs().max(1.0),
                    "{filter:?} {w}×{h} k{j}: {} vs {total}",
                    weighted[j]
                );
            }
        }
    }
}

#[test]
fn residual_pyramid_is_rms_and_optional() {
    let m = linear_field(3, 2);
    let residual = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let p = pyramid::build(&m, &residual, MipFilter::Refactor);
    assert_eq!(p.levels.len(), 3);
    assert_eq!(p.residual.len(), 3);
    assert_eq!(p.levels[0], m);
    // level 1 is 2×1: (1,2,4,5) and (3,6)
    let want = [
        ((1.0f32 + 4.0 + 16.0 + 25.0) / 4.0).sqrt(),
        ((9.0f32 + 36.0) / 2.0).sqrt(),
    ];
    assert!((p.residual[1][0] - want[0]).abs() < 1e-6 && (p.residual[1][1] - want[1]).abs() < 1e-6);
    let all = ((1..=6).map(|v| (v * v) as f32).sum::<f32>() / 6.0).sqrt();
    let top = ((want[0] * want[0] + want[1] * want[1]) / 2.0).sqrt();
    assert!(
        (p.residual[2][0] - top).abs() < 1e-5,
        "{} vs {top} (all-texel rms {all})",
        p.residual[2][0]
    );
    let none = pyramid::build(&m, &[], MipFilter::Naive);
    assert!(none.residual.is_empty() && none.residual_quant(relume::model::Bits::B8).is_none());
}

#[test]
fn refactor_beats_naive_and_meets_the_bound() {
    let lights = archive_common::held_out_lights(24, 11);
    for (seed, (w, h)) in [(1u64, (128u32, 96u32)), (2, (97, 61))] {
        let maps = archive_common::bump_maps(w, h, seed, true);
        let refactor = pyramid::build(&maps, &[], MipFilter::Refactor);
        let naive = pyramid::build(&maps, &[], MipFilter::Naive);
        for level in 1..=4u32 {
            let r = mip_error(&refactor.levels, level, &lights);
            let n = mip_error(&naive.levels, level, &lights);
            println!("{w}×{h} level {level}: refactor {r:.4}, naive {n:.4}");
            assert!(r <= 1.0, "{w}×{h} level {level}: refactor RMSE {r}");
            assert!(r < n, "{w}×{h} level {level}: refactor {r} vs naive {n}");
        }
        // level 0 against itself is exact
        assert_eq!(mip_error(&refactor.levels, 0, &lights), 0.0);
    }
}

/// Not a test: how the error grows with how strongly colour follows the bumps.
#[test]
#[ignore]
fn report_error_against_tint() {
    let lights = archive_common::held_out_lights(24, 11);
    for tint in [0.0, 0.02, 0.05, 0.1, 0.25] {
        let maps = archive_common::bump_maps_tinted(128, 96, 1, tint);
        let r = pyramid::build(&maps, &[], MipFilter::Refactor);
        let n = pyramid::build(&maps, &[], MipFilter::Naive);
        let e: Vec<String> = (1..=4u32)
            .map(|l| {
                format!(
                    "L{l} {:.3}/{:.3}",
                    mip_error(&r.levels, l, &lights),
                    mip_error(&n.levels, l, &lights)
                )
            })
            .collect();
        println!("tint ±{tint}: refactor/naive {}", e.join(", "));
    }
}

#[test]
fn uniform_colour_makes_both_filters_exact() {
    // with one colour everywhere K is rank 1 per texel and averages exactly
    let mut maps = archive_common::bump_maps(40, 24, 5, false);
    for t in 0..maps.texels() {
        maps.color[t * 3..t * 3 + 3].copy_from_slice(&[0.3, 1.0, 0.6]);
    }
    let lights = archive_common::held_out_lights(8, 3);
    for filter in [MipFilter::Refactor, MipFilter::Naive] {
        let p = pyramid::build(&maps, &[], filter);
        for level in 1..p.levels.len() as u32 {
            let e = mip_error(&p.levels, level, &lights);
            assert!(e < 1e-3, "{filter:?} level {level}: {e}");
        }
    }
}

/// Issue 3's target on the `relume synth` bump scene (and the slippery one,
/// whose colour varies with its shading): fitted from 8-bit photos under the 40
/// training lights, relit level L within 1.0 RMSE (8-bit units) of level 0
/// relit and block-averaged, over held-out lights, and closer than the naive
/// filter.
#[test]
fn synth_scenes_meet_the_mip_target_and_refactor_beats_naive() {
    use relume::bench::archive::{fit_variant, mip_table, Variant};
    use relume::synth::{held_out_lights, Scene};
    for scene in [Scene::Bumps, Scene::Slippery] {
        let (lights, fit) = fit_variant(
            Variant {
                scene,
                right_half_empty: false,
            },
            128,
        )
        .unwrap();
        let held = held_out_lights(16, 7, &lights);
        let rows = mip_table(&fit, &held, 4);
        assert_eq!(rows.len(), 4);
        for r in &rows {
            println!(
                "{} L{}: refactor {:.5}, naive {:.5}",
                scene.name(),
                r.level,
                r.refactor,
                r.naive
            );
            assert!(
                r.refactor <= 1.0,
                "{} level {}: {}",
                scene.name(),
                r.level,
                r.refactor
            );
            assert!(
                r.refactor < r.naive,
                "{} level {}: {} vs naive {}",
                scene.name(),
                r.level,
                r.refactor,
                r.naive
            );
        }
    }
}
