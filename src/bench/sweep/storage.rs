//! The storage section: bits × zstd level × prediction filters, bytes per
//! texel of level 0's tiles against the error quantisation adds.

use super::*;

/// Level 0's codes as the bytes a tile stores (little-endian for 16-bit).
fn raw_code_bytes(q: &QuantMaps) -> Vec<u8> {
    let codes = q.color.iter().chain(&q.coef);
    match q.params.bits {
        Bits::B8 => codes.map(|&c| c as u8).collect(),
        Bits::B16 => codes.flat_map(|c| c.to_le_bytes()).collect(),
    }
}

/// Encodes every tile of level 0; total bytes.
fn encode_level(q: &QuantMaps, tile_size: u32, zstd_level: i32, filters: &[Filter]) -> Result<usize> {
    let mut total = 0;
    for ty in 0..tile::tiles_across(q.height, tile_size) {
        for tx in 0..tile::tiles_across(q.width, tile_size) {
            let geom = TileGeometry::for_tile(q.width, q.height, tile_size, 1, tx, ty).expect("tile in grid");
            total += tile::encode_tile_with(q, None, &geom, zstd_level, filters)?.len();
        }
    }
    Ok(total)
}

pub(super) fn storage_section(o: &SweepOptions, r: &Reference, rows: &mut Vec<Row>) -> Result<()> {
    let held = held_out_lights(o.held, SEED, &spread_lights(o.reference_lights));
    let size = r.maps.width;
    let filter_sets: [(&str, &[Filter]); 2] = [("all", &Filter::ALL), ("gradient", &[Filter::Gradient])];
    for bits in [Bits::B8, Bits::B16] {
        let q = r.maps.quantise(bits);
        let e = quantisation_error(&r.maps, &q, &held);
        let raw = raw_code_bytes(&q);
        for &level in &o.zstd_levels {
            for (name, filters) in filter_sets {
                let mut floor = Vec::new();
                let mut enc = Vec::new();
                let mut bytes = 0;
                for _ in 0..o.reps.max(1) {
                    let start = Instant::now();
                    std::hint::black_box(zstd::bulk::compress(&raw, 1)?);
                    floor.push(start.elapsed());
                    let start = Instant::now();
                    bytes = encode_level(&q, 256, level, filters)?;
                    enc.push(start.elapsed());
                }
                let mut row = Row::new(
                    "storage",
                    r.scene.name(),
                    size,
                    o.reference_lights,
                    format!("bits={} zstd={level} filters={name}", bits.count()),
                )
                .timed("zstd-1 raw", median(enc), median(floor), o.reps.max(1))
                .error(&e);
                row.bytes_per_texel = bytes as f64 / q.texels() as f64;
                rows.push(row);
            }
        }
    }
    Ok(())
}
