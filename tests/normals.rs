//! Normals ↔ coefficients (docs/CONVENTIONS.md, "Normals"): normals from the
//! coefficients fitted to the Lambertian synth scene against its analytic
//! normals; coefficients made from normals, relit under held-out lights,
//! against a Lambert render; the CLI round trip (`from-normals`, `export
//! --format normals`) and its refusals; the HTTP normal tiles.

#[path = "support/child_server.rs"]
mod child_server;
#[path = "support/http1.rs"]
mod http1;

use std::path::Path;
use std::process::Command;

use relume::model::normals::{angle_deg, malzbender_maximum, normals_of_float, LambertFitter};
use relume::model::{fit_images, ColorMode, Image, ValueSpace, DEFAULT_RCOND, TERMS};
use relume::synth::{default_lights, held_out_lights, Scene, SceneData};

const SIZE: u32 = 64;

fn scene_normals(scene: &SceneData) -> Vec<[f32; 3]> {
    (0..scene.height)
        .flat_map(|y| (0..scene.width).map(move |x| (x, y)))
        .map(|(x, y)| scene.normal(x, y))
        .collect()
}

fn mean_angle(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    a.iter().zip(b).map(|(p, q)| angle_deg(*p, *q)).sum::<f64>() / a.len() as f64
}

/// Measured: 0.075° mean on the 64² Lambert scene with the 40 default lights
/// (1.04° with the uncorrected closed form; no texel falls back); the issue's
/// bound is 3°.
#[test]
fn normals_from_fitted_coefficients_of_the_lambert_scene() {
    let scene = SceneData::new(Scene::Lambert, SIZE, SIZE, 1);
    let lights = default_lights();
    let images: Vec<Image> = lights
        .iter()
        .map(|l| Image::rgb_f32(SIZE, SIZE, scene.render(l)))
        .collect();
    let fit = fit_images(
        &lights,
        &images,
        None,
        ColorMode::Fit,
        ValueSpace::Encoded,
        DEFAULT_RCOND,
    )
    .unwrap();
    let map = normals_of_float(&fit.maps);
    let truth = scene_normals(&scene);
    let mean = mean_angle(&map.normals, &truth);
    // the uncorrected closed form, for the record
    let raw: Vec<[f32; 3]> = fit
        .maps
        .coef
        .chunks_exact(TERMS)
        .map(|k| match malzbender_maximum(k) {
            Some((u, v)) => [u as f32, v as f32, (1.0 - u * u - v * v).sqrt() as f32],
            None => [0.0, 0.0, 1.0],
        })
        .collect();
    eprintln!(
        "lambert scene: uncorrected closed form, mean {:.3}°",
        mean_angle(&raw, &truth)
    );
    eprintln!(
        "lambert scene: normals from coefficients, mean angular error {mean:.3}°, {} fallbacks",
        map.fallbacks
    );
    assert!(mean <= 3.0, "mean angular error {mean}°");
    assert_eq!(map.fallbacks, 0);
}

/// Lambert render of the scene's normals and albedo vs the coefficients made
/// from them, relit under held-out lights. The biquadratic cannot follow the
/// clamp at the terminator nor the curve of n·l in (lu, lv) exactly: measured
/// RMSE 5.85 (8-bit units); bounded at 6.2.
#[test]
fn coefficients_from_normals_relight_like_lambert() {
    let scene = SceneData::new(Scene::Lambert, SIZE, SIZE, 2);
    let normals = scene_normals(&scene);
    let albedo: Vec<f32> = (0..SIZE)
        .flat_map(|y| (0..SIZE).map(move |x| (x, y)))
        .flat_map(|(x, y)| scene.albedo(x, y))
        .collect();
    let maps = LambertFitter::new()
        .maps(SIZE, SIZE, &normals, Some(&albedo))
        .unwrap();
    let held = held_out_lights(24, 5, &[]);
    let (mut sum, mut count) = (0f64, 0usize);
    for l in &held {
        let b = l.basis();
        for t in 0..normals.len() {
            let n = normals[t];
            let lambert = (n[0] as f64 * l.x + n[1] as f64 * l.y + n[2] as f64 * l.z).max(0.0);
            let f: f64 = (0..TERMS).map(|j| maps.coef[t * TERMS + j] as f64 * b[j]).sum();
            for c in 0..3 {
                let want = albedo[t * 3 + c] as f64 * lambert;
                let got = (maps.color[t * 3 + c] as f64 * f).max(0.0);
                sum += ((got - want) * 255.0).powi(2);
                count += 1;
            }
        }
    }
    let rmse = (sum / count as f64).sqrt();
    eprintln!("normals → coefficients → relit vs Lambert, held-out RMSE {rmse:.3} (8-bit units)");
    assert!(rmse <= 6.2, "held-out RMSE {rmse}");
}

fn relume(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .output()
        .expect("run relume")
}

fn write_png(path: &Path, w: u32, h: u32, color: image::ColorType, bytes: &[u8]) {
    image::save_buffer(path, bytes, w, h, color).unwrap();
}

/// A 40 × 24 field of normals tilted up to 70° in every direction (the
/// closed form up to 46°, the linear-term fallback beyond).
fn tilted_normals(w: u32, h: u32) -> Vec<[f32; 3]> {
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| {
            let tilt = (70.0 * x as f64 / (w - 1) as f64).to_radians();
            let az = (360.0 * y as f64 / h as f64).to_radians();
            [
                (tilt.sin() * az.cos()) as f32,
                (tilt.sin() * az.sin()) as f32,
                tilt.cos() as f32,
            ]
        })
        .collect()
}

fn read_normals_png(path: &Path) -> (u32, u32, Vec<[f32; 3]>) {
    let img = image::open(path).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let normals = img
        .pixels()
        .map(|p| p.0.map(|q| 2.0 * q as f32 / 255.0 - 1.0))
        .collect();
    (w, h, normals)
}

#[test]
fn from_normals_then_export_round_trips_within_two_degrees() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (40, 24);
    let normals = tilted_normals(w, h);
    // 16-bit input so that the input itself is exact to 0.003°
    let mut bytes = Vec::new();
    for n in &normals {
        for c in n {
            let q = (((c + 1.0) / 2.0) * 65535.0).round() as u16;
            bytes.extend_from_slice(&q.to_ne_bytes());
        }
    }
    let normal_png = dir.path().join("my normals.png");
    write_png(&normal_png, w, h, image::ColorType::Rgb16, &bytes);
    // DirectX twin: green flipped
    let dx: Vec<u8> = normals
        .iter()
        .flat_map(|n| [n[0], -n[1], n[2]].map(|c| (((c + 1.0) / 2.0) * 255.0).round() as u8))
        .collect();
    let dx_png = dir.path().join("dx.png");
    write_png(&dx_png, w, h, image::ColorType::Rgb8, &dx);
    for (input, convention, bound) in [(&normal_png, "gl", 2.0), (&dx_png, "dx", 2.0)] {
        let texture = dir.path().join(format!("from {convention}.relume"));
        let out = relume(&[
            "from-normals",
            "--normal",
            input.to_str().unwrap(),
            "--normal-convention",
            convention,
            "-o",
            texture.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let info = relume(&["info", texture.to_str().unwrap()]);
        assert!(String::from_utf8_lossy(&info.stdout).contains("\"normals\""));
        let exported = dir.path().join(format!("out {convention}.png"));
        let out = relume(&[
            "export",
            texture.to_str().unwrap(),
            "--format",
            "normals",
            "-o",
            exported.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let (ew, eh, back) = read_normals_png(&exported);
        assert_eq!((ew, eh), (w, h));
        let mean = mean_angle(&back, &normals);
        let worst = back
            .iter()
            .zip(&normals)
            .map(|(p, q)| angle_deg(*p, *q))
            .fold(0f64, f64::max);
        eprintln!("round trip ({convention}): mean {mean:.3}°, worst {worst:.3}°");
        assert!(worst <= bound, "{convention}: worst {worst}° (mean {mean}°)");
        // --level: the 2 × 2 reduction's normals, at that level's size
        let level1 = dir.path().join(format!("level1 {convention}.png"));
        let out = relume(&[
            "export",
            texture.to_str().unwrap(),
            "--format",
            "normals",
            "--level",
            "1",
            "-o",
            level1.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let (lw, lh, _) = read_normals_png(&level1);
        assert_eq!((lw, lh), (w / 2, h / 2));
    }
}

#[test]
fn from_normals_refuses_bad_maps_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name);
    let flat: Vec<u8> = [128u8, 128, 255].repeat(16);
    write_png(&d("n.png"), 4, 4, image::ColorType::Rgb8, &flat);
    write_png(&d("albedo5.png"), 5, 4, image::ColorType::Rgb8, &[200u8; 60]);
    write_png(&d("grey.png"), 4, 4, image::ColorType::L8, &[128u8; 16]);
    let mut zero = flat.clone();
    zero[3 * 6..3 * 6 + 3].copy_from_slice(&[128, 128, 128]);
    write_png(&d("zero.png"), 4, 4, image::ColorType::Rgb8, &zero);
    let cases: [(&[&str], &str); 3] = [
        (&["--normal", "n.png", "--albedo", "albedo5.png"], "same size"),
        (&["--normal", "grey.png"], "one colour channel"),
        (&["--normal", "zero.png"], "texel (2, 1) holds no normal"),
    ];
    for (args, message) in cases {
        let out_path = d("out.relume");
        let mut full = vec!["from-normals"];
        let owned: Vec<String> = args
            .iter()
            .map(|a| {
                if a.ends_with(".png") {
                    d(a).to_string_lossy().into_owned()
                } else {
                    a.to_string()
                }
            })
            .collect();
        full.extend(owned.iter().map(String::as_str));
        full.extend(["-o", out_path.to_str().unwrap()]);
        let out = relume(&full);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(message), "{args:?}: {stderr}");
        assert!(!out_path.exists(), "{args:?} left a file");
        let leftovers: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| !e.file_name().to_string_lossy().ends_with(".png"))
            .collect();
        assert!(leftovers.is_empty(), "{args:?} left {leftovers:?}");
    }
}

/// Uploads the 64² Lambert scene (40 default lights) in 32-texel tiles and
/// waits for its fit; the server and the texture id.
fn fitted_lambert(dir: &Path) -> (child_server::ChildServer, String) {
    fitted_lambert_with(dir, "")
}

/// [`fitted_lambert`] with more of the upload's query (`&max_error=1`).
fn fitted_lambert_with(dir: &Path, query: &str) -> (child_server::ChildServer, String) {
    use relume::synth::{ImageFormat, SynthOptions};
    let zip = dir.join("capture.zip");
    let opts = SynthOptions {
        scene: Scene::Lambert,
        size: SIZE,
        lights: None,
        held: 0,
        ambient: false,
        seed: 1,
        format: ImageFormat::Png8,
    };
    relume::synth::write_capture(&opts, &zip).unwrap();
    let server = child_server::ChildServer::start(&dir.join("data"), |_| {});
    let r = http1::request(
        &format!("{}/v1/textures?name=normals&tile=32{query}", server.base),
        "POST",
        "application/zip",
        &std::fs::read(&zip).unwrap(),
    )
    .unwrap();
    assert_eq!(r.status, 202);
    let ids: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    let job = ids["job_id"].as_str().unwrap();
    for _ in 0..1200 {
        let j: serde_json::Value = serde_json::from_slice(
            &http1::get(&format!("{}/v1/jobs/{job}", server.base))
                .unwrap()
                .body,
        )
        .unwrap();
        match j["state"].as_str() {
            Some("succeeded") => return (server, ids["texture_id"].as_str().unwrap().to_string()),
            Some("failed") => panic!("{j}"),
            _ => std::thread::sleep(std::time::Duration::from_millis(100)),
        }
    }
    panic!("the fit did not finish");
}

/// A version-2 texture (per-tile quantisation, here within an error
/// budget) serves its stored normals decoded with each tile's own ranges,
/// as accurate as version 1's (they were decoded with the manifest's, which
/// in version 2 are 1 and 0: about 90° off).
#[test]
fn normal_tiles_of_a_version_2_texture_use_the_tile_ranges() {
    let dir = tempfile::tempdir().unwrap();
    let (server, id) = fitted_lambert_with(dir.path(), "&max_error=1");
    let info: serde_json::Value = serde_json::from_slice(
        &http1::get(&format!("{}/v1/textures/{id}", server.base))
            .unwrap()
            .body,
    )
    .unwrap();
    assert_eq!(info["version"], 2, "{info}");
    let scene = SceneData::new(Scene::Lambert, SIZE, SIZE, 1);
    for (x, y) in [(0u32, 0u32), (1, 0), (0, 1), (1, 1)] {
        let r = http1::get(&format!("{}/v1/textures/{id}/normals/0/{x}/{y}.png", server.base)).unwrap();
        assert_eq!(r.status, 200);
        let img = image::load_from_memory(&r.body).unwrap().to_rgb8();
        let mean = img
            .enumerate_pixels()
            .map(|(px, py, p)| {
                angle_deg(
                    p.0.map(|q| 2.0 * q as f32 / 255.0 - 1.0),
                    scene.normal(32 * x + px, 32 * y + py),
                )
            })
            .sum::<f64>()
            / 1024.0;
        eprintln!("version 2, normal tile 0/{x}/{y}: mean angular error {mean:.3}°");
        assert!(mean <= 3.0, "tile {x}/{y}: mean angular error {mean}°");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn normal_tiles_over_http() {
    let dir = tempfile::tempdir().unwrap();
    let (server, id) = tokio::task::spawn_blocking({
        let d = dir.path().to_path_buf();
        move || fitted_lambert(&d)
    })
    .await
    .unwrap();
    let client = reqwest::Client::new();
    let base = format!("{}/v1/textures/{id}/normals", server.base);
    let r = client.get(format!("{base}/0/1/0.png")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "image/png");
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let body = r.bytes().await.unwrap();
    let img = image::load_from_memory(&body).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (32, 32));
    // the tile core is texels 32..64 × 0..32 of the scene (8-bit coefficients and output)
    let scene = SceneData::new(Scene::Lambert, SIZE, SIZE, 1);
    let mean = img
        .enumerate_pixels()
        .map(|(x, y, p)| angle_deg(p.0.map(|q| 2.0 * q as f32 / 255.0 - 1.0), scene.normal(32 + x, y)))
        .sum::<f64>()
        / 1024.0;
    eprintln!("HTTP normal tile 0/1/0: mean angular error {mean:.3}°");
    assert!(mean <= 3.0, "tile mean angular error {mean}°");
    let again = client
        .get(format!("{base}/0/1/0.png"))
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(again.status(), 304);
    let outside = client.get(format!("{base}/0/2/0.png")).send().await.unwrap();
    assert_eq!(outside.status(), 404);
    let body: serde_json::Value = outside.json().await.unwrap();
    assert_eq!(body["error"]["code"], "no_such_tile", "{body}");
    let not_png = client.get(format!("{base}/0/0/0.jpg")).send().await.unwrap();
    assert_eq!(not_png.status(), 404);
    drop(server);
}
