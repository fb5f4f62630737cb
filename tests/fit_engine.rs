//! The fitting engine end to end: captures on disk → fit → (archive) → relight,
//! against analytic ground truth and independent references.

use std::path::Path;

use rand::{Rng, SeedableRng};
use relume::capture::{Capture, CaptureLimits};
use relume::model::basis::eval_f32;
use relume::model::{relight_float, FloatMaps, LightDir, Region};
use relume::pipeline::{self, FitOptions, NoProgress};
use relume::synth::{self, ImageFormat, Scene, SceneData, SynthOptions};

fn dome() -> Vec<LightDir> {
    synth::default_lights()
}

/// Known per-texel colour × biquadratic maps with values that stay in [0, 1]
/// for every upper-hemisphere light.
fn known_maps(w: u32, h: u32, seed: u64) -> FloatMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let mut base = [
            rng.gen_range(0.1..1.0f32),
            rng.gen_range(0.1..1.0),
            rng.gen_range(0.1..1.0),
        ];
        let mx = base.iter().cloned().fold(0f32, f32::max);
        base.iter_mut().for_each(|v| *v /= mx);
        m.color[t * 3..t * 3 + 3].copy_from_slice(&base);
        let k = [
            rng.gen_range(-0.3..0.0f32),
            rng.gen_range(-0.3..0.0),
            rng.gen_range(-0.1..0.1),
            rng.gen_range(-0.15..0.15),
            rng.gen_range(-0.15..0.15),
            rng.gen_range(0.45..0.6),
        ];
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
    }
    m
}

fn render(m: &FloatMaps, l: &LightDir) -> Vec<f32> {
    let b = l.basis_f32();
    (0..m.texels())
        .flat_map(|t| {
            let f = eval_f32(&m.coef[t * 6..t * 6 + 6], &b);
            (0..3).map(move |c| m.color[t * 3 + c] * f)
        })
        .collect()
}

/// Writes a capture folder: one image per light and an .lp.
fn write_capture_dir(dir: &Path, m: &FloatMaps, lights: &[LightDir], exr: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let mut lp = format!("{}\n", lights.len());
    for (i, l) in lights.iter().enumerate() {
        let v = render(m, l);
        let name = if exr {
            format!("img {i:03}.exr")
        } else {
            format!("img {i:03}.png")
        };
        let path = dir.join(&name);
        if exr {
            let (w, h) = (m.width as usize, m.height as usize);
            exr::prelude::write_rgb_file(&path, w, h, |x, y| {
                let t = (y * w + x) * 3;
                (v[t], v[t + 1], v[t + 2])
            })
            .unwrap();
        } else {
            let bytes: Vec<u8> = v
                .iter()
                .map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect();
            image::RgbImage::from_raw(m.width, m.height, bytes)
                .unwrap()
                .save(&path)
                .unwrap();
        }
        lp += &format!("{name} {} {} {}\n", l.x, l.y, l.z);
    }
    std::fs::write(dir.join("lights.lp"), lp).unwrap();
}

#[test]
fn float_capture_recovers_coefficients_to_1e_4() {
    let tmp = tempfile::tempdir().unwrap();
    let truth = known_maps(24, 16, 1);
    write_capture_dir(tmp.path(), &truth, &dome(), true);
    let cap = Capture::open(tmp.path(), &CaptureLimits::default()).unwrap();
    let fit = pipeline::fit_maps(&cap, &FitOptions::default(), &NoProgress).unwrap();
    for (a, b) in fit.maps.coef.iter().zip(&truth.coef) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
    for (a, b) in fit.maps.color.iter().zip(&truth.color) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
}

#[test]
fn eight_bit_capture_relights_within_rounding() {
    let tmp = tempfile::tempdir().unwrap();
    let truth = known_maps(32, 32, 2);
    write_capture_dir(tmp.path(), &truth, &dome(), false);
    let cap = Capture::open(tmp.path(), &CaptureLimits::default()).unwrap();
    let fit = pipeline::fit_maps(&cap, &FitOptions::default(), &NoProgress).unwrap();
    // training RMSE is the rounding noise of 8-bit input: uniform ±0.5 → 0.29
    assert!(
        fit.report.training_rmse < 0.35,
        "training {}",
        fit.report.training_rmse
    );
    // relit at held-out lights, the fit is closer to the truth than the rounding
    // step: least squares averages the rounding over 40 lights
    let full = Region::full(32, 32);
    for l in synth::held_out_lights(8, 3, &dome()) {
        let ours = relight_float(&fit.maps, full, &l, 1.0).unwrap();
        let want = relight_float(&truth, full, &l, 1.0).unwrap();
        let rmse = relume::model::evaluate::rmse(&ours.rgb, &want.rgb, 255.0, true);
        assert!(rmse < 0.5, "held-out light {l:?}: RMSE {rmse}");
    }
}

/// 16-bit PNG and TIFF photos keep their precision through the fit:
/// held-out relighting from the float maps is within 0.01 (8-bit units) of
/// the truth (measured: 0.0003), where 8-bit photos of the same maps cannot
/// get below their own rounding (0.29 training RMSE, see above). The report's
/// training RMSE is only bounded at 0.05: it is Σy² − fitted energy from f32
/// sums, whose cancellation leaves a floor near 0.03 (8-bit units) on
/// near-exact data (the maps themselves are not affected).
#[test]
fn sixteen_bit_png_and_tiff_keep_their_precision_through_the_fit() {
    let truth = known_maps(24, 16, 4);
    for (ext, format) in [
        ("png", image::ImageFormat::Png),
        ("tif", image::ImageFormat::Tiff),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let mut lp = format!("{}\n", dome().len());
        for (i, l) in dome().iter().enumerate() {
            let samples: Vec<u16> = render(&truth, l)
                .iter()
                .map(|x| (x.clamp(0.0, 1.0) * 65535.0).round() as u16)
                .collect();
            let name = format!("img {i:03}.{ext}");
            image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(truth.width, truth.height, samples)
                .unwrap()
                .save_with_format(tmp.path().join(&name), format)
                .unwrap();
            lp += &format!("{name} {} {} {}\n", l.x, l.y, l.z);
        }
        std::fs::write(tmp.path().join("lights.lp"), lp).unwrap();
        let cap = Capture::open(tmp.path(), &CaptureLimits::default()).unwrap();
        assert_eq!(cap.sample_kind(), relume::model::image::SampleKind::U16);
        let fit = pipeline::fit_maps(&cap, &FitOptions::default(), &NoProgress).unwrap();
        assert!(
            fit.report.training_rmse < 0.05,
            "{ext}: training RMSE {} (8-bit units)",
            fit.report.training_rmse
        );
        let full = Region::full(truth.width, truth.height);
        for l in synth::held_out_lights(8, 3, &dome()) {
            let ours = relight_float(&fit.maps, full, &l, 1.0).unwrap();
            let want = relight_float(&truth, full, &l, 1.0).unwrap();
            let rmse = relume::model::evaluate::rmse(&ours.rgb, &want.rgb, 255.0, true);
            assert!(
                rmse < 0.01,
                "{ext}: held-out light {l:?}: RMSE {rmse} (8-bit units)"
            );
        }
    }
}

/// RMSE (8-bit units) of relit archives against held-out ground truth.
fn heldout_rmse(capture: &Path, held: &Path, opts: &FitOptions) -> f64 {
    let tmp = tempfile::tempdir().unwrap();
    let tex = tmp.path().join("t.relume");
    let mut file = std::fs::File::create(&tex).unwrap();
    pipeline::fit_to_archive(capture, opts, &NoProgress, &mut file).unwrap();
    drop(file);
    let file = std::fs::File::open(&tex).unwrap();
    let index = relume::archive::open(&file).unwrap();
    let truth = Capture::open(held, &CaptureLimits::default()).unwrap();
    let mut sum = 0.0;
    let mut n = 0usize;
    for (i, l) in truth.lights().iter().enumerate() {
        let pick = pipeline::pick_level(&index.manifest, None, Some(0), None, None).unwrap();
        let relit = pipeline::relight_archive(&index, &file, pick, l, 1.0).unwrap();
        let ours = relume::codec::image_out::to_u8(&relit, index.manifest.value_space);
        let want = match truth.decode(i).unwrap().data {
            relume::model::PixelData::U8(d) => d,
            _ => panic!("held-out images are 8-bit"),
        };
        for (a, b) in ours.iter().zip(&want) {
            sum += (*a as f64 - *b as f64).powi(2);
            n += 1;
        }
    }
    (sum / n as f64).sqrt()
}

fn synth_capture(dir: &Path, scene: Scene, size: u32) -> (std::path::PathBuf, std::path::PathBuf) {
    let out = synth::write_capture(
        &SynthOptions {
            scene,
            size,
            lights: None,
            held: 8,
            ambient: false,
            seed: 7,
            format: ImageFormat::Png8,
        },
        &dir.join(format!("{scene:?}.zip")),
    )
    .unwrap();
    (out.capture, out.held.unwrap())
}

#[test]
fn lambert_heldout_rmse_at_most_5() {
    let tmp = tempfile::tempdir().unwrap();
    let (cap, held) = synth_capture(tmp.path(), Scene::Lambert, 96);
    let rmse = heldout_rmse(&cap, &held, &FitOptions::default());
    assert!(rmse <= 5.0, "lambert held-out RMSE {rmse}");
}

/// The classic PTM LRGB fit, computed here independently in f64: luminance
/// Y = mean of R, G, B fitted per texel by least squares; chromaticity = the
/// per-channel share of the summed luminance; relit = chroma · Y(l).
fn direct_lrgb_heldout_rmse(scene: &SceneData, train: &[LightDir], held: &[LightDir]) -> f64 {
    use nalgebra::{DMatrix, DVector};
    let a = DMatrix::from_fn(train.len(), 6, |i, j| train[i].basis()[j]);
    let pinv = a.clone().pseudo_inverse(1e-12).unwrap();
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as f64 / 255.0;
    let images: Vec<Vec<f32>> = train.iter().map(|l| scene.render(l)).collect();
    let truth: Vec<Vec<f32>> = held.iter().map(|l| scene.render(l)).collect();
    let texels = (scene.width * scene.height) as usize;
    let mut sum = 0.0;
    for t in 0..texels {
        let y = DVector::from_fn(train.len(), |i, _| {
            (0..3).map(|c| q(images[i][t * 3 + c])).sum::<f64>() / 3.0
        });
        let k = &pinv * &y;
        let total: f64 = y.iter().sum();
        let chroma: Vec<f64> = (0..3)
            .map(|c| {
                let s: f64 = (0..train.len()).map(|i| q(images[i][t * 3 + c])).sum();
                if total > 0.0 {
                    s / total
                } else {
                    0.0
                }
            })
            .collect();
        for (h, l) in held.iter().enumerate() {
            let b = l.basis();
            let f: f64 = (0..6).map(|j| k[j] * b[j]).sum();
            for c in 0..3 {
                let ours = ((chroma[c] * f).clamp(0.0, 1.0) * 255.0).round();
                let want = (truth[h][t * 3 + c].clamp(0.0, 1.0) * 255.0).round() as f64;
                sum += (ours - want).powi(2);
            }
        }
    }
    (sum / (texels * held.len() * 3) as f64).sqrt()
}

#[test]
fn slippery_and_bumps_heldout_no_worse_than_direct_float_lrgb() {
    for scene in [Scene::Slippery, Scene::Bumps] {
        let tmp = tempfile::tempdir().unwrap();
        let (cap, held) = synth_capture(tmp.path(), scene, 96);
        // the fit's own accuracy: version 1 (no error budget on top)
        let lossless = FitOptions {
            storage: relume::pipeline::Storage::Lossless,
            ..FitOptions::default()
        };
        let sixteen = FitOptions {
            bits: relume::model::Bits::B16,
            ..lossless.clone()
        };
        let ours16 = heldout_rmse(&cap, &held, &sixteen);
        let ours = heldout_rmse(&cap, &held, &lossless);
        let data = SceneData::new(scene, 96, 96, 7);
        let train = Capture::open(&cap, &CaptureLimits::default())
            .unwrap()
            .lights()
            .to_vec();
        let held_lights = Capture::open(&held, &CaptureLimits::default())
            .unwrap()
            .lights()
            .to_vec();
        let direct = direct_lrgb_heldout_rmse(&data, &train, &held_lights);
        // Our colour × luminance factor is the training least-squares optimum;
        // on held-out lights it ties the classic LRGB fit (measured: within
        // 0.05%), so "no worse" is asserted within 1%. 8-bit coefficient
        // storage may add its rounding, bounded here at 0.1 (8-bit units).
        assert!(
            ours16 <= direct * 1.01,
            "{scene:?}: ours (16-bit) {ours16:.3} vs direct LRGB {direct:.3}"
        );
        assert!(
            ours <= direct * 1.01 + 0.1,
            "{scene:?}: ours (8-bit) {ours:.3} vs direct LRGB {direct:.3}"
        );
        eprintln!("{scene:?}: held-out RMSE ours {ours16:.3} (16-bit), {ours:.3} (8-bit); direct float LRGB {direct:.3}");
    }
}
