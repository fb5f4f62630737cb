//! Every export of a version-2 texture (written within an error budget,
//! docs/FORMAT.md §5.3, normals stored): `relume export` in each format
//! succeeds, and what can be read back relights within that format's own
//! loss of the stored texture (docs/INTERCHANGE.md).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use relume::archive;
use relume::interchange::{exr_maps, png_maps, ptm, relight_web};
use relume::model::{Bits, Region};
use relume::pipeline::{self, FitOptions, NoProgress, Storage};
use relume::synth::{self, ImageFormat, Scene, SynthOptions};

const SIZE: u32 = 45;

fn budget_texture(dir: &Path) -> PathBuf {
    let capture = dir.join("capture.zip");
    let opts = SynthOptions {
        scene: Scene::Bumps,
        size: SIZE,
        lights: None,
        held: 0,
        ambient: false,
        seed: 5,
        format: ImageFormat::Png8,
    };
    synth::write_capture(&opts, &capture).unwrap();
    let tex = dir.join("t.relume");
    let mut file = std::fs::File::create(&tex).unwrap();
    let fit = FitOptions {
        tile_size: 16,
        storage: Storage::Budget(1.0),
        ..FitOptions::default()
    };
    pipeline::fit_to_archive(&capture, &fit, &NoProgress, &mut file).unwrap();
    tex
}

fn export(tex: &Path, out: &Path, args: &[&str]) {
    let run = Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("export")
        .arg(tex)
        .args(args)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&run.stderr)
    );
}

#[test]
fn every_export_of_a_budget_texture_works() {
    let tmp = tempfile::tempdir().unwrap();
    let tex = budget_texture(tmp.path());
    let file = std::fs::File::open(&tex).unwrap();
    let index = archive::open(&file).unwrap();
    assert_eq!(index.manifest.version, archive::FORMAT_VERSION_2);
    assert!(index.manifest.has_normals(), "the normals are exported too");
    let stored = archive::read_values(&index, &file, 0, Region::full(SIZE, SIZE)).unwrap();
    let out = |name: &str| tmp.path().join(name);

    // HP PTM (8-bit LRGB, its own scale and bias per coefficient)
    export(&tex, &out("t.ptm"), &["--format", "ptm"]);
    let back = ptm::read_file(&out("t.ptm")).unwrap();
    let (worst, mean) = common::relit_difference(&back, &stored);
    eprintln!("ptm: relit mean {mean:.3} max {worst}");
    assert!(worst <= 3 && mean <= 0.5, "ptm: mean {mean} max {worst}");

    // EXR: the values as f32
    export(&tex, &out("t.exr"), &["--format", "exr"]);
    let back = exr_maps::read_exr_maps(&out("t.exr")).unwrap();
    assert_eq!(back, stored, "exr: the values as stored");

    // PNG maps at the manifest's depth (16 bits for a budget): the values
    // quantised over the level's range, code for code
    export(&tex, &out("png"), &["--format", "png"]);
    let back = png_maps::read_png_maps(&out("png")).unwrap();
    assert_eq!(back, stored.quantise(Bits::B16), "png: the level at 16 bits");
    let (worst, mean) = common::relit_difference(&back.dequantise(), &stored);
    eprintln!("png: relit mean {mean:.3} max {worst}");
    assert!(worst <= 2 && mean <= 0.1, "png: mean {mean} max {worst}");

    // the relight web format, both layouts (JPEG q95: INTERCHANGE.md's bounds)
    export(&tex, &out("web"), &["--format", "relight"]);
    export(&tex, &out("dz"), &["--format", "relight", "--layout", "deepzoom"]);
    for dir in ["web", "dz"] {
        let back = relight_web::read_folder(&out(dir).join("info.json")).unwrap();
        let (worst, mean) = common::relit_difference(&back, &stored);
        eprintln!("relight {dir}: relit mean {mean:.3} max {worst}");
        assert!(worst <= 10 && mean <= 2.0, "{dir}: mean {mean} max {worst}");
        assert!(out(dir).join(relight_web::NORMALS_FILE).exists(), "{dir}");
    }

    // KTX2: 8-bit planes over the texture's one range per plane, normals in layer 2
    export(&tex, &out("t.ktx2"), &["--format", "ktx2"]);
    let ktx = std::fs::read(out("t.ktx2")).unwrap();
    let r = ktx2::Reader::new(&ktx[..]).unwrap();
    assert_eq!(r.levels().count(), index.manifest.levels.len(), "every level");
    let (_, json) = r.key_value_data().find(|(k, _)| *k == "relume.planes").unwrap();
    let info: serde_json::Value = serde_json::from_slice(json.strip_suffix(b"\0").unwrap()).unwrap();
    assert_eq!(info["bits"], 8);
    let want = index
        .manifest
        .single_quant_at(Bits::B8)
        .expect("a budget manifest has the storage summary");
    for (j, q) in want.coef.iter().enumerate() {
        let name = format!("k{j}");
        let p = info["planes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name.as_str())
            .unwrap_or_else(|| panic!("ktx2 lists no {name}"));
        assert_eq!(p["scale"].as_f64().unwrap() as f32, q.scale, "{name}");
        assert_eq!(p["bias"].as_f64().unwrap() as f32, q.bias, "{name}");
    }
    assert!(
        ["nx", "ny"]
            .iter()
            .all(|n| info["planes"].as_array().unwrap().iter().any(|p| p["name"] == *n)),
        "the stored normals ride along"
    );

    // normals: the stored ones as an 8-bit PNG
    export(&tex, &out("n.png"), &["--format", "normals"]);
    let png = image::open(out("n.png")).unwrap();
    assert_eq!((png.width(), png.height()), (SIZE, SIZE));
}
