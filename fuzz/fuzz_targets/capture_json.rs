//! capture.json beside a valid one-light capture: any bytes, through Capture::open.
#![no_main]
use std::sync::OnceLock;

static PNG: OnceLock<Vec<u8>> = OnceLock::new();

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let png = PNG.get_or_init(|| {
        let img = image::RgbImage::from_pixel(2, 2, image::Rgb([9, 99, 199]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    });
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.png"), png).unwrap();
    std::fs::write(dir.path().join("ambient.png"), png).unwrap();
    std::fs::write(dir.path().join("l.lp"), "1\na.png 0 0 1\n").unwrap();
    std::fs::write(dir.path().join("capture.json"), data).unwrap();
    if let Ok(cap) = relume::capture::Capture::open(dir.path(), &relume::capture::Limits::default()) {
        let _ = cap.decode(0);
        let _ = cap.decode_ambient();
    }
});
