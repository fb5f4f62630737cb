//! Tile codec: bit-exact round trips, borders, edge tiles, group selection,
//! and refusal of corrupt payloads.

mod archive_common;

use relume::codec::tile::{
    decode_tile, decode_tile_groups, encode_tile, encode_tile_planes, parse_header, select_groups,
    tiles_across, Borders, DecodedTile, Filter, Group, GroupSet, TileError, TileGeometry, FIXED_HEADER_LEN,
    GROUP_ENTRY_LEN,
};
use relume::model::{Bits, QuantMaps};

const T: u32 = 8;
const B: u32 = 1;
const MAX: usize = ((T + 2 * B) * (T + 2 * B)) as usize;

fn residual_codes(maps: &QuantMaps) -> Vec<u16> {
    let top = maps.params.bits.max_code();
    (0..maps.texels())
        .map(|t| ((t as u32 * 37) % (top + 1)) as u16)
        .collect()
}

/// Checks every decoded plane value against the maps at the stored rectangle.
fn assert_matches(maps: &QuantMaps, residual: &[u16], g: &TileGeometry, d: &DecodedTile) {
    let (x0, y0) = g.stored_origin();
    assert_eq!((d.width, d.height), (g.stored_width(), g.stored_height()));
    for y in 0..d.height {
        for x in 0..d.width {
            let t = ((y0 + y) * maps.width + x0 + x) as usize;
            let s = (y * d.width + x) as usize;
            for c in 0..3 {
                assert_eq!(d.plane(Group::Color, c).unwrap()[s], maps.color[t * 3 + c]);
            }
            for j in 0..6 {
                assert_eq!(d.plane(Group::Coef, j).unwrap()[s], maps.coef[t * 6 + j]);
            }
            assert_eq!(d.plane(Group::Residual, 0).unwrap()[s], residual[t]);
        }
    }
}

#[test]
fn round_trip_is_bit_exact_at_8_and_16_bits() {
    for bits in [Bits::B8, Bits::B16] {
        // smooth maps (filters help) and random ones (they do not)
        let smooth = archive_common::bump_maps(37, 23, 4, true).quantise(bits);
        let random = archive_common::random_quant(37, 23, bits, 9);
        for maps in [smooth, random] {
            let residual = residual_codes(&maps);
            for ty in 0..tiles_across(23, T) {
                for tx in 0..tiles_across(37, T) {
                    let g = TileGeometry::for_tile(37, 23, T, B, tx, ty).unwrap();
                    let p = encode_tile(&maps, Some(&residual), &g, 3).unwrap();
                    let d = decode_tile(&p, MAX).unwrap();
                    assert_eq!(d.bits, bits);
                    assert_eq!(
                        (d.core_width, d.core_height, d.border),
                        (g.core_width, g.core_height, g.border)
                    );
                    assert_matches(&maps, &residual, &g, &d);
                }
            }
        }
    }
}

#[test]
fn the_normal_group_round_trips_after_the_others() {
    for bits in [Bits::B8, Bits::B16] {
        let maps = archive_common::random_quant(37, 23, bits, 5);
        let residual = residual_codes(&maps);
        let top = bits.max_code();
        let normal: Vec<u16> = (0..3 * maps.texels())
            .map(|i| ((i as u32 * 7919) % (top + 1)) as u16)
            .collect();
        let g = TileGeometry::for_tile(37, 23, T, B, 2, 1).unwrap();
        let p = encode_tile_planes(&maps, Some(&residual), Some(&normal), &g, 3, &Filter::ALL).unwrap();
        let h = parse_header(&p).unwrap();
        assert_eq!(
            h.groups.iter().map(|e| e.group).collect::<Vec<_>>(),
            [Group::Color, Group::Coef, Group::Residual, Group::Normal]
        );
        let d = decode_tile(&p, MAX).unwrap();
        assert_matches(&maps, &residual, &g, &d);
        let (x0, y0) = g.stored_origin();
        for y in 0..d.height {
            for x in 0..d.width {
                let t = ((y0 + y) * maps.width + x0 + x) as usize;
                for c in 0..3 {
                    let s = (y * d.width + x) as usize;
                    assert_eq!(d.plane(Group::Normal, c).unwrap()[s], normal[t * 3 + c]);
                }
            }
        }
        // without normal codes the payload is the three-group one, byte for byte
        assert_eq!(
            encode_tile_planes(&maps, Some(&residual), None, &g, 3, &Filter::ALL).unwrap(),
            encode_tile(&maps, Some(&residual), &g, 3).unwrap()
        );
        assert_eq!(
            select_groups(&p, GroupSet::RELIGHT.with(Group::Residual)).unwrap(),
            encode_tile(&maps, Some(&residual), &g, 3).unwrap()
        );
        assert!(matches!(
            encode_tile_planes(&maps, None, Some(&normal[1..]), &g, 3, &Filter::ALL),
            Err(TileError::BadInput(_))
        ));
    }
}

#[test]
fn borders_copy_the_neighbours_and_edge_tiles_are_smaller() {
    let maps = archive_common::random_quant(21, 10, Bits::B8, 2);
    let res = residual_codes(&maps);
    let decode = |tx, ty| {
        let g = TileGeometry::for_tile(21, 10, T, B, tx, ty).unwrap();
        decode_tile(&encode_tile(&maps, Some(&res), &g, 3).unwrap(), MAX).unwrap()
    };
    let (a, b) = (decode(0, 0), decode(1, 0));
    // tile (1,0)'s left border column = tile (0,0)'s last core column, and
    // tile (0,0)'s right border column = tile (1,0)'s first core column
    for y in 0..a.core_height {
        for p in 0..6 {
            let (pa, pb) = (a.plane(Group::Coef, p).unwrap(), b.plane(Group::Coef, p).unwrap());
            assert_eq!(pb[(y * b.width) as usize], pa[(y * a.width + T - 1) as usize]);
            assert_eq!(pa[(y * a.width + T) as usize], pb[(y * b.width + 1) as usize]);
        }
    }
    // the corner tile: core = remaining texels, no border beyond the texture
    let c = decode(2, 1);
    assert_eq!((c.core_width, c.core_height), (21 - 16, 10 - 8));
    assert_eq!(
        c.border,
        Borders {
            left: 1,
            top: 1,
            right: 0,
            bottom: 0
        }
    );
    assert_eq!((c.width, c.height), (6, 3));
    let first = decode(0, 0);
    assert_eq!(
        first.border,
        Borders {
            left: 0,
            top: 0,
            right: 1,
            bottom: 1
        }
    );
    // an interior tile of a bigger level has all four borders
    let big = archive_common::random_quant(30, 30, Bits::B8, 3);
    let g = TileGeometry::for_tile(30, 30, T, 2, 1, 1).unwrap();
    let d = decode_tile(&encode_tile(&big, None, &g, 3).unwrap(), 144).unwrap();
    assert_eq!(
        (d.border, d.width, d.height),
        (
            Borders {
                left: 2,
                top: 2,
                right: 2,
                bottom: 2
            },
            12,
            12
        )
    );
    assert!(d.residual.is_none());
}

#[test]
fn select_groups_keeps_the_blocks_unchanged() {
    let maps = archive_common::bump_maps(16, 16, 8, true).quantise(Bits::B16);
    let res = residual_codes(&maps);
    let g = TileGeometry::for_tile(16, 16, T, B, 1, 0).unwrap();
    let full = encode_tile(&maps, Some(&res), &g, 5).unwrap();
    let all = decode_tile(&full, MAX).unwrap();
    let header = parse_header(&full).unwrap();
    for set in [
        "color",
        "coef",
        "residual",
        "color,coef",
        "coef,residual",
        "color,residual",
        "all",
    ] {
        let groups = GroupSet::parse(set).unwrap();
        let part = select_groups(&full, groups).unwrap();
        let h = parse_header(&part).unwrap();
        // `all`: every group the tile holds (here no normal group)
        let want = if set == "all" { header.group_set() } else { groups };
        assert_eq!(h.group_set(), want, "{set}");
        // blocks are copied byte for byte
        for e in &h.groups {
            let orig = header.groups.iter().find(|o| o.group == e.group).unwrap();
            assert_eq!(e.filter, orig.filter);
            assert_eq!(
                &part[e.offset as usize..(e.offset + e.length) as usize],
                &full[orig.offset as usize..(orig.offset + orig.length) as usize]
            );
        }
        let d = decode_tile(&part, MAX).unwrap();
        assert_eq!(d.color.is_some(), groups.contains(Group::Color));
        assert_eq!(d.coef.is_some(), groups.contains(Group::Coef));
        assert_eq!(d.residual.is_some(), groups.contains(Group::Residual));
        for group in groups.iter() {
            for p in 0..group.planes() {
                assert_eq!(d.plane(group, p), all.plane(group, p), "{set} {group:?} {p}");
            }
        }
        assert_eq!(
            part.len(),
            FIXED_HEADER_LEN
                + GROUP_ENTRY_LEN * h.groups.len()
                + h.groups.iter().map(|e| e.length as usize).sum::<usize>()
        );
    }
    assert_eq!(
        select_groups(&full, parse_header(&full).unwrap().group_set()).unwrap(),
        full
    );
    assert_eq!(
        select_groups(&full, GroupSet::NORMAL),
        Err(TileError::MissingGroup("normal"))
    );
    let no_res = select_groups(&full, GroupSet::RELIGHT).unwrap();
    assert_eq!(
        select_groups(&no_res, GroupSet::RESIDUAL),
        Err(TileError::MissingGroup("residual"))
    );
    assert_eq!(select_groups(&full, GroupSet::NONE), Err(TileError::NoGroups));
    assert_eq!(
        decode_tile_groups(&no_res, MAX, GroupSet::ALL, true),
        Err(TileError::MissingGroup("residual"))
    );
    assert!(decode_tile_groups(&no_res, MAX, GroupSet::ALL, false)
        .unwrap()
        .residual
        .is_none());
}

#[test]
fn smooth_planes_choose_a_prediction_filter() {
    // a gradient: every prediction filter beats none
    let mut maps = archive_common::random_quant(8, 8, Bits::B16, 1);
    for t in 0..64 {
        let (x, y) = (t % 8, t / 8);
        for c in 0..3 {
            maps.color[t * 3 + c] = (1000 * x + 3000 * y + 17 * c) as u16;
        }
        for j in 0..6 {
            maps.coef[t * 6 + j] = (x * 700 + y * 900 + j * 5) as u16;
        }
    }
    let g = TileGeometry::for_tile(8, 8, 8, 0, 0, 0).unwrap();
    let h = parse_header(&encode_tile(&maps, None, &g, 3).unwrap()).unwrap();
    assert!(
        h.groups.iter().all(|e| e.filter != Filter::None),
        "{:?}",
        h.groups
    );
}

/// Recomputes the header check after editing a header (FNV-1a, written out
/// here independently of the codec).
fn reseal(mut p: Vec<u8>) -> Vec<u8> {
    let n = p[6] as usize;
    let end = (FIXED_HEADER_LEN + GROUP_ENTRY_LEN * n).min(p.len());
    let mut h: u32 = 2_166_136_261;
    for &b in p[..16].iter().chain(&p[20..end]) {
        h ^= b as u32;
        h = h.wrapping_mul(16_777_619);
    }
    p[16..20].copy_from_slice(&h.to_le_bytes());
    p
}

fn sample_payload() -> (Vec<u8>, DecodedTile) {
    let maps = archive_common::bump_maps(12, 12, 6, true).quantise(Bits::B8);
    let res = residual_codes(&maps);
    let g = TileGeometry::for_tile(12, 12, T, B, 0, 0).unwrap();
    let p = encode_tile(&maps, Some(&res), &g, 3).unwrap();
    let d = decode_tile(&p, MAX).unwrap();
    (p, d)
}

#[test]
fn truncated_payloads_are_refused_at_every_cut() {
    let (p, _) = sample_payload();
    for cut in 0..p.len() {
        assert!(decode_tile(&p[..cut], MAX).is_err(), "cut at {cut}");
        assert!(select_groups(&p[..cut], GroupSet::COLOR).is_err(), "cut at {cut}");
    }
    let mut longer = p.clone();
    longer.push(0);
    assert!(matches!(decode_tile(&longer, MAX), Err(TileError::BadLayout(_))));
}

#[test]
fn corrupt_headers_are_refused() {
    let (p, _) = sample_payload();
    let set = |at: usize, v: &[u8]| {
        let mut q = p.clone();
        q[at..at + v.len()].copy_from_slice(v);
        if q[6] as usize <= 4 {
            q = reseal(q);
        }
        q
    };
    // an edit without resealing fails the check
    let mut unsealed = p.clone();
    unsealed[12] ^= 1;
    assert!(matches!(
        decode_tile(&unsealed, MAX),
        Err(TileError::BadCheck { .. })
    ));
    assert!(matches!(
        select_groups(&unsealed, GroupSet::COLOR),
        Err(TileError::BadCheck { .. })
    ));
    assert_eq!(decode_tile(&set(0, b"XLTL"), MAX), Err(TileError::BadMagic));
    assert_eq!(
        decode_tile(&[], MAX),
        Err(TileError::Truncated { need: 20, have: 0 })
    );
    assert_eq!(decode_tile(b"PNG", MAX), Err(TileError::BadMagic));
    assert_eq!(
        decode_tile(&set(4, &[3]), MAX),
        Err(TileError::UnsupportedVersion(3))
    );
    assert!(matches!(
        decode_tile(&set(5, &[12]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(6, &[0]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(6, &[5]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(7, &[1]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(8, &[0, 0]), MAX),
        Err(TileError::BadHeader(_))
    ));
    // huge declared sizes fail on the texel bound before anything is allocated
    let huge = set(8, &[0x00, 0x10, 0x00, 0x10]);
    assert_eq!(
        decode_tile(&huge, MAX),
        Err(TileError::TooLarge {
            texels: 4097 * 4097, // core 4096² plus the right and bottom borders
            max: MAX as u64
        })
    );
    assert!(matches!(
        decode_tile(&set(8, &[0xff, 0xff]), usize::MAX),
        Err(TileError::BadHeader(_))
    ));
    // a bigger core than the blocks hold: the blocks decompress short
    let wider = set(8, &[9, 0]);
    assert!(matches!(
        decode_tile(&wider, MAX),
        Err(TileError::Decompress { .. } | TileError::WrongLength { .. })
    ));
    // group entries: unknown id, out of order, bad filter, reserved, offsets, lengths
    let e0 = FIXED_HEADER_LEN;
    let e1 = FIXED_HEADER_LEN + GROUP_ENTRY_LEN;
    assert!(matches!(
        decode_tile(&set(e0, &[7]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(e1, &[0]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(e0 + 1, &[9]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(e0 + 2, &[1]), MAX),
        Err(TileError::BadHeader(_))
    ));
    assert!(matches!(
        decode_tile(&set(e0 + 4, &[0, 0, 0, 0]), MAX),
        Err(TileError::BadLayout(_))
    ));
    assert!(matches!(
        decode_tile(&set(e0 + 8, &[0, 0, 0, 0]), MAX),
        Err(TileError::BadLayout(_))
    ));
    assert!(matches!(
        decode_tile(&set(e0 + 8, &[0xff, 0xff, 0xff, 0x7f]), MAX),
        Err(TileError::BadLayout(_) | TileError::Truncated { .. })
    ));
}

#[test]
fn blocks_of_the_wrong_size_are_refused() {
    let (p, d) = sample_payload();
    let h = parse_header(&p).unwrap();
    let color = h.groups[0];
    let need = 3 * d.texels();
    // replace the colour block with a valid zstd frame of the wrong size
    let with_block = |raw: Vec<u8>| {
        let block = zstd::bulk::compress(&raw, 3).unwrap();
        let mut q = p[..FIXED_HEADER_LEN + 3 * GROUP_ENTRY_LEN].to_vec();
        let delta = block.len() as i64 - color.length as i64;
        q[FIXED_HEADER_LEN + 8..FIXED_HEADER_LEN + 12].copy_from_slice(&(block.len() as u32).to_le_bytes());
        for i in 1..3 {
            let at = FIXED_HEADER_LEN + GROUP_ENTRY_LEN * i + 4;
            let off = u32::from_le_bytes(q[at..at + 4].try_into().unwrap()) as i64 + delta;
            q[at..at + 4].copy_from_slice(&(off as u32).to_le_bytes());
        }
        q.extend_from_slice(&block);
        q.extend_from_slice(&p[(color.offset + color.length) as usize..]);
        reseal(q)
    };
    assert!(decode_tile(&with_block(vec![7; need]), MAX).is_ok());
    assert_eq!(
        decode_tile(&with_block(vec![7; need - 1]), MAX),
        Err(TileError::WrongLength {
            group: "color",
            expected: need,
            found: need - 1
        })
    );
    // a frame bigger than the planes (a "bomb"): refused, not allocated
    assert!(matches!(
        decode_tile(&with_block(vec![0; 64 << 20]), MAX),
        Err(TileError::Decompress { group: "color", .. })
    ));
    // garbage in place of a frame
    let mut q = p.clone();
    for b in &mut q[color.offset as usize..(color.offset + color.length) as usize] {
        *b = 0x5a;
    }
    assert!(matches!(decode_tile(&q, MAX), Err(TileError::Decompress { .. })));
}

#[test]
fn flipped_bits_never_decode_to_other_values() {
    // the header check catches any changed header byte; zstd frames carry a
    // checksum, so a flipped bit in a block is caught (or lands in a bit the
    // decoder ignores)
    let (p, d) = sample_payload();
    let header_len = parse_header(&p).unwrap().len();
    for at in 0..p.len() {
        for bit in 0..8 {
            let mut q = p.clone();
            q[at] ^= 1 << bit;
            match decode_tile(&q, MAX) {
                Err(e) => {
                    if at < header_len {
                        assert!(
                            matches!(
                                e,
                                TileError::BadCheck { .. }
                                    | TileError::BadMagic
                                    | TileError::UnsupportedVersion(_)
                                    | TileError::BadHeader(_)
                                    | TileError::Truncated { .. }
                            ),
                            "byte {at}: {e}"
                        );
                    }
                }
                Ok(other) => assert!(
                    other == d && at >= header_len,
                    "byte {at} bit {bit} decoded to other values"
                ),
            }
        }
    }
}
