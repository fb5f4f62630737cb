//! Relit-image output: exact codes for PNG 8/16 (rounding, clamping, Linear →
//! sRGB), exact float EXR, bounded JPEG error, lossless WebP. (Writing files,
//! with no partial file on failure, is tested in `relume::atomic_file`.)

use std::io::Cursor;

use exr::prelude::{ReadChannels, ReadLayers};

use relume::codec::image_out::{encode, to_u16, to_u8, ImageOutError, OutputFormat};
use relume::model::image::linear_to_srgb;
use relume::model::{RelitImage, ValueSpace};

/// A 5×3 image whose values cover clamping, ties and ordinary values.
fn sample_image() -> RelitImage {
    let values = [
        0.0f32, 1.0, 0.5, 0.2, 1.7, 250.0, 1e-9, 0.999, 0.001, 0.25, 0.75, 0.1, 0.3, 0.6, 0.9, 0.05, 0.45,
        0.55, 0.004, 0.0031, 0.0032, 0.8, 0.7, 0.65, 0.12, 0.34, 0.56, 0.78, 0.91, 0.02, 0.33, 0.66, 0.015,
        0.44, 0.88, 0.99, 0.01, 0.5, 0.5, 0.77, 0.123, 0.456, 0.789, 0.321, 0.654,
    ];
    RelitImage {
        width: 5,
        height: 3,
        rgb: values.to_vec(),
    }
}

fn expected_code(v: f32, space: ValueSpace, top: f32) -> u32 {
    let v = v.clamp(0.0, 1.0);
    let v = match space {
        ValueSpace::Encoded => v,
        ValueSpace::Linear => linear_to_srgb(v),
    };
    (v.clamp(0.0, 1.0) * top).round() as u32
}

#[test]
fn to_u8_rounds_clamps_and_encodes_srgb() {
    let img = RelitImage {
        width: 4,
        height: 1,
        rgb: vec![0.5, 0.2, 1.7, 0.0, 1.0, 0.001, 0.5, 0.5, 0.5, 0.25, 0.75, 0.9],
    };
    let enc = to_u8(&img, ValueSpace::Encoded);
    // 127.5 rounds away from zero; 0.2·255 = 51; above 1 clamps to 255
    assert_eq!(&enc[..6], &[128, 51, 255, 0, 255, 0]);
    let lin = to_u8(&img, ValueSpace::Linear);
    // sRGB(0.5) = 1.055·0.5^(1/2.4) − 0.055 = 0.73536 → 187.52 → 188
    // sRGB(0.001) = 0.01292 → 3.29 → 3
    assert_eq!(&lin[..6], &[188, 124, 255, 0, 255, 3]);
    for (i, &v) in img.rgb.iter().enumerate() {
        assert_eq!(enc[i] as u32, expected_code(v, ValueSpace::Encoded, 255.0), "{v}");
        assert_eq!(lin[i] as u32, expected_code(v, ValueSpace::Linear, 255.0), "{v}");
    }
}

#[test]
fn png8_decodes_to_exactly_the_expected_codes() {
    let img = sample_image();
    for space in [ValueSpace::Encoded, ValueSpace::Linear] {
        let bytes = encode(&img, space, OutputFormat::Png8).unwrap();
        let decoded = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap();
        let decoded = match decoded {
            image::DynamicImage::ImageRgb8(b) => b,
            other => panic!("expected RGB8, got {:?}", other.color()),
        };
        assert_eq!(decoded.dimensions(), (5, 3));
        let want: Vec<u8> = img
            .rgb
            .iter()
            .map(|&v| expected_code(v, space, 255.0) as u8)
            .collect();
        assert_eq!(decoded.as_raw(), &want, "{space:?}");
        assert_eq!(decoded.as_raw(), &to_u8(&img, space));
    }
}

#[test]
fn png16_decodes_to_exactly_the_expected_codes() {
    let img = sample_image();
    for space in [ValueSpace::Encoded, ValueSpace::Linear] {
        let bytes = encode(&img, space, OutputFormat::Png16).unwrap();
        let decoded = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap();
        let decoded = match decoded {
            image::DynamicImage::ImageRgb16(b) => b,
            other => panic!("expected RGB16, got {:?}", other.color()),
        };
        let want: Vec<u16> = img
            .rgb
            .iter()
            .map(|&v| expected_code(v, space, 65535.0) as u16)
            .collect();
        assert_eq!(decoded.as_raw(), &want, "{space:?}");
        assert_eq!(decoded.as_raw(), &to_u16(&img, space));
    }
    // 0.5 · 65535 = 32767.5 → 32768
    let half = RelitImage {
        width: 1,
        height: 1,
        rgb: vec![0.5, 2.0, 0.0],
    };
    assert_eq!(to_u16(&half, ValueSpace::Encoded), vec![32768, 65535, 0]);
}

#[test]
fn exr_round_trips_exactly_in_the_models_space() {
    let mut img = sample_image();
    img.rgb[3] = 3.25; // floats above 1 are kept, not clamped
    img.rgb[4] = 1e-30;
    for space in [ValueSpace::Encoded, ValueSpace::Linear] {
        let bytes = encode(&img, space, OutputFormat::Exr).unwrap();
        let read = exr::prelude::read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(Cursor::new(&bytes))
            .unwrap();
        let layer = &read.layer_data;
        assert_eq!((layer.size.width(), layer.size.height()), (5, 3));
        for (c, name) in ["R", "G", "B"].iter().enumerate() {
            let ch = layer
                .channel_data
                .list
                .iter()
                .find(|ch| ch.name == **name)
                .unwrap();
            let got: Vec<f32> = ch.sample_data.values_as_f32().collect();
            let want: Vec<f32> = img.rgb.iter().skip(c).step_by(3).copied().collect();
            assert_eq!(got, want, "channel {name} ({space:?})");
        }
    }
}

/// A smooth test image: JPEG's error there is small and predictable.
fn gradient(w: u32, h: u32) -> RelitImage {
    let mut rgb = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (x as f32 / (w - 1) as f32, y as f32 / (h - 1) as f32);
            rgb.extend_from_slice(&[0.1 + 0.8 * u, 0.2 + 0.6 * v, 0.5 + 0.3 * (u - v)]);
        }
    }
    RelitImage {
        width: w,
        height: h,
        rgb,
    }
}

#[test]
fn jpeg_at_quality_95_is_close_to_the_input() {
    let img = gradient(64, 48);
    let want = to_u8(&img, ValueSpace::Encoded);
    let bytes = encode(&img, ValueSpace::Encoded, OutputFormat::Jpeg { quality: 95 }).unwrap();
    assert_eq!(&bytes[..2], &[0xFF, 0xD8]);
    let decoded = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
        .unwrap()
        .to_rgb8();
    assert_eq!(decoded.dimensions(), (64, 48));
    let diffs: Vec<i32> = decoded
        .as_raw()
        .iter()
        .zip(&want)
        .map(|(&a, &b)| (a as i32 - b as i32).abs())
        .collect();
    let max = *diffs.iter().max().unwrap();
    let mean = diffs.iter().sum::<i32>() as f64 / diffs.len() as f64;
    assert!(max <= 4, "max error {max}");
    assert!(mean <= 1.0, "mean error {mean}");
    // a lower quality is lossier on the same image: the quality is honoured
    let low = encode(&img, ValueSpace::Encoded, OutputFormat::Jpeg { quality: 20 }).unwrap();
    assert!(low.len() < bytes.len());
}

#[test]
fn jpeg_quality_is_validated() {
    let img = gradient(8, 8);
    for q in [0u8, 101, 255] {
        assert!(matches!(
            encode(&img, ValueSpace::Encoded, OutputFormat::Jpeg { quality: q }),
            Err(ImageOutError::BadQuality(b)) if b == q
        ));
    }
}

#[test]
fn webp_is_lossless() {
    let img = sample_image();
    let bytes = encode(&img, ValueSpace::Linear, OutputFormat::Webp).unwrap();
    let decoded = image::load_from_memory_with_format(&bytes, image::ImageFormat::WebP)
        .unwrap()
        .to_rgb8();
    assert_eq!(decoded.as_raw(), &to_u8(&img, ValueSpace::Linear));
}

#[test]
fn malformed_images_are_errors() {
    let empty = RelitImage {
        width: 0,
        height: 4,
        rgb: vec![],
    };
    assert!(matches!(
        encode(&empty, ValueSpace::Encoded, OutputFormat::Png8),
        Err(ImageOutError::EmptyImage { width: 0, height: 4 })
    ));
    let short = RelitImage {
        width: 2,
        height: 2,
        rgb: vec![0.5; 11],
    };
    for f in [OutputFormat::Png8, OutputFormat::Exr, OutputFormat::Webp] {
        assert!(matches!(
            encode(&short, ValueSpace::Encoded, f),
            Err(ImageOutError::SizeMismatch {
                values: 11,
                expected: 12,
                ..
            })
        ));
    }
}
