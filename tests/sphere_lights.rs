//! Light directions from reflective spheres (issue 22): synthetic captures with
//! a glossy sphere painted under known lights, no `.lp`; the lights found must
//! match the truth.

use std::path::Path;

use relume::capture::sphere::{angle_deg, Circle, SphereOptions};
use relume::capture::{Capture, CaptureError, CaptureLimits};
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
    let mut cap = Capture::open_with(path, &CaptureLimits::default(), opts)?;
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

/// Held-out RMSE (8-bit units) of the fitted texture against the held-out
/// ground truth, outside the sphere (grown by 2 pixels).
fn heldout_rmse(capture: &Path, held: &Path, sphere: &SynthSphere) -> f64 {
    use relume::pipeline::{self, FitOptions, NoProgress};
    let mut bytes = Vec::new();
    pipeline::fit_to_archive(capture, &FitOptions::default(), &NoProgress, &mut bytes).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let tex = dir.path().join("t.relume");
    std::fs::write(&tex, &bytes).unwrap();
    let file = std::fs::File::open(&tex).unwrap();
    let index = relume::archive::open(&file).unwrap();
    let truth = Capture::open(held, &CaptureLimits::default()).unwrap();
    let (mut sum, mut n) = (0.0, 0usize);
    for (i, l) in truth.lights().iter().enumerate() {
        let pick = pipeline::pick_level(&index.manifest, None, Some(0), None, None).unwrap();
        let relit = pipeline::relight_archive(&index, &file, pick, l, 1.0).unwrap();
        let ours = relume::codec::image_out::to_u8(&relit, index.manifest.value_space);
        let relume::model::PixelData::U8(want) = truth.decode(i).unwrap().data else {
            panic!("held-out images are 8-bit");
        };
        for (p, (a, b)) in ours.chunks(3).zip(want.chunks(3)).enumerate() {
            let (x, y) = ((p as u32 % SIZE) as f64 + 0.5, (p as u32 / SIZE) as f64 + 0.5);
            if (x - sphere.x).powi(2) + (y - sphere.y).powi(2) <= (sphere.r + 2.0).powi(2) {
                continue;
            }
            for c in 0..3 {
                sum += (f64::from(a[c]) - f64::from(b[c])).powi(2);
                n += 1;
            }
        }
    }
    (sum / n as f64).sqrt()
}

#[test]
fn fit_from_found_lights_matches_the_fit_from_the_true_lp() {
    let dir = tempfile::tempdir().unwrap();
    let sphere = SynthSphere::default_for(SIZE);
    let opts = SynthOptions {
        scene: Scene::Bumps,
        size: SIZE,
        lights: None,
        held: 8,
        ambient: false,
        seed: 5,
        format: ImageFormat::Png8,
    };
    let mut rmse = Vec::new();
    for lp in [false, true] {
        let out = dir.path().join(format!("lp_{lp}.zip"));
        let extra = SphereCapture {
            spheres: vec![sphere],
            lp,
        };
        let written = write_capture_with(&opts, &extra, &out).unwrap();
        rmse.push(heldout_rmse(&written.capture, &written.held.unwrap(), &sphere));
    }
    eprintln!(
        "held-out RMSE: found lights {:.4}, true .lp {:.4}",
        rmse[0], rmse[1]
    );
    assert!((rmse[0] - rmse[1]).abs() <= 0.1, "{rmse:?}");
}

/// Fitting `path` fails with the error `check` accepts, and writes nothing.
fn refused(path: &Path, spheres: SphereOptions, check: impl Fn(&CaptureError) -> bool) {
    use relume::pipeline::{self, FitOptions, NoProgress, PipelineError};
    let mut out = Vec::new();
    let opts = FitOptions {
        spheres,
        ..FitOptions::default()
    };
    match pipeline::fit_to_archive(path, &opts, &NoProgress, &mut out) {
        Err(PipelineError::Capture(e)) => assert!(check(&e), "{e}"),
        Err(e) => panic!("{}: other error {e}", path.display()),
        Ok(_) => panic!("{}: fitted", path.display()),
    }
    assert!(out.is_empty(), "{}: bytes written", path.display());
}

#[test]
fn bad_sphere_captures_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let base = SynthSphere::default_for(SIZE);
    let given = |s: &SynthSphere| SphereOptions {
        circles: vec![circle_of(s)],
        ..SphereOptions::default()
    };
    // No sphere in the frame (and no .lp).
    let opts = SynthOptions {
        scene: Scene::Slippery,
        size: SIZE,
        lights: None,
        held: 0,
        ambient: false,
        seed: 3,
        format: ImageFormat::Png8,
    };
    let none = dir.path().join("none.zip");
    write_capture_with(
        &opts,
        &SphereCapture {
            spheres: vec![],
            lp: false,
        },
        &none,
    )
    .unwrap();
    refused(&none, SphereOptions::default(), |e| {
        matches!(e, CaptureError::NoSphereFound { photos: 40 }) && e.to_string().contains("--sphere")
    });
    // A circle outside the image.
    let (path, _) = synth(dir.path(), "outside.zip", ImageFormat::Png8, base, false);
    let outside = SphereOptions {
        circles: vec![Circle {
            x: f64::from(SIZE) - 10.0,
            y: 100.0,
            r: 30.0,
        }],
        ..SphereOptions::default()
    };
    refused(&path, outside, |e| {
        matches!(e, CaptureError::BadSphere { .. }) && e.to_string().contains("not inside the 384×384 image")
    });
    // The sphere in only the first 20 photos.
    let some = SynthSphere {
        only_first: Some(20),
        ..base
    };
    let (path, some_truth) = synth(dir.path(), "some.zip", ImageFormat::Png8, some, false);
    refused(&path, given(&some), |e| match e {
        // Refused, naming only photos that lack the sphere, and every one of
        // them lit from above 15°. Under the lowest lights (11.6° here) the
        // scene inside the circle is as dark as the sphere's body, so those
        // six are not told apart from a present sphere (docs/CAPTURES.md).
        CaptureError::SphereNotInAllPhotos { names, total, .. } => {
            let index = |n: &String| -> usize { n["light_".len()..n.len() - ".png".len()].parse().unwrap() };
            let named: std::collections::HashSet<usize> = names.iter().map(index).collect();
            let must: Vec<usize> = (20..40)
                .filter(|&i| some_truth[i][2].asin().to_degrees() > 15.0)
                .collect();
            eprintln!("absent: {names:?}");
            *total == 40
                && named.iter().all(|i| (20..40).contains(i))
                && must.len() == 14
                && must.iter().all(|i| named.contains(i))
        }
        _ => false,
    });
    // Two highlights of equal strength in every photo.
    let twin = SynthSphere {
        twin_highlight: true,
        ..base
    };
    let (path, _) = synth(dir.path(), "twin.zip", ImageFormat::Png8, twin, false);
    refused(&path, given(&twin), |e| match e {
        CaptureError::TooFewHighlights { ambiguous, total, .. } => *total == 40 && ambiguous.len() > 20,
        _ => false,
    });
}

/// A camera on its side: every photo of a sphere capture stored turned 90°
/// counter-clockwise with EXIF orientation 6 ("turn clockwise to display").
/// The capture is read as displayed, so the same sphere circle (in displayed
/// pixels) finds the same lights as the upright capture, within the same bounds.
#[test]
fn sphere_lights_are_found_in_the_displayed_frame() {
    use image::ImageEncoder;
    use std::io::{Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let sphere = SynthSphere::default_for(SIZE);
    let (path, truth) = synth(dir.path(), "upright.zip", ImageFormat::Png8, sphere, false);
    let mut upright = zip::ZipArchive::new(std::fs::File::open(&path).unwrap()).unwrap();
    let turned_path = dir.path().join("turned.zip");
    let mut out = zip::ZipWriter::new(std::fs::File::create(&turned_path).unwrap());
    // EXIF: little-endian TIFF, one IFD entry, Orientation (0x0112) = 6.
    let mut exif = b"II*\0".to_vec();
    exif.extend(8u32.to_le_bytes());
    exif.extend(1u16.to_le_bytes());
    exif.extend([0x12, 0x01, 3, 0]);
    exif.extend(1u32.to_le_bytes());
    exif.extend([6, 0, 0, 0]);
    exif.extend(0u32.to_le_bytes());
    for i in 0..upright.len() {
        let mut entry = upright.by_index(i).unwrap();
        let name = entry.name().to_string();
        let mut bytes = Vec::new();
        entry.read_to_end(&mut bytes).unwrap();
        if name.ends_with(".png") {
            let stored = image::load_from_memory(&bytes).unwrap().rotate270().into_rgb8();
            bytes.clear();
            let mut enc = image::codecs::png::PngEncoder::new(&mut bytes);
            enc.set_exif_metadata(exif.clone()).unwrap();
            enc.write_image(
                stored.as_raw(),
                stored.width(),
                stored.height(),
                image::ExtendedColorType::Rgb8,
            )
            .unwrap();
        }
        out.start_file(name, zip::write::SimpleFileOptions::default())
            .unwrap();
        out.write_all(&bytes).unwrap();
    }
    out.finish().unwrap();
    let opts = SphereOptions {
        circles: vec![circle_of(&sphere)],
        ..SphereOptions::default()
    };
    let cap = locate(&turned_path, &opts).unwrap();
    assert_eq!((cap.width(), cap.height()), (SIZE, SIZE));
    let (mean, max, n) = errors(&cap, &truth);
    eprintln!("turned: mean {mean:.3}° max {max:.3}° over {n}");
    assert_eq!(n, 40);
    assert!(mean < 0.5 && max < 1.5, "mean {mean} max {max}");
}
