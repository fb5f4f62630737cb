//! The band-streamed fit (pipeline::fit_maps): the same maps, residual,
//! normals and report as the whole-image fit it replaced, on captures of odd
//! sizes and mixed encodings; a truncated photo fails the fit naming it.

use std::path::Path;

use relume::capture::{Capture, CaptureLimits};
use relume::model::image::PixelData;
use relume::model::FitResult;
use relume::pipeline::{self, FitOptions, NoProgress};
use relume::synth::{default_lights, Scene, SceneData};
use sha2::{Digest, Sha256};

/// The encodings a test capture's photos may have.
#[derive(Clone, Copy, Debug)]
enum Enc {
    Png8,
    Png16,
    Jpeg,
    Tiff8,
    Exr,
}

impl Enc {
    fn ext(self) -> &'static str {
        match self {
            Enc::Png8 | Enc::Png16 => "png",
            Enc::Jpeg => "jpg",
            Enc::Tiff8 => "tif",
            Enc::Exr => "exr",
        }
    }
}

/// Writes a `w`×`h` capture of the bump scene under the 40 default lights
/// into `dir`, photo i encoded as `encs[i % encs.len()]`; with an ambient
/// photo (8-bit PNG) when asked.
fn write_capture(dir: &Path, w: u32, h: u32, encs: &[Enc], ambient: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let scene = SceneData::new(Scene::Bumps, w, h, 3);
    let lights = default_lights();
    let mut lp = format!("{}\n", lights.len());
    for (i, l) in lights.iter().enumerate() {
        let enc = encs[i % encs.len()];
        let name = format!("p{i:02}.{}", enc.ext());
        lp.push_str(&format!("{name} {} {} {}\n", l.x, l.y, l.z));
        let v = scene.render(l);
        write_photo(&dir.join(&name), w, h, &v, enc);
    }
    std::fs::write(dir.join("lights.lp"), lp).unwrap();
    if ambient {
        write_photo(&dir.join("ambient.png"), w, h, &scene.render_ambient(), Enc::Png8);
    }
}

fn write_photo(path: &Path, w: u32, h: u32, v: &[f32], enc: Enc) {
    let q8 = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    match enc {
        Enc::Png8 | Enc::Jpeg | Enc::Tiff8 => {
            let img = image::RgbImage::from_raw(w, h, v.iter().map(|&x| q8(x)).collect()).unwrap();
            let fmt = match enc {
                Enc::Png8 => image::ImageFormat::Png,
                Enc::Jpeg => image::ImageFormat::Jpeg,
                _ => image::ImageFormat::Tiff,
            };
            img.save_with_format(path, fmt).unwrap();
        }
        Enc::Png16 => {
            let data: Vec<u16> = v
                .iter()
                .map(|&x| (x.clamp(0.0, 1.0) * 65535.0).round() as u16)
                .collect();
            let img: image::ImageBuffer<image::Rgb<u16>, Vec<u16>> =
                image::ImageBuffer::from_raw(w, h, data).unwrap();
            img.save_with_format(path, image::ImageFormat::Png).unwrap();
        }
        Enc::Exr => {
            let px = |x: usize, y: usize| {
                let t = (y * w as usize + x) * 3;
                (v[t], v[t + 1], v[t + 2])
            };
            exr::prelude::write_rgb_file(path, w as usize, h as usize, px).unwrap();
        }
    }
}

/// A digest of everything the fit produced, bit for bit.
fn digest(r: &FitResult) -> String {
    let mut h = Sha256::new();
    let mut floats = |v: &[f32]| v.iter().for_each(|x| h.update(x.to_bits().to_le_bytes()));
    floats(&r.maps.color);
    floats(&r.maps.coef);
    floats(&r.residual);
    if let Some(n) = &r.normals {
        let flat: Vec<f32> = n.normals.iter().flatten().copied().collect();
        floats(&flat);
        floats(&n.albedo);
        floats(&n.confidence);
        h.update(n.fallbacks.to_le_bytes());
    }
    // The total's f64 sum of per-band parts was a parallel reduction before
    // (its association order could vary from run to run): 12 digits.
    let mut report = r.report.clone();
    report.training_rmse = format!("{:.12e}", report.training_rmse).parse().unwrap();
    h.update(serde_json::to_vec(&report).unwrap());
    hex::encode(h.finalize())
}

/// Options with bands of 8 rows (the smallest), so every capture below is
/// fitted in several bands.
fn options(normals: bool) -> FitOptions {
    FitOptions {
        normals,
        band_bytes: 1,
        ..FitOptions::default()
    }
}

fn streamed(dir: &Path, normals: bool) -> FitResult {
    let cap = Capture::open(dir, &CaptureLimits::default()).unwrap();
    pipeline::fit_maps(&cap, &options(normals), &NoProgress).unwrap()
}

fn whole(dir: &Path, normals: bool) -> FitResult {
    let cap = Capture::open(dir, &CaptureLimits::default()).unwrap();
    pipeline::fit_maps_whole(&cap, &options(normals), &NoProgress).unwrap()
}

/// (name, width, height, encodings, ambient)
type Case = (&'static str, u32, u32, &'static [Enc], bool);

const CASES: [Case; 6] = [
    ("png8_67x45_ambient", 67, 45, &[Enc::Png8], true),
    ("png16_37x29", 37, 29, &[Enc::Png16], false),
    ("png8_tiff8_23x19", 23, 19, &[Enc::Png8, Enc::Tiff8], false),
    ("exr_19x21", 19, 21, &[Enc::Exr], false),
    ("one_row_41x1", 41, 1, &[Enc::Png8], false),
    ("one_column_1x33", 1, 33, &[Enc::Png8], false),
];

/// Digests of the whole-image fit of [`CASES`] (normals on, then off) with
/// the code before the band-streamed fit (commit 39e468b), the report's
/// training RMSE rounded as in [`digest`].
const BEFORE: [(&str, bool, &str); 12] = [
    (
        "png8_67x45_ambient",
        true,
        "449de27def0d6e14843cf159305a4283f807b5a49ac80a37e49a04cfc401c95c",
    ),
    (
        "png8_67x45_ambient",
        false,
        "ef58ecb9b52d826235868195e899092db1f43aea1954fe69644d32876fca93db",
    ),
    (
        "png16_37x29",
        true,
        "00ebd6470b2b64d93fab50981648970f7a8745bb784795a5dbd84aa2f8001d80",
    ),
    (
        "png16_37x29",
        false,
        "eee77f85a2147d5e5f477cddf2b7023b4b31dab515d83eda5846345a54f82435",
    ),
    (
        "png8_tiff8_23x19",
        true,
        "dc0cd5a92eeb8ee6d9d01d43b6eef4ab81a6e3bd4c6dbeed139426f1e36c3c0b",
    ),
    (
        "png8_tiff8_23x19",
        false,
        "4dfa3ab41c4f53659e3cce7c140b5485b5d4fe25d83a481425377d43f26a2628",
    ),
    (
        "exr_19x21",
        true,
        "fc261e31f209e20ee31707f62a5539ff670aff7de05616ee2a51da832145d508",
    ),
    (
        "exr_19x21",
        false,
        "26da5dfab56f726946e1bcde303a9d98d04758a0f88bc4019c07a7fa23773499",
    ),
    (
        "one_row_41x1",
        true,
        "b41d1570a3b57c397272bfff6125a3c647540d07e0f16dcc1efd2da9f16b0d72",
    ),
    (
        "one_row_41x1",
        false,
        "b0bfae69c32b8d5f9b4725263594907e8d01e11d4029db523aec81eecd26d97e",
    ),
    (
        "one_column_1x33",
        true,
        "e7e046e2d58a5fbc4887a075e6b5435d09c6f4f5720beeeea386f1a9fd125cf3",
    ),
    (
        "one_column_1x33",
        false,
        "17e81c48b1dbdb8ee01e24eca484050ba201ee29c935be41c28244e8228bb3a4",
    ),
];

#[test]
fn band_streamed_fit_is_the_whole_image_fit_to_the_bit() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, w, h, encs, amb) in CASES {
        let dir = tmp.path().join(name);
        write_capture(&dir, w, h, encs, amb);
        for normals in [true, false] {
            let band = digest(&streamed(&dir, normals));
            assert_eq!(band, digest(&whole(&dir, normals)), "{name}, normals {normals}");
            let before = BEFORE.iter().find(|b| b.0 == name && b.1 == normals).map(|b| b.2);
            assert_eq!(
                Some(band.as_str()),
                before,
                "{name}, normals {normals}: vs the code before"
            );
        }
    }
}

/// Every photo's rows read in bands of 3 are the photo `Capture::decode`
/// gives: to the bit for PNG (8 and 16-bit), TIFF and OpenEXR, within the
/// decoders' rounding for JPEG (libjpeg here, `image`'s decoder there).
#[test]
fn band_readers_give_the_decoded_photos() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mixed");
    write_capture(&dir, 29, 17, &[Enc::Jpeg, Enc::Png8, Enc::Tiff8], false);
    let dir16 = tmp.path().join("png16");
    write_capture(&dir16, 13, 11, &[Enc::Png16], false);
    let direxr = tmp.path().join("exr");
    write_capture(&direxr, 9, 10, &[Enc::Exr], false);
    let mut worst_jpeg = 0i32;
    for d in [&dir, &dir16, &direxr] {
        let cap = Capture::open(d, &CaptureLimits::default()).unwrap();
        for i in 0..cap.lights().len() {
            let decoded = cap.decode(i).unwrap();
            let mut rows = cap.photo_rows(i).unwrap();
            let mut band = relume::model::Image {
                width: 0,
                height: 0,
                channels: 3,
                data: PixelData::U8(Vec::new()),
            };
            let mut got: Vec<f64> = Vec::new();
            let mut total = 0;
            while total < cap.height() {
                rows.read_band(3, &mut band).unwrap();
                assert_eq!(band.width, cap.width());
                assert_eq!(band.height, 3.min(cap.height() - total));
                total += band.height;
                got.extend(values(&band.data));
            }
            let jpeg = rows.name().ends_with(".jpg");
            assert_eq!(
                rows.streams(),
                !rows.name().ends_with(".tif") && !rows.name().ends_with(".exr")
            );
            rows.finish().unwrap();
            let want = values(&decoded.data);
            assert_eq!(got.len(), want.len(), "{}", cap.image_names()[i]);
            if jpeg {
                let diff = got
                    .iter()
                    .zip(&want)
                    .map(|(a, b)| (a - b).abs() as i32)
                    .max()
                    .unwrap();
                worst_jpeg = worst_jpeg.max(diff);
            } else {
                assert_eq!(got, want, "{}", cap.image_names()[i]);
            }
        }
    }
    eprintln!("JPEG: libjpeg vs image's decoder, largest difference {worst_jpeg} codes");
    assert!(worst_jpeg <= JPEG_DECODER_CODES, "{worst_jpeg}");
}

/// Largest difference (8-bit codes) between libjpeg's and `image`'s decoding
/// of the same JPEG (`image`'s encoder, quality 75) in the test above: 3
/// measured.
const JPEG_DECODER_CODES: i32 = 3;

fn values(d: &PixelData) -> Vec<f64> {
    match d {
        PixelData::U8(v) => v.iter().map(|&x| x as f64).collect(),
        PixelData::U16(v) => v.iter().map(|&x| x as f64).collect(),
        PixelData::F32(v) => v.iter().map(|&x| x as f64).collect(),
    }
}

/// A capture of JPEG, PNG and TIFF photos fits in bands with its JPEG photos
/// through libjpeg: the fit stays within the decoders' rounding of the
/// whole-image fit.
#[test]
fn a_capture_of_mixed_encodings_fits_in_bands() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mixed");
    write_capture(&dir, 31, 27, &[Enc::Jpeg, Enc::Png8, Enc::Tiff8], false);
    let (band, whole) = (streamed(&dir, true), whole(&dir, true));
    let (a, b) = (band.report.training_rmse, whole.report.training_rmse);
    eprintln!("mixed JPEG/PNG/TIFF: training RMSE banded {a:.4}, whole {b:.4}");
    // measured: 8.0710 vs 8.0709, coefficients within 0.0018
    assert!((a - b).abs() <= 1e-3 * b, "{a} vs {b}");
    let worst = band
        .maps
        .coef
        .iter()
        .zip(&whole.maps.coef)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    eprintln!("mixed JPEG/PNG/TIFF: largest coefficient difference {worst:.4}");
    assert!(worst <= 0.01, "{worst}");
    assert!(band.normals.is_some());
}

/// A JPEG cut in the middle of a capture: the fit fails naming it and
/// writes nothing.
#[test]
fn a_truncated_jpeg_fails_the_fit_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cut");
    write_capture(&dir, 40, 36, &[Enc::Jpeg], false);
    let victim = dir.join("p20.jpg");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let mut out = Vec::new();
    let err = pipeline::fit_to_archive(&dir, &options(true), &NoProgress, &mut out).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("p20.jpg"), "{text}");
    assert!(
        matches!(
            err,
            pipeline::PipelineError::Capture(relume::capture::CaptureError::CorruptImage { .. })
        ),
        "{err:?}"
    );
    assert!(out.is_empty(), "{} bytes written", out.len());
}
