//! The web viewer and home page in a real browser: headless Debian chromium
//! (SwiftShader WebGL2) driven by playwright-core from `tests/browser/`,
//! against a `relume serve` child process holding a synth-fitted texture.
//!
//! - The viewer's pixels (GPU relighting from raw tiles) equal the server's
//!   `GET /relight` of the same region, level and light within max |diff| ≤ 2
//!   and RMSE ≤ 0.5 (8-bit), for a coarse whole-texture view, a zoomed level-0
//!   region crossing tile borders, and an oblique light with k ≠ 1.
//! - The same for model-ladder textures (uploaded with `model=lrgb`,
//!   `twolobe`, `rgb` and `auto`): the shader evaluates each tile's rung from
//!   its raw version-3 form (docs/FORMAT.md §8.1) as `/relight` does (§9.4).
//! - The tiles a view requests are exactly those of its level under the
//!   screen, at a level with at most 2 texels per screen pixel.
//! - OpenSeadragon (npm) opens a relume IIIF info.json with a light in the
//!   identifier, loads its tiles with no failed request, and its canvas at a
//!   texel-per-pixel zoom equals `/relight` of that view at that level within
//!   max |diff| ≤ 2 and RMSE ≤ 0.5 (8-bit).
//! - The home page lists a texture, its upload widget uploads a capture and
//!   shows it ready; a missing texture's viewer shows its error; a viewer
//!   screenshot is not blank; a shift-drag moves the light.
//! - A private texture's viewer says "not found" without credentials and
//!   draws the texture from a signed link (no header), both renderers, every
//!   request of its data carrying the link.
//!
//! Without chromium, node or `tests/browser/node_modules` the tests print
//! "SKIPPED: …" and pass, unless `CI` is set, when they fail.

#[path = "support/child_server.rs"]
mod child_server;
#[path = "support/http1.rs"]
mod http1;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use child_server::ChildServer;
use serde_json::{json, Value};

const TILE: u32 = 64;
const SIDE: u32 = 320;

fn browser_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser")
}

fn chromium() -> PathBuf {
    std::env::var_os("RELUME_CHROMIUM").map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from)
}

/// Why the browser tests cannot run here, if they cannot.
fn missing_prerequisite() -> Option<String> {
    if !chromium().exists() {
        return Some(format!(
            "{} is missing (apt-get install chromium)",
            chromium().display()
        ));
    }
    if Command::new("node")
        .arg("--version")
        .output()
        .map_or(true, |o| !o.status.success())
    {
        return Some("node is missing".into());
    }
    if !browser_dir()
        .join("node_modules/playwright-core/package.json")
        .exists()
    {
        return Some("tests/browser/node_modules is missing (npm ci in tests/browser)".into());
    }
    if !browser_dir()
        .join("node_modules/openseadragon/package.json")
        .exists()
    {
        return Some(
            "openseadragon is missing from tests/browser/node_modules (npm ci in tests/browser)".into(),
        );
    }
    None
}

/// True when the tests should run; prints SKIPPED (or fails under CI) otherwise.
fn can_run() -> bool {
    match missing_prerequisite() {
        None => true,
        Some(why) if std::env::var_os("CI").is_some() => panic!("browser tests cannot run under CI: {why}"),
        Some(why) => {
            println!("SKIPPED: {why}");
            false
        }
    }
}

/// A synthetic capture archive (zip) written by `relume::synth`.
fn synth_zip(dir: &Path, name: &str, scene: relume::synth::Scene, size: u32, seed: u64) -> PathBuf {
    use relume::synth::{ImageFormat, SynthOptions};
    let path = dir.join(name);
    let opts = SynthOptions {
        scene,
        size,
        lights: Some(16),
        held: 0,
        ambient: false,
        seed,
        format: ImageFormat::Png8,
    };
    relume::synth::write_capture(&opts, &path).unwrap();
    path
}

/// Uploads a capture and waits for its fit; returns the texture id.
fn upload_and_fit(base: &str, zip: &Path, query: &str) -> String {
    let body = std::fs::read(zip).unwrap();
    let r = http1::request(
        &format!("{base}/v1/textures?{query}"),
        "POST",
        "application/zip",
        &body,
    )
    .unwrap();
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let ids: Value = serde_json::from_slice(&r.body).unwrap();
    let job = ids["job_id"].as_str().unwrap();
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        let j: Value =
            serde_json::from_slice(&http1::get(&format!("{base}/v1/jobs/{job}")).unwrap().body).unwrap();
        match j["state"].as_str() {
            Some("succeeded") => break,
            Some("failed") => panic!("fit failed: {j}"),
            _ if Instant::now() > deadline => panic!("fit did not finish: {j}"),
            _ => std::thread::sleep(Duration::from_millis(100)),
        }
    }
    ids["texture_id"].as_str().unwrap().to_string()
}

/// Runs `node tests/browser/<script> args…` and parses the JSON it prints.
fn node(script: &str, args: &[&str]) -> Value {
    let out = Command::new("node")
        .arg(browser_dir().join(script))
        .args(args)
        .current_dir(browser_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "node {script} failed\nstdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim().lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// One view: canvas size (CSS = device pixels), the hash fields, and
/// whether it is pixel-aligned with a level (so `/relight` can be compared).
struct ViewCase {
    name: &'static str,
    width: u32,
    height: u32,
    light: &'static str,
    k: f32,
    zoom: f64,
    x: f64,
    y: f64,
    compare: bool,
}

impl ViewCase {
    fn json(&self) -> Value {
        json!({"name": self.name, "width": self.width, "height": self.height, "light": self.light,
               "k": self.k, "zoom": self.zoom, "x": self.x, "y": self.y})
    }

    /// The level the viewer should use: nearest in log2 (≤ 2 texels per pixel).
    fn level(&self, levels: u32) -> u32 {
        ((1.0 / self.zoom).log2() + 0.5)
            .floor()
            .clamp(0.0, (levels - 1) as f64) as u32
    }

    /// Level-0 texels of the canvas' top-left corner and its extent.
    fn region0(&self) -> (f64, f64, f64, f64) {
        let (w, h) = (self.width as f64 / self.zoom, self.height as f64 / self.zoom);
        (self.x - w / 2.0, self.y - h / 2.0, w, h)
    }

    /// The tiles of `level` under the canvas, as "level/x/y".
    fn tiles(&self, level: u32, lw: u32, lh: u32) -> BTreeSet<String> {
        let (x0, y0, w, h) = self.region0();
        let s = f64::from(1u32 << level);
        let (u0, v0) = ((x0 / s).max(0.0), (y0 / s).max(0.0));
        let (u1, v1) = (((x0 + w) / s).min(lw as f64), ((y0 + h) / s).min(lh as f64));
        let t = TILE as f64;
        let mut out = BTreeSet::new();
        for ty in (v0 / t).floor() as u32..=((v1 - 1e-7) / t).floor() as u32 {
            for tx in (u0 / t).floor() as u32..=((u1 - 1e-7) / t).floor() as u32 {
                out.insert(format!("{level}/{tx}/{ty}"));
            }
        }
        out
    }
}

/// max |diff| and RMSE over the RGB channels of an RGBA canvas and an RGB image.
fn compare(rgba: &[u8], rgb: &[u8]) -> (u8, f64) {
    assert_eq!(rgba.len() / 4, rgb.len() / 3);
    let (mut max, mut sum) = (0u8, 0f64);
    for (a, b) in rgba.chunks_exact(4).zip(rgb.chunks_exact(3)) {
        for c in 0..3 {
            let d = a[c].abs_diff(b[c]);
            max = max.max(d);
            sum += f64::from(d) * f64::from(d);
        }
    }
    (max, (sum / (rgb.len() as f64)).sqrt())
}

#[test]
fn viewer_pixels_equal_the_server_relight_and_tile_requests_are_bounded() {
    if !can_run() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let zip = synth_zip(dir.path(), "bumps.zip", relume::synth::Scene::Bumps, SIDE, 1);
    let server = ChildServer::start(&dir.path().join("data"), |_| {});
    let base = server.base.clone();
    let id = upload_and_fit(&base, &zip, &format!("name=bumps&tile={TILE}"));
    let manifest: Value =
        serde_json::from_slice(&http1::get(&format!("{base}/v1/textures/{id}")).unwrap().body).unwrap();
    let levels = manifest["levels"].as_array().unwrap();
    let stored: BTreeSet<&str> = manifest["planes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    // the viewer draws the residual view, and must leave out the normals
    assert!(stored.contains("residual") && stored.contains("nx"), "{stored:?}");

    let mid = f64::from(SIDE) / 2.0;
    let cases = [
        // the whole texture at level 1 (160×160), one canvas pixel per texel
        ViewCase {
            name: "coarse",
            width: 160,
            height: 160,
            light: "0,0,1",
            k: 1.0,
            zoom: 0.5,
            x: mid,
            y: mid,
            compare: true,
        },
        // level 0, region 60,85 200×150: crosses the tile borders at 64, 128, 192, 256
        ViewCase {
            name: "zoomed",
            width: 200,
            height: 150,
            light: "0.3,0.2,0.9",
            k: 1.0,
            zoom: 1.0,
            x: mid,
            y: mid,
            compare: true,
        },
        // an oblique light (azimuth 150°, elevation 25°) brightened by k = 1.35, at level 2
        ViewCase {
            name: "oblique",
            width: 80,
            height: 80,
            light: "150:25",
            k: 1.35,
            zoom: 0.25,
            x: mid,
            y: mid,
            compare: true,
        },
        // an oblique light at level 0 off-centre, partly outside the texture
        ViewCase {
            name: "edge",
            width: 120,
            height: 100,
            light: "-0.5,-0.4,0.77",
            k: 0.8,
            zoom: 1.0,
            x: 290.0,
            y: 40.0,
            compare: false,
        },
        // a zoom between levels: level 2 (1.2 pixels per texel)
        ViewCase {
            name: "between",
            width: 300,
            height: 200,
            light: "0,0,1",
            k: 1.0,
            zoom: 0.3,
            x: mid,
            y: mid,
            compare: false,
        },
    ];
    let views = Value::Array(cases.iter().map(ViewCase::json).collect());
    let views_file = dir.path().join("views.json");
    std::fs::write(&views_file, views.to_string()).unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let seen = node(
        "views.mjs",
        &[&base, &id, views_file.to_str().unwrap(), out.to_str().unwrap()],
    );

    for (case, got) in cases.iter().zip(seen.as_array().unwrap()) {
        assert_eq!(got["name"], case.name);
        assert_eq!(got["renderer"], "webgl2", "{got}");
        assert_eq!(got["errors"], json!([]), "{got}");
        assert_eq!(
            (got["width"].as_u64(), got["height"].as_u64()),
            (Some(case.width.into()), Some(case.height.into()))
        );
        let level = case.level(levels.len() as u32);
        assert_eq!(got["level"].as_u64(), Some(level.into()), "{}", case.name);
        // at most 2 level texels per screen pixel (by area)
        let texels_per_pixel = (f64::from(1u32 << level) * case.zoom).recip().powi(2);
        assert!(texels_per_pixel <= 2.0, "{}: {texels_per_pixel}", case.name);

        // tile requests: each once, exactly the tiles under the screen, and
        // only the groups the viewer draws (the texture also stores normals)
        let requested: Vec<String> = got["tiles"]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| {
                let (p, query) = u
                    .as_str()
                    .unwrap()
                    .split_once('?')
                    .unwrap_or((u.as_str().unwrap(), ""));
                assert_eq!(query, "planes=color,coef,residual", "{}: {u}", case.name);
                let rest = p.split("/tiles/").nth(1).unwrap();
                rest.trim_end_matches("/raw").to_string()
            })
            .collect();
        let unique: BTreeSet<String> = requested.iter().cloned().collect();
        assert_eq!(
            unique.len(),
            requested.len(),
            "{}: a tile was requested twice: {requested:?}",
            case.name
        );
        let info = &levels[level as usize];
        let (lw, lh) = (
            info["width"].as_u64().unwrap() as u32,
            info["height"].as_u64().unwrap() as u32,
        );
        assert_eq!(unique, case.tiles(level, lw, lh), "{}", case.name);
        // and never more than a screen of tiles: ⌈side·texels/T⌉ + 1 per axis
        let per_px = 1.0 / (f64::from(1u32 << level) * case.zoom);
        let bound = |side: u32| (f64::from(side) * per_px / f64::from(TILE)).ceil() as usize + 1;
        assert!(
            requested.len() <= bound(case.width) * bound(case.height),
            "{}: {}",
            case.name,
            requested.len()
        );

        if !case.compare {
            continue;
        }
        let (x0, y0, w, h) = case.region0();
        let url = format!(
            "{base}/v1/textures/{id}/relight?light={}&k={}&level={level}&region={},{},{},{}&format=png",
            case.light, case.k, x0, y0, w, h
        );
        let r = http1::get(&url).unwrap();
        assert_eq!(r.status, 200, "{url}: {}", String::from_utf8_lossy(&r.body));
        let expected = image::load_from_memory(&r.body).unwrap().to_rgb8();
        assert_eq!(
            (expected.width(), expected.height()),
            (case.width, case.height),
            "{}",
            case.name
        );
        let canvas = std::fs::read(out.join(format!("{}.rgba", case.name))).unwrap();
        let (max, rmse) = compare(&canvas, expected.as_raw());
        println!(
            "{}: level {level}, {} tiles, max |diff| {max}, RMSE {rmse:.4}",
            case.name,
            requested.len()
        );
        assert!(max <= 2 && rmse <= 0.5, "{}: max {max}, RMSE {rmse}", case.name);
    }
}

#[test]
fn viewer_pixels_equal_the_server_relight_on_every_rung_of_the_model_ladder() {
    if !can_run() {
        return;
    }
    use relume::synth::{ImageFormat, SynthOptions};
    let dir = tempfile::tempdir().unwrap();
    // a glossy scene with 40 lights (enough for rung 4's 48 coefficients)
    let zip = dir.path().join("slippery.zip");
    let side = 128u32;
    relume::synth::write_capture(
        &SynthOptions {
            scene: relume::synth::Scene::Slippery,
            size: side,
            lights: Some(40),
            held: 0,
            ambient: false,
            seed: 1,
            format: ImageFormat::Png8,
        },
        &zip,
    )
    .unwrap();
    let server = ChildServer::start(&dir.path().join("data"), |_| {});
    let base = server.base.clone();
    let mid = f64::from(side) / 2.0;
    let cases = [
        // level 0 whole (2 × 2 tiles of 64, the tiles' own rungs)
        ViewCase {
            name: "level0",
            width: side,
            height: side,
            light: "0.3,0.2,0.9",
            k: 1.0,
            zoom: 1.0,
            x: mid,
            y: mid,
            compare: true,
        },
        // a grazing light brightened by k = 1.35: the highlights and the clamp
        ViewCase {
            name: "oblique",
            width: side,
            height: side,
            light: "150:25",
            k: 1.35,
            zoom: 1.0,
            x: mid,
            y: mid,
            compare: true,
        },
        // level 1, the ptm rung (docs/FORMAT.md §9.3)
        ViewCase {
            name: "level1",
            width: side / 2,
            height: side / 2,
            light: "-0.4,0.3,0.87",
            k: 1.0,
            zoom: 0.5,
            x: mid,
            y: mid,
            compare: true,
        },
    ];
    let views = Value::Array(cases.iter().map(ViewCase::json).collect());
    let views_file = dir.path().join("views.json");
    std::fs::write(&views_file, views.to_string()).unwrap();
    for (model, choice) in [
        ("lrgb", "lrgb-hsh16"),
        ("twolobe", "twolobe-hsh16"),
        ("rgb", "rgb-hsh16"),
        ("auto", "auto"),
    ] {
        let id = upload_and_fit(&base, &zip, &format!("name={model}&tile={TILE}&model={model}"));
        let manifest: Value =
            serde_json::from_slice(&http1::get(&format!("{base}/v1/textures/{id}")).unwrap().body).unwrap();
        assert_eq!(manifest["version"], 3, "{manifest}");
        assert_eq!(manifest["model"]["choice"], choice, "{manifest}");
        let levels = manifest["levels"].as_array().unwrap().len() as u32;
        let out = dir.path().join(format!("out-{model}"));
        std::fs::create_dir_all(&out).unwrap();
        let seen = node(
            "views.mjs",
            &[&base, &id, views_file.to_str().unwrap(), out.to_str().unwrap()],
        );
        for (case, got) in cases.iter().zip(seen.as_array().unwrap()) {
            assert_eq!(got["name"], case.name);
            assert_eq!(got["renderer"], "webgl2", "{model}: {got}");
            assert_eq!(got["errors"], json!([]), "{model}: {got}");
            let level = case.level(levels);
            assert_eq!(got["level"].as_u64(), Some(level.into()), "{model} {}", case.name);
            // the raw form of a ladder tile holds every plane: no planes= list
            for u in got["tiles"].as_array().unwrap() {
                let u = u.as_str().unwrap();
                assert!(u.ends_with("/raw"), "{model} {}: {u}", case.name);
            }
            let (x0, y0, w, h) = case.region0();
            let url = format!(
                "{base}/v1/textures/{id}/relight?light={}&k={}&level={level}&region={},{},{},{}&format=png",
                case.light, case.k, x0, y0, w, h
            );
            let r = http1::get(&url).unwrap();
            assert_eq!(r.status, 200, "{url}: {}", String::from_utf8_lossy(&r.body));
            let expected = image::load_from_memory(&r.body).unwrap().to_rgb8();
            assert_eq!((expected.width(), expected.height()), (case.width, case.height));
            // a picture, not a blank: equal pixels then mean equal relighting
            let colours: BTreeSet<&[u8]> = expected.as_raw().chunks_exact(3).collect();
            assert!(
                colours.len() > 50,
                "{model} {}: {} colours",
                case.name,
                colours.len()
            );
            let canvas = std::fs::read(out.join(format!("{}.rgba", case.name))).unwrap();
            let (max, rmse) = compare(&canvas, expected.as_raw());
            println!(
                "{model} {}: level {level}, {} tiles, max |diff| {max}, RMSE {rmse:.4}",
                case.name,
                got["tiles"].as_array().unwrap().len()
            );
            assert!(
                max <= 2 && rmse <= 0.5,
                "{model} {}: max {max}, RMSE {rmse}",
                case.name
            );
        }
    }
}

#[test]
fn home_page_uploads_lists_and_the_viewer_shows_pictures_and_errors() {
    if !can_run() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let first = synth_zip(dir.path(), "bumps.zip", relume::synth::Scene::Bumps, 128, 1);
    let second = synth_zip(dir.path(), "slippery.zip", relume::synth::Scene::Slippery, 96, 2);
    let server = ChildServer::start(&dir.path().join("data"), |_| {});
    let base = server.base.clone();
    let id = upload_and_fit(&base, &first, "name=bumps");
    let missing = "01a27b00-0000-7000-8000-000000000000";
    let out =
        std::env::var_os("RELUME_BROWSER_SHOTS").map_or_else(|| dir.path().join("shots"), PathBuf::from);
    std::fs::create_dir_all(&out).unwrap();
    let seen = node(
        "pages.mjs",
        &[
            &base,
            &id,
            second.to_str().unwrap(),
            missing,
            out.to_str().unwrap(),
        ],
    );

    assert_eq!(seen["errors"], json!([]), "{seen}");
    // the list shows the texture, ready, with a link to its viewer
    assert_eq!(seen["listed"]["state"], "ready");
    assert_eq!(seen["listed"]["href"], format!("/view/{id}"));
    assert!(
        seen["listed"]["text"].as_str().unwrap().contains("bumps"),
        "{seen}"
    );
    assert!(
        seen["listed"]["text"].as_str().unwrap().contains("128 × 128"),
        "{seen}"
    );
    // the widget uploaded the second capture, followed its fit to ready, and the list shows it
    assert_eq!(seen["upload"]["state"], "ready", "{seen}");
    assert_eq!(seen["uploadListed"], true);
    let uploaded = seen["upload"]["texture"].as_str().unwrap();
    let t: Value = serde_json::from_slice(
        &http1::get(&format!("{base}/v1/textures/{uploaded}"))
            .unwrap()
            .body,
    )
    .unwrap();
    assert_eq!(
        (t["state"].as_str(), t["name"].as_str(), t["width"].as_u64()),
        (Some("ready"), Some("slippery"), Some(96))
    );
    // a missing texture: its error, by code and message
    assert_eq!(seen["missing"]["title"], "Texture not found");
    assert!(
        seen["missing"]["text"].as_str().unwrap().contains(missing),
        "{seen}"
    );
    assert!(
        seen["missing"]["text"].as_str().unwrap().contains("not_found"),
        "{seen}"
    );
    // the viewer's screenshot is a picture: many colours, real contrast
    let v = &seen["viewer"];
    assert_eq!(v["stats"]["renderer"], "webgl2");
    assert!(v["colours"].as_u64().unwrap() > 1000, "{v}");
    assert!(v["lumaStd"].as_f64().unwrap() > 10.0, "{v}");
    assert!(
        v["hash"].as_str().unwrap().starts_with("#light=0,0,1&k=1&zoom="),
        "{v}"
    );
    // without WebGL2 the server relights the tiles, and the page says so
    let f = &seen["fallback"];
    assert_eq!(f["renderer"], "server", "{f}");
    assert!(f["notice"].as_str().unwrap().contains("server relights"), "{f}");
    assert!(
        f["images"].as_u64().unwrap() >= 1 && f["images"] == f["tiles"],
        "{f}"
    );
    // shift-drag moved the light toward the upper right, and the address followed
    let after: Vec<f64> = serde_json::from_value(seen["lightDrag"]["after"].clone()).unwrap();
    assert!(after[0] > 0.2 && after[1] > 0.2 && after[2] > 0.0, "{seen}");
    let hash = seen["lightDrag"]["hash"].as_str().unwrap();
    let in_hash: Vec<f64> = hash
        .strip_prefix("#light=")
        .and_then(|h| h.split('&').next())
        .unwrap_or_else(|| panic!("{hash}"))
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        in_hash.iter().zip(&after).all(|(a, b)| (a - b).abs() < 1e-6),
        "{hash} {after:?}"
    );
}

/// One OpenSeadragon view: the page size and the level-0 region it shows
/// (filling the page, one texel of `level` per screen pixel).
struct OsdView {
    name: &'static str,
    width: u32,
    height: u32,
    region: (u32, u32, u32, u32),
    level: u32,
}

#[test]
fn openseadragon_shows_a_relume_iiif_image_under_the_light_of_its_identifier() {
    if !can_run() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let zip = synth_zip(dir.path(), "bumps.zip", relume::synth::Scene::Bumps, SIDE, 3);
    let server = ChildServer::start(&dir.path().join("data"), |_| {});
    let base = server.base.clone();
    let id = upload_and_fit(&base, &zip, &format!("name=bumps&tile={TILE}"));
    let light = "135:30";
    let service = format!("{base}/iiif/3/{id};light={light}");
    let views = [
        // the whole texture at level 1 (160×160)
        OsdView {
            name: "whole",
            width: 160,
            height: 160,
            region: (0, 0, SIDE, SIDE),
            level: 1,
        },
        // level 0, crossing the tile borders at 64, 128, 192, 256
        OsdView {
            name: "zoomed",
            width: 200,
            height: 150,
            region: (60, 85, 200, 150),
            level: 0,
        },
    ];
    let list = Value::Array(
        views
            .iter()
            .map(|v| {
                let (x, y, w, h) = v.region;
                json!({"name": v.name, "width": v.width, "height": v.height, "x": x, "y": y, "w": w, "h": h})
            })
            .collect(),
    );
    let views_file = dir.path().join("osd.json");
    std::fs::write(&views_file, list.to_string()).unwrap();
    let out = std::env::var_os("RELUME_BROWSER_SHOTS").map_or_else(|| dir.path().join("osd"), PathBuf::from);
    std::fs::create_dir_all(&out).unwrap();
    let info_url = format!("{service}/info.json");
    let seen = node(
        "osd.mjs",
        &[
            &base,
            &info_url,
            views_file.to_str().unwrap(),
            out.to_str().unwrap(),
        ],
    );
    for (view, got) in views.iter().zip(seen.as_array().unwrap()) {
        assert_eq!(got["name"], view.name);
        assert_eq!(got["errors"], json!([]), "{got}");
        assert_eq!(got["drawer"], "webgl", "{got}");
        assert_eq!(
            (got["width"].as_u64(), got["height"].as_u64()),
            (Some(view.width.into()), Some(view.height.into()))
        );
        // info.json, then only tiles of this light's service
        let requests: Vec<&str> = got["requests"]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| u.as_str().unwrap())
            .collect();
        assert_eq!(requests.first(), Some(&info_url.as_str()), "{got}");
        assert!(requests.len() > 1, "{got}");
        for r in &requests[1..] {
            let rest = r
                .strip_prefix(&format!("{service}/"))
                .unwrap_or_else(|| panic!("{r}"));
            assert!(rest.ends_with("/0/default.png"), "{r}");
        }
        let (x, y, w, h) = view.region;
        let url = format!(
            "{base}/v1/textures/{id}/relight?light={light}&level={}&region={x},{y},{w},{h}&format=png",
            view.level
        );
        let r = http1::get(&url).unwrap();
        assert_eq!(r.status, 200, "{url}: {}", String::from_utf8_lossy(&r.body));
        std::fs::write(out.join(format!("{}.relight.png", view.name)), &r.body).unwrap();
        let expected = image::load_from_memory(&r.body).unwrap().to_rgb8();
        assert_eq!((expected.width(), expected.height()), (view.width, view.height));
        let canvas = std::fs::read(out.join(format!("{}.rgba", view.name))).unwrap();
        let (max, rmse) = compare(&canvas, expected.as_raw());
        println!(
            "openseadragon {}: level {}, {} requests, max |diff| {max}, RMSE {rmse:.4}",
            view.name,
            view.level,
            requests.len()
        );
        assert!(max <= 2 && rmse <= 0.5, "{}: max {max}, RMSE {rmse}", view.name);
    }
}

#[test]
fn a_signed_link_opens_a_private_texture_in_the_viewer() {
    if !can_run() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let zip = synth_zip(dir.path(), "bumps.zip", relume::synth::Scene::Bumps, 128, 3);
    let server = ChildServer::start(&dir.path().join("data"), |_| {});
    let base = server.base.clone();
    // no tokens on this server: writes are open; fitted public, then made private
    let id = upload_and_fit(&base, &zip, "name=secret");
    let r = http1::request(
        &format!("{base}/v1/textures/{id}"),
        "PATCH",
        "application/json",
        br#"{"visibility":"private"}"#,
    )
    .unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let r = http1::request(
        &format!("{base}/v1/textures/{id}/share"),
        "POST",
        "application/json",
        br#"{"ttl_seconds":600}"#,
    )
    .unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let link: Value = serde_json::from_slice(&r.body).unwrap();
    let query = link["query"].as_str().unwrap();
    let seen = node("shared.mjs", &[&base, &id, query]);
    assert_eq!(seen["errors"], json!([]), "{seen}");
    assert_eq!(seen["withoutLink"]["title"], "Texture not found", "{seen}");
    for (renderer, view) in [("webgl2", &seen["webgl"]), ("server", &seen["server"])] {
        assert_eq!(view["renderer"], renderer, "{seen}");
        assert!(view["requests"].as_u64().unwrap() >= 2, "{seen}");
        assert_eq!(
            view["unsigned"],
            json!([]),
            "every data request carries the link: {seen}"
        );
    }
    assert!(seen["server"]["images"].as_u64().unwrap() >= 1, "{seen}");
}
