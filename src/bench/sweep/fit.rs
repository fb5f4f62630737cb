//! The fit section: colour mode × value space × bits × light count × size on
//! the synth scenes, against the analytic render.

use super::*;

pub(super) fn fit_section(
    o: &SweepOptions,
    rows: &mut Vec<Row>,
    refs: &mut Vec<Reference>,
    log: &dyn Fn(&str),
) -> Result<()> {
    let modes = [ColorMode::Fit, ColorMode::Ambient];
    let spaces = [ValueSpace::Encoded, ValueSpace::Linear];
    for (g, grid) in o.fit.iter().enumerate() {
        for &scene in &grid.scenes {
            let truth_scene = SceneData::new(scene, grid.size, grid.size, SEED);
            for &n in &grid.lights {
                let path = capture_for(&o.work, scene, grid.size, n)?;
                let cap = Capture::open(&path, &CaptureLimits::default())?;
                let held = held_out_lights(o.held, SEED, &spread_lights(n));
                // Rendered when needed, not kept: at 2048² each truth image is 50 MB.
                let truth = |l: &LightDir| truth_scene.render(l);
                for (&mode, &space) in modes.iter().flat_map(|m| spaces.iter().map(move |s| (m, s))) {
                    // the coefficient fit against its decode floor: the
                    // stereo passes (which decode the capture twice more)
                    // are not part of what this row measures
                    let opts = FitOptions {
                        color: mode,
                        space,
                        normals: false,
                        ..FitOptions::default()
                    };
                    // Each rep measures the floor right before the fit, so both
                    // see the same machine state.
                    let (mut floor, mut fit_times, mut last) = (Vec::new(), Vec::new(), None);
                    for _ in 0..o.reps.max(1) {
                        floor.push(crate::bench::fit::decode_only(
                            &path,
                            rayon::current_num_threads(),
                        )?);
                        let start = Instant::now();
                        let r = pipeline::fit_maps(&cap, &opts, &NoProgress)?;
                        fit_times.push(start.elapsed());
                        last = Some(r);
                    }
                    let r = last.expect("at least one rep");
                    let (fit_time, floor) = (median(fit_times), median(floor));
                    for bits in [Bits::B8, Bits::B16] {
                        let q = r.maps.quantise(bits);
                        let e = held_out_error(&q, space, truth, &held);
                        let mut row = Row::new(
                            "fit",
                            scene.name(),
                            grid.size,
                            n,
                            format!(
                                "mode={} space={} bits={}",
                                mode.as_str(),
                                space.as_str(),
                                bits.count()
                            ),
                        )
                        .timed("decode-only", fit_time, floor, o.reps.max(1))
                        .error(&e);
                        row.train_rmse = r.report.training_rmse;
                        row.condition = r.report.conditioning.condition_number;
                        row.rank = r.report.conditioning.rank as f64;
                        rows.push(row);
                    }
                    if g == 0
                        && n == o.reference_lights
                        && mode == ColorMode::Fit
                        && space == ValueSpace::Encoded
                    {
                        refs.push(Reference {
                            scene,
                            maps: r.maps,
                            residual: r.residual,
                        });
                    }
                }
                log(&format!("fit {scene} {}² {n} lights done", grid.size));
            }
        }
    }
    Ok(())
}
