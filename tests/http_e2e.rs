//! End-to-end tests of `relume serve` with real fits: upload → job (JSON and
//! Server-Sent Events) → manifest → tiles → relight, through the router
//! (`oneshot`) and over a real socket. Every image the server relights is
//! compared with the CPU evaluator's output on the stored archive file (the
//! `relume relight` path: `pipeline::pick_level`, `pipeline::relight_archive`,
//! `pipeline::resample`), byte for byte. The contract tests that need no fit
//! (error codes of request values, auth, limits, paging, restart) are in
//! `http_api.rs`.

mod common;

use std::path::{Path, PathBuf};

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use common::{capture_files, zip_of, TestServer};
use relume::archive::manifest::FORMULA;
use relume::archive::{self, ArchiveIndex};
use relume::codec::image_out::{self, OutputFormat};
use relume::codec::tile::{decode_tile_groups, GroupSet};
use relume::http::render::snap_light;
use relume::model::{LightDir, Region, RelitImage, TERM_NAMES};
use relume::pipeline::{self, LevelPick};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

const IMMUTABLE: &str = "public, max-age=31536000, immutable";

/// The texture of the router test: 96×64 texels in 32-texel tiles, so level 0
/// has a 3×2 grid, level 1 (48×32) a 2×1 grid with a partial tile, and the
/// pyramid goes down to 1×1 through odd sizes (3×2, 2×1).
const W: u32 = 96;
const H: u32 = 64;
const LIGHTS: usize = 12;

/// The single archive file stored for a texture.
fn archive_file(data: &Path, texture: &str) -> PathBuf {
    let dir = data.join("textures").join(texture);
    let files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    assert_eq!(files[0].extension().unwrap(), "pmtiles");
    files[0].clone()
}

/// The archive's manifest as JSON text parses (f32 values as written, not widened).
fn manifest_json(index: &ArchiveIndex) -> Value {
    serde_json::from_str(&serde_json::to_string(&index.manifest).unwrap()).unwrap()
}

fn open_archive(path: &Path) -> (ArchiveIndex, std::fs::File) {
    let file = std::fs::File::open(path).unwrap();
    let index = archive::open(&file).unwrap();
    (index, file)
}

/// What `relume relight` computes for these options (the CPU evaluator on the
/// stored archive), as a relit image.
struct Expect<'a> {
    region: Option<Region>,
    level: Option<u32>,
    width: Option<u32>,
    height: Option<u32>,
    light: &'a str,
    k: f32,
}

impl Default for Expect<'_> {
    fn default() -> Self {
        Expect {
            region: None,
            level: None,
            width: None,
            height: None,
            light: "0,0,1",
            k: 1.0,
        }
    }
}

/// The light the server relights with: the request's, snapped to its cache
/// grid (documented in `src/http/README.md`).
fn served_light(text: &str) -> LightDir {
    snap_light(&LightDir::parse(text).unwrap()).unwrap()
}

fn evaluate(index: &ArchiveIndex, file: &std::fs::File, e: &Expect) -> (RelitImage, u32) {
    let pick = pipeline::pick_level(&index.manifest, e.region, e.level, e.width, e.height).unwrap();
    let light = served_light(e.light);
    let img = pipeline::relight_archive(index, file, pick, &light, e.k).unwrap();
    // The CLI's rule for one given side: keep the region's aspect ratio.
    let img = match (e.width, e.height) {
        (None, None) => img,
        (Some(w), Some(h)) => pipeline::resample(&img, w, h),
        (Some(w), None) => {
            let h = (w as f64 * img.height as f64 / img.width as f64).round().max(1.0) as u32;
            pipeline::resample(&img, w, h)
        }
        (None, Some(_)) => unreachable!("the API needs a width with a height"),
    };
    (img, pick.level)
}

/// The 8-bit RGB samples of a PNG, with its size.
fn png_rgb(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .unwrap()
        .to_rgb8();
    (img.width(), img.height(), img.into_raw())
}

fn etag_of(bytes: &[u8]) -> String {
    format!("\"{}\"", hex::encode(&Sha256::digest(bytes)[..16]))
}

/// The `event: job` payloads of a Server-Sent Events body, in order.
fn job_events(text: &str) -> Vec<Value> {
    text.split("\n\n")
        .filter(|block| block.lines().any(|l| l == "event: job"))
        .map(|block| {
            let data: String = block
                .lines()
                .filter_map(|l| l.strip_prefix("data: ").or_else(|| l.strip_prefix("data:")))
                .collect();
            serde_json::from_str(&data).unwrap_or_else(|e| panic!("{e}: {block}"))
        })
        .collect()
}

/// Checks an event stream of a job that succeeded: at least one event, states
/// only moving forward, progress never decreasing, the last one final.
fn check_events(events: &[Value], job: &str, texture: &str) {
    assert!(!events.is_empty());
    let rank = |s: &str| ["queued", "running", "succeeded"].iter().position(|x| *x == s);
    let mut last_rank = 0;
    let mut last_progress = 0.0;
    for e in events {
        assert_eq!(
            (e["id"].as_str(), e["texture_id"].as_str()),
            (Some(job), Some(texture))
        );
        let r = rank(e["state"].as_str().unwrap()).unwrap_or_else(|| panic!("{e}"));
        let p = e["progress"].as_f64().unwrap();
        assert!(
            r >= last_rank && p >= last_progress && (0.0..=1.0).contains(&p),
            "{events:?}"
        );
        (last_rank, last_progress) = (r, p);
    }
    let end = events.last().unwrap();
    assert_eq!(
        (end["state"].as_str(), end["progress"].as_f64(), end.get("error")),
        (Some("succeeded"), Some(1.0), None),
        "{end}"
    );
}

/// The manifest as served, without the fields the server adds to the stored one.
fn stored_part(manifest: &Value) -> Value {
    let mut m = manifest.clone();
    for added in ["id", "name", "state", "visibility", "created", "archive_bytes"] {
        m.as_object_mut().unwrap().remove(added);
    }
    m
}

#[tokio::test]
async fn upload_fit_manifest_tiles_and_relight_through_the_router() {
    let s = TestServer::start(|_| {}).await;
    let zip = zip_of(&capture_files(W, H, LIGHTS));

    // Upload → 202 with the ids and the texture's location. Version 1
    // (`max_error=lossless`): the manifest's one quantisation per plane is
    // checked below against the tiles; the default budget's version 2 goes
    // through the same routes in tests/budget_upload.rs.
    let up = s
        .upload("?name=e2e&tile=32&max_error=lossless", zip.clone())
        .await;
    assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let (tid, job) = (
        ids["texture_id"].as_str().unwrap().to_string(),
        ids["job_id"].as_str().unwrap().to_string(),
    );
    assert_eq!(
        up.headers[header::LOCATION],
        format!("/v1/textures/{tid}").as_str()
    );

    // Follow the job as events until it ends; the JSON route then agrees.
    let sse = s.get(&format!("/v1/jobs/{job}/events")).await;
    assert_eq!(sse.status, StatusCode::OK);
    assert_eq!(sse.headers[header::CONTENT_TYPE], "text/event-stream");
    let events = job_events(&sse.text());
    check_events(&events, &job, &tid);
    let state = s.get(&format!("/v1/jobs/{job}")).await;
    assert_eq!(state.status, StatusCode::OK);
    assert_eq!(&state.json(), events.last().unwrap());
    // Events of an ended job: the final state, once.
    let again = job_events(&s.get(&format!("/v1/jobs/{job}/events")).await.text());
    assert_eq!(again, vec![state.json()]);
    // The same archive again: 200, the same ids, nothing fitted.
    let dup = s
        .upload("?name=e2e&tile=32&max_error=LOSSLESS", zip.clone())
        .await;
    assert_eq!((dup.status, dup.json()), (StatusCode::OK, ids.clone()));
    // Without max_error: the default error budget of 1 is another texture,
    // version 2 (docs/FORMAT.md §5.3), the same as asking for max_error=1.
    let budget = s.upload("?name=e2e&tile=32", zip.clone()).await;
    assert_eq!(budget.status, StatusCode::ACCEPTED, "{}", budget.text());
    let budget_id = budget.json()["texture_id"].as_str().unwrap().to_string();
    assert_ne!(budget_id, tid);
    let job = s.wait_job(budget.json()["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let bm = s.get(&format!("/v1/textures/{budget_id}")).await.json();
    assert_eq!(
        (&bm["version"], &bm["bits"], &bm["storage"]["max_error"]),
        (&json!(2), &json!(16), &json!(1.0)),
        "{bm}"
    );
    let same = s.upload("?name=e2e&tile=32&max_error=1", zip).await;
    assert_eq!(same.status, StatusCode::OK, "{}", same.text());
    assert_eq!(same.json()["texture_id"].as_str(), Some(budget_id.as_str()));

    // The manifest: exactly the archive's, plus the row's fields.
    let path = archive_file(s.dir.path(), &tid);
    let (index, file) = open_archive(&path);
    let r = s.get(&format!("/v1/textures/{tid}")).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let m = r.json();
    assert_eq!(stored_part(&m), manifest_json(&index));
    assert_eq!(
        (m["id"].as_str(), m["name"].as_str(), m["state"].as_str()),
        (Some(tid.as_str()), Some("e2e"), Some("ready"))
    );
    assert_eq!(
        m["archive_bytes"].as_u64(),
        Some(std::fs::metadata(&path).unwrap().len())
    );
    assert_eq!(
        (
            &m["width"],
            &m["height"],
            &m["tile_size"],
            &m["border"],
            &m["bits"]
        ),
        (&json!(96), &json!(64), &json!(32), &json!(1), &json!(8))
    );
    let levels: Vec<[u64; 6]> = m["levels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| ["level", "width", "height", "tiles_x", "tiles_y", "zoom"].map(|k| l[k].as_u64().unwrap()))
        .collect();
    assert_eq!(
        levels,
        vec![
            [0, 96, 64, 3, 2, 7],
            [1, 48, 32, 2, 1, 6],
            [2, 24, 16, 1, 1, 5],
            [3, 12, 8, 1, 1, 4],
            [4, 6, 4, 1, 1, 3],
            [5, 3, 2, 1, 1, 2],
            [6, 2, 1, 1, 1, 1],
            [7, 1, 1, 1, 1, 0],
        ]
    );
    let planes: Vec<(&str, &str)> = m["planes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["name"].as_str().unwrap(), p["group"].as_str().unwrap()))
        .collect();
    assert_eq!(
        planes,
        vec![
            ("color_r", "color"),
            ("color_g", "color"),
            ("color_b", "color"),
            ("k0", "coef"),
            ("k1", "coef"),
            ("k2", "coef"),
            ("k3", "coef"),
            ("k4", "coef"),
            ("k5", "coef"),
            ("residual", "residual"),
            // the capture's normals, stored by default (docs/FORMAT.md §3)
            ("nx", "normal"),
            ("ny", "normal"),
            ("conf", "normal"),
        ]
    );
    // Per-plane scale/bias: the quantisation the archive's tiles decode with.
    let quant = index.quant_params();
    for (j, p) in m["planes"].as_array().unwrap()[3..9].iter().enumerate() {
        let as_f32 = |v: &Value| v.as_f64().map(|v| v as f32);
        assert_eq!(as_f32(&p["scale"]), Some(quant.coef[j].scale), "k{j}");
        assert_eq!(as_f32(&p["bias"]), Some(quant.coef[j].bias), "k{j}");
        assert!(quant.coef[j].scale > 0.0);
    }
    for p in &m["planes"].as_array().unwrap()[..3] {
        let scale = p["scale"].as_f64().map(|v| v as f32);
        assert_eq!((scale, p["bias"].as_f64()), (Some(1.0 / 255.0), Some(0.0)));
    }
    assert_eq!(m["formula"], FORMULA);
    assert_eq!(m["coefficient_order"], json!(TERM_NAMES));
    let lights = m["lights"].as_array().unwrap();
    assert_eq!(lights.len(), LIGHTS);
    for (got, want) in lights.iter().zip(common::lights(LIGHTS)) {
        for (axis, w) in ["x", "y", "z"].iter().zip(want) {
            assert!(
                (got[axis].as_f64().unwrap() - w).abs() < 1e-9,
                "{got} vs {want:?}"
            );
        }
    }
    let fit = &m["fit"];
    assert_eq!(
        (
            &fit["width"],
            &fit["height"],
            &fit["color_mode"],
            &fit["value_space"]
        ),
        (&json!(96), &json!(64), &json!("fit"), &json!("encoded"))
    );
    assert_eq!(
        (&fit["conditioning"]["lights"], &fit["conditioning"]["rank"]),
        (&json!(LIGHTS), &json!(6))
    );
    assert_eq!(fit["training_rmse_per_light"].as_array().unwrap().len(), LIGHTS);
    // The capture is a colour times a biquadratic rounded to 8 bits: the fit
    // reproduces it to within the rounding.
    let rmse = fit["training_rmse"].as_f64().unwrap();
    assert!(rmse < 1.0, "training RMSE {rmse} (8-bit units)");

    // Tiles: the stored payload, byte for byte, with immutable caching.
    for l in &index.manifest.levels {
        for ty in 0..l.tiles_y {
            for tx in 0..l.tiles_x {
                let uri = format!("/v1/textures/{tid}/tiles/{}/{tx}/{ty}", l.level);
                let r = s.get(&uri).await;
                assert_eq!(r.status, StatusCode::OK, "{uri}: {}", r.text());
                let stored = archive::read_tile(&index, &file, l.level, tx, ty).unwrap();
                assert_eq!(&r.body[..], &stored[..], "{uri}");
                assert_eq!(r.headers[header::ETAG], etag_of(&stored).as_str());
                assert_eq!(r.headers[header::CACHE_CONTROL], IMMUTABLE);
                assert_eq!(r.headers[header::CONTENT_TYPE], "application/octet-stream");
            }
        }
    }
    let tile_uri = format!("/v1/textures/{tid}/tiles/0/2/1");
    let full = s.get(&tile_uri).await;
    let etag = full.headers[header::ETAG].to_str().unwrap().to_string();
    let r = s
        .call(
            Request::get(&tile_uri)
                .header(header::IF_NONE_MATCH, &etag)
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!((r.status, r.body.len()), (StatusCode::NOT_MODIFIED, 0));
    assert_eq!(r.headers[header::ETAG], etag.as_str());
    assert_eq!(r.headers[header::CACHE_CONTROL], IMMUTABLE);
    let r = s
        .call(
            Request::get(&tile_uri)
                .header(header::IF_NONE_MATCH, "\"something-else\"")
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!((r.status, r.body.len()), (StatusCode::OK, full.body.len()));

    // Plane subsets hold exactly the groups asked for, with the stored values.
    let texels = index.manifest.max_tile_texels();
    let all = decode_tile_groups(&full.body, texels, GroupSet::ALL, true).unwrap();
    for (planes, color, coef) in [
        ("color", true, false),
        ("coef", false, true),
        ("color,coef", true, true),
        ("coef%2Ccolor", true, true),
    ] {
        let r = s.get(&format!("{tile_uri}?planes={planes}")).await;
        assert_eq!(r.status, StatusCode::OK, "{planes}: {}", r.text());
        assert!(r.body.len() < full.body.len(), "{planes}");
        assert_eq!(r.headers[header::ETAG], etag_of(&r.body).as_str());
        assert_eq!(r.headers[header::CACHE_CONTROL], IMMUTABLE);
        let sub = decode_tile_groups(&r.body, texels, GroupSet::ALL, false).unwrap();
        assert_eq!(
            (sub.color.is_some(), sub.coef.is_some(), sub.residual.is_some()),
            (color, coef, false),
            "{planes}"
        );
        assert_eq!((sub.width, sub.height), (all.width, all.height));
        if color {
            assert_eq!(sub.color, all.color, "{planes}");
        }
        if coef {
            assert_eq!(sub.coef, all.coef, "{planes}");
        }
    }

    // Relit images equal the CPU evaluator's, byte for byte.
    let region = |x, y, w, h| Some(Region { x, y, w, h });
    let cases: Vec<(&str, Expect, (u32, u32))> = vec![
        ("light=0,0,1", Expect::default(), (96, 64)),
        (
            "light=0.5,0.3,0.8&level=1",
            Expect {
                level: Some(1),
                light: "0.5,0.3,0.8",
                ..Expect::default()
            },
            (48, 32),
        ),
        (
            // Exactly level 1's size: no resampling.
            "light=0,0,1&width=48",
            Expect {
                width: Some(48),
                ..Expect::default()
            },
            (48, 32),
        ),
        (
            // Level 1 (the coarsest with ≥ 40×27), area-resampled to 40×27.
            "light=0.2,-0.4,0.89&width=40",
            Expect {
                width: Some(40),
                light: "0.2,-0.4,0.89",
                ..Expect::default()
            },
            (40, 27),
        ),
        (
            "light=0,0,1&width=20&height=30",
            Expect {
                width: Some(20),
                height: Some(30),
                ..Expect::default()
            },
            (20, 30),
        ),
        (
            "light=135:30&region=20,10,50,40",
            Expect {
                region: region(20, 10, 50, 40),
                light: "135:30",
                ..Expect::default()
            },
            (50, 40),
        ),
        (
            // Level 1 of an odd region: floor of the start, ceiling of the end.
            "light=-0.3,0.2,0.9&region=21,11,49,39&level=1",
            Expect {
                region: region(21, 11, 49, 39),
                level: Some(1),
                light: "-0.3,0.2,0.9",
                ..Expect::default()
            },
            (25, 20),
        ),
        (
            "light=-0.3%2C0.2%2C0.9&k=1.5",
            Expect {
                light: "-0.3,0.2,0.9",
                k: 1.5,
                ..Expect::default()
            },
            (96, 64),
        ),
        (
            "light=-60%3A45&region=64,32,32,32&width=16",
            Expect {
                region: region(64, 32, 32, 32),
                width: Some(16),
                light: "-60:45",
                ..Expect::default()
            },
            (16, 16),
        ),
    ];
    let space = index.manifest.value_space;
    for (query, expect, size) in &cases {
        let uri = format!("/v1/textures/{tid}/relight?{query}");
        let r = s.get(&uri).await;
        assert_eq!(r.status, StatusCode::OK, "{query}: {}", r.text());
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
        assert_eq!(r.headers[header::ETAG], etag_of(&r.body).as_str());
        let (want, level) = evaluate(&index, &file, expect);
        assert_eq!((want.width, want.height), *size, "{query}");
        assert_eq!(r.headers["x-relume-level"], level.to_string().as_str(), "{query}");
        let l = served_light(expect.light);
        assert_eq!(
            r.headers["x-relume-light"],
            format!("{},{},{}", l.x, l.y, l.z).as_str()
        );
        let (w, h, rgb) = png_rgb(&r.body);
        assert_eq!((w, h), *size, "{query}");
        let want = image_out::to_u8(&want, space);
        let differ = rgb.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "{query}: {differ} of {} samples differ", want.len());
    }
    // Area resampling at many ratios (down and up, odd sizes), any level.
    for width in [1, 7, 13, 29, 33, 57, 71, 95, 97, 150] {
        for height in [None, Some(5), Some(41), Some(64), Some(100)] {
            let e = Expect {
                width: Some(width),
                height,
                light: "0.2,-0.4,0.89",
                ..Expect::default()
            };
            let mut query = format!("light={}&width={width}", e.light);
            if let Some(h) = height {
                query += &format!("&height={h}");
            }
            let r = s.get(&format!("/v1/textures/{tid}/relight?{query}")).await;
            assert_eq!(r.status, StatusCode::OK, "{query}: {}", r.text());
            let (want, level) = evaluate(&index, &file, &e);
            assert_eq!(r.headers["x-relume-level"], level.to_string().as_str(), "{query}");
            let (w, h, rgb) = png_rgb(&r.body);
            assert_eq!((w, h), (want.width, want.height), "{query}");
            let want = image_out::to_u8(&want, space);
            let differ = rgb.iter().zip(&want).filter(|(a, b)| a != b).count();
            assert_eq!(differ, 0, "{query}: {differ} of {} samples differ", want.len());
        }
    }
    // A tall, narrow region asked for by width alone: the implied height
    // (round(2 · 64 / 3) = 43) counts too, so level 1 (2×32) is not enough.
    let r = s
        .get(&format!(
            "/v1/textures/{tid}/relight?light=0,0,1&region=0,0,3,64&width=2"
        ))
        .await;
    assert_eq!(r.headers["x-relume-level"], "0");
    let pick = LevelPick {
        level: 0,
        region: Region {
            x: 0,
            y: 0,
            w: 3,
            h: 64,
        },
    };
    let relit = pipeline::relight_archive(&index, &file, pick, &served_light("0,0,1"), 1.0).unwrap();
    let want = pipeline::resample(&relit, 2, 43);
    assert!(png_rgb(&r.body) == (2, 43, image_out::to_u8(&want, space)));
    // JPEG: the same encoder on the same pixels gives the same bytes.
    let (want, _) = evaluate(&index, &file, &Expect::default());
    let r = s
        .get(&format!(
            "/v1/textures/{tid}/relight?light=0,0,1&format=jpeg&quality=90"
        ))
        .await;
    assert_eq!(r.headers[header::CONTENT_TYPE], "image/jpeg");
    let jpeg = image_out::encode(&want, space, OutputFormat::Jpeg { quality: 90 }).unwrap();
    assert!(
        r.body[..] == jpeg[..],
        "the relit JPEG differs from the evaluator's"
    );

    // Relit responses: strong ETag, 304 on If-None-Match.
    let uri = format!("/v1/textures/{tid}/relight?light=0,0,1");
    let first = s.get(&uri).await;
    let etag = first.headers[header::ETAG].to_str().unwrap().to_string();
    assert_eq!(first.headers[header::CACHE_CONTROL], IMMUTABLE);
    let r = s
        .call(
            Request::get(&uri)
                .header(header::IF_NONE_MATCH, &etag)
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!((r.status, r.body.len()), (StatusCode::NOT_MODIFIED, 0));
    assert_eq!(r.headers[header::ETAG], etag.as_str());
    // Another light is another image.
    let other = s.get(&format!("/v1/textures/{tid}/relight?light=0.3,0,1")).await;
    assert_ne!(other.headers[header::ETAG], etag.as_str());

    // Relit tiles: the evaluator on the tile's core (full and partial tiles).
    for (level, tx, ty, core) in [
        (
            0,
            1,
            1,
            Region {
                x: 32,
                y: 32,
                w: 32,
                h: 32,
            },
        ),
        (
            1,
            1,
            0,
            Region {
                x: 32,
                y: 0,
                w: 16,
                h: 32,
            },
        ),
        (
            7,
            0,
            0,
            Region {
                x: 0,
                y: 0,
                w: 1,
                h: 1,
            },
        ),
    ] {
        let light = "-0.3,0.2,0.9";
        let pick = LevelPick { level, region: core };
        let want = pipeline::relight_archive(&index, &file, pick, &served_light(light), 1.0).unwrap();
        let base = format!("/v1/textures/{tid}/tiles/{level}/{tx}/{ty}");
        let r = s.get(&format!("{base}/relit.png?light={light}")).await;
        assert_eq!(r.status, StatusCode::OK, "{base}: {}", r.text());
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
        assert_eq!(r.headers[header::CACHE_CONTROL], IMMUTABLE);
        assert_eq!(r.headers[header::ETAG], etag_of(&r.body).as_str());
        let (w, h, rgb) = png_rgb(&r.body);
        assert_eq!((w, h), (core.w, core.h), "{base}");
        assert!(
            rgb == image_out::to_u8(&want, space),
            "{base}: relit tile differs"
        );
        let r = s.get(&format!("{base}/relit.jpg?light={light}")).await;
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/jpeg");
        let jpeg = image_out::encode(&want, space, OutputFormat::Jpeg { quality: 90 }).unwrap();
        assert!(r.body[..] == jpeg[..], "{base}: relit JPEG differs");
        let etag = r.headers[header::ETAG].to_str().unwrap().to_string();
        let again = s
            .call(
                Request::get(format!("{base}/relit.jpg?light={light}"))
                    .header(header::IF_NONE_MATCH, &etag)
                    .body(Body::empty())
                    .unwrap(),
            )
            .await;
        assert_eq!(again.status, StatusCode::NOT_MODIFIED);
    }

    // Bad values that need the texture to be judged.
    for (uri, status, code) in [
        ("relight?light=abc", StatusCode::BAD_REQUEST, "bad_light"),
        ("relight?light=0,0,0", StatusCode::BAD_REQUEST, "bad_light"),
        ("relight?light=1,2", StatusCode::BAD_REQUEST, "bad_light"),
        (
            "relight?light=0,0,1&region=90,0,10,10",
            StatusCode::BAD_REQUEST,
            "bad_region",
        ),
        (
            "relight?light=0,0,1&region=0,64,1,1",
            StatusCode::BAD_REQUEST,
            "bad_region",
        ),
        (
            "relight?light=0,0,1&region=5,5,0,5",
            StatusCode::BAD_REQUEST,
            "bad_region",
        ),
        (
            "relight?light=0,0,1&level=8",
            StatusCode::BAD_REQUEST,
            "bad_level",
        ),
        (
            "relight?light=0,0,1&level=99999999999",
            StatusCode::BAD_REQUEST,
            "bad_level",
        ),
        ("tiles/8/0/0", StatusCode::BAD_REQUEST, "bad_level"),
        (
            "tiles/8/0/0/relit.png?light=0,0,1",
            StatusCode::BAD_REQUEST,
            "bad_level",
        ),
        ("tiles/0/3/0", StatusCode::NOT_FOUND, "no_such_tile"),
        ("tiles/0/0/2", StatusCode::NOT_FOUND, "no_such_tile"),
        (
            "tiles/1/0/1/relit.png?light=0,0,1",
            StatusCode::NOT_FOUND,
            "no_such_tile",
        ),
        (
            "tiles/0/0/0/relit.gif?light=0,0,1",
            StatusCode::NOT_FOUND,
            "not_found",
        ),
        (
            "tiles/0/0/0/relit.png",
            StatusCode::BAD_REQUEST,
            "missing_parameter",
        ),
        (
            "tiles/0/0/0/relit.png?light=0,0,-0",
            StatusCode::BAD_REQUEST,
            "bad_light",
        ),
        (
            "tiles/0/0/0?planes=residual,alpha",
            StatusCode::BAD_REQUEST,
            "bad_planes",
        ),
    ] {
        let r = s.get(&format!("/v1/textures/{tid}/{uri}")).await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (status, code),
            "{uri}: {}",
            r.text()
        );
    }

    // Delete: rows, archive and cached responses are gone.
    let r = s
        .call(
            Request::delete(format!("/v1/textures/{tid}"))
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert!(!path.exists());
    for uri in ["", "/tiles/0/0/0", "/relight?light=0,0,1"] {
        let r = s.get(&format!("/v1/textures/{tid}{uri}")).await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (StatusCode::NOT_FOUND, "not_found"),
            "{uri}"
        );
    }
    s.stop().await;
}

/// Uploads the body and returns (status, code).
async fn refusal(s: &TestServer, body: Vec<u8>) -> (StatusCode, String) {
    let r = s.upload("", body).await;
    (r.status, r.code())
}

#[tokio::test]
async fn bad_captures_are_refused_at_upload_with_their_codes() {
    let s = TestServer::start(|c| c.no_worker = true).await;
    let files = capture_files(8, 8, 6);
    let with_lp = |lp: &str| {
        let mut f = files.clone();
        f.last_mut().unwrap().1 = lp.as_bytes().to_vec();
        zip_of(&f)
    };
    let lp = String::from_utf8(files.last().unwrap().1.clone()).unwrap();
    let unprocessable = StatusCode::UNPROCESSABLE_ENTITY;

    assert_eq!(
        refusal(&s, b"these bytes are not an archive".to_vec()).await,
        (unprocessable, "unknown_archive_format".into())
    );
    let zip = zip_of(&files);
    let truncated = zip[..zip.len() / 2].to_vec();
    assert_eq!(
        refusal(&s, truncated).await,
        (unprocessable, "corrupt_archive".into())
    );
    // .lp: a count that is not the number of lines, a vector that is not numbers.
    assert_eq!(
        refusal(&s, with_lp(&lp.replacen("6\n", "7\n", 1))).await,
        (unprocessable, "lp_count_mismatch".into())
    );
    let with_line = |n: usize, line: &str| {
        let lines: Vec<&str> = lp
            .lines()
            .enumerate()
            .map(|(i, l)| if i == n { line } else { l })
            .collect();
        with_lp(&(lines.join("\n") + "\n"))
    };
    assert_eq!(
        refusal(&s, with_line(2, "img_01.png left up 0.5")).await,
        (unprocessable, "bad_lp".into())
    );
    assert_eq!(
        refusal(&s, with_line(2, "img_01.png 0.5 0.5")).await,
        (unprocessable, "bad_lp".into())
    );
    assert_eq!(
        refusal(&s, with_line(0, "six")).await,
        (unprocessable, "bad_lp".into())
    );
    assert_eq!(
        refusal(&s, with_line(4, "img_03.png 0 0 0")).await,
        (unprocessable, "zero_light".into())
    );
    assert_eq!(
        refusal(&s, with_line(4, "img_99.png 0 0 1")).await,
        (unprocessable, "missing_image".into())
    );
    // An archive entry that climbs out of the capture.
    let mut escaping = files.clone();
    escaping.push(("../x.png".into(), files[0].1.clone()));
    assert_eq!(
        refusal(&s, zip_of(&escaping)).await,
        (unprocessable, "unsafe_path".into())
    );
    let mut absolute = files.clone();
    absolute[0].0 = "/tmp/img_00.png".into();
    assert_eq!(
        refusal(&s, zip_of(&absolute)).await,
        (unprocessable, "unsafe_path".into())
    );
    // Nothing was kept.
    assert_eq!(
        s.get("/v1/textures").await.json()["textures"],
        json!([]),
        "refused uploads left a texture"
    );
    assert!(std::fs::read_dir(s.dir.path().join("tmp")).map_or(true, |d| d.count() == 0));
    s.stop().await;

    // Limits on what a capture may hold (checked from the headers, before any fit).
    let too_large = StatusCode::PAYLOAD_TOO_LARGE;
    type Tweak = fn(&mut relume::http::ServeConfig);
    let cases: [(Tweak, &str); 4] = [
        (|c| c.limits.pixels_per_image = 63, "too_many_pixels"),
        (|c| c.limits.total_pixels = 6 * 64 - 1, "too_many_pixels"),
        (|c| c.limits.images = 5, "too_many_images"),
        (|c| c.limits.archive_entries = 6, "too_many_entries"),
    ];
    for (tweak, code) in cases {
        let s = TestServer::start(|c| {
            c.no_worker = true;
            tweak(c);
        })
        .await;
        assert_eq!(
            refusal(&s, zip_of(&files)).await,
            (too_large, code.to_string()),
            "{code}"
        );
        // The same files as a form get the same answer.
        let (ctype, body) = common::multipart(&files);
        let r = s
            .call(
                Request::post("/v1/textures")
                    .header(header::CONTENT_TYPE, ctype)
                    .body(Body::from(body))
                    .unwrap(),
            )
            .await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (too_large, code),
            "form: {}",
            r.text()
        );
        s.stop().await;
    }
    // At the limits exactly, the same capture is accepted.
    let s = TestServer::start(|c| {
        c.no_worker = true;
        c.limits.pixels_per_image = 64;
        c.limits.total_pixels = 6 * 64;
        c.limits.images = 6;
        c.limits.archive_entries = 7;
    })
    .await;
    assert_eq!(s.upload("", zip_of(&files)).await.status, StatusCode::ACCEPTED);
    s.stop().await;
}

#[tokio::test]
async fn a_texture_is_not_ready_until_its_job_has_run() {
    // The job waits in the queue (no worker here): every read of the texture is 409.
    let s = TestServer::start(|c| c.no_worker = true).await;
    let ids = s
        .upload("?tile=32", zip_of(&capture_files(40, 24, 6)))
        .await
        .json();
    let tid = ids["texture_id"].as_str().unwrap().to_string();
    for uri in [
        "",
        "/tiles/0/0/0",
        "/tiles/0/0/0/relit.png?light=0,0,1",
        "/relight?light=0,0,1",
    ] {
        let r = s.get(&format!("/v1/textures/{tid}{uri}")).await;
        assert_eq!(
            (r.status, r.code().as_str()),
            (StatusCode::CONFLICT, "not_ready"),
            "{uri}"
        );
        assert!(
            r.json()["error"]["message"].as_str().unwrap().contains("queued"),
            "{}",
            r.text()
        );
    }
    let dir = s.stop().await;
    // A worker on the same data fits it; the same reads then succeed.
    let s = TestServer::start_in(dir, |_| {}).await;
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let m = s.get(&format!("/v1/textures/{tid}")).await.json();
    assert_eq!(
        (&m["width"], &m["height"], &m["tile_size"]),
        (&json!(40), &json!(24), &json!(32))
    );
    for uri in [
        "/tiles/0/0/0",
        "/tiles/0/1/0/relit.png?light=0,0,1",
        "/relight?light=0,0,1",
    ] {
        assert_eq!(
            s.get(&format!("/v1/textures/{tid}{uri}")).await.status,
            StatusCode::OK,
            "{uri}"
        );
    }
    s.stop().await;
}

#[tokio::test]
async fn end_to_end_over_a_real_socket() {
    // A synthetic bumps capture with an ambient photo, as `relume synth` writes it.
    let work = tempfile::tempdir().unwrap();
    let capture = work.path().join("bumps.zip");
    relume::synth::write_capture(
        &relume::synth::SynthOptions {
            scene: relume::synth::Scene::Bumps,
            size: 64,
            lights: Some(16),
            held: 0,
            ambient: true,
            seed: 3,
            format: relume::synth::ImageFormat::Png8,
        },
        &capture,
    )
    .unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut c = common::config(dir.path());
    c.token = Some("t0ken".into());
    let server = relume::http::Server::start(c).await.unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let running = tokio::spawn(server.run(listener, async {
        let _ = stop_rx.await;
    }));
    let client = reqwest::Client::new();
    let body = std::fs::read(&capture).unwrap();

    let up = client
        .post(format!("{base}/v1/textures?name=bumps&tile=32"))
        .body(body.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(up.status(), 401);
    let up = client
        .post(format!("{base}/v1/textures?name=bumps&tile=32"))
        .bearer_auth("t0ken")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(up.status(), 202);
    let ids: Value = up.json().await.unwrap();
    let (tid, job) = (
        ids["texture_id"].as_str().unwrap(),
        ids["job_id"].as_str().unwrap(),
    );

    // The event stream, read as it arrives, ends with the job.
    let sse = client
        .get(format!("{base}/v1/jobs/{job}/events"))
        .send()
        .await
        .unwrap();
    assert_eq!(sse.headers()["content-type"], "text/event-stream");
    let events = job_events(&sse.text().await.unwrap());
    check_events(&events, job, tid);

    let m: Value = client
        .get(format!("{base}/v1/textures/{tid}"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(
        (&m["width"], &m["height"], &m["levels"].as_array().unwrap().len()),
        (&json!(64), &json!(64), &7)
    );
    assert_eq!(
        (&m["fit"]["color_mode"], &m["lights"].as_array().unwrap().len()),
        (&json!("ambient"), &16)
    );
    let path = archive_file(dir.path(), tid);
    let (index, file) = open_archive(&path);
    assert_eq!(stored_part(&m), manifest_json(&index));

    // Relight with the light written plainly and URL-encoded.
    let (want, level) = evaluate(
        &index,
        &file,
        &Expect {
            width: Some(32),
            light: "-0.3,0.2,0.9",
            ..Expect::default()
        },
    );
    assert_eq!(level, 1);
    let want = image_out::to_u8(&want, index.manifest.value_space);
    let mut etags = Vec::new();
    for light in ["-0.3,0.2,0.9", "-0.3%2C0.2%2C0.9"] {
        let r = client
            .get(format!("{base}/v1/textures/{tid}/relight?light={light}&width=32"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{light}");
        assert_eq!(r.headers()["x-relume-level"], "1");
        etags.push(r.headers()["etag"].to_str().unwrap().to_string());
        let (w, h, rgb) = png_rgb(&r.bytes().await.unwrap());
        assert_eq!((w, h), (32, 32));
        assert!(rgb == want, "{light}: relit image differs from the evaluator's");
    }
    assert_eq!(etags[0], etags[1]);
    let r = client
        .get(format!(
            "{base}/v1/textures/{tid}/relight?light=-0.3,0.2,0.9&width=32"
        ))
        .header("if-none-match", &etags[0])
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 304);

    // A tile and its revalidation.
    let uri = format!("{base}/v1/textures/{tid}/tiles/0/1/0");
    let r = client.get(&uri).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["cache-control"], IMMUTABLE);
    let etag = r.headers()["etag"].to_str().unwrap().to_string();
    let bytes = r.bytes().await.unwrap();
    assert_eq!(
        &bytes[..],
        &archive::read_tile(&index, &file, 0, 1, 0).unwrap()[..]
    );
    let r = client
        .get(&uri)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 304);
    assert_eq!(r.headers()["etag"], etag.as_str());

    stop_tx.send(()).unwrap();
    running.await.unwrap().unwrap();
}

/// A highlight-RTI capture (photos with a glossy sphere, no `.lp`) goes
/// through upload and the fit; `GET …/lights.lp` gives the lights found, one
/// per kept photo, within the detector's bounds of the truth (0.5° mean,
/// 1.5° max, as in `tests/sphere_lights.rs`), and the manifest reports the
/// detection. A capture with its own `.lp` has none to give: 404.
#[tokio::test]
async fn sphere_capture_uploads_and_serves_its_found_lights() {
    use relume::capture::sphere::angle_deg;
    use relume::synth::{write_capture_with, ImageFormat, Scene, SphereCapture, SynthOptions, SynthSphere};
    let dir = tempfile::tempdir().unwrap();
    let size = 256;
    let opts = SynthOptions {
        scene: Scene::Slippery,
        size,
        lights: None,
        held: 0,
        ambient: false,
        seed: 5,
        format: ImageFormat::Png8,
    };
    let extra = SphereCapture {
        spheres: vec![SynthSphere::default_for(size)],
        lp: false,
    };
    let path = dir.path().join("highlight rti.zip");
    let written = write_capture_with(&opts, &extra, &path).unwrap();
    let s = TestServer::start(|_| {}).await;
    let ids = s.upload("?tile=64", std::fs::read(&path).unwrap()).await.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let tid = ids["texture_id"].as_str().unwrap();
    let r = s.get(&format!("/v1/textures/{tid}/lights.lp")).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let text = r.text();
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let count: usize = lines.next().unwrap().trim().parse().unwrap();
    assert_eq!(count, written.train_lights.len(), "{text}");
    let mut errs = Vec::new();
    for line in lines {
        let parts: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(parts.len(), 4, "{line}");
        let i: usize = parts[0]
            .trim_start_matches("light_")
            .trim_end_matches(".png")
            .parse()
            .unwrap();
        let l: Vec<f64> = parts[1..].iter().map(|v| v.parse().unwrap()).collect();
        let t = written.train_lights[i];
        errs.push(angle_deg([l[0], l[1], l[2]], [t.x, t.y, t.z]));
    }
    assert_eq!(errs.len(), count);
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let max = errs.iter().copied().fold(0.0, f64::max);
    assert!(mean < 0.5 && max < 1.5, "mean {mean} max {max}");
    let m = s.get(&format!("/v1/textures/{tid}")).await.json();
    assert!(m["fit"]["light_detection"]["lp"].is_string(), "{m}");

    let ids = s
        .upload("?tile=32", zip_of(&capture_files(40, 24, 6)))
        .await
        .json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let r = s
        .get(&format!(
            "/v1/textures/{}/lights.lp",
            ids["texture_id"].as_str().unwrap()
        ))
        .await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::NOT_FOUND, "not_found")
    );
    s.stop().await;
}
