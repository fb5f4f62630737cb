//! Texture archive: write → open → read back exactly, deduplication, and
//! refusal of truncated, corrupted and absurd archives (never a panic).

mod archive_common;

use std::collections::HashSet;
use std::io::Write;

use relume::archive::{
    self, build_manifest, open, read_level, read_region, read_tile, write, write_to_file, write_with_stats,
    ArchiveError, ArchiveIndex, Header, Manifest, ManifestInput, RangeRead, WriteOptions,
};
use relume::codec::tile::{decode_tile, encode_tile, TileGeometry};
use relume::model::{Bits, FloatMaps, LightDir, QuantMaps, Region, ValueSpace};
use relume::pyramid::{self, MipFilter, Pyramid};

struct Built {
    manifest: Manifest,
    levels: Vec<QuantMaps>,
    residual: Vec<Vec<f32>>,
    opts: WriteOptions,
    bytes: Vec<u8>,
}

fn build(maps: &FloatMaps, bits: Bits, tile: u32, border: u32, with_residual: bool) -> Built {
    let residual: Vec<f32> = if with_residual {
        (0..maps.texels()).map(|t| (t % 17) as f32 * 0.01).collect()
    } else {
        Vec::new()
    };
    let p: Pyramid = pyramid::build(maps, &residual, MipFilter::Refactor);
    let levels = p.quantise(bits);
    let manifest = build_manifest(ManifestInput {
        width: maps.width,
        height: maps.height,
        tile_size: tile,
        border,
        value_space: ValueSpace::Encoded,
        quant: p.quant_params(bits),
        residual: p.residual_quant(bits),
        lights: vec![LightDir::new(0.0, 0.0, 1.0).unwrap()],
        fit: None,
        title: Some("test".into()),
        source_sha256: None,
        mip_filter: MipFilter::Refactor,
    })
    .unwrap();
    let opts = WriteOptions {
        tile_size: tile,
        border,
        zstd_level: 3,
    };
    let mut bytes = Vec::new();
    let n = write(&mut bytes, &manifest, &levels, &p.residual, &opts).unwrap();
    assert_eq!(n, bytes.len() as u64);
    Built {
        manifest,
        levels,
        residual: p.residual,
        opts,
        bytes,
    }
}

#[test]
fn every_tile_reads_back_exactly() {
    let maps = archive_common::bump_maps(45, 30, 1, true);
    for bits in [Bits::B8, Bits::B16] {
        let b = build(&maps, bits, 16, 1, true);
        let index = open(&b.bytes).unwrap();
        assert_eq!(index.manifest, b.manifest);
        assert_eq!(index.manifest.levels.len(), 7);
        assert_eq!(index.manifest.mip_filter, "refactor");
        let rq = index.manifest.residual_quant().unwrap();
        for (l, q) in b.levels.iter().enumerate() {
            let l = l as u32;
            assert_eq!(&read_level(&index, &b.bytes, l).unwrap(), q, "{bits:?} level {l}");
            let info = &index.manifest.levels[l as usize];
            for ty in 0..info.tiles_y {
                for tx in 0..info.tiles_x {
                    let payload = read_tile(&index, &b.bytes, l, tx, ty).unwrap();
                    let d = decode_tile(&payload, index.manifest.max_tile_texels()).unwrap();
                    let g = TileGeometry::for_tile(info.width, info.height, 16, 1, tx, ty).unwrap();
                    let (x0, y0) = g.stored_origin();
                    let res = d.residual.as_ref().unwrap();
                    for y in 0..d.height {
                        for x in 0..d.width {
                            let t = ((y0 + y) * info.width + x0 + x) as usize;
                            let want = rq.encode(b.residual[l as usize][t], bits);
                            assert_eq!(res[(y * d.width + x) as usize], want);
                        }
                    }
                }
            }
        }
        // a region across tile seams equals the crop of the level
        let r = Region {
            x: 13,
            y: 9,
            w: 20,
            h: 17,
        };
        assert_eq!(
            read_region(&index, &b.bytes, 0, r).unwrap(),
            b.levels[0].crop(r).unwrap()
        );
        // outside the grid or the level
        assert!(matches!(
            index.tile_range(0, 3, 0),
            Err(ArchiveError::NoSuchTile { level: 0, x: 3, y: 0 })
        ));
        assert!(matches!(
            index.tile_range(7, 0, 0),
            Err(ArchiveError::NoSuchLevel(7))
        ));
        let outside = Region {
            x: 40,
            y: 0,
            w: 6,
            h: 1,
        };
        assert!(matches!(
            read_region(&index, &b.bytes, 0, outside),
            Err(ArchiveError::BadRegion(_))
        ));
        assert!(matches!(
            read_level(&index, &b.bytes, 9),
            Err(ArchiveError::NoSuchLevel(9))
        ));
        // zooms: level L at z = levels − 1 − L
        assert_eq!(index.header().zoom_range(), (0, 6));
        assert!(index.header().clustered());
    }
}

#[test]
fn files_are_written_atomically_and_read_by_range() {
    let maps = archive_common::bump_maps(20, 20, 2, false);
    let b = build(&maps, Bits::B8, 8, 1, false);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.pmtiles");
    let stats = relume::atomic_file::write_with(&path, |f| {
        write_to_file(f, &b.manifest, &b.levels, &b.residual, &b.opts)
    })
    .unwrap();
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no temporary left behind"
    );
    let file = std::fs::File::open(&path).unwrap();
    assert_eq!(file.size(), Some(stats.bytes));
    let index = open(&file).unwrap();
    assert_eq!(read_level(&index, &file, 0).unwrap(), b.levels[0]);
    assert!(index.manifest.residual_quant().is_none());
    // identical archives from the stream writer and the file writer
    assert_eq!(std::fs::read(&path).unwrap(), b.bytes);
    assert!(file.read_range(stats.bytes - 1..stats.bytes + 1).is_err());
}

#[test]
fn identical_tiles_are_stored_once() {
    // left half random, right half one constant texel
    let (w, h, t) = (64u32, 48u32, 8u32);
    let mut maps = archive_common::bump_maps(w, h, 3, true);
    for y in 0..h {
        for x in w / 2..w {
            let i = (y * w + x) as usize;
            maps.color[i * 3..i * 3 + 3].copy_from_slice(&[1.0, 0.8, 0.5]);
            maps.coef[i * 6..i * 6 + 6].copy_from_slice(&[-0.4, -0.4, 0.0, 0.0, 0.0, 0.8]);
        }
    }
    let b = build(&maps, Bits::B8, t, 1, false);
    // the distinct payloads, found independently of the writer
    let mut distinct = HashSet::new();
    let mut distinct_bytes = 0u64;
    let mut total = 0u64;
    for (l, info) in b.manifest.levels.iter().enumerate() {
        for ty in 0..info.tiles_y {
            for tx in 0..info.tiles_x {
                let g = TileGeometry::for_tile(info.width, info.height, t, 1, tx, ty).unwrap();
                let p = encode_tile(&b.levels[l], None, &g, 3).unwrap();
                total += 1;
                if distinct.insert(p.clone()) {
                    distinct_bytes += p.len() as u64;
                }
            }
        }
    }
    let index = open(&b.bytes).unwrap();
    assert_eq!(index.addressed_tiles(), total);
    assert_eq!(index.unique_tiles() as u64, distinct.len() as u64);
    assert_eq!(index.header().tile_contents(), distinct.len() as u64);
    let data = index.header().data_range();
    assert_eq!(data.end - data.start, distinct_bytes);
    // level 0 is 8×6 tiles; the tiles whose stored texels are all constant are
    // columns 5..=7 (column 4's left border reaches the random half): they
    // fall into 6 classes (top/middle/bottom × right edge or not), so at
    // least 3·6 − 6 = 12 payloads are saved at level 0 alone
    assert!(
        total - distinct.len() as u64 >= 12,
        "{total} tiles, {} distinct",
        distinct.len()
    );
    let stats = write_with_stats(&mut Vec::new(), &b.manifest, &b.levels, &b.residual, &b.opts).unwrap();
    assert_eq!(
        (stats.tiles, stats.unique_tiles, stats.tile_bytes),
        (total, distinct.len() as u64, distinct_bytes)
    );
    // and every tile still reads back
    for (l, q) in b.levels.iter().enumerate() {
        assert_eq!(&read_level(&index, &b.bytes, l as u32).unwrap(), q);
    }
}

/// Opens and reads every tile of every level; Ok only if all of it works.
fn open_and_read_all(bytes: &[u8]) -> Result<(ArchiveIndex, Vec<QuantMaps>), ArchiveError> {
    let src = bytes.to_vec();
    let index = open(&src)?;
    let levels = (0..index.manifest.levels.len() as u32)
        .map(|l| read_level(&index, &src, l))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((index, levels))
}

fn small_archive() -> Built {
    build(&archive_common::bump_maps(24, 17, 4, true), Bits::B8, 8, 1, true)
}

#[test]
fn truncated_archives_are_refused_at_every_cut() {
    let b = small_archive();
    let len = b.bytes.len();
    let cuts: Vec<usize> = (0..200)
        .chain((200..len).step_by(37))
        .chain(len - 64..len)
        .collect();
    for cut in cuts {
        let r = open_and_read_all(&b.bytes[..cut]);
        assert!(r.is_err(), "cut at {cut} of {len}");
    }
    assert!(matches!(
        open(&b.bytes[..10].to_vec()),
        Err(ArchiveError::NotAnArchive(_))
    ));
    assert!(matches!(open(&Vec::new()), Err(ArchiveError::NotAnArchive(_))));
}

#[test]
fn flipped_bytes_error_or_change_nothing() {
    let b = small_archive();
    let (_, original) = open_and_read_all(&b.bytes).unwrap();
    let index = open(&b.bytes).unwrap();
    let [root, meta, _] = index.header().index_ranges();
    let data = index.header().data_range();
    // every header byte, the root directory, the metadata, and a sample of the tiles
    let positions: Vec<usize> = (0..127)
        .chain(root.start as usize..root.end as usize)
        .chain(meta.start as usize..meta.end as usize)
        .chain((data.start as usize..data.end as usize).step_by(13))
        .collect();
    let mut refused = 0;
    for &at in &positions {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut q = b.bytes.clone();
            q[at] ^= flip;
            match open_and_read_all(&q) {
                Err(_) => refused += 1,
                // whatever was accepted must read back identically
                Ok((_, levels)) => assert!(levels == original, "byte {at} ^ {flip:#x} changed the texture"),
            }
        }
    }
    // the fields that locate data must never be silently wrong
    for at in (8..40).chain(56..72).chain(0..8).chain(97..100) {
        for flip in [0x01u8, 0x10, 0x80] {
            let mut q = b.bytes.clone();
            q[at] ^= flip;
            assert!(
                open_and_read_all(&q).is_err(),
                "header byte {at} ^ {flip:#x} accepted"
            );
        }
    }
    assert!(
        refused > positions.len(),
        "{refused} of {} flips refused",
        positions.len() * 3
    );
}

/// A v3 header with the given sections, internal compression none.
fn header_bytes(root: (u64, u64), meta: (u64, u64), leaves: (u64, u64), data: (u64, u64)) -> Vec<u8> {
    let mut h = b"PMTiles\x03".to_vec();
    for v in [
        root.0, root.1, meta.0, meta.1, leaves.0, leaves.1, data.0, data.1, 1, 1, 1,
    ] {
        h.extend_from_slice(&v.to_le_bytes());
    }
    h.extend_from_slice(&[1, 1, 1, 0, 0, 0]); // clustered, internal none, tile none, type 0, zooms
    h.resize(127, 0);
    h
}

fn varints(values: &[u64]) -> Vec<u8> {
    let mut out = Vec::new();
    for &v in values {
        let mut v = v;
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                out.push(byte);
                break;
            }
            out.push(byte | 0x80);
        }
    }
    out
}

#[test]
fn absurd_offsets_lengths_and_counts_are_refused() {
    let b = small_archive();
    let m = serde_json::to_vec(&b.manifest).unwrap();
    let ml = m.len() as u64;
    let corrupt = |r: Result<ArchiveIndex, ArchiveError>| matches!(r, Err(ArchiveError::Corrupt(_)));
    // header ranges
    for (root, meta, leaves, data) in [
        ((127, u64::MAX), (200, ml), (0, 0), (0, 10)),
        ((127, 10), (u64::MAX - 1, 5), (0, 0), (0, 10)),
        ((127, 10), (200, 1 << 40), (0, 0), (0, 10)),
        ((127, 10), (200, ml), (5, 1 << 40), (0, 10)),
        ((127, 10), (200, ml), (0, 0), (u64::MAX, 2)),
        ((20_000, 10), (200, ml), (0, 0), (0, 10)),
        ((0, 10), (200, ml), (0, 0), (0, 10)),
        ((127, 0), (200, ml), (0, 0), (0, 10)),
    ] {
        let h = header_bytes(root, meta, leaves, data);
        let parsed = Header::parse(&h);
        assert!(
            matches!(parsed, Err(ArchiveError::Corrupt(_))),
            "{root:?} {meta:?} {leaves:?} {data:?}"
        );
    }
    // ranges beyond a small file
    let mut file = header_bytes((127, 5), (132, ml), (0, 0), (132 + ml, 1 << 30));
    file.extend_from_slice(&varints(&[1, 0, 1, 10, 1]));
    file.extend_from_slice(&m);
    assert!(corrupt(open(&file)));

    // directories (uncompressed) against a valid manifest
    let from = |root: &[u8], leaves: &[u8], data_len: u64| {
        let h = header_bytes(
            (127, root.len() as u64),
            (1000, ml),
            (5000, leaves.len() as u64),
            (10_000, data_len),
        );
        let header = Header::parse(&h).unwrap();
        ArchiveIndex::from_parts(&header, root, &m, leaves)
    };
    // a sane one: one run covering tile 0
    assert!(from(&varints(&[1, 0, 1, 10, 1]), &[], 10).is_ok());
    // parts of the wrong length
    let h = Header::parse(&header_bytes((127, 5), (1000, ml), (0, 0), (10_000, 10))).unwrap();
    assert!(corrupt(ArchiveIndex::from_parts(
        &h,
        &varints(&[1, 0, 1, 10]),
        &m,
        &[]
    )));
    // an entry count far beyond the bytes, or beyond the grid's tiles
    assert!(corrupt(from(&varints(&[u64::MAX >> 1, 0, 1, 10, 1]), &[], 10)));
    assert!(corrupt(from(&varints(&[1 << 40]), &[], 10)));
    let mut many = varints(&[1000]);
    many.extend(std::iter::repeat_n(1u8, 4 * 1000));
    assert!(corrupt(from(&many, &[], 1 << 20)));
    // tile bytes beyond the data section; zero length; run past the last id
    assert!(corrupt(from(&varints(&[1, 0, 1, 10, 1]), &[], 9)));
    assert!(corrupt(from(&varints(&[1, 0, 1, 0, 1]), &[], 10)));
    assert!(corrupt(from(
        &varints(&[1, 6_148_914_691_236_517_204, 2, 10, 1]),
        &[],
        10
    )));
    // a run addressing zooms the texture does not have
    assert!(corrupt(from(&varints(&[1, 1 << 40, 1, 10, 1]), &[], 10)));
    // a leaf beyond the leaf section, and a leaf that points at itself
    assert!(corrupt(from(
        &varints(&[1, 0, 0, 50, 1]),
        &varints(&[1, 0, 1, 10, 1]),
        10
    )));
    let selfish = varints(&[1, 0, 0, 5, 1]);
    assert_eq!(selfish.len(), 5);
    assert!(corrupt(from(&selfish, &selfish, 10)));
    // a leaf chain within the depth cap is fine
    let leaf = varints(&[1, 0, 1, 10, 1]);
    assert!(from(&varints(&[1, 0, 0, leaf.len() as u64, 1]), &leaf, 10).is_ok());
    // overlapping runs
    assert!(corrupt(from(&varints(&[2, 0, 1, 3, 1, 1, 10, 1, 0]), &[], 20)));
    // trailing garbage after the entries
    let mut trailing = varints(&[1, 0, 1, 10, 1]);
    trailing.push(0);
    assert!(corrupt(from(&trailing, &[], 10)));
}

#[test]
fn foreign_and_bomb_metadata_is_refused() {
    let b = small_archive();
    let index = open(&b.bytes).unwrap();
    let [root_r, _, _] = index.header().index_ranges();
    let root = &b.bytes[root_r.start as usize..root_r.end as usize];
    let with_meta = |meta: &[u8]| {
        let mut h = b.bytes[..127].to_vec();
        h[24..32].copy_from_slice(&16_384u64.to_le_bytes());
        h[32..40].copy_from_slice(&(meta.len() as u64).to_le_bytes());
        let header = Header::parse(&h).unwrap();
        ArchiveIndex::from_parts(&header, root, meta, &[])
    };
    let gz = |bytes: &[u8]| {
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        e.write_all(bytes).unwrap();
        e.finish().unwrap()
    };
    assert!(with_meta(&gz(&serde_json::to_vec(&b.manifest).unwrap())).is_ok());
    // 32 MiB of zeros compresses to a few KiB: refused at the cap
    let bomb = gz(&vec![b' '; 32 << 20]);
    assert!(bomb.len() < 1 << 20);
    assert!(matches!(with_meta(&bomb), Err(ArchiveError::Corrupt(_))));
    assert!(matches!(
        with_meta(&gz(b"{\"name\": \"a map\"}")),
        Err(ArchiveError::NotAnArchive(_))
    ));
    let mut other = b.manifest.clone();
    other.version = 99;
    assert!(matches!(
        with_meta(&gz(&serde_json::to_vec(&other).unwrap())),
        Err(ArchiveError::NotAnArchive(_))
    ));
    let mut wrong = b.manifest.clone();
    wrong.levels[1].width += 1;
    assert!(matches!(
        with_meta(&gz(&serde_json::to_vec(&wrong).unwrap())),
        Err(ArchiveError::Corrupt(_))
    ));
    // other PMTiles: another tile type or tile compression
    for (at, v) in [(99usize, 2u8), (98, 2), (7, 2), (97, 3)] {
        let mut q = b.bytes.clone();
        q[at] = v;
        assert!(
            matches!(open(&q), Err(ArchiveError::NotAnArchive(_))),
            "byte {at} = {v}"
        );
    }
}

#[test]
fn writer_refuses_inconsistent_input() {
    let b = small_archive();
    let w = |m: &Manifest, l: &[QuantMaps], r: &[Vec<f32>], o: &WriteOptions| {
        matches!(write(&mut Vec::new(), m, l, r, o), Err(ArchiveError::BadInput(_)))
    };
    assert!(w(&b.manifest, &b.levels[1..], &b.residual, &b.opts));
    assert!(w(&b.manifest, &b.levels, &[], &b.opts));
    assert!(w(&b.manifest, &b.levels, &b.residual[1..], &b.opts));
    assert!(w(
        &b.manifest,
        &b.levels,
        &b.residual,
        &WriteOptions {
            tile_size: 16,
            ..b.opts.clone()
        }
    ));
    assert!(w(
        &b.manifest,
        &b.levels,
        &b.residual,
        &WriteOptions {
            zstd_level: 99,
            ..b.opts.clone()
        }
    ));
    let mut requant = b.levels.clone();
    requant[2].params.coef[0].scale *= 2.0;
    assert!(w(&b.manifest, &requant, &b.residual, &b.opts));
    let mut m = b.manifest.clone();
    m.planes.pop();
    assert!(w(&m, &b.levels, &b.residual, &b.opts));
    assert!(matches!(
        build_manifest(ManifestInput {
            width: 0,
            height: 4,
            tile_size: 8,
            border: 1,
            value_space: ValueSpace::Encoded,
            quant: b.levels[0].params,
            residual: None,
            lights: vec![],
            fit: None,
            title: None,
            source_sha256: None,
            mip_filter: MipFilter::Naive,
        }),
        Err(ArchiveError::BadInput(_))
    ));
    let _ = archive::FORMAT_NAME;
}
