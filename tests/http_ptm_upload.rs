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
    post_with(s, "", ctype, body).await
}

/// As [`post`], with `query` (`&k=v…`) after `?name=old`.
async fn post_with(s: &TestServer, query: &str, ctype: &str, body: Vec<u8>) -> common::Reply {
    s.call(
        Request::post(format!("/v1/textures?name=old{query}"))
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

/// A synthetic HSH `.rti` (RTIBuilder's layout, docs/INTERCHANGE.md §4) of
/// `w`×`h` with only the constant term, different per texel and channel: a
/// colour times a constant luminance, which the biquadratic holds exactly.
fn constant_rti(w: u32, h: u32) -> (Vec<u8>, Vec<[f32; 3]>) {
    let terms = 4;
    let mut b = format!("#HSH1.2\n3\n{w} {h} 3\n{terms} 2 1\n").into_bytes();
    let (scale, bias) = ([1.5f32, 0.0, 0.0, 0.0], [0f32; 4]);
    for v in scale.iter().chain(&bias) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    // file rows bottom first; the expected values in relume's rows (top first)
    let mut value = vec![[0f32; 3]; (w * h) as usize];
    for file_row in 0..h {
        let y = h - 1 - file_row;
        for x in 0..w {
            for c in 0..3u32 {
                let q = ((x * 37 + y * 11 + c * 71) % 200 + 20) as u8;
                b.extend_from_slice(&[q, 0, 0, 0]);
                // H0 = 1/√(2π)
                value[(y * w + x) as usize][c as usize] =
                    f32::from(q) / 255.0 * 1.5 / (2.0 * std::f32::consts::PI).sqrt();
            }
        }
    }
    (b, value)
}

#[tokio::test]
async fn an_rti_body_becomes_a_texture_without_a_fit() {
    let s = TestServer::start(|_| {}).await;
    let (rti, want) = constant_rti(12, 7);
    // the default storage (an error budget of 1) and version 1
    for (ctype, query) in [
        ("application/x-rti", ""),
        ("application/octet-stream", "&max_error=lossless"),
    ] {
        let body = if ctype == "application/x-rti" {
            rti.clone()
        } else {
            // another file (a comment more), so the upload is not a duplicate
            [&b"#HSH1.2 again\n"[..], &rti].concat()
        };
        let r = post_with(&s, query, ctype, body).await;
        assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
        let v = r.json();
        let job = s.wait_job(v["job_id"].as_str().unwrap()).await;
        assert_eq!(job["state"], "succeeded", "{job}");
        let tid = v["texture_id"].as_str().unwrap();
        let m = s.get(&format!("/v1/textures/{tid}")).await.json();
        let manifest = if m["manifest"].is_object() {
            m["manifest"].clone()
        } else {
            m
        };
        assert_eq!(
            (manifest["width"].as_u64(), manifest["height"].as_u64()),
            (Some(12), Some(7))
        );
        assert_eq!(manifest["imported_from"], "rti:hsh4", "{manifest}");
        assert!(manifest["fit"].is_null(), "{manifest}");
        let rmse = manifest["import_rmse"].as_f64().unwrap();
        assert!(rmse < 1e-3, "a constant HSH resamples exactly: RMSE {rmse}");
        // relit at a light: the HSH's value (constant in the light) within 8-bit rounding
        let r = s
            .get(&format!(
                "/v1/textures/{tid}/relight?light=0.3,0.2,0.93&format=png"
            ))
            .await;
        assert_eq!(r.status, StatusCode::OK, "{}", r.text());
        let img = image::load_from_memory(&r.body).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (12, 7));
        let errors: Vec<f32> = img
            .as_raw()
            .chunks(3)
            .zip(&want)
            .flat_map(|(px, v)| (0..3).map(move |c| (f32::from(px[c]) - v[c] * 255.0).abs()))
            .collect();
        let worst = errors.iter().copied().fold(0f32, f32::max);
        let rmse = (errors.iter().map(|e| e * e).sum::<f32>() / errors.len() as f32).sqrt();
        eprintln!("{ctype}{query}: relit RMSE {rmse:.3}, worst {worst:.3} (8-bit)");
        if query.is_empty() {
            // within the budget: the HSH is constant in the light, so only the
            // colour planes carry error, the same at every light: its RMSE ≤ 1,
            // plus at most 0.5 of the PNG's rounding
            assert_eq!(manifest["storage"]["max_error"].as_f64(), Some(1.0), "{manifest}");
            assert!(rmse <= 1.5, "RMSE {rmse} (8-bit) over the budget");
        } else {
            assert_eq!(manifest["version"].as_u64(), Some(1), "{manifest}");
            assert!(worst <= 2.0, "worst {worst} (8-bit)");
        }
    }
    // model=rgb keeps the HSH as it is: a ladder texture of rung 4 in hsh9
    let body = [&b"#HSH1.2 kept\n"[..], &rti].concat();
    let r = post_with(&s, "&model=rgb", "application/x-rti", body).await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text());
    let v = r.json();
    let job = s.wait_job(v["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let tid = v["texture_id"].as_str().unwrap();
    let m = s.get(&format!("/v1/textures/{tid}")).await.json();
    let manifest = if m["manifest"].is_object() {
        m["manifest"].clone()
    } else {
        m
    };
    assert_eq!(manifest["version"].as_u64(), Some(3), "{manifest}");
    assert_eq!(manifest["imported_from"], "rti:hsh4", "{manifest}");
    assert_eq!(manifest["model"]["basis"], "hsh9", "{manifest}");
    let r = s
        .get(&format!(
            "/v1/textures/{tid}/relight?light=0.3,0.2,0.93&format=png"
        ))
        .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text());
    let img = image::load_from_memory(&r.body).unwrap().into_rgb8();
    let worst = img
        .as_raw()
        .chunks(3)
        .zip(&want)
        .flat_map(|(px, v)| (0..3).map(move |c| (f32::from(px[c]) - v[c] * 255.0).abs()))
        .fold(0f32, f32::max);
    // within the budget E = 1 (a constant HSH: the colour planes only) and the PNG's rounding
    assert!(worst <= 2.5, "model=rgb: worst {worst} (8-bit)");

    // refused at upload, nothing kept: declared .rti that is not one, a lying size
    let before = texture_count(&s).await;
    let r = post(&s, "application/x-rti", b"3\n12 7 3\n4 2 1\n".to_vec()).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::BAD_REQUEST, "bad_rti"),
        "{}",
        r.text()
    );
    let r = post(&s, "application/x-rti", rti[..rti.len() - 5].to_vec()).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::BAD_REQUEST, "bad_rti"),
        "{}",
        r.text()
    );
    assert!(r.text().contains("should be"), "{}", r.text());
    let mut five = rti.clone();
    let at = five.windows(6).position(|w| w == b"\n4 2 1").unwrap();
    five[at + 1] = b'5';
    let r = post(&s, "application/x-rti", five).await;
    assert_eq!(
        (r.status, r.code().as_str()),
        (StatusCode::BAD_REQUEST, "unsupported_rti"),
        "{}",
        r.text()
    );
    assert_eq!(texture_count(&s).await, before);
    assert!(spool_is_empty(&s));
}
