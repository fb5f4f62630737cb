//! The stability section: light families on an exactly rank-1 float capture,
//! the f32 fit against an independent f64 least squares.

use super::*;

/// The light sets of the stability section: name and lights.
pub fn stability_sets() -> Vec<(String, Vec<LightDir>)> {
    let family = |f: LightFamily, n: usize| {
        (
            format!("{} {n}", f.name()),
            f.lights(n, SEED).expect("valid count"),
        )
    };
    vec![
        family(LightFamily::Uniform, 40),
        family(LightFamily::Ring, 40),
        family(LightFamily::Zenith, 40),
        family(LightFamily::HalfPlane, 40),
        family(LightFamily::Uniform, 6),
        family(LightFamily::Uniform, 400),
    ]
}

pub(super) fn stability_section(o: &SweepOptions, rows: &mut Vec<Row>) -> Result<()> {
    let size = o.stability_size;
    // Lambert is albedo · shading: exactly rank 1 in colour, so the f32 fit's
    // base · f and the per-channel f64 least squares are the same model.
    let scene = SceneData::new(Scene::Lambert, size, size, SEED);
    for (name, lights) in stability_sets() {
        let held = held_out_lights(o.held, SEED, &lights);
        let rendered: Vec<Vec<f32>> = lights.iter().map(|l| scene.render(l)).collect();
        let images: Vec<Image> = rendered
            .iter()
            .map(|d| Image::rgb_f32(size, size, d.clone()))
            .collect();
        let fit = fit_images(
            &lights,
            &images,
            None,
            ColorMode::Fit,
            ValueSpace::Linear,
            DEFAULT_RCOND,
        )?;
        let reference = f64_reference_relight(&lights, &rendered, &held, DEFAULT_RCOND);
        let (mut vs_ref, mut vs_truth) = (ErrorSum::default(), ErrorSum::default());
        for (l, r) in held.iter().zip(&reference) {
            let relit = relight_float(&fit.maps, Region::full(size, size), l, 1.0)?;
            vs_ref.add(&relit.rgb, r);
            vs_truth.add(&relit.rgb, &scene.render(l));
        }
        let mut row = Row::new(
            "stability",
            "lambert",
            size,
            lights.len(),
            format!("family={name}"),
        )
        .error(&vs_ref);
        row.condition = fit.report.conditioning.condition_number;
        row.rank = fit.report.conditioning.rank as f64;
        row.truth_rmse = vs_truth.rmse();
        row.train_rmse = fit.report.training_rmse * 255.0;
        rows.push(row);
    }
    Ok(())
}
