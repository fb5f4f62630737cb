//! The model ladder (issue 19): every rung recovers its own model exactly
//! from float input and equals an independent f64 least-squares solve;
//! cross-validation assigns tiles to the rung they were rendered from;
//! ill-conditioned light sets drop terms with a report, never NaN.

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use relume::model::ladder::{
    self, choose, cross_validate, cross_validate_refit, BaseColour, Basis, Chooser, CvOptions, FitOptions,
    LightBasis, Observations, Rung, TexelSet, TileCv, LADDER_BASIS,
};
use relume::model::{ColorMode, Image, LightDir, ValueSpace};
use relume::synth::{held_out_lights, spread_lights, LightFamily, Scene, SceneData};

/// Random coefficients of `rung` for one texel whose model stays positive
/// (a large constant term, small others) over the upper hemisphere.
fn random_texel(rung: Rung, rng: &mut rand::rngs::SmallRng) -> Vec<f32> {
    let basis = rung.basis();
    let m = basis.terms();
    // index and value of the constant term: PTM/poly a5 = 1, HSH H0 = 1/√(2π)
    let (constant, scale) = match basis {
        Basis::Hsh9 | Basis::Hsh16 => (0, (2.0 * std::f32::consts::PI).sqrt()),
        _ => (5, 1.0),
    };
    let lobe = |rng: &mut rand::rngs::SmallRng, level: f32| -> Vec<f32> {
        (0..m)
            .map(|j| {
                if j == constant {
                    level * scale
                } else {
                    rng.gen_range(-0.04..0.04)
                }
            })
            .collect()
    };
    let mut base: Vec<f32> = (0..3).map(|_| rng.gen_range(0.2..1.0)).collect();
    let mx = base.iter().cloned().fold(0.0, f32::max);
    base.iter_mut().for_each(|b| *b /= mx);
    match rung {
        Rung::Ptm | Rung::Lrgb(_) => [base, lobe(rng, 0.6)].concat(),
        Rung::TwoLobe(_) => [base, lobe(rng, 0.5), lobe(rng, 0.2)].concat(),
        Rung::Rgb(_) => [lobe(rng, 0.5), lobe(rng, 0.6), lobe(rng, 0.4)].concat(),
    }
}

/// f64 value of a texel's model at light l, from the definitions of
/// docs/MODEL.md §3 (not the evaluator under test).
fn model_value(rung: Rung, c: &[f32], l: &LightDir) -> [f64; 3] {
    let b = rung.basis().row(l);
    let m = b.len();
    let dot = |k: &[f32]| k.iter().zip(&b).map(|(x, y)| f64::from(*x) * y).sum::<f64>();
    match rung {
        Rung::Ptm | Rung::Lrgb(_) => {
            let f = dot(&c[3..3 + m]);
            [0, 1, 2].map(|ch| f64::from(c[ch]) * f)
        }
        Rung::TwoLobe(_) => {
            let (d, s) = (dot(&c[3..3 + m]), dot(&c[3 + m..3 + 2 * m]));
            [0, 1, 2].map(|ch| f64::from(c[ch]) * d + s)
        }
        Rung::Rgb(_) => [0, 1, 2].map(|ch| dot(&c[ch * m..(ch + 1) * m])),
    }
}

/// A w × h capture of per-texel models (row-major coefficient lists).
fn render(rung: Rung, texels: &[Vec<f32>], lights: &[LightDir]) -> Vec<Vec<f32>> {
    lights
        .iter()
        .map(|l| {
            texels
                .iter()
                .flat_map(|c| model_value(rung, c, l).map(|v| v as f32))
                .collect()
        })
        .collect()
}

fn all_rungs() -> Vec<Rung> {
    let mut r = vec![Rung::Ptm];
    for b in Basis::HIGHER {
        r.extend([Rung::Lrgb(b), Rung::TwoLobe(b), Rung::Rgb(b)]);
    }
    r
}

#[test]
fn hsh_basis_is_rtiviewers() {
    // the interchange's independent implementation (trigonometric) of the same functions
    for l in spread_lights(60) {
        let ours = Basis::Hsh16.row(&l);
        let theirs = relume::interchange::rti::hsh_basis(16, &l);
        for j in 0..16 {
            assert!(
                (ours[j] - theirs[j]).abs() < 1e-12,
                "H{j} at {l:?}: {} vs {}",
                ours[j],
                theirs[j]
            );
        }
        assert_eq!(Basis::Hsh9.row(&l)[..], ours[..9]);
    }
}

#[test]
fn poly_basis_is_the_documented_monomials() {
    let l = LightDir::new(0.3, -0.5, 0.8).unwrap();
    let (u, v) = (l.x, l.y);
    let want = [
        u * u,
        v * v,
        u * v,
        u,
        v,
        1.0,
        u * u * u,
        u * u * v,
        u * v * v,
        v * v * v,
        u.powi(4),
        u.powi(3) * v,
        u * u * v * v,
        u * v.powi(3),
        v.powi(4),
    ];
    let got = Basis::Poly4.row(&l);
    for j in 0..15 {
        assert!((got[j] - want[j]).abs() < 1e-15, "term {j}");
    }
    assert_eq!(Basis::Biquadratic.row(&l)[..], l.basis()[..]);
}

#[test]
fn every_rung_recovers_its_own_model() {
    let lights = spread_lights(40);
    let held = held_out_lights(8, 1, &lights);
    let (w, h) = (6u32, 5u32);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(19);
    for rung in all_rungs() {
        let texels: Vec<Vec<f32>> = (0..w * h).map(|_| random_texel(rung, &mut rng)).collect();
        let images = render(rung, &texels, &lights);
        let ambient: Vec<f32> = texels
            .iter()
            .flat_map(|c| match rung {
                Rung::Rgb(_) => [1.0, 1.0, 1.0],
                _ => [c[0], c[1], c[2]],
            })
            .collect();
        let obs = Observations::new(
            w,
            h,
            &lights,
            images.iter().map(|i| i.as_slice()).collect(),
            Some(&ambient),
        )
        .unwrap();
        for base in [BaseColour::Fitted, BaseColour::Ambient] {
            let f = ladder::fit(
                &obs,
                rung,
                &FitOptions {
                    base,
                    ..FitOptions::default()
                },
            )
            .unwrap();
            assert_eq!(
                f.report.conditioning.rank,
                rung.basis().terms(),
                "{}",
                rung.name()
            );
            // the coefficients themselves: exact whenever the base is the model's
            let exact_base = base == BaseColour::Ambient || !matches!(rung, Rung::TwoLobe(_));
            for (t, want) in texels.iter().enumerate() {
                let got = f.maps.texel(t);
                if exact_base {
                    for (j, (g, x)) in got.iter().zip(want).enumerate() {
                        assert!(
                            (g - x).abs() < 2e-5,
                            "{} {base:?} texel {t} coef {j}: {g} vs {x}",
                            rung.name()
                        );
                    }
                }
                // relit at held-out lights by the f32 evaluator: the model's values
                for l in &held {
                    let b = ladder::fit::basis_row_f32(rung, l);
                    let p = ladder::fit::eval_texel(rung, got, &b);
                    let truth = model_value(rung, want, l);
                    for ch in 0..3 {
                        assert!(
                            (f64::from(p[ch]) - truth[ch].max(0.0)).abs() < 2e-5,
                            "{} {base:?} texel {t}: {p:?} vs {truth:?}",
                            rung.name()
                        );
                    }
                }
            }
        }
    }
}

/// The independent reference: QR least squares of the stacked f64 system.
fn qr_solve(a: DMatrix<f64>, y: DVector<f64>) -> DVector<f64> {
    let qr = a.qr();
    let rhs = qr.q().transpose() * y;
    qr.r().solve_upper_triangular(&rhs).expect("full rank")
}

#[test]
fn every_rung_is_the_f64_least_squares_solution() {
    // noisy data no rung can fit exactly; ambient base, so every rung is a
    // plain linear least-squares problem in its coefficients
    let lights = spread_lights(40);
    let n = lights.len();
    let (w, h) = (4u32, 3u32);
    let texels = (w * h) as usize;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
    let images: Vec<Vec<f32>> = (0..n)
        .map(|_| (0..texels * 3).map(|_| rng.gen_range(0.0..1.0)).collect())
        .collect();
    let ambient: Vec<f32> = (0..texels * 3).map(|_| rng.gen_range(0.1..1.0)).collect();
    let obs = Observations::new(
        w,
        h,
        &lights,
        images.iter().map(|i| i.as_slice()).collect(),
        Some(&ambient),
    )
    .unwrap();
    let opts = FitOptions {
        base: BaseColour::Ambient,
        ..FitOptions::default()
    };
    for rung in all_rungs() {
        let basis = rung.basis();
        let m = basis.terms();
        let a = DMatrix::from_fn(n, m, |i, j| basis.row(&lights[i])[j]);
        let f = ladder::fit(&obs, rung, &opts).unwrap();
        for t in 0..texels {
            let amb = &ambient[t * 3..t * 3 + 3];
            let mx = amb[0].max(amb[1]).max(amb[2]);
            let base: Vec<f64> = amb.iter().map(|&v| f64::from(v / mx)).collect();
            let y = |ch: usize| DVector::from_fn(n, |i, _| f64::from(images[i][t * 3 + ch]));
            let stacked_y = DVector::from_fn(3 * n, |r, _| f64::from(images[r % n][t * 3 + r / n]));
            let want: Vec<f64> = match rung {
                Rung::Ptm | Rung::Lrgb(_) => {
                    let s = DMatrix::from_fn(3 * n, m, |r, j| base[r / n] * a[(r % n, j)]);
                    let k = qr_solve(s, stacked_y);
                    base.iter().copied().chain(k.iter().copied()).collect()
                }
                Rung::TwoLobe(_) => {
                    let s = DMatrix::from_fn(3 * n, 2 * m, |r, j| {
                        if j < m {
                            base[r / n] * a[(r % n, j)]
                        } else {
                            a[(r % n, j - m)]
                        }
                    });
                    let k = qr_solve(s, stacked_y);
                    base.iter().copied().chain(k.iter().copied()).collect()
                }
                Rung::Rgb(_) => (0..3)
                    .flat_map(|ch| qr_solve(a.clone(), y(ch)).iter().copied().collect::<Vec<_>>())
                    .collect(),
            };
            let got = f.maps.texel(t);
            let scale = want.iter().fold(1f64, |s, v| s.max(v.abs()));
            for (j, (g, x)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (f64::from(*g) - x).abs() < 1e-4 * scale,
                    "{} texel {t} coef {j}: {g} vs {x}",
                    rung.name()
                );
            }
        }
    }
}

#[test]
fn rung_one_is_todays_fit() {
    // the same float capture through model::fit_images (mode fit) and rung 1
    let scene = SceneData::new(Scene::Bumps, 24, 24, 1);
    let lights = spread_lights(40);
    let rendered: Vec<Vec<f32>> = lights.iter().map(|l| scene.render(l)).collect();
    let images: Vec<Image> = rendered
        .iter()
        .map(|d| Image::rgb_f32(24, 24, d.clone()))
        .collect();
    let today =
        relume::model::fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
    let obs = Observations::new(
        24,
        24,
        &lights,
        rendered.iter().map(|i| i.as_slice()).collect(),
        None,
    )
    .unwrap();
    let ours = ladder::fit(&obs, Rung::Ptm, &FitOptions::default()).unwrap();
    let region = relume::model::Region::full(24, 24);
    for l in held_out_lights(8, 1, &lights) {
        let a = relume::model::relight_float(&today.maps, region, &l, 1.0)
            .unwrap()
            .rgb;
        let b = ours.maps.relight(&l);
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-4, "rung 1 differs from model::fit by {worst}");
    }
}

/// A 64² capture whose four 32² tiles are rendered from rungs 1–4 of `basis`.
fn four_tile_capture(basis: Basis, lights: &[LightDir]) -> (Vec<Vec<f32>>, [Rung; 4]) {
    let rungs = Rung::ladder(basis);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
    let models: Vec<Vec<Vec<f32>>> = rungs
        .iter()
        .map(|&r| (0..32 * 32).map(|_| random_texel(r, &mut rng)).collect())
        .collect();
    let images = lights
        .iter()
        .map(|l| {
            let mut img = vec![0f32; 64 * 64 * 3];
            for y in 0..64 {
                for x in 0..64 {
                    let tile = (y / 32) * 2 + x / 32;
                    let c = &models[tile][(y % 32) * 32 + x % 32];
                    let v = model_value(rungs[tile], c, l);
                    img[(y * 64 + x) * 3..(y * 64 + x) * 3 + 3].copy_from_slice(&v.map(|v| v as f32));
                }
            }
            img
        })
        .collect();
    (images, rungs)
}

#[test]
fn cross_validation_assigns_each_tile_its_rung() {
    let lights = spread_lights(40);
    for basis in [LADDER_BASIS, Basis::Poly4] {
        let (images, rungs) = four_tile_capture(basis, &lights);
        let obs = Observations::new(
            64,
            64,
            &lights,
            images.iter().map(|i| i.as_slice()).collect(),
            None,
        )
        .unwrap();
        let opts = CvOptions {
            tile: 32,
            stride: 1,
            ..CvOptions::default()
        };
        let cv = cross_validate(&obs, &rungs, &opts).unwrap();
        assert_eq!(cv.len(), 4);
        for (t, tile) in cv.iter().enumerate() {
            // no budget: only the best rungs (within the CV noise) are admissible
            let rule = Chooser {
                budget: 0.0,
                ..Chooser::default()
            };
            let chosen = choose(tile, &rule).unwrap();
            let own = tile.errors[t].1;
            let got = tile.errors.iter().find(|(r, _)| *r == chosen).unwrap().1;
            assert!(
                chosen == rungs[t] || got <= own * 1.02,
                "{basis:?} tile {t} (rung {}) chose {} (CV {:?})",
                rungs[t].name(),
                chosen.name(),
                tile.errors
            );
            // the lower rungs cannot follow it
            for below in &tile.errors[..t] {
                assert!(below.1 > 1e-3, "{basis:?} tile {t}: {:?}", tile.errors);
            }
            assert!(own < 1e-5, "{basis:?} tile {t}: own rung CV {own}");
        }
    }
}

/// 8-bit captures (as a PNG capture holds them) of a w × h image at `lights`.
fn quantised(images: Vec<Vec<f32>>) -> Vec<Vec<f32>> {
    images
        .into_iter()
        .map(|img| {
            img.into_iter()
                .map(|v| f32::from(relume::synth::quantise8(v)) / 255.0)
                .collect()
        })
        .collect()
}

#[test]
fn a_matte_tile_stays_on_rung_one() {
    // a matte tile: colour × a smooth biquadratic luminance (rung 1's model),
    // captured as 8-bit codes; the higher rungs can only fit the rounding
    let lights = spread_lights(40);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
    let texels: Vec<Vec<f32>> = (0..64 * 64).map(|_| random_texel(Rung::Ptm, &mut rng)).collect();
    let images = quantised(render(Rung::Ptm, &texels, &lights));
    let obs = Observations::new(
        64,
        64,
        &lights,
        images.iter().map(|i| i.as_slice()).collect(),
        None,
    )
    .unwrap();
    let rungs = Rung::ladder(LADDER_BASIS);
    let opts = CvOptions {
        tile: 64,
        stride: 1,
        ..CvOptions::default()
    };
    let cv = cross_validate(&obs, &rungs, &opts).unwrap();
    let chosen = choose(&cv[0], &Chooser::default()).unwrap();
    assert_eq!(chosen, Rung::Ptm, "{:?}", cv[0].errors);
    // rung 1's held-out error is the 8-bit rounding's (1/√12 code ≈ 0.29)
    assert!(cv[0].errors[0].1 * 255.0 < 0.35, "{:?}", cv[0].errors);
}

#[test]
fn the_lambertian_scene_climbs_to_rung_two() {
    // max(0, n·l) is linear in lz = √(1 − lu² − lv²), which the biquadratic
    // in (lu, lv) cannot follow and the HSH can: measured, not matte for rung 1
    let lights = spread_lights(40);
    let scene = SceneData::new(Scene::Lambert, 64, 64, 1);
    let images = quantised(lights.iter().map(|l| scene.render(l)).collect());
    let obs = Observations::new(
        64,
        64,
        &lights,
        images.iter().map(|i| i.as_slice()).collect(),
        None,
    )
    .unwrap();
    let opts = CvOptions {
        tile: 64,
        stride: 1,
        ..CvOptions::default()
    };
    let cv = cross_validate(&obs, &Rung::ladder(LADDER_BASIS), &opts).unwrap();
    let e = &cv[0].errors;
    assert_eq!(
        choose(&cv[0], &Chooser::default()),
        Some(Rung::Lrgb(LADDER_BASIS)),
        "{e:?}"
    );
    assert!(e[0].1 > 10.0 * e[1].1, "{e:?}");
}

/// Largest relative difference of two CV reports' tile errors and per-light MSEs.
fn cv_difference(a: &[TileCv], b: &[TileCv], rung: Option<usize>) -> f64 {
    let mut worst = 0f64;
    for (x, y) in a.iter().zip(b) {
        assert_eq!((x.tile, x.texels), (y.tile, y.texels));
        for i in 0..x.errors.len() {
            if rung.is_some_and(|r| r != i) {
                continue;
            }
            worst = worst.max((x.errors[i].1 - y.errors[i].1).abs() / y.errors[i].1);
            for (p, q) in x.light_mse[i].iter().zip(&y.light_mse[i]) {
                worst = worst.max((p - q).abs() / q);
            }
        }
    }
    worst
}

#[test]
fn cross_validation_without_refits_equals_the_refits() {
    // 8-bit captures of the four rungs' models, so every rung has a held-out
    // error to compare; with the ambient base the base is the same in both
    // paths and the hat-matrix identity is exact (up to f32 rounding)
    let lights = spread_lights(40);
    let (images, rungs) = four_tile_capture(LADDER_BASIS, &lights);
    let images = quantised(images);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(17);
    let ambient: Vec<f32> = (0..64 * 64 * 3).map(|_| rng.gen_range(0.1..1.0)).collect();
    let obs = Observations::new(
        64,
        64,
        &lights,
        images.iter().map(|i| i.as_slice()).collect(),
        Some(&ambient),
    )
    .unwrap();
    for stride in [1, 3] {
        for base in [BaseColour::Ambient, BaseColour::Fitted] {
            let opts = CvOptions {
                tile: 32,
                stride,
                fit: FitOptions {
                    base,
                    ..FitOptions::default()
                },
                ..CvOptions::default()
            };
            let fast = cross_validate(&obs, &rungs, &opts).unwrap();
            let refit = cross_validate_refit(&obs, &rungs, &opts).unwrap();
            assert!(fast.iter().all(|t| !t.refit) && refit.iter().all(|t| t.refit));
            assert!(
                fast.iter().all(|t| t.errors.iter().all(|e| e.1 > 1e-4)),
                "{fast:?}"
            );
            for (x, y) in fast.iter().zip(&refit) {
                assert_eq!(x.bytes, y.bytes, "the same all-lights fits are coded");
            }
            match base {
                BaseColour::Ambient => {
                    let d = cv_difference(&fast, &refit, None);
                    assert!(d < 1e-4, "stride {stride}: relative difference {d}");
                }
                BaseColour::Fitted => {
                    // rung 4 has no base: exact; rungs 1–3 hold the
                    // all-lights base instead of refitting it per fold
                    let d = cv_difference(&fast, &refit, Some(3));
                    assert!(d < 1e-4, "stride {stride}: rung 4 differs by {d}");
                    // (the tile errors; a single light's MSE differs more)
                    for (x, y) in fast.iter().zip(&refit) {
                        for (a, b) in x.errors.iter().zip(&y.errors) {
                            let d = (a.1 - b.1).abs() / b.1;
                            assert!(d < 0.05, "stride {stride}: fitted bases differ by {d}");
                        }
                    }
                }
            }
        }
    }
    // 16 lights: a fold's 12 training lights cannot fit 16 HSH terms, so
    // the identity does not apply and the refits are used
    let few = spread_lights(16);
    let (images, rungs) = four_tile_capture(LADDER_BASIS, &few);
    let obs = Observations::new(64, 64, &few, images.iter().map(|i| i.as_slice()).collect(), None).unwrap();
    let opts = CvOptions {
        tile: 32,
        ..CvOptions::default()
    };
    let fast = cross_validate(&obs, &rungs, &opts).unwrap();
    assert!(fast.iter().all(|t| t.refit));
    let refit = cross_validate_refit(&obs, &rungs, &opts).unwrap();
    // the same computation; only the parallel sums' order may differ
    assert!(cv_difference(&fast, &refit, None) < 1e-9);
}

#[test]
fn the_chooser_takes_the_fewest_bytes_within_budget_or_tolerance() {
    let tile = |errors: [f64; 3], light_mse: [[f64; 3]; 3], bytes: [f64; 3]| TileCv {
        tile: TexelSet::full(4, 4),
        texels: 16,
        errors: [Rung::Ptm, Rung::Lrgb(LADDER_BASIS), Rung::TwoLobe(LADDER_BASIS)]
            .into_iter()
            .zip(errors.map(|e| e / 255.0))
            .collect(),
        light_mse: light_mse
            .iter()
            .map(|f| f.iter().map(|e| e / (255.0 * 255.0)).collect())
            .collect(),
        bytes: bytes.to_vec(),
        refit: false,
    };
    let rule = Chooser::default();
    // rung 1 within the budget of 1: the cheapest admissible
    let t = tile([0.9, 0.3, 0.2], [[0.8, 0.8, 0.83]; 3], [2.0, 5.0, 9.0]);
    assert_eq!(choose(&t, &rule), Some(Rung::Ptm));
    // none within the budget: rung 3 is best and rung 2 within 2% of it
    let t = tile([4.0, 3.05, 3.0], [[16.0; 3], [9.3; 3], [9.0; 3]], [2.0, 5.0, 9.0]);
    assert_eq!(choose(&t, &rule), Some(Rung::Lrgb(LADDER_BASIS)));
    // 3.3% worse is a real gain, however the per-light differences scatter
    let t = tile(
        [4.0, 3.1, 3.0],
        [[16.0; 3], [8.0, 12.0, 10.0], [9.0; 3]],
        [2.0, 5.0, 9.0],
    );
    assert_eq!(choose(&t, &rule), Some(Rung::TwoLobe(LADDER_BASIS)));
}

#[test]
fn ill_conditioned_light_sets_drop_terms_never_nan() {
    let mut near_duplicates = spread_lights(6);
    for l in spread_lights(6) {
        near_duplicates.push(LightDir::new(l.x + 1e-9, l.y, l.z).unwrap());
    }
    let sets: Vec<(&str, Vec<LightDir>)> = vec![
        ("ring", LightFamily::Ring.lights(40, 1).unwrap()),
        ("zenith", LightFamily::Zenith.lights(40, 1).unwrap()),
        ("few", spread_lights(5)),
        ("near duplicates", near_duplicates),
    ];
    let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
    for (name, lights) in sets {
        let n = lights.len();
        let images: Vec<Vec<f32>> = (0..n)
            .map(|_| (0..4 * 4 * 3).map(|_| rng.gen_range(0.0..1.0)).collect())
            .collect();
        let obs =
            Observations::new(4, 4, &lights, images.iter().map(|i| i.as_slice()).collect(), None).unwrap();
        for rung in all_rungs() {
            let f = ladder::fit(&obs, rung, &FitOptions::default()).unwrap();
            let c = &f.report.conditioning;
            let m = rung.basis().terms();
            if m > 6 && name != "zenith" || name == "ring" || name == "few" {
                assert!(c.rank < m, "{name} {}: rank {} of {m}", rung.name(), c.rank);
                assert!(!c.dropped.is_empty() && c.dropped.iter().all(|d| !d.terms.is_empty()));
            }
            assert!(c.condition_number.is_finite() && c.condition_number <= 1e6 * 1.0001);
            assert!(
                f.maps.coefs.iter().all(|v| v.is_finite()),
                "{name} {}: NaN",
                rung.name()
            );
            let l = LightDir::new(0.2, 0.1, 0.9).unwrap();
            assert!(f.maps.relight(&l).iter().all(|v| v.is_finite()));
        }
        let cv = cross_validate(
            &obs,
            &Rung::ladder(LADDER_BASIS),
            &CvOptions {
                tile: 4,
                stride: 1,
                folds: 2,
                ..CvOptions::default()
            },
        )
        .unwrap();
        assert!(
            cv.iter().all(|t| t.errors.iter().all(|e| e.1.is_finite())),
            "{name}: {cv:?}"
        );
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let lights = spread_lights(8);
    let img = vec![0f32; 4 * 4 * 3];
    let short = vec![0f32; 5];
    assert!(Observations::new(4, 4, &lights, vec![&img; 7], None).is_err());
    assert!(Observations::new(4, 4, &lights, vec![&short; 8], None).is_err());
    assert!(Observations::new(0, 4, &lights, vec![&img; 8], None).is_err());
    let obs = Observations::new(4, 4, &lights, vec![&img; 8], None).unwrap();
    let all: Vec<usize> = (0..8).collect();
    let opts = FitOptions::default();
    assert!(ladder::fit_rungs(&obs, &[Rung::Ptm], &all, TexelSet::region(2, 2, 3, 1), &opts).is_err());
    assert!(ladder::fit_rungs(&obs, &[Rung::Ptm], &[9], TexelSet::full(4, 4), &opts).is_err());
    let amb = FitOptions {
        base: BaseColour::Ambient,
        ..opts
    };
    assert!(ladder::fit(&obs, Rung::Ptm, &amb).is_err());
    let cv = |folds| {
        cross_validate(
            &obs,
            &[Rung::Ptm],
            &CvOptions {
                folds,
                ..CvOptions::default()
            },
        )
    };
    assert!(cv(1).is_err() && cv(9).is_err() && cv(2).is_ok());
}

#[test]
fn bench_ladder_smoke_at_64() {
    let mut b = relume::bench::ladder::LadderBench::new(64);
    b.reps = 1;
    let r = relume::bench::ladder::run(&b, &|_| {}).unwrap();
    // 3 scenes × (4 rungs + auto)
    assert_eq!(r.rows.len(), 15);
    assert!(r
        .rows
        .iter()
        .all(|row| row.held_rmse.is_finite() && row.fit_s > 0.0));
    let md = relume::bench::ladder::markdown(&r, &b);
    assert!(md.contains("measured elsewhere") && md.contains("| bumps | auto |"));
}
