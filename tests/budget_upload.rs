//! The error budget as an upload parameter (docs/FORMAT.md §5.3):
//! `POST /v1/textures?max_error=E` fits into a version-2 archive, a bad value
//! is a 400 `bad_parameter`, and the budget is part of the fit's identity.

#[path = "support/child_server.rs"]
mod child_server;
#[path = "support/http1.rs"]
mod http1;

use relume::synth::{ImageFormat, Scene, SynthOptions};

fn upload(base: &str, zip: &[u8], query: &str) -> http1::Reply {
    http1::request(
        &format!("{base}/v1/textures?tile=32{query}"),
        "POST",
        "application/zip",
        zip,
    )
    .unwrap()
}

/// Uploads and waits for the fit; the texture id.
fn fitted(base: &str, zip: &[u8], query: &str) -> String {
    let r = upload(base, zip, query);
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

#[test]
fn max_error_uploads_fit_version_2_and_bad_values_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let zip = tmp.path().join("capture.zip");
    relume::synth::write_capture(
        &SynthOptions {
            scene: Scene::Bumps,
            size: 64,
            lights: Some(16),
            held: 0,
            ambient: false,
            seed: 1,
            format: ImageFormat::Png8,
        },
        &zip,
    )
    .unwrap();
    let zip = std::fs::read(&zip).unwrap();
    let server = child_server::ChildServer::start(&tmp.path().join("data"), |_| {});
    for bad in ["-1", "nan", "inf", "lots", ""] {
        let r = upload(&server.base, &zip, &format!("&max_error={bad}"));
        assert_eq!(r.status, 400, "max_error={bad}");
        let body: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
        assert_eq!(body["error"]["code"], "bad_parameter", "max_error={bad}: {body}");
    }
    let manifest = |id: &str| -> serde_json::Value {
        serde_json::from_slice(
            &http1::get(&format!("{}/v1/textures/{id}", server.base))
                .unwrap()
                .body,
        )
        .unwrap()
    };
    let budget = fitted(&server.base, &zip, "&max_error=1.5");
    let lossless = fitted(&server.base, &zip, "&max_error=lossless");
    assert_ne!(budget, lossless, "a budget is another fit of the same capture");
    let m = manifest(&budget);
    let m = m.get("manifest").unwrap_or(&m);
    assert_eq!(m["version"], 2, "{m}");
    assert_eq!(m["quantisation"], "per_tile");
    let m1 = manifest(&lossless);
    let m1 = m1.get("manifest").unwrap_or(&m1);
    assert_eq!(m1["version"], 1);
    // the same budget again is the same texture
    let again = upload(&server.base, &zip, "&max_error=1.5");
    let ids: serde_json::Value = serde_json::from_slice(&again.body).unwrap();
    assert_eq!(ids["texture_id"].as_str(), Some(budget.as_str()), "{ids}");
    // and its tiles are served (a version-2 payload)
    let tile = http1::get(&format!("{}/v1/textures/{budget}/tiles/0/0/0", server.base)).unwrap();
    assert_eq!(tile.status, 200);
    assert_eq!(&tile.body[..5], b"RLTL\x02");
}
