//! The raw tile form over HTTP (docs/FORMAT.md §7): its planes are the
//! stored payload's codes, for every coding the client may accept (zstd,
//! gzip, none), each with its own strong ETag, immutable and answering 304;
//! `planes=` selects groups; the web pages are served with ETags and 304s.

#[path = "support/child_server.rs"]
mod child_server;
#[path = "support/http1.rs"]
mod http1;

use std::io::Read;

use child_server::ChildServer;
use relume::codec::raw_tile::parse_raw_header;
use relume::codec::tile::decode_tile;
use serde_json::Value;

const IMMUTABLE: &str = "public, max-age=31536000, immutable";

fn fitted(dir: &std::path::Path) -> (ChildServer, String) {
    use relume::synth::{ImageFormat, Scene, SynthOptions};
    let zip = dir.join("capture.zip");
    let opts = SynthOptions {
        scene: Scene::Bumps,
        size: 80,
        lights: Some(12),
        held: 0,
        ambient: false,
        seed: 3,
        format: ImageFormat::Png8,
    };
    relume::synth::write_capture(&opts, &zip).unwrap();
    let server = ChildServer::start(&dir.join("data"), |_| {});
    let body = std::fs::read(&zip).unwrap();
    let r = http1::request(
        // version 1 (8-bit codes throughout); version 2's raw tiles: tests/archive_v2.rs
        &format!("{}/v1/textures?name=raw&tile=32&max_error=lossless", server.base),
        "POST",
        "application/zip",
        &body,
    )
    .unwrap();
    assert_eq!(r.status, 202);
    let ids: Value = serde_json::from_slice(&r.body).unwrap();
    let job = ids["job_id"].as_str().unwrap();
    for _ in 0..1200 {
        let j: Value = serde_json::from_slice(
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

async fn get(url: &str, headers: &[(&str, &str)]) -> reqwest::Response {
    let client = reqwest::Client::new();
    let mut req = client.get(url);
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    req.send().await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn raw_tiles_hold_the_stored_codes_in_every_coding() {
    let dir = tempfile::tempdir().unwrap();
    let (server, id) = tokio::task::spawn_blocking({
        let d = dir.path().to_path_buf();
        move || fitted(&d)
    })
    .await
    .unwrap();
    let tiles = format!("{}/v1/textures/{id}/tiles", server.base);
    // tile (1, 1) of level 0 of an 80² texture in 32-texel tiles: a 32² core,
    // borders on every side; (2, 2): a 16² corner core, borders only left and top
    for (x, y, sw, sh, border) in [(1, 1, 34, 34, [1, 1, 1, 1]), (2, 2, 17, 17, [1, 1, 0, 0])] {
        let payload = get(&format!("{tiles}/0/{x}/{y}"), &[])
            .await
            .bytes()
            .await
            .unwrap();
        let decoded = decode_tile(&payload, 1 << 20).unwrap();
        let plain = get(
            &format!("{tiles}/0/{x}/{y}/raw"),
            &[("accept-encoding", "identity")],
        )
        .await;
        assert_eq!(plain.status(), 200);
        assert_eq!(plain.headers()["content-type"], "application/vnd.relume.raw-tile");
        assert_eq!(plain.headers()["cache-control"], IMMUTABLE);
        assert!(plain.headers().get("content-encoding").is_none());
        let plain_tag = plain.headers()["etag"].to_str().unwrap().to_string();
        let raw = plain.bytes().await.unwrap().to_vec();
        let h = parse_raw_header(&raw).unwrap();
        // colour, coefficients, residual and the capture's normals (stored by default)
        assert_eq!((h.width, h.height, h.planes, h.groups), (sw, sh, 13, 15));
        assert_eq!(
            [h.border.left, h.border.top, h.border.right, h.border.bottom],
            border
        );
        let n = (sw * sh) as usize;
        let planes: Vec<u16> = raw[16..].iter().map(|&b| b as u16).collect();
        assert_eq!(&planes[..3 * n], decoded.color.as_deref().unwrap());
        assert_eq!(&planes[3 * n..9 * n], decoded.coef.as_deref().unwrap());
        assert_eq!(&planes[9 * n..10 * n], decoded.residual.as_deref().unwrap());
        assert_eq!(&planes[10 * n..], decoded.normal.as_deref().unwrap());

        for (coding, suffix) in [("zstd", "-zstd\""), ("gzip", "-gzip\"")] {
            let r = get(&format!("{tiles}/0/{x}/{y}/raw"), &[("accept-encoding", coding)]).await;
            assert_eq!(r.headers()["content-encoding"], coding);
            assert_eq!(r.headers()["vary"], "accept-encoding");
            let tag = r.headers()["etag"].to_str().unwrap().to_string();
            assert!(
                tag.ends_with(suffix) && tag.starts_with(plain_tag.trim_end_matches('"')),
                "{tag} {plain_tag}"
            );
            let wire = r.bytes().await.unwrap().to_vec();
            let back = if coding == "zstd" {
                zstd::stream::decode_all(&wire[..]).unwrap()
            } else {
                let mut v = Vec::new();
                flate2::read::GzDecoder::new(&wire[..])
                    .read_to_end(&mut v)
                    .unwrap();
                v
            };
            assert_eq!(back, raw, "{coding}");
            let again = get(
                &format!("{tiles}/0/{x}/{y}/raw"),
                &[("accept-encoding", coding), ("if-none-match", &tag)],
            )
            .await;
            assert_eq!(again.status(), 304);
        }
    }
    // planes= picks groups; an unknown group is 400 bad_planes
    let color = get(&format!("{tiles}/1/0/0/raw?planes=color"), &[])
        .await
        .bytes()
        .await
        .unwrap();
    let h = parse_raw_header(&color).unwrap();
    assert_eq!((h.planes, h.groups), (3, 1));
    let residual = get(&format!("{tiles}/1/0/0/raw?planes=residual"), &[])
        .await
        .bytes()
        .await
        .unwrap();
    assert_eq!(
        parse_raw_header(&residual).map(|h| (h.planes, h.groups)),
        Ok((1, 4))
    );
    let bad = get(&format!("{tiles}/1/0/0/raw?planes=normals"), &[]).await;
    assert_eq!(bad.status(), 400);
    assert_eq!(bad.json::<Value>().await.unwrap()["error"]["code"], "bad_planes");
    let outside = get(&format!("{tiles}/0/3/0/raw"), &[]).await;
    assert_eq!(outside.status(), 404);
    assert_eq!(
        outside.json::<Value>().await.unwrap()["error"]["code"],
        "no_such_tile"
    );

    // the pages: HTML with a strong ETag, revalidated with a 304
    for page in ["/", &format!("/view/{id}"), "/web/viewer.js"] {
        let r = get(&format!("{}{page}", server.base), &[]).await;
        assert_eq!(r.status(), 200, "{page}");
        assert_eq!(r.headers()["cache-control"], "no-cache");
        let tag = r.headers()["etag"].to_str().unwrap().to_string();
        let again = get(&format!("{}{page}", server.base), &[("if-none-match", &tag)]).await;
        assert_eq!(again.status(), 304, "{page}");
    }
    let missing = get(&format!("{}/web/nothing.js", server.base), &[]).await;
    assert_eq!(missing.status(), 404);
}
