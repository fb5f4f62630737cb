//! The .lp parser on any text (bytes decoded lossily, as any text reaches it).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(lights) = relume::capture::parse_lp(&text, "fuzz.lp") {
        for (_, l) in lights {
            let n = (l.x * l.x + l.y * l.y + l.z * l.z).sqrt();
            assert!((n - 1.0).abs() < 1e-9, "{l:?}");
        }
    }
});
