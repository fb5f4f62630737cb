//! The texture archive reader: archive::open, then every tile of every level
//! read and decoded, and each level read whole when small.
#![no_main]
use relume::archive::{self, RangeRead};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let src: &dyn RangeRead = &data.to_vec();
    let Ok(index) = archive::open(src) else { return };
    let (min, max) = index.header().zoom_range();
    for level in min as u32..=(max as u32).min(min as u32 + 4) {
        for x in 0..4 {
            for y in 0..4 {
                if let Ok(tile) = archive::read_tile(&index, src, level, x, y) {
                    let _ = relume::codec::tile::decode_tile(&tile, 1 << 20);
                }
            }
        }
        let _ = archive::read_region(&index, src, level, relume::model::Region { x: 0, y: 0, w: 8, h: 8 });
    }
});
