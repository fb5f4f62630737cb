//! The HTTP routes on a model-ladder texture (version 3, docs/FORMAT.md
//! §9.6): the relit routes render it exactly as `relume relight`'s path,
//! the stored tile is served as stored, its raw form is version 3 (§8.1)
//! with the stored tile's planes, the live relight web format serves the
//! `type: "hsh"` folder the export writes (IIIF rotation, mirroring and gray
//! render it, the normals route answers its rung-1 fall-back's), and an
//! upload with `model=` fits one.

mod common;

use axum::http::StatusCode;
use common::{rw_file, TestServer};
use relume::codec::image_out;
use relume::model::LightDir;
use relume::pipeline::ladder::{fit_ladder_to_file, ModelChoice};
use relume::pipeline::{FitOptions, NoProgress};
use relume::relit::{RelightPlan, SizeRequest};
use relume::synth::{write_capture, ImageFormat, Scene, SynthOptions};

/// The RGB samples of a PNG.
fn png_rgb(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let img = image::load_from_memory(bytes).unwrap().to_rgb8();
    (img.width(), img.height(), img.into_raw())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn relit_routes_render_a_ladder_texture_and_the_others_refuse_it() {
    let s = TestServer::start(|_| {}).await;
    let work = tempfile::tempdir().unwrap();
    let capture = write_capture(
        &SynthOptions {
            scene: Scene::Slippery,
            size: 64,
            lights: Some(40),
            held: 0,
            ambient: false,
            seed: 1,
            format: ImageFormat::Png8,
        },
        &work.path().join("slippery.zip"),
    )
    .unwrap()
    .capture;
    // a texture fitted by the server, its stored archive then replaced by
    // the ladder archive `relume fit --model auto` writes of the same capture
    let up = s.upload("?tile=32", std::fs::read(&capture).unwrap()).await;
    assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let tid = ids["texture_id"].as_str().unwrap().to_string();
    let folder = s.dir.path().join("textures").join(&tid);
    let stored: Vec<_> = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "pmtiles"))
        .collect();
    assert_eq!(stored.len(), 1, "{stored:?}");
    let opts = FitOptions {
        tile_size: 32,
        normals: false,
        ..FitOptions::default()
    };
    let ladder_path = work.path().join("auto.pmtiles");
    let mut file = rw_file(&ladder_path);
    let (manifest, _) =
        fit_ladder_to_file(&capture, &opts, ModelChoice::Auto, &NoProgress, &mut file).unwrap();
    drop(file);
    std::fs::copy(&ladder_path, &stored[0]).unwrap();

    let src = std::fs::File::open(&ladder_path).unwrap();
    let index = relume::archive::open(&src).unwrap();
    let m = s.get(&format!("/v1/textures/{tid}")).await;
    assert_eq!(m.status, StatusCode::OK, "{}", m.text());

    // a cold ladder tile wanted by 12 requests at once, each at its own
    // light: decoded once (single flight), then kept decoded, so a 13th
    // light decodes nothing; every answer is the CPU reference's
    let decodes = || s.server.as_ref().unwrap().state.caches.loading.decodes();
    let before = decodes();
    let lights: Vec<String> = (0..13).map(|i| format!("{}:40", i * 27)).collect();
    let uri = |l: &str| format!("/v1/textures/{tid}/tiles/0/0/1/relit.png?light={l}");
    let uris: Vec<String> = lights[..12].iter().map(|l| uri(l)).collect();
    let replies = futures::future::join_all(uris.iter().map(|u| s.get(u))).await;
    assert_eq!(decodes() - before, 1, "one cold tile, decoded once");
    let r = s.get(&uri(&lights[12])).await;
    assert_eq!(decodes() - before, 1, "a decoded ladder tile is kept");
    let core = relume::relit::tile_core(&manifest, 0, 0, 1).unwrap();
    let plan = RelightPlan {
        level: 0,
        source: core,
        width: core.w,
        height: core.h,
    };
    for (l, r) in lights.iter().zip(replies.iter().chain([&r])) {
        assert_eq!(r.status, StatusCode::OK, "{}", r.text());
        let light = relume::http::render::snap_light(&LightDir::parse(l).unwrap()).unwrap();
        let want = relume::relit::render(&index, &src, &plan, &light, 1.0).unwrap();
        assert_eq!(
            png_rgb(&r.body).2,
            image_out::to_u8(&want, manifest.value_space),
            "light {l}"
        );
    }
    // /relight: the whole texture at level 0, as `relume relight` renders it
    let light = LightDir::parse("0.3,0.2,0.9").unwrap();
    let snapped = relume::http::render::snap_light(&light).unwrap();
    let r = s
        .get(&format!(
            "/v1/textures/{tid}/relight?light=0.3,0.2,0.9&level=0&format=png"
        ))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let plan = relume::relit::plan(&manifest, None, SizeRequest::Level(0), &Default::default()).unwrap();
    let want = relume::relit::render(&index, &src, &plan, &snapped, 1.0).unwrap();
    let (w, h, got) = png_rgb(&r.body);
    assert_eq!((w, h), (64, 64));
    assert_eq!(got, image_out::to_u8(&want, manifest.value_space));

    // a relit tile: its core, the same path
    let r = s
        .get(&format!(
            "/v1/textures/{tid}/tiles/0/1/1/relit.png?light=0.3,0.2,0.9"
        ))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let core = relume::relit::tile_core(&manifest, 0, 1, 1).unwrap();
    let plan = RelightPlan {
        level: 0,
        source: core,
        width: core.w,
        height: core.h,
    };
    let want = relume::relit::render(&index, &src, &plan, &snapped, 1.0).unwrap();
    assert_eq!(png_rgb(&r.body).2, image_out::to_u8(&want, manifest.value_space));
    // a coarser level (the ptm rung, §9.3) relights too
    let r = s
        .get(&format!(
            "/v1/textures/{tid}/relight?light=0,0,1&level=2&format=webp"
        ))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());

    // the stored payload, as stored
    let r = s.get(&format!("/v1/textures/{tid}/tiles/0/1/0")).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    assert_eq!(
        &r.body[..],
        &relume::archive::read_tile(&index, &src, 0, 1, 0).unwrap()[..]
    );

    // a plain IIIF image is the relit path: the same pixels as /relight
    let r = s
        .get(&format!("/iiif/3/{tid};light=0.3,0.2,0.9/full/max/0/default.png"))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let plan = relume::relit::plan(&manifest, None, SizeRequest::Level(0), &Default::default()).unwrap();
    let want = relume::relit::render(&index, &src, &plan, &snapped, 1.0).unwrap();
    assert_eq!(png_rgb(&r.body).2, image_out::to_u8(&want, manifest.value_space));

    // rotated, mirrored and gray: the same samples moved and made gray
    let want = image_out::to_u8(&want, manifest.value_space);
    let r = s
        .get(&format!(
            "/iiif/3/{tid};light=0.3,0.2,0.9/full/max/!90/default.png"
        ))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let (w, h, got) = png_rgb(&r.body);
    assert_eq!((w, h), (64, 64));
    for y in 0..64usize {
        for x in 0..64usize {
            // mirrored (x → 63 − x), then a quarter turn clockwise (texel
            // (a, b) lands at (63 − b, a)): output (x, y) is source (63 − y, 63 − x)
            let (o, i) = ((y * 64 + x) * 3, ((63 - x) * 64 + (63 - y)) * 3);
            assert_eq!(got[o..o + 3], want[i..i + 3], "({x}, {y})");
        }
    }
    let r = s
        .get(&format!("/iiif/3/{tid};light=0.3,0.2,0.9/full/max/0/gray.png"))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let got = png_rgb(&r.body).2;
    for (g, c) in got.chunks_exact(3).zip(want.chunks_exact(3)) {
        // the BT.601 luma of the relit sample (src/http/iiif/pixels.rs)
        let y = (299 * u32::from(c[0]) + 587 * u32::from(c[1]) + 114 * u32::from(c[2]) + 500) / 1000;
        assert_eq!(g, [y as u8; 3], "of {c:?}");
    }

    // the normals route: the normals of the rung-1 fall-back's coefficients
    // (docs/INTERCHANGE.md §5), tile (1, 0) of level 0
    let r = s.get(&format!("/v1/textures/{tid}/normals/0/1/0.png")).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let (fallback, _) = relume::archive::read_level_as_ptm(&index, &src, 0).unwrap();
    let core = relume::relit::tile_core(&manifest, 0, 1, 0).unwrap();
    let (w, h, got) = png_rgb(&r.body);
    assert_eq!((w, h), (core.w, core.h));
    for y in 0..core.h {
        for x in 0..core.w {
            let t = ((core.y + y) * 64 + core.x + x) as usize;
            let k: [f32; 6] = std::array::from_fn(|j| fallback.coef[t * 6 + j]);
            let n = relume::model::normals::normal_from_coefs(&k).0;
            let o = ((y * w + x) * 3) as usize;
            assert_eq!(
                got[o..o + 3],
                relume::model::normals::encode_normal_rgb8(n),
                "({x}, {y})"
            );
        }
    }

    // the live relight web format: `type: "hsh"`, every file the bytes of
    // `relume export --format relight --layout deepzoom` of the same archive
    let dz = work.path().join("dz");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .arg("export")
        .arg(&ladder_path)
        .args(["--format", "relight", "--layout", "deepzoom", "-o"])
        .arg(&dz)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let files = common::files_under(&dz);
    // info.json, 9 descriptors, 9 images of 4 + 1 + … tiles over 7 levels
    assert_eq!(files.len(), 1 + 9 + 9 * (4 + 6), "{files:?}");
    // a viewer's 9 requests for one tile's plane images at once: one
    // projection makes all 9; every further plane image of the folder then
    // costs one projection per Deep Zoom tile, not per image
    let projections = || s.server.as_ref().unwrap().state.caches.web_tiles.projections();
    let uris: Vec<String> = (0..9)
        .map(|i| format!("/v1/textures/{tid}/relight/plane_{i}_files/6/1_1.jpg"))
        .collect();
    let replies = futures::future::join_all(uris.iter().map(|u| s.get(u))).await;
    assert!(replies.iter().all(|r| r.status == StatusCode::OK));
    assert_eq!(projections(), 1, "one tile's 9 plane images, one projection");
    for (rel, path) in &files {
        let r = s.get(&format!("/v1/textures/{tid}/relight/{rel}")).await;
        assert_eq!(r.status, StatusCode::OK, "{rel}: {}", r.text());
        assert!(
            r.body[..] == std::fs::read(path).unwrap()[..],
            "{rel}: the live answer differs from the export"
        );
    }
    assert_eq!(projections(), 10, "each of the 10 Deep Zoom tiles projected once");
    let info = s
        .get(&format!("/v1/textures/{tid}/relight/info.json"))
        .await
        .json();
    assert_eq!(
        (&info["type"], &info["nplanes"]),
        (&serde_json::json!("hsh"), &serde_json::json!(27))
    );
    for (uri, code) in [
        ("plane_9.dzi", "not_found"),
        ("plane_9_files/6/0_0.jpg", "not_found"),
        ("plane_8_files/6/2_0.jpg", "no_such_tile"),
    ] {
        let r = s.get(&format!("/v1/textures/{tid}/relight/{uri}")).await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (StatusCode::NOT_FOUND, code),
            "{uri}"
        );
    }
    s.stop().await;
}

/// The stored archive of a texture of the test server, opened.
fn stored_archive(s: &TestServer, tid: &str) -> (std::fs::File, relume::archive::ArchiveIndex) {
    let folder = s.dir.path().join("textures").join(tid);
    let stored: Vec<_> = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "pmtiles"))
        .collect();
    assert_eq!(stored.len(), 1, "{stored:?}");
    let src = std::fs::File::open(&stored[0]).unwrap();
    let index = relume::archive::open(&src).unwrap();
    (src, index)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upload_with_a_model_fits_a_ladder_whose_raw_tiles_are_its_stored_planes() {
    use relume::codec::raw_tile::{parse_raw_ladder, RAW_VERSION_3};
    let s = TestServer::start(|_| {}).await;
    let work = tempfile::tempdir().unwrap();
    let capture = write_capture(
        &SynthOptions {
            scene: Scene::Bumps,
            size: 64,
            lights: Some(24),
            held: 0,
            ambient: false,
            seed: 2,
            format: ImageFormat::Png8,
        },
        &work.path().join("bumps.zip"),
    )
    .unwrap()
    .capture;
    let zip = std::fs::read(&capture).unwrap();

    // model= is validated before anything is stored: 400 bad_model
    for query in ["?model=hsh", "?model=", "?model=auto2&max_error=1"] {
        let r = s.upload(query, zip.clone()).await;
        assert_eq!(r.status, StatusCode::BAD_REQUEST, "{query}: {}", r.text());
        assert_eq!(r.code(), "bad_model", "{query}");
    }
    let r = s
        .get(&format!("/v1/textures?hash={}&model=x", "a".repeat(64)))
        .await;
    assert_eq!(
        (r.status, r.code()),
        (StatusCode::BAD_REQUEST, "bad_model".to_string())
    );

    // twolobe for every level-0 tile, auto a rung per tile: both version 3,
    // stored without a budget
    let mut ids = Vec::new();
    // and auto within the default error budget of 1 (docs/FORMAT.md §9.5):
    // its tiles' raw forms are checked below like the others'
    for (model, choice) in [
        ("twolobe&max_error=lossless", "twolobe-hsh16"),
        ("AUTO&max_error=LOSSLESS", "auto"),
        ("auto", "auto"),
    ] {
        let up = s.upload(&format!("?tile=32&model={model}"), zip.clone()).await;
        assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
        let job = s.wait_job(up.json()["job_id"].as_str().unwrap()).await;
        assert_eq!(job["state"], "succeeded", "{job}");
        let tid = up.json()["texture_id"].as_str().unwrap().to_string();
        let m = s.get(&format!("/v1/textures/{tid}")).await.json();
        assert_eq!(
            (m["version"].as_u64(), m["model"]["choice"].as_str()),
            (Some(3), Some(choice)),
            "{m}"
        );
        let budget = (!model.contains("max_error")).then_some(1.0);
        assert_eq!(m["model"]["max_error"].as_f64(), budget, "{m}");
        ids.push(tid);
    }
    // the same capture and model again: the texture already there
    let again = s.upload("?tile=32&model=auto&max_error=1", zip.clone()).await;
    assert_eq!(again.status, StatusCode::OK, "{}", again.text());
    assert_eq!(again.json()["texture_id"].as_str(), Some(ids[2].as_str()));
    let plain = s.upload("?tile=32", zip.clone()).await;
    assert_eq!(
        plain.status,
        StatusCode::ACCEPTED,
        "ptm is another texture: {}",
        plain.text()
    );

    for tid in &ids {
        let (src, index) = stored_archive(&s, tid);
        let m = &index.manifest;
        let mut rungs = std::collections::BTreeSet::new();
        for level in [0u32, 1] {
            let info = m.level(level).unwrap();
            for y in 0..info.tiles_y {
                for x in 0..info.tiles_x {
                    let uri = format!("/v1/textures/{tid}/tiles/{level}/{x}/{y}/raw");
                    let r = s.get(&uri).await;
                    assert_eq!(r.status, StatusCode::OK, "{uri}: {}", r.text());
                    assert_eq!(r.headers["content-type"], "application/vnd.relume.raw-tile");
                    assert!(r.headers.get("content-encoding").is_none());
                    assert_eq!(r.body[4], RAW_VERSION_3);
                    let h = parse_raw_ladder(&r.body).unwrap();
                    let tile = relume::archive::read_ladder_tile(&index, &src, level, x, y).unwrap();
                    assert_eq!(
                        (h.rung, h.bits, h.border),
                        (tile.rung, tile.bits, tile.border),
                        "{uri}"
                    );
                    assert_eq!(
                        (h.width, h.height),
                        (tile.stored_width(), tile.stored_height()),
                        "{uri}"
                    );
                    rungs.insert(tile.rung.name());
                    // every plane decodes to the stored tile's values, exactly
                    let n = tile.stored_texels();
                    let bytes = tile.bits.bytes();
                    let quants = tile.quants();
                    for (p, &(_, q)) in h.planes.iter().enumerate() {
                        assert_eq!(q, quants[p], "{uri} plane {p}");
                        for t in 0..n {
                            let at = h.planes_offset + (p * n + t) * bytes;
                            let code = if bytes == 1 {
                                u16::from(r.body[at])
                            } else {
                                u16::from_le_bytes([r.body[at], r.body[at + 1]])
                            };
                            let stored = tile.plane(p)[t];
                            let value =
                                |c: u16, q: relume::model::PlaneQuant| (f32::from(c) - q.bias) * q.scale;
                            assert_eq!(
                                value(code, q),
                                value(stored, quants[p]),
                                "{uri} plane {p} texel {t}"
                            );
                            assert_eq!(code, stored);
                        }
                    }
                }
            }
        }
        // level 0 of twolobe is that rung; levels ≥ 1 the ptm rung (§9.3)
        assert!(rungs.contains("ptm"), "{rungs:?}");
        if m.model.as_ref().unwrap().choice == "twolobe-hsh16" {
            assert!(rungs.contains("twolobe-hsh16"), "{rungs:?}");
        }

        // planes=all is the same body; a list is 400 bad_planes (a rung's planes go together)
        let uri = format!("/v1/textures/{tid}/tiles/0/0/0/raw");
        let whole = s.get(&uri).await;
        let all = s.get(&format!("{uri}?planes=all")).await;
        assert_eq!((all.status, &all.body), (StatusCode::OK, &whole.body));
        let r = s.get(&format!("{uri}?planes=color,coef")).await;
        assert_eq!(
            (r.status, r.code()),
            (StatusCode::BAD_REQUEST, "bad_planes".to_string()),
            "{}",
            r.text()
        );
        // compressed on the wire when asked, its own strong ETag; 304 on a match
        let z = s
            .call(
                axum::http::Request::get(&uri)
                    .header("accept-encoding", "zstd")
                    .body(axum::body::Body::empty())
                    .unwrap(),
            )
            .await;
        assert_eq!(z.headers["content-encoding"], "zstd");
        assert_eq!(zstd::decode_all(&z.body[..]).unwrap(), whole.body.to_vec());
        assert_ne!(z.headers["etag"], whole.headers["etag"]);
        let cached = s
            .call(
                axum::http::Request::get(&uri)
                    .header("if-none-match", whole.headers["etag"].clone())
                    .body(axum::body::Body::empty())
                    .unwrap(),
            )
            .await;
        assert_eq!(cached.status, StatusCode::NOT_MODIFIED);
    }
    s.stop().await;
}
