//! A relume KTX2 in WebGL2 and WebGPU, as an engine loads it (docs/ENGINE.md §3–§5):
//! headless Debian chromium (SwiftShader) driven by playwright-core from
//! `tests/browser/ktx2.mjs` parses the file exported by `relume export
//! --format ktx2` with `ktx-parse` (npm), inflates its levels with `fzstd`
//! (npm), uploads the full mip chain as a TEXTURE_2D_ARRAY and renders with
//! the GLSL functions taken from docs/ENGINE.md. Every pixel read back
//! equals relume's CPU relighting (`relight_archive`, 8-bit codes) of the
//! same level and light within max |diff| ≤ 2:
//!
//! - a flat quad seen head-on, three lights (one with k ≠ 1), levels 0 and
//!   2 (the mip level picked by the GPU from the derivatives);
//! - the quad rotated 30° about an oblique axis, lit by a world-space light
//!   turned into the tangent frame per fragment by the doc's
//!   `relumeRelightWorld` (`relumeTangentLight`, `relumeWeights`), against
//!   `relight_archive` under `model::tangent_light`, levels 0 and 1; it
//!   differs from the untransformed light's image, so the frame is really
//!   applied.
//!
//! Every case is drawn again through WebGPU (SwiftShader's Vulkan) with the
//! doc's WGSL (`relume_relight`, `relume_relight_world`), to the same bound.
//!
//! The texture also stores normals, which the KTX2 carries in layer 2's B
//! and A (docs/ENGINE.md §3): the renderings are unchanged by them, and the
//! nx, ny codes the page reads from the inflated levels at the slots
//! `relume.planes` names are the archive's at every level, decoding to its
//! normals bit for bit.
//!
//! Each pixel centre is one texel centre (the camera faces the quad,
//! NEAREST sampling), so filtering does not enter. Without chromium, node or
//! the npm modules the test prints "SKIPPED: …" and passes, unless `CI` is
//! set, when it fails.

#[path = "support/engine_doc.rs"]
mod engine_doc;

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use relume::archive::{self, build_manifest, write_with_normals, ManifestInput, WriteOptions};
use relume::model::fit::normal_mips;
use relume::model::{tangent_light, Bits, CaptureNormals, FloatMaps, LightDir, Region, ValueSpace};
use relume::pipeline::{relight_archive, LevelPick};
use relume::pyramid::{self, MipFilter};
use serde_json::{json, Value};

/// The texture: odd sizes, so the KTX is padded (128 × 64) and the coarse
/// levels' last texels overhang the content.
const W: u32 = 75;
const H: u32 = 45;

fn browser_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser")
}

fn chromium() -> PathBuf {
    std::env::var_os("RELUME_CHROMIUM").map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from)
}

/// Why the test cannot run here, if it cannot.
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
    for module in ["playwright-core", "ktx-parse", "fzstd"] {
        if !browser_dir()
            .join(format!("node_modules/{module}/package.json"))
            .exists()
        {
            return Some(format!(
                "{module} is missing from tests/browser/node_modules (npm ci in tests/browser)"
            ));
        }
    }
    None
}

/// True when the test should run; prints SKIPPED (or fails under CI) otherwise.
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

/// Random maps, every texel independent (base with max channel 1, a
/// lit-from-above luminance), so each texel is its own check.
fn maps(w: u32, h: u32, seed: u64) -> FloatMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let c = [rng.gen_range(0.2..1.0), rng.gen_range(0.2..1.0), 1.0f32];
        m.color[t * 3..t * 3 + 3].copy_from_slice(&c);
        let k = [
            rng.gen_range(-0.4..0.0),
            rng.gen_range(-0.4..0.0),
            rng.gen_range(-0.1..0.1),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(0.5..0.9),
        ];
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
    }
    m
}

/// Random unit normals tilted up to about 60°, as a capture's stored normals
/// (level 0, then its mips).
fn normals(w: u32, h: u32, seed: u64) -> Vec<CaptureNormals> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let n = (w * h) as usize;
    let level0 = CaptureNormals {
        width: w,
        height: h,
        normals: (0..n)
            .map(|_| {
                let v = [rng.gen_range(-0.85..0.85f32), rng.gen_range(-0.85..0.85f32), 1.0];
                let len = (v[0] * v[0] + v[1] * v[1] + 1.0).sqrt();
                v.map(|c| c / len)
            })
            .collect(),
        albedo: vec![0.5; n],
        confidence: (0..n).map(|_| rng.gen_range(0.0..1.0)).collect(),
        fallbacks: 0,
    };
    let mut levels = vec![level0.clone()];
    levels.extend(normal_mips(&level0));
    levels
}

/// Writes an 8-bit texture archive of `maps` with all its mip levels and
/// stored normals (which the relighting must ignore).
fn archive_file(path: &Path, maps: &FloatMaps) {
    let p = pyramid::build(maps, &[], MipFilter::Refactor);
    let mut manifest = build_manifest(ManifestInput {
        width: maps.width,
        height: maps.height,
        tile_size: 32,
        border: 1,
        value_space: ValueSpace::Encoded,
        quant: p.quant_params(Bits::B8),
        residual: None,
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: None,
        source_sha256: None,
        mip_filter: MipFilter::Refactor,
    })
    .unwrap();
    let opts = WriteOptions {
        tile_size: 32,
        border: 1,
        zstd_level: 3,
    };
    // the writer reads its own output back (to store identical tiles once)
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(path)
        .unwrap();
    manifest.add_normal_planes().unwrap();
    let normals = normals(maps.width, maps.height, 17);
    write_with_normals(
        &mut file,
        &manifest,
        &p.quantise(Bits::B8),
        &p.residual,
        &normals,
        &opts,
    )
    .unwrap();
}

/// Rotation by `degrees` about the unit `axis` (Rodrigues), applied to `v`.
fn rotate(axis: [f64; 3], degrees: f64, v: [f64; 3]) -> [f64; 3] {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let k = axis.map(|a| a / n);
    let (s, c) = degrees.to_radians().sin_cos();
    let dot = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
    let cross = [
        k[1] * v[2] - k[2] * v[1],
        k[2] * v[0] - k[0] * v[2],
        k[0] * v[1] - k[1] * v[0],
    ];
    [0, 1, 2].map(|i| v[i] * c + cross[i] * s + k[i] * dot * (1.0 - c))
}

/// One rendering: a level, a light (world space), k, and the quad's frame.
struct Case {
    name: &'static str,
    level: u32,
    light: [f64; 3],
    k: f32,
    /// The doc's per-fragment tangent-frame path (§5), else weights once (§4).
    tangent: bool,
    /// T = ∂p/∂u, B = −∂p/∂v, N, in world space (unnormalised T and B).
    frame: [[f64; 3]; 3],
}

/// relume's output code of a value C (FORMAT.md §7.3, encoded textures).
fn code(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// max |diff| and RMSE over the RGB channels of an RGBA readback and codes.
fn compare(rgba: &[u8], rgb: &[u8]) -> (u8, f64) {
    assert_eq!(rgba.len() / 4, rgb.len() / 3);
    let (mut max, mut sum) = (0u8, 0f64);
    for (a, b) in rgba.chunks_exact(4).zip(rgb.chunks_exact(3)) {
        assert_eq!(a[3], 255, "alpha");
        for c in 0..3 {
            let d = a[c].abs_diff(b[c]);
            max = max.max(d);
            sum += f64::from(d) * f64::from(d);
        }
    }
    (max, (sum / (rgb.len() as f64)).sqrt())
}

#[test]
fn a_ktx2_rendered_by_webgl2_and_webgpu_with_the_doc_shaders_equals_the_cpu_relight() {
    if !can_run() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tex = dir.path().join("t.relume");
    archive_file(&tex, &maps(W, H, 13));
    let ktx = dir.path().join("t.ktx2");
    let run = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("export")
        .arg(&tex)
        .args(["--format", "ktx2", "-o"])
        .arg(&ktx)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let doc = engine_doc::engine_md();
    let library = dir.path().join("relume.glsl");
    std::fs::write(&library, engine_doc::glsl_library(&doc)).unwrap();
    let wgsl = engine_doc::blocks(&doc, "wgsl");
    assert_eq!(wgsl.len(), 1);
    let wgsl_library = dir.path().join("relume.wgsl");
    std::fs::write(&wgsl_library, &wgsl[0]).unwrap();

    let f = std::fs::File::open(&tex).unwrap();
    let index = archive::open(&f).unwrap();
    let levels = &index.manifest.levels;
    assert_eq!(levels.len(), 8); // 75, 38, 19, 10, 5, 3, 2, 1

    let head_on = [
        [f64::from(W), 0.0, 0.0],
        [0.0, f64::from(H), 0.0],
        [0.0, 0.0, 1.0],
    ];
    let axis = [1.0, 2.0, 0.5];
    let rotated = head_on.map(|v| rotate(axis, 30.0, v));
    let cases = [
        Case {
            name: "head-on-0",
            level: 0,
            light: [0.0, 0.0, 1.0],
            k: 1.0,
            tangent: false,
            frame: head_on,
        },
        Case {
            name: "oblique-0",
            level: 0,
            light: [0.5, -0.3, 0.8],
            k: 1.25,
            tangent: false,
            frame: head_on,
        },
        Case {
            name: "grazing-2",
            level: 2,
            light: [-0.8, 0.45, 0.3],
            k: 1.0,
            tangent: false,
            frame: head_on,
        },
        Case {
            name: "rotated-0",
            level: 0,
            light: [-0.2, 0.6, 0.75],
            k: 1.0,
            tangent: true,
            frame: rotated,
        },
        Case {
            name: "rotated-1",
            level: 1,
            light: [0.55, 0.1, 0.8],
            k: 1.1,
            tangent: true,
            frame: rotated,
        },
    ];
    let list = Value::Array(
        cases
            .iter()
            .map(|c| {
                let lv = &levels[c.level as usize];
                json!({"name": c.name, "level": c.level, "width": lv.width, "height": lv.height,
                       "light": c.light, "k": c.k, "mode": if c.tangent { "tangent" } else { "weights" },
                       "tangent": c.frame[0], "bitangent": c.frame[1], "normal": c.frame[2]})
            })
            .collect(),
    );
    let cases_file = dir.path().join("cases.json");
    std::fs::write(&cases_file, list.to_string()).unwrap();
    let out = std::env::var_os("RELUME_BROWSER_SHOTS").map_or_else(|| dir.path().join("out"), PathBuf::from);
    std::fs::create_dir_all(&out).unwrap();
    let node = Command::new("node")
        .arg(browser_dir().join("ktx2.mjs"))
        .args([&ktx, &library, &wgsl_library, &cases_file, &out])
        .current_dir(browser_dir())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&node.stdout);
    assert!(
        node.status.success(),
        "node ktx2.mjs failed\nstdout: {stdout}\nstderr: {}",
        String::from_utf8_lossy(&node.stderr)
    );
    let seen: Value = serde_json::from_str(stdout.trim().lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert_eq!(seen["errors"], json!([]), "{seen}");

    // the container as ktx-parse read it
    let c = &seen["container"];
    assert_eq!(c["vkFormat"], 37, "R8G8B8A8_UNORM: {c}");
    assert_eq!(c["typeSize"], 1);
    assert_eq!(
        (c["pixelWidth"].as_u64(), c["pixelHeight"].as_u64()),
        (Some(128), Some(64))
    );
    assert_eq!(
        (c["pixelDepth"].as_u64(), c["layerCount"].as_u64()),
        (Some(0), Some(3))
    );
    assert_eq!(
        (c["faceCount"].as_u64(), c["levels"].as_u64()),
        (Some(1), Some(8))
    );
    assert_eq!(c["supercompressionScheme"], 2);
    assert_eq!(c["zstd"], true);
    assert_eq!(c["orientation"], "rd");
    assert_eq!(c["transferFunction"], 1, "KHR_DF_TRANSFER_LINEAR");
    assert!(c["writer"].as_str().unwrap().starts_with("relume "), "{c}");
    assert_eq!(
        (
            c["planes"]["content_width"].as_u64(),
            c["planes"]["content_height"].as_u64()
        ),
        (Some(W.into()), Some(H.into()))
    );
    // every level inflated by fzstd to its declared size: 3 layers of RGBA8
    let sizes = c["levelBytes"].as_array().unwrap();
    for (l, s) in sizes.iter().enumerate() {
        let want = 3 * 4 * (128u64 >> l).max(1) * (64u64 >> l).max(1);
        assert_eq!(s, &json!([want, want]), "level {l}");
    }
    // the stored normals, read by the page at the JSON's slots, are the archive's
    // codes at every level, and decode by the JSON's numbers to its normals exactly
    let json_plane = |name: &str| {
        let p = c["planes"]["planes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("no {name} in {c}"))
            .clone();
        (
            p["scale"].as_f64().unwrap() as f32,
            p["bias"].as_f64().unwrap() as f32,
        )
    };
    let (nx, ny) = (json_plane("nx"), json_plane("ny"));
    let page_codes = c["normalCodes"].as_array().unwrap();
    assert_eq!(page_codes.len(), levels.len());
    for (l, got) in page_codes.iter().enumerate() {
        let region = Region::full(levels[l].width, levels[l].height);
        let want = archive::read_normal_codes(&index, &f, l as u32, region).unwrap();
        let stored = archive::read_normals(&index, &f, l as u32, region).unwrap();
        let got: Vec<u8> = got
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u8)
            .collect();
        assert_eq!(got.len(), region.texels() * 2, "level {l}");
        for t in 0..region.texels() {
            assert_eq!(
                [got[2 * t], got[2 * t + 1]].map(u16::from),
                [want[3 * t], want[3 * t + 1]],
                "level {l} texel {t}"
            );
            let value = |q: u8, (scale, bias): (f32, f32)| (f32::from(q) - bias) * scale;
            let n = archive::normal_from_xy(value(got[2 * t], nx), value(got[2 * t + 1], ny));
            assert_eq!(n, stored.normals[t], "level {l} texel {t}");
        }
    }

    let got = seen["cases"].as_array().unwrap();
    assert_eq!(got.len(), cases.len());
    let mut webgpu_cases = 0;
    for (case, g) in cases.iter().zip(got) {
        assert_eq!(g["name"], case.name);
        let lv = &levels[case.level as usize];
        let pick = LevelPick {
            level: case.level,
            region: Region::full(lv.width, lv.height),
        };
        let world = LightDir::new(case.light[0], case.light[1], case.light[2]).unwrap();
        let [t, b, n] = case.frame;
        let light = tangent_light(world, t, b, n).unwrap();
        let codes = |light: &LightDir| -> Vec<u8> {
            relight_archive(&index, &f, pick, light, case.k)
                .unwrap()
                .rgb
                .into_iter()
                .map(code)
                .collect()
        };
        let expected = codes(&light);
        // a picture, not a flat field that anything would match
        let mut distinct = expected.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert!(distinct.len() > 50, "{}: {} codes", case.name, distinct.len());
        let gpu = std::fs::read(out.join(format!("{}.rgba", case.name))).unwrap();
        assert_eq!(gpu.len(), (lv.width * lv.height * 4) as usize, "{}", case.name);
        let (max, rmse) = compare(&gpu, &expected);
        println!(
            "{} (WebGL2, GLSL): level {} ({}×{}), tangent light ({:.4}, {:.4}, {:.4}), max |diff| {max}, RMSE {rmse:.4}",
            case.name, case.level, lv.width, lv.height, light.x, light.y, light.z
        );
        assert!(max <= 2, "{}: max {max}, RMSE {rmse}", case.name);
        {
            let webgpu = std::fs::read(out.join(format!("{}.webgpu.rgba", case.name))).unwrap();
            assert_eq!(webgpu.len(), gpu.len(), "{}", case.name);
            let (max, rmse) = compare(&webgpu, &expected);
            println!(
                "{} (WebGPU, WGSL): level {}, max |diff| {max}, RMSE {rmse:.4}",
                case.name, case.level
            );
            assert!(max <= 2, "{} WebGPU: max {max}, RMSE {rmse}", case.name);
            webgpu_cases += 1;
        }
        if case.tangent {
            // the frame matters: the world light as it is gives another picture
            let (off, _) = compare(&gpu, &codes(&world));
            assert!(off > 20, "{}: only {off} from the untransformed light", case.name);
        }
    }
    assert_eq!(webgpu_cases, cases.len());
    assert_eq!(
        seen["webgpu"].as_array().map(Vec::len),
        Some(cases.len()),
        "{seen}"
    );
}
