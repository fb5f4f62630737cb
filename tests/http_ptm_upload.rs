//! `POST /v1/textures` with a `.ptm` body (declared `application/x-ptm` or
//! told by its magic): a texture without a fit; bad PTMs refused at upload
//! with `bad_ptm` / `unsupported_ptm`, leaving no texture and no spool file;
//! a PTM whose JPEG stream fails ends as a failed job naming the stream.

mod common;

use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use common::{capture_zip, TestServer};
use relume::interchange::ptm_jpeg::write_jpeg_lrgb;
use relume::model::FloatMaps;

fn maps(w: u32, h: u32) -> FloatMaps {
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let u = (t % w as usize) as f32 / w as f32;
        m.color[t * 3..t * 3 + 3].copy_from_slice(&[1.0, 0.5 + 0.4 * u, 0.3]);
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&[-0.1, -0.1, 0.02, 0.2 * u, 0.1, 0.6]);
    }
    m
}

async fn post(s: &TestServer, ctype: &str, body: Vec<u8>) -> common::Reply {
    s.call(
        Request::post("/v1/textures?name=old")
            .header(header::CONTENT_TYPE, ctype)
            .body(Body::from(body))
            .unwrap(),
    )
    .await
}

fn spool_is_empty(s: &TestServer) -> bool {
    std::fs::read_dir(s.dir.path().join("tmp")).map_or(true, |d| d.count() == 0)
}

async fn texture_count(s: &TestServer) -> usize {
    s.get("/v1/textures").await.json()["textures"]
        .as_array()
        .unwrap()
        .len()
}

#[tokio::test]
async fn a_ptm_body_becomes_a_texture_without_a_fit() {
    let s = TestServer::start(|_| {}).await;
    let ptm = write_jpeg_lrgb(&maps(40, 24), 95).unwrap();
    for ctype in ["application/x-ptm", "application/octet-stream"] {
        let mut body = ptm.clone();
        if ctype != "application/x-ptm" {
            // another file, so that the second upload is not the first one again
            body = write_jpeg_lrgb(&maps(40, 24), 90).unwrap();
        }
        let r = post(&s, ctype, body).await;
        assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
        let v = r.json();
        let job = s.wait_job(v["job_id"].as_str().unwrap()).await;
        assert_eq!(job["state"], "succeeded", "{job}");
        let tid = v["texture_id"].as_str().unwrap();
        let m = s.get(&format!("/v1/textures/{tid}")).await;
        assert_eq!(m.status, StatusCode::OK, "{}", m.text());
        let manifest = m.json();
        let manifest = if manifest["manifest"].is_object() {
            manifest["manifest"].clone()
        } else {
            manifest
        };
        assert_eq!(
            (manifest["width"].as_u64(), manifest["height"].as_u64()),
            (Some(40), Some(24))
        );
        assert_eq!(manifest["lights"].as_array().map(Vec::len), Some(0), "{manifest}");
        // imported, not fitted: no report, no residual plane, the source named
        assert_eq!(
            manifest["imported_from"], "ptm:PTM_FORMAT_JPEG_LRGB",
            "{manifest}"
        );
        assert!(manifest["fit"].is_null(), "{manifest}");
        let planes: Vec<&str> = manifest["planes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap())
            .collect();
        assert_eq!(
            planes,
            ["color_r", "color_g", "color_b", "k0", "k1", "k2", "k3", "k4", "k5"]
        );
        let tile = s.get(&format!("/v1/textures/{tid}/tiles/0/0/0/raw")).await;
        assert_eq!(tile.status, StatusCode::OK, "{}", tile.text());
        let asked = s
            .get(&format!("/v1/textures/{tid}/tiles/0/0/0/raw?planes=residual"))
            .await;
        assert_eq!(
            (asked.status, asked.code().as_str()),
            (StatusCode::NOT_FOUND, "no_such_planes")
        );
        let img = s
            .get(&format!(
                "/v1/textures/{tid}/relight?light=0.2,0.1,0.97&format=png"
            ))
            .await;
        assert_eq!(img.status, StatusCode::OK, "{}", img.text());
    }
    assert_eq!(texture_count(&s).await, 2);
    s.stop().await;
}

#[tokio::test]
async fn bad_ptm_bodies_are_refused_at_upload_and_leave_nothing() {
    let s = TestServer::start(|c| c.no_worker = true).await;
    let ptm = write_jpeg_lrgb(&maps(16, 16), 95).unwrap();
    // truncated
    let r = post(&s, "application/x-ptm", ptm[..ptm.len() - 7].to_vec()).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::BAD_REQUEST, "bad_ptm"),
        "{}",
        r.text()
    );
    assert!(r.text().contains("PTM_FORMAT_JPEG_LRGB"), "{}", r.text());
    // declared a PTM, but a zip
    let r = post(&s, "application/x-ptm", capture_zip(8, 8, 6)).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::BAD_REQUEST, "bad_ptm"),
        "{}",
        r.text()
    );
    assert!(r.text().contains("not a PTM_1.2 file"), "{}", r.text());
    // an unsupported format
    let ls = b"PTM_1.2\nPTM_FORMAT_JPEGLS_LRGB\n2\n2\n".to_vec();
    let r = post(&s, "application/x-ptm", ls).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::BAD_REQUEST, "unsupported_ptm")
    );
    // too many texels for the service's limit, by the header alone
    let huge = b"PTM_1.2\nPTM_FORMAT_LRGB\n16384\n16384\n1 1 1 1 1 1\n0 0 0 0 0 0\n".to_vec();
    let r = post(&s, "application/octet-stream", huge).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::PAYLOAD_TOO_LARGE, "too_large"),
        "{}",
        r.text()
    );
    assert!(spool_is_empty(&s));
    assert_eq!(texture_count(&s).await, 0);
    s.stop().await;
}

#[tokio::test]
async fn a_failing_jpeg_stream_fails_the_job_with_its_name() {
    let s = TestServer::start(|_| {}).await;
    let mut ptm = write_jpeg_lrgb(&maps(16, 16), 95).unwrap();
    let header = relume::interchange::ptm::read_header(&ptm).unwrap();
    let at = header.data_offset + header.jpeg.as_ref().unwrap().sizes[0] as usize;
    for b in &mut ptm[at..at + 30] {
        *b = 0x33; // plane a1's stream loses its start
    }
    let r = post(&s, "application/x-ptm", ptm).await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
    let job = s.wait_job(r.json()["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "failed", "{job}");
    let text = job.to_string();
    assert!(text.contains("bad_ptm") && text.contains("a1"), "{job}");
    s.stop().await;
}
