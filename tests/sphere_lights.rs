//! Light directions from reflective spheres (issue 22): synthetic captures with
//! a glossy sphere painted under known lights, no `.lp`; the lights found must
//! match the truth.

use std::path::Path;

use relume::capture::sphere::{angle_deg, Circle, SphereOptions};
use relume::capture::{Capture, CaptureError, Limits};
use relume::synth::{write_capture_with, ImageFormat, Scene, SphereCapture, SynthOptions, SynthSphere};

const SIZE: u32 = 384;

fn synth(
    dir: &Path,
    name: &str,
    format: ImageFormat,
    sphere: SynthSphere,
    lp: bool,
) -> (std::path::PathBuf, Vec<[f64; 3]>) {
    let out = dir.join(name);
    let opts = SynthOptions {
        scene: Scene::Slippery,
        size: SIZE,
        lights: None,
        held: 0,
        ambient: false,
        seed: 3,
        format,
    };
    let extra = SphereCapture {
        spheres: vec![sphere],
        lp,
    };
    let written = write_capture_with(&opts, &extra, &out).unwrap();
    (
        out,
        written.train_lights.iter().map(|l| [l.x, l.y, l.z]).collect(),
    )
}

fn circle_of(s: &SynthSphere) -> Circle {
    Circle {
        x: s.x,
        y: s.y,
        r: s.r,
    }
}

/// (mean, max) angular error in degrees of the located lights against the truth.
fn errors(cap: &Capture, truth: &[[f64; 3]]) -> (f64, f64, usize) {
    let names = cap.image_names();
    let mut errs = Vec::new();
    for (name, l) in names.iter().zip(cap.lights()) {
        let i: usize = name
            .trim_start_matches("light_")
            .trim_end_matches(".png")
            .trim_end_matches(".jpg")
            .parse()
            .unwrap();
        errs.push(angle_deg([l.x, l.y, l.z], truth[i]));
    }
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    (mean, errs.iter().copied().fold(0.0, f64::max), errs.len())
}

fn locate(path: &Path, opts: &SphereOptions) -> Result<Capture, CaptureError> {
    let mut cap = Capture::open_with(path, &Limits::default(), opts)?;
    assert!(cap.needs_lights());
    cap.locate_lights()?;
    Ok(cap)
}

#[test]
fn given_sphere_png_and_jpeg() {
    let dir = tempfile::tempdir().unwrap();
    let sphere = SynthSphere::default_for(SIZE);
    for (name, format) in [
        ("png.zip", ImageFormat::Png8),
        ("jpeg.zip", ImageFormat::Jpeg { quality: 85 }),
    ] {
        let (path, truth) = synth(dir.path(), name, format, sphere, false);
        let opts = SphereOptions {
            circles: vec![circle_of(&sphere)],
            ..SphereOptions::default()
        };
        let cap = locate(&path, &opts).unwrap();
        let (mean, max, n) = errors(&cap, &truth);
        eprintln!("{name}: mean {mean:.3}° max {max:.3}° over {n}");
        assert_eq!(n, 40);
        assert!(mean < 0.5 && max < 1.5, "{name}: mean {mean} max {max}");
    }
}

#[test]
fn found_sphere_clipped_and_shadowed() {
    let dir = tempfile::tempdir().unwrap();
    let base = SynthSphere::default_for(SIZE);
    let cases = [
        ("auto.zip", base),
        ("clipped.zip", SynthSphere { gloss: 4.0, ..base }),
        (
            "shadow.zip",
            SynthSphere {
                shadow_low_lights: true,
                ..base
            },
        ),
    ];
    for (name, sphere) in cases {
        let (path, truth) = synth(dir.path(), name, ImageFormat::Png8, sphere, false);
        let cap = locate(&path, &SphereOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let det = cap.light_detection().unwrap();
        let [x, y, r] = det.spheres[0];
        eprintln!(
            "{name}: circle {x:.2},{y:.2},{r:.2} truth {:.2},{:.2},{:.2}",
            sphere.x, sphere.y, sphere.r
        );
        let (mean, max, n) = errors(&cap, &truth);
        eprintln!("{name}: mean {mean:.3}° max {max:.3}° over {n}");
        assert_eq!(n, 40);
        assert!(mean < 0.5 && max < 1.5, "{name}: mean {mean} max {max}");
    }
}
