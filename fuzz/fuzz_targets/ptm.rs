//! The HP .ptm reader on any bytes.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(maps) = relume::interchange::ptm::read(data) {
        assert_eq!(maps.coef.len(), maps.texels() * 6);
    }
});
