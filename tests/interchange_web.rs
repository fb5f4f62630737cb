//! The relight web format (OpenLIME's `rti` layer), both ways: a fitted
//! texture exported with `relume export --format relight`, read back with the
//! format's own formula written here from its description (docs/INTERCHANGE.md,
//! not relume's evaluator), and imported again; bad folders refused by name.
//! The stored normals go out as relight-cli's `normals.png` (both layouts)
//! and come back in on import.

use std::path::Path;

use relume::archive;
use relume::interchange::relight_web::{self, RelightWebError};
use relume::interchange::InterchangeError;
use relume::model::{LightDir, Region};
use relume::pipeline::{self, FitOptions, NoProgress};
use relume::synth::{self, ImageFormat, Scene, SynthOptions};
use serde_json::Value;

const SIZE: u32 = 64;

/// A fitted archive of a synthetic capture, written under `dir`.
fn fitted(dir: &Path) -> std::path::PathBuf {
    fitted_with(dir, pipeline::DEFAULT_STORAGE)
}

/// As [`fitted`], stored as `storage` says.
fn fitted_with(dir: &Path, storage: pipeline::Storage) -> std::path::PathBuf {
    let capture = dir.join("capture.zip");
    let opts = SynthOptions {
        scene: Scene::Bumps,
        size: SIZE,
        lights: None,
        held: 0,
        ambient: false,
        seed: 11,
        format: ImageFormat::Png8,
    };
    synth::write_capture(&opts, &capture).unwrap();
    let tex = dir.join("t.relume");
    let mut file = std::fs::File::create(&tex).unwrap();
    let opts = FitOptions {
        storage,
        ..FitOptions::default()
    };
    pipeline::fit_to_archive(&capture, &opts, &NoProgress, &mut file).unwrap();
    tex
}

/// relume's relit level 0 (the CPU evaluator) in 8-bit values.
fn relume_relit(tex: &Path, l: &LightDir) -> Vec<u8> {
    let file = std::fs::File::open(tex).unwrap();
    let index = archive::open(&file).unwrap();
    let pick = pipeline::pick_level(&index.manifest, None, Some(0), None, None).unwrap();
    let relit = pipeline::relight_archive(&index, &file, pick, l, 1.0).unwrap();
    relit
        .rgb
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}

/// The web format's relighting, from info.json and the decoded planes alone:
/// L = Σ w_k·((q/255 − bias)·scale) over planes 3..8 with w = (1, x, y, x²,
/// x·y, y²), colour = (q/255 − bias)·scale of planes 0..2, out = L·colour.
fn web_relit(dir: &Path, l: &LightDir) -> Vec<u8> {
    let info: Value = serde_json::from_slice(&std::fs::read(dir.join("info.json")).unwrap()).unwrap();
    let scale: Vec<f64> = info["materials"][0]["scale"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let bias: Vec<f64> = info["materials"][0]["bias"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // decoded by libjpeg, as the browsers behind OpenLIME decode them
    let planes: Vec<Vec<u8>> = (0..3)
        .map(|j| {
            let bytes = std::fs::read(dir.join(format!("plane_{j}.jpg"))).unwrap();
            let mut d = mozjpeg::Decompress::builder()
                .from_mem(&bytes)
                .unwrap()
                .rgb()
                .unwrap();
            let rgb: Vec<u8> = d.read_scanlines().unwrap();
            d.finish().unwrap();
            rgb
        })
        .collect();
    let w = [1.0, l.x, l.y, l.x * l.x, l.x * l.y, l.y * l.y];
    let value = |plane: usize, t: usize| -> f64 {
        let (image, c) = (plane / 3, plane % 3);
        (f64::from(planes[image][t * 3 + c]) / 255.0 - bias[plane]) * scale[plane]
    };
    let texels = (SIZE * SIZE) as usize;
    let mut out = Vec::with_capacity(texels * 3);
    for t in 0..texels {
        let lum: f64 = (0..6).map(|k| w[k] * value(3 + k, t)).sum();
        for c in 0..3 {
            out.push((lum * value(c, t)).clamp(0.0, 1.0).mul_add(255.0, 0.0).round() as u8);
        }
    }
    out
}

fn diff(a: &[u8], b: &[u8]) -> (f64, u8) {
    let d: Vec<u8> = a.iter().zip(b).map(|(&x, &y)| x.abs_diff(y)).collect();
    let mean = d.iter().map(|&v| f64::from(v)).sum::<f64>() / d.len() as f64;
    (mean, *d.iter().max().unwrap())
}

fn export(tex: &Path, out: &Path, quality: u8) {
    let file = std::fs::File::open(tex).unwrap();
    let index = archive::open(&file).unwrap();
    let maps = archive::read_region(&index, &file, 0, Region::full(SIZE, SIZE)).unwrap();
    relight_web::write_folder(&maps.dequantise(), None, quality, &index.manifest.lights, out).unwrap();
}

const LIGHTS: [[f64; 3]; 4] = [
    [0.0, 0.0, 1.0],
    [0.6, 0.2, 0.77],
    [-0.5, -0.5, 0.71],
    [0.9, -0.1, 0.42],
];

/// Exported planes relit with the format's formula match `relume relight`
/// within the JPEG loss. Measured on this scene (mean, max absolute
/// difference in 8-bit values over four lights): quality 100 at most 0.15
/// and 2, quality 95 at most 1.4 and 8; bounded a little above.
#[test]
fn exported_folder_relights_like_relume_within_the_jpeg_loss() {
    let tmp = tempfile::tempdir().unwrap();
    let tex = fitted(tmp.path());
    for (quality, mean_bound, max_bound) in [(100u8, 0.3, 3u8), (95, 1.6, 10)] {
        let out = tmp.path().join(format!("web q{quality}"));
        export(&tex, &out, quality);
        let info: Value = serde_json::from_slice(&std::fs::read(out.join("info.json")).unwrap()).unwrap();
        assert_eq!(info["type"], "ptm");
        assert_eq!(info["colorspace"], "lrgb");
        assert_eq!(info["nplanes"], 9);
        assert_eq!(info["format"], "jpg");
        assert_eq!(
            (info["width"].as_u64(), info["height"].as_u64()),
            (Some(64), Some(64))
        );
        assert_eq!(info["quality"], quality);
        assert_eq!(info["lights"].as_array().unwrap().len(), 3 * 40);
        // colour planes: scale 1, bias 0, as relight writes them
        assert_eq!(
            &info["materials"][0]["scale"].as_array().unwrap()[..3],
            &[1.0, 1.0, 1.0]
        );
        assert_eq!(
            &info["materials"][0]["bias"].as_array().unwrap()[..3],
            &[0.0, 0.0, 0.0]
        );
        for [x, y, z] in LIGHTS {
            let l = LightDir::new(x, y, z).unwrap();
            let (mean, max) = diff(&web_relit(&out, &l), &relume_relit(&tex, &l));
            eprintln!("quality {quality}, light {x},{y},{z}: mean {mean:.3}, max {max}");
            assert!(
                mean <= mean_bound && max <= max_bound,
                "q{quality} {l:?}: mean {mean} max {max}"
            );
        }
    }
}

/// A folder relume exported imports again (as the folder or its info.json),
/// relighting like the folder itself within the 8-bit requantisation.
#[test]
fn exported_folder_imports_again() {
    let tmp = tempfile::tempdir().unwrap();
    let tex = fitted(tmp.path());
    let out = tmp.path().join("web");
    export(&tex, &out, 95);
    for path in [out.clone(), out.join("info.json")] {
        let maps = relight_web::read_folder(&path).unwrap();
        assert_eq!((maps.width, maps.height), (SIZE, SIZE));
        for [x, y, z] in LIGHTS {
            let l = LightDir::new(x, y, z).unwrap();
            let ours = relume::model::relight_float(&maps, Region::full(SIZE, SIZE), &l, 1.0).unwrap();
            let ours: Vec<u8> = ours
                .rgb
                .iter()
                .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect();
            let (mean, max) = diff(&ours, &web_relit(&out, &l));
            assert!(mean < 0.1 && max <= 1, "{l:?}: mean {mean} max {max}");
        }
    }
}

#[test]
fn bad_folders_are_refused_by_name_and_export_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let tex = fitted(tmp.path());
    let good = tmp.path().join("good");
    export(&tex, &good, 90);
    let copy = |name: &str| {
        let dir = tmp.path().join(name);
        std::fs::create_dir(&dir).unwrap();
        for f in ["info.json", "plane_0.jpg", "plane_1.jpg", "plane_2.jpg"] {
            std::fs::copy(good.join(f), dir.join(f)).unwrap();
        }
        dir
    };
    // a missing plane: the file is named
    let missing = copy("missing plane");
    std::fs::remove_file(missing.join("plane_2.jpg")).unwrap();
    let e = relight_web::read_folder(&missing).err().unwrap();
    assert!(
        matches!(&e, InterchangeError::Io { file, .. } if file.ends_with("plane_2.jpg")),
        "{e}"
    );
    // a truncated plane
    let truncated = copy("truncated");
    let bytes = std::fs::read(truncated.join("plane_1.jpg")).unwrap();
    std::fs::write(truncated.join("plane_1.jpg"), &bytes[..bytes.len() / 3]).unwrap();
    let e = relight_web::read_folder(&truncated).err().unwrap();
    assert!(
        matches!(&e, InterchangeError::RelightWeb { source: RelightWebError::BadPlane { file, .. }, .. } if file == "plane_1.jpg"),
        "{e}"
    );
    // a plane of another size
    let resized = copy("resized");
    image::RgbImage::new(8, 8)
        .save(resized.join("plane_0.jpg"))
        .unwrap();
    let e = relight_web::read_folder(&resized).err().unwrap();
    assert!(e.to_string().contains("8×8, info.json says 64×64"), "{e}");
    // another kind of RTI
    let hsh = copy("hsh");
    let mut info: Value = serde_json::from_slice(&std::fs::read(hsh.join("info.json")).unwrap()).unwrap();
    info["type"] = "hsh".into();
    std::fs::write(hsh.join("info.json"), info.to_string()).unwrap();
    let e = relight_web::read_folder(&hsh).err().unwrap();
    assert!(e.to_string().contains("type \"hsh\""), "{e}");
    // lying sizes are refused before any plane is read
    let huge = copy("huge");
    info["type"] = "ptm".into();
    info["width"] = 1_000_000.into();
    info["height"] = 1_000_000.into();
    std::fs::write(huge.join("info.json"), info.to_string()).unwrap();
    let e = relight_web::read_folder(&huge).err().unwrap();
    assert!(
        matches!(
            &e,
            InterchangeError::RelightWeb {
                source: RelightWebError::BadSize { .. },
                ..
            }
        ),
        "{e}"
    );
    // not JSON
    let junk = copy("junk");
    std::fs::write(junk.join("info.json"), "{\"width\": ").unwrap();
    assert!(matches!(
        relight_web::read_folder(&junk).err().unwrap(),
        InterchangeError::RelightWeb {
            source: RelightWebError::BadInfo(_),
            ..
        }
    ));
    // export into a folder that holds something: refused, the folder untouched
    let file = std::fs::File::open(&tex).unwrap();
    let index = archive::open(&file).unwrap();
    let maps = archive::read_region(&index, &file, 0, Region::full(SIZE, SIZE))
        .unwrap()
        .dequantise();
    let e = relight_web::write_folder(&maps, None, 95, &[], &junk).unwrap_err();
    assert!(e.to_string().contains("not empty"), "{e}");
    assert_eq!(std::fs::read(junk.join("info.json")).unwrap(), b"{\"width\": ");
    // non-finite maps: refused, nothing written, no temporary folder left
    let mut bad = maps.clone();
    bad.coef[7] = f32::NAN;
    let target = tmp.path().join("never");
    assert!(relight_web::write_folder(&bad, None, 95, &[], &target).is_err());
    assert!(!target.exists());
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".relume-web-"))
        .collect();
    assert!(leftovers.is_empty());
}

/// Runs the relume binary in `dir`: its stderr, and whether it succeeded.
fn relume(args: &[&str], dir: &Path) -> (bool, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn angle_deg(a: [f32; 3], b: [f32; 3]) -> f64 {
    let dot: f64 = (0..3).map(|i| f64::from(a[i]) * f64::from(b[i])).sum();
    let len = |v: [f32; 3]| v.iter().map(|&c| f64::from(c).powi(2)).sum::<f64>().sqrt();
    (dot / (len(a) * len(b))).clamp(-1.0, 1.0).acos().to_degrees()
}

fn stored_normals(tex: &Path, level: u32) -> archive::StoredNormals {
    let file = std::fs::File::open(tex).unwrap();
    let index = archive::open(&file).unwrap();
    let info = index.manifest.level(level).unwrap();
    archive::read_normals(&index, &file, level, Region::full(info.width, info.height)).unwrap()
}

/// `export --format relight` writes the stored normals as normals.png (8-bit
/// RGB, rgb = round(255·(n + 1)/2), exactly the stored normals' encoding) in
/// both layouts; `import` of the folder stores them as the texture's normals:
/// the same nx, ny codes as the original (the PNG's 8-bit grid, rgb =
/// round(255·(n + 1)/2), is the archive's code grid), so the same normals.
#[test]
fn the_stored_normals_go_out_as_normals_png_and_come_back_in() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // version 1 both ways: the codes compared below are the texture's one
    // quantisation of the normals
    let tex = fitted_with(d, pipeline::Storage::Lossless);
    let stored = stored_normals(&tex, 0);
    let (ok, printed) = relume(&["export", "t.relume", "--format", "relight", "-o", "web"], d);
    assert!(ok, "{printed}");
    assert!(printed.contains("normals.png: the stored normals"), "{printed}");
    let png = image::open(d.join("web/normals.png")).unwrap();
    assert_eq!(png.color(), image::ColorType::Rgb8);
    let want: Vec<u8> = stored
        .normals
        .iter()
        .flat_map(|&n| relume::model::normals::encode_normal_rgb8(n))
        .collect();
    assert_eq!(png.to_rgb8().into_raw(), want);
    // info.json is relight's, with no entry for the normals
    let info: Value = serde_json::from_slice(&std::fs::read(d.join("web/info.json")).unwrap()).unwrap();
    assert!(!info.to_string().contains("normal"), "{info}");

    // the Deep Zoom layout at level 1: one normals.png of that level
    let (ok, printed) = relume(
        &[
            "export", "t.relume", "--format", "relight", "--layout", "deepzoom", "--level", "1", "-o", "dz",
        ],
        d,
    );
    assert!(ok, "{printed}");
    let level1: Vec<u8> = stored_normals(&tex, 1)
        .normals
        .iter()
        .flat_map(|&n| relume::model::normals::encode_normal_rgb8(n))
        .collect();
    let png = image::open(d.join("dz/normals.png")).unwrap();
    assert_eq!((png.width(), png.height()), (SIZE / 2, SIZE / 2));
    assert_eq!(png.to_rgb8().into_raw(), level1);

    // imported again: the normal group holds them, and the export says so
    let (ok, printed) = relume(&["import", "web", "-o", "back.relume", "--lossless"], d);
    assert!(ok, "{printed}");
    assert!(
        printed.contains("normals.png: stored as the texture's normals"),
        "{printed}"
    );
    let back = stored_normals(&d.join("back.relume"), 0);
    let e: Vec<f64> = back
        .normals
        .iter()
        .zip(&stored.normals)
        .map(|(a, b)| angle_deg(*a, *b))
        .collect();
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    let worst = e.iter().copied().fold(0.0, f64::max);
    eprintln!("normals.png round trip: mean {mean:.2e}°, worst {worst:.2e}°");
    let codes = |tex: &Path| {
        let file = std::fs::File::open(tex).unwrap();
        let index = archive::open(&file).unwrap();
        let all = archive::read_normal_codes(&index, &file, 0, Region::full(SIZE, SIZE)).unwrap();
        all.chunks_exact(3).map(|c| [c[0], c[1]]).collect::<Vec<_>>()
    };
    assert!(
        codes(&d.join("back.relume")) == codes(&tex),
        "nx, ny codes differ"
    );
    assert_eq!(back.normals, stored.normals);
    assert!(back.confidence.iter().all(|&c| c == 1.0));
    let (ok, printed) = relume(
        &["export", "back.relume", "--format", "normals", "-o", "n.png"],
        d,
    );
    assert!(ok && printed.contains("normals from the capture"), "{printed}");
    // and the Deep Zoom folder imports with its normals too (level 1's size)
    let (ok, printed) = relume(&["import", "dz", "-o", "dz.relume"], d);
    assert!(ok, "{printed}");
    assert_eq!(stored_normals(&d.join("dz.relume"), 0).width, SIZE / 2);

    // without normals.png: a texture without normals, as before
    std::fs::remove_file(d.join("web/normals.png")).unwrap();
    let (ok, printed) = relume(&["import", "web", "-o", "plain.relume"], d);
    assert!(ok && !printed.contains("normals.png"), "{printed}");
    let file = std::fs::File::open(d.join("plain.relume")).unwrap();
    assert!(!archive::open(&file).unwrap().manifest.has_normals());
}

/// A normals.png of the wrong size, a grey one or one with a zero normal is
/// refused by name, and nothing is written.
#[test]
fn a_bad_normals_png_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let tex = fitted(d);
    export(&tex, &d.join("web"), 95);
    let cases: [(&str, image::DynamicImage, &str); 3] = [
        (
            "wrong size",
            image::DynamicImage::ImageRgb8(image::RgbImage::from_pixel(
                SIZE,
                SIZE + 1,
                image::Rgb([128, 128, 255]),
            )),
            "it is 64×65, info.json says 64×64",
        ),
        (
            "grey",
            image::DynamicImage::ImageLuma8(image::GrayImage::from_pixel(SIZE, SIZE, image::Luma([200]))),
            "normals.png",
        ),
        (
            "zero normal",
            {
                let mut img = image::RgbImage::from_pixel(SIZE, SIZE, image::Rgb([128, 128, 255]));
                img.put_pixel(3, 5, image::Rgb([128, 128, 128]));
                image::DynamicImage::ImageRgb8(img)
            },
            "(3, 5)",
        ),
    ];
    for (what, img, says) in cases {
        img.save(d.join("web/normals.png")).unwrap();
        let (ok, printed) = relume(&["import", "web", "-o", "x.relume"], d);
        assert!(!ok, "{what}: {printed}");
        assert!(
            printed.contains("normals.png") && printed.contains(says),
            "{what}: {printed}"
        );
        assert!(!d.join("x.relume").exists(), "{what}");
    }
}
