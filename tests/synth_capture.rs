//! Synthetic captures: archive contents, light files, exact image values and
//! analytic ground truth checked against values computed by hand.

use std::collections::BTreeSet;
use std::io::{Cursor, Read};
use std::path::Path;

use relume::synth::{
    default_lights, write_capture, ImageFormat, LightDir, Scene, SceneData, SynthError, SynthOptions,
    HELD_MIN_SEPARATION_DEG, MAX_SIZE,
};

fn options(scene: Scene, size: u32, lights: Option<usize>, held: usize, format: ImageFormat) -> SynthOptions {
    SynthOptions {
        scene,
        size,
        lights,
        held,
        ambient: true,
        seed: 7,
        format,
    }
}

fn entries(path: &Path) -> BTreeSet<String> {
    let zip = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    zip.file_names().map(String::from).collect()
}

fn read_entry(path: &Path, name: &str) -> Vec<u8> {
    let mut zip = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut entry = zip.by_name(name).unwrap();
    let mut bytes = Vec::new();
    entry.read_to_end(&mut bytes).unwrap();
    bytes
}

/// Parses a .lp file by hand: count line, then `filename x y z` (last three fields).
fn parse_lp(text: &str) -> Vec<(String, [f64; 3])> {
    let mut lines = text.lines();
    let count: usize = lines.next().unwrap().trim().parse().unwrap();
    let rows: Vec<(String, [f64; 3])> = lines
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let fields: Vec<&str> = line.split_whitespace().collect();
            let n = fields.len();
            assert!(n >= 4, "short line {line:?}");
            let v = [fields[n - 3], fields[n - 2], fields[n - 1]].map(|f| f.parse::<f64>().unwrap());
            (fields[..n - 3].join(" "), v)
        })
        .collect();
    assert_eq!(rows.len(), count);
    rows
}

fn angle_deg(a: &LightDir, b: &LightDir) -> f64 {
    (a.x * b.x + a.y * b.y + a.z * b.z)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn same_seed_gives_same_bytes_and_another_seed_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(Scene::Bumps, 40, Some(8), 3, ImageFormat::Png8);
    let a = write_capture(&opts, &dir.path().join("a.zip")).unwrap();
    let b = write_capture(&opts, &dir.path().join("b.zip")).unwrap();
    let read = |p: &Path| std::fs::read(p).unwrap();
    assert_eq!(read(&a.capture), read(&b.capture));
    assert_eq!(read(a.held.as_ref().unwrap()), read(b.held.as_ref().unwrap()));
    assert_eq!(a.train_lights, b.train_lights);
    assert_eq!(a.held_lights, b.held_lights);
    let other = SynthOptions { seed: 8, ..opts };
    let c = write_capture(&other, &dir.path().join("c.zip")).unwrap();
    assert_ne!(read(&a.capture), read(&c.capture));
}

#[test]
fn lp_lists_exactly_the_training_lights_as_unit_vectors() {
    let dir = tempfile::tempdir().unwrap();
    for lights in [None, Some(13)] {
        let out = dir.path().join("capture.zip");
        let written =
            write_capture(&options(Scene::Lambert, 16, lights, 0, ImageFormat::Png8), &out).unwrap();
        assert_eq!(written.train_lights.len(), lights.unwrap_or(40));
        let lp = String::from_utf8(read_entry(&out, "lights.lp")).unwrap();
        let rows = parse_lp(&lp);
        let names = entries(&out);
        assert_eq!(rows.len(), written.train_lights.len());
        for (i, ((name, v), l)) in rows.iter().zip(&written.train_lights).enumerate() {
            assert_eq!(name, &format!("light_{i:03}.png"));
            assert!(names.contains(name));
            // Written with round-trip precision: exactly the vectors returned.
            assert_eq!(*v, [l.x, l.y, l.z]);
            let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!((norm - 1.0).abs() < 1e-12 && v[2] > 0.0, "{v:?}");
        }
    }
}

#[test]
fn default_capture_uses_the_forty_icosahedral_lights() {
    let lights = default_lights();
    assert_eq!(lights.len(), 40);
    for (i, a) in lights.iter().enumerate() {
        assert!(a.z > 0.0);
        assert!(lights[i + 1..].iter().all(|b| angle_deg(a, b) > 1.0));
    }
    let dir = tempfile::tempdir().unwrap();
    let out = write_capture(
        &options(Scene::Lambert, 8, None, 0, ImageFormat::Png8),
        &dir.path().join("c.zip"),
    )
    .unwrap();
    assert_eq!(out.train_lights, lights);
}

#[test]
fn held_lights_are_new_directions_and_their_archive_lists_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("capture.zip");
    let written = write_capture(&options(Scene::Slippery, 24, None, 6, ImageFormat::Png8), &out).unwrap();
    let held_path = dir.path().join("capture.held.zip");
    assert_eq!(written.held.as_deref(), Some(held_path.as_path()));
    assert_eq!(written.held_lights.len(), 6);
    for h in &written.held_lights {
        for t in &written.train_lights {
            assert!(angle_deg(h, t) >= HELD_MIN_SEPARATION_DEG, "{h:?} is near {t:?}");
        }
    }
    let rows = parse_lp(&String::from_utf8(read_entry(&held_path, "lights.lp")).unwrap());
    let got: Vec<[f64; 3]> = rows.iter().map(|r| r.1).collect();
    let want: Vec<[f64; 3]> = written.held_lights.iter().map(|l| [l.x, l.y, l.z]).collect();
    assert_eq!(got, want);
    let expected: BTreeSet<String> = ["capture.json", "lights.lp"]
        .into_iter()
        .map(String::from)
        .chain((0..6).map(|i| format!("held_{i:03}.png")))
        .collect();
    assert_eq!(
        entries(&held_path),
        expected,
        "held archive: images + .lp, no ambient"
    );
}

#[test]
fn held_archive_exists_iff_held_lights_are_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    for held in [0, 2] {
        let out = dir.path().join(format!("h{held}.zip"));
        let written =
            write_capture(&options(Scene::Bumps, 8, Some(6), held, ImageFormat::Png8), &out).unwrap();
        let held_path = dir.path().join(format!("h{held}.held.zip"));
        assert_eq!(held_path.exists(), held > 0);
        assert_eq!(written.held.is_some(), held > 0);
        assert_eq!(written.held_lights.len(), held);
    }
}

#[test]
fn archive_holds_the_expected_entries() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.zip");
    write_capture(&options(Scene::Slippery, 8, None, 0, ImageFormat::Png16), &out).unwrap();
    let mut expected: BTreeSet<String> = ["capture.json", "lights.lp", "ambient.png"]
        .into_iter()
        .map(String::from)
        .collect();
    expected.extend((0..40).map(|i| format!("light_{i:03}.png")));
    assert_eq!(entries(&out), expected);
    let json: serde_json::Value = serde_json::from_slice(&read_entry(&out, "capture.json")).unwrap();
    assert_eq!(json["ambient"], "ambient.png");
    assert!(json["title"].as_str().unwrap().contains("slippery"));

    let no_ambient = SynthOptions {
        ambient: false,
        format: ImageFormat::Exr,
        ..options(Scene::Slippery, 8, Some(1000), 0, ImageFormat::Exr)
    };
    let out = dir.path().join("d.zip");
    write_capture(&no_ambient, &out).unwrap();
    let names = entries(&out);
    assert_eq!(names.len(), 1002);
    assert!(names.contains("light_000.exr") && names.contains("light_999.exr"));
    let json: serde_json::Value = serde_json::from_slice(&read_entry(&out, "capture.json")).unwrap();
    assert!(json.get("ambient").is_none());
}

#[test]
fn lambert_flat_texel_is_albedo_times_lz_exactly() {
    let data = SceneData::new(Scene::Lambert, 64, 48, 3);
    // The corners lie outside the undulating disc (radius 0.85 of the half short side).
    for (x, y) in [(0, 0), (63, 0), (0, 47), (63, 47)] {
        let n = data.normal(x, y);
        assert!(n[0] == 0.0 && n[1] == 0.0 && n[2] == 1.0, "{n:?}");
        let albedo = data.albedo(x, y);
        for l in default_lights()
            .iter()
            .chain(&[LightDir::new(-0.9, 0.2, 0.1).unwrap()])
        {
            let value = data.render_texel(x, y, l);
            let lz = l.z as f32;
            assert_eq!(value, [albedo[0] * lz, albedo[1] * lz, albedo[2] * lz]);
        }
    }
}

#[test]
fn lambert_tilted_texel_is_albedo_times_cosine() {
    // Away from the flat corners the value is still albedo · max(0, n·l) with the
    // scene's normal, and it goes to zero for a light behind the tangent plane.
    let data = SceneData::new(Scene::Lambert, 64, 64, 3);
    let (x, y) = (20, 30);
    let n = data.normal(x, y).map(f64::from);
    assert!(n[2] < 0.9999, "texel should be tilted: {n:?}");
    let albedo = data.albedo(x, y).map(f64::from);
    for l in default_lights() {
        let cosine = (n[0] * l.x + n[1] * l.y + n[2] * l.z).max(0.0);
        let value = data.render_texel(x, y, &l);
        for c in 0..3 {
            assert!((f64::from(value[c]) - albedo[c] * cosine).abs() < 1e-6);
        }
    }
    let grazing = LightDir::new(-n[0], -n[1], 0.0001).unwrap();
    assert_eq!(data.render_texel(x, y, &grazing), [0.0; 3]);
}

#[test]
fn slippery_base_texel_is_the_phong_value_by_hand() {
    let data = SceneData::new(Scene::Slippery, 64, 64, 11);
    for l in default_lights() {
        let (lx, ly, lz) = (l.x, l.y, l.z);
        // h = normalize(l + v), v = (0, 0, 1); on the base n = (0, 0, 1).
        let h_z = (lz + 1.0) / (lx * lx + ly * ly + (lz + 1.0) * (lz + 1.0)).sqrt();
        let expected = 0.5 * 0.4 * lz + 0.6 * h_z.powi(12);
        for (x, y) in [(0, 0), (63, 2)] {
            let value = data.render_texel(x, y, &l);
            for c in 0..3 {
                assert!(
                    (f64::from(value[c]) - expected).abs() < 2e-6,
                    "{value:?} vs {expected}"
                );
            }
        }
    }
}

#[test]
fn slippery_dome_texel_is_the_phong_value_by_hand() {
    // On the dome the normal is the sphere's: (s, t, √(ρ² − r²))/ρ, ρ = 0.8 / sin 60°,
    // with t running up the image.
    let size = 80u32;
    let data = SceneData::new(Scene::Slippery, size, size, 11);
    let (x, y) = (30u32, 25u32);
    let half = f64::from(size) / 2.0;
    let (s, t) = (
        (f64::from(x) + 0.5 - half) / half,
        (half - (f64::from(y) + 0.5)) / half,
    );
    let rho = 0.8 / 60f64.to_radians().sin();
    let n = [s / rho, t / rho, (rho * rho - s * s - t * t).sqrt() / rho];
    let albedo = data.albedo(x, y).map(f64::from);
    let l = LightDir::new(-0.4, 0.5, 0.75).unwrap();
    let hl = (l.x * l.x + l.y * l.y + (l.z + 1.0) * (l.z + 1.0)).sqrt();
    let h = [l.x / hl, l.y / hl, (l.z + 1.0) / hl];
    let n_dot_l = n[0] * l.x + n[1] * l.y + n[2] * l.z;
    let n_dot_h = n[0] * h[0] + n[1] * h[1] + n[2] * h[2];
    assert!(n_dot_l > 0.5);
    let value = data.render_texel(x, y, &l);
    for c in 0..3 {
        let expected = albedo[c] * 0.4 * n_dot_l + 0.6 * n_dot_h.powi(12);
        assert!(
            (f64::from(value[c]) - expected).abs() < 2e-6,
            "{value:?} {expected}"
        );
    }
}

/// The decoded 8-bit PNG equals round(clamp(v, 0, 1)·255) of the render, also
/// for the ambient image; the 16-bit one round(clamp(v, 0, 1)·65535).
#[test]
fn png_images_decode_to_the_quantised_render() {
    let dir = tempfile::tempdir().unwrap();
    let (size, seed) = (33u32, 7u64);
    for (format, levels) in [(ImageFormat::Png8, 255.0f32), (ImageFormat::Png16, 65535.0)] {
        let out = dir.path().join("q.zip");
        let opts = options(Scene::Slippery, size, Some(6), 0, format);
        let written = write_capture(&opts, &out).unwrap();
        let data = SceneData::new(Scene::Slippery, size, size, seed);
        let check = |name: &str, values: &[f32]| {
            let decoded = image::load_from_memory(&read_entry(&out, name)).unwrap();
            assert_eq!((decoded.width(), decoded.height()), (size, size));
            let got: Vec<u32> = match format {
                ImageFormat::Png8 => decoded.to_rgb8().into_raw().into_iter().map(u32::from).collect(),
                _ => decoded.to_rgb16().into_raw().into_iter().map(u32::from).collect(),
            };
            let want: Vec<u32> = values
                .iter()
                .map(|v| (v.clamp(0.0, 1.0) * levels).round() as u32)
                .collect();
            assert_eq!(got, want, "{name}");
        };
        check("ambient.png", &data.render_ambient());
        for (i, l) in written.train_lights.iter().enumerate() {
            check(&format!("light_{i:03}.png"), &data.render(l));
        }
    }
}

#[test]
fn exr_images_round_trip_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("e.zip");
    let size = 21u32;
    let written = write_capture(&options(Scene::Bumps, size, Some(3), 1, ImageFormat::Exr), &out).unwrap();
    let data = SceneData::new(Scene::Bumps, size, size, 7);
    let decode = |bytes: Vec<u8>| -> Vec<f32> {
        use exr::prelude::{ReadChannels, ReadLayers};
        let image = exr::prelude::read()
            .no_deep_data()
            .largest_resolution_level()
            .rgb_channels(
                |resolution, _| vec![0f32; resolution.width() * resolution.height() * 3],
                move |pixels: &mut Vec<f32>, p: exr::prelude::Vec2<usize>, (r, g, b): (f32, f32, f32)| {
                    let i = 3 * (p.y() * size as usize + p.x());
                    pixels[i..i + 3].copy_from_slice(&[r, g, b]);
                },
            )
            .first_valid_layer()
            .all_attributes()
            .from_buffered(Cursor::new(bytes))
            .unwrap();
        image.layer_data.channel_data.pixels
    };
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    for (i, l) in written.train_lights.iter().enumerate() {
        let got = decode(read_entry(&out, &format!("light_{i:03}.exr")));
        assert_eq!(bits(&got), bits(&data.render(l)));
    }
    assert_eq!(
        bits(&decode(read_entry(&out, "ambient.exr"))),
        bits(&data.render_ambient())
    );
    let held = written.held.unwrap();
    let got = decode(read_entry(&held, "held_000.exr"));
    assert_eq!(bits(&got), bits(&data.render(&written.held_lights[0])));
}

#[test]
fn jpeg_images_stay_close_to_the_render() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("j.zip");
    let size = 64u32;
    let written = write_capture(
        &options(
            Scene::Lambert,
            size,
            Some(2),
            0,
            ImageFormat::Jpeg { quality: 95 },
        ),
        &out,
    )
    .unwrap();
    let data = SceneData::new(Scene::Lambert, size, size, 7);
    let decoded = image::load_from_memory(&read_entry(&out, "light_000.jpg"))
        .unwrap()
        .to_rgb8();
    let want = data.render(&written.train_lights[0]);
    let mean_error = decoded
        .into_raw()
        .iter()
        .zip(&want)
        .map(|(&g, &w)| (f64::from(g) - f64::from(w.clamp(0.0, 1.0) * 255.0)).abs())
        .sum::<f64>()
        / want.len() as f64;
    assert!(mean_error < 2.0, "mean error {mean_error} levels");
}

fn listing(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect()
}

#[test]
fn bad_options_are_refused_before_writing_anything() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.zip");
    let base = options(Scene::Lambert, 8, None, 2, ImageFormat::Png8);
    let cases = [
        (
            SynthOptions {
                size: 0,
                ..base.clone()
            },
            "size",
        ),
        (
            SynthOptions {
                size: MAX_SIZE + 1,
                ..base.clone()
            },
            "size",
        ),
        (
            SynthOptions {
                lights: Some(0),
                ..base.clone()
            },
            "lights",
        ),
        (
            SynthOptions {
                lights: Some(1_000_000),
                ..base.clone()
            },
            "lights",
        ),
        (
            SynthOptions {
                held: 1_000_000,
                ..base.clone()
            },
            "lights",
        ),
        (
            SynthOptions {
                format: ImageFormat::Jpeg { quality: 0 },
                ..base.clone()
            },
            "quality",
        ),
    ];
    for (opts, what) in cases {
        let err = write_capture(&opts, &out).unwrap_err();
        let ok = match what {
            "size" => matches!(err, SynthError::BadSize { .. }),
            "lights" => matches!(err, SynthError::BadLightCount { .. }),
            _ => matches!(err, SynthError::BadQuality(0)),
        };
        assert!(ok, "{what}: {err:?}");
        assert!(listing(dir.path()).is_empty());
    }
}

#[test]
fn failed_writes_leave_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(Scene::Lambert, 8, Some(6), 2, ImageFormat::Png8);
    // The destination is a folder: the final rename fails after both archives
    // were written; neither the temporaries nor the held archive may remain.
    let blocked = dir.path().join("capture.zip");
    std::fs::create_dir(&blocked).unwrap();
    let err = write_capture(&opts, &blocked).unwrap_err();
    assert!(
        matches!(&err, SynthError::Io { path, .. } if path == &blocked),
        "{err:?}"
    );
    assert_eq!(listing(dir.path()), BTreeSet::from(["capture.zip".to_string()]));
    assert!(listing(&blocked).is_empty());
    // The held destination is a folder: the capture taken back too.
    let held_blocked = dir.path().join("other.held.zip");
    std::fs::create_dir(&held_blocked).unwrap();
    let err = write_capture(&opts, &dir.path().join("other.zip")).unwrap_err();
    assert!(
        matches!(&err, SynthError::Io { path, .. } if path == &held_blocked),
        "{err:?}"
    );
    assert_eq!(
        listing(dir.path()),
        BTreeSet::from(["capture.zip".to_string(), "other.held.zip".to_string()])
    );
    // The folder does not exist: the error names it.
    let missing = dir.path().join("missing");
    let err = write_capture(&opts, &missing.join("c.zip")).unwrap_err();
    assert!(
        matches!(&err, SynthError::Io { path, .. } if path == &missing),
        "{err:?}"
    );
    assert!(err.to_string().contains("missing"));
}
