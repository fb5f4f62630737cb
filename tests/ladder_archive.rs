//! Model-ladder archives (version 3, docs/FORMAT.md §9): every rung's tile
//! round-trips its codes exactly; hostile ladder tiles are refused without
//! a panic; the f32 evaluator equals the f64 reference within one 8-bit
//! code; an archive written by `fit --model` relights as the ladder's own
//! fit within the quantisation bound; the exports of the biquadratic read
//! its rung-1 fall-back and say what it costs; the relight web-format export (type "hsh")
//! relights, as OpenLIME evaluates it, as the archive does within the
//! projection's reported error.

mod common;

use common::rw_file;
use rand::{Rng, SeedableRng};
use relume::archive::{self, ArchiveError};
use relume::codec::tile::ladder::{basis_id, rung_of_ids, LADDER_FIXED_LEN};
use relume::codec::tile::{
    decode_ladder_tile, decode_tile, encode_ladder_tile, header_check, Filter, PlaneCoding, TileError,
    TileGeometry, DEFAULT_FILTERS,
};
use relume::model::image::ValueMap;
use relume::model::ladder::{self, Basis, LightBasis, Observations, Rung, LADDER_BASIS};
use relume::model::{Bits, LightDir, PlaneQuant, Region, ValueSpace};
use relume::pipeline::ladder::{fit_ladder_to_file, ModelChoice};
use relume::pipeline::{FitOptions, NoProgress};
use relume::relit::ladder::{reference_texel, LadderWeights};
use relume::synth::{write_capture, ImageFormat, Scene, SynthOptions};

const RUNGS: [Rung; 5] = [
    Rung::Ptm,
    Rung::Lrgb(Basis::Hsh16),
    Rung::TwoLobe(Basis::Hsh16),
    Rung::Rgb(Basis::Hsh16),
    Rung::Lrgb(Basis::Poly4),
];

/// A 17 × 12 stored rectangle: tile (1, 1) of a 40 × 30 level in tiles of
/// 16 with border 1 (every side has a neighbour but the bottom one... no:
/// 30 − 16 − 12 = 2 rows below, so all four borders are 1).
fn geom() -> TileGeometry {
    TileGeometry::for_tile(40, 30, 16, 1, 1, 1).unwrap()
}

/// Random planes of `rung` over `n` texels, planar: plane 1 constant, the
/// last plane zero (so all three modes occur), the rest smooth plus noise.
fn planes(rung: Rung, n: usize, rng: &mut rand::rngs::SmallRng) -> Vec<f32> {
    let p = rung.coefficients();
    let mut v = Vec::with_capacity(p * n);
    for plane in 0..p {
        let (lo, hi) = (rng.gen_range(-1.0f32..0.2), rng.gen_range(0.3f32..1.5));
        for t in 0..n {
            v.push(match plane {
                1 => 0.375,
                _ if plane == p - 1 => 0.0,
                _ => lo + (hi - lo) * ((t as f32 * 0.13).sin() * 0.5 + 0.5) + rng.gen_range(-0.01..0.01),
            });
        }
    }
    v
}

#[test]
fn every_rung_round_trips_its_codes_exactly() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(19);
    let g = geom();
    let n = (g.stored_width() * g.stored_height()) as usize;
    for rung in RUNGS {
        for bits in [Bits::B8, Bits::B16] {
            let values = planes(rung, n, &mut rng);
            let payload = encode_ladder_tile(rung, &values, &g, bits, 3, &DEFAULT_FILTERS).unwrap();
            let t = decode_ladder_tile(&payload, n).unwrap();
            assert_eq!((t.rung, t.bits), (rung, bits), "{}", rung.name());
            assert_eq!(
                (t.core_width, t.core_height, t.border),
                (g.core_width, g.core_height, g.border)
            );
            assert_eq!(t.planes.len(), rung.coefficients());
            for (p, plane) in values.chunks_exact(n).enumerate() {
                let (lo, hi) = plane
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                        (a.min(v), b.max(v))
                    });
                let want = if p == 1 {
                    PlaneCoding::Constant(0.375)
                } else if p == rung.coefficients() - 1 {
                    PlaneCoding::Absent
                } else {
                    PlaneCoding::Coded(PlaneQuant::for_range(lo, hi, bits))
                };
                assert_eq!(t.planes[p], want, "{} plane {p}", rung.name());
                let codes: Vec<u16> = match want {
                    PlaneCoding::Coded(q) => plane.iter().map(|&v| q.encode(v, bits)).collect(),
                    _ => vec![0; n],
                };
                assert_eq!(t.plane(p), &codes[..], "{} plane {p} {bits:?}", rung.name());
            }
            // the version-1/2 decoder refuses it with its own "unknown version"
            assert_eq!(decode_tile(&payload, n), Err(TileError::UnsupportedVersion(3)));
        }
    }
    // every header pair of rung and basis ids: exactly the rungs
    for r in 0..=5u8 {
        for b in 0..=5u8 {
            let want = match (r, b) {
                (1, 0) => Some(Rung::Ptm),
                (2..=4, 1..=4) => Some(RUNGS[r as usize - 1].with_basis(b)),
                _ => None,
            };
            assert_eq!(rung_of_ids(r, b), want, "rung {r} basis {b}");
        }
    }
}

trait WithBasis {
    fn with_basis(self, id: u8) -> Rung;
}

impl WithBasis for Rung {
    fn with_basis(self, id: u8) -> Rung {
        let b = Basis::ALL.into_iter().find(|&b| basis_id(b) == id).unwrap();
        match self {
            Rung::Lrgb(_) => Rung::Lrgb(b),
            Rung::TwoLobe(_) => Rung::TwoLobe(b),
            Rung::Rgb(_) => Rung::Rgb(b),
            Rung::Ptm => Rung::Ptm,
        }
    }
}

/// `payload` with bytes changed by `edit` and the header check recomputed.
fn patched(payload: &[u8], edit: impl Fn(&mut Vec<u8>)) -> Vec<u8> {
    let mut p = payload.to_vec();
    edit(&mut p);
    let count = u16::from_le_bytes([p[22], p[23]]) as usize;
    let end = (LADDER_FIXED_LEN + 12 * count).min(p.len());
    let check = header_check(&p[..end]);
    p[16..20].copy_from_slice(&check.to_le_bytes());
    p
}

#[test]
fn hostile_ladder_tiles_are_refused_without_panic() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
    let g = geom();
    let n = (g.stored_width() * g.stored_height()) as usize;
    let rung = Rung::TwoLobe(Basis::Hsh16);
    let good = encode_ladder_tile(
        rung,
        &planes(rung, n, &mut rng),
        &g,
        Bits::B8,
        3,
        &[Filter::Plane],
    )
    .unwrap();
    decode_ladder_tile(&good, n).unwrap();
    let header = |p: &[u8]| decode_ladder_tile(p, n).unwrap_err();
    // an unknown rung id, and a known rung with a basis it cannot have
    assert!(
        matches!(header(&patched(&good, |p| p[5] = 5)), TileError::BadHeader(m) if m.contains("rung id 5"))
    );
    assert!(
        matches!(header(&patched(&good, |p| p[5] = 1)), TileError::BadHeader(m) if m.contains("rung id 1"))
    );
    assert!(
        matches!(header(&patched(&good, |p| p[6] = 9)), TileError::BadHeader(m) if m.contains("basis id 9"))
    );
    // the plane count lying: one more (the entries then run into the block)
    // or one fewer than the rung has, and a count past any rung
    let more = patched(&good, |p| p[22] += 1);
    assert!(matches!(header(&more), TileError::BadHeader(m) if m.contains("planes for rung twolobe-hsh16")));
    let fewer = patched(&good, |p| p[22] -= 1);
    assert!(matches!(header(&fewer), TileError::BadHeader(m) if m.contains("34 planes for rung")));
    let huge = patched(&good, |p| p[22..24].copy_from_slice(&60000u16.to_le_bytes()));
    assert!(matches!(
        header(&huge),
        TileError::BadHeader(_) | TileError::Truncated { .. }
    ));
    // depth, codec, filter, geometry
    assert!(matches!(
        header(&patched(&good, |p| p[7] = 12)),
        TileError::BadHeader(_)
    ));
    assert_eq!(
        header(&patched(&good, |p| p[21] = 2)),
        TileError::UnknownCodec {
            group: "ladder",
            codec: 2
        }
    );
    // codec 1 (the transform codec) takes no filter
    assert!(matches!(
        header(&patched(&good, |p| p[21] = 1)),
        TileError::BadHeader(m) if m.contains("transform codec with filter")
    ));
    assert!(matches!(
        header(&patched(&good, |p| p[20] = 9)),
        TileError::BadHeader(_)
    ));
    assert!(matches!(
        header(&patched(&good, |p| p[8..10].copy_from_slice(&[0, 0]))),
        TileError::BadHeader(_)
    ));
    // more texels than the caller allows
    assert!(matches!(
        decode_ladder_tile(&good, n - 1),
        Err(TileError::TooLarge { .. })
    ));
    // a corrupted header byte without a recomputed check
    let mut bad = good.clone();
    bad[12] ^= 1;
    assert!(matches!(header(&bad), TileError::BadCheck { .. }));
    // trailing bytes, every truncation, every single-byte change: an error or
    // (for block bytes zstd's checksum lets through) codes, never a panic
    let mut long = good.clone();
    long.push(0);
    assert!(matches!(header(&long), TileError::BadLayout(_)));
    for len in 0..good.len() {
        assert!(decode_ladder_tile(&good[..len], n).is_err(), "truncated to {len}");
    }
    for i in 0..good.len() {
        for bit in [1u8, 0x80] {
            let mut p = good.clone();
            p[i] ^= bit;
            let _ = decode_ladder_tile(&p, n);
            let _ = decode_ladder_tile(&patched(&p, |_| ()), n);
        }
    }
}

/// The 8-bit output code of a value (docs/FORMAT.md §7.3, encoded texture).
fn code(v: f64) -> i32 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as i32
}

#[test]
fn the_f32_evaluator_equals_the_f64_reference_within_one_code() {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
    let g = geom();
    let n = (g.stored_width() * g.stored_height()) as usize;
    let (mut compared, mut off) = (0usize, 0usize);
    for rung in RUNGS {
        for bits in [Bits::B8, Bits::B16] {
            let values: Vec<f32> = planes(rung, n, &mut rng).iter().map(|v| v * 0.6 + 0.1).collect();
            let payload = encode_ladder_tile(rung, &values, &g, bits, 1, &DEFAULT_FILTERS).unwrap();
            let t = decode_ladder_tile(&payload, n).unwrap();
            for _ in 0..8 {
                let (az, el) = (rng.gen_range(0.0..360f64), rng.gen_range(5.0..90f64));
                let light = LightDir::parse(&format!("{az}:{el}")).unwrap();
                let k = rng.gen_range(0.5f32..2.0);
                let w = LadderWeights::new(&t, &light, k);
                for texel in 0..n {
                    let fast = w.texel(&t, texel);
                    let slow = reference_texel(&t, texel, &light, f64::from(k));
                    for c in 0..3 {
                        let d = (code(f64::from(fast[c])) - code(slow[c])).abs();
                        assert!(
                            d <= 1,
                            "{} {bits:?} texel {texel}: {} vs {}",
                            rung.name(),
                            fast[c],
                            slow[c]
                        );
                        compared += 1;
                        off += (d == 1) as usize;
                    }
                }
            }
        }
    }
    // ties within a few ulps of a half: rare
    eprintln!("{off} of {compared} codes differ by one");
    assert!(off * 1000 < compared, "{off} of {compared} codes differ by one");
}

/// A slippery capture (glossy, coloured highlights) of 64² under 40 spread
/// lights, 8-bit PNG.
fn slippery_capture(dir: &std::path::Path) -> std::path::PathBuf {
    let opts = SynthOptions {
        scene: Scene::Slippery,
        size: 64,
        lights: Some(40),
        held: 0,
        ambient: false,
        seed: 1,
        format: ImageFormat::Png8,
    };
    write_capture(&opts, &dir.join("slippery.zip")).unwrap().capture
}

/// The capture's photos as the ladder fit reads them (encoded values in [0, 1]).
fn photos(capture: &std::path::Path) -> (u32, u32, Vec<LightDir>, Vec<Vec<f32>>) {
    let cap = relume::capture::Capture::open(capture, &Default::default()).unwrap();
    let values = ValueMap::new(ValueSpace::Encoded);
    let n = (cap.width() * cap.height()) as usize;
    let images = (0..cap.lights().len())
        .map(|i| {
            let mut out = vec![0f32; n * 3];
            values.rgb_into(&cap.decode(i).unwrap(), 0, &mut out);
            out
        })
        .collect();
    (cap.width(), cap.height(), cap.lights().to_vec(), images)
}

/// The bound on |relit(stored) − relit(float)| of one texel and channel:
/// every coded plane moves at most half its step (constant and absent
/// planes are exact), propagated through the rung's formula to first
/// order plus the product of two errors (docs/FORMAT.md §9.5).
fn quantisation_bound(rung: Rung, coefs: &[f32], half: &[f64], b: &[f64], c: usize) -> f64 {
    let m = b.len();
    let lobe = |first: usize| -> (f64, f64) {
        let f = (0..m).map(|j| f64::from(coefs[first + j]) * b[j]).sum::<f64>();
        let e = (0..m).map(|j| half[first + j] * b[j].abs()).sum::<f64>();
        (f, e)
    };
    let base = f64::from(coefs[c]);
    match rung {
        Rung::Ptm | Rung::Lrgb(_) => {
            let (f, e) = lobe(3);
            half[c] * (f.abs() + e) + base.abs() * e
        }
        Rung::TwoLobe(_) => {
            let ((fd, ed), (_, es)) = (lobe(3), lobe(3 + m));
            half[c] * (fd.abs() + ed) + base.abs() * ed + es
        }
        Rung::Rgb(_) => lobe(c * m).1,
    }
}

#[test]
fn ladder_archives_relight_as_their_fit_within_the_quantisation_bound() {
    let dir = tempfile::tempdir().unwrap();
    let capture = slippery_capture(dir.path());
    let (w, h, lights, images) = photos(&capture);
    let obs = Observations::new(w, h, &lights, images.iter().map(Vec::as_slice).collect(), None).unwrap();
    // every plane at 8 bits over its tile's range (no budget): the bound below
    let opts = FitOptions {
        tile_size: 32,
        normals: false,
        storage: relume::pipeline::Storage::Lossless,
        ..FitOptions::default()
    };
    let probes = ["0,0,1", "40:35", "200:60"].map(|l| LightDir::parse(l).unwrap());
    for choice in ["lrgb", "twolobe", "rgb", "auto"] {
        let model = ModelChoice::parse(choice).unwrap();
        let path = dir.path().join(format!("{choice}.pmtiles"));
        let mut file = rw_file(&path);
        let (manifest, report) = fit_ladder_to_file(&capture, &opts, model, &NoProgress, &mut file).unwrap();
        drop(file);
        assert_eq!(manifest.version, 3);
        assert_eq!((manifest.border, manifest.bits), (0, 8));
        let m = manifest.model.as_ref().unwrap();
        assert_eq!(
            (m.choice.as_str(), m.basis.as_str()),
            (model.name().as_str(), "hsh16")
        );
        assert_eq!(m.levels[0].total(), 4);
        // levels ≥ 1 store the ptm rung (§9.3)
        assert!(m.levels[1..].iter().all(|l| l.ptm == l.total() && l.total() > 0));
        assert_eq!(report.tiles.len(), 4);
        // the reference: the ladder's own fit of the same photos
        let reference: Vec<(Rung, ladder::LadderMaps)> = match model {
            ModelChoice::Rung(rung) => {
                let f = ladder::fit(&obs, rung, &ladder::FitOptions::default()).unwrap();
                assert_eq!(m.levels[0].total(), 4);
                vec![(rung, f.maps)]
            }
            _ => {
                let cv = ladder::CvOptions {
                    tile: 32,
                    ..ladder::CvOptions::default()
                };
                let auto =
                    ladder::fit_auto(&obs, &Rung::ladder(LADDER_BASIS), &cv, &Default::default()).unwrap();
                let mut counts = relume::archive::LevelRungs::default();
                auto.tiles.iter().for_each(|t| counts.add(t.chosen));
                assert_eq!((counts.ptm, counts.lrgb, counts.twolobe, counts.rgb), {
                    let l = &m.levels[0];
                    (l.ptm, l.lrgb, l.twolobe, l.rgb)
                });
                // slippery's highlights climb the ladder
                assert!(counts.ptm < 4, "{counts:?}");
                auto.tiles.into_iter().map(|t| (t.chosen, t.fit.maps)).collect()
            }
        };
        let src = std::fs::File::open(&path).unwrap();
        let index = archive::open(&src).unwrap();
        let plan = relume::relit::plan(
            &index.manifest,
            None,
            relume::relit::SizeRequest::Level(0),
            &Default::default(),
        )
        .unwrap();
        let mut worst = 0f64;
        for light in &probes {
            let img = relume::relit::render(&index, &src, &plan, light, 1.0).unwrap();
            assert_eq!((img.width, img.height), (w, h));
            for (rung, maps) in &reference {
                let b = rung.basis().row(light);
                let float = maps.relight(light);
                for row in 0..maps.set.rows() {
                    for col in 0..maps.set.cols() {
                        let (x, y) = maps.set.texel(col, row);
                        let (tx, ty) = (x / 32, y / 32);
                        let t = archive::read_ladder_tile(&index, &src, 0, tx, ty).unwrap();
                        assert_eq!(t.rung, *rung);
                        let half: Vec<f64> = t
                            .planes
                            .iter()
                            .map(|p| match p {
                                PlaneCoding::Coded(q) => 0.5 * f64::from(q.scale),
                                _ => 0.0,
                            })
                            .collect();
                        let i = row * maps.set.cols() + col;
                        for c in 0..3 {
                            let stored = f64::from(img.rgb[((y * w + x) * 3) as usize + c]);
                            let want = f64::from(float[i * 3 + c]);
                            let bound = quantisation_bound(*rung, maps.texel(i), &half, &b, c) + 1e-5;
                            let d = (stored - want).abs();
                            assert!(
                                d <= bound,
                                "{choice} ({x}, {y}) c{c}: {stored} vs {want}, bound {bound}"
                            );
                            worst = worst.max(d * 255.0);
                        }
                    }
                }
            }
        }
        // 8-bit planes over each tile's range: measured 0.50–0.96 (8-bit units)
        eprintln!(
            "{choice}: level-0 tiles {:?}, worst |stored − fit| {worst:.3} (8-bit units)",
            m.levels[0]
        );
        assert!(worst < 1.5, "{choice}: worst difference {worst} (8-bit units)");
        // a mip level relights (the ptm rung)
        let plan1 = relume::relit::plan(
            &index.manifest,
            None,
            relume::relit::SizeRequest::Level(1),
            &Default::default(),
        )
        .unwrap();
        let img = relume::relit::render(&index, &src, &plan1, &probes[1], 1.0).unwrap();
        assert!(img.rgb.iter().all(|v| v.is_finite() && *v >= 0.0));
        // the readers of the biquadratic refuse it by name
        let err = archive::read_level(&index, &src, 0).unwrap_err();
        assert!(
            matches!(&err, ArchiveError::ModelNotSupported(m) if m.contains("model ladder")),
            "{err}"
        );
        let err = archive::read_values(&index, &src, 0, Region::full(w, h)).unwrap_err();
        assert!(matches!(err, ArchiveError::ModelNotSupported(_)), "{err}");
    }
}

/// `fit_ladder_to_file` reads and fits a row of tiles at a time; the
/// archive is the one the fit of the whole decoded image writes, to the byte:
/// a 72² capture in tiles of 32 (bands of 32, 32 and 8 rows), every choice,
/// with and without a budget.
#[test]
fn the_banded_ladder_fit_writes_the_whole_image_fits_archive() {
    let dir = tempfile::tempdir().unwrap();
    let synth = SynthOptions {
        scene: Scene::Slippery,
        size: 72,
        lights: Some(24),
        held: 0,
        ambient: false,
        seed: 3,
        format: ImageFormat::Png8,
    };
    let capture = write_capture(&synth, &dir.path().join("c.zip")).unwrap().capture;
    let (w, h, lights, images) = photos(&capture);
    let obs = Observations::new(w, h, &lights, images.iter().map(Vec::as_slice).collect(), None).unwrap();
    for storage in [
        relume::pipeline::Storage::Lossless,
        relume::pipeline::Storage::Budget(1.0),
    ] {
        let opts = FitOptions {
            tile_size: 32,
            normals: false,
            storage,
            // both archives' title (else the banded one takes the capture's)
            title: Some("banded".into()),
            ..FitOptions::default()
        };
        for choice in ["lrgb", "twolobe", "auto"] {
            let model = ModelChoice::parse(choice).unwrap();
            let banded = dir.path().join("banded.pmtiles");
            let whole = dir.path().join("whole.pmtiles");
            let mut file = rw_file(&banded);
            let (_, report) = fit_ladder_to_file(&capture, &opts, model, &NoProgress, &mut file).unwrap();
            drop(file);
            let mut file = rw_file(&whole);
            let (_, whole_report) = relume::pipeline::ladder::fit_ladder_observations(
                &obs,
                ladder::BaseColour::Fitted,
                ValueSpace::Encoded,
                opts.title.clone(),
                &opts,
                model,
                &NoProgress,
                &mut file,
                std::time::Instant::now(),
            )
            .unwrap();
            drop(file);
            assert_eq!(report.tiles.len(), 9);
            let rungs = |r: &relume::pipeline::ladder::LadderFitReport| -> Vec<String> {
                r.tiles.iter().map(|t| t.rung.clone()).collect()
            };
            assert_eq!(rungs(&report), rungs(&whole_report), "{choice} {storage:?}");
            assert!(
                std::fs::read(&banded).unwrap() == std::fs::read(&whole).unwrap(),
                "{choice} {storage:?}: the banded archive differs from the whole-image one"
            );
        }
    }
}

fn relume(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_relume"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn cli_fit_model_writes_a_ladder_that_relights_and_exports_through_the_rung_1_fallback() {
    let dir = tempfile::tempdir().unwrap();
    let capture = slippery_capture(dir.path());
    let cap = capture.to_str().unwrap();
    let out = dir.path().join("auto.pmtiles");
    let out_s = out.to_str().unwrap();
    let o = relume(&[
        "fit", cap, "-o", out_s, "--model", "auto", "--tile", "32", "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let l0 = &report["model"]["levels"][0];
    let total: u64 = ["ptm", "lrgb", "twolobe", "rgb"]
        .iter()
        .map(|r| l0[r].as_u64().unwrap())
        .sum();
    assert_eq!(total, 4, "{report}");
    assert_eq!(report["tiles"].as_array().unwrap().len(), 4);
    let png = dir.path().join("relit.png");
    let o = relume(&["relight", out_s, "--light", "30:40", "-o", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(image::open(&png).unwrap().width(), 64);
    let counts = format!(
        "ptm {}, lrgb {}, twolobe {}, rgb {}",
        l0["ptm"], l0["lrgb"], l0["twolobe"], l0["rgb"]
    );
    // the exports of the paper's model read the rung-1 fall-back, say so and
    // what it costs (docs/INTERCHANGE.md)
    let mut fallback_rmse = f64::NAN;
    for (format, name) in [
        ("ptm", "t.ptm"),
        ("exr", "t.exr"),
        ("png", "maps"),
        ("ktx2", "t.ktx2"),
        ("normals", "n.png"),
    ] {
        let target = dir.path().join(name);
        let o = relume(&[
            "export",
            out_s,
            "--format",
            format,
            "-o",
            target.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{format} ({counts}): {err}");
        assert!(
            err.contains(&format!(
                "--format {format} stores the paper's model (rung 1) only"
            )),
            "{format}: {err}"
        );
        assert!(target.exists(), "{format}");
        fallback_rmse = printed_rmse_after(&err, "adding RMSE ");
    }
    // the EXR's float maps relit with the paper's formula against the archive
    let exr = relume::interchange::read_exr_maps(&dir.path().join("t.exr")).unwrap();
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, y) in [(0.0, 0.0), (0.4, 0.3), (-0.5, 0.2), (0.1, -0.8)] {
        let l = LightDir::new(x, y, (1.0f64 - x * x - y * y).sqrt()).unwrap();
        let arg = format!("{x},{y},{}", l.z);
        let o = relume(&["relight", out_s, "--light", &arg, "-o", png.to_str().unwrap()]);
        assert!(o.status.success());
        let relit = image::open(&png).unwrap().into_rgb8().into_raw();
        let shown = relume::model::evaluate::relight_float(&exr, Region::full(64, 64), &l, 1.0).unwrap();
        sum += relit
            .iter()
            .zip(&shown.rgb)
            .map(|(&a, &b)| (f64::from(a) - 255.0 * f64::from(b)).powi(2))
            .sum::<f64>();
        n += relit.len();
    }
    let rmse = (sum / n as f64).sqrt();
    eprintln!(
        "rung-1 fall-back: RMSE {rmse:.2} against the archive relit; the fall-back alone {fallback_rmse:.2}"
    );
    assert!(
        fallback_rmse > 0.0 && rmse <= fallback_rmse + 1.0,
        "{rmse} against {fallback_rmse}"
    );
    let o = relume(&["fit", cap, "-o", out_s, "--model", "hsh"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--model hsh is not ptm, lrgb, twolobe, rgb or auto"));
    let o = relume(&["fit", cap, "-o", out_s, "--model", "rgb", "--per-tile"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--per-tile applies to --model ptm only"));
    // within an error budget (docs/FORMAT.md §9.5)
    let o = relume(&["fit", cap, "-o", out_s, "--model", "rgb", "--max-error", "1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("stored within --max-error 1"), "{err}");
    let src = std::fs::File::open(&out).unwrap();
    let index = archive::open(&src).unwrap();
    assert_eq!(index.manifest.model.as_ref().unwrap().max_error, Some(1.0));
}

/// Cold-tile relighting of a ladder texture against the biquadratic's
/// (issue 19's target: ≤ 1.5 ×): per 256² tile of a 1024² slippery fit,
/// read + decode + relight at one light (`relit::render` of the tile's
/// core, the CPU work of a cold relit tile), median over the 16 tiles × 3
/// rounds, for the default ptm archive and `--model auto`; and the relight
/// of a decoded tile alone (what a tile in the server's decoded cache costs
/// at a new light). A measurement, not a check: `cargo test --release --test ladder_archive
/// cold_tile -- --ignored --nocapture`.
#[test]
#[ignore]
fn cold_tile_relight_time_ladder_against_ptm() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SynthOptions {
        scene: Scene::Slippery,
        size: 1024,
        lights: Some(40),
        held: 0,
        ambient: false,
        seed: 1,
        format: ImageFormat::Png8,
    };
    let capture = write_capture(&opts, &dir.path().join("s.zip")).unwrap().capture;
    // both archives as the default stores them (the error budget of 1), or
    // with RELUME_COLD_STORAGE=lossless at fixed depths
    let storage = match std::env::var("RELUME_COLD_STORAGE").as_deref() {
        Ok("lossless") => relume::pipeline::Storage::Lossless,
        _ => relume::pipeline::DEFAULT_STORAGE,
    };
    let fit = FitOptions {
        normals: false,
        storage,
        ..FitOptions::default()
    };
    let ptm = dir.path().join("ptm.pmtiles");
    let mut out = std::io::BufWriter::new(rw_file(&ptm));
    relume::pipeline::fit_to_archive(&capture, &fit, &NoProgress, &mut out).unwrap();
    drop(out);
    let auto = dir.path().join("auto.pmtiles");
    let mut file = rw_file(&auto);
    let (m, _) = fit_ladder_to_file(&capture, &fit, ModelChoice::Auto, &NoProgress, &mut file).unwrap();
    drop(file);
    let light = LightDir::parse("40:35").unwrap();
    let mut medians = Vec::new();
    for path in [&ptm, &auto] {
        let src = std::fs::File::open(path).unwrap();
        let index = archive::open(&src).unwrap();
        let mut times = Vec::new();
        for _ in 0..3 {
            for ty in 0..4 {
                for tx in 0..4 {
                    let core = relume::relit::tile_core(&index.manifest, 0, tx, ty).unwrap();
                    let plan = relume::relit::RelightPlan {
                        level: 0,
                        source: core,
                        width: core.w,
                        height: core.h,
                    };
                    let t = std::time::Instant::now();
                    let img = relume::relit::render(&index, &src, &plan, &light, 1.0).unwrap();
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                    assert_eq!(img.width, 256);
                }
            }
        }
        times.sort_by(f64::total_cmp);
        medians.push(times[times.len() / 2]);
        if index.manifest.is_ladder() {
            // the decode alone, for where the time goes
            let mut decode = Vec::new();
            for ty in 0..4 {
                for tx in 0..4 {
                    let p = archive::read_tile(&index, &src, 0, tx, ty).unwrap();
                    let t = std::time::Instant::now();
                    archive::decode_ladder_payload(&index, &p, 0, tx, ty).unwrap();
                    decode.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            decode.sort_by(f64::total_cmp);
            eprintln!("ladder decode alone: median {:.3} ms", decode[decode.len() / 2]);
        }
    }
    eprintln!(
        "cold tile (read + decode + relight, 256², 1024² slippery, {storage:?}): ptm {:.3} ms, auto {:.3} ms ({:?}) = {:.2} × ptm",
        medians[0],
        medians[1],
        m.model.unwrap().levels[0],
        medians[1] / medians[0]
    );
    // A decoded tile (what the server's decoded cache holds once a tile is
    // cold no more): relight at a new light to 8-bit samples, no decode.
    let mut decoded = Vec::new();
    for path in [&ptm, &auto] {
        let src = std::fs::File::open(path).unwrap();
        let index = archive::open(&src).unwrap();
        let space = index.manifest.value_space;
        let mut times = Vec::new();
        for ty in 0..4 {
            for tx in 0..4 {
                let core = relume::relit::tile_core(&index.manifest, 0, tx, ty).unwrap();
                let plan = relume::relit::RelightPlan {
                    level: 0,
                    source: core,
                    width: core.w,
                    height: core.h,
                };
                let rgb = if index.manifest.is_ladder() {
                    let t = archive::read_ladder_tile(&index, &src, 0, tx, ty).unwrap();
                    let placed = [relume::relit::ladder::place(&index, 0, tx, ty, t).unwrap()];
                    let t = std::time::Instant::now();
                    for _ in 0..3 {
                        let img = relume::relit::ladder::ladder_plan_image(&placed, &plan, &light, 1.0);
                        std::hint::black_box(relume::codec::image_out::to_u8(&img, space));
                    }
                    t.elapsed()
                } else {
                    let c = relume::relit::read_core(&index, &src, 0, tx, ty).unwrap();
                    let params = index.quant_params();
                    let t = std::time::Instant::now();
                    for _ in 0..3 {
                        std::hint::black_box(relume::relit::rgb8_plan(
                            &[&c],
                            &plan,
                            &params,
                            &light,
                            1.0,
                            space,
                        ));
                    }
                    t.elapsed()
                };
                times.push(rgb.as_secs_f64() * 1e3 / 3.0);
            }
        }
        times.sort_by(f64::total_cmp);
        decoded.push(times[times.len() / 2]);
    }
    eprintln!(
        "decoded tile (relight to 8 bits, no decode): ptm {:.3} ms, auto {:.3} ms = {:.2} × ptm",
        decoded[0],
        decoded[1],
        decoded[1] / decoded[0]
    );
}

/// A transform-coded (codec 1) ladder tile of every rung decodes to exactly
/// the codes its block decodes to, constant and absent planes as implied;
/// its block truncated or replaced is refused with the tile error, never
/// a panic.
#[test]
fn codec_1_ladder_tiles_round_trip_and_refuse_broken_blocks() {
    use relume::codec::tile::{dct, encode_ladder_codes, LadderCodes};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(17);
    let g = geom();
    let (sw, sh) = (g.stored_width() as usize, g.stored_height() as usize);
    let n = sw * sh;
    for rung in RUNGS {
        for bits in [Bits::B8, Bits::B16] {
            let values = planes(rung, n, &mut rng);
            let mut codes = LadderCodes::quantise(rung, &values, n, bits).unwrap();
            let coded = codes.coded_planes();
            assert_eq!(
                coded,
                rung.coefficients() - 2,
                "plane 1 constant, the last absent"
            );
            let grid: Vec<f32> = codes.codes.iter().map(|&c| c as f32 + 0.3).collect();
            let steps = vec![4.0f32; coded];
            let block = dct::encode_planes(&grid, sw, sh, &steps, 3).unwrap();
            let mut want = vec![0u16; coded * n];
            dct::decode_planes(&block, coded, sw, sh, bits, "ladder", &mut want).unwrap();
            codes.codes = want.clone();
            codes.transform = Some(block.clone());
            let payload = encode_ladder_codes(&codes, &g, 3, &DEFAULT_FILTERS).unwrap();
            assert_eq!(payload[20..22], [Filter::None as u8, dct::CODEC_ID]);
            let t = decode_ladder_tile(&payload, n).unwrap();
            assert_eq!((t.rung, t.bits), (rung, bits));
            assert_eq!(t.planes, codes.planes);
            let mut at = 0;
            for (p, coding) in t.planes.iter().enumerate() {
                if coding.is_coded() {
                    assert_eq!(
                        t.plane(p),
                        &want[at * n..(at + 1) * n],
                        "{} plane {p}",
                        rung.name()
                    );
                    at += 1;
                } else {
                    assert!(t.plane(p).iter().all(|&c| c == 0));
                }
            }
            assert_eq!(t.plane(1).len(), n);
            assert_eq!(t.planes[1], PlaneCoding::Constant(0.375));
            assert_eq!(t.planes[rung.coefficients() - 1], PlaneCoding::Absent);
            // the block truncated (the header's length then lies)
            let header_len = payload.len() - block.len();
            for cut in [1, block.len() / 2, block.len() - 1] {
                let short = &payload[..payload.len() - cut];
                assert!(
                    matches!(decode_ladder_tile(short, n), Err(TileError::Truncated { .. })),
                    "{} cut {cut}",
                    rung.name()
                );
            }
            // a block of the right length that is not a zstd frame
            let mut garbage = payload.clone();
            garbage[header_len..].fill(0xA5);
            assert!(matches!(
                decode_ladder_tile(&garbage, n),
                Err(TileError::Decompress { group: "ladder", .. })
            ));
            // a valid frame of another tile's planes: its stream does not
            // hold this tile's planes
            let other = dct::encode_planes(&grid[..n], sw, sh, &steps[..1], 3).unwrap();
            let mut swapped = payload[..header_len].to_vec();
            swapped.extend_from_slice(&other);
            swapped[24..28].copy_from_slice(&(other.len() as u32).to_le_bytes());
            let swapped = patched(&swapped, |_| ());
            assert!(matches!(
                decode_ladder_tile(&swapped, n),
                Err(TileError::BadLayout(m)) if m.contains("transform codec")
            ));
            // every truncation is refused
            for len in 0..payload.len() {
                assert!(
                    decode_ladder_tile(&payload[..len], n).is_err(),
                    "truncated to {len}"
                );
            }
        }
    }
    // a transform block for a tile without coded planes is refused
    let zero = vec![0f32; 9 * n];
    let mut none = LadderCodes::quantise(Rung::Ptm, &zero, n, Bits::B8).unwrap();
    none.transform = Some(vec![1, 2, 3]);
    assert!(matches!(
        encode_ladder_codes(&none, &g, 3, &DEFAULT_FILTERS),
        Err(TileError::BadInput(_))
    ));
}

/// The mean over many lights (uniform in solid angle above 10°, a dense
/// grid) of the per-channel squared difference of two tiles' relit colours
/// (unclamped lobes), 8-bit units², over the core texels.
fn sampled_tile_mse(rung: Rung, a: &[f32], b: &[f32], g: &TileGeometry) -> f64 {
    let lights = relume::model::budget::hemisphere_lights(100, 12);
    let (sw, n) = (
        g.stored_width() as usize,
        (g.stored_width() * g.stored_height()) as usize,
    );
    let (p, m) = (rung.coefficients(), rung.basis().terms());
    let mut row = vec![0.0; m];
    let mut sum = 0.0;
    let texel = |v: &[f32], at: usize| -> Vec<f64> { (0..p).map(|i| f64::from(v[i * n + at])).collect() };
    let relit = |c: &[f64], row: &[f64]| -> [f64; 3] {
        let dot = |k: &[f64]| k.iter().zip(row).map(|(x, y)| x * y).sum::<f64>();
        match rung {
            Rung::Ptm | Rung::Lrgb(_) => [0, 1, 2].map(|ch| c[ch] * dot(&c[3..3 + m])),
            Rung::TwoLobe(_) => [0, 1, 2].map(|ch| c[ch] * dot(&c[3..3 + m]) + dot(&c[3 + m..3 + 2 * m])),
            Rung::Rgb(_) => [0, 1, 2].map(|ch| dot(&c[ch * m..(ch + 1) * m])),
        }
    };
    let (l, t) = (g.border.left as usize, g.border.top as usize);
    let mut count = 0usize;
    for y in 0..g.core_height as usize {
        for x in 0..g.core_width as usize {
            let at = (t + y) * sw + l + x;
            let (ca, cb) = (texel(a, at), texel(b, at));
            for light in &lights {
                rung.basis().row_into(light[0], light[1], &mut row);
                let (u, v) = (relit(&ca, &row), relit(&cb, &row));
                sum += (0..3).map(|ch| (u[ch] - v[ch]).powi(2)).sum::<f64>() / 3.0;
            }
            count += lights.len();
        }
    }
    sum / count as f64 * 255.0 * 255.0
}

/// Smooth planes of `rung` over the stored rectangle (a gently varying
/// surface, as fitted tiles are), planar.
fn smooth_planes(rung: Rung, g: &TileGeometry, rng: &mut rand::rngs::SmallRng) -> Vec<f32> {
    let (sw, sh) = (g.stored_width() as usize, g.stored_height() as usize);
    let p = rung.coefficients();
    let mut v = Vec::with_capacity(p * sw * sh);
    for plane in 0..p {
        let (a, fx, fy) = (
            rng.gen_range(0.05f32..0.4),
            rng.gen_range(0.05f32..0.3),
            rng.gen_range(0.05f32..0.3),
        );
        let base = if plane < 3 {
            0.6
        } else {
            rng.gen_range(-0.3f32..0.3)
        };
        for y in 0..sh {
            for x in 0..sw {
                v.push(
                    base + a * (x as f32 * fx).sin() * (y as f32 * fy).cos() + rng.gen_range(-0.002..0.002),
                );
            }
        }
    }
    v
}

/// Within a budget E, every rung's tile adds at most E² in the G-metric
/// (exact, as the writer measures it, and sampled with relit colours over
/// many lights within 1%), smooth tiles go through the transform codec and
/// get smaller as E grows, and E = 0 keeps 16-bit uniform codes (the
/// finest the format holds: their error, ~1e-7, is what E = 0 gets).
#[test]
fn ladder_tiles_within_a_budget_meet_it() {
    use relume::archive::LadderBudget;
    use relume::codec::tile::{dct, LadderCodes};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(23);
    let g = TileGeometry::for_tile(64, 64, 32, 0, 1, 0).unwrap();
    let n = (g.stored_width() * g.stored_height()) as usize;
    for rung in RUNGS {
        let values = smooth_planes(rung, &g, &mut rng);
        let lossless = encode_ladder_tile(rung, &values, &g, Bits::B8, 3, &DEFAULT_FILTERS).unwrap();
        let mut last = usize::MAX;
        for e in [0.0f32, 0.5, 1.0, 2.0, 4.0] {
            let budget = LadderBudget::new(e).unwrap();
            let within = budget.encode(rung, &values, &g, Bits::B16).unwrap();
            let t = decode_ladder_tile(&within.payload, n).unwrap();
            assert_eq!(t.rung, rung);
            let decoded: Vec<f32> = (0..rung.coefficients())
                .flat_map(|p| {
                    let q = t.planes[p].as_quant();
                    t.plane(p).iter().map(move |&c| q.decode(c)).collect::<Vec<_>>()
                })
                .collect();
            let codes = LadderCodes {
                rung,
                bits: t.bits,
                planes: t.planes.clone(),
                codes: (0..rung.coefficients())
                    .filter(|&p| t.planes[p].is_coded())
                    .flat_map(|p| t.plane(p).to_vec())
                    .collect(),
                transform: None,
            };
            let exact = budget.added_mse(&codes, &values, &g);
            assert!(
                (exact - within.added_mse).abs() <= 1e-9 * exact.max(1e-12),
                "{exact} vs {}",
                within.added_mse
            );
            if e > 0.0 {
                assert!(exact <= f64::from(e * e), "{} E {e}: added {exact}", rung.name());
            } else {
                // E = 0: the finest codes the format holds, 16-bit over each range
                assert!(exact < 1e-5, "{} E 0: added {exact}", rung.name());
            }
            let sampled = sampled_tile_mse(rung, &values, &decoded, &g);
            assert!(
                (sampled - exact).abs() <= 0.01 * exact + 1e-9,
                "{} E {e}: sampled {sampled} vs metric {exact}",
                rung.name()
            );
            if e == 0.0 {
                assert_eq!((t.bits, within.transform), (Bits::B16, false));
                assert_eq!(within.payload[21], 0);
            } else {
                assert_eq!(within.transform, within.payload[21] == dct::CODEC_ID);
                assert!(
                    within.payload.len() <= last,
                    "{} E {e}: {} after {last}",
                    rung.name(),
                    within.payload.len()
                );
                last = within.payload.len();
            }
            if e >= 1.0 {
                assert!(
                    within.transform,
                    "{} E {e}: a smooth tile is transform-coded",
                    rung.name()
                );
                assert!(within.payload.len() < lossless.len(), "{} E {e}", rung.name());
            }
            eprintln!(
                "{} E {e}: {} bytes (lossless 8-bit {}), added RMSE {:.3}",
                rung.name(),
                within.payload.len(),
                lossless.len(),
                exact.sqrt()
            );
        }
    }
    assert!(LadderBudget::new(-1.0).is_err() && LadderBudget::new(f32::NAN).is_err());
}

/// `fit --model auto --max-error E`: a version-3 archive whose manifest
/// records E (depth 16: the deepest a tile may use), every level's tiles
/// within E as the writer measured them, smaller than the lossless one, and
/// relit within E of the lossless archive's rendering plus its own
/// quantisation (checked loosely at the probes: RMSE ≤ E + 1).
#[test]
fn fit_model_auto_within_a_budget() {
    let dir = tempfile::tempdir().unwrap();
    let capture = slippery_capture(dir.path());
    let mut sizes = Vec::new();
    let mut renders = Vec::new();
    for storage in [
        relume::pipeline::Storage::Lossless,
        relume::pipeline::Storage::Budget(1.0),
    ] {
        let opts = FitOptions {
            tile_size: 32,
            normals: false,
            storage,
            ..FitOptions::default()
        };
        let path = dir.path().join(format!("{storage:?}.pmtiles"));
        let mut file = rw_file(&path);
        let (manifest, report) =
            fit_ladder_to_file(&capture, &opts, ModelChoice::Auto, &NoProgress, &mut file).unwrap();
        drop(file);
        let m = manifest.model.as_ref().unwrap();
        match storage {
            relume::pipeline::Storage::Budget(e) => {
                assert_eq!(
                    (m.max_error, manifest.bits, report.max_error),
                    (Some(e), 16, Some(e))
                );
                let levels = report.storage.as_ref().unwrap();
                assert_eq!(levels.len(), manifest.levels.len());
                for l in levels {
                    assert!(l.max_tile_rmse <= f64::from(e) + 1e-9, "{l:?}");
                    assert!(l.added_rmse <= l.max_tile_rmse + 1e-12);
                }
                assert!(levels[0].transform_tiles > 0, "{levels:?}");
            }
            relume::pipeline::Storage::Lossless => {
                assert_eq!(
                    (m.max_error, manifest.bits, report.storage.is_none()),
                    (None, 8, true)
                );
            }
        }
        sizes.push(report.archive_bytes);
        let src = std::fs::File::open(&path).unwrap();
        let index = archive::open(&src).unwrap();
        let plan = relume::relit::plan(
            &index.manifest,
            None,
            relume::relit::SizeRequest::Level(0),
            &Default::default(),
        )
        .unwrap();
        let light = LightDir::parse("40:35").unwrap();
        renders.push(
            relume::relit::render(&index, &src, &plan, &light, 1.0)
                .unwrap()
                .rgb,
        );
    }
    assert!(
        sizes[1] < sizes[0],
        "within E = 1 {} bytes, lossless {}",
        sizes[1],
        sizes[0]
    );
    let mse: f64 = renders[0]
        .iter()
        .zip(&renders[1])
        .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
        .sum::<f64>()
        / renders[0].len() as f64;
    let rmse = mse.sqrt() * 255.0;
    eprintln!(
        "auto within E = 1: {} bytes against {} lossless, relit RMSE {rmse:.3} apart",
        sizes[1], sizes[0]
    );
    assert!(rmse <= 2.0, "{rmse}");
}

/// OpenLIME's `HSH.lightWeights` (src/ShaderRTI.js), written out from its
/// source, not from relume's basis: π as 3.1415 and θ clamped at π/2 − 0.15.
fn openlime_hsh(l: &LightDir) -> [f64; 9] {
    // OpenLIME's own constant, not π: the test reproduces its weights
    #[allow(clippy::approx_constant)]
    let pi = 3.1415f64;
    let mut phi = l.y.atan2(l.x);
    if phi < 0.0 {
        phi += 2.0 * pi;
    }
    let theta = l.z.acos().min(pi / 2.0 - 0.15);
    let (cos_p, cos_t) = (phi.cos(), theta.cos());
    let cos_t2 = cos_t * cos_t;
    let st = (cos_t - cos_t2).sqrt();
    [
        1.0 / (2.0 * pi).sqrt(),
        (6.0 / pi).sqrt() * (cos_p * st),
        (3.0 / (2.0 * pi)).sqrt() * (-1.0 + 2.0 * cos_t),
        (6.0 / pi).sqrt() * (st * phi.sin()),
        (30.0 / pi).sqrt() * ((2.0 * phi).cos() * (-cos_t + cos_t2)),
        (30.0 / pi).sqrt() * (cos_p * (-1.0 + 2.0 * cos_t) * st),
        (5.0 / (2.0 * pi)).sqrt() * (1.0 - 6.0 * cos_t + 6.0 * cos_t2),
        (30.0 / pi).sqrt() * ((-1.0 + 2.0 * cos_t) * st * phi.sin()),
        (30.0 / pi).sqrt() * ((-cos_t + cos_t2) * (2.0 * phi).sin()),
    ]
}

/// A web-format folder's `image` layout read as OpenLIME's RGB colorspace
/// does: per plane image j, C_c += w_j·(q/255 − bias)·scale, shown clamped
/// to [0, 1]; returned in 8-bit units, RGB interleaved.
struct WebHsh {
    width: u32,
    height: u32,
    scale: Vec<f64>,
    bias: Vec<f64>,
    planes: Vec<Vec<u8>>,
}

impl WebHsh {
    fn read(dir: &std::path::Path) -> WebHsh {
        let info: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("info.json")).unwrap()).unwrap();
        assert_eq!(
            (
                info["type"].as_str(),
                info["colorspace"].as_str(),
                info["nplanes"].as_u64()
            ),
            (Some("hsh"), Some("rgb"), Some(27)),
            "{info}"
        );
        let nums = |k: &str| -> Vec<f64> {
            info["materials"][0][k]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        let (scale, bias) = (nums("scale"), nums("bias"));
        assert_eq!((scale.len(), bias.len()), (27, 27));
        let (width, height) = (
            info["width"].as_u64().unwrap() as u32,
            info["height"].as_u64().unwrap() as u32,
        );
        let planes = (0..9)
            .map(|j| {
                let (w, h, rgb) = libjpeg_rgb(&dir.join(format!("plane_{j}.jpg")));
                assert_eq!((w, h), (width, height), "plane_{j}");
                rgb
            })
            .collect();
        assert!(!dir.join("plane_9.jpg").exists());
        WebHsh {
            width,
            height,
            scale,
            bias,
            planes,
        }
    }

    fn relight(&self, l: &LightDir) -> Vec<f64> {
        let w = openlime_hsh(l);
        let n = (self.width * self.height) as usize;
        let mut out = vec![0.0; n * 3];
        for (j, plane) in self.planes.iter().enumerate() {
            for t in 0..n {
                for c in 0..3 {
                    let p = 3 * j + c;
                    let v = (f64::from(plane[t * 3 + c]) / 255.0 - self.bias[p]) * self.scale[p];
                    out[t * 3 + c] += w[j] * v;
                }
            }
        }
        out.iter().map(|v| 255.0 * v.clamp(0.0, 1.0)).collect()
    }
}

/// A JPEG file as 8-bit RGB through libjpeg, as a browser decodes it
/// (`image`'s zune-jpeg loses a later component's last row of blocks in
/// some valid files: zune-image issue 448).
fn libjpeg_rgb(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let d = mozjpeg::Decompress::builder().from_mem(&bytes).unwrap();
    let (w, h) = (d.width() as u32, d.height() as u32);
    let mut started = d.rgb().unwrap();
    let rgb: Vec<u8> = started.read_scanlines().unwrap();
    started.finish().unwrap();
    (w, h, rgb)
}

/// The projection's RMSE the export prints ("adds RMSE X").
fn printed_rmse(stderr: &str) -> f64 {
    printed_rmse_after(stderr, "adds RMSE ")
}

/// The number printed after `what`.
fn printed_rmse_after(stderr: &str, what: &str) -> f64 {
    let at = stderr.find(what).expect(stderr) + what.len();
    stderr[at..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn ladder_textures_export_as_relight_hsh_that_relights_as_the_archive() {
    let dir = tempfile::tempdir().unwrap();
    let capture = slippery_capture(dir.path());
    let out = dir.path().join("auto tex.pmtiles");
    let out_s = out.to_str().unwrap();
    let o = relume(&[
        "fit",
        capture.to_str().unwrap(),
        "-o",
        out_s,
        "--model",
        "auto",
        "--tile",
        "32",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let web = dir.path().join("web folder");
    let o = relume(&[
        "export",
        out_s,
        "--format",
        "relight",
        "-o",
        web.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    assert!(err.contains("type \"hsh\""), "{err}");
    let projection = printed_rmse(&err);
    let folder = WebHsh::read(&web);
    assert_eq!((folder.width, folder.height), (64, 64));
    // lights over the hemisphere above 20° (OpenLIME clamps below 8.6°)
    let lights = [
        (0.0, 0.0),
        (0.3, 0.2),
        (-0.3, 0.2),
        (0.5, -0.5),
        (-0.6, -0.4),
        (0.0, 0.85),
        (0.9, 0.1),
    ];
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, y) in lights {
        let l = LightDir::new(x, y, (1.0f64 - x * x - y * y).sqrt()).unwrap();
        let png = dir.path().join("relit.png");
        let arg = format!("{x},{y},{}", l.z);
        let o = relume(&["relight", out_s, "--light", &arg, "-o", png.to_str().unwrap()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let relit = image::open(&png).unwrap().into_rgb8().into_raw();
        let shown = folder.relight(&l);
        let e: f64 = relit
            .iter()
            .zip(&shown)
            .map(|(&a, b)| (f64::from(a) - b).powi(2))
            .sum();
        eprintln!(
            "light {arg}: RMSE {:.2} (8-bit units)",
            (e / shown.len() as f64).sqrt()
        );
        sum += e;
        n += shown.len();
    }
    let rmse = (sum / n as f64).sqrt();
    eprintln!("web hsh vs the archive: RMSE {rmse:.2}; the projection alone {projection:.2}");
    // HSH of order 3 cannot hold slippery's sharp coloured highlights (its
    // best fit is what the projection measures: 6.00 here; relight-cli's own
    // HSH-27 fit of the scene at 1024² has held-out RMSE 6.10); what a
    // viewer shows adds the 8-bit planes and JPEG q95 of YCbCr planes to it,
    // and the clamp to [0, 1] removes some (measured 5.43 over these lights,
    // the planes decoded by libjpeg)
    assert!(projection > 0.0 && projection < 8.0, "{err}");
    assert!(
        rmse <= projection + 1.5,
        "RMSE {rmse} against the projection's {projection}"
    );

    // the Deep Zoom layout: 9 descriptors, each stored tile as its Deep Zoom
    // tile; its top level's cores are the image layout's planes (up to the
    // one material shared with the coarser levels and JPEG)
    let dz = dir.path().join("deepzoom");
    let o = relume(&[
        "export",
        out_s,
        "--format",
        "relight",
        "--layout",
        "deepzoom",
        "-o",
        dz.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dz.join("info.json")).unwrap()).unwrap();
    assert_eq!(info["type"], "hsh");
    for j in 0..9 {
        let dzi = std::fs::read_to_string(dz.join(format!("plane_{j}.dzi"))).unwrap();
        // ladder tiles have no border (docs/FORMAT.md §9.1): overlap 0
        assert!(
            dzi.contains("TileSize=\"32\"") && dzi.contains("Overlap=\"0\""),
            "{dzi}"
        );
        // levels 0 (1×1) … 6 (64×64): a 64² image in tiles of 32
        for level in 0..=6 {
            assert!(
                dz.join(format!("plane_{j}_files/{level}/0_0.jpg")).exists(),
                "plane {j} level {level}"
            );
        }
        let tile = image::open(dz.join(format!("plane_{j}_files/6/1_1.jpg"))).unwrap();
        assert_eq!((tile.width(), tile.height()), (32, 32));
    }
    let scale: Vec<f64> = info["materials"][0]["scale"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let bias: Vec<f64> = info["materials"][0]["bias"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let tile = image::open(dz.join("plane_2_files/6/1_0.jpg"))
        .unwrap()
        .into_rgb8();
    let (mut worst, mut sq, mut count) = (0f64, 0f64, 0usize);
    for y in 0..32u32 {
        for x in 0..32u32 {
            let q = tile.get_pixel(x, y).0;
            let t = (y * 64 + 32 + x) as usize;
            for (c, &code) in q.iter().enumerate() {
                let p = 6 + c;
                let a = (f64::from(code) / 255.0 - bias[p]) * scale[p];
                let b = (f64::from(folder.planes[2][t * 3 + c]) / 255.0 - folder.bias[p]) * folder.scale[p];
                // in codes of the coarser of the two quantisations
                let d = 255.0 * (a - b).abs() / folder.scale[p].max(scale[p]);
                worst = worst.max(d);
                sq += d * d;
                count += 1;
            }
        }
    }
    let rms = (sq / count as f64).sqrt();
    eprintln!("Deep Zoom top level against the image layout: RMS {rms:.2}, max {worst:.1} codes");
    // two JPEG q95 encodings of one plane under two materials (measured RMS 1.84, max 10.5)
    assert!(rms <= 2.0 && worst <= 12.0, "RMS {rms}, max {worst} codes");

    // type "hsh" is for ladder textures: a biquadratic one is refused by name
    let ptm = dir.path().join("ptm.pmtiles");
    let o = relume(&["fit", capture.to_str().unwrap(), "-o", ptm.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let src = std::fs::File::open(&ptm).unwrap();
    let index = archive::open(&src).unwrap();
    let err = relume::interchange::relight_hsh::encode(&index, &src, 0, 95)
        .err()
        .unwrap();
    assert!(
        matches!(err, relume::interchange::relight_web::RelightWebError::NotLadder),
        "{err}"
    );

    // a ladder fitted in linear light is refused by name, nothing written
    let o = relume(&[
        "fit",
        capture.to_str().unwrap(),
        "-o",
        out_s,
        "--model",
        "rgb",
        "--linear",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let refused = dir.path().join("linear");
    let o = relume(&[
        "export",
        out_s,
        "--format",
        "relight",
        "-o",
        refused.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("linear light"));
    assert!(!refused.exists());
}

/// A `type: "hsh"` folder imports as it is with `--model rgb`: a ladder
/// archive of rung 4 in HSH order 3 that relights as the folder's viewers
/// show it (within 16-bit planes' rounding), from either layout; `--model
/// ptm` stores its rung-1 fall-back and prints what that costs; a broken
/// folder is refused by name with nothing written.
#[test]
fn relight_hsh_folders_import_as_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let capture = slippery_capture(dir.path());
    let tex = dir.path().join("auto.pmtiles");
    let o = relume(&[
        "fit",
        capture.to_str().unwrap(),
        "-o",
        tex.to_str().unwrap(),
        "--model",
        "auto",
        "--tile",
        "32",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let web = dir.path().join("web hsh");
    let dz = dir.path().join("web hsh dz");
    for (folder, layout) in [(&web, "image"), (&dz, "deepzoom")] {
        let o = relume(&[
            "export",
            tex.to_str().unwrap(),
            "--format",
            "relight",
            "--layout",
            layout,
            "-o",
            folder.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let import = |src: &std::path::Path, out: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "import",
            src.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--tile",
            "16",
        ];
        args.extend_from_slice(extra);
        relume(&args)
    };
    let kept = dir.path().join("kept.pmtiles");
    let o = import(&web, &kept, &["--model", "rgb", "--lossless", "--bits", "16"]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("kept relight:hsh/rgb as it is (rung 4, basis hsh9)"),
        "{err}"
    );
    let src = std::fs::File::open(&kept).unwrap();
    let index = archive::open(&src).unwrap();
    let m = &index.manifest;
    assert_eq!((m.version, m.width, m.height, m.tile_size), (3, 64, 64, 16));
    assert_eq!(m.imported_from.as_deref(), Some("relight:hsh/rgb"));
    let model = m.model.as_ref().unwrap();
    assert_eq!(
        (model.basis.as_str(), model.levels[0].rgb, model.levels[0].total()),
        ("hsh9", 16, 16)
    );
    let folder = WebHsh::read(&web);
    let plan =
        relume::relit::plan(m, None, relume::relit::SizeRequest::Level(0), &Default::default()).unwrap();
    let lights = [(0.0, 0.0), (0.3, 0.2), (-0.5, 0.4), (0.6, -0.6), (0.0, -0.9)];
    let relit_at = |index: &archive::ArchiveIndex, src: &std::fs::File, l: &LightDir| -> Vec<f64> {
        let plan = relume::relit::plan(
            &index.manifest,
            None,
            relume::relit::SizeRequest::Level(0),
            &Default::default(),
        )
        .unwrap();
        let img = relume::relit::render(index, src, &plan, l, 1.0).unwrap();
        img.rgb
            .iter()
            .map(|&v| 255.0 * f64::from(v).clamp(0.0, 1.0))
            .collect()
    };
    let _ = plan;
    let mut worst = 0f64;
    for (x, y) in lights {
        let l = LightDir::new(x, y, (1.0f64 - x * x - y * y).sqrt()).unwrap();
        let shown = folder.relight(&l);
        let relit = relit_at(&index, &src, &l);
        worst = relit
            .iter()
            .zip(&shown)
            .fold(worst, |w, (a, b)| w.max((a - b).abs()));
    }
    eprintln!("imported hsh folder vs the folder as a viewer shows it: max |diff| {worst:.4} (8-bit units)");
    assert!(worst < 0.05, "max |diff| {worst}");

    // the Deep Zoom layout: the same function under another material and JPEG
    let kept_dz = dir.path().join("kept dz.pmtiles");
    let o = import(&dz, &kept_dz, &["--model", "rgb", "--lossless", "--bits", "16"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let src_dz = std::fs::File::open(&kept_dz).unwrap();
    let index_dz = archive::open(&src_dz).unwrap();
    let (mut sq, mut n) = (0f64, 0usize);
    for (x, y) in lights {
        let l = LightDir::new(x, y, (1.0f64 - x * x - y * y).sqrt()).unwrap();
        let (a, b) = (relit_at(&index, &src, &l), relit_at(&index_dz, &src_dz, &l));
        sq += a.iter().zip(&b).map(|(p, q)| (p - q).powi(2)).sum::<f64>();
        n += a.len();
    }
    let rmse = (sq / n as f64).sqrt();
    eprintln!("Deep Zoom import vs image-layout import: RMSE {rmse:.2} (8-bit units)");
    assert!(rmse < 3.0, "RMSE {rmse}");

    // --model ptm (the default): the paper's model, its cost printed and kept
    let ptm = dir.path().join("ptm.pmtiles");
    let o = import(&web, &ptm, &[]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    let rmse = printed_rmse_after(&err, "RMSE ");
    let index_ptm = archive::open(&std::fs::File::open(&ptm).unwrap()).unwrap();
    assert!(!index_ptm.manifest.is_ladder());
    assert_eq!(
        index_ptm.manifest.imported_from.as_deref(),
        Some("relight:hsh/rgb")
    );
    assert!(
        (index_ptm.manifest.import_rmse.unwrap() - rmse).abs() < 1e-3,
        "{err}"
    );
    assert!(rmse > 0.0 && rmse < 20.0, "{err}");

    // broken folders: named, nothing written
    let broken = dir.path().join("broken");
    std::fs::create_dir(&broken).unwrap();
    for e in std::fs::read_dir(&web).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), broken.join(e.file_name())).unwrap();
    }
    std::fs::remove_file(broken.join("plane_5.jpg")).unwrap();
    let out = dir.path().join("none.pmtiles");
    let o = import(&broken, &out, &["--model", "rgb"]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success() && err.contains("plane_5.jpg"), "{err}");
    assert!(!out.exists());
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(web.join("info.json")).unwrap()).unwrap();
    info["nplanes"] = 26.into();
    std::fs::write(broken.join("info.json"), serde_json::to_vec(&info).unwrap()).unwrap();
    let o = import(&broken, &out, &["--model", "rgb"]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(
        !o.status.success() && err.contains("26 planes") && err.contains("info.json"),
        "{err}"
    );
    assert!(!out.exists());
}
