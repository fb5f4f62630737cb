//! What a fit leaves out (issue 16, docs/CAPTURES.md "What a fit leaves
//! out"): photos black or saturated almost everywhere are left out of the
//! light matrix (the fit is then the fit of the capture without them, to the
//! bit) and named in the report; too few left is an error naming them;
//! texels black in every photo are not solved (zero) and counted. And open
//! once: a `.tar.gz` upload is inflated once between its upload and its
//! archive, and the job's texture shows what was left out.

mod common;

use std::path::Path;

use relume::capture::{Capture, CaptureError, CaptureLimits};
use relume::model::FitResult;
use relume::pipeline::{self, FitOptions, NoProgress, PipelineError};

const W: u32 = 24;
const H: u32 = 17;

/// The PNG of `common::png` with every sample replaced by `value`.
fn flat_png(w: u32, h: u32, value: u8) -> Vec<u8> {
    let img = image::RgbImage::from_pixel(w, h, image::Rgb([value; 3]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// `common::png` with the texels of columns `< dark` at codes 1 or 2 (below
/// the noise floor, not zero: the fit would give them small coefficients).
fn png_dark_left(w: u32, h: u32, l: [f64; 3], dark: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb(std::array::from_fn(|c| {
            if x < dark {
                1 + ((x + y + c as u32) % 2) as u8
            } else {
                (common::texel(x, y, w, h, l, c) * 255.0).round() as u8
            }
        }))
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// The files of an `n`-light capture whose photos `replace` lists are replaced
/// by flat ones (index, code), with only the photos `keep` says.
fn files_with(n: usize, replace: &[(usize, u8)], keep: impl Fn(usize) -> bool) -> Vec<(String, Vec<u8>)> {
    let ls = common::lights(n);
    let kept: Vec<usize> = (0..n).filter(|&i| keep(i)).collect();
    let mut files: Vec<(String, Vec<u8>)> = kept
        .iter()
        .map(|&i| {
            let bytes = match replace.iter().find(|r| r.0 == i) {
                Some(&(_, v)) => flat_png(W, H, v),
                None => common::png(W, H, ls[i]),
            };
            (format!("img_{i:02}.png"), bytes)
        })
        .collect();
    let mut lp = format!("{}\n", kept.len());
    for &i in &kept {
        let l = ls[i];
        lp.push_str(&format!("img_{i:02}.png {} {} {}\n", l[0], l[1], l[2]));
    }
    files.push(("lights.lp".into(), lp.into_bytes()));
    files
}

fn write_dir(dir: &Path, files: &[(String, Vec<u8>)]) {
    std::fs::create_dir_all(dir).unwrap();
    for (name, bytes) in files {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}

fn options() -> FitOptions {
    FitOptions {
        // bands of 8 rows: several bands per capture
        band_bytes: 1,
        ..FitOptions::default()
    }
}

fn same_maps(a: &FitResult, b: &FitResult) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    bits(&a.maps.color) == bits(&b.maps.color)
        && bits(&a.maps.coef) == bits(&b.maps.coef)
        && bits(&a.residual) == bits(&b.residual)
        && a.normals == b.normals
}

/// A black photo (all 0) and a saturated one (all 255) among 12: the decode
/// pass names them; left out, the fit is that of the 10 others to the bit;
/// `fit_to_archive` does both and reports them.
#[test]
fn black_and_saturated_photos_are_left_out_of_the_light_matrix() {
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("full");
    write_dir(&full, &files_with(12, &[(3, 0), (7, 255)], |_| true));
    let rest = tmp.path().join("rest");
    write_dir(&rest, &files_with(12, &[], |i| i != 3 && i != 7));

    let mut cap = Capture::open(&full, &CaptureLimits::default()).unwrap();
    let err = pipeline::fit_maps(&cap, &options(), &NoProgress).unwrap_err();
    let PipelineError::ClippedPhotos(clipped) = err else {
        panic!("{err:?}")
    };
    let named: Vec<(usize, &str, f64, f64)> = clipped
        .iter()
        .map(|(i, p)| (*i, p.name.as_str(), p.black, p.saturated))
        .collect();
    assert_eq!(
        named,
        vec![(3, "img_03.png", 1.0, 0.0), (7, "img_07.png", 0.0, 1.0)]
    );
    cap.leave_out(&clipped, relume::model::TERMS).unwrap();
    assert_eq!(cap.lights().len(), 10);
    let left_out = pipeline::fit_maps(&cap, &options(), &NoProgress).unwrap();
    let rest_cap = Capture::open(&rest, &CaptureLimits::default()).unwrap();
    let reference = pipeline::fit_maps(&rest_cap, &options(), &NoProgress).unwrap();
    assert!(same_maps(&left_out, &reference));
    assert_eq!(left_out.report.training_rmse, reference.report.training_rmse);
    assert_eq!(left_out.report.conditioning, reference.report.conditioning);

    // the whole fit: the archive's manifest names them, and its lights are the ten
    let mut out = Vec::new();
    let (manifest, report) = pipeline::fit_to_archive(&full, &options(), &NoProgress, &mut out).unwrap();
    let names: Vec<&str> = report.left_out_photos.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["img_03.png", "img_07.png"]);
    assert_eq!(manifest.lights.len(), 10);
    let warned: Vec<&String> = report
        .warnings
        .iter()
        .filter(|w| w.contains("left out"))
        .collect();
    assert_eq!(warned.len(), 2, "{:?}", report.warnings);
    assert!(warned[0].contains("img_03.png") && warned[0].contains("100.0% of its texels are black"));
    assert!(warned[1].contains("img_07.png") && warned[1].contains("are saturated"));
    assert_eq!(manifest.fit.as_ref(), Some(&report));
    // the streamed (version-2) fit too
    let ranges = relume::archive::TileRanges::uniform(relume::model::Bits::B8);
    let mut v2 = Vec::new();
    let (_, streamed) =
        pipeline::fit_to_archive_streamed(&full, &options(), &ranges, &NoProgress, &mut v2).unwrap();
    assert_eq!(streamed.left_out_photos, report.left_out_photos);
    let mut rest_v2 = Vec::new();
    pipeline::fit_to_archive_streamed(&rest, &options(), &ranges, &NoProgress, &mut rest_v2).unwrap();
    // the same tiles: the archives differ only by the manifest's report
    assert_eq!(tiles_of(v2), tiles_of(rest_v2));
}

/// Every tile's bytes of an archive, in tile-id order.
fn tiles_of(archive: Vec<u8>) -> Vec<Vec<u8>> {
    let index = relume::archive::open(&archive).unwrap();
    let mut tiles = Vec::new();
    for l in &index.manifest.levels {
        for y in 0..l.tiles_y {
            for x in 0..l.tiles_x {
                tiles.push(relume::archive::read_tile(&index, &archive, l.level, x, y).unwrap());
            }
        }
    }
    tiles
}

/// Leaving out would leave fewer than six photos: the error names them.
#[test]
fn too_few_usable_photos_fail_naming_the_left_out_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("few");
    write_dir(&dir, &files_with(7, &[(1, 0), (5, 1)], |_| true));
    let mut out = Vec::new();
    let err = pipeline::fit_to_archive(&dir, &options(), &NoProgress, &mut out).unwrap_err();
    match &err {
        PipelineError::Capture(CaptureError::TooFewUsablePhotos {
            remaining,
            total,
            needed,
            left_out,
        }) => {
            assert_eq!((*remaining, *total, *needed), (5, 7, 6));
            assert_eq!(left_out, &["img_01.png", "img_05.png"]);
        }
        other => panic!("{other:?}"),
    }
    let text = err.to_string();
    assert!(text.contains("img_01.png, img_05.png"), "{text}");
    assert!(out.is_empty());
    assert_eq!(
        relume::jobs::JobError::Pipeline(err).code(),
        "too_few_usable_photos"
    );
}

/// Texels at codes 1–2 in every photo (the 5 left columns): not solved, zero,
/// counted; every other texel as in the fit of the capture without them.
#[test]
fn texels_black_in_every_photo_are_zero_and_counted() {
    let tmp = tempfile::tempdir().unwrap();
    let dark = tmp.path().join("dark");
    let plain = tmp.path().join("plain");
    let ls = common::lights(12);
    let mut files = common::capture_files(W, H, 12);
    for (i, l) in ls.iter().enumerate() {
        files[i].1 = png_dark_left(W, H, *l, 5);
    }
    write_dir(&dark, &files);
    write_dir(&plain, &common::capture_files(W, H, 12));
    let fit = |dir: &Path| {
        let cap = Capture::open(dir, &CaptureLimits::default()).unwrap();
        pipeline::fit_maps(&cap, &options(), &NoProgress).unwrap()
    };
    let (d, p) = (fit(&dark), fit(&plain));
    assert_eq!(d.report.black_texels, 5 * H as u64);
    assert_eq!(p.report.black_texels, 0);
    let terms = relume::model::TERMS;
    for y in 0..H as usize {
        for x in 0..W as usize {
            let t = y * W as usize + x;
            let (dc, pc) = (
                &d.maps.coef[t * terms..(t + 1) * terms],
                &p.maps.coef[t * terms..(t + 1) * terms],
            );
            let (dk, pk) = (&d.maps.color[t * 3..t * 3 + 3], &p.maps.color[t * 3..t * 3 + 3]);
            if x < 5 {
                assert!(
                    dc.iter().chain(dk).all(|&v| v == 0.0),
                    "texel {x},{y}: {dc:?} {dk:?}"
                );
                // the residual of a zero model: the data's RMS, codes 1–2
                assert!(
                    d.residual[t] > 0.0 && d.residual[t] <= 2.0 / 255.0,
                    "{}",
                    d.residual[t]
                );
            } else {
                assert_eq!((dc, dk, d.residual[t]), (pc, pk, p.residual[t]), "texel {x},{y}");
            }
        }
    }
    // without black texels the report has no such field (archives as before)
    let json = serde_json::to_value(&p.report).unwrap();
    assert!(
        json.get("black_texels").is_none() && json.get("left_out_photos").is_none(),
        "{json}"
    );
    let json = serde_json::to_value(&d.report).unwrap();
    assert_eq!(json["black_texels"], 5 * H as u64);
}

/// A `.tar.gz` upload through the service: inflated once (at the intake;
/// the worker's fit reads the stored tar), and the texture's report shows the
/// photo left out and the black texels.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tar_gz_upload_is_inflated_once_and_shows_what_was_left_out() {
    let ls = common::lights(12);
    let mut files = files_with(12, &[(4, 0)], |_| true);
    for (i, l) in ls.iter().enumerate() {
        if i != 4 {
            files[i].1 = png_dark_left(W, H, *l, 3);
        }
    }
    let mut tar = tar::Builder::new(Vec::new());
    for (name, bytes) in &files {
        let mut header = tar::Header::new_gnu();
        header.set_size(bytes.len() as u64);
        header.set_mode(0o644);
        header.set_cksum();
        tar.append_data(&mut header, name, bytes.as_slice()).unwrap();
    }
    let tar = tar.into_inner().unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &tar).unwrap();
    let body = gz.finish().unwrap();

    let s = common::TestServer::start(|_| {}).await;
    let before = relume::capture::inflations();
    let up = s.upload("", body).await;
    assert_eq!(up.status, axum::http::StatusCode::ACCEPTED, "{}", up.text());
    let ids = up.json();
    let job = s.wait_job(ids["job_id"].as_str().unwrap()).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(
        relume::capture::inflations() - before,
        1,
        "inflated once, at the intake"
    );
    let m = s
        .get(&format!("/v1/textures/{}", ids["texture_id"].as_str().unwrap()))
        .await
        .json();
    let fit = &m["fit"];
    assert_eq!(fit["left_out_photos"][0]["name"], "img_04.png", "{fit}");
    assert_eq!(fit["black_texels"], 3 * H as u64, "{fit}");
    assert!(fit["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w.as_str().unwrap().contains("img_04.png")));
    assert_eq!(m["lights"].as_array().unwrap().len(), 11);
    s.stop().await;
}

/// The model-ladder fit leaves the same photos out: a black and a saturated
/// photo among 24, in bands of one row of 8-texel tiles (8, 8 and 1 rows):
/// the report names them and the archive is the one of the 22 others, to the
/// byte.
#[test]
fn the_ladder_fit_leaves_clipped_photos_out_too() {
    use relume::pipeline::ladder::{fit_ladder_to_file, ModelChoice};
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("full");
    write_dir(&full, &files_with(24, &[(3, 0), (7, 255)], |_| true));
    let rest = tmp.path().join("rest");
    write_dir(&rest, &files_with(24, &[], |i| i != 3 && i != 7));
    let opts = FitOptions {
        tile_size: 8,
        title: Some("t".into()),
        ..options()
    };
    for model in ["auto", "twolobe"] {
        let model = ModelChoice::parse(model).unwrap();
        let fit = |dir: &Path, name: &str| {
            let path = tmp.path().join(name);
            let mut file = std::fs::File::options()
                .read(true)
                .write(true)
                .create(true)
                .truncate(true)
                .open(&path)
                .unwrap();
            let (manifest, report) = fit_ladder_to_file(dir, &opts, model, &NoProgress, &mut file).unwrap();
            (manifest, report, std::fs::read(&path).unwrap())
        };
        let (manifest, report, bytes) = fit(&full, "full.pmtiles");
        let names: Vec<&str> = report.left_out_photos.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["img_03.png", "img_07.png"]);
        assert_eq!((manifest.lights.len(), report.lights), (22, 22));
        assert_eq!(report.tiles.len(), 9);
        let (_, rest_report, rest_bytes) = fit(&rest, "rest.pmtiles");
        assert!(rest_report.left_out_photos.is_empty());
        assert!(
            bytes == rest_bytes,
            "{model:?}: the archive is not the 22 photos' one"
        );
    }
}
