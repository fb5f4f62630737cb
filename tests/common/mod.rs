//! Helpers of the HTTP tests: tiny synthetic captures (PNG images rendered from
//! a known biquadratic + an .lp), a server on a temporary data folder, and
//! request helpers for `tower::ServiceExt::oneshot`.
#![allow(dead_code)]

use std::io::Write;

use axum::body::Body;
use axum::http::{header, HeaderMap, Request, StatusCode};
use axum::Router;
use bytes::Bytes;
use relume::http::{ServeConfig, Server};
use tower::ServiceExt;

/// Light directions: `n` lights on two rings (elevations 30° and 60°).
pub fn lights(n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|i| {
            let az = (i as f64) * std::f64::consts::TAU / n as f64;
            let el = if i % 2 == 0 { 30f64 } else { 60f64 }.to_radians();
            [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
        })
        .collect()
}

/// The value of texel (x, y) of a `w`×`h` capture under light `l`, channel `c`,
/// in [0, 1]: a colour times a biquadratic of (lu, lv) that varies over the image.
pub fn texel(x: u32, y: u32, w: u32, h: u32, l: [f64; 3], c: usize) -> f64 {
    let (u, v) = (x as f64 / w.max(1) as f64, y as f64 / h.max(1) as f64);
    let (lu, lv) = (l[0], l[1]);
    let f =
        0.45 + 0.2 * lu * (u - 0.5) + 0.2 * lv * (0.5 - v) - 0.1 * lu * lu + 0.05 * lu * lv - 0.08 * lv * lv;
    let base = [1.0, 0.8 - 0.3 * u, 0.5 + 0.3 * v][c];
    (f * base).clamp(0.0, 1.0)
}

/// A PNG of the capture under light `l`.
pub fn png(w: u32, h: u32, l: [f64; 3]) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb(std::array::from_fn(|c| {
            (texel(x, y, w, h, l, c) * 255.0).round() as u8
        }))
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// The .lp text for files `img_NN.png`.
pub fn lp(lights: &[[f64; 3]]) -> String {
    let mut s = format!("{}\n", lights.len());
    for (i, l) in lights.iter().enumerate() {
        s.push_str(&format!("img_{i:02}.png {} {} {}\n", l[0], l[1], l[2]));
    }
    s
}

/// The files of a capture: (name, bytes).
pub fn capture_files(w: u32, h: u32, n: usize) -> Vec<(String, Vec<u8>)> {
    let ls = lights(n);
    let mut files: Vec<(String, Vec<u8>)> = ls
        .iter()
        .enumerate()
        .map(|(i, l)| (format!("img_{i:02}.png"), png(w, h, *l)))
        .collect();
    files.push(("lights.lp".into(), lp(&ls).into_bytes()));
    files
}

/// A zip of these files.
pub fn zip_of(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, bytes) in files {
        zip.start_file(name.as_str(), opts).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

/// A zip capture of `n` `w`×`h` images.
pub fn capture_zip(w: u32, h: u32, n: usize) -> Vec<u8> {
    zip_of(&capture_files(w, h, n))
}

/// A multipart/form-data body of these files; returns (content type, body).
pub fn multipart(files: &[(String, Vec<u8>)]) -> (String, Vec<u8>) {
    let boundary = "relume-test-boundary-7d3f";
    let mut body = Vec::new();
    for (i, (name, bytes)) in files.iter().enumerate() {
        body.extend_from_slice(
            format!(
                "--{boundary}\r\nContent-Disposition: form-data; name=\"file{i}\"; filename=\"{name}\"\r\n\
                 Content-Type: application/octet-stream\r\n\r\n"
            )
            .as_bytes(),
        );
        body.extend_from_slice(bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), body)
}

/// A server on a fresh temporary data folder.
pub struct TestServer {
    pub dir: tempfile::TempDir,
    pub server: Option<Server>,
    pub router: Router,
}

/// The test configuration: small pools, fast queue timings.
pub fn config(dir: &std::path::Path) -> ServeConfig {
    let mut c = ServeConfig::with_data_dir(dir);
    c.cpu_threads = 2;
    c.queue.poll = std::time::Duration::from_millis(50);
    c.queue.progress_interval = std::time::Duration::from_millis(20);
    c.shutdown_grace = std::time::Duration::from_secs(10);
    c
}

impl TestServer {
    pub async fn start(tweak: impl FnOnce(&mut ServeConfig)) -> TestServer {
        let dir = tempfile::tempdir().unwrap();
        TestServer::start_in(dir, tweak).await
    }

    pub async fn start_in(dir: tempfile::TempDir, tweak: impl FnOnce(&mut ServeConfig)) -> TestServer {
        let mut c = config(dir.path());
        tweak(&mut c);
        let server = Server::start(c).await.unwrap();
        let router = server.router();
        TestServer {
            dir,
            server: Some(server),
            router,
        }
    }

    /// Stops workers; returns the data folder for a restart.
    pub async fn stop(mut self) -> tempfile::TempDir {
        if let Some(s) = self.server.take() {
            s.stop().await;
        }
        self.dir
    }

    pub async fn call(&self, req: Request<Body>) -> Reply {
        call(&self.router, req).await
    }

    pub async fn get(&self, uri: &str) -> Reply {
        self.call(Request::get(uri).body(Body::empty()).unwrap()).await
    }

    pub async fn upload(&self, query: &str, body: Vec<u8>) -> Reply {
        self.call(
            Request::post(format!("/v1/textures{query}"))
                .header(header::CONTENT_TYPE, "application/zip")
                .body(Body::from(body))
                .unwrap(),
        )
        .await
    }

    /// Polls the job until it has ended; returns its JSON.
    pub async fn wait_job(&self, job: &str) -> serde_json::Value {
        for _ in 0..2400 {
            let r = self.get(&format!("/v1/jobs/{job}")).await;
            assert_eq!(r.status, StatusCode::OK, "{}", r.text());
            let v = r.json();
            if v["state"] == "succeeded" || v["state"] == "failed" {
                return v;
            }
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
        panic!("job {job} did not finish");
    }
}

/// A response, read whole.
pub struct Reply {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub body: Bytes,
}

impl Reply {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    /// The error code of an error body.
    pub fn code(&self) -> String {
        self.json()["error"]["code"].as_str().unwrap_or("").to_string()
    }
}

pub async fn call(router: &Router, req: Request<Body>) -> Reply {
    let response = router.clone().oneshot(req).await.unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let body = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    Reply {
        status,
        headers,
        body,
    }
}

/// Max and mean |relit a − relit b| in 8-bit values over three lights (the
/// zenith and two oblique ones), each map relit as floats over its whole
/// extent and rounded to 8 bits: how far two readings of one texture relight
/// apart (an export, a live folder, the stored archive).
pub fn relit_difference(a: &relume::model::FloatMaps, b: &relume::model::FloatMaps) -> (u8, f64) {
    use relume::model::{LightDir, Region};
    let full = Region::full(a.width, a.height);
    let (mut worst, mut total, mut count) = (0u8, 0f64, 0usize);
    for [x, y, z] in [[0.0, 0.0, 1.0], [0.6, 0.2, 0.77], [-0.5, -0.5, 0.71]] {
        let l = LightDir::new(x, y, z).unwrap();
        let relit = |m: &relume::model::FloatMaps| -> Vec<u8> {
            relume::model::relight_float(m, full, &l, 1.0)
                .unwrap()
                .rgb
                .iter()
                .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .collect()
        };
        for (p, q) in relit(a).iter().zip(relit(b)) {
            let d = p.abs_diff(q);
            worst = worst.max(d);
            total += f64::from(d);
            count += 1;
        }
    }
    (worst, total / count as f64)
}

/// A new file open for reading and writing (the PMTiles writer reads back).
pub fn rw_file(path: &std::path::Path) -> std::fs::File {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(path)
        .unwrap()
}

/// Every file under `dir`, by its path relative to `dir` with `/`.
pub fn files_under(dir: &std::path::Path) -> Vec<(String, std::path::PathBuf)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_str().unwrap().replace('\\', "/");
                out.push((rel, p));
            }
        }
    }
    out.sort();
    out
}
