//! The tile payload decoder and the plane-group selector on any bytes.
#![no_main]
use relume::codec::tile::{decode_tile, parse_header, select_groups, GroupSet};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = parse_header(data);
    let _ = decode_tile(data, 1 << 20);
    if let Some(&b) = data.first() {
        let sets = [GroupSet::NONE, GroupSet::COLOR, GroupSet::COEF, GroupSet::COLOR.union(GroupSet::COEF)];
        let _ = select_groups(data, sets[b as usize % 4]);
    }
});
