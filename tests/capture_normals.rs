//! The capture's normals stored and served (issue 18, parts 1 and 4;
//! docs/FORMAT.md §1, §5, §6): `relume fit` stores the photometric-stereo
//! normals as the `normal` plane group, measured here against the synth
//! scenes' analytic normals as the archive, `export --format normals` and the
//! normals route give them back; `--no-normals` and `?normals=off` store none,
//! with the coefficients' codes unchanged, and the consumers fall back to
//! normals from the coefficients; the mips are the renormalised block
//! averages of level 0; a tile whose normal group has the wrong size is
//! refused with the archive error.

#[path = "support/child_server.rs"]
mod child_server;
#[path = "support/http1.rs"]
mod http1;

use std::path::Path;
use std::process::Command;

use relume::archive::{self, ArchiveError, ArchiveIndex, StoredNormals};
use relume::codec::tile::{self, Group, GroupSet, TileError};
use relume::model::normals::angle_deg;
use relume::model::Region;
use relume::synth::{Scene, SceneData};

fn relume(args: &[&str], cwd: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run relume");
    assert!(
        out.status.success(),
        "relume {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `relume synth` of `scene` (seed 1, 40 default lights, 8-bit PNG) and
/// `relume fit` of it with `fit` flags, in `dir`; the archive opened.
fn synth_and_fit(dir: &Path, scene: &str, size: u32, fit: &[&str]) -> (ArchiveIndex, std::fs::File, String) {
    let size = size.to_string();
    relume(
        &[
            "synth", "--scene", scene, "--size", &size, "--held", "0", "-o", "c.zip",
        ],
        dir,
    );
    let mut args = vec!["fit", "c.zip", "-o", "t.relume", "--tile", "32"];
    args.extend_from_slice(fit);
    let printed = relume(&args, dir);
    let file = std::fs::File::open(dir.join("t.relume")).unwrap();
    (archive::open(&file).unwrap(), file, printed)
}

fn stored(index: &ArchiveIndex, file: &std::fs::File, level: u32) -> StoredNormals {
    let info = index.manifest.level(level).unwrap();
    archive::read_normals(index, file, level, Region::full(info.width, info.height)).unwrap()
}

/// Mean and 95th percentile (degrees) of the angles between `normals` and
/// the scene's analytic normals.
fn errors(scene: &SceneData, normals: &[[f32; 3]]) -> (f64, f64) {
    let w = scene.width;
    let mut e: Vec<f64> = normals
        .iter()
        .enumerate()
        .map(|(t, n)| angle_deg(*n, scene.normal(t as u32 % w, t as u32 / w)))
        .collect();
    let mean = e.iter().sum::<f64>() / e.len() as f64;
    e.sort_by(f64::total_cmp);
    (mean, e[e.len() * 95 / 100])
}

fn png_normals(path: &Path) -> Vec<[f32; 3]> {
    let img = image::open(path).unwrap().to_rgb8();
    img.pixels()
        .map(|p| p.0.map(|q| 2.0 * q as f32 / 255.0 - 1.0))
        .collect()
}

/// The group ids of every tile of every level.
fn tile_groups(index: &ArchiveIndex, file: &std::fs::File) -> Vec<GroupSet> {
    let mut out = Vec::new();
    for info in &index.manifest.levels {
        for y in 0..info.tiles_y {
            for x in 0..info.tiles_x {
                let p = archive::read_tile(index, file, info.level, x, y).unwrap();
                out.push(tile::parse_header(&p).unwrap().group_set());
            }
        }
    }
    out
}

#[test]
fn lambert_capture_normals_are_stored_and_exported_within_one_degree() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // version 1: one quantisation of the normals for the whole texture
    let (index, file, printed) = synth_and_fit(dir, "lambert", 64, &["--lossless"]);
    assert!(printed.contains("normals from the capture: stored"), "{printed}");
    let m = &index.manifest;
    assert!(m.has_normals());
    let names: Vec<(&str, &str)> = m
        .planes
        .iter()
        .map(|p| (p.name.as_str(), p.group.as_str()))
        .collect();
    assert_eq!(
        &names[9..],
        &[
            ("residual", "residual"),
            ("nx", "normal"),
            ("ny", "normal"),
            ("conf", "normal")
        ]
    );
    // nx, ny map [−1, 1] onto 0 … 255, conf [0, 1]
    let q = m.normal_quant().unwrap();
    assert!(((0.0 - q[0].bias) * q[0].scale + 1.0).abs() < 1e-6);
    assert!(((255.0 - q[1].bias) * q[1].scale - 1.0).abs() < 1e-6);
    assert!(((255.0 - q[2].bias) * q[2].scale - 1.0).abs() < 1e-6);
    assert!(tile_groups(&index, &file).iter().all(|g| *g == GroupSet::ALL));

    let scene = SceneData::new(Scene::Lambert, 64, 64, 1);
    let level0 = stored(&index, &file, 0);
    assert!(level0.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
    let (mean, p95) = errors(&scene, &level0.normals);
    let printed = relume(&["export", "t.relume", "--format", "normals", "-o", "n.png"], dir);
    assert!(printed.contains("normals from the capture"), "{printed}");
    let (png_mean, png_p95) = errors(&scene, &png_normals(&dir.join("n.png")));
    eprintln!(
        "lambert 64², 40 lights, 8-bit archive: stored normals mean {mean:.3}° p95 {p95:.3}°; \
         exported PNG mean {png_mean:.3}° p95 {png_p95:.3}°"
    );
    assert!(mean <= 1.0 && png_mean <= 1.0, "{mean} {png_mean}");
}

#[test]
fn bump_capture_normals_reject_highlights_through_the_archive() {
    let tmp = tempfile::tempdir().unwrap();
    let (index, file, _) = synth_and_fit(tmp.path(), "bumps", 128, &[]);
    let scene = SceneData::new(Scene::Bumps, 128, 128, 1);
    let (mean, p95) = errors(&scene, &stored(&index, &file, 0).normals);
    eprintln!("bumps 128², 40 lights, 8-bit archive: stored normals mean {mean:.3}° p95 {p95:.3}°");
    assert!(mean <= 3.0 && p95 <= 10.0, "mean {mean}° p95 {p95}°");
}

#[test]
fn no_normals_stores_no_group_and_leaves_the_coefficients_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let (with, with_file, _) = {
        let d = tmp.path().join("with");
        std::fs::create_dir(&d).unwrap();
        synth_and_fit(&d, "bumps", 45, &[])
    };
    let d = tmp.path().join("without");
    std::fs::create_dir(&d).unwrap();
    let (without, without_file, printed) = synth_and_fit(&d, "bumps", 45, &["--no-normals"]);
    assert!(printed.contains("not stored (--no-normals)"), "{printed}");
    assert!(!without.manifest.has_normals());
    assert_eq!(without.manifest.planes.len(), 10, "colour, k0 … k5, residual");
    assert!(tile_groups(&without, &without_file)
        .iter()
        .all(|g| *g == GroupSet::RELIGHT.with(Group::Residual)));
    assert!(matches!(
        archive::read_normals(&without, &without_file, 0, Region::full(45, 45)),
        Err(ArchiveError::BadInput(_))
    ));
    // the fit's outputs do not depend on the normals: same codes, same planes
    assert_eq!(with.manifest.planes[..10], without.manifest.planes[..10]);
    assert_eq!(with.manifest.fit, without.manifest.fit);
    for l in 0..with.manifest.levels.len() as u32 {
        assert_eq!(
            archive::read_level(&with, &with_file, l).unwrap(),
            archive::read_level(&without, &without_file, l).unwrap(),
            "level {l}"
        );
    }
    // the export falls back to normals from the coefficients, and says so
    let printed = relume(&["export", "t.relume", "--format", "normals", "-o", "n.png"], &d);
    assert!(printed.contains("normals from the coefficients"), "{printed}");
}

/// Up to the storage: exact codes (`--lossless`, every texel within 1°),
/// or the default budget, which stores every level's normals within one
/// 8-bit step RMS on its own (docs/FORMAT.md §5.3), so the stored mips
/// agree with the average of the stored level 0 in RMS, not per texel.
#[test]
fn normal_mips_are_the_renormalised_block_average_of_level_0() {
    for (storage, rms_bound, worst_bound) in [(&["--lossless"][..], 1.0, 1.0), (&[][..], 1.0, 4.0)] {
        let tmp = tempfile::tempdir().unwrap();
        // odd size: partial blocks at the right and bottom edges
        let (index, file, _) = synth_and_fit(tmp.path(), "bumps", 45, storage);
        let level0 = stored(&index, &file, 0);
        let levels = index.manifest.levels.len();
        assert_eq!(levels, 7, "45 → 23 → 12 → 6 → 3 → 2 → 1");
        let mut worst: f64 = 0.0;
        for l in 1..levels {
            let level = stored(&index, &file, l as u32);
            let block = 1usize << l;
            let mut squares = 0.0;
            for py in 0..level.height as usize {
                for px in 0..level.width as usize {
                    let mut sum = [0f64; 3];
                    for y in py * block..((py + 1) * block).min(45) {
                        for x in px * block..((px + 1) * block).min(45) {
                            let n = level0.normals[y * 45 + x];
                            (0..3).for_each(|c| sum[c] += n[c] as f64);
                        }
                    }
                    let got = level.normals[py * level.width as usize + px];
                    let e = angle_deg(got, sum.map(|v| v as f32));
                    assert!(e <= worst_bound, "{storage:?} level {l} texel ({px}, {py}): {e}°");
                    worst = worst.max(e);
                    squares += e * e;
                }
            }
            let rms = (squares / (level.width * level.height) as f64).sqrt();
            assert!(rms <= rms_bound, "{storage:?} level {l}: RMS {rms}°");
        }
        eprintln!(
            "{storage:?}: stored normal mips vs the renormalised block average of stored level 0: worst {worst:.3}°"
        );
    }
}

#[test]
fn a_normal_group_of_the_wrong_size_is_refused_with_the_archive_error() {
    let tmp = tempfile::tempdir().unwrap();
    // a version-1 tile: its header has no per-plane entries to skip
    let (index, file, _) = synth_and_fit(tmp.path(), "lambert", 40, &["--lossless"]);
    let payload = archive::read_tile(&index, &file, 0, 1, 0).unwrap();
    let header = tile::parse_header(&payload).unwrap();
    let normal = *header.groups.iter().find(|e| e.group == Group::Normal).unwrap();
    // replace the normal block by a frame of two planes instead of three
    let planes = 2 * header.stored_texels() as usize;
    let short = zstd::bulk::compress(&vec![128u8; planes], 3).unwrap();
    let mut forged = payload[..normal.offset as usize].to_vec();
    forged.extend_from_slice(&short);
    let entry = tile::FIXED_HEADER_LEN + tile::GROUP_ENTRY_LEN * 3;
    forged[entry + 8..entry + 12].copy_from_slice(&(short.len() as u32).to_le_bytes());
    let check = tile::header_check(&forged[..entry + tile::GROUP_ENTRY_LEN]);
    forged[16..20].copy_from_slice(&check.to_le_bytes());
    assert!(matches!(
        tile::decode_tile(&forged, index.manifest.max_tile_texels()),
        Err(TileError::WrongLength { group: "normal", .. })
    ));
    match archive::decode_checked(&index, &forged, 0, 1, 0, GroupSet::NORMAL) {
        Err(ArchiveError::Corrupt(m)) => assert!(m.contains("normal block"), "{m}"),
        other => panic!("{other:?}"),
    }
    // the colour and coefficients of the same tile still decode: groups are independent
    assert!(archive::decode_checked(&index, &forged, 0, 1, 0, GroupSet::RELIGHT).is_ok());
    // a header claiming five groups, or group id 4, is refused before any block
    let mut five = payload.clone();
    five[6] = 5;
    assert!(matches!(tile::parse_header(&five), Err(TileError::BadHeader(_))));
    let mut id4 = payload.clone();
    id4[entry] = 4;
    let check = tile::header_check(&id4[..entry + tile::GROUP_ENTRY_LEN]);
    id4[16..20].copy_from_slice(&check.to_le_bytes());
    assert!(matches!(tile::parse_header(&id4), Err(TileError::BadHeader(_))));
}

fn upload_and_wait(base: &str, zip: &[u8], query: &str) -> String {
    let r = http1::request(
        &format!("{base}/v1/textures?tile=32{query}"),
        "POST",
        "application/zip",
        zip,
    )
    .unwrap();
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let ids: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    let job = ids["job_id"].as_str().unwrap();
    for _ in 0..1200 {
        let j: serde_json::Value =
            serde_json::from_slice(&http1::get(&format!("{base}/v1/jobs/{job}")).unwrap().body).unwrap();
        match j["state"].as_str() {
            Some("succeeded") => return ids["texture_id"].as_str().unwrap().to_string(),
            Some("failed") => panic!("{j}"),
            _ => std::thread::sleep(std::time::Duration::from_millis(100)),
        }
    }
    panic!("the fit did not finish");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_normals_route_serves_the_capture_normals_or_falls_back() {
    use relume::synth::{ImageFormat, SynthOptions};
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    let (server, with, without) = tokio::task::spawn_blocking(move || {
        let zip = dir.join("capture.zip");
        let opts = SynthOptions {
            scene: Scene::Lambert,
            size: 64,
            lights: None,
            held: 0,
            ambient: false,
            seed: 1,
            format: ImageFormat::Png8,
        };
        relume::synth::write_capture(&opts, &zip).unwrap();
        let zip = std::fs::read(&zip).unwrap();
        let server = child_server::ChildServer::start(&dir.join("data"), |_| {});
        let with = upload_and_wait(&server.base, &zip, "");
        let without = upload_and_wait(&server.base, &zip, "&normals=off");
        (server, with, without)
    })
    .await
    .unwrap();
    assert_ne!(with, without, "normals=off is another fit of the same capture");
    let client = reqwest::Client::new();
    let scene = SceneData::new(Scene::Lambert, 64, 64, 1);
    let mut means = Vec::new();
    for (id, source) in [(&with, "capture"), (&without, "coefficients")] {
        let r = client
            .get(format!("{}/v1/textures/{id}/normals/0/1/0.png", server.base))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        assert_eq!(r.headers()["x-relume-normals"], source);
        let img = image::load_from_memory(&r.bytes().await.unwrap())
            .unwrap()
            .to_rgb8();
        assert_eq!(img.dimensions(), (32, 32));
        let mean = img
            .enumerate_pixels()
            .map(|(x, y, p)| angle_deg(p.0.map(|q| 2.0 * q as f32 / 255.0 - 1.0), scene.normal(32 + x, y)))
            .sum::<f64>()
            / 1024.0;
        means.push(mean);
        // the manifest lists the normal planes exactly when they are stored
        let m: serde_json::Value = client
            .get(format!("{}/v1/textures/{id}", server.base))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let normal_planes = m["planes"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["group"] == "normal")
            .count();
        assert_eq!(normal_planes, if source == "capture" { 3 } else { 0 }, "{m}");
    }
    eprintln!(
        "HTTP normal tile 0/1/0 of the lambert scene: from the capture mean {:.3}°, from the coefficients {:.3}°",
        means[0], means[1]
    );
    assert!(means[0] <= 1.0 && means[1] <= 3.0, "{means:?}");
    // ?planes=normal: the payload holds exactly the normal group
    let tile_of = |id: &str| format!("{}/v1/textures/{id}/tiles/0/1/0?planes=normal", server.base);
    let r = client.get(tile_of(&with)).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let body = r.bytes().await.unwrap();
    assert_eq!(tile::parse_header(&body).unwrap().group_set(), GroupSet::NORMAL);
    let r = client.get(tile_of(&without)).send().await.unwrap();
    assert_eq!(r.status(), 404);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["error"]["code"], "no_such_planes", "{body}");
    drop(server);
}
