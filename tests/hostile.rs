//! The hostile corpus (issue 6): every file under `tests/hostile/` is refused
//! by the capture reader with its error, and by a running `relume serve` (a
//! child process on a real socket) with a 4xx and its stable code. After the
//! whole corpus the server is healthy, a texture stored before is untouched
//! (manifest and a tile byte-identical), nothing was written outside the data
//! folder, the spool is empty and peak memory (VmHWM) stayed bounded.
//!
//! `tests/hostile/expected.json` maps each file to the reader's error variant,
//! the HTTP status and code, and the stage that refuses it (`open`: at upload,
//! before any pixel is decoded; `decode`: the header is fine, the pixels are
//! not, so the upload is accepted and the job fails with the code). The files
//! are committed; `cargo test --release --test hostile -- --ignored
//! regenerate_corpus` rewrites them (and the README table) from the builders
//! below. The 10⁶-line `.lp` is built in the test, not committed.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use relume::capture::{Capture, CaptureError, CaptureLimits};

const CORPUS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/hostile");

/// Peak resident memory the server may reach while refusing the corpus.
const MEMORY_BUDGET_KB: u64 = 400 * 1024;

#[derive(serde::Deserialize, serde::Serialize, Clone, Debug)]
struct Expected {
    /// `CaptureError` variant the reader returns.
    reader: String,
    /// `open` (refused at upload) or `decode` (the job fails).
    stage: String,
    status: u16,
    code: String,
    /// Content-Type of the upload (default application/zip).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    content_type: Option<String>,
    /// What the file is.
    about: String,
}

// ---------------------------------------------------------------- builders

fn lights(n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|i| {
            let az = i as f64 * std::f64::consts::TAU / n as f64;
            let el = if i % 2 == 0 { 30f64 } else { 60f64 }.to_radians();
            [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
        })
        .collect()
}

fn lp_text(names: &[String]) -> String {
    let ls = lights(names.len());
    let mut s = format!("{}\n", names.len());
    for (n, l) in names.iter().zip(&ls) {
        s += &format!("{n} {} {} {}\n", l[0], l[1], l[2]);
    }
    s
}

fn encode(w: u32, h: u32, seed: u8, format: image::ImageFormat) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 20) as u8 ^ seed, (y * 20) as u8, seed.wrapping_mul(7)])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

fn png(w: u32, h: u32, seed: u8) -> Vec<u8> {
    encode(w, h, seed, image::ImageFormat::Png)
}

fn exr(w: u32, h: u32, value: f32) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.exr");
    exr::prelude::write_rgb_file(&path, w as usize, h as usize, |x, y| {
        (
            value * (1.0 + x as f32 / 8.0),
            value,
            value * (1.0 + y as f32 / 8.0),
        )
    })
    .unwrap();
    std::fs::read(path).unwrap()
}

/// A good capture's files: six 8×8 images of `ext` and the .lp.
fn files(ext: &str, image: impl Fn(u8) -> Vec<u8>) -> Vec<(String, Vec<u8>)> {
    let names: Vec<String> = (0..6).map(|i| format!("img_{i}.{ext}")).collect();
    let mut v: Vec<(String, Vec<u8>)> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.clone(), image(i as u8)))
        .collect();
    v.push(("lights.lp".into(), lp_text(&names).into_bytes()));
    v
}

fn good_png_files() -> Vec<(String, Vec<u8>)> {
    files("png", |i| png(8, 8, i))
}

/// One raw zip member: name bytes, data as stored, sizes as declared.
struct Member {
    name: Vec<u8>,
    data: Vec<u8>,
    method: u16,
    declared: Option<u32>,
    utf8_flag: bool,
    symlink: bool,
}

fn member(name: &str, data: Vec<u8>) -> Member {
    Member {
        name: name.as_bytes().to_vec(),
        data,
        method: 0,
        declared: None,
        utf8_flag: false,
        symlink: false,
    }
}

/// A zip written by hand, so it can hold what zip writers refuse to write:
/// duplicates, `..`, absolute paths, invalid UTF-8, lying sizes.
fn raw_zip(members: &[Member]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for m in members {
        let (stored, crc, size) = if m.method == 8 {
            let mut enc = flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::best());
            enc.write_all(&m.data).unwrap();
            let mut c = flate2::Crc::new();
            c.update(&m.data);
            (enc.finish().unwrap(), c.sum(), m.data.len() as u32)
        } else {
            let mut c = flate2::Crc::new();
            c.update(&m.data);
            (m.data.clone(), c.sum(), m.data.len() as u32)
        };
        let usize_ = m.declared.unwrap_or(size);
        let flags: u16 = if m.utf8_flag { 1 << 11 } else { 0 };
        let offset = out.len() as u32;
        let header = |sig: &[u8], central: bool| {
            let mut h = Vec::new();
            h.extend_from_slice(sig);
            if central {
                h.extend_from_slice(&(3u16 << 8 | 20).to_le_bytes()); // made by unix
            }
            h.extend_from_slice(&20u16.to_le_bytes());
            h.extend_from_slice(&flags.to_le_bytes());
            h.extend_from_slice(&m.method.to_le_bytes());
            h.extend_from_slice(&0u32.to_le_bytes()); // time, date
            h.extend_from_slice(&crc.to_le_bytes());
            h.extend_from_slice(&(stored.len() as u32).to_le_bytes());
            h.extend_from_slice(&usize_.to_le_bytes());
            h.extend_from_slice(&(m.name.len() as u16).to_le_bytes());
            h.extend_from_slice(&0u16.to_le_bytes()); // extra
            if central {
                h.extend_from_slice(&0u16.to_le_bytes()); // comment
                h.extend_from_slice(&0u16.to_le_bytes()); // disk
                h.extend_from_slice(&0u16.to_le_bytes()); // internal attrs
                let mode: u32 = if m.symlink { 0o120777 } else { 0o100644 };
                h.extend_from_slice(&(mode << 16).to_le_bytes());
                h.extend_from_slice(&offset.to_le_bytes());
            }
            h.extend_from_slice(&m.name);
            h
        };
        out.extend(header(b"PK\x03\x04", false));
        out.extend_from_slice(&stored);
        central.extend(header(b"PK\x01\x02", true));
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(b"PK\x05\x06");
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

fn zip(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    raw_zip(
        &files
            .iter()
            .map(|(n, d)| member(n, d.clone()))
            .collect::<Vec<_>>(),
    )
}

/// A tar written by hand (names as raw bytes, any entry type).
fn raw_tar(entries: &[(Vec<u8>, u8, Vec<u8>, &str)]) -> Vec<u8> {
    let mut out = Vec::new();
    for (name, kind, data, link) in entries {
        let mut h = [0u8; 512];
        h[..name.len()].copy_from_slice(name);
        h[100..107].copy_from_slice(b"0000644");
        h[108..115].copy_from_slice(b"0000000");
        h[116..123].copy_from_slice(b"0000000");
        h[124..135].copy_from_slice(format!("{:011o}", data.len()).as_bytes());
        h[136..147].copy_from_slice(b"00000000000");
        h[156] = *kind;
        h[157..157 + link.len()].copy_from_slice(link.as_bytes());
        h[257..263].copy_from_slice(b"ustar\0");
        h[263..265].copy_from_slice(b"00");
        h[148..156].copy_from_slice(b"        ");
        let sum: u32 = h.iter().map(|&b| b as u32).sum();
        h[148..155].copy_from_slice(format!("{sum:06o}\0").as_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(data);
        out.resize(out.len().div_ceil(512) * 512, 0);
    }
    out.resize(out.len() + 1024, 0);
    out
}

fn tar(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    raw_tar(
        &files
            .iter()
            .map(|(n, d)| (n.as_bytes().to_vec(), b'0', d.clone(), ""))
            .collect::<Vec<_>>(),
    )
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    enc.write_all(bytes).unwrap();
    enc.finish().unwrap()
}

/// PNG with its IHDR size patched (and the CRC fixed).
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut p = png(8, 8, 1);
    p[16..20].copy_from_slice(&w.to_be_bytes());
    p[20..24].copy_from_slice(&h.to_be_bytes());
    let mut c = flate2::Crc::new();
    c.update(&p[12..29]);
    p[29..33].copy_from_slice(&c.sum().to_be_bytes());
    p
}

/// JPEG with its SOF size patched.
fn jpeg_claiming(w: u16, h: u16) -> Vec<u8> {
    let mut j = encode(8, 8, 1, image::ImageFormat::Jpeg);
    let sof = j
        .windows(2)
        .position(|m| m[0] == 0xFF && (0xC0..=0xC2).contains(&m[1]))
        .unwrap();
    j[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    j[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    j
}

fn replace(mut files: Vec<(String, Vec<u8>)>, name: &str, bytes: Vec<u8>) -> Vec<(String, Vec<u8>)> {
    for f in files.iter_mut() {
        if f.0 == name {
            f.1 = bytes.clone();
        }
    }
    files
}

fn with_lp(files: Vec<(String, Vec<u8>)>, lp: &str) -> Vec<(String, Vec<u8>)> {
    replace(files, "lights.lp", lp.as_bytes().to_vec())
}

/// The corpus: (file name, bytes, expectation).
fn build_corpus() -> Vec<(String, Vec<u8>, Expected)> {
    let e = |reader: &str, stage: &str, status: u16, code: &str, about: &str| Expected {
        reader: reader.into(),
        stage: stage.into(),
        status,
        code: code.into(),
        content_type: None,
        about: about.into(),
    };
    let good = good_png_files();
    let p0 = good[0].1.clone();
    let names: Vec<String> = (0..6).map(|i| format!("img_{i}.png")).collect();
    let mut v: Vec<(String, Vec<u8>, Expected)> = Vec::new();
    let mut add = |name: &str, bytes: Vec<u8>, exp: Expected| v.push((name.to_string(), bytes, exp));

    // images
    add(
        "png_truncated_header.zip",
        zip(&replace(good.clone(), "img_2.png", p0[..20].to_vec())),
        e(
            "CorruptImage",
            "open",
            422,
            "corrupt_image",
            "a PNG cut inside its IHDR chunk",
        ),
    );
    add(
        "png_truncated_pixels.zip",
        zip(&replace(good.clone(), "img_2.png", p0[..p0.len() - 30].to_vec())),
        e(
            "CorruptImage",
            "decode",
            422,
            "corrupt_image",
            "a PNG whose header is whole and whose pixel data is cut",
        ),
    );
    let mut garbled = p0.clone();
    for b in garbled[41..].iter_mut().take(40) {
        *b ^= 0x5A;
    }
    add(
        "png_corrupt_data.zip",
        zip(&replace(good.clone(), "img_1.png", garbled)),
        e(
            "CorruptImage",
            "decode",
            422,
            "corrupt_image",
            "a PNG with garbled compressed data (bad CRC)",
        ),
    );
    add(
        "png_100000x100000.zip",
        zip(&replace(
            good.clone(),
            "img_0.png",
            png_claiming(100_000, 100_000),
        )),
        e(
            "TooManyPixels",
            "open",
            413,
            "too_many_pixels",
            "a 1 KB PNG whose IHDR claims 100000×100000",
        ),
    );
    let jpegs = files("jpg", |i| encode(8, 8, i, image::ImageFormat::Jpeg));
    let j0 = jpegs[0].1.clone();
    add(
        "jpeg_truncated.zip",
        zip(&replace(jpegs.clone(), "img_3.jpg", j0[..10].to_vec())),
        e(
            "CorruptImage",
            "open",
            422,
            "corrupt_image",
            "a JPEG cut before its frame header",
        ),
    );
    add(
        "jpeg_truncated_pixels.zip",
        zip(&replace(jpegs.clone(), "img_3.jpg", j0[..j0.len() - 60].to_vec())),
        e(
            "CorruptImage",
            "decode",
            422,
            "corrupt_image",
            "a JPEG cut inside its entropy-coded data",
        ),
    );
    add(
        "jpeg_65535x65535.zip",
        zip(&replace(jpegs.clone(), "img_0.jpg", jpeg_claiming(65535, 65535))),
        e(
            "TooManyPixels",
            "open",
            413,
            "too_many_pixels",
            "a JPEG whose SOF claims 65535×65535",
        ),
    );
    let tiffs = files("tif", |i| encode(8, 8, i, image::ImageFormat::Tiff));
    let t0 = tiffs[0].1.clone();
    add(
        "tiff_truncated.zip",
        zip(&replace(tiffs.clone(), "img_4.tif", t0[..12].to_vec())),
        e(
            "CorruptImage",
            "open",
            422,
            "corrupt_image",
            "a TIFF cut after its first IFD offset",
        ),
    );
    let exrs = files("exr", |i| exr(8, 8, 0.25 + i as f32 * 0.1));
    let x0 = exrs[0].1.clone();
    add(
        "exr_truncated.zip",
        zip(&replace(exrs.clone(), "img_5.exr", x0[..60].to_vec())),
        e(
            "CorruptImage",
            "open",
            422,
            "corrupt_image",
            "an EXR cut inside its header",
        ),
    );
    add(
        "exr_nan.zip",
        zip(&replace(exrs.clone(), "img_1.exr", exr(8, 8, f32::NAN))),
        e(
            "NonFiniteSample",
            "decode",
            422,
            "non_finite_sample",
            "an EXR full of NaN",
        ),
    );
    add(
        "exr_inf.zip",
        zip(&replace(exrs.clone(), "img_2.exr", exr(8, 8, f32::INFINITY))),
        e(
            "NonFiniteSample",
            "decode",
            422,
            "non_finite_sample",
            "an EXR full of +Inf",
        ),
    );
    add(
        "not_an_image.zip",
        zip(&replace(
            good.clone(),
            "img_1.png",
            b"hello, I am not a PNG".to_vec(),
        )),
        e(
            "UnsupportedImage",
            "open",
            422,
            "unsupported_image",
            "text named .png",
        ),
    );
    add(
        "size_mismatch.zip",
        zip(&replace(good.clone(), "img_5.png", png(9, 8, 5))),
        e(
            "SizeMismatch",
            "open",
            422,
            "size_mismatch",
            "one image 9×8, the others 8×8",
        ),
    );

    // archive members
    let with = |extra: Member| {
        let mut m: Vec<Member> = good.iter().map(|(n, d)| member(n, d.clone())).collect();
        m.push(extra);
        raw_zip(&m)
    };
    add(
        "zip_dotdot.zip",
        with(member("../evil.png", p0.clone())),
        e(
            "UnsafePath",
            "open",
            422,
            "unsafe_path",
            "a zip member named ../evil.png",
        ),
    );
    add(
        "zip_absolute.zip",
        with(member("/tmp/evil.png", p0.clone())),
        e(
            "UnsafePath",
            "open",
            422,
            "unsafe_path",
            "a zip member named /tmp/evil.png",
        ),
    );
    add(
        "zip_drive_letter.zip",
        with(member("C:\\evil.png", p0.clone())),
        e(
            "UnsafePath",
            "open",
            422,
            "unsafe_path",
            "a zip member named C:\\evil.png",
        ),
    );
    add(
        "zip_symlink.zip",
        with(Member {
            symlink: true,
            ..member("link.png", b"/etc/passwd".to_vec())
        }),
        e(
            "Symlink",
            "open",
            422,
            "unsupported_entry",
            "a zip member that is a symlink to /etc/passwd",
        ),
    );
    add(
        "zip_duplicate.zip",
        with(member("img_0.png", p0.clone())),
        e(
            "DuplicateEntry",
            "open",
            422,
            "duplicate_entry",
            "img_0.png twice",
        ),
    );
    add(
        "zip_bad_utf8_name.zip",
        patch_name(
            with(Member {
                utf8_flag: true,
                ..member("x", p0.clone())
            }),
            b"x",
            b"\xff",
        ),
        e(
            "NonUtf8Name",
            "open",
            422,
            "bad_name_encoding",
            "a zip member flagged UTF-8 whose name is 0xFF",
        ),
    );
    add(
        "zip_truncated.zip",
        zip(&good)[..600].to_vec(),
        e(
            "CorruptArchive",
            "open",
            422,
            "corrupt_archive",
            "a zip cut in the middle (no central directory)",
        ),
    );
    // a bomb: a 20 MiB .lp of spaces deflates to ~20 KB; the .lp limit is 16 MiB
    let mut bomb_lp = lp_text(&names).into_bytes();
    bomb_lp.resize(20 << 20, b' ');
    add(
        "zip_bomb_lp.zip",
        raw_zip(
            &good[..6]
                .iter()
                .map(|(n, d)| member(n, d.clone()))
                .chain([Member {
                    method: 8,
                    ..member("lights.lp", bomb_lp.clone())
                }])
                .collect::<Vec<_>>(),
        ),
        e(
            "EntryTooLarge",
            "open",
            413,
            "payload_too_large",
            "a 20 KB deflated .lp that inflates to 20 MiB (limit 16 MiB)",
        ),
    );
    add(
        "zip_bomb_lying_size.zip",
        raw_zip(
            &good[..6]
                .iter()
                .map(|(n, d)| member(n, d.clone()))
                .chain([Member {
                    method: 8,
                    declared: Some(300),
                    ..member("lights.lp", bomb_lp)
                }])
                .collect::<Vec<_>>(),
        ),
        e(
            "CorruptArchive",
            "open",
            422,
            "corrupt_archive",
            "the same bomb declaring 300 bytes: stopped while inflating",
        ),
    );
    let mut nested = zip(&good);
    for _ in 0..12 {
        nested = zip(&[("inner.zip".to_string(), nested)]);
    }
    add(
        "zip_nested_12_deep.zip",
        nested,
        e(
            "NoLpFile",
            "open",
            422,
            "no_lp_file",
            "a capture zipped inside 12 levels of zips (nested archives are not opened)",
        ),
    );
    add(
        "tar_dotdot.tar",
        raw_tar(&[
            (b"lights.lp".to_vec(), b'0', lp_text(&names).into_bytes(), ""),
            (b"../evil.png".to_vec(), b'0', p0.clone(), ""),
        ]),
        e(
            "UnsafePath",
            "open",
            422,
            "unsafe_path",
            "a tar member named ../evil.png",
        ),
    );
    add(
        "tar_absolute.tar",
        raw_tar(&[
            (b"lights.lp".to_vec(), b'0', lp_text(&names).into_bytes(), ""),
            (b"/tmp/evil.png".to_vec(), b'0', p0.clone(), ""),
        ]),
        e(
            "UnsafePath",
            "open",
            422,
            "unsafe_path",
            "a tar member named /tmp/evil.png",
        ),
    );
    add(
        "tar_symlink.tar",
        raw_tar(&[
            (b"lights.lp".to_vec(), b'0', lp_text(&names).into_bytes(), ""),
            (b"img_0.png".to_vec(), b'2', Vec::new(), "/etc/passwd"),
        ]),
        e(
            "Symlink",
            "open",
            422,
            "unsupported_entry",
            "a tar symlink img_0.png -> /etc/passwd",
        ),
    );
    add(
        "tar_hardlink.tar",
        raw_tar(&[
            (b"lights.lp".to_vec(), b'0', lp_text(&names).into_bytes(), ""),
            (b"img_0.png".to_vec(), b'1', Vec::new(), "/etc/passwd"),
        ]),
        e(
            "Symlink",
            "open",
            422,
            "unsupported_entry",
            "a tar hard link to /etc/passwd",
        ),
    );
    let mut dup = good.clone();
    dup.push(good[0].clone());
    add(
        "tar_duplicate.tar",
        tar(&dup),
        e(
            "DuplicateEntry",
            "open",
            422,
            "duplicate_entry",
            "img_0.png twice in a tar",
        ),
    );
    let mut bad_name = good
        .iter()
        .map(|(n, d)| (n.as_bytes().to_vec(), b'0', d.clone(), ""))
        .collect::<Vec<_>>();
    bad_name.push((b"caf\xe9.png".to_vec(), b'0', p0.clone(), ""));
    add(
        "tar_bad_utf8_name.tar",
        raw_tar(&bad_name),
        e(
            "NonUtf8Name",
            "open",
            422,
            "bad_name_encoding",
            "a tar member named caf\\xE9.png (Latin-1)",
        ),
    );
    let mut big = lp_text(&names).into_bytes();
    big.resize(20 << 20, b' ');
    add(
        "targz_bomb_lp.tar.gz",
        gzip(&tar(&with_lp(good.clone(), std::str::from_utf8(&big).unwrap()))),
        e(
            "EntryTooLarge",
            "open",
            413,
            "payload_too_large",
            "a tar.gz whose .lp inflates to 20 MiB",
        ),
    );

    // the .lp
    let lp_case = |lp: &str| zip(&with_lp(good.clone(), lp));
    let body: String = lp_text(&names)
        .lines()
        .skip(1)
        .map(|l| format!("{l}\n"))
        .collect();
    add(
        "lp_count_high.zip",
        lp_case(&format!("9\n{body}")),
        e(
            "LpCount",
            "open",
            422,
            "lp_count_mismatch",
            "the .lp declares 9 lights and lists 6",
        ),
    );
    add(
        "lp_count_low.zip",
        lp_case(&format!("2\n{body}")),
        e(
            "LpCount",
            "open",
            422,
            "lp_count_mismatch",
            "the .lp declares 2 lights and lists 6",
        ),
    );
    add(
        "lp_count_not_a_number.zip",
        lp_case(&format!("six\n{body}")),
        e("LpSyntax", "open", 422, "bad_lp", "the count line is 'six'"),
    );
    add(
        "lp_not_a_number.zip",
        lp_case(&format!("6\n{}", body.replacen(" 0.", " zero.", 1))),
        e(
            "LpSyntax",
            "open",
            422,
            "bad_lp",
            "a light component that is not a number",
        ),
    );
    add(
        "lp_nan.zip",
        lp_case(&format!(
            "6\nimg_0.png NaN 0 1\n{}",
            body.lines().skip(1).map(|l| format!("{l}\n")).collect::<String>()
        )),
        e(
            "LpSyntax",
            "open",
            422,
            "bad_lp",
            "a light vector with a NaN component",
        ),
    );
    add(
        "lp_inf.zip",
        lp_case(&format!(
            "6\nimg_0.png 0 inf 1\n{}",
            body.lines().skip(1).map(|l| format!("{l}\n")).collect::<String>()
        )),
        e(
            "LpSyntax",
            "open",
            422,
            "bad_lp",
            "a light vector with an infinite component",
        ),
    );
    add(
        "lp_zero_vector.zip",
        lp_case(&format!(
            "6\nimg_0.png 0 0 0\n{}",
            body.lines().skip(1).map(|l| format!("{l}\n")).collect::<String>()
        )),
        e("ZeroLight", "open", 422, "zero_light", "a zero light vector"),
    );
    add(
        "lp_missing_image.zip",
        lp_case(&format!("7\n{body}img_9.png 0 0 1\n")),
        e(
            "MissingImage",
            "open",
            422,
            "missing_image",
            "the .lp names an image the archive lacks",
        ),
    );
    add(
        "lp_empty.zip",
        lp_case(""),
        e("NoLights", "open", 422, "no_lights", "an empty .lp"),
    );
    add(
        "lp_binary.zip",
        zip(&replace(
            good.clone(),
            "lights.lp",
            (0..=255u8).cycle().take(4096).collect(),
        )),
        e("LpSyntax", "open", 422, "bad_lp", "4 KB of binary as the .lp"),
    );
    add(
        "no_lp.zip",
        zip(&good[..6]),
        e(
            "NoSphereFound",
            "decode",
            422,
            "no_sphere_found",
            "images, no .lp and no sphere in them (highlight RTI finds none)",
        ),
    );
    let mut json = good.clone();
    json.push(("capture.json".into(), b"{\"ambient\": 7, ".to_vec()));
    add(
        "capture_json_broken.zip",
        zip(&json),
        e(
            "BadCaptureJson",
            "open",
            422,
            "bad_capture_json",
            "capture.json that is not JSON",
        ),
    );

    // bodies
    add(
        "empty.bin",
        Vec::new(),
        e(
            "UnknownFormat",
            "open",
            422,
            "unknown_archive_format",
            "an empty body",
        ),
    );
    add(
        "random.bin",
        (0..4096u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
            .collect(),
        e(
            "UnknownFormat",
            "open",
            422,
            "unknown_archive_format",
            "4 KB of noise",
        ),
    );
    // regressions found by fuzz/capture_archive
    add(
        "fuzz_zip_eocd_9_bytes.bin",
        b"PK\x05\x06PK\x07\x08\x1f".to_vec(),
        e(
            "CorruptArchive",
            "open",
            422,
            "corrupt_archive",
            "9 bytes starting with an end-of-central-directory signature (panicked the reader)",
        ),
    );
    add(
        "gzip_of_noise.gz",
        gzip(
            &(0..4096u32)
                .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
                .collect::<Vec<_>>(),
        ),
        e(
            "CorruptArchive",
            "open",
            422,
            "corrupt_archive",
            "a gzip stream that is not a tar",
        ),
    );
    v
}

/// Replaces a member name in both zip headers (same length).
fn patch_name(mut z: Vec<u8>, from: &[u8], to: &[u8]) -> Vec<u8> {
    assert_eq!(from.len(), to.len());
    for sig in [&b"PK\x03\x04"[..], &b"PK\x01\x02"[..]] {
        let mut at = 0;
        while let Some(p) = z[at..].windows(4).position(|w| w == sig) {
            let p = at + p;
            let (len_at, name_at) = if sig[2] == 3 {
                (p + 26, p + 30)
            } else {
                (p + 28, p + 46)
            };
            let len = u16::from_le_bytes([z[len_at], z[len_at + 1]]) as usize;
            if &z[name_at..name_at + len] == from {
                z[name_at..name_at + len].copy_from_slice(to);
            }
            at = p + 4;
        }
    }
    z
}

fn load_expected() -> BTreeMap<String, Expected> {
    let text = std::fs::read_to_string(Path::new(CORPUS).join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn variant(e: &CaptureError) -> String {
    let d = format!("{e:?}");
    d.split([' ', '(', '{']).next().unwrap_or("").to_string()
}

/// Opens (and for `decode` entries decodes) a capture; the error's variant.
fn reader_error(path: &Path) -> Option<String> {
    match Capture::open(path, &CaptureLimits::default()) {
        Err(e) => Some(format!("open:{}", variant(&e))),
        Ok(mut cap) => {
            // A capture without a light file: its lights are found from
            // spheres in the photos, which decodes them.
            if let Err(e) = cap.locate_lights() {
                return Some(format!("decode:{}", variant(&e)));
            }
            for i in 0..cap.lights().len() {
                if let Err(e) = cap.decode(i) {
                    return Some(format!("decode:{}", variant(&e)));
                }
            }
            None
        }
    }
}

/// The 10⁶-line .lp, built here (13 MB).
fn million_line_capture() -> Vec<u8> {
    let good = good_png_files();
    let mut lp = String::from("1000000\n");
    for i in 0..1_000_000 {
        lp += &format!("{i} 0 0 1\n");
    }
    let files = with_lp(good, &lp);
    raw_zip(
        &files
            .iter()
            .map(|(n, d)| Member {
                method: 8,
                ..member(n, d.clone())
            })
            .collect::<Vec<_>>(),
    )
}

#[test]
#[ignore = "rewrites the committed corpus under tests/hostile/"]
fn regenerate_corpus() {
    let dir = Path::new(CORPUS);
    std::fs::create_dir_all(dir).unwrap();
    let mut expected = BTreeMap::new();
    let mut table = String::new();
    for (name, bytes, exp) in build_corpus() {
        std::fs::write(dir.join(&name), &bytes).unwrap();
        table += &format!(
            "| `{name}` | {} | {} | {} `{}` | {} |\n",
            bytes.len(),
            exp.stage,
            exp.status,
            exp.code,
            exp.about
        );
        expected.insert(name, exp);
    }
    let json = serde_json::to_string_pretty(&expected).unwrap();
    std::fs::write(dir.join("expected.json"), json + "\n").unwrap();
    let readme = format!(
        "# The hostile corpus\n\n\
         Bad uploads, each with the error the capture reader returns and the HTTP status and\n\
         code the server answers (`expected.json` is the machine-readable form). `open`: refused\n\
         at upload, before any pixel is decoded; `decode`: the headers are fine, so the upload\n\
         is accepted (202) and the job fails with the code. Checked by `tests/hostile.rs`,\n\
         which also builds a 10⁶-line `.lp` (not committed) and regenerates these files with\n\
         `cargo test --release --test hostile -- --ignored regenerate_corpus`.\n\n\
         | file | bytes | stage | status and code | what it is |\n|---|---|---|---|---|\n{table}"
    );
    std::fs::write(dir.join("README.md"), readme).unwrap();
}

/// Every corpus file is refused by the capture reader with its error.
#[test]
fn the_reader_refuses_every_file() {
    let expected = load_expected();
    assert!(expected.len() >= 40, "corpus has {} files", expected.len());
    let mut wrong = Vec::new();
    for (name, exp) in &expected {
        let path = Path::new(CORPUS).join(name);
        let got = reader_error(&path);
        let want = format!("{}:{}", exp.stage, exp.reader);
        if got.as_deref() != Some(want.as_str()) {
            wrong.push(format!("{name}: want {want}, got {got:?}"));
        }
    }
    // the 10⁶-line .lp
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("million.zip");
    std::fs::write(&p, million_line_capture()).unwrap();
    match Capture::open(&p, &CaptureLimits::default()) {
        Err(CaptureError::TooManyImages { count: 1_000_000, .. }) => {}
        other => wrong.push(format!("million-line lp: {:?}", other.err())),
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

// ------------------------------------------------------------ the server

fn start_server(data: &Path, cwd: &Path) -> ChildServer {
    ChildServer::start(data, |cmd| {
        cmd.current_dir(cwd).env("TMPDIR", cwd.join("tmp"));
    })
}

#[path = "support/child_server.rs"]
mod child_server;
#[path = "support/http1.rs"]
mod http1;

use child_server::ChildServer;

fn json(body: &[u8]) -> serde_json::Value {
    serde_json::from_slice(body)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(body)))
}

fn wait_job(base: &str, job: &str) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let r = http1::get(&format!("{base}/v1/jobs/{job}")).unwrap();
        let v = json(&r.body);
        if v["state"] == "succeeded" || v["state"] == "failed" {
            return v;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("job {job} did not end");
}

fn vm_hwm_kb(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn tree(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p.clone());
                }
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The whole corpus against a running server.
#[test]
fn the_server_refuses_every_file_and_stays_healthy() {
    let root = tempfile::tempdir().unwrap();
    let data = root.path().join("data");
    let cwd = root.path().join("cwd");
    std::fs::create_dir_all(cwd.join("tmp")).unwrap();
    let server = start_server(&data, &cwd);
    let base = server.base.clone();

    // a texture stored before the corpus
    let good = zip(&good_png_files());
    let r = http1::request(
        &format!("{base}/v1/textures?tile=16"),
        "POST",
        "application/zip",
        &good,
    )
    .unwrap();
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let ids = json(&r.body);
    let tex = ids["texture_id"].as_str().unwrap().to_string();
    let job = wait_job(&base, ids["job_id"].as_str().unwrap());
    assert_eq!(job["state"], "succeeded", "{job}");
    let manifest_before = http1::get(&format!("{base}/v1/textures/{tex}")).unwrap();
    assert_eq!(manifest_before.status, 200);
    let tile_before = http1::get(&format!("{base}/v1/textures/{tex}/tiles/0/0/0")).unwrap();
    assert_eq!(tile_before.status, 200);
    let data_files_before: Vec<PathBuf> = tree(&data).into_iter().filter(|p| p.is_file()).collect();

    let mut wrong = Vec::new();
    let mut cases: Vec<(String, Vec<u8>, Expected)> = load_expected()
        .into_iter()
        .map(|(name, exp)| {
            (
                name.clone(),
                std::fs::read(Path::new(CORPUS).join(&name)).unwrap(),
                exp,
            )
        })
        .collect();
    let e = |status: u16, code: &str, ct: &str, about: &str| Expected {
        reader: String::new(),
        stage: "open".into(),
        status,
        code: code.into(),
        content_type: Some(ct.into()),
        about: about.into(),
    };
    cases.push((
        "million_line_lp.zip".into(),
        million_line_capture(),
        e(413, "too_many_images", "application/zip", "10^6-line .lp"),
    ));
    // wrong content types: a zip body declared as a form, a form without a boundary
    cases.push((
        "zip_as_multipart".into(),
        good.clone(),
        e(
            400,
            "bad_body",
            "multipart/form-data; boundary=xyz",
            "a zip sent as a form",
        ),
    ));
    cases.push((
        "multipart_no_boundary".into(),
        good.clone(),
        e(
            400,
            "bad_body",
            "multipart/form-data",
            "a form without a boundary",
        ),
    ));
    cases.push((
        "text_body".into(),
        b"just some text".to_vec(),
        e(422, "unknown_archive_format", "text/plain", "text/plain"),
    ));
    // a form whose file names leave the capture
    let form = |name: &str| {
        let b = "hostile-boundary";
        let mut body = Vec::new();
        for (n, d) in good_png_files()
            .iter()
            .map(|(n, d)| (n.as_str(), d.as_slice()))
            .chain([(name, &b"x"[..])])
        {
            body.extend_from_slice(
                format!("--{b}\r\nContent-Disposition: form-data; name=\"f\"; filename=\"{n}\"\r\n\r\n")
                    .as_bytes(),
            );
            body.extend_from_slice(d);
            body.extend_from_slice(b"\r\n");
        }
        body.extend_from_slice(format!("--{b}--\r\n").as_bytes());
        body
    };
    cases.push((
        "form_dotdot".into(),
        form("../../evil.png"),
        e(
            400,
            "unsafe_path",
            "multipart/form-data; boundary=hostile-boundary",
            "form file ../../evil.png",
        ),
    ));
    cases.push((
        "form_absolute".into(),
        form("/etc/evil.png"),
        e(
            400,
            "unsafe_path",
            "multipart/form-data; boundary=hostile-boundary",
            "form file /etc/evil.png",
        ),
    ));

    for (name, bytes, exp) in &cases {
        let ct = exp.content_type.as_deref().unwrap_or("application/zip");
        let r = http1::request(&format!("{base}/v1/textures"), "POST", ct, bytes).unwrap();
        let (status, code) = if exp.stage == "decode" {
            if r.status != 202 {
                (
                    r.status,
                    json(&r.body)["error"]["code"].as_str().unwrap_or("").to_string(),
                )
            } else {
                let ids = json(&r.body);
                let j = wait_job(&base, ids["job_id"].as_str().unwrap());
                let code = j["error"]["code"].as_str().unwrap_or("").to_string();
                let ok = j["state"] == "failed";
                // the failed texture is not visible as ready
                let t = http1::get(&format!(
                    "{base}/v1/textures/{}",
                    ids["texture_id"].as_str().unwrap()
                ))
                .unwrap();
                if t.status == 200 {
                    wrong.push(format!("{name}: the texture of a failed job is served"));
                }
                (if ok { exp.status } else { 0 }, code)
            }
        } else {
            let code = if r.body.is_empty() {
                String::new()
            } else {
                json(&r.body)["error"]["code"].as_str().unwrap_or("").to_string()
            };
            (r.status, code)
        };
        if status != exp.status || code != exp.code {
            wrong.push(format!(
                "{name}: want {} {}, got {status} {code}",
                exp.status, exp.code
            ));
        }
    }

    // healthy, the old texture untouched, nothing outside the data folder
    assert_eq!(http1::get(&format!("{base}/healthz")).unwrap().status, 200);
    assert_eq!(http1::get(&format!("{base}/readyz")).unwrap().status, 200);
    let manifest_after = http1::get(&format!("{base}/v1/textures/{tex}")).unwrap();
    assert_eq!(manifest_after.status, 200);
    assert_eq!(manifest_after.body, manifest_before.body, "manifest changed");
    let tile_after = http1::get(&format!("{base}/v1/textures/{tex}/tiles/0/0/0")).unwrap();
    assert_eq!(tile_after.body, tile_before.body, "tile changed");
    let hwm = vm_hwm_kb(server.child.id());
    drop(server);
    // the spool holds nothing; data files of before are all still there
    let spool = data.join(relume::store::blob::TMP_PREFIX);
    let left: Vec<PathBuf> = tree(&spool).into_iter().filter(|p| p.is_file()).collect();
    assert!(left.is_empty(), "spool not empty: {left:?}");
    let after: Vec<PathBuf> = tree(&data).into_iter().filter(|p| p.is_file()).collect();
    for f in &data_files_before {
        if !f.to_string_lossy().contains("relume.db") {
            assert!(after.contains(f), "{f:?} disappeared");
        }
    }
    // nothing escaped: the working folder and its TMPDIR are empty, no evil.png anywhere
    let escaped: Vec<PathBuf> = tree(&cwd).into_iter().filter(|p| p.is_file()).collect();
    assert!(escaped.is_empty(), "written outside the data folder: {escaped:?}");
    for p in tree(root.path()) {
        assert!(!p.to_string_lossy().contains("evil"), "{p:?}");
    }
    assert!(!Path::new("/tmp/evil.png").exists());
    assert!(
        hwm > 0 && hwm < MEMORY_BUDGET_KB,
        "peak RSS {hwm} kB (budget {MEMORY_BUDGET_KB} kB)"
    );
    eprintln!("server peak RSS over the corpus: {} MB", hwm / 1024);
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
