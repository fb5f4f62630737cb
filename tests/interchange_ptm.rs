//! HP PTM import/export: round trip within the 8-bit bound, hand-made LRGB and
//! RGB fixtures (bottom-up rows, 8-bit units), strict header parsing, truncated
//! and absurd files rejected without panics.
#![allow(clippy::needless_range_loop)] // parallel arrays indexed by term and channel, as in the crate

use rand::{Rng, SeedableRng};
use relume::interchange::ptm::{self, read, read_header, write_lrgb, PtmError, PtmFormat};
use relume::interchange::InterchangeError;
use relume::model::lightset::hemisphere_gram;
use relume::model::{relight_float, FloatMaps, LightDir, Region};

fn random_maps(w: u32, h: u32, seed: u64) -> FloatMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let mut m = FloatMaps::zeros(w, h);
    for t in 0..m.texels() {
        let mut c = [
            rng.gen_range(0.0..1.0f32),
            rng.gen_range(0.0..1.0),
            rng.gen_range(0.0..1.0),
        ];
        c[rng.gen_range(0..3)] = 1.0; // relume's colour convention: max channel 1
        m.color[t * 3..t * 3 + 3].copy_from_slice(&c);
        let k = [
            rng.gen_range(-0.4..0.1f32),
            rng.gen_range(-0.4..0.1),
            rng.gen_range(-0.2..0.2),
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.5..0.5),
            rng.gen_range(0.2..1.0),
        ];
        m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
    }
    m
}

#[test]
fn write_then_read_is_within_the_8bit_bound() {
    let maps = random_maps(7, 5, 11);
    let bytes = write_lrgb(&maps).unwrap();
    let header = read_header(&bytes).unwrap();
    assert_eq!(header.format, PtmFormat::Lrgb);
    assert_eq!((header.width, header.height), (7, 5));
    assert_eq!(bytes.len() as u64, header.file_len());
    assert!(bytes.starts_with(b"PTM_1.2\nPTM_FORMAT_LRGB\n7\n5\n"));
    let back = read(&bytes).unwrap();
    assert_eq!((back.width, back.height), (7, 5));
    for t in 0..maps.texels() {
        for j in 0..6 {
            // a = 255 k is rounded to a step of scale_j: |Δk| ≤ scale_j / 2 / 255
            let bound = header.scale[j] as f64 / 2.0 / 255.0 * (1.0 + 1e-4) + 1e-7;
            let err = (back.coef[t * 6 + j] as f64 - maps.coef[t * 6 + j] as f64).abs();
            assert!(err <= bound, "texel {t} k{j}: error {err} > {bound}");
            // and the step is fine: about 1/254 of the plane's range in 8-bit units
            assert!(header.scale[j] < 255.0 * 1.1 / 254.0, "scale {}", header.scale[j]);
        }
        for c in 0..3 {
            let err = (back.color[t * 3 + c] - maps.color[t * 3 + c]).abs();
            assert!(err <= 0.5 / 255.0 + 1e-6, "texel {t} colour {c}: {err}");
        }
    }
    // the relit images agree to within the combined bound
    let light = LightDir::parse("0.3,-0.4,0.8").unwrap();
    let a = relight_float(&maps, Region::full(7, 5), &light, 1.0).unwrap();
    let b = relight_float(&back, Region::full(7, 5), &light, 1.0).unwrap();
    let f_bound: f64 = (0..6).map(|j| header.scale[j] as f64 / 2.0 / 255.0).sum::<f64>() + 0.5 / 255.0 * 1.5;
    for (x, y) in a.rgb.iter().zip(&b.rgb) {
        assert!(((x - y).abs() as f64) <= f_bound, "{x} vs {y}");
    }
}

#[test]
fn writing_renormalises_colour_and_keeps_the_product() {
    // base with max channel 0.5 (breaks the convention): written as max 1, k doubled
    let mut m = FloatMaps::zeros(1, 1);
    m.color.copy_from_slice(&[0.5, 0.25, 0.0]);
    m.coef.copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.8]);
    let back = read(&write_lrgb(&m).unwrap()).unwrap();
    assert_eq!(back.color, vec![1.0, 128.0 / 255.0, 0.0]); // 0.5 is code 128
    assert!((back.coef[5] - 0.4).abs() < 1e-6, "{}", back.coef[5]);
}

/// A 2×2 LRGB PTM written byte by byte. File rows are bottom first: file
/// pixels 0, 1 are relume's row 1, file pixels 2, 3 are row 0 (the top).
fn lrgb_fixture(header: &str) -> Vec<u8> {
    let mut f = header.as_bytes().to_vec();
    // coefficient bytes a0..a5 per pixel, in file order
    let coefs: [[u8; 6]; 4] = [
        [10, 20, 30, 40, 50, 60],     // file pixel 0 → texel (0, 1)
        [11, 21, 31, 41, 51, 61],     // file pixel 1 → texel (1, 1)
        [200, 0, 128, 255, 100, 250], // file pixel 2 → texel (0, 0)
        [1, 2, 3, 4, 5, 6],           // file pixel 3 → texel (1, 0)
    ];
    for c in coefs {
        f.extend_from_slice(&c);
    }
    let rgb: [[u8; 3]; 4] = [[100, 50, 25], [0, 0, 0], [255, 128, 0], [51, 102, 204]];
    for c in rgb {
        f.extend_from_slice(&c);
    }
    f
}

const SCALES: [f64; 6] = [0.5, 1.0, 2.0, 0.25, 1.0, 2.0];
const BIASES: [f64; 6] = [10.0, 0.0, 3.0, 0.0, 128.0, 0.0];

#[test]
fn hand_made_lrgb_fixture_reads_bottom_up_in_8bit_units() {
    let ptm = lrgb_fixture("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n0.5 1 2 0.25 1 2\n10 0 3 0 128 0\n");
    let header = read_header(&ptm).unwrap();
    assert_eq!(header.scale, [0.5, 1.0, 2.0, 0.25, 1.0, 2.0]);
    assert_eq!(header.bias, [10, 0, 3, 0, 128, 0]);
    let m = read(&ptm).unwrap();
    assert_eq!((m.width, m.height), (2, 2));

    // texel (0, 0), the top-left, comes from the LAST row block: file pixel 2
    let raw = [200.0, 0.0, 128.0, 255.0, 100.0, 250.0];
    for j in 0..6 {
        // rgb max is 255: k = a / 255 with a = (raw − bias) · scale
        let want = (raw[j] - BIASES[j]) * SCALES[j] / 255.0;
        assert!(
            (m.coef[j] as f64 - want).abs() < 1e-6,
            "k{j}: {} vs {want}",
            m.coef[j]
        );
    }
    assert_eq!(&m.color[0..3], &[1.0, 128.0 / 255.0, 0.0]);

    // texel (0, 1) is file pixel 0; its rgb max is 100, so base = rgb/100, k = a/255 · 100/255
    let t = 2;
    assert_eq!(&m.color[t * 3..t * 3 + 3], &[1.0, 0.5, 0.25]);
    let raw0 = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0];
    for j in 0..6 {
        let want = (raw0[j] - BIASES[j]) * SCALES[j] / 255.0 * 100.0 / 255.0;
        assert!((m.coef[t * 6 + j] as f64 - want).abs() < 1e-6, "k{j}");
    }
    // texel (1, 1) is black: base 0, coefficients kept (a / 255)
    assert_eq!(&m.color[9..12], &[0.0, 0.0, 0.0]);
    assert!((m.coef[18] as f64 - (11.0 - 10.0) * 0.5 / 255.0).abs() < 1e-7);

    // relighting reproduces the viewer: byte = L · rgb / 255, L = Σ a_j basis_j
    let light = LightDir::parse("0.6,-0.3,0.7").unwrap();
    let b = light.basis();
    let img = relight_float(&m, Region::full(2, 2), &light, 1.0).unwrap();
    let files: [([f64; 6], [f64; 3]); 4] = [
        (raw0, [100.0, 50.0, 25.0]),
        ([11.0, 21.0, 31.0, 41.0, 51.0, 61.0], [0.0; 3]),
        (raw, [255.0, 128.0, 0.0]),
        ([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [51.0, 102.0, 204.0]),
    ];
    for (p, (raw, rgb)) in files.iter().enumerate() {
        let l: f64 = (0..6).map(|j| (raw[j] - BIASES[j]) * SCALES[j] * b[j]).sum();
        let (x, y) = (p % 2, 1 - p / 2);
        for c in 0..3 {
            let viewer_byte = (l * rgb[c] / 255.0).max(0.0);
            let ours = img.rgb[(y * 2 + x) * 3 + c] as f64 * 255.0;
            assert!(
                (ours - viewer_byte).abs() < 1e-3,
                "pixel {p} c{c}: {ours} vs {viewer_byte}"
            );
        }
    }
}

#[test]
fn header_layout_variants_read_the_same() {
    let reference = read(&lrgb_fixture(
        "PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n0.5 1 2 0.25 1 2\n10 0 3 0 128 0\n",
    ))
    .unwrap();
    for header in [
        // width and height on one line, as PTMlib writes it
        "PTM_1.2\nPTM_FORMAT_LRGB\n2 2\n0.5 1 2 0.25 1 2\n10 0 3 0 128 0\n",
        // one value per line, CRLF line ends, trailing spaces before the last break
        "PTM_1.2\r\nPTM_FORMAT_LRGB\r\n2\r\n2\r\n0.5\r\n1\r\n2\r\n0.25\r\n1\r\n2\r\n10\r\n0\r\n3\r\n0\r\n128\r\n0 \t\r\n",
        // scales and biases on one line, exponent notation
        "PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n5e-1 1.0 2 0.25 1 2.0e0 10 0 3 0 128 0   \n",
    ] {
        let m = read(&lrgb_fixture(header)).unwrap_or_else(|e| panic!("{header:?}: {e}"));
        assert_eq!(m, reference, "{header:?}");
    }
}

#[test]
fn hand_made_rgb_fixture_is_factored_into_colour_and_luminance() {
    // 1×2 PTM_FORMAT_RGB: blocks R, G, B, each bottom row first.
    // Texel (0, 1) (file row 0) is exactly rank 1: G = R / 2, B = 0.
    // Texel (0, 0) (file row 1) is a general 6×3 matrix.
    let r0 = [100u8, 40, 20, 60, 80, 200];
    let g0 = [50u8, 20, 10, 30, 40, 100];
    let b0 = [0u8; 6];
    let top: [[u8; 6]; 3] = [
        [30, 60, 90, 120, 150, 180],
        [200, 10, 20, 5, 99, 250],
        [7, 77, 17, 170, 0, 120],
    ];
    let mut f = b"PTM_1.2\nPTM_FORMAT_RGB\n1\n2\n1 1 1 1 1 1\n0 0 0 0 0 0\n".to_vec();
    for (bottom, upper) in [(r0, top[0]), (g0, top[1]), (b0, top[2])] {
        f.extend_from_slice(&bottom); // file row 0 → relume row 1
        f.extend_from_slice(&upper); // file row 1 → relume row 0
    }
    let m = read(&f).unwrap();
    assert_eq!((m.width, m.height), (1, 2));
    // rank 1: base = (1, 0.5, 0), k = R / 255 (scale 1, bias 0, 8-bit units)
    let t = 1;
    for (c, want) in [1.0f32, 0.5, 0.0].iter().enumerate() {
        assert!((m.color[t * 3 + c] - want).abs() < 1e-6, "{:?}", &m.color[3..6]);
    }
    for j in 0..6 {
        let want = r0[j] as f32 / 255.0;
        assert!((m.coef[t * 6 + j] - want).abs() < 1e-6, "k{j}");
    }
    // general texel: base is the top eigenvector of S = KᵀGK, k = K base / |base|²
    let k: [[f64; 6]; 3] = std::array::from_fn(|c| std::array::from_fn(|j| top[c][j] as f64 / 255.0));
    let g = hemisphere_gram();
    let s = nalgebra::Matrix3::from_fn(|c, d| {
        let kc = nalgebra::SVector::<f64, 6>::from_fn(|j, _| k[c][j]);
        let kd = nalgebra::SVector::<f64, 6>::from_fn(|j, _| k[d][j]);
        (kc.transpose() * g * kd)[0]
    });
    let eig = nalgebra::SymmetricEigen::new(s);
    let i = eig.eigenvalues.imax();
    let v = eig.eigenvectors.column(i).into_owned();
    let v = if v.sum() < 0.0 { -v } else { v };
    let v = v / v.max();
    let base = [m.color[0] as f64, m.color[1] as f64, m.color[2] as f64];
    for c in 0..3 {
        assert!((base[c] - v[c]).abs() < 1e-5, "{base:?} vs {v}");
    }
    assert_eq!(base.iter().cloned().fold(0.0, f64::max), 1.0);
    let n2: f64 = base.iter().map(|b| b * b).sum();
    for j in 0..6 {
        let want: f64 = (0..3).map(|c| base[c] * k[c][j]).sum::<f64>() / n2;
        assert!((m.coef[j] as f64 - want).abs() < 1e-5, "k{j}");
    }
}

fn valid_small() -> Vec<u8> {
    lrgb_fixture("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n0.5 1 2 0.25 1 2\n10 0 3 0 128 0\n")
}

#[test]
fn every_truncation_and_any_extra_byte_is_an_error() {
    let full = valid_small();
    assert!(read(&full).is_ok());
    for cut in 0..full.len() {
        assert!(read(&full[..cut]).is_err(), "cut at {cut} was accepted");
    }
    let mut longer = full.clone();
    longer.push(0);
    assert!(matches!(
        read(&longer),
        Err(PtmError::BodyLength {
            expected: 36,
            found: 37,
            ..
        })
    ));
    let body_cut = read(&full[..full.len() - 1]).unwrap_err();
    assert_eq!(
        body_cut,
        PtmError::BodyLength {
            width: 2,
            height: 2,
            format: "PTM_FORMAT_LRGB",
            expected: 36,
            found: 35
        }
    );
}

#[test]
fn absurd_sizes_are_rejected_from_the_header() {
    let with_size =
        |w: &str, h: &str| format!("PTM_1.2\nPTM_FORMAT_LRGB\n{w}\n{h}\n1 1 1 1 1 1\n0 0 0 0 0 0\n");
    assert!(matches!(
        read(with_size("65536", "65536").as_bytes()),
        Err(PtmError::TooLarge {
            width: 65536,
            height: 65536
        })
    ));
    assert!(matches!(
        read(with_size("16385", "16384").as_bytes()),
        Err(PtmError::TooLarge { .. })
    ));
    assert!(matches!(
        read(with_size("0", "5").as_bytes()),
        Err(PtmError::EmptySize { width: 0, height: 5 })
    ));
    assert!(matches!(
        read(with_size("4294967296", "1").as_bytes()),
        Err(PtmError::BadNumber { field: "width", .. })
    ));
    assert!(matches!(
        read(with_size("-3", "1").as_bytes()),
        Err(PtmError::BadNumber { field: "width", .. })
    ));
    // the largest accepted size with a tiny body: a length error, not an allocation
    assert!(matches!(
        read(with_size("16384", "16384").as_bytes()),
        Err(PtmError::BodyLength {
            expected: 2415919104,
            found: 0,
            ..
        })
    ));
}

#[test]
fn header_errors_name_the_problem() {
    let h = |s: &str| read_header(s.as_bytes());
    assert!(matches!(
        h("PTM_1.1\nPTM_FORMAT_LRGB\n"),
        Err(PtmError::NotPtm { .. })
    ));
    assert!(matches!(h(""), Err(PtmError::NotPtm { .. })));
    assert!(matches!(h("\u{89}PNG\r\n"), Err(PtmError::NotPtm { .. })));
    assert_eq!(
        h("PTM_1.2\nPTM_FORMAT_JPEGLS_LRGB\n2\n2\n"),
        Err(PtmError::UnsupportedFormat("PTM_FORMAT_JPEGLS_LRGB".to_string()))
    );
    assert_eq!(
        h("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n1 1 1"),
        Err(PtmError::TruncatedHeader { field: "scale a3" })
    );
    for bad in ["nan", "inf", "-infinity", "1e39", "0x10", "1,5"] {
        let text = format!("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n1 1 {bad} 1 1 1\n0 0 0 0 0 0\n");
        assert!(
            matches!(
                h(&text),
                Err(PtmError::BadNumber {
                    field: "scale a2",
                    ..
                })
            ),
            "{bad}: {:?}",
            h(&text)
        );
    }
    let frac_bias = h("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n1 1 1 1 1 1\n0 0 0 1.5 0 0\n");
    assert!(matches!(
        frac_bias,
        Err(PtmError::BadNumber {
            field: "bias a3",
            offset: 46,
            ..
        })
    ));
    assert_eq!(
        h("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n1 1 1 1 1 1\n0 0 0 0 0 0"),
        Err(PtmError::NoHeaderEnd { offset: 51 })
    );
    assert!(matches!(
        h("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n1 1 1 1 1 3e38\n0 0 0 0 0 200\n"),
        Err(PtmError::CoefficientRange { term: 5, .. })
    ));
    let long = format!("PTM_1.2\nPTM_FORMAT_LRGB\n{}\n", "9".repeat(100));
    assert!(matches!(
        h(&long),
        Err(PtmError::TokenTooLong { field: "width", .. })
    ));
    let padded = format!("PTM_1.2\nPTM_FORMAT_LRGB\n2\n2\n{}", " ".repeat(5000));
    assert_eq!(h(&padded), Err(PtmError::HeaderTooLong));
    // messages say what is wrong
    let msg = h("PTM_1.2\nPTM_FORMAT_LRGB\nabc\n2\n").unwrap_err().to_string();
    assert!(msg.contains("width") && msg.contains("abc"), "{msg}");
}

#[test]
fn mutated_files_never_panic() {
    let valid = valid_small();
    let maps = write_lrgb(&random_maps(3, 2, 5)).unwrap();
    let mut rng = rand::rngs::SmallRng::seed_from_u64(99);
    for _ in 0..3000 {
        let mut f = if rng.gen_bool(0.5) {
            valid.clone()
        } else {
            maps.clone()
        };
        for _ in 0..rng.gen_range(1..4) {
            let i = rng.gen_range(0..f.len());
            match rng.gen_range(0..3) {
                0 => f[i] = rng.gen(),
                1 => {
                    f.remove(i);
                }
                _ => f.insert(i, b"0123456789 \n-.e"[rng.gen_range(0..15)]),
            }
        }
        let _ = read_header(&f);
        let _ = read(&f);
    }
    for _ in 0..500 {
        let n = rng.gen_range(0..200);
        let f: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
        assert!(read(&f).is_err());
    }
}

#[test]
fn bad_maps_are_refused_on_export() {
    let mut m = FloatMaps::zeros(2, 2);
    m.coef.pop();
    assert!(matches!(write_lrgb(&m), Err(PtmError::BadMaps(_))));
    assert!(matches!(
        write_lrgb(&FloatMaps::zeros(0, 3)),
        Err(PtmError::BadMaps(_))
    ));
    // non-finite values do not break the file: NaN maps to the code of 0
    let mut m = random_maps(2, 1, 3);
    m.coef[1] = f32::NAN;
    m.color[0] = f32::NAN;
    let back = read(&write_lrgb(&m).unwrap()).unwrap();
    assert!(back.coef.iter().chain(&back.color).all(|v| v.is_finite()));
}

#[test]
fn files_round_trip_and_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("surface.ptm");
    let maps = random_maps(4, 3, 8);
    ptm::write_lrgb_file(&maps, &path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), write_lrgb(&maps).unwrap());
    assert_eq!(
        ptm::read_file(&path).unwrap(),
        read(&write_lrgb(&maps).unwrap()).unwrap()
    );

    let truncated = dir.path().join("cut.ptm");
    let bytes = write_lrgb(&maps).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() - 5]).unwrap();
    let err = ptm::read_file(&truncated).unwrap_err();
    assert!(matches!(
        &err,
        InterchangeError::Ptm {
            source: PtmError::BodyLength { .. },
            ..
        }
    ));
    assert!(err.to_string().contains("cut.ptm"), "{err}");

    let missing = ptm::read_file(&dir.path().join("none.ptm")).unwrap_err();
    assert!(matches!(missing, InterchangeError::Io { .. }));
    assert!(missing.to_string().contains("none.ptm"), "{missing}");

    let nowhere = dir.path().join("no/dir/x.ptm");
    assert!(ptm::write_lrgb_file(&maps, &nowhere).is_err());
    assert!(!nowhere.exists());
}
