//! Interchange over HTTP. The relight web format served live
//! (`/v1/textures/{id}/relight/...`, Deep Zoom layout): every file equals the folder `relume export --format relight
//! --layout deepzoom` writes from the same stored archive, byte for byte
//! (but its `normals.png`, a whole-texture image not served live);
//! a level that is not a number is a 400, unknown planes, levels and tiles 404; answers carry a strong ETag
//! and a matching `If-None-Match` gets 304. The relight API's `frame=`: a
//! world light with a tangent frame relights as the tangent-space light.

mod common;

use std::path::{Path, PathBuf};

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use common::{files_under, TestServer};
use relume::interchange::ptm_jpeg::write_jpeg_lrgb;
use relume::model::FloatMaps;
use serde_json::json;

fn maps(w: u32, h: u32) -> FloatMaps {
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let (x, y) = (
            (t % w as usize) as f32 / w as f32,
            (t / w as usize) as f32 / h as f32,
        );
        m.color[t * 3..t * 3 + 3].copy_from_slice(&[1.0, 0.4 + 0.5 * x, 0.3 + 0.2 * y]);
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&[-0.1, -0.12 * y, 0.02, 0.2 * x, 0.1 * y, 0.6]);
    }
    m
}

/// The service's one stored archive (the only blob under `textures/`),
/// copied to `tmp/t.relume` and exported by the CLI as the relight web
/// format's Deep Zoom layout into `tmp/dz`: (the copy, the export folder).
fn export_stored_deepzoom(s: &TestServer, tmp: &Path) -> (PathBuf, PathBuf) {
    let blobs: Vec<PathBuf> = files_under(s.dir.path())
        .into_iter()
        .filter(|(rel, _)| rel.contains("textures/"))
        .map(|(_, p)| p)
        .collect();
    assert_eq!(blobs.len(), 1, "{blobs:?}");
    let archive = tmp.join("t.relume");
    std::fs::copy(&blobs[0], &archive).unwrap();
    let out = tmp.join("dz");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("export")
        .arg(&archive)
        .args(["--format", "relight", "--layout", "deepzoom", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    (archive, out)
}

/// A texture imported from a PTM of `maps(40, 24)` with 16-texel tiles
/// (the default storage, version 2 within the error budget); its id.
async fn texture(s: &TestServer) -> String {
    texture_with(s, "").await
}

/// As [`texture`], with `query` (`&k=v…`) added to the upload.
async fn texture_with(s: &TestServer, query: &str) -> String {
    let r = s
        .call(
            Request::post(format!("/v1/textures?name=web&tile=16{query}"))
                .header(header::CONTENT_TYPE, "application/x-ptm")
                .body(Body::from(write_jpeg_lrgb(&maps(40, 24), 95).unwrap()))
                .unwrap(),
        )
        .await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
    let v = r.json();
    let job = s.wait_job(v["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    v["texture_id"].as_str().unwrap().to_string()
}

/// Every file of the CLI's Deep Zoom export of texture `id` (the server's
/// one stored archive) is served live with the same bytes.
async fn live_equals_export(s: &TestServer, id: &str) {
    let tmp = tempfile::tempdir().unwrap();
    let (_, out) = export_stored_deepzoom(s, tmp.path());
    let files = files_under(&out);
    // info.json, 3 descriptors, and tiles of 7 levels (40×24: ⌈log2 40⌉ = 6)
    assert!(files.len() > 4 + 3 * 7, "{}", files.len());
    for (rel, path) in &files {
        let r = s.get(&format!("/v1/textures/{id}/relight/{rel}")).await;
        if rel == "normals.png" {
            // the export's one whole-texture image of the stored normals is
            // not served live (the tiled normals route serves them)
            assert_eq!(r.status, StatusCode::NOT_FOUND, "{rel}");
            continue;
        }
        assert_eq!(r.status, StatusCode::OK, "{rel}: {}", r.text());
        assert!(
            r.body[..] == std::fs::read(path).unwrap()[..],
            "{rel}: the live answer differs from the export"
        );
        let ctype = r.headers[header::CONTENT_TYPE].to_str().unwrap();
        let want = if rel.ends_with(".jpg") {
            "image/jpeg"
        } else if rel.ends_with(".dzi") {
            "application/xml"
        } else {
            "application/json"
        };
        assert_eq!(ctype, want, "{rel}");
    }
}

#[tokio::test]
async fn the_live_folder_equals_the_deepzoom_export() {
    // version 1: each tile's overlap is its neighbours' codes in the one
    // quantisation
    let v1 = TestServer::start(|_| {}).await;
    let id = texture_with(&v1, "&max_error=lossless").await;
    let m = v1.get(&format!("/v1/textures/{id}")).await.json();
    assert_eq!(m["version"], 1, "{m}");
    live_equals_export(&v1, &id).await;

    // the default, version 2: the export reads each stored tile, border as
    // the overlap, as the live route does
    let s = TestServer::start(|_| {}).await;
    let id = texture(&s).await;
    let m = s.get(&format!("/v1/textures/{id}")).await.json();
    assert_eq!(
        (&m["version"], &m["storage"]["max_error"]),
        (&json!(2), &json!(1.0)),
        "{m}"
    );
    live_equals_export(&s, &id).await;

    // ETag and 304
    let uri = format!("/v1/textures/{id}/relight/plane_1_files/6/1_0.jpg");
    let first = s.get(&uri).await;
    let etag = first.headers[header::ETAG].to_str().unwrap().to_string();
    assert!(etag.starts_with('"'), "{etag}");
    let again = s
        .call(
            Request::get(&uri)
                .header(header::IF_NONE_MATCH, &etag)
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(again.status, StatusCode::NOT_MODIFIED);
    assert!(again.body.is_empty());

    // refusals: bad level text 400; level, tile or plane outside 404
    for (path, status, code) in [
        ("plane_0_files/x/0_0.jpg", StatusCode::BAD_REQUEST, "bad_level"),
        ("plane_0_files/0/a_0.jpg", StatusCode::NOT_FOUND, "no_such_tile"),
        ("plane_0_files/7/0_0.jpg", StatusCode::NOT_FOUND, "no_such_tile"),
        ("plane_0_files/6/3_0.jpg", StatusCode::NOT_FOUND, "no_such_tile"),
        ("plane_0_files/6/0_2.jpg", StatusCode::NOT_FOUND, "no_such_tile"),
        ("plane_3_files/0/0_0.jpg", StatusCode::NOT_FOUND, "not_found"),
        ("plane_0_files/0/0_0.png", StatusCode::NOT_FOUND, "not_found"),
        ("plane_3.dzi", StatusCode::NOT_FOUND, "not_found"),
        ("other.json", StatusCode::NOT_FOUND, "not_found"),
    ] {
        let r = s.get(&format!("/v1/textures/{id}/relight/{path}")).await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (status, code),
            "{path}: {}",
            r.text()
        );
    }
}

#[tokio::test]
async fn a_world_light_in_a_tangent_frame_relights_as_the_tangent_light() {
    let s = TestServer::start(|_| {}).await;
    let id = texture(&s).await;
    let relit = |query: String| {
        let s = &s;
        let id = id.clone();
        async move {
            let r = s.get(&format!("/v1/textures/{id}/relight?{query}")).await;
            assert_eq!(r.status, StatusCode::OK, "{query}: {}", r.text());
            r
        }
    };
    // a surface turned 90° about its normal, with unnormalised T and N
    let (t, b, n) = ([0.0, 2.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 3.0]);
    let world = relume::model::LightDir::new(0.5, 0.2, 0.8).unwrap();
    let tangent = relume::model::tangent_light(world, t, b, n).unwrap();
    let direct = relit(format!("light={},{},{}", tangent.x, tangent.y, tangent.z)).await;
    for sep in [";", "%3B"] {
        let framed = relit(format!(
            "light={},{},{}&frame=0,2,0{sep}-1,0,0{sep}0,0,3",
            world.x, world.y, world.z
        ))
        .await;
        assert_eq!(framed.body, direct.body, "frame with '{sep}'");
        assert_eq!(
            framed.headers["x-relume-light"], direct.headers["x-relume-light"],
            "the light used"
        );
    }
    // and the frame matters: the world light itself relights otherwise
    let unframed = relit(format!("light={},{},{}", world.x, world.y, world.z)).await;
    assert_ne!(unframed.body, direct.body);
    for bad in [
        "1,0,0;0,1,0",
        "1,0,0;0,1,0;0,0,1;1,1,1",
        "1,0;0,1,0;0,0,1",
        "0,0,0;0,1,0;0,0,1",
        "a,0,0;0,1,0;0,0,1",
    ] {
        let r = s
            .get(&format!("/v1/textures/{id}/relight?light=0,0,1&frame={bad}"))
            .await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (StatusCode::BAD_REQUEST, "bad_light"),
            "{bad}: {}",
            r.text()
        );
    }
}

/// A version-2 texture (uploaded with `max_error`, docs/FORMAT.md §5.3):
/// the live web format uses the one range per plane its manifest's storage
/// summary records, as `relume export` does, so `info.json` and the
/// descriptors equal the export's; tiles are built from one stored tile
/// each (their overlap from its border, so not the export's bytes), and the
/// folder served live relights within the Deep Zoom layout's JPEG bound of
/// the stored texture (docs/INTERCHANGE.md, "Served live").
#[tokio::test]
async fn a_budget_texture_is_served_in_the_web_format() {
    use relume::archive;
    use relume::model::Region;
    let s = TestServer::start(|_| {}).await;
    let r = s
        .upload("?name=web2&tile=16&max_error=1", common::capture_zip(40, 24, 12))
        .await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
    let v = r.json();
    let job = s.wait_job(v["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let id = v["texture_id"].as_str().unwrap().to_string();
    let manifest = s.get(&format!("/v1/textures/{id}")).await.json();
    assert_eq!(manifest["version"], 2, "{manifest}");
    assert_eq!(manifest["storage"]["max_error"], 1.0, "{manifest}");

    let tmp = tempfile::tempdir().unwrap();
    let (stored_path, out) = export_stored_deepzoom(&s, tmp.path());

    let live = tmp.path().join("live");
    let files = files_under(&out);
    assert!(files.len() > 4 + 3 * 7, "{}", files.len());
    for (rel, path) in &files {
        let r = s.get(&format!("/v1/textures/{id}/relight/{rel}")).await;
        if rel == "normals.png" {
            // a whole-texture image, not served live (as for version 1)
            assert_eq!(r.status, StatusCode::NOT_FOUND, "{}", r.text());
            continue;
        }
        assert_eq!(r.status, StatusCode::OK, "{rel}: {}", r.text());
        if !rel.ends_with(".jpg") {
            assert!(
                r.body[..] == std::fs::read(path).unwrap()[..],
                "{rel}: the live answer differs from the export"
            );
        }
        let dest = live.join(rel);
        std::fs::create_dir_all(dest.parent().unwrap()).unwrap();
        std::fs::write(&dest, &r.body).unwrap();
    }

    let file = std::fs::File::open(&stored_path).unwrap();
    let index = archive::open(&file).unwrap();
    let full = Region::full(40, 24);
    let stored = archive::read_values(&index, &file, 0, full).unwrap();
    let served = relume::interchange::relight_web::read_folder(&live.join("info.json")).unwrap();
    let (worst, mean) = common::relit_difference(&served, &stored);
    eprintln!("version 2 served live, quality 95: relit mean {mean:.3} max {worst} (8-bit)");
    // measured mean 0.08, max 1: the JPEGs' loss on a smooth capture
    assert!(worst <= 3 && mean <= 0.5, "mean {mean} max {worst}");
}

/// An import (here a `.ptm`) with `max_error` is stored as version 2, and the
/// manifest the service keeps is the archive's own (it once kept the
/// version-1 manifest of the texture before its budgeted write).
#[tokio::test]
async fn a_ptm_imported_with_a_budget_keeps_the_archives_manifest() {
    use relume::archive;
    let s = TestServer::start(|_| {}).await;
    let r = s
        .call(
            Request::post("/v1/textures?name=web&tile=16&max_error=1")
                .header(header::CONTENT_TYPE, "application/x-ptm")
                .body(Body::from(write_jpeg_lrgb(&maps(40, 24), 95).unwrap()))
                .unwrap(),
        )
        .await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
    let v = r.json();
    let job = s.wait_job(v["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let id = v["texture_id"].as_str().unwrap().to_string();
    let served = s.get(&format!("/v1/textures/{id}")).await.json();
    assert_eq!(served["version"], 2, "{served}");
    assert_eq!(served["storage"]["max_error"], 1.0, "{served}");
    let blobs: Vec<PathBuf> = files_under(s.dir.path())
        .into_iter()
        .filter(|(rel, _)| rel.contains("textures/"))
        .map(|(_, p)| p)
        .collect();
    assert_eq!(blobs.len(), 1, "{blobs:?}");
    let file = std::fs::File::open(&blobs[0]).unwrap();
    let index = archive::open(&file).unwrap();
    // through text, as the service stores it (f32 fields as their shortest decimals)
    let stored: serde_json::Value =
        serde_json::from_str(&serde_json::to_string(&index.manifest).unwrap()).unwrap();
    for key in ["version", "storage", "levels", "quantisation"] {
        assert_eq!(served[key], stored[key], "{key}");
    }
}
