//! Unit tests of the parent module.

use super::*;
use crate::model::basis::eval_f32;

/// Known per-texel biquadratic maps.
fn biquadratic_maps(w: u32, h: u32) -> FloatMaps {
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let s = t as f32 / m.texels() as f32;
        m.color[t * 3..t * 3 + 3].copy_from_slice(&[0.9, 0.6 + 0.2 * s, 0.4]);
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&[-0.2 * s, -0.1, 0.05, 0.2, 0.1 * s, 0.6]);
    }
    m
}

fn render(m: &FloatMaps, l: &LightDir) -> Vec<f32> {
    let b = l.basis_f32();
    (0..m.texels())
        .flat_map(|t| {
            let f = eval_f32(&m.coef[t * 6..t * 6 + 6], &b);
            [0, 1, 2].map(|c| m.color[t * 3 + c] * f)
        })
        .collect()
}

#[test]
fn a_capture_rendered_from_a_biquadratic_has_no_held_out_error() {
    let truth = biquadratic_maps(6, 5);
    let lights = spread_lights(24);
    let images: Vec<Image> = lights
        .iter()
        .map(|l| Image::rgb_f32(6, 5, render(&truth, l)))
        .collect();
    let fit = fit_images(
        &lights,
        &images,
        None,
        ColorMode::Fit,
        ValueSpace::Linear,
        DEFAULT_RCOND,
    )
    .unwrap();
    let held = held_out_lights(10, 3, &lights);
    let region = Region::full(6, 5);
    let mut e = ErrorSum::default();
    for l in &held {
        e.add(
            &relight_float(&fit.maps, region, l, 1.0).unwrap().rgb,
            &render(&truth, l),
        );
    }
    assert!(e.rmse() < 1e-3, "{}", e.rmse());
    // Through 16-bit quantisation the error stays far below one 8-bit step.
    let q = fit.maps.quantise(Bits::B16);
    let e = held_out_error(&q, ValueSpace::Encoded, |l| render(&truth, l), &held);
    assert!(e.rmse() < 0.02, "{}", e.rmse());
    // The f64 reference agrees with the truth too.
    let rendered: Vec<Vec<f32>> = lights.iter().map(|l| render(&truth, l)).collect();
    let reference = f64_reference_relight(&lights, &rendered, &held, DEFAULT_RCOND);
    let mut e = ErrorSum::default();
    for (l, r) in held.iter().zip(&reference) {
        e.add(r, &render(&truth, l));
    }
    assert!(e.rmse() < 1e-3, "{}", e.rmse());
}

#[test]
fn a_constant_offset_gives_the_known_rmse_and_psnr() {
    let a = vec![0.5f32; 300];
    let b = vec![0.5f32 + 4.0 / 255.0; 300];
    let mut e = ErrorSum::default();
    e.add(&a, &b);
    assert!((e.rmse() - 4.0).abs() < 1e-4, "{}", e.rmse());
    assert!((e.psnr() - 20.0 * (255.0f64 / 4.0).log10()).abs() < 1e-4);
    // Values are clamped to [0, 1] first: 1.5 vs 1.0 is no error.
    let mut e = ErrorSum::default();
    e.add(&[1.5, 0.0], &[1.0, -3.0]);
    assert_eq!(e.rmse(), 0.0);
    assert!(e.psnr().is_infinite());
    assert_eq!(ErrorSum::default().rmse(), 0.0);
}

#[test]
fn linear_output_is_compared_encoded() {
    let mut v = vec![0.0f32, 0.2140, 1.0];
    to_encoded(&mut v, ValueSpace::Linear);
    assert!((v[1] - 0.5).abs() < 1e-3 && v[0] == 0.0 && (v[2] - 1.0).abs() < 1e-6);
    let mut w = vec![0.3f32];
    to_encoded(&mut w, ValueSpace::Encoded);
    assert_eq!(w, vec![0.3]);
}

#[test]
fn pareto_groups_compare_only_within_a_group() {
    let mut a = Row::new("fit", "bumps", 64, 12, "a".into());
    a.time_s = 1.0;
    a.rmse = 5.0;
    let mut b = a.clone();
    b.time_s = 2.0;
    b.rmse = 6.0; // dominated by a
    let mut c = a.clone();
    c.scene = "lambert".into();
    c.time_s = 9.0;
    c.rmse = 9.0; // alone in its group
    let mut d = Row::new("mip", "bumps", 64, 12, "m".into());
    d.rmse = 0.1;
    let mut rows = vec![a, b, c, d];
    pareto_groups(&mut rows);
    let on: Vec<bool> = rows.iter().map(|r| r.pareto).collect();
    assert_eq!(on, vec![true, false, true, false]);
}

#[test]
fn csv_has_the_columns_and_empty_cells_for_nan() {
    let mut r = Row::new("serve", "bumps", 64, 12, "format=png tile=64x64".into());
    r.rmse = 0.5;
    let text = csv(&[r]);
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), CSV_COLUMNS.join(","));
    let fields: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(fields.len(), CSV_COLUMNS.len());
    assert_eq!(fields[0], "serve");
    assert_eq!(fields[4], "\"format=png tile=64x64\"");
    assert_eq!(fields[5], ""); // time NaN
    assert_eq!(fields[10].parse::<f64>().unwrap(), 0.5);
    assert_eq!(fields[17], "false");
}

#[test]
fn stability_sets_have_their_families_and_counts() {
    let sets = stability_sets();
    let counts: Vec<usize> = sets.iter().map(|s| s.1.len()).collect();
    assert_eq!(counts, vec![40, 40, 40, 40, 6, 400]);
    // One elevation ring is rank deficient by construction.
    let ring = crate::model::LightSolver::new(&sets[1].1, DEFAULT_RCOND).unwrap();
    assert!(ring.conditioning().rank < TERMS);
}

#[test]
fn tiny_sweep_writes_csv_markdown_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let o = SweepOptions::tiny(32, dir.path().join("work"), dir.path().join("out"));
    let rep = run(&o, &|_| {}).unwrap();
    for section in ["fit", "storage", "mip", "serve", "stability", "normals"] {
        assert!(rep.rows.iter().any(|r| r.section == section), "{section}");
    }
    // 2 scenes × 1 light count × 2 modes × 2 spaces × 2 bits.
    assert_eq!(rep.rows.iter().filter(|r| r.section == "fit").count(), 16);
    let text = std::fs::read_to_string(o.out.join("results.csv")).unwrap();
    assert_eq!(text.lines().count(), rep.rows.len() + 1);
    assert!(text.lines().all(|l| l.split(',').count() == CSV_COLUMNS.len()));
    let md = std::fs::read_to_string(o.out.join("results.md")).unwrap();
    assert!(md.contains("### Fit") && md.contains("Machine:"));
    for p in &rep.plots {
        assert!(o.out.join(p).exists(), "{p}");
    }
    // Every timing row carries its floor and the ratio to it.
    for r in rep.rows.iter().filter(|r| !r.time_s.is_nan()) {
        assert!(r.floor_s > 0.0 && (r.ratio - r.time_s / r.floor_s).abs() < 1e-9);
    }
    // Errors are finite and sane: 16-bit storage adds less than 8-bit.
    let storage = |bits: &str| {
        rep.rows
            .iter()
            .find(|r| r.section == "storage" && r.setting.starts_with(bits))
            .unwrap()
            .rmse
    };
    assert!(storage("bits=16") < storage("bits=8"));
    // Stability: the f32 fit agrees with the f64 reference on the uniform set.
    let uniform = rep
        .rows
        .iter()
        .find(|r| r.setting == "family=uniform 40")
        .unwrap();
    assert!(uniform.rmse < 0.05, "{}", uniform.rmse);
    assert_eq!(uniform.rank, 6.0);
    // Normals: 2 scenes × 1 light count × 2 sources, each with its angles;
    // on the Lambertian scene the stored capture normals are within the
    // issue's 1°, the coefficients' within its 3°.
    let normals: Vec<&Row> = rep.rows.iter().filter(|r| r.section == "normals").collect();
    assert_eq!(normals.len(), 4);
    for r in &normals {
        assert!(
            r.normal_mean_deg <= r.normal_p95_deg && r.normal_p95_deg < 90.0,
            "{r:?}"
        );
    }
    let lambert = |source: &str| {
        normals
            .iter()
            .find(|r| r.scene == "lambert" && r.setting.starts_with(source))
            .unwrap()
            .normal_mean_deg
    };
    assert!(lambert("source=capture") <= 1.0, "{}", lambert("source=capture"));
    assert!(
        lambert("source=coefficients") <= 3.0,
        "{}",
        lambert("source=coefficients")
    );
    assert!(md.contains("### Normals"));
}

#[test]
fn angular_error_is_the_mean_and_95th_percentile_of_the_texel_angles() {
    let scene = SceneData::new(Scene::Lambert, 20, 1, SEED);
    let truth: Vec<[f32; 3]> = (0..20).map(|x| scene.normal(x, 0)).collect();
    assert_eq!(angular_error(&scene, &truth), (0.0, 0.0));
    // one texel in twenty turned by 90°: mean 4.5°, p95 (the 19th of 20 sorted) 90°
    let mut turned = truth.clone();
    let n = truth[7];
    let other = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    // n × other is perpendicular to n
    turned[7] = [
        n[1] * other[2] - n[2] * other[1],
        n[2] * other[0] - n[0] * other[2],
        n[0] * other[1] - n[1] * other[0],
    ];
    let (mean, p95) = angular_error(&scene, &turned);
    assert!(
        (mean - 4.5).abs() < 1e-4 && (p95 - 90.0).abs() < 1e-3,
        "{mean} {p95}"
    );
}

#[test]
fn stored_normals_are_within_half_a_code_of_the_input() {
    // 8-bit codes: one step of nx or ny is 2/255, so |Δ| ≤ 1/255 before z is rebuilt
    let input = [
        [0.0f32, 0.0, 1.0],
        [0.6, 0.0, 0.8],
        [-0.3, 0.4, (1.0f32 - 0.25).sqrt()],
    ];
    for (a, b) in input.iter().zip(as_stored(&input, Bits::B8)) {
        assert!(
            (a[0] - b[0]).abs() <= 1.01 / 255.0 && (a[1] - b[1]).abs() <= 1.01 / 255.0,
            "{a:?} {b:?}"
        );
        let len = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
        assert!((len - 1.0).abs() < 1e-6);
    }
}
