//! The query parsers of the HTTP API (light, region, size, level, k, format,
//! planes, paging) on any text.
#![no_main]
use relume::http::params::*;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let mut parts = text.splitn(3, '&');
    let (a, b, c) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    if let Ok(l) = parse_light(Some(a)) {
        assert!(l.x.is_finite() && l.y.is_finite() && l.z.is_finite());
    }
    let _ = parse_region(Some(a));
    let _ = parse_level(a);
    let _ = parse_tile_coordinate(a);
    let _ = parse_size(Some(a), Some(b), Some(c));
    let _ = parse_size(Some(a), None, None);
    if let Ok(k) = parse_k(Some(a)) {
        assert!(k.is_finite());
    }
    let _ = parse_format(Some(a), Some(b));
    let _ = parse_planes(Some(a));
    let _ = parse_paging(Some(a), Some(b));
    let _ = parse_sha256(a);
    let _ = parse_id("texture", a);
});
