//! A capture archive (zip, tar, tar.gz, by content) of any bytes: open, then
//! decode every image, under small limits.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let mut file = tempfile::NamedTempFile::new().unwrap();
    std::io::Write::write_all(&mut file, data).unwrap();
    let limits = relume::capture::Limits {
        max_entry_bytes: 1 << 20,
        max_total_bytes: 4 << 20,
        max_pixels_per_image: 1 << 16,
        max_total_pixels: 1 << 20,
        max_lp_bytes: 1 << 16,
        ..relume::capture::Limits::default()
    };
    if let Ok(cap) = relume::capture::Capture::open(file.path(), &limits) {
        for i in 0..cap.lights().len() {
            let _ = cap.decode(i);
        }
        let _ = cap.decode_ambient();
    }
});
