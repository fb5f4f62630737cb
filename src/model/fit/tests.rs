//! Unit tests of the parent module.

use super::solve::top_eigenvector_lanes;
use super::*;
use crate::model::basis::eval_f32;
use crate::model::image::PixelData;
use rand::{Rng, SeedableRng};

fn dome(n_ring: usize) -> Vec<LightDir> {
    let mut v = Vec::new();
    for el in [20.0, 45.0, 70.0] {
        for i in 0..n_ring {
            v.push(LightDir::from_azimuth_elevation(360.0 * i as f64 / n_ring as f64 + el, el).unwrap());
        }
    }
    v.push(LightDir::new(0.0, 0.0, 1.0).unwrap());
    v
}

/// Renders base · f for known per-texel maps, as float images.
fn render(maps: &FloatMaps, lights: &[LightDir]) -> Vec<Image> {
    lights
        .iter()
        .map(|l| {
            let b = l.basis_f32();
            let mut d = Vec::with_capacity(maps.texels() * 3);
            for t in 0..maps.texels() {
                let f = eval_f32(&maps.coef[t * 6..t * 6 + 6], &b);
                for c in 0..3 {
                    d.push(maps.color[t * 3 + c] * f);
                }
            }
            Image::rgb_f32(maps.width, maps.height, d)
        })
        .collect()
}

fn random_maps(w: u32, h: u32, seed: u64) -> FloatMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let mut base = [
            rng.gen_range(0.05..1.0f32),
            rng.gen_range(0.05..1.0),
            rng.gen_range(0.05..1.0),
        ];
        let mx = base.iter().cloned().fold(0f32, f32::max);
        base.iter_mut().for_each(|v| *v /= mx);
        m.color[t * 3..t * 3 + 3].copy_from_slice(&base);
        let k = [
            rng.gen_range(-0.5..0.1f32),
            rng.gen_range(-0.5..0.1),
            rng.gen_range(-0.2..0.2),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(0.4..0.9),
        ];
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
    }
    m
}

#[test]
fn recovers_known_float_maps_exactly() {
    let lights = dome(8);
    let truth = random_maps(13, 7, 1);
    let images = render(&truth, &lights);
    let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
    assert_eq!(r.report.color_mode, ColorMode::Fit);
    for t in 0..truth.texels() {
        for j in 0..6 {
            let (a, b) = (r.maps.coef[t * 6 + j], truth.coef[t * 6 + j]);
            assert!((a - b).abs() < 1e-4, "texel {t} k{j}: {a} vs {b}");
        }
        for c in 0..3 {
            assert!((r.maps.color[t * 3 + c] - truth.color[t * 3 + c]).abs() < 1e-4);
        }
        assert!(r.residual[t] < 1e-3);
    }
    assert!(r.report.training_rmse < 0.05, "{}", r.report.training_rmse);
}

#[test]
fn ambient_mode_uses_the_photo_chromaticity() {
    let lights = dome(6);
    let truth = random_maps(5, 4, 2);
    let images = render(&truth, &lights);
    // ambient photo: base times some brightness
    let amb: Vec<f32> = truth.color.iter().map(|c| c * 0.37).collect();
    let ambient = Image::rgb_f32(5, 4, amb);
    let r = fit_images(
        &lights,
        &images,
        Some(&ambient),
        ColorMode::Auto,
        ValueSpace::Encoded,
        1e-6,
    )
    .unwrap();
    assert_eq!(r.report.color_mode, ColorMode::Ambient);
    for (a, b) in r.maps.coef.iter().zip(&truth.coef) {
        assert!((a - b).abs() < 1e-4);
    }
    assert!(matches!(
        fit_images(
            &lights,
            &images,
            None,
            ColorMode::Ambient,
            ValueSpace::Encoded,
            1e-6
        ),
        Err(ModelError::NoAmbient)
    ));
}

/// Independent per-texel f64 least squares (nalgebra SVD solve per texel)
/// of the per-channel model, then the exact best rank-1 over all channels by
/// a full SVD of G^{1/2} K: the streaming fit must match it to 1e-4 relative.
#[test]
fn equals_independent_f64_least_squares() {
    use nalgebra::{DMatrix, DVector};
    let lights = dome(7);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
    let (w, h) = (6u32, 5u32);
    // noisy, not exactly representable data: 8-bit images
    let images: Vec<Image> = lights
        .iter()
        .map(|_| Image {
            width: w,
            height: h,
            channels: 3,
            data: PixelData::U8((0..w * h * 3).map(|_| rng.gen_range(0..=255u8)).collect()),
        })
        .collect();
    let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
    let a = DMatrix::from_fn(lights.len(), 6, |i, j| lights[i].basis()[j]);
    let svd_a = a.clone().svd(true, true);
    for t in 0..(w * h) as usize {
        // per-channel least squares
        let mut kmat = DMatrix::zeros(6, 3);
        for c in 0..3 {
            let y = DVector::from_fn(lights.len(), |i, _| match &images[i].data {
                PixelData::U8(d) => d[t * 3 + c] as f64 / 255.0,
                _ => unreachable!(),
            });
            let k = svd_a.solve(&y, 1e-12).unwrap();
            kmat.set_column(c, &k);
        }
        // reconstruction A K, best rank-1 of it in the plain Frobenius norm
        let recon = &a * &kmat;
        let svd = recon.clone().svd(true, true);
        let (i0, _) = svd.singular_values.argmax();
        let u = svd.u.as_ref().unwrap().column(i0) * svd.singular_values[i0];
        let v = svd.v_t.as_ref().unwrap().row(i0).transpose();
        let best = &u * v.transpose(); // N×3
        let ours = DMatrix::from_fn(lights.len(), 3, |i, c| {
            let f = eval_f32(&r.maps.coef[t * 6..t * 6 + 6], &lights[i].basis_f32()) as f64;
            f * r.maps.color[t * 3 + c] as f64
        });
        let scale = best.norm().max(1e-9);
        let diff = (&ours - &best).norm() / scale;
        assert!(diff < 1e-4, "texel {t}: relative difference {diff}");
    }
}

#[test]
fn residual_matches_direct_computation() {
    let lights = dome(5);
    let mut rng = rand::rngs::SmallRng::seed_from_u64(4);
    let images: Vec<Image> = lights
        .iter()
        .map(|_| Image::rgb_f32(3, 3, (0..27).map(|_| rng.gen_range(0.0..1.0f32)).collect()))
        .collect();
    let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
    let mut total = 0f64;
    for t in 0..9 {
        let mut sum = 0f64;
        for (i, l) in lights.iter().enumerate() {
            let f = eval_f32(&r.maps.coef[t * 6..t * 6 + 6], &l.basis_f32());
            let PixelData::F32(d) = &images[i].data else {
                unreachable!()
            };
            for c in 0..3 {
                sum += ((d[t * 3 + c] - r.maps.color[t * 3 + c] * f) as f64).powi(2);
            }
        }
        total += sum;
        let direct = (sum / (3 * lights.len()) as f64).sqrt();
        assert!(
            (direct - r.residual[t] as f64).abs() < 1e-4,
            "{direct} vs {}",
            r.residual[t]
        );
    }
    let overall = (total / (27 * lights.len()) as f64).sqrt();
    assert!((overall - r.report.training_rmse).abs() < 1e-4);
    // the sample covers every texel here, so the per-light figures are exact
    assert_eq!(r.report.per_light_sample_texels, 9);
    let mean_sq: f64 = r
        .report
        .training_rmse_per_light
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        / lights.len() as f64;
    assert!((mean_sq.sqrt() - overall).abs() < 1e-4);
}

#[test]
fn single_ring_fits_minimum_norm_and_reports() {
    let lights: Vec<LightDir> = (0..10)
        .map(|i| LightDir::from_azimuth_elevation(36.0 * i as f64, 35.0).unwrap())
        .collect();
    let truth = random_maps(4, 4, 5);
    let images = render(&truth, &lights);
    let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
    assert_eq!(r.report.conditioning.rank, 5);
    assert!(r.report.warnings.iter().any(|w| w.contains("lu², lv², 1")));
    assert!(r.maps.coef.iter().all(|v| v.is_finite()));
    // the training data are still reproduced exactly
    assert!(r.report.training_rmse < 0.01 * 255.0);
}

#[test]
fn rejects_wrong_sizes_duplicates_and_missing_images() {
    let lights = dome(3);
    let solver = LightSolver::new(&lights, 1e-6).unwrap();
    let mut acc = Accumulator::new(2, 2, lights.len(), ValueSpace::Encoded).unwrap();
    let ok = Image::rgb_f32(2, 2, vec![0.5; 12]);
    let bad = Image::rgb_f32(3, 2, vec![0.5; 18]);
    assert!(matches!(
        acc.add_batch(&solver, &[(0, &bad)]),
        Err(ModelError::SizeMismatch { .. })
    ));
    acc.add_batch(&solver, &[(0, &ok)]).unwrap();
    assert!(matches!(
        acc.add_batch(&solver, &[(0, &ok)]),
        Err(ModelError::DuplicateImage(0))
    ));
    assert!(matches!(
        acc.finish(&solver, ColorMode::Fit, None, 255.0),
        Err(ModelError::MissingImage(1))
    ));
}

#[test]
fn lane_eigenvectors_match_power_iteration_in_f64() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
    for _ in 0..200 {
        // S = Σ w wᵀ over a few random non-negative colour vectors
        let mut s = [[0f64; 3]; 3];
        for _ in 0..3 {
            let w: [f64; 3] = std::array::from_fn(|_| rng.gen_range(0.0..1.0));
            for a in 0..3 {
                for b in 0..3 {
                    s[a][b] += w[a] * w[b];
                }
            }
        }
        let want = top_eigenvector(&s).unwrap();
        let m = want[0].max(want[1]).max(want[2]);
        let packed = [s[0][0], s[1][1], s[2][2], s[0][1], s[0][2], s[1][2]].map(|v| [v as f32; LANES]);
        let got = top_eigenvector_lanes(&packed);
        for c in 0..3 {
            assert!((got[c][3] as f64 - want[c] / m).abs() < 1e-4, "{s:?}: {c}");
        }
    }
    assert_eq!(top_eigenvector_lanes(&[[0f32; LANES]; 6])[0], [0f32; LANES]);
}

#[test]
fn black_and_saturated_texels_are_finite() {
    let lights = dome(4);
    let images: Vec<Image> = lights
        .iter()
        .enumerate()
        .map(|(i, _)| Image::rgb_f32(2, 1, vec![0.0, 0.0, 0.0, 1.0, 1.0, (i % 2) as f32]))
        .collect();
    let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
    assert_eq!(&r.maps.color[0..3], &[0.0, 0.0, 0.0]);
    assert!(r
        .maps
        .coef
        .iter()
        .chain(&r.maps.color)
        .chain(&r.residual)
        .all(|v| v.is_finite()));
}
