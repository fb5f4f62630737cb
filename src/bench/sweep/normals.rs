//! The normals section (issue 18): the angular error of a texture's normals
//! against the synth scene's analytic normals, per scene and light count of
//! the first fit grid, from both sources a texture can have:
//!
//! - `source=capture`: the photometric-stereo normals of the fit (robust
//!   passes included) as the archive stores them (8-bit nx, ny codes, z
//!   rebuilt); time: the fit with normals, floor: the same fit without them
//!   (the ratio is what the stereo costs);
//! - `source=coefficients`: the normals of the 8-bit coefficient maps
//!   (`model::normals`, what a texture without stored normals serves); time:
//!   deriving them, floor: relighting the same maps once.

use super::*;
use crate::model::normals::normals_of_quant;
use crate::model::PlaneQuant;

/// Mean and 95th percentile (degrees) of the angles between `normals` and
/// the scene's analytic normals, texel by texel.
pub fn angular_error(scene: &SceneData, normals: &[[f32; 3]]) -> (f64, f64) {
    let w = scene.width;
    let mut e: Vec<f64> = normals
        .iter()
        .enumerate()
        .map(|(t, n)| angle_deg(*n, scene.normal(t as u32 % w, t as u32 / w)))
        .collect();
    if e.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    e.sort_by(f64::total_cmp);
    (mean, e[(e.len() * 95 / 100).min(e.len() - 1)])
}

/// The angle between two vectors in degrees (0 for a zero vector's pair).
fn angle_deg(a: [f32; 3], b: [f32; 3]) -> f64 {
    let dot: f64 = (0..3).map(|i| f64::from(a[i]) * f64::from(b[i])).sum();
    let len = |v: [f32; 3]| v.iter().map(|&c| f64::from(c).powi(2)).sum::<f64>().sqrt();
    let l = len(a) * len(b);
    if l == 0.0 {
        return 0.0;
    }
    (dot / l).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Unit normals as the archive stores them at `bits`: nx and ny through
/// their codes (docs/FORMAT.md §1), z rebuilt.
pub fn as_stored(normals: &[[f32; 3]], bits: Bits) -> Vec<[f32; 3]> {
    let q = PlaneQuant::for_range(-1.0, 1.0, bits);
    normals
        .iter()
        .map(|n| {
            let x = q.decode(q.encode(n[0], bits));
            let y = q.decode(q.encode(n[1], bits));
            crate::archive::normal_from_xy(x, y)
        })
        .collect()
}

pub(super) fn normals_section(o: &SweepOptions, rows: &mut Vec<Row>, log: &dyn Fn(&str)) -> Result<()> {
    let Some(grid) = o.fit.first() else {
        return Ok(());
    };
    for &scene in &grid.scenes {
        let truth = SceneData::new(scene, grid.size, grid.size, SEED);
        for &n in &grid.lights {
            let path = capture_for(&o.work, scene, grid.size, n)?;
            let cap = Capture::open(&path, &CaptureLimits::default())?;
            let with = FitOptions::default();
            let without = FitOptions {
                normals: false,
                ..FitOptions::default()
            };
            // floor and work alternate, so both see the same machine state
            let (mut floor, mut times, mut last) = (Vec::new(), Vec::new(), None);
            for _ in 0..o.reps.max(1) {
                let start = Instant::now();
                pipeline::fit_maps(&cap, &without, &NoProgress)?;
                floor.push(start.elapsed());
                let start = Instant::now();
                let r = pipeline::fit_maps(&cap, &with, &NoProgress)?;
                times.push(start.elapsed());
                last = Some(r);
            }
            let r = last.expect("at least one rep");
            let reps = o.reps.max(1);
            if let Some(capture) = &r.normals {
                let (mean, p95) = angular_error(&truth, &as_stored(&capture.normals, Bits::B8));
                let mut row = Row::new(
                    "normals",
                    scene.name(),
                    grid.size,
                    n,
                    "source=capture bits=8".into(),
                )
                .timed("fit without normals", median(times), median(floor), reps);
                row.normal_mean_deg = mean;
                row.normal_p95_deg = p95;
                rows.push(row);
            }

            let q = r.maps.quantise(Bits::B8);
            let light = LightDir::new(0.3, 0.2, 0.9).expect("a valid light");
            let (relit_time, _) = timed(reps, || {
                Ok(relight(&q, Region::full(q.width, q.height), &light, 1.0)?)
            })?;
            let (time, map) = timed(reps, || Ok(normals_of_quant(&q)))?;
            let (mean, p95) = angular_error(&truth, &map.normals);
            let mut row = Row::new(
                "normals",
                scene.name(),
                grid.size,
                n,
                "source=coefficients bits=8".into(),
            )
            .timed("one relight", time, relit_time, reps);
            row.normal_mean_deg = mean;
            row.normal_p95_deg = p95;
            rows.push(row);
            log(&format!("normals {scene} {}² {n} lights done", grid.size));
        }
    }
    Ok(())
}
