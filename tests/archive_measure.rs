//! Not tests: measurements for the report (run with `--ignored --nocapture`).
//! Bytes per texel of a 512×512 synthetic texture at 8 and 16 bits, and
//! encode/decode throughput. Nothing here asserts a timing.

mod archive_common;

use std::time::Instant;

use relume::archive::{build_manifest, open, read_tile, write_with_stats, ManifestInput, WriteOptions};
use relume::codec::tile::decode_tile;
use relume::model::{Bits, LightDir, ValueSpace};
use relume::pyramid::{self, MipFilter};

#[test]
#[ignore]
fn measure_bytes_per_texel_and_throughput() {
    let (w, h) = (512u32, 512u32);
    let maps = archive_common::bump_maps(w, h, 7, true);
    // a noise-like residual, as a real fit leaves
    let residual: Vec<f32> = (0..maps.texels())
        .map(|t| 0.004 + 0.003 * (((t as u64 * 2_654_435_761) % 1000) as f32 / 1000.0))
        .collect();
    for with_residual in [false, true] {
        let r: &[f32] = if with_residual { &residual } else { &[] };
        let p = pyramid::build(&maps, r, MipFilter::Refactor);
        for bits in [Bits::B8, Bits::B16] {
            let levels = p.quantise(bits);
            let manifest = build_manifest(ManifestInput {
                width: w,
                height: h,
                tile_size: 256,
                border: 1,
                value_space: ValueSpace::Encoded,
                quant: p.quant_params(bits),
                residual: p.residual_quant(bits),
                lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
                fit: None,
                title: None,
                source_sha256: None,
                mip_filter: MipFilter::Refactor,
            })
            .unwrap();
            let opts = WriteOptions::for_manifest(&manifest);
            let planes = if with_residual { 10 } else { 9 };
            let raw: usize = levels.iter().map(|l| l.texels() * planes * bits.bytes()).sum();
            let mut out = Vec::new();
            let t0 = Instant::now();
            let stats = write_with_stats(&mut out, &manifest, &levels, &p.residual, &opts).unwrap();
            let enc = t0.elapsed().as_secs_f64();
            let index = open(&out).unwrap();
            let t1 = Instant::now();
            let mut decoded = 0usize;
            for info in &index.manifest.levels {
                for ty in 0..info.tiles_y {
                    for tx in 0..info.tiles_x {
                        let payload = read_tile(&index, &out, info.level, tx, ty).unwrap();
                        let d = decode_tile(&payload, index.manifest.max_tile_texels()).unwrap();
                        decoded += d.texels() * planes * bits.bytes();
                    }
                }
            }
            let dec = t1.elapsed().as_secs_f64();
            let l0: u64 = {
                let info = &index.manifest.levels[0];
                (0..info.tiles_y)
                    .flat_map(|y| (0..info.tiles_x).map(move |x| (x, y)))
                    .map(|(x, y)| index.tile_range(0, x, y).unwrap().unwrap())
                    .map(|r| r.end - r.start)
                    .sum()
            };
            println!(
                "{w}×{h} {}-bit{}: archive {} B = {:.3} B/texel (level-0 tiles {:.3} B/texel, raw {} B/texel); \
                 {} tiles, {} unique; encode {:.1} MB/s, decode {:.1} MB/s (raw plane bytes, zstd level {})",
                bits.count(),
                if with_residual { " +residual" } else { "" },
                stats.bytes,
                stats.bytes as f64 / (w * h) as f64,
                l0 as f64 / (w * h) as f64,
                planes * bits.bytes(),
                stats.tiles,
                stats.unique_tiles,
                raw as f64 / enc / 1e6,
                decoded as f64 / dec / 1e6,
                opts.zstd_level
            );
        }
    }
}

/// CPU seconds of the calling thread (Linux /proc), immune to other load.
fn thread_cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
    let rest = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // fields 14 and 15 of stat (utime, stime) are 12 and 13 after the name
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}

#[test]
#[ignore]
fn measure_single_thread_codec_throughput() {
    use relume::codec::tile::{encode_tile, TileGeometry};
    let maps = archive_common::bump_maps(512, 512, 7, true);
    for bits in [Bits::B8, Bits::B16] {
        let q = maps.quantise(bits);
        let tiles: Vec<TileGeometry> = (0..4)
            .map(|i| TileGeometry::for_tile(512, 512, 256, 1, i % 2, i / 2).unwrap())
            .collect();
        for level in [1, 3, 9] {
            let reps = 3;
            let c0 = thread_cpu();
            let mut payloads = Vec::new();
            for _ in 0..reps {
                payloads = tiles
                    .iter()
                    .map(|g| encode_tile(&q, None, g, level).unwrap())
                    .collect();
            }
            let enc = thread_cpu() - c0;
            let c1 = thread_cpu();
            for _ in 0..reps * 10 {
                for p in &payloads {
                    decode_tile(p, 258 * 258).unwrap();
                }
            }
            let dec = (thread_cpu() - c1) / 10.0;
            let filters: Vec<String> = payloads
                .iter()
                .map(|p| {
                    format!(
                        "{:?}",
                        relume::codec::tile::parse_header(p)
                            .unwrap()
                            .groups
                            .iter()
                            .map(|g| g.filter)
                            .collect::<Vec<_>>()
                    )
                })
                .collect();
            let raw = (reps * 4 * 258 * 258 * 9 * bits.bytes()) as f64;
            let stored: usize = payloads.iter().map(|p| p.len()).sum();
            println!(
                "{}-bit zstd {level}: {:.3} B/texel; encode {:.1} MB/s, decode {:.1} MB/s per CPU-second; filters {}",
                bits.count(),
                stored as f64 / (512.0 * 512.0),
                raw / enc / 1e6,
                raw / dec / 1e6,
                filters.join(" ")
            );
        }
    }
}

#[test]
#[ignore]
fn measure_size_by_filter() {
    use relume::codec::tile::{encode_tile_with, Filter, TileGeometry};
    let maps = archive_common::bump_maps(512, 512, 7, true);
    for bits in [Bits::B8, Bits::B16] {
        let q = maps.quantise(bits);
        let tiles: Vec<TileGeometry> = (0..4)
            .map(|i| TileGeometry::for_tile(512, 512, 256, 1, i % 2, i / 2).unwrap())
            .collect();
        let sizes: Vec<String> = Filter::ALL
            .iter()
            .map(|&f| {
                let n: usize = tiles
                    .iter()
                    .map(|g| encode_tile_with(&q, None, g, 9, &[f]).unwrap().len())
                    .sum();
                format!("{f:?} {:.3}", n as f64 / (512.0 * 512.0))
            })
            .collect();
        println!("{}-bit B/texel by filter: {}", bits.count(), sizes.join(", "));
    }
}
