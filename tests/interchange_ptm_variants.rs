//! The PTM variants beyond uncompressed LRGB/RGB: PTM_FORMAT_JPEG_LRGB and
//! PTM_FORMAT_JPEG_RGB (tables, prediction with and without plane inversion,
//! decoding order, side information, bottom-up JPEG rows) and PTM_FORMAT_LUM,
//! each built here byte by byte from the format description with known codes;
//! relume's own JPEG_LRGB export read back; hostile JPEG PTMs refused with the
//! problem named.
#![allow(clippy::needless_range_loop)] // planes, texels and terms are parallel arrays

use relume::interchange::ptm::{read, read_header, PtmError, PtmFormat};
use relume::interchange::ptm_jpeg::write_jpeg_lrgb;
use relume::model::{relight_float, FloatMaps, LightDir, Region};

/// A 16×16 plane whose four 8×8 blocks hold `v[0]` (file rows 0..8, left),
/// `v[1]` (rows 0..8, right), `v[2]`, `v[3]` (rows 8..16). Block-constant
/// planes survive baseline JPEG at quality 100 exactly (DC only, step 1).
fn blocks(v: [u8; 4]) -> Vec<u8> {
    let mut p = vec![0u8; 256];
    for r in 0..16 {
        for x in 0..16 {
            p[r * 16 + x] = v[(r / 8) * 2 + x / 8];
        }
    }
    p
}

fn gray_jpeg(plane: &[u8], w: u16, h: u16, quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(plane, w, h, jpeg_encoder::ColorType::Luma)
        .unwrap();
    out
}

fn line<T: ToString>(v: &[T]) -> String {
    v.iter().map(T::to_string).collect::<Vec<_>>().join(" ")
}

/// One JPEG plane as stored: the JPEG stream plus its side information.
struct Stored {
    jpeg: Vec<u8>,
    side: Vec<u8>,
}

#[allow(clippy::too_many_arguments)]
fn jpeg_ptm(
    format: &str,
    w: u32,
    h: u32,
    scale: &[f32; 6],
    bias: &[i32; 6],
    transforms: &[i32],
    order: &[i32],
    reference: &[i32],
    planes: &[Stored],
) -> Vec<u8> {
    let n = planes.len();
    let zeros = line(&vec![0; n]);
    let sizes: Vec<usize> = planes.iter().map(|p| p.jpeg.len()).collect();
    let sides: Vec<usize> = planes.iter().map(|p| p.side.len()).collect();
    let mut out = format!(
        "PTM_1.2\n{format}\n{w}\n{h}\n{}\n{}\n100\n{}\n{zeros}\n{zeros}\n{}\n{}\n{}\n{}\n",
        line(scale),
        line(bias),
        line(transforms),
        line(order),
        line(reference),
        line(&sizes),
        line(&sides)
    )
    .into_bytes();
    for p in planes {
        out.extend_from_slice(&p.jpeg);
        out.extend_from_slice(&p.side);
    }
    out
}

const SCALE: [f32; 6] = [0.5, 1.0, 2.0, 0.25, 1.0, 2.0];
const BIAS: [i32; 6] = [10, 0, 3, 0, 128, 0];

/// The texel index (relume's, row 0 at the top) of file row r, column x.
fn texel(r: usize, x: usize, w: usize, h: usize) -> usize {
    (h - 1 - r) * w + x
}

/// The stored (final) codes of the JPEG_LRGB fixture, per plane, per file texel.
fn lrgb_codes() -> Vec<Vec<u8>> {
    let mut planes: Vec<Vec<u8>> = [
        [200, 10, 128, 60],
        [0, 255, 40, 90],
        [128, 130, 7, 250],
        [255, 100, 30, 0],
        [100, 160, 128, 20],
        [250, 60, 180, 120],
        [255, 40, 100, 8],
        [128, 255, 50, 8],
        [0, 30, 100, 8],
    ]
    .into_iter()
    .map(blocks)
    .collect();
    // one texel the JPEG cannot hold, restored by side information
    planes[5][3 * 16 + 2] = 17;
    planes
}

fn build_jpeg_lrgb() -> Vec<u8> {
    let codes = lrgb_codes();
    // plane 1 predicted from plane 0; plane 2 from plane 1 with inversion;
    // plane 6 (R) from plane 7 (G), decoded before it: the order runs the
    // colour planes backwards.
    let reference = [-1, 0, 1, -1, -1, -1, 7, -1, -1];
    let transforms = [0, 0, 1, 0, 0, 0, 0, 0, 0];
    let order = [0, 1, 2, 3, 4, 5, 8, 7, 6];
    let mut stored = Vec::new();
    for i in 0..9 {
        let coded: Vec<u8> = match reference[i] {
            -1 => codes[i].clone(),
            r => codes[i]
                .iter()
                .zip(&codes[r as usize])
                .map(|(&v, &rv)| {
                    let rv = if transforms[i] == 1 { 255 - rv } else { rv };
                    v.wrapping_sub(rv).wrapping_add(128)
                })
                .collect(),
        };
        let mut plane = coded;
        let mut side = Vec::new();
        if i == 5 {
            // the JPEG carries the block value; the side record restores texel 50
            plane[3 * 16 + 2] = 250;
            side.extend_from_slice(&(3u32 * 16 + 2).to_be_bytes());
            side.push(17);
        }
        stored.push(Stored {
            jpeg: gray_jpeg(&plane, 16, 16, 100),
            side,
        });
    }
    jpeg_ptm(
        "PTM_FORMAT_JPEG_LRGB",
        16,
        16,
        &SCALE,
        &BIAS,
        &transforms,
        &order,
        &reference,
        &stored,
    )
}

/// The viewer's output for an LRGB texel in [0, 1] units, before its 8-bit
/// clamp at 1 (relume's float relighting clamps only at 0): max(0, L · rgb / 255²).
fn viewer_lrgb(a: &[u8], rgb: &[u8], light: &LightDir) -> [f64; 3] {
    let b = light.basis();
    let l: f64 = (0..6)
        .map(|j| (a[j] as f64 - BIAS[j] as f64) * SCALE[j] as f64 * b[j])
        .sum();
    std::array::from_fn(|c| (l * rgb[c] as f64 / 255.0 / 255.0).max(0.0))
}

fn lights() -> Vec<LightDir> {
    vec![
        LightDir::new(0.0, 0.0, 1.0).unwrap(),
        LightDir::new(0.5, 0.3, 0.81).unwrap(),
        LightDir::new(-0.6, 0.2, 0.77).unwrap(),
        LightDir::new(0.1, -0.7, 0.7).unwrap(),
    ]
}

fn relit(maps: &FloatMaps, light: &LightDir) -> Vec<f32> {
    relight_float(maps, Region::full(maps.width, maps.height), light, 1.0)
        .unwrap()
        .rgb
}

#[test]
fn jpeg_lrgb_built_from_the_format_relights_as_its_codes() {
    let ptm = build_jpeg_lrgb();
    let header = read_header(&ptm).unwrap();
    assert_eq!(header.format, PtmFormat::JpegLrgb);
    assert_eq!(header.file_len(), ptm.len() as u64);
    let tables = header.jpeg.as_ref().unwrap();
    assert_eq!(tables.quality, 100);
    assert_eq!(tables.reference[2], Some(1));
    let maps = read(&ptm).unwrap();
    let codes = lrgb_codes();
    let (w, h) = (16, 16);
    for light in lights() {
        let got = relit(&maps, &light);
        for r in 0..h {
            for x in 0..w {
                let f = r * w + x;
                let a: Vec<u8> = (0..6).map(|j| codes[j][f]).collect();
                let rgb: Vec<u8> = (6..9).map(|j| codes[j][f]).collect();
                let want = viewer_lrgb(&a, &rgb, &light);
                let t = texel(r, x, w, h);
                for c in 0..3 {
                    let d = (got[t * 3 + c] as f64 - want[c]).abs();
                    // the codes are exact; only f32 arithmetic differs
                    assert!(
                        d < 1e-5,
                        "file row {r} col {x} ch {c}: {} vs {}",
                        got[t * 3 + c],
                        want[c]
                    );
                }
            }
        }
    }
    // the side-information texel: a5 = 17, at file row 3, column 2
    let t = texel(3, 2, w, h);
    let top = 255.0f64; // rgb (255, 128, 0) of block 0
    let want_k5 = (17.0 - BIAS[5] as f64) * SCALE[5] as f64 / 255.0 * top / 255.0;
    assert!((maps.coef[t * 6 + 5] as f64 - want_k5).abs() < 1e-6);
}

#[test]
fn jpeg_rgb_built_from_the_format_relights_per_channel() {
    // K[c][j] = base_c · (q_j − bias_j) · scale_j with base (1, 1/2, 1/4):
    // a rank-1 texel, which the import's colour × luminance factor keeps exactly.
    let bias = [128, 128, 128, 128, 128, 128];
    let scale = [0.5f32, 0.5, 0.25, 1.0, 1.0, 1.5];
    let m: [[i32; 4]; 6] = [
        [-20, 4, 8, -8],
        [-12, 0, 4, -24],
        [4, -4, 0, 8],
        [28, -16, 20, 0],
        [-8, 24, -28, 12],
        [28, 20, 12, 16],
    ];
    let base = [4, 2, 1]; // divided by 4 below
    let mut stored = Vec::new();
    let mut codes = vec![vec![0u8; 256]; 18];
    for c in 0..3 {
        for j in 0..6 {
            let v: [u8; 4] = std::array::from_fn(|b| (128 + m[j][b] * base[c] / 4) as u8);
            codes[c * 6 + j] = blocks(v);
            stored.push(Stored {
                jpeg: gray_jpeg(&codes[c * 6 + j], 16, 16, 100),
                side: vec![],
            });
        }
    }
    let order: Vec<i32> = (0..18).collect();
    let ptm = jpeg_ptm(
        "PTM_FORMAT_JPEG_RGB",
        16,
        16,
        &scale,
        &bias,
        &[0; 18],
        &order,
        &[-1; 18],
        &stored,
    );
    assert_eq!(read_header(&ptm).unwrap().format, PtmFormat::JpegRgb);
    let maps = read(&ptm).unwrap();
    for light in lights() {
        let b = light.basis();
        let got = relit(&maps, &light);
        for r in 0..16 {
            for x in 0..16 {
                let f = r * 16 + x;
                let t = texel(r, x, 16, 16);
                for c in 0..3 {
                    let want: f64 = (0..6)
                        .map(|j| (codes[c * 6 + j][f] as f64 - 128.0) * scale[j] as f64 * b[j])
                        .sum::<f64>()
                        / 255.0;
                    let want = want.max(0.0);
                    let d = (got[t * 3 + c] as f64 - want).abs();
                    assert!(d < 1e-5, "row {r} col {x} ch {c}: {} vs {want}", got[t * 3 + c]);
                }
            }
        }
    }
}

#[test]
fn lum_reads_six_coefficients_a_texel_with_white_colour() {
    // 3×2, rows bottom-up: file row 0 is relume's row 1
    let mut ptm = b"PTM_1.2\nPTM_FORMAT_LUM\n3\n2\n0.5 1 2 0.25 1 2\n10 0 3 0 128 0\n".to_vec();
    let body: Vec<u8> = (0..36).map(|i| (i * 7 + 3) as u8).collect();
    ptm.extend_from_slice(&body);
    let header = read_header(&ptm).unwrap();
    assert_eq!(header.format, PtmFormat::Lum);
    assert_eq!(header.body_len(), 36);
    let maps = read(&ptm).unwrap();
    assert!(maps.color.iter().all(|&c| c == 1.0));
    for r in 0..2 {
        for x in 0..3 {
            let t = texel(r, x, 3, 2);
            for j in 0..6 {
                let q = body[(r * 3 + x) * 6 + j] as f64;
                let want = (q - BIAS[j] as f64) * SCALE[j] as f64 / 255.0;
                assert!(
                    (maps.coef[t * 6 + j] as f64 - want).abs() < 1e-6,
                    "r{r} x{x} k{j}"
                );
            }
        }
    }
    let mut short = ptm.clone();
    short.pop();
    assert!(matches!(
        read(&short),
        Err(PtmError::BodyLength {
            expected: 36,
            found: 35,
            format: "PTM_FORMAT_LUM",
            ..
        })
    ));
}

/// Smooth random-ish maps for the export round trip.
fn smooth_maps(w: u32, h: u32) -> FloatMaps {
    let mut m = FloatMaps::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let t = (y * w + x) as usize;
            let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
            m.color[t * 3..t * 3 + 3].copy_from_slice(&[1.0, 0.4 + 0.5 * u, 0.8 - 0.6 * v]);
            let k = [
                -0.2 * u,
                -0.1 - 0.1 * v,
                0.05,
                0.3 * (u - 0.5),
                0.2 * (0.5 - v),
                0.5 + 0.3 * u * v,
            ];
            m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
        }
    }
    m
}

#[test]
fn relume_jpeg_lrgb_export_reads_back_within_the_jpeg_loss() {
    let maps = smooth_maps(40, 24);
    for (quality, bound) in [(100u8, 0.004f32), (95, 0.012)] {
        let bytes = write_jpeg_lrgb(&maps, quality).unwrap();
        assert!(bytes.starts_with(b"PTM_1.2\nPTM_FORMAT_JPEG_LRGB\n40\n24\n"));
        let back = read(&bytes).unwrap();
        let mut worst = 0f32;
        for light in lights() {
            let a = relit(&maps, &light);
            let b = relit(&back, &light);
            for (x, y) in a.iter().zip(&b) {
                worst = worst.max((x - y).abs());
            }
        }
        eprintln!(
            "JPEG_LRGB q{quality}: max relit error {worst:.5} (×255 = {:.2})",
            worst * 255.0
        );
        assert!(worst <= bound, "q{quality}: {worst} > {bound}");
    }
    assert!(matches!(write_jpeg_lrgb(&maps, 0), Err(PtmError::BadMaps(_))));
}

fn replace_line(ptm: &[u8], line_no: usize, text: &str) -> Vec<u8> {
    // the header is 14 ASCII lines; the body follows
    let mut lines = 0;
    let mut end = 0;
    while lines < 14 {
        if ptm[end] == b'\n' {
            lines += 1;
        }
        end += 1;
    }
    let head = std::str::from_utf8(&ptm[..end]).unwrap();
    let mut ls: Vec<String> = head.lines().map(str::to_string).collect();
    ls[line_no] = text.to_string();
    let mut out = (ls.join("\n") + "\n").into_bytes();
    out.extend_from_slice(&ptm[end..]);
    out
}

#[test]
fn hostile_jpeg_ptms_are_refused_with_the_problem_named() {
    let good = build_jpeg_lrgb();
    let header = read_header(&good).unwrap();
    let tables = header.jpeg.clone().unwrap();
    // line numbers: 0 version, 1 format, 2 w, 3 h, 4 scale, 5 bias, 6 quality,
    // 7 transform, 8 mx, 9 my, 10 order, 11 reference, 12 sizes, 13 sides
    let err = |bytes: &[u8]| read(bytes).unwrap_err();

    // truncated: the body ends inside the last stream
    let cut = &good[..good.len() - 10];
    assert!(matches!(
        err(cut),
        PtmError::BodyLength {
            format: "PTM_FORMAT_JPEG_LRGB",
            ..
        }
    ));
    // wrong magic
    assert!(matches!(err(&good[1..]), PtmError::NotPtm { .. }));
    // a lying size: plane 0 claims 10 bytes more, plane 1 10 bytes less
    let mut sizes = tables.sizes.clone();
    sizes[0] += 10;
    sizes[1] -= 10;
    let lying = replace_line(&good, 12, &line(&sizes));
    let e = err(&lying);
    assert!(
        matches!(&e, PtmError::Jpeg { plane, .. } if plane.starts_with("a1")),
        "{e}"
    );
    // sizes that add up to more than the file
    let mut sizes = tables.sizes.clone();
    sizes[8] += 1;
    assert!(matches!(
        err(&replace_line(&good, 12, &line(&sizes))),
        PtmError::BodyLength { .. }
    ));
    // a JPEG stream that fails: garbage in plane 4's stream
    let mut broken = good.clone();
    let start = header.data_offset + tables.sizes[..4].iter().sum::<u64>() as usize;
    for b in &mut broken[start..start + 40] {
        *b = 0x5a;
    }
    let e = err(&broken);
    assert!(
        matches!(&e, PtmError::Jpeg { plane, .. } if plane.starts_with("a4")),
        "{e}"
    );
    assert!(e.to_string().contains("JPEG stream for plane a4"), "{e}");
    // order not a permutation
    let e = err(&replace_line(&good, 10, "0 1 2 3 4 5 6 7 7"));
    assert!(
        matches!(&e, PtmError::StreamTable { problem, .. } if problem.contains("another plane")),
        "{e}"
    );
    // predicted from a plane decoded later
    let e = err(&replace_line(&good, 11, "-1 2 1 -1 -1 -1 7 -1 -1"));
    assert!(
        matches!(&e, PtmError::StreamTable { problem, .. } if problem.contains("decoded after")),
        "{e}"
    );
    // reference out of range
    let e = err(&replace_line(&good, 11, "-1 0 1 -1 -1 -1 7 -1 9"));
    assert!(matches!(&e, PtmError::StreamTable { .. }), "{e}");
    // motion compensation
    let e = err(&replace_line(&good, 8, "0 0 0 3 0 0 0 0 0"));
    assert_eq!(
        e,
        PtmError::MotionCompensation {
            plane: "a3 (plane 3)".into()
        }
    );
    let e = err(&replace_line(&good, 7, "0 0 2 0 0 0 0 0 0"));
    assert!(matches!(e, PtmError::MotionCompensation { .. }));
    // side information not in 5-byte records
    let e = err(&replace_line(&good, 13, "0 0 0 0 0 4 0 0 0"));
    assert!(
        matches!(&e, PtmError::StreamTable { problem, .. } if problem.contains("multiple of 5")),
        "{e}"
    );
    // side information outside the plane
    let mut outside = good.clone();
    let side_at = header.data_offset + tables.sizes[..6].iter().sum::<u64>() as usize;
    outside[side_at..side_at + 4].copy_from_slice(&256u32.to_be_bytes());
    assert_eq!(
        err(&outside),
        PtmError::SideInformation {
            plane: "a5 (plane 5)".into(),
            index: 256,
            texels: 256
        }
    );
    // a table line too short
    let e = err(&replace_line(&good, 10, "0 1 2"));
    assert!(
        matches!(
            e,
            PtmError::BadNumber { .. } | PtmError::TokenTooLong { .. } | PtmError::NoHeaderEnd { .. }
        ),
        "{e:?}"
    );
    // a decompression bomb: 16384² texels from a few hundred bytes
    let bomb = replace_line(&replace_line(&good, 2, "16384"), 3, "16384");
    let e = err(&bomb);
    assert!(
        matches!(&e, PtmError::StreamTable { problem, .. } if problem.contains("texels a byte")),
        "{e}"
    );
    // a stream of another size than the PTM
    let mut other = good.clone();
    other = replace_line(&replace_line(&other, 2, "8"), 3, "16");
    let e = err(&other);
    assert!(
        matches!(&e, PtmError::Jpeg { problem, .. } if problem.contains("16×16")),
        "{e}"
    );
    // a colour JPEG where a grayscale plane belongs
    let mut stored: Vec<Stored> = lrgb_codes()
        .iter()
        .map(|p| Stored {
            jpeg: gray_jpeg(p, 16, 16, 100),
            side: vec![],
        })
        .collect();
    let rgb: Vec<u8> = lrgb_codes()[0].iter().flat_map(|&v| [v, v, v]).collect();
    let mut colour = Vec::new();
    jpeg_encoder::Encoder::new(&mut colour, 90)
        .encode(&rgb, 16, 16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    stored[3].jpeg = colour;
    let mixed = jpeg_ptm(
        "PTM_FORMAT_JPEG_LRGB",
        16,
        16,
        &SCALE,
        &BIAS,
        &[0; 9],
        &[0, 1, 2, 3, 4, 5, 6, 7, 8],
        &[-1; 9],
        &stored,
    );
    let e = err(&mixed);
    assert!(
        matches!(&e, PtmError::Jpeg { problem, .. } if problem.contains("grayscale")),
        "{e}"
    );
    // unsupported formats are still named
    let ls = replace_line(&good, 1, "PTM_FORMAT_JPEGLS_LRGB");
    assert_eq!(
        err(&ls),
        PtmError::UnsupportedFormat("PTM_FORMAT_JPEGLS_LRGB".into())
    );
}
