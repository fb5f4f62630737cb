//! Per-tile quantisation of payload version 2 (docs/FORMAT.md §5.2): each
//! group carries its own bit depth, and each plane a mode (coded with the
//! tile's own scale and bias, a constant, or absent = implied zero), so a
//! writer needs no global pass over the texture and a flat tile gets a narrow
//! range, hence finer steps for the same bits.

use super::*;
use crate::model::PlaneQuant;

/// The most planes a group holds (coef: k0..k5).
pub const MAX_GROUP_PLANES: usize = TERMS;

/// Plane mode ids in a version-2 group entry.
pub const MODE_CODED: u8 = 0;
pub const MODE_CONSTANT: u8 = 1;
pub const MODE_ABSENT: u8 = 2;

/// Codec id of a group's block: 0 = prediction filter + zstd (lossless on the
/// codes). Other ids are reserved for a lossy transform codec and refused.
pub const CODEC_FILTER_ZSTD: u8 = 0;

/// How one plane of a version-2 group is stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlaneCoding {
    /// Codes in the group's block: value = (q − bias) · scale.
    Coded(PlaneQuant),
    /// Every texel of the tile has this value; no codes are stored.
    Constant(f32),
    /// Implied zero everywhere; no codes are stored.
    Absent,
}

impl PlaneCoding {
    pub fn is_coded(&self) -> bool {
        matches!(self, PlaneCoding::Coded(_))
    }

    /// The plane as codes and a quantisation: coded planes as stored, the
    /// others read as code 0 everywhere with scale 1 and bias −value (0 for an
    /// absent plane), so that (q − bias) · scale gives the implied value
    /// exactly and the relighting of §7 needs no special case.
    pub fn as_quant(&self) -> PlaneQuant {
        match *self {
            PlaneCoding::Coded(q) => q,
            PlaneCoding::Constant(v) => PlaneQuant { scale: 1.0, bias: -v },
            PlaneCoding::Absent => PlaneQuant {
                scale: 1.0,
                bias: 0.0,
            },
        }
    }

    /// The 12 bytes of the plane's entry: mode, 3 reserved, then two f32.
    pub(super) fn write(&self, out: &mut Vec<u8>) {
        let (mode, a, b) = match *self {
            PlaneCoding::Coded(q) => (MODE_CODED, q.scale, q.bias),
            PlaneCoding::Constant(v) => (MODE_CONSTANT, v, 0.0),
            PlaneCoding::Absent => (MODE_ABSENT, 0.0, 0.0),
        };
        out.extend_from_slice(&[mode, 0, 0, 0]);
        out.extend_from_slice(&a.to_le_bytes());
        out.extend_from_slice(&b.to_le_bytes());
    }

    /// Parses a 12-byte plane entry, refusing unknown modes, non-zero
    /// reserved bytes and non-finite numbers.
    pub(super) fn parse(e: &[u8], what: &str) -> Result<PlaneCoding, TileError> {
        let bad = |m: String| Err(TileError::BadHeader(format!("{what}: {m}")));
        if e[1..4] != [0, 0, 0] {
            return bad("reserved bytes are not 0".into());
        }
        let a = f32::from_le_bytes([e[4], e[5], e[6], e[7]]);
        let b_bytes = [e[8], e[9], e[10], e[11]];
        let b = f32::from_le_bytes(b_bytes);
        if !(a.is_finite() && b.is_finite()) {
            return bad(format!("numbers {a} and {b} are not finite"));
        }
        match e[0] {
            MODE_CODED => Ok(PlaneCoding::Coded(PlaneQuant { scale: a, bias: b })),
            MODE_CONSTANT if b_bytes == [0; 4] => Ok(PlaneCoding::Constant(a)),
            MODE_ABSENT if e[4..12] == [0; 8] => Ok(PlaneCoding::Absent),
            MODE_CONSTANT | MODE_ABSENT => bad("unused number bytes are not 0".into()),
            other => bad(format!("unknown plane mode {other}")),
        }
    }
}

/// A quantiser's choice for one plane of a group ([`GroupCodes::from_choices`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlaneChoice {
    /// Implied zero: no codes.
    Absent,
    /// One value for every texel: no codes.
    Constant(f32),
    /// Uniform codes of this step from `lo` (the plane's smallest value).
    Step { lo: f32, step: f32 },
}

/// One group of a version-2 tile to encode: its depth, its planes' modes,
/// and the codes of its coded planes.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupCodes {
    pub group: Group,
    pub bits: Bits,
    /// One per plane of the group, in plane order.
    pub planes: Vec<PlaneCoding>,
    /// The coded planes only, in plane order, each stored-width × stored-height
    /// codes row-major (planar).
    pub codes: Vec<u16>,
    /// A block of the transform codec (docs/FORMAT.md §5.4) that decodes to
    /// exactly `codes`: stored instead of filter + zstd (codec id 1). None:
    /// the codes are stored losslessly (codec 0).
    pub transform: Option<Vec<u8>>,
}

/// Each plane of `values` (planar, `texels` each) over its own range, as
/// [`GroupCodes::quantise`] describes: its mode, and the codes of the coded
/// planes (planar, in plane order). Shared with the ladder tiles (§9).
pub(super) fn quantise_planes(values: &[f32], texels: usize, bits: Bits) -> (Vec<PlaneCoding>, Vec<u16>) {
    let mut planes = Vec::with_capacity(values.len() / texels.max(1));
    let mut codes = Vec::new();
    for plane in values.chunks_exact(texels) {
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for &v in plane.iter().filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if lo > hi || (lo == 0.0 && hi == 0.0) {
            planes.push(PlaneCoding::Absent);
        } else if lo == hi {
            planes.push(PlaneCoding::Constant(lo));
        } else {
            let q = PlaneQuant::for_range(lo, hi, bits);
            codes.extend(plane.iter().map(|&v| q.encode(v, bits)));
            planes.push(PlaneCoding::Coded(q));
        }
    }
    (planes, codes)
}

impl GroupCodes {
    /// Quantises one group's values over a tile's stored rectangle (`values`:
    /// the group's planes, planar, `texels` each) with the tile's own ranges:
    /// a plane whose values are all equal becomes a constant (absent when that
    /// value is 0, or every value is non-finite), any other maps its [min, max]
    /// onto the full code range of `bits` (non-finite values take the code of 0).
    pub fn quantise(
        group: Group,
        bits: Bits,
        values: &[f32],
        texels: usize,
    ) -> Result<GroupCodes, TileError> {
        if texels == 0 || values.len() != group.planes() * texels {
            return Err(TileError::BadInput(format!(
                "{} values for {} planes of {texels} texels",
                values.len(),
                group.planes()
            )));
        }
        let (planes, codes) = quantise_planes(values, texels, bits);
        Ok(GroupCodes {
            group,
            bits,
            planes,
            codes,
            transform: None,
        })
    }

    /// Codes of one group from a quantiser's per-plane choices (`values`:
    /// the group's planes over the tile's stored rectangle, planar, `texels`
    /// each): absent and constant planes store no codes, a stepped plane
    /// stores q = round((v − lo) / step) with scale = step and bias =
    /// −lo / step (codes clamped to the depth's range, non-finite values
    /// taking the code of 0). A step that is not finite and > 0, or a
    /// constant that is not finite, is refused.
    pub fn from_choices(
        group: Group,
        bits: Bits,
        values: &[f32],
        texels: usize,
        choices: &[PlaneChoice],
    ) -> Result<GroupCodes, TileError> {
        if texels == 0 || values.len() != group.planes() * texels || choices.len() != group.planes() {
            return Err(TileError::BadInput(format!(
                "{} values and {} choices for {} planes of {texels} texels",
                values.len(),
                choices.len(),
                group.planes()
            )));
        }
        let mut planes = Vec::with_capacity(group.planes());
        let mut codes = Vec::new();
        for (plane, choice) in values.chunks_exact(texels).zip(choices) {
            match *choice {
                PlaneChoice::Absent => planes.push(PlaneCoding::Absent),
                PlaneChoice::Constant(v) if v.is_finite() => planes.push(PlaneCoding::Constant(v)),
                PlaneChoice::Step { lo, step } => {
                    let bias = (-(lo as f64) / step as f64) as f32;
                    if !(step.is_finite() && step > 0.0 && lo.is_finite() && bias.is_finite()) {
                        return Err(TileError::BadInput(format!(
                            "{} plane: step {step} from {lo} is not a quantisation",
                            group.name()
                        )));
                    }
                    let q = PlaneQuant { scale: step, bias };
                    codes.extend(plane.iter().map(|&v| q.encode(v, bits)));
                    planes.push(PlaneCoding::Coded(q));
                }
                PlaneChoice::Constant(v) => {
                    return Err(TileError::BadInput(format!(
                        "{} plane: constant {v} is not finite",
                        group.name()
                    )))
                }
            }
        }
        Ok(GroupCodes {
            group,
            bits,
            planes,
            codes,
            transform: None,
        })
    }

    /// The value every texel of plane `plane` reads back as, from the
    /// stored codes and quantisation (implied values for constant and
    /// absent planes, §5.2): `out[t]` for the `texels` texels.
    pub fn decoded_plane(&self, plane: usize, texels: usize, out: &mut [f32]) {
        let coding = self.planes[plane];
        let q = coding.as_quant();
        if coding.is_coded() {
            let index = self.planes[..plane].iter().filter(|p| p.is_coded()).count();
            let codes = &self.codes[index * texels..(index + 1) * texels];
            for (o, &c) in out.iter_mut().zip(codes) {
                *o = q.decode(c);
            }
        } else {
            out[..texels].fill(q.decode(0));
        }
    }

    /// Number of coded planes (those with codes in the block).
    pub fn coded_planes(&self) -> usize {
        self.planes.iter().filter(|p| p.is_coded()).count()
    }
}

/// A decoded version-2 group's depth and plane modes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupQuant {
    pub bits: Bits,
    /// The first `group.planes()` entries are the group's planes; the rest are
    /// [`PlaneCoding::Absent`] padding.
    pub planes: [PlaneCoding; MAX_GROUP_PLANES],
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const MAX: usize = 64 * 64;

    /// A 9×7 stored rectangle (core 8×6, borders right 1 and bottom 1).
    fn geom() -> TileGeometry {
        TileGeometry::for_tile(20, 20, 8, 1, 0, 0)
            .map(|mut g| {
                g.core_width = 8;
                g.core_height = 6;
                g.border = Borders {
                    left: 0,
                    top: 0,
                    right: 1,
                    bottom: 1,
                };
                g
            })
            .unwrap()
    }

    /// Colour at 8 bits (one constant plane), coefficients at 16 (one
    /// constant, one absent), a residual at 8 bits with nothing coded.
    fn sample_groups(rng: &mut impl Rng) -> Vec<GroupCodes> {
        let n = 9 * 7;
        let q = |lo: f32, hi: f32, bits| PlaneCoding::Coded(PlaneQuant::for_range(lo, hi, bits));
        let color = GroupCodes {
            group: Group::Color,
            bits: Bits::B8,
            planes: vec![
                q(0.1, 0.9, Bits::B8),
                PlaneCoding::Constant(0.25),
                q(0.0, 1.0, Bits::B8),
            ],
            codes: (0..2 * n)
                .map(|i| ((i * 7 + rng.gen_range(0..3)) % 256) as u16)
                .collect(),
            transform: None,
        };
        let mut coef_planes = vec![q(-2.0, 3.0, Bits::B16); 6];
        coef_planes[2] = PlaneCoding::Absent;
        coef_planes[4] = PlaneCoding::Constant(-1.5);
        let coef = GroupCodes {
            group: Group::Coef,
            bits: Bits::B16,
            planes: coef_planes,
            codes: (0..4 * n)
                .map(|i| (i as u16).wrapping_mul(977) ^ rng.gen::<u16>() & 0xf)
                .collect(),
            transform: None,
        };
        let residual = GroupCodes {
            group: Group::Residual,
            bits: Bits::B8,
            planes: vec![PlaneCoding::Absent],
            codes: Vec::new(),
            transform: None,
        };
        vec![color, coef, residual]
    }

    fn sample() -> (Vec<GroupCodes>, Vec<u8>) {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(17);
        let groups = sample_groups(&mut rng);
        let p = encode_tile_v2(&groups, &geom(), 3, &Filter::ALL).unwrap();
        (groups, p)
    }

    /// The header check over an edited header (FNV-1a 32 of bytes 0..16 and
    /// 16 + 4.. the end of the header), written out here from the docs.
    fn reseal(mut p: Vec<u8>, header_len: usize) -> Vec<u8> {
        let mut h: u32 = 0x811c_9dc5;
        for &b in p[..16].iter().chain(&p[20..header_len]) {
            h = (h ^ b as u32).wrapping_mul(0x0100_0193);
        }
        p[16..20].copy_from_slice(&h.to_le_bytes());
        p
    }

    #[test]
    fn version_2_round_trips_modes_depths_and_codes() {
        let (groups, p) = sample();
        let h = parse_header(&p).unwrap();
        assert_eq!((h.version, h.bits), (VERSION_2, Bits::B16));
        // 20 + colour 12 + 3·12, coef 12 + 6·12, residual 12 + 12
        assert_eq!(h.len(), 20 + 48 + 84 + 24);
        assert_eq!(p[5], 0, "byte 5 is reserved in version 2");
        let residual = h.groups[2];
        assert_eq!((residual.length, residual.filter), (0, Filter::None));
        let d = decode_tile(&p, MAX).unwrap();
        assert_eq!((d.version, d.width, d.height), (2, 9, 7));
        assert_eq!(d.group_bits(Group::Color), Bits::B8);
        assert_eq!(d.group_bits(Group::Coef), Bits::B16);
        let n = 9 * 7;
        for g in &groups {
            let mut coded = g.codes.chunks_exact(n);
            for (i, coding) in g.planes.iter().enumerate() {
                assert_eq!(d.plane_coding(g.group, i), Some(*coding));
                let plane = d.plane(g.group, i).unwrap();
                if coding.is_coded() {
                    assert_eq!(plane, coded.next().unwrap(), "{:?} plane {i}", g.group);
                } else {
                    assert!(plane.iter().all(|&q| q == 0));
                }
            }
        }
        // implied values: code 0 decodes to the constant, or to 0
        let k4 = d.plane_quant(Group::Coef, 4).unwrap();
        assert_eq!(k4.decode(0), -1.5);
        assert_eq!(d.plane_quant(Group::Coef, 2).unwrap().decode(0), 0.0);
        assert_eq!(d.plane_quant(Group::Color, 1).unwrap().decode(0), 0.25);
        assert_eq!(d.plane_quant(Group::Residual, 0).unwrap().decode(0), 0.0);
        assert_eq!(d.plane_quant(Group::Normal, 0), None);
        // version 1 tiles carry no per-tile quantisation
        let mut f1 = crate::model::FloatMaps::zeros(4, 4);
        f1.coef
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = i as f32 * 0.01);
        let v1 = f1.quantise(Bits::B8);
        let g1 = TileGeometry::for_tile(4, 4, 4, 1, 0, 0).unwrap();
        let d1 = decode_tile(&encode_tile(&v1, None, &g1, 3).unwrap(), MAX).unwrap();
        assert_eq!((d1.version, d1.plane_quant(Group::Coef, 0)), (1, None));
    }

    #[test]
    fn quantise_uses_the_tiles_own_range() {
        let n = 10;
        let mut values = vec![0f32; 6 * n];
        for i in 0..n {
            values[i] = 0.5 + 0.001 * i as f32; // a narrow range: fine steps
            values[n + i] = 2.0; // constant
            values[2 * n + i] = 0.0; // absent
            values[3 * n + i] = if i == 3 { f32::NAN } else { -1.0 + i as f32 }; // NaN ignored
            values[4 * n + i] = f32::NAN; // nothing finite: absent
            values[5 * n + i] = -0.0;
        }
        let g = GroupCodes::quantise(Group::Coef, Bits::B8, &values, n).unwrap();
        assert_eq!(g.planes[1], PlaneCoding::Constant(2.0));
        assert_eq!(g.planes[2], PlaneCoding::Absent);
        assert_eq!(g.planes[4], PlaneCoding::Absent);
        assert_eq!(g.planes[5], PlaneCoding::Absent);
        assert_eq!(g.coded_planes(), 2);
        let PlaneCoding::Coded(q0) = g.planes[0] else {
            panic!("{:?}", g.planes[0])
        };
        assert!(q0.scale <= 0.009 / 255.0 * 1.0001, "{q0:?}");
        for i in 0..n {
            let back = q0.decode(g.codes[i]);
            assert!((back - values[i]).abs() <= q0.round_trip_bound(values[i]), "{i}");
        }
        let PlaneCoding::Coded(q3) = g.planes[3] else {
            panic!()
        };
        assert_eq!(
            g.codes[n + 3],
            q3.encode(0.0, Bits::B8),
            "NaN takes the code of 0"
        );
        assert!(matches!(
            GroupCodes::quantise(Group::Coef, Bits::B8, &values[..5], n),
            Err(TileError::BadInput(_))
        ));
    }

    #[test]
    fn select_groups_keeps_version_2_entries_and_blocks() {
        let (_, p) = sample();
        let full = decode_tile(&p, MAX).unwrap();
        let h = parse_header(&p).unwrap();
        for set in [
            GroupSet::COLOR,
            GroupSet::COEF,
            GroupSet::RESIDUAL,
            GroupSet::RELIGHT,
        ] {
            let part = select_groups(&p, set).unwrap();
            let ph = parse_header(&part).unwrap();
            assert_eq!(ph.version, VERSION_2);
            assert_eq!(ph.group_set(), set);
            for e in &ph.groups {
                let orig = h.groups.iter().find(|o| o.group == e.group).unwrap();
                assert_eq!(
                    (e.filter, e.bits, e.planes, e.length),
                    (orig.filter, orig.bits, orig.planes, orig.length)
                );
                assert_eq!(
                    part[e.offset as usize..(e.offset + e.length) as usize],
                    p[orig.offset as usize..(orig.offset + orig.length) as usize]
                );
            }
            let d = decode_tile(&part, MAX).unwrap();
            for g in set.iter() {
                for i in 0..g.planes() {
                    assert_eq!(d.plane(g, i), full.plane(g, i));
                    assert_eq!(d.plane_coding(g, i), full.plane_coding(g, i));
                }
            }
        }
        assert_eq!(select_groups(&p, GroupSet::ALL).unwrap(), p);
        assert_eq!(
            select_groups(&p, GroupSet::NORMAL),
            Err(TileError::MissingGroup("normal"))
        );
    }

    #[test]
    fn encoder_refuses_inconsistent_groups() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let g = geom();
        let bad = |edit: &dyn Fn(&mut Vec<GroupCodes>)| {
            let mut groups = sample_groups(&mut rand::rngs::SmallRng::seed_from_u64(1));
            edit(&mut groups);
            encode_tile_v2(&groups, &g, 3, &Filter::ALL)
        };
        let _ = &mut rng;
        assert!(matches!(bad(&|gs| gs.swap(0, 1)), Err(TileError::BadInput(_))));
        assert!(matches!(
            bad(&|gs| {
                gs[0].codes.pop();
            }),
            Err(TileError::BadInput(_))
        ));
        assert!(matches!(
            bad(&|gs| {
                gs[0].codes[0] = 256;
            }),
            Err(TileError::BadInput(_))
        ));
        assert!(matches!(
            bad(&|gs| {
                gs[1].planes.pop();
            }),
            Err(TileError::BadInput(_))
        ));
        assert!(matches!(
            bad(&|gs| gs[1].planes[4] = PlaneCoding::Constant(f32::INFINITY)),
            Err(TileError::BadInput(_))
        ));
        assert_eq!(encode_tile_v2(&[], &g, 3, &Filter::ALL), Err(TileError::NoGroups));
    }

    #[test]
    fn hostile_version_2_headers_are_refused() {
        let (_, p) = sample();
        let header_len = parse_header(&p).unwrap().len();
        let coef_at = 20 + 48; // the coef group's entry
        let edit = |at: usize, bytes: &[u8]| {
            let mut q = p.clone();
            q[at..at + bytes.len()].copy_from_slice(bytes);
            reseal(q, header_len)
        };
        // an unknown codec (2 and above are reserved)
        assert_eq!(
            decode_tile(&edit(coef_at + 3, &[2]), MAX),
            Err(TileError::UnknownCodec {
                group: "coef",
                codec: 2
            })
        );
        let header = |q: &[u8]| matches!(decode_tile(q, MAX), Err(TileError::BadHeader(_)));
        assert!(header(&edit(coef_at + 2, &[12])), "bit depth 12");
        assert!(header(&edit(5, &[8])), "reserved byte 5");
        assert!(header(&edit(coef_at + 12, &[3])), "unknown plane mode");
        assert!(header(&edit(coef_at + 13, &[1])), "reserved plane byte");
        assert!(header(&edit(coef_at + 16, &f32::NAN.to_le_bytes())), "NaN scale");
        assert!(
            header(&edit(coef_at + 20, &f32::INFINITY.to_le_bytes())),
            "infinite bias"
        );
        // plane 4 is constant: its second number must be 0; plane 2 absent: both
        assert!(
            header(&edit(coef_at + 12 + 4 * 12 + 8, &[1])),
            "constant with a bias"
        );
        assert!(
            header(&edit(coef_at + 12 + 2 * 12 + 4, &[1])),
            "absent with a value"
        );
        assert!(header(&edit(20, &[7])), "unknown group id");
        // a plane turned from constant to coded: the block no longer holds
        // the codes the header says
        assert!(matches!(
            decode_tile(&edit(coef_at + 12 + 4 * 12, &[MODE_CODED]), MAX),
            Err(TileError::WrongLength { .. } | TileError::Decompress { .. })
        ));
        // and from coded to absent: the block holds more than the planes need
        assert!(matches!(
            decode_tile(
                &edit(coef_at + 12, &[MODE_ABSENT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
                MAX
            ),
            Err(TileError::Decompress { .. } | TileError::WrongLength { .. })
        ));
        // lying lengths: the uncoded residual given a block, the colour block longer
        let residual_at = coef_at + 84;
        assert!(matches!(
            decode_tile(&edit(residual_at + 8, &1u32.to_le_bytes()), MAX),
            Err(TileError::BadLayout(_) | TileError::Truncated { .. })
        ));
        let color_len = u32::from_le_bytes(p[28..32].try_into().unwrap());
        assert!(matches!(
            decode_tile(&edit(28, &(color_len + 1).to_le_bytes()), MAX),
            Err(TileError::BadLayout(_) | TileError::Truncated { .. })
        ));
        assert!(matches!(
            decode_tile(&edit(28, &u32::MAX.to_le_bytes()), MAX),
            Err(TileError::BadLayout(_) | TileError::Truncated { .. })
        ));
        // a group with no coded plane must not claim a filter
        assert!(matches!(
            decode_tile(&edit(residual_at + 1, &[2]), MAX),
            Err(TileError::BadLayout(_))
        ));
        // too large for the caller's bound
        assert!(matches!(
            decode_tile(&p, 9 * 7 - 1),
            Err(TileError::TooLarge { .. })
        ));
    }

    #[test]
    fn truncated_and_flipped_version_2_payloads_never_decode_wrongly() {
        let (_, p) = sample();
        let d = decode_tile(&p, MAX).unwrap();
        let header_len = parse_header(&p).unwrap().len();
        for cut in 0..p.len() {
            assert!(decode_tile(&p[..cut], MAX).is_err(), "cut at {cut}");
            assert!(select_groups(&p[..cut], GroupSet::COEF).is_err(), "cut at {cut}");
        }
        for at in 0..p.len() {
            for bit in 0..8 {
                let mut q = p.clone();
                q[at] ^= 1 << bit;
                if let Ok(other) = decode_tile(&q, MAX) {
                    assert!(
                        other == d && at >= header_len,
                        "byte {at} bit {bit} decoded to other values"
                    );
                }
            }
        }
    }
}
