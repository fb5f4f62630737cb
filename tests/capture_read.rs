//! The capture reader against captures generated here: the same capture as a
//! directory, zip, tar and tar.gz; every image format and layout; and every kind
//! of bad or hostile input, each with the error variant it must give.

use std::io::{Cursor, Read, Write};
use std::path::PathBuf;

use image::{ImageBuffer, ImageFormat, Luma, LumaA, Rgb, Rgba};
use relume::capture::{sniff, ArchiveKind, Capture, CaptureError, CaptureLimits};
use relume::model::image::SampleKind;
use relume::model::{LightDir, PixelData};
use tempfile::TempDir;

/// A capture as (name, bytes) files.
#[derive(Clone, Default)]
struct Files(Vec<(String, Vec<u8>)>);

impl Files {
    fn with(mut self, name: &str, bytes: impl Into<Vec<u8>>) -> Self {
        self.0.retain(|(n, _)| n != name);
        self.0.push((name.to_string(), bytes.into()));
        self
    }

    fn without(mut self, name: &str) -> Self {
        self.0.retain(|(n, _)| n != name);
        self
    }
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    Dir,
    Zip,
    ZipStored,
    Tar,
    TarGz,
}

const ALL: [Kind; 5] = [Kind::Dir, Kind::Zip, Kind::ZipStored, Kind::Tar, Kind::TarGz];

/// Writes `files` as a capture of `kind` in a fresh temp dir. Archive files get
/// a neutral name: the reader must recognise them by content.
fn write(kind: Kind, files: &Files) -> (TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = match kind {
        Kind::Dir => {
            let root = dir.path().join("capture");
            for (name, bytes) in &files.0 {
                let p = root.join(name);
                std::fs::create_dir_all(p.parent().unwrap()).unwrap();
                std::fs::write(p, bytes).unwrap();
            }
            std::fs::create_dir_all(&root).unwrap();
            root
        }
        Kind::Zip | Kind::ZipStored => {
            let method = match kind {
                Kind::Zip => zip::CompressionMethod::Deflated,
                _ => zip::CompressionMethod::Stored,
            };
            let p = dir.path().join("capture.bin");
            std::fs::write(&p, zip_bytes(files, method)).unwrap();
            p
        }
        Kind::Tar => {
            let p = dir.path().join("capture.bin");
            std::fs::write(&p, tar_bytes(files)).unwrap();
            p
        }
        Kind::TarGz => {
            let p = dir.path().join("capture.bin");
            std::fs::write(&p, gzip(&tar_bytes(files))).unwrap();
            p
        }
    };
    (dir, path)
}

fn open(kind: Kind, files: &Files) -> (TempDir, Result<Capture, CaptureError>) {
    open_with(kind, files, &CaptureLimits::default())
}

fn open_with(kind: Kind, files: &Files, limits: &CaptureLimits) -> (TempDir, Result<Capture, CaptureError>) {
    let (dir, path) = write(kind, files);
    let capture = Capture::open(&path, limits);
    (dir, capture)
}

fn zip_bytes(files: &Files, method: zip::CompressionMethod) -> Vec<u8> {
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    for (name, bytes) in &files.0 {
        zip.start_file(name.as_str(), opts).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

fn tar_bytes(files: &Files) -> Vec<u8> {
    let mut tar = tar::Builder::new(Vec::new());
    for (name, bytes) in &files.0 {
        let mut h = tar::Header::new_gnu();
        h.set_size(bytes.len() as u64);
        h.set_mode(0o644);
        tar.append_data(&mut h, name, bytes.as_slice()).unwrap();
    }
    tar.into_inner().unwrap()
}

/// A tar member with a raw name (bypassing the tar crate's own path checks).
fn tar_raw(tar: &mut tar::Builder<Vec<u8>>, name: &str, kind: tar::EntryType, link: &str, data: &[u8]) {
    let mut h = tar::Header::new_gnu();
    h.as_gnu_mut().unwrap().name[..name.len()].copy_from_slice(name.as_bytes());
    h.set_entry_type(kind);
    h.set_size(data.len() as u64);
    h.set_mode(0o644);
    if !link.is_empty() {
        h.set_link_name(link).unwrap();
    }
    h.set_cksum();
    tar.append(&h, data).unwrap();
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(bytes).unwrap();
    gz.finish().unwrap()
}

fn encode<P, C>(img: &ImageBuffer<P, C>, format: ImageFormat) -> Vec<u8>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), format).unwrap();
    out
}

/// An 8-bit RGB test pattern that differs per image `k`.
fn rgb8(w: u32, h: u32, k: u32) -> ImageBuffer<Rgb<u8>, Vec<u8>> {
    ImageBuffer::from_fn(w, h, |x, y| {
        Rgb([(x * 13 + k * 31) as u8, (y * 17 + k) as u8, (x * y + 3 * k) as u8])
    })
}

fn png8(w: u32, h: u32, k: u32) -> Vec<u8> {
    encode(&rgb8(w, h, k), ImageFormat::Png)
}

/// EXR bytes from interleaved samples of the named channels.
fn exr_bytes(w: usize, h: usize, names: &[&str], interleaved: &[f32]) -> Vec<u8> {
    use exr::prelude::*;
    let nc = names.len();
    let channels: Vec<AnyChannel<FlatSamples>> = names
        .iter()
        .enumerate()
        .map(|(c, n)| {
            let plane: Vec<f32> = interleaved.iter().skip(c).step_by(nc).copied().collect();
            AnyChannel::new(*n, FlatSamples::F32(plane))
        })
        .collect();
    let image = exr::image::Image::from_channels((w, h), AnyChannels::sort(SmallVec::from_vec(channels)));
    let mut out = Vec::new();
    image.write().to_buffered(Cursor::new(&mut out)).unwrap();
    out
}

/// Lights with negative components and a name with spaces.
const LIGHTS: [(&str, [f64; 3]); 6] = [
    ("img 00.png", [0.5, 0.25, 1.0]),
    ("img 01.png", [-0.6, 0.3, 0.7]),
    ("img02.png", [0.1, -0.9, 0.4]),
    ("my photo 3.png", [-0.3, -0.3, 2.0]),
    ("img04.png", [0.0, 0.7, 0.7]),
    ("img05.png", [0.8, 0.0, 0.6]),
];

fn lp_text(prefix: &str) -> String {
    let mut s = format!("{}\n", LIGHTS.len());
    for (name, [x, y, z]) in LIGHTS {
        s += &format!("{prefix}{name} {x} {y} {z}\n");
    }
    s
}

const W: u32 = 9;
const H: u32 = 5;

/// A good capture inside folder `cap/`, with ambient, capture.json, and files to ignore.
fn good() -> Files {
    let mut f = Files::default()
        .with("cap/lights.lp", lp_text(""))
        .with("cap/ambient.png", png8(W, H, 99))
        .with("cap/capture.json", r#"{"title": "Test tablet", "extra": 1}"#)
        .with("cap/README.txt", "not an image")
        .with("cap/raw/IMG_0001.CR2", "raw file, ignored")
        .with(
            "cap/nested.zip",
            zip_bytes(
                &Files::default().with("x.png", png8(2, 2, 0)),
                zip::CompressionMethod::Stored,
            ),
        )
        .with("cap/.DS_Store", "junk")
        .with("__MACOSX/cap/._img02.png", "AppleDouble junk");
    for (k, (name, _)) in LIGHTS.iter().enumerate() {
        f = f.with(&format!("cap/{name}"), png8(W, H, k as u32));
    }
    f
}

fn err_of(r: (TempDir, Result<Capture, CaptureError>)) -> CaptureError {
    match r.1 {
        Ok(_) => panic!("expected an error, the capture opened"),
        Err(e) => e,
    }
}

#[test]
fn every_source_kind_reads_the_same_lights_and_pixels() {
    for kind in ALL {
        let (_dir, capture) = open(kind, &good());
        let c = capture.unwrap_or_else(|e| panic!("{kind:?}: {e}"));
        assert_eq!(c.lights().len(), LIGHTS.len(), "{kind:?}");
        for (got, (_, [x, y, z])) in c.lights().iter().zip(LIGHTS) {
            assert_eq!(*got, LightDir::new(x, y, z).unwrap(), "{kind:?}");
            assert!((got.x * got.x + got.y * got.y + got.z * got.z - 1.0).abs() < 1e-12);
        }
        let expected_names: Vec<String> = LIGHTS.iter().map(|(n, _)| format!("cap/{n}")).collect();
        assert_eq!(c.image_names(), expected_names.as_slice(), "{kind:?}");
        assert_eq!((c.width(), c.height(), c.sample_kind()), (W, H, SampleKind::U8));
        assert_eq!(c.ambient_name(), Some("cap/ambient.png"));
        assert_eq!(c.title(), Some("Test tablet"));
        for k in 0..LIGHTS.len() {
            let img = c.decode(k).unwrap();
            assert_eq!((img.width, img.height, img.channels), (W, H, 3));
            assert_eq!(
                img.data,
                PixelData::U8(rgb8(W, H, k as u32).into_raw()),
                "{kind:?} image {k}"
            );
        }
        let ambient = c.decode_ambient().unwrap().unwrap();
        assert_eq!(ambient.data, PixelData::U8(rgb8(W, H, 99).into_raw()));
        assert!(matches!(
            c.decode(LIGHTS.len()),
            Err(CaptureError::NoSuchImage { index: 6, count: 6 })
        ));
    }
}

#[test]
fn decodes_in_parallel_from_one_archive() {
    use rayon::prelude::*;
    for kind in [Kind::Zip, Kind::Tar, Kind::TarGz] {
        let (_dir, capture) = open(kind, &good());
        let c = capture.unwrap();
        let results: Vec<_> = (0..LIGHTS.len() * 8)
            .into_par_iter()
            .map(|i| c.decode(i % LIGHTS.len()))
            .collect();
        for (i, r) in results.into_iter().enumerate() {
            let expected = rgb8(W, H, (i % LIGHTS.len()) as u32).into_raw();
            assert_eq!(r.unwrap().data, PixelData::U8(expected), "{kind:?} {i}");
        }
    }
}

#[test]
fn capture_without_ambient_or_json() {
    let files = good().without("cap/ambient.png").without("cap/capture.json");
    let (_dir, c) = open(Kind::Zip, &files);
    let c = c.unwrap();
    assert_eq!((c.ambient_name(), c.title()), (None, None));
    assert!(c.decode_ambient().unwrap().is_none());
}

#[test]
fn capture_json_names_the_ambient_photo() {
    let files = good()
        .without("cap/ambient.png")
        .with("cap/colour map.png", png8(W, H, 50))
        .with("cap/capture.json", r#"{"ambient": "colour map.png"}"#);
    let (_dir, c) = open(Kind::Tar, &files);
    let c = c.unwrap();
    assert_eq!(c.ambient_name(), Some("cap/colour map.png"));
    assert_eq!(
        c.decode_ambient().unwrap().unwrap().data,
        PixelData::U8(rgb8(W, H, 50).into_raw())
    );
}

#[test]
fn windows_and_absolute_paths_in_the_lp_match_by_basename() {
    let files = good()
        .with("cap/lights.lp", lp_text("C:\\Users\\rti\\caps\\"))
        .with("cap/assembly/other.txt", "x");
    let (_dir, c) = open(Kind::Zip, &files);
    assert_eq!(c.unwrap().image_names()[3], "cap/my photo 3.png");

    let files = good().with("cap/lights.lp", lp_text("/home/rti/jpeg-exports/"));
    let (_dir, c) = open(Kind::Dir, &files);
    assert_eq!(c.unwrap().image_names()[0], "cap/img 00.png");

    // The .lp in a subfolder, names relative with `..` and backslashes.
    let files = good()
        .without("cap/lights.lp")
        .with("cap/assembly-files/a.lp", lp_text("..\\"));
    let (_dir, c) = open(Kind::Tar, &files);
    assert_eq!(c.unwrap().image_names()[1], "cap/img 01.png");
}

#[test]
fn lp_names_match_case_insensitively_last() {
    let upper = lp_text("").replace("img", "IMG").replace(".png", ".PNG");
    let (_dir, c) = open(Kind::ZipStored, &good().with("cap/lights.lp", upper));
    assert_eq!(c.unwrap().image_names()[2], "cap/img02.png");
}

#[test]
fn ambiguous_basename_is_an_error() {
    let files = good()
        .with("cap/lights.lp", lp_text("D:\\x\\"))
        .without("cap/img02.png")
        .with("cap/a/img02.png", png8(W, H, 2))
        .with("cap/b/img02.png", png8(W, H, 2));
    let e = err_of(open(Kind::Zip, &files));
    assert!(
        matches!(&e, CaptureError::AmbiguousImage { candidates, .. } if candidates.len() == 2),
        "{e}"
    );
}

#[test]
fn sixteen_bit_png_and_tiff_keep_their_samples() {
    let rgb16 = |k: u16| -> ImageBuffer<Rgb<u16>, Vec<u16>> {
        ImageBuffer::from_fn(W, H, |x, y| {
            Rgb([x as u16 * 7000 + k, y as u16 * 13_000, 65535 - k])
        })
    };
    for format in [ImageFormat::Png, ImageFormat::Tiff] {
        let ext = if format == ImageFormat::Png { "png" } else { "tif" };
        let mut files = Files::default().with(
            "l.lp",
            (0..6).fold("6\n".to_string(), |s, k| s + &format!("i{k}.{ext} 0.1 {k} 1\n")),
        );
        for k in 0..6u16 {
            files = files.with(&format!("i{k}.{ext}"), encode(&rgb16(k), format));
        }
        let (_dir, c) = open(Kind::Zip, &files);
        let c = c.unwrap();
        assert_eq!(c.sample_kind(), SampleKind::U16, "{ext}");
        for k in 0..6 {
            assert_eq!(
                c.decode(k).unwrap().data,
                PixelData::U16(rgb16(k as u16).into_raw()),
                "{ext} {k}"
            );
        }
    }
}

#[test]
fn grey_stays_one_channel_and_alpha_is_dropped() {
    let grey = ImageBuffer::from_fn(W, H, |x, y| Luma([(x * 20 + y) as u8]));
    let grey16_tiff = ImageBuffer::from_fn(W, H, |x, y| Luma([(x * 2000 + y) as u16]));
    let rgba = ImageBuffer::from_fn(W, H, |x, y| Rgba([x as u8, y as u8, 200, (x * y) as u8]));
    let la16 = ImageBuffer::from_fn(W, H, |x, y| LumaA([(x * 999) as u16, y as u16]));
    let files = Files::default()
        .with(
            "l.lp",
            "4\ng.png 0 0 1\ng16.tif 0 1 1\nrgba.png 1 0 1\nla.png -1 0 1\n",
        )
        .with("g.png", encode(&grey, ImageFormat::Png))
        .with("g16.tif", encode(&grey16_tiff, ImageFormat::Tiff))
        .with("rgba.png", encode(&rgba, ImageFormat::Png))
        .with("la.png", encode(&la16, ImageFormat::Png));
    // Mixed 8 and 16 bit is refused; each layout on its own reads exactly.
    let e = err_of(open(Kind::Dir, &files));
    assert!(
        matches!(
            e,
            CaptureError::SampleKindMismatch {
                found: SampleKind::U16,
                ..
            }
        ),
        "{e}"
    );

    let eight = files
        .clone()
        .with("l.lp", "2\ng.png 0 0 1\nrgba.png 1 0 1\n")
        .without("g16.tif")
        .without("la.png");
    let (_dir, c) = open(Kind::Dir, &eight);
    let c = c.unwrap();
    let g = c.decode(0).unwrap();
    assert_eq!((g.channels, g.data), (1, PixelData::U8(grey.into_raw())));
    let rgb: Vec<u8> = rgba.pixels().flat_map(|p| [p[0], p[1], p[2]]).collect();
    let c1 = c.decode(1).unwrap();
    assert_eq!((c1.channels, c1.data), (3, PixelData::U8(rgb)));

    let sixteen = files
        .with("l.lp", "2\ng16.tif 0 0 1\nla.png 1 0 1\n")
        .without("g.png")
        .without("rgba.png");
    let (_dir, c) = open(Kind::Tar, &sixteen);
    let c = c.unwrap();
    assert_eq!(c.decode(0).unwrap().data, PixelData::U16(grey16_tiff.into_raw()));
    let l: Vec<u16> = la16.pixels().map(|p| p[0]).collect();
    let la = c.decode(1).unwrap();
    assert_eq!((la.channels, la.data), (1, PixelData::U16(l)));
}

/// A JPEG as libjpeg decodes it (what the capture reader decodes with, whole
/// or in bands), as an `image` RGB image.
fn libjpeg_rgb(jpeg: &[u8]) -> image::RgbImage {
    let d = mozjpeg::Decompress::builder().from_mem(jpeg).unwrap();
    let (w, h) = (d.width() as u32, d.height() as u32);
    let mut started = d.rgb().unwrap();
    let rgb: Vec<u8> = started.read_scanlines().unwrap();
    started.finish().unwrap();
    image::RgbImage::from_raw(w, h, rgb).unwrap()
}

/// Whole JPEGs are decoded by libjpeg, as the band readers read them (not
/// by `image`'s decoder, which loses a block row of some valid files); the
/// two differ by the IDCTs' rounding only.
#[test]
fn jpeg_decodes_like_libjpeg() {
    let jpeg = encode(&rgb8(W, H, 4), ImageFormat::Jpeg);
    let reference = libjpeg_rgb(&jpeg).into_raw();
    let zune = image::load_from_memory(&jpeg).unwrap().to_rgb8().into_raw();
    assert!(reference.iter().zip(&zune).all(|(a, b)| a.abs_diff(*b) <= 3));
    let files = Files::default()
        .with("l.lp", "1\na.jpg 0 0 1\n")
        .with("a.jpg", jpeg);
    let (_dir, c) = open(Kind::ZipStored, &files);
    let img = c.unwrap().decode(0).unwrap();
    assert_eq!(img.data, PixelData::U8(reference));
}

#[test]
fn exr_round_trips_exactly_as_linear_float() {
    let n = (W * H) as usize;
    let rgb: Vec<f32> = (0..n * 3).map(|i| (i as f32 - 20.0) * 0.37 + 1e-3).collect();
    let y: Vec<f32> = (0..n).map(|i| i as f32 * 1e5).collect();
    let mut rgba = Vec::new();
    for t in 0..n {
        rgba.extend_from_slice(&rgb[t * 3..t * 3 + 3]);
        rgba.push(0.5);
    }
    let files = Files::default()
        .with("l.lp", "2\nc.exr 0 0 1\nd.exr 1 1 1\n")
        .with("c.exr", exr_bytes(W as usize, H as usize, &["R", "G", "B"], &rgb))
        .with(
            "d.exr",
            exr_bytes(W as usize, H as usize, &["R", "G", "B", "A"], &rgba),
        )
        .with("ambient.exr", exr_bytes(W as usize, H as usize, &["Y"], &y));
    let (_dir, c) = open(Kind::TarGz, &files);
    let c = c.unwrap();
    assert_eq!(c.sample_kind(), SampleKind::F32);
    assert_eq!(c.decode(0).unwrap().data, PixelData::F32(rgb.clone()));
    assert_eq!(c.decode(1).unwrap().data, PixelData::F32(rgb));
    let a = c.decode_ambient().unwrap().unwrap();
    assert_eq!((a.channels, a.data), (1, PixelData::F32(y)));
}

#[test]
fn nan_in_exr_is_refused_naming_file_and_texel() {
    let n = (W * H) as usize;
    let mut rgb = vec![0.25f32; n * 3];
    rgb[(2 * W as usize + 4) * 3 + 1] = f32::NAN;
    let files = Files::default()
        .with("l.lp", "1\nc.exr 0 0 1\n")
        .with("c.exr", exr_bytes(W as usize, H as usize, &["R", "G", "B"], &rgb));
    let (_dir, c) = open(Kind::Dir, &files);
    let e = c.unwrap().decode(0).unwrap_err();
    assert!(
        matches!(&e, CaptureError::NonFiniteSample { name, x: 4, y: 2, channel } if name == "c.exr" && channel == "G"),
        "{e}"
    );
}

#[test]
fn lp_problems_give_their_variants() {
    let lp = |text: &str| good().with("cap/lights.lp", text.to_string());
    let e = err_of(open(Kind::Zip, &lp("7\n")));
    assert!(
        matches!(
            e,
            CaptureError::LpCount {
                declared: 7,
                found: 0,
                ..
            }
        ),
        "{e}"
    );
    let e = err_of(open(Kind::Zip, &lp(&lp_text("").replacen("6", "5", 1))));
    assert!(
        matches!(
            e,
            CaptureError::LpCount {
                declared: 5,
                found: 6,
                ..
            }
        ),
        "{e}"
    );
    let e = err_of(open(
        Kind::Tar,
        &lp(&lp_text("").replace("img02.png 0.1 -0.9 0.4", "img02.png 0.1 -0.9")),
    ));
    assert!(matches!(e, CaptureError::LpSyntax { line: 4, .. }), "{e}");
    let e = err_of(open(
        Kind::Dir,
        &lp(&lp_text("").replace("0.1 -0.9 0.4", "NaN -0.9 0.4")),
    ));
    assert!(matches!(e, CaptureError::LpSyntax { line: 4, .. }), "{e}");
    let e = err_of(open(
        Kind::Dir,
        &lp(&lp_text("").replace("0.1 -0.9 0.4", "0 0 0")),
    ));
    assert!(matches!(e, CaptureError::ZeroLight { line: 4, .. }), "{e}");
    let e = err_of(open(Kind::Dir, &lp("0\n")));
    assert!(matches!(e, CaptureError::NoLights { .. }), "{e}");
    // Two spellings resolving to the same file.
    let dup = lp_text("").replace("img04.png", "C:\\x\\img02.png");
    let e = err_of(open(Kind::Zip, &lp(&dup)));
    assert!(
        matches!(
            e,
            CaptureError::LpDuplicate {
                line: 6,
                first_line: 4,
                ..
            }
        ),
        "{e}"
    );
    // Without a light file the capture opens as a highlight-RTI capture whose
    // lights come from spheres (docs/CAPTURES.md); with no sphere in these
    // photos, locating them is refused by name.
    let (_dir, opened) = open(Kind::Zip, &good().without("cap/lights.lp"));
    let mut capture = opened.expect("a capture without .lp opens");
    assert!(capture.needs_lights());
    let e = capture.locate_lights().unwrap_err();
    assert!(matches!(e, CaptureError::NoSphereFound { .. }), "{e}");
    let e = err_of(open(Kind::Zip, &good().with("cap/copy.LP", lp_text(""))));
    assert!(
        matches!(&e, CaptureError::MultipleLpFiles { names } if names.len() == 2),
        "{e}"
    );
    let limits = CaptureLimits {
        max_images: 5,
        ..CaptureLimits::default()
    };
    let e = err_of(open_with(Kind::Zip, &good(), &limits));
    assert!(
        matches!(e, CaptureError::TooManyImages { count: 6, limit: 5 }),
        "{e}"
    );
    let limits = CaptureLimits {
        max_lp_bytes: 20,
        ..CaptureLimits::default()
    };
    let e = err_of(open_with(Kind::Tar, &good(), &limits));
    assert!(
        matches!(&e, CaptureError::EntryTooLarge { name, limit: 20, .. } if name == "cap/lights.lp"),
        "{e}"
    );
}

#[test]
fn pairing_problems_give_their_variants() {
    let e = err_of(open(Kind::Zip, &good().without("cap/img04.png")));
    assert!(
        matches!(&e, CaptureError::MissingImage { name, named_in } if name == "img04.png" && named_in == "cap/lights.lp"),
        "{e}"
    );
    let e = err_of(open(
        Kind::Dir,
        &good().with("cap/thumbs/img04.jpg", png8(2, 2, 0)),
    ));
    assert!(
        matches!(&e, CaptureError::ExtraImage { name } if name == "cap/thumbs/img04.jpg"),
        "{e}"
    );
    let e = err_of(open(Kind::Tar, &good().with("cap/AMBIENT.JPG", png8(W, H, 0))));
    assert!(
        matches!(&e, CaptureError::AmbiguousAmbient { names } if names.len() == 2),
        "{e}"
    );
    let e = err_of(open(
        Kind::Zip,
        &good().with("cap/capture.json", r#"{"ambient": "gone.png"}"#),
    ));
    assert!(
        matches!(&e, CaptureError::MissingImage { name, named_in } if name == "gone.png" && named_in == "cap/capture.json"),
        "{e}"
    );
    let e = err_of(open(
        Kind::Zip,
        &good().with("cap/capture.json", r#"{"ambient": "img02.png"}"#),
    ));
    assert!(matches!(e, CaptureError::BadCaptureJson { .. }), "{e}");
    let e = err_of(open(
        Kind::Zip,
        &good().with("cap/capture.json", r#"{"title": 3}"#),
    ));
    assert!(matches!(e, CaptureError::BadCaptureJson { .. }), "{e}");
    let e = err_of(open(Kind::Zip, &good().with("cap/capture.json", "{")));
    assert!(matches!(e, CaptureError::BadCaptureJson { .. }), "{e}");
}

#[test]
fn image_headers_are_checked_at_open() {
    let e = err_of(open(Kind::Zip, &good().with("cap/img05.png", png8(W + 1, H, 5))));
    assert!(
        matches!(&e, CaptureError::SizeMismatch { name, expected: (W, H), found } if name == "cap/img05.png" && *found == (W + 1, H)),
        "{e}"
    );
    let e = err_of(open(
        Kind::Tar,
        &good().with("cap/ambient.png", png8(W, H + 2, 5)),
    ));
    assert!(
        matches!(&e, CaptureError::SizeMismatch { name, .. } if name == "cap/ambient.png"),
        "{e}"
    );
    let e = err_of(open(Kind::Dir, &good().with("cap/img02.png", Vec::new())));
    assert!(
        matches!(&e, CaptureError::CorruptImage { name, .. } if name == "cap/img02.png"),
        "{e}"
    );
    let random: Vec<u8> = (0..5000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let e = err_of(open(Kind::Dir, &good().with("cap/img02.png", random)));
    assert!(matches!(e, CaptureError::UnsupportedImage { .. }), "{e}");
    let webp = encode(&rgb8(W, H, 0), ImageFormat::WebP);
    let e = err_of(open(Kind::Zip, &good().with("cap/img02.png", webp)));
    assert!(matches!(e, CaptureError::UnsupportedImage { .. }), "{e}");
    // A JPEG whose header is garbage after the start marker.
    let mut jpeg = encode(&rgb8(W, H, 0), ImageFormat::Jpeg);
    for b in &mut jpeg[4..40] {
        *b = 0x55;
    }
    let e = err_of(open(Kind::Zip, &good().with("cap/img02.png", jpeg)));
    assert!(matches!(e, CaptureError::CorruptImage { .. }), "{e}");
    // EXR among 8-bit PNGs.
    let exr = exr_bytes(W as usize, H as usize, &["Y"], &vec![0.0; (W * H) as usize]);
    let e = err_of(open(Kind::Zip, &good().with("cap/img02.png", exr)));
    assert!(
        matches!(
            e,
            CaptureError::SampleKindMismatch {
                found: SampleKind::F32,
                ..
            }
        ),
        "{e}"
    );
}

/// A PNG that is only a signature and an IHDR claiming `w`×`h` (RGB, 8 bit).
fn png_header_only(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = b"IHDR".to_vec();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut crc = flate2::Crc::new();
    crc.update(&ihdr);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend_from_slice(&13u32.to_be_bytes());
    png.extend_from_slice(&ihdr);
    png.extend_from_slice(&crc.sum().to_be_bytes());
    png
}

#[test]
fn huge_image_header_is_refused_before_decoding() {
    let e = err_of(open(
        Kind::Zip,
        &good().with("cap/img02.png", png_header_only(100_000, 100_000)),
    ));
    assert!(
        matches!(&e, CaptureError::TooManyPixels { name, width: 100_000, height: 100_000, .. } if name == "cap/img02.png"),
        "{e}"
    );
    let limits = CaptureLimits {
        max_total_pixels: (W * H) as u64 * 6,
        ..CaptureLimits::default()
    };
    let e = err_of(open_with(Kind::Zip, &good(), &limits)); // 6 lights + ambient
    assert!(matches!(e, CaptureError::TooManyTotalPixels { .. }), "{e}");
}

#[test]
fn truncated_png_opens_but_fails_to_decode() {
    let png = png8(64, 64, 1);
    let files = Files::default()
        .with("l.lp", "1\na.png 0 0 1\n")
        .with("a.png", &png[..png.len() / 2]);
    for kind in [Kind::Dir, Kind::Zip] {
        let (_dir, c) = open(kind, &files);
        let e = c.unwrap().decode(0).unwrap_err();
        assert!(
            matches!(&e, CaptureError::CorruptImage { name, .. } if name == "a.png"),
            "{e}"
        );
    }
}

#[test]
fn corrupt_jpeg_data_fails_to_decode() {
    let jpeg = encode(&rgb8(64, 64, 1), ImageFormat::Jpeg);
    let files = Files::default()
        .with("l.lp", "1\na.jpg 0 0 1\n")
        .with("a.jpg", &jpeg[..jpeg.len() / 2]);
    let (_dir, c) = open(Kind::Tar, &files);
    let e = c.unwrap().decode(0).unwrap_err();
    assert!(matches!(e, CaptureError::CorruptImage { .. }), "{e}");
}

#[test]
fn not_an_archive() {
    let dir = tempfile::tempdir().unwrap();
    let e = Capture::open(&dir.path().join("nothing"), &CaptureLimits::default()).unwrap_err();
    assert!(matches!(e, CaptureError::NotFound { .. }), "{e}");
    for bytes in [
        Vec::new(),
        (0..4096u32).map(|i| (i * 7919 % 253) as u8).collect::<Vec<u8>>(),
    ] {
        let p = dir.path().join("c.zip");
        std::fs::write(&p, &bytes).unwrap();
        let e = Capture::open(&p, &CaptureLimits::default()).unwrap_err();
        assert!(matches!(e, CaptureError::UnknownFormat { .. }), "{e}");
    }
    let p = dir.path().join("c.tar.gz");
    std::fs::write(&p, gzip(b"just some text, no tar")).unwrap();
    let e = Capture::open(&p, &CaptureLimits::default()).unwrap_err();
    assert!(matches!(e, CaptureError::CorruptArchive { .. }), "{e}");
    assert_eq!(
        sniff(&zip_bytes(&good(), zip::CompressionMethod::Stored)),
        ArchiveKind::Zip
    );
    assert_eq!(sniff(&tar_bytes(&good())), ArchiveKind::Tar);
}

#[test]
fn unsafe_zip_entries_are_refused() {
    for name in [
        "../evil.png",
        "/abs/evil.png",
        "cap/../../evil.png",
        "C:\\evil.png",
    ] {
        let files = good().with(name, "x");
        let e = err_of(open(Kind::Zip, &files));
        assert!(
            matches!(&e, CaptureError::UnsafePath { name: n } if n == name),
            "{name}: {e}"
        );
    }
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default();
    zip.start_file("l.lp", opts).unwrap();
    zip.write_all(b"1\na.png 0 0 1\n").unwrap();
    zip.add_symlink("a.png", "/etc/passwd", opts).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c");
    std::fs::write(&p, zip.finish().unwrap().into_inner()).unwrap();
    let e = Capture::open(&p, &CaptureLimits::default()).unwrap_err();
    assert!(
        matches!(&e, CaptureError::Symlink { name } if name == "a.png"),
        "{e}"
    );
}

#[test]
fn unsafe_tar_entries_are_refused() {
    let base = tar_bytes(&good());
    let with_raw = |name: &str, kind: tar::EntryType, link: &str| {
        // Append after the good members (drop the two zero end blocks first).
        let mut tar = tar::Builder::new(base[..base.len() - 1024].to_vec());
        tar_raw(
            &mut tar,
            name,
            kind,
            link,
            if link.is_empty() { b"data" } else { b"" },
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c");
        std::fs::write(&p, tar.into_inner().unwrap()).unwrap();
        let r = Capture::open(&p, &CaptureLimits::default());
        (dir, r)
    };
    let e = err_of(with_raw("../evil.png", tar::EntryType::Regular, ""));
    assert!(matches!(e, CaptureError::UnsafePath { .. }), "{e}");
    let e = err_of(with_raw("/etc/evil.png", tar::EntryType::Regular, ""));
    assert!(matches!(e, CaptureError::UnsafePath { .. }), "{e}");
    let e = err_of(with_raw("cap/link.png", tar::EntryType::Symlink, "/etc/passwd"));
    assert!(
        matches!(&e, CaptureError::Symlink { name } if name == "cap/link.png"),
        "{e}"
    );
    let e = err_of(with_raw("cap/hard.png", tar::EntryType::Link, "cap/img02.png"));
    assert!(matches!(e, CaptureError::Symlink { .. }), "{e}");
    let e = err_of(with_raw("cap/fifo", tar::EntryType::Fifo, ""));
    assert!(matches!(e, CaptureError::UnsupportedEntry { .. }), "{e}");
    let e = err_of(with_raw("cap/img02.png", tar::EntryType::Regular, ""));
    assert!(
        matches!(&e, CaptureError::DuplicateEntry { name } if name == "cap/img02.png"),
        "{e}"
    );
    let e = err_of(with_raw("./cap//img02.png", tar::EntryType::Regular, ""));
    assert!(
        matches!(&e, CaptureError::DuplicateEntry { name } if name == "cap/img02.png"),
        "{e}"
    );
}

/// Replaces every occurrence of `from` with `to` (same length) in `bytes`.
fn patch(bytes: &mut [u8], from: &[u8], to: &[u8]) {
    assert_eq!(from.len(), to.len());
    let mut i = 0;
    while i + from.len() <= bytes.len() {
        if &bytes[i..i + from.len()] == from {
            bytes[i..i + from.len()].copy_from_slice(to);
        }
        i += 1;
    }
}

#[test]
fn duplicate_zip_entries_are_refused() {
    let mut zip = zip_bytes(
        &good().with("cap/dupA.txt", "1").with("cap/dupB.txt", "2"),
        zip::CompressionMethod::Deflated,
    );
    patch(&mut zip, b"cap/dupB.txt", b"cap/dupA.txt");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c");
    std::fs::write(&p, zip).unwrap();
    let e = Capture::open(&p, &CaptureLimits::default()).unwrap_err();
    assert!(
        matches!(&e, CaptureError::DuplicateEntry { name } if name == "cap/dupA.txt"),
        "{e}"
    );
}

/// A zip member of `zeros` zero bytes after `prefix`, written in chunks.
fn zip_with_zeros(files: &Files, name: &str, prefix: &[u8], zeros: usize) -> Vec<u8> {
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for (n, bytes) in &files.0 {
        zip.start_file(n.as_str(), opts).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.start_file(name, opts).unwrap();
    zip.write_all(prefix).unwrap();
    let chunk = vec![0u8; 1 << 20];
    for _ in 0..zeros >> 20 {
        zip.write_all(&chunk).unwrap();
    }
    zip.finish().unwrap().into_inner()
}

#[test]
fn zip_bomb_is_refused_by_its_declared_size() {
    let zip = zip_with_zeros(&good(), "cap/zeros.bin", b"", 100 << 20);
    assert!(
        zip.len() < 1 << 20,
        "the bomb compresses tiny ({} bytes)",
        zip.len()
    );
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c");
    std::fs::write(&p, zip).unwrap();
    let limits = CaptureLimits {
        max_entry_bytes: 10 << 20,
        ..CaptureLimits::default()
    };
    let e = Capture::open(&p, &limits).unwrap_err();
    assert!(
        matches!(&e, CaptureError::EntryTooLarge { name, size, .. } if name == "cap/zeros.bin" && *size == 100 << 20),
        "{e}"
    );
    let limits = CaptureLimits {
        max_total_bytes: 50 << 20,
        ..CaptureLimits::default()
    };
    let e = Capture::open(&p, &limits).unwrap_err();
    assert!(matches!(e, CaptureError::TotalTooLarge { .. }), "{e}");
}

#[test]
fn zip_entry_lying_about_its_size_is_cut_off_while_reading() {
    // A real PNG followed by 32 MB of zeros, declared as only the PNG's length.
    let png = png8(W, H, 2);
    let mut zip = zip_with_zeros(&good().without("cap/img02.png"), "cap/img02.png", &png, 32 << 20);
    let real = (png.len() + (32 << 20)) as u32;
    patch(&mut zip, &real.to_le_bytes(), &(png.len() as u32).to_le_bytes());
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c");
    std::fs::write(&p, zip).unwrap();
    let c = Capture::open(&p, &CaptureLimits::default()).unwrap();
    let e = c.decode(2).unwrap_err();
    assert!(matches!(e, CaptureError::CorruptArchive { .. }), "{e}");
    assert!(c.decode(1).is_ok());
}

#[test]
fn tar_gz_bomb_is_cut_off_while_inflating() {
    let mut tar = tar::Builder::new(Vec::new());
    let mut h = tar::Header::new_gnu();
    h.set_size(64 << 20);
    tar.append_data(&mut h, "zeros.bin", std::io::repeat(0).take(64 << 20))
        .unwrap();
    let gz = gzip(&tar.into_inner().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c");
    std::fs::write(&p, gz).unwrap();
    let limits = CaptureLimits {
        max_total_bytes: 8 << 20,
        ..CaptureLimits::default()
    };
    let e = Capture::open(&p, &limits).unwrap_err();
    assert!(
        matches!(e, CaptureError::TotalTooLarge { limit, .. } if limit == 8 << 20),
        "{e}"
    );
}

#[test]
fn entry_and_archive_limits() {
    let limits = CaptureLimits {
        max_entries: 5,
        ..CaptureLimits::default()
    };
    for kind in ALL {
        let e = err_of(open_with(kind, &good(), &limits));
        assert!(
            matches!(e, CaptureError::TooManyEntries { limit: 5 }),
            "{kind:?}: {e}"
        );
    }
    let limits = CaptureLimits {
        max_archive_bytes: 1000,
        ..CaptureLimits::default()
    };
    let e = err_of(open_with(Kind::Tar, &good(), &limits));
    assert!(
        matches!(e, CaptureError::ArchiveTooLarge { limit: 1000, .. }),
        "{e}"
    );
}

#[cfg(unix)]
#[test]
fn directory_symlinks_stay_inside_the_folder() {
    let (dir, root) = write(Kind::Dir, &good());
    let outside = dir.path().join("outside.png");
    std::fs::write(&outside, png8(W, H, 0)).unwrap();
    // A link to a file inside the folder is followed.
    std::fs::rename(root.join("cap/img02.png"), root.join("cap/real.bin")).unwrap();
    std::os::unix::fs::symlink(root.join("cap/real.bin"), root.join("cap/img02.png")).unwrap();
    let c = Capture::open(&root, &CaptureLimits::default()).unwrap();
    assert_eq!(c.decode(2).unwrap().data, PixelData::U8(rgb8(W, H, 2).into_raw()));
    // A link out of it is refused.
    std::fs::remove_file(root.join("cap/img02.png")).unwrap();
    std::os::unix::fs::symlink(&outside, root.join("cap/img02.png")).unwrap();
    let e = Capture::open(&root, &CaptureLimits::default()).unwrap_err();
    assert!(
        matches!(&e, CaptureError::Symlink { name } if name == "cap/img02.png"),
        "{e}"
    );
    // So is a link to a directory, even inside.
    std::fs::remove_file(root.join("cap/img02.png")).unwrap();
    std::fs::rename(root.join("cap/real.bin"), root.join("cap/img02.png")).unwrap();
    std::os::unix::fs::symlink(root.join("cap"), root.join("cap/loop")).unwrap();
    let e = Capture::open(&root, &CaptureLimits::default()).unwrap_err();
    assert!(matches!(e, CaptureError::Symlink { .. }), "{e}");
}

#[cfg(unix)]
#[test]
fn non_utf8_names_are_reported() {
    use std::os::unix::ffi::OsStrExt;
    let (_dir, root) = write(Kind::Dir, &good());
    let bad = std::ffi::OsStr::from_bytes(b"caf\xe9.png");
    if std::fs::write(root.join("cap").join(bad), b"x").is_err() {
        return; // the file system refuses such names itself
    }
    let e = Capture::open(&root, &CaptureLimits::default()).unwrap_err();
    assert!(matches!(e, CaptureError::NonUtf8Name { .. }), "{e}");
}

/// An EXIF block (the TIFF structure of a JPEG APP1 / PNG eXIf) holding only
/// the Orientation tag, little-endian.
fn exif_orientation_block(value: u16) -> Vec<u8> {
    let mut b = b"II*\0".to_vec();
    b.extend(8u32.to_le_bytes());
    b.extend(1u16.to_le_bytes());
    b.extend(0x0112u16.to_le_bytes());
    b.extend(3u16.to_le_bytes());
    b.extend(1u32.to_le_bytes());
    b.extend(value.to_le_bytes());
    b.extend([0, 0]);
    b.extend(0u32.to_le_bytes());
    b
}

/// `img` encoded as PNG or JPEG with the EXIF orientation `value`.
fn with_orientation(img: &ImageBuffer<Rgb<u8>, Vec<u8>>, format: ImageFormat, value: u16) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    let (w, h) = img.dimensions();
    let exif = exif_orientation_block(value);
    match format {
        ImageFormat::Png => {
            let mut enc = image::codecs::png::PngEncoder::new(&mut out);
            enc.set_exif_metadata(exif).unwrap();
            enc.write_image(img.as_raw(), w, h, image::ExtendedColorType::Rgb8)
                .unwrap();
        }
        _ => {
            let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95);
            enc.set_exif_metadata(exif).unwrap();
            enc.write_image(img.as_raw(), w, h, image::ExtendedColorType::Rgb8)
                .unwrap();
        }
    }
    out
}

/// Photos shot with the camera on its side (EXIF orientation 6, "turn 90°
/// clockwise to display") are fitted as displayed: the capture is H × W, each
/// photo equals the `image` crate's own decode turned by its own
/// `apply_orientation`, and the `.lp` lights (read in the stored frame) are
/// turned with them: stored +x (right) becomes displayed −y (down).
#[test]
fn exif_orientation_turns_photos_and_lp_lights_upright() {
    use image::metadata::Orientation;
    for format in [ImageFormat::Png, ImageFormat::Jpeg] {
        let ext = if format == ImageFormat::Png { "png" } else { "jpg" };
        let lights = [[0.5, 0.25, 1.0], [-0.6, 0.3, 0.7], [0.1, -0.9, 0.4]];
        let mut lp = "3\n".to_string();
        let mut files = Files::default();
        for (k, [x, y, z]) in lights.iter().enumerate() {
            lp += &format!("p{k}.{ext} {x} {y} {z}\n");
            files = files.with(
                &format!("p{k}.{ext}"),
                with_orientation(&rgb8(W, H, k as u32), format, 6),
            );
        }
        files = files.with("l.lp", lp).with(
            &format!("ambient.{ext}"),
            with_orientation(&rgb8(W, H, 9), format, 6),
        );
        let (_dir, c) = open(Kind::Zip, &files);
        let c = c.unwrap();
        assert_eq!((c.width(), c.height()), (H, W), "{ext}");
        for (k, &[x, y, z]) in lights.iter().enumerate() {
            let bytes = &files
                .0
                .iter()
                .find(|(n, _)| n == &format!("p{k}.{ext}"))
                .unwrap()
                .1;
            let mut reference = if ext == "jpg" {
                image::DynamicImage::ImageRgb8(libjpeg_rgb(bytes))
            } else {
                image::load_from_memory(bytes).unwrap()
            };
            reference.apply_orientation(Orientation::Rotate90);
            let got = c.decode(k).unwrap();
            assert_eq!((got.width, got.height), (H, W));
            assert_eq!(
                got.data,
                PixelData::U8(reference.into_rgb8().into_raw()),
                "{ext} {k}"
            );
            let want = LightDir::new(y, -x, z).unwrap();
            let l = c.lights()[k];
            assert!(
                (l.x - want.x).abs() < 1e-12 && (l.y - want.y).abs() < 1e-12 && (l.z - want.z).abs() < 1e-12,
                "{ext} {k}: {l:?} vs {want:?}"
            );
        }
        let ambient = c.decode_ambient().unwrap().unwrap();
        assert_eq!((ambient.width, ambient.height), (H, W));
    }
}

/// Orientation 1 written out is the same as no tag.
#[test]
fn exif_orientation_one_changes_nothing() {
    let files = Files::default()
        .with("l.lp", "1\na.png 0.3 -0.2 0.9\n")
        .with("a.png", with_orientation(&rgb8(W, H, 2), ImageFormat::Png, 1));
    let (_dir, c) = open(Kind::Dir, &files);
    let c = c.unwrap();
    assert_eq!((c.width(), c.height()), (W, H));
    assert_eq!(c.decode(0).unwrap().data, PixelData::U8(rgb8(W, H, 2).into_raw()));
    assert_eq!(c.lights()[0], LightDir::new(0.3, -0.2, 0.9).unwrap());
}

/// Photos (or the ambient photo) that disagree on their orientation are
/// refused, naming the photo and both orientations.
#[test]
fn mixed_exif_orientations_are_refused() {
    let base = Files::default()
        .with("l.lp", "2\na.jpg 0 0 1\nb.jpg 0.5 0 1\n")
        .with("a.jpg", with_orientation(&rgb8(W, H, 0), ImageFormat::Jpeg, 6));
    let mixed = base
        .clone()
        .with("b.jpg", with_orientation(&rgb8(W, H, 1), ImageFormat::Jpeg, 1));
    match err_of(open(Kind::Zip, &mixed)) {
        CaptureError::MixedOrientation {
            name,
            expected,
            found,
        } => {
            assert_eq!(name, "b.jpg");
            assert_eq!(expected, "6 (turned 90° clockwise)");
            assert_eq!(found, "1 (as stored)");
        }
        other => panic!("{other:?}"),
    }
    // an untagged photo counts as orientation 1
    let untagged = base
        .clone()
        .with("b.jpg", encode(&rgb8(W, H, 1), ImageFormat::Jpeg));
    assert!(matches!(
        err_of(open(Kind::Zip, &untagged)),
        CaptureError::MixedOrientation { .. }
    ));
    let ambient = base
        .with("b.jpg", with_orientation(&rgb8(W, H, 1), ImageFormat::Jpeg, 6))
        .with(
            "ambient.jpg",
            with_orientation(&rgb8(W, H, 2), ImageFormat::Jpeg, 3),
        );
    match err_of(open(Kind::Dir, &ambient)) {
        CaptureError::MixedOrientation { name, found, .. } => {
            assert_eq!(
                (name.as_str(), found.as_str()),
                ("ambient.jpg", "3 (turned 180°)")
            );
        }
        other => panic!("{other:?}"),
    }
}
