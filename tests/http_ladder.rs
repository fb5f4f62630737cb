//! The HTTP routes on a model-ladder texture (version 3, docs/FORMAT.md
//! §9.6): the relit routes render it exactly as `relume relight`'s path,
//! the stored tile is served as stored, and the routes that read the
//! biquadratic only answer 409 `model_not_supported`.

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
    // the ladder archive of the same capture (the API cannot ask for a
    // ladder fit yet)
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

    // the biquadratic's readers: 409 model_not_supported, naming the ladder
    for uri in [
        format!("/iiif/3/{tid};light=0.3,0.2,0.9/full/max/90/default.png"),
        format!("/iiif/3/{tid};light=0.3,0.2,0.9/full/max/0/gray.png"),
        format!("/v1/textures/{tid}/tiles/0/0/0/raw"),
        format!("/v1/textures/{tid}/normals/0/0/0.png"),
        format!("/v1/textures/{tid}/relight/info.json"),
    ] {
        let r = s.get(&uri).await;
        assert_eq!(r.status, StatusCode::CONFLICT, "{uri}: {}", r.text());
        // the IIIF routes answer in plain text, `code: message`
        let code = if uri.starts_with("/iiif") {
            r.text().split(':').next().unwrap_or("").to_string()
        } else {
            r.code()
        };
        assert_eq!(code, "model_not_supported", "{uri}");
        assert!(r.text().contains("model ladder 'auto'"), "{uri}: {}", r.text());
    }
    s.stop().await;
}
