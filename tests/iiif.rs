//! IIIF Image API 3.0 and the Presentation manifest (issue 14) over a fitted
//! 100×70 texture in 32-texel tiles (levels 100×70, 50×35, 25×18, 13×9, 7×5,
//! 4×3, 2×2, 1×1): info.json field by field, every parameter form, canonical
//! forms, error statuses, tiles as OpenSeadragon asks for them equal to
//! `/relight` pixel for pixel, gray as the documented luma, rotations and
//! mirroring as exact permutations, and the manifest's required fields.

mod common;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use common::{capture_files, zip_of, Reply, TestServer};
use serde_json::{json, Value};

const W: u32 = 100;
const H: u32 = 70;
const TILE: u32 = 32;
const HOST: &str = "relume.test:8080";

async fn fitted(s: &TestServer) -> String {
    let up = s
        .upload(&format!("?tile={TILE}"), zip_of(&capture_files(W, H, 12)))
        .await;
    assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    ids["texture_id"].as_str().unwrap().to_string()
}

async fn get_with(s: &TestServer, uri: &str, headers: &[(&str, &str)]) -> Reply {
    let mut req = Request::get(uri).header(header::HOST, HOST);
    for (name, value) in headers {
        req = req.header(*name, *value);
    }
    s.call(req.body(Body::empty()).unwrap()).await
}

async fn get(s: &TestServer, uri: &str) -> Reply {
    get_with(s, uri, &[]).await
}

/// The decoded RGB samples and size of an image answer (asserting 200).
fn pixels(r: &Reply, what: &str) -> (Vec<u8>, u32, u32) {
    assert_eq!(r.status, StatusCode::OK, "{what}: {}", r.text());
    let img = image::load_from_memory(&r.body)
        .unwrap_or_else(|e| panic!("{what}: {e}"))
        .to_rgb8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w, h)
}

fn level_size(level: u32) -> (u32, u32) {
    (W.div_ceil(1 << level).max(1), H.div_ceil(1 << level).max(1))
}

#[tokio::test]
async fn info_json_field_by_field() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let r = get(&s, &format!("/iiif/3/{tid}/info.json")).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/json");
    assert_eq!(r.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN], "*");
    assert_eq!(
        r.headers[header::VARY],
        "Accept, Host, X-Forwarded-Host, X-Forwarded-Proto"
    );
    let links: Vec<&str> = r
        .headers
        .get_all(header::LINK)
        .iter()
        .map(|v| v.to_str().unwrap())
        .collect();
    assert_eq!(
        links,
        vec![
            "<http://iiif.io/api/image/3/level2.json>;rel=\"profile\"",
            "<http://iiif.io/api/image/3/context.json>;rel=\"http://www.w3.org/ns/json-ld#context\";\
             type=\"application/ld+json\"",
        ]
    );
    let info = r.json();
    assert_eq!(info["@context"], "http://iiif.io/api/image/3/context.json");
    assert_eq!(info["id"], format!("http://{HOST}/iiif/3/{tid}"));
    assert_eq!(info["type"], "ImageService3");
    assert_eq!(info["protocol"], "http://iiif.io/api/image");
    assert_eq!(info["profile"], "level2");
    assert_eq!(
        (info["width"].as_u64(), info["height"].as_u64()),
        (Some(100), Some(70))
    );
    // the default output limit: 4096² pixels; sides bounded by WebP's 16383
    assert_eq!(info["maxArea"], 4096 * 4096);
    assert_eq!(info["maxWidth"], 16383);
    assert_eq!(info["maxHeight"], 16383);
    assert_eq!(
        info["tiles"],
        json!([{"width": 32, "height": 32, "scaleFactors": [1, 2, 4, 8, 16, 32, 64, 128]}])
    );
    let sizes: Vec<(u32, u32)> = (0..8).rev().map(level_size).collect();
    let listed: Vec<(u32, u32)> = info["sizes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["width"].as_u64().unwrap() as u32,
                s["height"].as_u64().unwrap() as u32,
            )
        })
        .collect();
    assert_eq!(listed, sizes);
    assert_eq!(listed[0], (1, 1));
    assert_eq!(listed[7], (100, 70));
    assert_eq!(info["extraFormats"], json!(["webp"]));
    assert_eq!(info["preferredFormats"], json!(["png"]));
    assert_eq!(info["extraQualities"], json!(["color", "gray"]));
    assert_eq!(info["extraFeatures"], json!(["mirroring", "sizeUpscaling"]));
    let service = &info["service"][0];
    assert_eq!(service["light"], json!([0.0, 0.0, 1.0]));
    assert_eq!(service["k"], 1.0);
    assert_eq!(service["texture"], tid.as_str());

    // JSON-LD on request
    let ld = get_with(
        &s,
        &format!("/iiif/3/{tid}/info.json"),
        &[(
            "accept",
            "application/ld+json;profile=\"http://iiif.io/api/image/3/context.json\"",
        )],
    )
    .await;
    assert_eq!(
        ld.headers[header::CONTENT_TYPE],
        "application/ld+json;profile=\"http://iiif.io/api/image/3/context.json\""
    );
    assert_eq!(ld.json(), info);
    // JSON-LD carries its context in the body only
    assert_eq!(ld.headers.get_all(header::LINK).iter().count(), 1);

    // a light in the identifier, ';' or '%3B', behind a TLS proxy
    for ident in [
        format!("{tid};light=135:30;k=1.25"),
        format!("{tid}%3Blight=135:30%3Bk=1.25"),
    ] {
        let r = get_with(
            &s,
            &format!("/iiif/3/{ident}/info.json"),
            &[
                ("x-forwarded-proto", "https"),
                ("x-forwarded-host", "images.example.org"),
            ],
        )
        .await;
        let info = r.json();
        assert_eq!(
            info["id"],
            format!("https://images.example.org/iiif/3/{tid};light=135:30;k=1.25")
        );
        let l = relume::model::LightDir::parse("135:30").unwrap();
        let light: Vec<f64> = info["service"][0]["light"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(light, vec![l.x, l.y, l.z]);
        assert_eq!(info["service"][0]["k"], 1.25);
    }

    // the base URI redirects to info.json
    let r = get(&s, &format!("/iiif/3/{tid};light=1,0,1")).await;
    assert_eq!(r.status, StatusCode::SEE_OTHER);
    assert_eq!(
        r.headers[header::LOCATION],
        format!("http://{HOST}/iiif/3/{tid};light=1,0,1/info.json")
    );
    s.stop().await;
}

/// The tile (n, m) of scale factor s as OpenSeadragon requests it: region
/// x = n·tw·s, w = min(tw·s, W − x), size ⌈w/s⌉ × ⌈h/s⌉.
fn osd_tile(n: u32, m: u32, level: u32) -> ((u32, u32, u32, u32), (u32, u32)) {
    let s = 1 << level;
    let (x, y) = (n * TILE * s, m * TILE * s);
    let (w, h) = ((TILE * s).min(W - x), (TILE * s).min(H - y));
    ((x, y, w, h), (w.div_ceil(s), h.div_ceil(s)))
}

#[tokio::test]
async fn tiles_as_openseadragon_asks_equal_relight_pixel_for_pixel() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let light = "0.4,-0.3,0.87";
    // level 0: a corner, an inner tile, the right edge (4 wide), the bottom-right
    // corner (4×6); level 1: its right column (18 wide) and bottom row (3 high)
    let tiles = [
        (0, 0, 0),
        (1, 1, 0),
        (3, 0, 0),
        (3, 2, 0),
        (0, 0, 1),
        (1, 0, 1),
        (1, 1, 1),
        (0, 1, 1),
    ];
    for (n, m, level) in tiles {
        let ((x, y, w, h), (sw, sh)) = osd_tile(n, m, level);
        let iiif = get(
            &s,
            &format!("/iiif/3/{tid};light={light}/{x},{y},{w},{h}/{sw},{sh}/0/default.png"),
        )
        .await;
        let relight = get(
            &s,
            &format!(
                "/v1/textures/{tid}/relight?light={light}&region={x},{y},{w},{h}&level={level}&format=png"
            ),
        )
        .await;
        let what = format!("tile {n},{m} of level {level}");
        let (a, aw, ah) = pixels(&iiif, &what);
        let (b, bw, bh) = pixels(&relight, &what);
        assert_eq!((aw, ah), (sw, sh), "{what}");
        assert_eq!((bw, bh), (sw, sh), "{what}");
        assert_eq!(a, b, "{what}");
        // the same response: same bytes, ETag and level
        assert_eq!(iiif.body, relight.body, "{what}");
        assert_eq!(
            iiif.headers[header::ETAG],
            relight.headers[header::ETAG],
            "{what}"
        );
        assert_eq!(
            iiif.headers["x-relume-level"],
            level.to_string().as_str(),
            "{what}"
        );
        assert_eq!(iiif.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN], "*");
    }
    // small levels: OpenSeadragon asks for the whole image at the level's size
    for level in [2, 3, 7] {
        let (lw, lh) = level_size(level);
        let iiif = get(&s, &format!("/iiif/3/{tid}/full/{lw},{lh}/0/default.png")).await;
        let relight = get(
            &s,
            &format!("/v1/textures/{tid}/relight?light=0,0,1&level={level}&format=png"),
        )
        .await;
        assert_eq!(pixels(&iiif, "full"), pixels(&relight, "full"), "level {level}");
    }
    // k in the identifier, and the full image at full size ("max")
    let iiif = get(
        &s,
        &format!("/iiif/3/{tid};light=150:25;k=1.5/full/max/0/default.png"),
    )
    .await;
    let relight = get(
        &s,
        &format!("/v1/textures/{tid}/relight?light=150:25&k=1.5&format=png"),
    )
    .await;
    assert_eq!(pixels(&iiif, "k"), pixels(&relight, "k"));
    // lossless WebP holds the same pixels; JPEG decodes at the asked size
    let webp = get(
        &s,
        &format!("/iiif/3/{tid};light={light}/32,32,32,32/max/0/default.webp"),
    )
    .await;
    assert_eq!(webp.headers[header::CONTENT_TYPE], "image/webp");
    let png = get(
        &s,
        &format!("/iiif/3/{tid};light={light}/32,32,32,32/max/0/default.png"),
    )
    .await;
    assert_eq!(pixels(&webp, "webp"), pixels(&png, "png"));
    let jpg = get(
        &s,
        &format!("/iiif/3/{tid};light={light}/32,32,32,32/16,16/0/default.jpg"),
    )
    .await;
    assert_eq!(jpg.headers[header::CONTENT_TYPE], "image/jpeg");
    let (_, jw, jh) = pixels(&jpg, "jpg");
    assert_eq!((jw, jh), (16, 16));
    // If-None-Match
    let etag = png.headers[header::ETAG].to_str().unwrap().to_string();
    let again = get_with(
        &s,
        &format!("/iiif/3/{tid};light={light}/32,32,32,32/max/0/default.png"),
        &[("if-none-match", &etag)],
    )
    .await;
    assert_eq!(again.status, StatusCode::NOT_MODIFIED);
    assert!(again.body.is_empty());
    s.stop().await;
}

/// A 65×33 texture: its level-0 corner tile (2, 1) is one texel, a region
/// every coarser level also holds in one texel. OpenSeadragon asks for it at
/// scale factor 1, so it is level 0's texel (the `/relight?width=1` rule, the
/// coarsest level with enough texels, would answer the 1×1 top level).
#[tokio::test]
async fn a_one_texel_corner_tile_is_its_own_levels_texel() {
    let s = TestServer::start(|_| {}).await;
    let up = s
        .upload(&format!("?tile={TILE}"), zip_of(&capture_files(65, 33, 12)))
        .await;
    assert_eq!(up.status, StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let tid = ids["texture_id"].as_str().unwrap();
    let light = "-0.6,0.5,0.62";
    let iiif = get(
        &s,
        &format!("/iiif/3/{tid};light={light}/64,32,1,1/1,1/0/default.png"),
    )
    .await;
    let level0 = get(
        &s,
        &format!("/v1/textures/{tid}/relight?light={light}&region=64,32,1,1&level=0&format=png"),
    )
    .await;
    assert_eq!(iiif.headers["x-relume-level"], "0");
    assert_eq!(pixels(&iiif, "corner"), pixels(&level0, "corner"));
    let top = get(
        &s,
        &format!("/v1/textures/{tid}/relight?light={light}&region=64,32,1,1&width=1&height=1&format=png"),
    )
    .await;
    assert_eq!(top.headers["x-relume-level"], "7");
    assert_ne!(
        pixels(&top, "top").0,
        pixels(&level0, "corner").0,
        "the two rules must differ here"
    );
    s.stop().await;
}

#[tokio::test]
async fn every_parameter_form_and_its_canonical_link() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let base = format!("http://{HOST}/iiif/3/{tid}");
    // (region, size, rotation) → (width, height, canonical)
    let cases = [
        ("full", "max", "0", (100, 70), "full/max/0/default.png"),
        ("full", "50,", "0", (50, 35), "full/50,35/0/default.png"),
        ("full", ",35", "0", (50, 35), "full/50,35/0/default.png"),
        ("full", "pct:50", "0", (50, 35), "full/50,35/0/default.png"),
        ("full", "60,20", "0", (60, 20), "full/60,20/0/default.png"),
        ("full", "!60,60", "0", (60, 42), "full/60,42/0/default.png"),
        ("full", "^200,", "0", (200, 140), "full/^200,140/0/default.png"),
        ("square", "max", "0", (70, 70), "15,0,70,70/max/0/default.png"),
        (
            "pct:10,10,50,50",
            "max",
            "0",
            (50, 35),
            "10,7,50,35/max/0/default.png",
        ),
        (
            "90,60,40,40",
            "max",
            "0",
            (10, 10),
            "90,60,10,10/max/0/default.png",
        ),
        ("0,0,100,70", "max", "360", (100, 70), "full/max/0/default.png"),
        ("0,0,40,30", "max", "90", (30, 40), "0,0,40,30/max/90/default.png"),
        (
            "0,0,40,30",
            "20,15",
            "!270",
            (15, 20),
            "0,0,40,30/20,15/!270/default.png",
        ),
    ];
    for (region, size, rotation, dims, canonical) in cases {
        let uri = format!("/iiif/3/{tid}/{region}/{size}/{rotation}/color.png");
        let r = get(&s, &uri).await;
        let (_, w, h) = pixels(&r, &uri);
        assert_eq!((w, h), dims, "{uri}");
        assert_eq!(
            r.headers[header::LINK],
            format!("<{base}/{canonical}>;rel=\"canonical\""),
            "{uri}"
        );
    }
    // a size that is no level's: /relight's width/height path (coarsest level with enough texels, resampled)
    let iiif = get(&s, &format!("/iiif/3/{tid}/10,5,60,40/45,30/0/default.png")).await;
    let relight = get(
        &s,
        &format!("/v1/textures/{tid}/relight?light=0,0,1&region=10,5,60,40&width=45&height=30&format=png"),
    )
    .await;
    assert_eq!(iiif.body, relight.body);
    assert_eq!(iiif.headers["x-relume-level"], "0");
    let iiif = get(&s, &format!("/iiif/3/{tid}/10,5,60,40/^90,60/0/default.png")).await;
    let relight = get(
        &s,
        &format!("/v1/textures/{tid}/relight?light=0,0,1&region=10,5,60,40&width=90&height=60&format=png"),
    )
    .await;
    assert_eq!(iiif.body, relight.body);
    s.stop().await;
}

/// The pixel of a `w`-wide RGB image at (x, y).
fn px(rgb: &[u8], w: u32, x: u32, y: u32) -> [u8; 3] {
    let i = ((y * w + x) * 3) as usize;
    [rgb[i], rgb[i + 1], rgb[i + 2]]
}

#[tokio::test]
async fn gray_is_the_luma_of_color_and_rotations_permute_pixels() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let at =
        |file: &str, rotation: &str| format!("/iiif/3/{tid};light=30:40/10,5,40,30/max/{rotation}/{file}");
    let (color, w, h) = pixels(&get(&s, &at("default.png", "0")).await, "color");
    assert_eq!((w, h), (40, 30));
    let (gray, gw, gh) = pixels(&get(&s, &at("gray.png", "0")).await, "gray");
    assert_eq!((gw, gh), (40, 30));
    let mut varied = std::collections::BTreeSet::new();
    for (c, g) in color.chunks(3).zip(gray.chunks(3)) {
        let y = ((299 * c[0] as u32 + 587 * c[1] as u32 + 114 * c[2] as u32 + 500) / 1000) as u8;
        assert_eq!(g, [y, y, y]);
        varied.insert(y);
    }
    assert!(varied.len() > 5, "the region is not flat: {varied:?}");

    // (rotation, output size, where output (x, y) comes from in the colour image)
    type From = fn(u32, u32, u32, u32) -> (u32, u32);
    let cases: [(&str, (u32, u32), From); 6] = [
        ("90", (30, 40), |x, y, _w, h| (y, h - 1 - x)),
        ("180", (40, 30), |x, y, w, h| (w - 1 - x, h - 1 - y)),
        ("270", (30, 40), |x, y, w, _h| (w - 1 - y, x)),
        ("!0", (40, 30), |x, y, w, _h| (w - 1 - x, y)),
        ("!90", (30, 40), |x, y, w, h| (w - 1 - y, h - 1 - x)),
        ("!180", (40, 30), |x, y, _w, h| (x, h - 1 - y)),
    ];
    for (rotation, (ow, oh), from) in cases {
        let (rot, rw, rh) = pixels(&get(&s, &at("default.png", rotation)).await, rotation);
        assert_eq!((rw, rh), (ow, oh), "{rotation}");
        for y in 0..oh {
            for x in 0..ow {
                let (sx, sy) = from(x, y, w, h);
                assert_eq!(
                    px(&rot, ow, x, y),
                    px(&color, w, sx, sy),
                    "{rotation} at ({x}, {y})"
                );
            }
        }
    }
    // gray and a turn together
    let (g90, _, _) = pixels(&get(&s, &at("gray.png", "90")).await, "gray 90");
    assert_eq!(px(&g90, 30, 29, 0), px(&gray, 40, 0, 0));
    s.stop().await;
}

#[tokio::test]
async fn errors_have_the_statuses_the_spec_requires() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let unknown = "0191d2a0-0000-7000-8000-000000000000";
    let cases = [
        // syntax: 400
        (format!("{tid}/ful/max/0/default.png"), 400, "bad_region"),
        (format!("{tid}/1,2,3/max/0/default.png"), 400, "bad_region"),
        (format!("{tid}/0,0,0,10/max/0/default.png"), 400, "bad_region"),
        (format!("{tid}/full/0,/0/default.png"), 400, "bad_size"),
        (format!("{tid}/full/big/0/default.png"), 400, "bad_size"),
        (format!("{tid}/full/max/-90/default.png"), 400, "bad_rotation"),
        (format!("{tid}/full/max/400/default.png"), 400, "bad_rotation"),
        (format!("{tid}/full/max/0/grey.png"), 400, "bad_quality"),
        (format!("{tid}/full/max/0/default.bmp"), 400, "bad_format"),
        (format!("{tid}/full/max/0/default"), 400, "bad_format"),
        // a region outside the image, an upscale without ^, beyond maxWidth
        (format!("{tid}/100,0,10,10/max/0/default.png"), 400, "bad_region"),
        (format!("{tid}/0,70,10,10/max/0/default.png"), 400, "bad_region"),
        (format!("{tid}/full/101,/0/default.png"), 400, "bad_size"),
        (format!("{tid}/full/pct:120/0/default.png"), 400, "bad_size"),
        (format!("{tid}/full/^16384,/0/default.png"), 400, "too_large"),
        (format!("{tid}/full/^5000,5000/0/default.png"), 400, "too_large"),
        // valid IIIF relume does not implement: 501
        (
            format!("{tid}/full/max/45/default.png"),
            501,
            "unsupported_rotation",
        ),
        (
            format!("{tid}/full/max/!22.5/default.png"),
            501,
            "unsupported_rotation",
        ),
        (
            format!("{tid}/full/max/0/bitonal.png"),
            501,
            "unsupported_quality",
        ),
        (format!("{tid}/full/max/0/default.tif"), 501, "unsupported_format"),
        (format!("{tid}/full/max/0/default.jp2"), 501, "unsupported_format"),
        // identifiers
        (format!("{unknown}/full/max/0/default.png"), 404, "not_found"),
        ("nope/full/max/0/default.png".to_string(), 404, "not_found"),
        (
            format!("{tid};light=0,0,0/full/max/0/default.png"),
            400,
            "bad_light",
        ),
        (format!("{tid};k=-1/full/max/0/default.png"), 400, "bad_k"),
        (
            format!("{tid};mode=x/full/max/0/default.png"),
            400,
            "bad_identifier",
        ),
        (format!("{unknown}/info.json"), 404, "not_found"),
        (format!("{tid};light=up/info.json"), 400, "bad_light"),
        (format!("{unknown}/manifest.json"), 404, "not_found"),
        (unknown.to_string(), 404, "not_found"),
    ];
    for (path, status, code) in cases {
        let r = get(&s, &format!("/iiif/3/{path}")).await;
        assert_eq!(r.status.as_u16(), status, "{path}: {}", r.text());
        assert_eq!(
            r.headers[header::CONTENT_TYPE],
            "text/plain; charset=utf-8",
            "{path}"
        );
        assert_eq!(r.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN], "*", "{path}");
        let text = r.text();
        assert!(text.starts_with(&format!("{code}: ")), "{path}: {text}");
        assert!(
            text.len() > code.len() + 10,
            "{path}: the message names the problem: {text}"
        );
    }
    s.stop().await;
}

#[tokio::test]
async fn the_presentation_manifest_has_the_required_fields() {
    let s = TestServer::start(|_| {}).await;
    let tid = fitted(&s).await;
    let r = get(&s, &format!("/iiif/3/{tid}/manifest.json")).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    assert_eq!(r.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN], "*");
    let m: Value = r.json();
    let root = format!("http://{HOST}/iiif/3/{tid}");
    assert_eq!(m["@context"], "http://iiif.io/api/presentation/3/context.json");
    assert_eq!(m["id"], format!("{root}/manifest.json"));
    assert_eq!(m["type"], "Manifest");
    assert!(m["label"].as_object().is_some_and(|l| !l.is_empty()), "{m}");
    let canvases = m["items"].as_array().unwrap();
    assert_eq!(canvases.len(), 1);
    let canvas = &canvases[0];
    assert_eq!(canvas["type"], "Canvas");
    assert_eq!(
        (canvas["width"].as_u64(), canvas["height"].as_u64()),
        (Some(100), Some(70))
    );
    let page = &canvas["items"][0];
    assert_eq!(page["type"], "AnnotationPage");
    let annotation = &page["items"][0];
    assert_eq!(annotation["type"], "Annotation");
    assert_eq!(annotation["motivation"], "painting");
    assert_eq!(annotation["target"], canvas["id"]);
    let body = &annotation["body"];
    assert_eq!(body["type"], "Choice");
    let choices = body["items"].as_array().unwrap();
    assert_eq!(choices.len(), 5);
    let services: Vec<&str> = choices
        .iter()
        .map(|c| c["service"][0]["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        services,
        vec![
            root.clone(),
            format!("{root};light=0:20"),
            format!("{root};light=90:20"),
            format!("{root};light=180:20"),
            format!("{root};light=270:20"),
        ]
    );
    for c in choices {
        assert_eq!(c["type"], "Image");
        assert_eq!(c["format"], "image/jpeg");
        assert_eq!(c["service"][0]["type"], "ImageService3");
        assert_eq!(c["service"][0]["profile"], "level2");
        assert_eq!(
            c["id"],
            format!(
                "{}/full/max/0/default.jpg",
                c["service"][0]["id"].as_str().unwrap()
            )
        );
        assert!(c["label"]["en"][0].is_string());
        // each choice's image is served
        let path = c["id"]
            .as_str()
            .unwrap()
            .strip_prefix(&format!("http://{HOST}"))
            .unwrap();
        let (_, w, h) = pixels(&get(&s, path).await, path);
        assert_eq!((w, h), (100, 70));
    }
    s.stop().await;
}
