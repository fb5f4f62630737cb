//! Map export: the nine-channel float EXR and the PNG folder (color.png,
//! coef_012.png, coef_345.png, maps.json) round-trip exactly.

use std::io::Cursor;

use exr::prelude::{ReadChannels, ReadLayers};
use std::path::Path;

use rand::{Rng, SeedableRng};
use relume::codec::image_out::{encode, OutputFormat};
use relume::interchange::exr_maps::CHANNELS;
use relume::interchange::png_maps::{COEF_012_FILE, COEF_345_FILE, COLOR_FILE, MANIFEST_FILE};
use relume::interchange::{
    decode_exr_maps, encode_exr_maps, read_exr_maps, read_png_maps, write_exr, write_png_maps,
    write_png_maps_float, InterchangeError, PngMapsManifest,
};
use relume::model::{Bits, FloatMaps, RelitImage, ValueSpace};

fn random_maps(w: u32, h: u32, seed: u64) -> FloatMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut m = FloatMaps::zeros(w, h);
    for v in m.color.iter_mut() {
        *v = rng.gen_range(0.0..=1.0);
    }
    for v in m.coef.iter_mut() {
        *v = rng.gen_range(-3.0..3.0);
    }
    m
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn exr_maps_round_trip_exactly_with_named_channels() {
    let mut maps = random_maps(9, 7, 1);
    maps.coef[0] = 1e30;
    maps.coef[1] = -1e-30;
    let bytes = encode_exr_maps(&maps).unwrap();
    assert_eq!(decode_exr_maps(&bytes).unwrap(), maps);

    // the file really has the nine channels, holding what they say
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(&bytes))
        .unwrap();
    let names: Vec<String> = image
        .layer_data
        .channel_data
        .list
        .iter()
        .map(|c| c.name.to_string())
        .collect();
    let mut want: Vec<String> = CHANNELS.iter().map(|s| s.to_string()).collect();
    want.sort();
    let mut got = names.clone();
    got.sort();
    assert_eq!(got, want);
    let k4 = image
        .layer_data
        .channel_data
        .list
        .iter()
        .find(|c| c.name.to_string() == "k4")
        .unwrap();
    let texel = 2 * 9 + 5; // (5, 2)
    assert_eq!(
        k4.sample_data.value_by_flat_index(texel).to_f32(),
        maps.coef[texel * 6 + 4]
    );

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("maps.exr");
    write_exr(&maps, &path).unwrap();
    assert_eq!(read_exr_maps(&path).unwrap(), maps);
    assert_eq!(entries(dir.path()), vec!["maps.exr"]);
}

#[test]
fn exr_without_the_coefficient_channels_is_refused() {
    let rgb = RelitImage {
        width: 2,
        height: 2,
        rgb: vec![0.5; 12],
    };
    let bytes = encode(&rgb, ValueSpace::Linear, OutputFormat::Exr).unwrap();
    let err = decode_exr_maps(&bytes).unwrap_err();
    assert!(matches!(err, InterchangeError::Invalid { .. }), "{err:?}");
    assert!(err.to_string().contains("'k0'"), "{err}");
    assert!(matches!(
        decode_exr_maps(b"not an exr at all"),
        Err(InterchangeError::Exr { .. })
    ));
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.exr");
    let err = read_exr_maps(&missing).unwrap_err();
    assert!(err.to_string().contains("missing.exr"), "{err}");
    // a failed write leaves nothing behind
    let mut bad = random_maps(2, 2, 3);
    bad.color.pop();
    let target = dir.path().join("bad.exr");
    assert!(matches!(
        write_exr(&bad, &target),
        Err(InterchangeError::BadMaps { .. })
    ));
    assert!(entries(dir.path()).is_empty());
}

#[test]
fn exr_with_non_finite_values_is_refused() {
    let mut maps = random_maps(2, 2, 4);
    maps.coef[7] = f32::NAN;
    let bytes = encode_exr_maps(&maps).unwrap();
    let err = decode_exr_maps(&bytes).unwrap_err();
    assert!(
        err.to_string().contains("k1") && err.to_string().contains("(1, 0)"),
        "{err}"
    );
}

#[test]
fn png_maps_hold_the_codes_exactly_at_both_depths() {
    for bits in [Bits::B8, Bits::B16] {
        let q = random_maps(6, 5, 2).quantise(bits);
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("nested/export");
        write_png_maps(&q, &out).unwrap();
        assert_eq!(
            entries(&out),
            vec![COEF_012_FILE, COEF_345_FILE, COLOR_FILE, MANIFEST_FILE]
        );
        let back = read_png_maps(&out).unwrap();
        assert_eq!(back, q, "{bits:?}");

        // the channel layout as documented: coef_345 B = k5, colour G = base G
        let img = image::open(out.join(COEF_345_FILE)).unwrap();
        let color = image::open(out.join(COLOR_FILE)).unwrap();
        let t = 3 * 6 + 4; // texel (4, 3)
        match (bits, img, color) {
            (Bits::B8, image::DynamicImage::ImageRgb8(c), image::DynamicImage::ImageRgb8(col)) => {
                assert_eq!(c.get_pixel(4, 3)[2] as u16, q.coef[t * 6 + 5]);
                assert_eq!(col.get_pixel(4, 3)[1] as u16, q.color[t * 3 + 1]);
            }
            (Bits::B16, image::DynamicImage::ImageRgb16(c), image::DynamicImage::ImageRgb16(col)) => {
                assert_eq!(c.get_pixel(4, 3)[2], q.coef[t * 6 + 5]);
                assert_eq!(col.get_pixel(4, 3)[1], q.color[t * 3 + 1]);
            }
            (b, i, _) => panic!("{b:?}: unexpected PNG type {:?}", i.color()),
        }

        // maps.json tells how to decode them
        let manifest: PngMapsManifest =
            serde_json::from_slice(&std::fs::read(out.join(MANIFEST_FILE)).unwrap()).unwrap();
        assert_eq!(manifest.bits, bits);
        assert_eq!((manifest.width, manifest.height), (6, 5));
        assert_eq!(manifest.planes[4].name, "k4");
        assert_eq!(manifest.planes[4].file, COEF_345_FILE);
        assert_eq!(manifest.planes[4].channel, "G");
        assert_eq!(manifest.planes[4].scale, q.params.coef[4].scale);
        assert_eq!(manifest.planes[4].bias, q.params.coef[4].bias);
        let code = q.coef[t * 6 + 4];
        let decoded = (code as f32 - manifest.planes[4].bias) * manifest.planes[4].scale;
        assert_eq!(decoded, q.dequantise().coef[t * 6 + 4]);
    }
}

#[test]
fn float_maps_are_quantised_to_8_bits_within_half_a_step() {
    let maps = random_maps(4, 4, 9);
    let dir = tempfile::tempdir().unwrap();
    let q = write_png_maps_float(&maps, dir.path()).unwrap();
    assert_eq!(q.params.bits, Bits::B8);
    let back = read_png_maps(dir.path()).unwrap().dequantise();
    for (i, (a, b)) in maps.coef.iter().zip(&back.coef).enumerate() {
        let s = q.params.coef[i % 6].scale;
        assert!((a - b).abs() <= s * 0.5 * (1.0 + 1e-4), "{i}: {a} vs {b}");
    }
    for (a, b) in maps.color.iter().zip(&back.color) {
        assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6);
    }
}

#[test]
fn inconsistent_folders_are_refused() {
    let q = random_maps(3, 2, 5).quantise(Bits::B8);
    let dir = tempfile::tempdir().unwrap();
    write_png_maps(&q, dir.path()).unwrap();
    let manifest_path = dir.path().join(MANIFEST_FILE);
    let original = std::fs::read_to_string(&manifest_path).unwrap();

    // a size that disagrees with the PNGs
    let mut m: PngMapsManifest = serde_json::from_str(&original).unwrap();
    m.width = 4;
    std::fs::write(&manifest_path, serde_json::to_vec(&m).unwrap()).unwrap();
    let err = read_png_maps(dir.path()).unwrap_err();
    assert!(matches!(err, InterchangeError::Invalid { .. }), "{err:?}");
    assert!(err.to_string().contains(COLOR_FILE), "{err}");

    // a bit depth that disagrees with the PNGs
    let mut m: PngMapsManifest = serde_json::from_str(&original).unwrap();
    m.bits = Bits::B16;
    std::fs::write(&manifest_path, serde_json::to_vec(&m).unwrap()).unwrap();
    assert!(matches!(
        read_png_maps(dir.path()),
        Err(InterchangeError::Invalid { .. })
    ));

    // planes out of order
    let mut m: PngMapsManifest = serde_json::from_str(&original).unwrap();
    m.planes.swap(0, 1);
    std::fs::write(&manifest_path, serde_json::to_vec(&m).unwrap()).unwrap();
    assert!(matches!(
        read_png_maps(dir.path()),
        Err(InterchangeError::Invalid { .. })
    ));

    // not JSON
    std::fs::write(&manifest_path, b"{ nope").unwrap();
    let err = read_png_maps(dir.path()).unwrap_err();
    assert!(matches!(err, InterchangeError::Manifest { .. }));
    assert!(err.to_string().contains(MANIFEST_FILE), "{err}");

    // a missing PNG
    std::fs::write(&manifest_path, &original).unwrap();
    std::fs::remove_file(dir.path().join(COEF_012_FILE)).unwrap();
    let err = read_png_maps(dir.path()).unwrap_err();
    assert!(matches!(err, InterchangeError::Io { .. }));
    assert!(err.to_string().contains(COEF_012_FILE), "{err}");
}

#[test]
fn codes_beyond_the_bit_depth_are_refused() {
    let mut q = random_maps(2, 2, 6).quantise(Bits::B8);
    q.coef[3] = 256;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    assert!(matches!(
        write_png_maps(&q, &out),
        Err(InterchangeError::BadMaps { .. })
    ));
    assert!(!out.exists());
}
