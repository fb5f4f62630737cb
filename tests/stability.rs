//! Numerical stability under odd light sets and odd pixel data (issue 6).
//!
//! Property tests (proptest, modest case counts so the file runs in seconds):
//! - light sets: random, one elevation ring, all near the zenith, a half-plane,
//!   near-duplicates, fewer than 6, 1000 lights, below-horizon and non-unit
//!   vectors;
//! - pixel data: all 0, all saturated, noise, HDR floats 1e-6..1e6;
//! - the stored archive and the served (relit) values are finite; coefficients
//!   are bounded by the data (|k|₂ ≤ |y|₂ / σ_min, the norm of the pseudo-inverse);
//! - rank-deficient systems give the minimum-norm least-squares solution of the
//!   supported terms (normal equations hold, no component along a dropped
//!   direction) and the report names the dropped terms;
//! - the f32 fit agrees with an f64 reference within the bound stated in
//!   `src/model/fit/mod.rs` (module docs, "Accuracy"): per coefficient
//!   |k₃₂ − k₆₄| ≤ 8·(N + 6)·ε₃₂·|y|₂ / σ_min, ε₃₂ = 2⁻²⁴ — that is, the f32
//!   round-off of the data, amplified by the condition number κ = σ_max/σ_min;
//! - quantisation: constant planes, huge ranges, denormals: finite scale and
//!   bias, round trip within half a step (plus the stated f32 allowance), and
//!   that allowance itself checked against a brute-force search of the worst
//!   error over the codes (`quantisation_bound_is_the_brute_force_worst_case`);
//! - relighting: grazing lights, lights on the horizon and below it, k = 0,
//!   codes at both ends of the range: the relit value equals an f64 evaluation
//!   of the same codes (written here from docs/FORMAT.md, not from the
//!   evaluator) within the f32 round-off of the terms.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use relume::archive::{self, RangeRead};
use relume::model::basis::eval_f32;
use relume::model::{
    fit_images, relight, Bits, ColorMode, Image, LightDir, LightSolver, PixelData, PlaneQuant, QuantParams,
    Region, TexelEvaluator, ValueSpace, DEFAULT_RCOND, TERMS,
};
use relume::pipeline::{quantise_pyramid, FitOptions, TextureInfo};
use relume::pyramid::{self, MipFilter};

const W: u32 = 6;
const H: u32 = 5;
const EPS32: f64 = f32::EPSILON as f64 / 2.0; // 2^-24, the unit round-off

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        max_shrink_iters: 200,
        ..ProptestConfig::default()
    }
}

fn dir(v: (f64, f64, f64)) -> LightDir {
    LightDir::new(v.0, v.1, v.2).unwrap()
}

fn az_el(az: f64, el: f64) -> LightDir {
    LightDir::from_azimuth_elevation(az, el).unwrap()
}

/// One texel relit in f64 from its codes, written from the format's definition
/// (not from the evaluator): k_j = (q_j − bias_j)·scale_j, f = Σ k_j·b_j with
/// b = [lu², lv², lu·lv, lu, lv, 1], C = k·(c / (2^bits − 1))·f, negative (and
/// NaN k or k ≤ 0) giving 0, at most f32::MAX. Returns the value of each
/// channel and how far an f32 evaluation may be from it: the evaluator's terms
/// are rounded to f32 and summed in f32, so it may differ by a few units of
/// f32 round-off of the sum of the terms' magnitudes (16 ε₃₂ · Σ|terms|,
/// scaled by the colour gain), plus the round-off of the product itself.
fn reference_texel(
    params: &QuantParams,
    l: &LightDir,
    k: f32,
    color: &[u16],
    coef: &[u16],
) -> [(f64, f64); 3] {
    let (lu, lv) = (l.x, l.y);
    let b = [lu * lu, lv * lv, lu * lv, lu, lv, 1.0];
    let (mut f, mut magnitude) = (0f64, 0f64);
    for j in 0..TERMS {
        let (s, bias) = (params.coef[j].scale as f64, params.coef[j].bias as f64);
        f += (coef[j] as f64 - bias) * s * b[j];
        magnitude += (coef[j] as f64 * s * b[j]).abs() + (bias * s * b[j]).abs();
    }
    let k = if k.is_finite() && k > 0.0 { k as f64 } else { 0.0 };
    let top = params.bits.max_code() as f64;
    std::array::from_fn(|c| {
        let gain = k * color[c] as f64 / top;
        let value = (gain * f).clamp(0.0, f32::MAX as f64);
        (value, gain * 16.0 * EPS32 * magnitude + 4.0 * EPS32 * value)
    })
}

/// Asserts that the evaluator's relit texel is the f64 reference's within its
/// round-off allowance.
fn assert_relit_matches_reference(
    got: &[f32],
    params: &QuantParams,
    l: &LightDir,
    k: f32,
    color: &[u16],
    coef: &[u16],
) -> Result<(), String> {
    for (c, (want, allowed)) in reference_texel(params, l, k, color, coef).into_iter().enumerate() {
        let d = (got[c] as f64 - want).abs();
        if d.is_nan() || d > allowed {
            return Err(format!(
                "channel {c}: got {}, f64 reference {want:e}, diff {d:e} > {allowed:e} \
                 (light {l:?}, k {k}, colour {color:?}, codes {coef:?}, {params:?})",
                got[c]
            ));
        }
    }
    Ok(())
}

/// A light set of one of the shapes the issue lists, from a seed.
#[derive(Clone, Debug)]
enum Shape {
    Random(Vec<(f64, f64)>),
    Ring(usize, f64),
    NearZenith(Vec<(f64, f64)>, f64),
    HalfPlane(Vec<(f64, f64)>),
    NearDuplicates(Vec<(f64, f64)>, f64),
    Few(Vec<(f64, f64)>),
    BelowHorizon(Vec<(f64, f64, f64)>),
}

impl Shape {
    fn lights(&self) -> Vec<LightDir> {
        match self {
            Shape::Random(v) => v.iter().map(|&(a, e)| az_el(a, e)).collect(),
            Shape::Ring(n, el) => (0..*n)
                .map(|i| az_el(360.0 * i as f64 / *n as f64, *el))
                .collect(),
            Shape::NearZenith(v, spread) => v
                .iter()
                .map(|&(a, e)| az_el(a, 90.0 - spread * e / 90.0))
                .collect(),
            Shape::HalfPlane(v) => v.iter().map(|&(a, e)| az_el(a / 2.0, e)).collect(),
            Shape::NearDuplicates(v, jitter) => {
                // every light twice, the copy moved by `jitter` degrees
                v.iter()
                    .flat_map(|&(a, e)| [az_el(a, e), az_el(a + jitter, (e + jitter).min(90.0))])
                    .collect()
            }
            Shape::Few(v) => v.iter().map(|&(a, e)| az_el(a, e)).collect(),
            // any non-zero vector, also below the horizon and far from unit length
            Shape::BelowHorizon(v) => v.iter().map(|&p| dir(p)).collect(),
        }
    }
}

fn angles(n: std::ops::Range<usize>) -> impl Strategy<Value = Vec<(f64, f64)>> {
    prop::collection::vec((0.0f64..360.0, 5.0f64..90.0), n)
}

fn shape() -> impl Strategy<Value = Shape> {
    prop_oneof![
        angles(6..40).prop_map(Shape::Random),
        (3usize..24, 5.0f64..85.0).prop_map(|(n, e)| Shape::Ring(n, e)),
        (angles(6..30), prop_oneof![Just(0.0), 1e-3f64..2.0]).prop_map(|(v, s)| Shape::NearZenith(v, s)),
        angles(6..30).prop_map(Shape::HalfPlane),
        (angles(3..15), prop_oneof![Just(0.0), 1e-6f64..1e-2]).prop_map(|(v, j)| Shape::NearDuplicates(v, j)),
        angles(1..6).prop_map(Shape::Few),
        prop::collection::vec(
            (
                prop_oneof![-1e6f64..1e6, -1e-3f64..1e-3],
                prop_oneof![-1e6f64..1e6, -1e-3f64..1e-3],
                prop_oneof![-1e6f64..1e6, -1e-3f64..1e-3],
            )
                .prop_filter("non-zero", |&(x, y, z)| x.abs() + y.abs() + z.abs() > 1e-6),
            6..20
        )
        .prop_map(Shape::BelowHorizon),
    ]
}

/// Pixel data of one kind, as grey f32 images (so the f64 reference is a plain
/// least-squares solve per texel) and in [0, 1] or HDR ranges.
#[derive(Clone, Copy, Debug)]
enum Pixels {
    Zero,
    Saturated,
    Noise,
    Hdr,
}

fn pixels() -> impl Strategy<Value = Pixels> {
    prop_oneof![
        Just(Pixels::Zero),
        Just(Pixels::Saturated),
        Just(Pixels::Noise),
        Just(Pixels::Hdr)
    ]
}

/// Grey float images of W×H, one per light.
fn images(kind: Pixels, lights: &[LightDir], seed: u64) -> Vec<Image> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let texels = (W * H) as usize;
    // HDR: each texel its own magnitude between 1e-6 and 1e6 and a smooth
    // biquadratic shape with 20% noise, so the fit has something to fit.
    let mags: Vec<f64> = (0..texels)
        .map(|_| 10f64.powf(rng.gen_range(-6.0..6.0)))
        .collect();
    let shapes: Vec<[f64; TERMS]> = (0..texels)
        .map(|_| std::array::from_fn(|j| if j == 5 { 1.0 } else { rng.gen_range(-0.3..0.3) }))
        .collect();
    lights
        .iter()
        .map(|l| {
            let b = l.basis();
            let data: Vec<f32> = (0..texels)
                .map(|t| match kind {
                    Pixels::Zero => 0.0,
                    Pixels::Saturated => 1.0,
                    Pixels::Noise => rng.gen_range(0.0f32..=1.0),
                    Pixels::Hdr => {
                        let f: f64 = shapes[t].iter().zip(&b).map(|(k, b)| k * b).sum();
                        (mags[t] * f.max(0.0) * rng.gen_range(0.8..1.2)) as f32
                    }
                })
                .collect();
            Image {
                width: W,
                height: H,
                channels: 1,
                data: PixelData::F32(data),
            }
        })
        .collect()
}

fn grey(img: &Image) -> &[f32] {
    match &img.data {
        PixelData::F32(d) => d,
        _ => unreachable!(),
    }
}

/// Fits, builds the pyramid, writes the archive, reads it back and relights it:
/// asserts every stored and served value is finite. Returns the float fit.
fn fit_store_serve(lights: &[LightDir], imgs: &[Image]) -> relume::model::FitResult {
    let fit = fit_images(
        lights,
        imgs,
        None,
        ColorMode::Fit,
        ValueSpace::Linear,
        DEFAULT_RCOND,
    )
    .unwrap();
    assert!(
        fit.maps.coef.iter().all(|v| v.is_finite()),
        "non-finite coefficient"
    );
    assert!(fit.maps.color.iter().all(|v| v.is_finite()), "non-finite colour");
    assert!(fit.residual.iter().all(|v| v.is_finite()), "non-finite residual");
    let r = &fit.report;
    assert!(r.training_rmse.is_finite(), "{r:?}");
    assert!(r.training_rmse_per_light.iter().all(|v| v.is_finite()), "{r:?}");
    assert!(r.conditioning.condition_number.is_finite(), "{r:?}");

    let opts = FitOptions {
        tile_size: 4,
        ..FitOptions::default()
    };
    let pyr = pyramid::build_from(fit.maps.clone(), fit.residual.clone(), MipFilter::Refactor);
    let fitted = quantise_pyramid(
        pyr,
        &opts,
        TextureInfo {
            title: None,
            lights: lights.to_vec(),
            value_space: ValueSpace::Linear,
            report: Some(fit.report.clone()),
            imported_from: None,
        },
    )
    .unwrap();
    let mut bytes = Vec::new();
    relume::pipeline::write_texture(&fitted, &opts, &mut bytes).unwrap();
    let index = archive::open(&bytes as &dyn RangeRead).unwrap();
    let q = index.quant_params();
    for p in q.coef {
        assert!(
            p.scale.is_finite() && p.bias.is_finite() && p.scale > 0.0,
            "{p:?}"
        );
    }
    let levels = index.header().zoom_range();
    let _ = levels;
    let level0 = archive::read_level(&index, &bytes as &dyn RangeRead, 0).unwrap();
    for p in level0.params.coef {
        assert!(p.scale.is_finite() && p.bias.is_finite());
    }
    // Stored values decode to finite coefficients.
    let back = level0.dequantise();
    assert!(back.coef.iter().all(|v| v.is_finite()));
    // Served: grazing, horizon, below, zenith, and k = 0.
    for (l, k) in [
        (az_el(10.0, 0.0), 1.0f32),
        (az_el(200.0, 0.5), 1.0),
        (az_el(123.0, -30.0), 1.0),
        (az_el(0.0, 90.0), 4.0),
        (az_el(45.0, 45.0), 0.0),
    ] {
        let relit = relight(&level0, Region::full(W, H), &l, k).unwrap();
        for t in 0..(W * H) as usize {
            assert_relit_matches_reference(
                &relit.rgb[t * 3..t * 3 + 3],
                &level0.params,
                &l,
                k,
                &level0.color[t * 3..t * 3 + 3],
                &level0.coef[t * TERMS..t * TERMS + TERMS],
            )
            .unwrap_or_else(|e| panic!("texel {t}: {e}"));
        }
        if k == 0.0 {
            assert!(relit.rgb.iter().all(|&v| v == 0.0));
        }
    }
    fit
}

/// The per-texel f64 reference: the solver's pseudo-inverse applied in f64,
/// checked independently of any SVD to be the minimum-norm least-squares
/// solution: the normal equations Aᵀ(Ak − y) = 0 hold and k has no component
/// along a dropped direction.
fn reference(lights: &[LightDir], ys: &[f64]) -> DVector<f64> {
    let solver = LightSolver::new(lights, DEFAULT_RCOND).unwrap();
    let y = DVector::from_column_slice(ys);
    let k = solver.pinv() * &y;
    let a = DMatrix::from_fn(lights.len(), TERMS, |i, j| lights[i].basis()[j]);
    let c = solver.conditioning();
    let scale = y.norm() / c.singular_values[c.rank - 1];
    // A dropped σ that is tiny but not zero (near-duplicate lights) leaves
    // σ_dropped · |uᵀy| in the normal equations of the untruncated A.
    let dropped_sigma = c.dropped.iter().map(|d| d.singular_value).fold(0.0, f64::max);
    let normal = a.transpose() * (&a * &k - &y);
    assert!(
        normal.amax()
            <= 1e-9 * scale * c.singular_values[0].powi(2) + dropped_sigma * y.norm() * 1.01 + 1e-300,
        "normal equations: {normal} (κ {})",
        c.condition_number
    );
    for d in &c.dropped {
        let along: f64 = d.direction.iter().zip(k.iter()).map(|(a, b)| a * b).sum();
        assert!(
            along.abs() <= 1e-9 * scale + 1e-300,
            "{along:e} along {:?}",
            d.terms
        );
    }
    k
}

proptest! {
    #![proptest_config(config(256))]

    /// No NaN/Inf anywhere, coefficients bounded by the data, the f32 fit within
    /// the stated bound of the f64 reference, and rank deficiency reported.
    #[test]
    fn odd_light_sets_and_pixels_stay_finite_and_accurate(
        shape in shape(),
        kind in pixels(),
        seed in any::<u64>(),
    ) {
        let lights = shape.lights();
        let imgs = images(kind, &lights, seed);
        let fit = fit_store_serve(&lights, &imgs);
        let solver = LightSolver::new(&lights, DEFAULT_RCOND).unwrap();
        let cond = solver.conditioning();
        let n = lights.len();
        let sigma_min = cond.singular_values[cond.rank - 1];
        prop_assert!(cond.rank >= 1 && cond.rank <= n.min(TERMS));
        if cond.rank < TERMS {
            prop_assert!(!cond.dropped_terms.is_empty());
            prop_assert!(fit.report.warnings.iter().any(|w| w.contains(&cond.dropped_terms.join(", "))));
        } else {
            prop_assert!(cond.dropped_terms.is_empty());
        }
        for t in 0..(W * H) as usize {
            let ys: Vec<f64> = imgs.iter().map(|im| grey(im)[t] as f64).collect();
            let ynorm = ys.iter().map(|y| y * y).sum::<f64>().sqrt();
            let k64 = reference(&lights, &ys);
            // grey input: base is (1,1,1), so the coefficients are f itself
            let base = &fit.maps.color[t * 3..t * 3 + 3];
            let k32 = &fit.maps.coef[t * TERMS..t * TERMS + TERMS];
            let kn = k32.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt();
            // bounded by the data: |k| ≤ |P| |y| = |y| / σ_min (small slack for f32)
            prop_assert!(kn <= ynorm / sigma_min * (1.0 + 1e-3) + 1e-30, "|k| {kn} vs {}", ynorm / sigma_min);
            if ynorm == 0.0 {
                prop_assert!(k32.iter().all(|&v| v == 0.0));
                continue;
            }
            for c in 0..3 {
                prop_assert!((base[c] - 1.0).abs() < 1e-5, "base {base:?}");
            }
            let bound = 8.0 * (n + TERMS) as f64 * EPS32 * ynorm / sigma_min;
            for j in 0..TERMS {
                let d = (k32[j] as f64 - k64[j]).abs();
                prop_assert!(d <= bound, "texel {t} k{j}: {} vs {} (diff {d:e}, bound {bound:e}, κ {:e})",
                    k32[j], k64[j], cond.condition_number);
            }
        }
    }

    /// Rank deficiency: the solution is the minimum-norm one (no component along
    /// a dropped direction, normal equations satisfied on the supported terms).
    #[test]
    fn rank_deficient_sets_give_the_minimum_norm_solution(
        shape in prop_oneof![
            (3usize..24, 5.0f64..85.0).prop_map(|(n, e)| Shape::Ring(n, e)),
            angles(1..6).prop_map(Shape::Few),
            (angles(6..20), Just(0.0)).prop_map(|(v, s)| Shape::NearZenith(v, s)),
        ],
        seed in any::<u64>(),
    ) {
        let lights = shape.lights();
        let imgs = images(Pixels::Noise, &lights, seed);
        let fit = fit_store_serve(&lights, &imgs);
        let solver = LightSolver::new(&lights, DEFAULT_RCOND).unwrap();
        let cond = solver.conditioning();
        prop_assert!(cond.rank < TERMS, "{shape:?} should be rank-deficient: {cond:?}");
        let a = DMatrix::from_fn(lights.len(), TERMS, |i, j| lights[i].basis()[j]);
        for t in 0..(W * H) as usize {
            let y = DVector::from_iterator(lights.len(), imgs.iter().map(|im| grey(im)[t] as f64));
            let k = DVector::from_iterator(TERMS, fit.maps.coef[t * TERMS..t * TERMS + TERMS].iter().map(|&v| v as f64));
            let scale = y.norm() / cond.singular_values[cond.rank - 1] + 1e-12;
            for d in &cond.dropped {
                let along: f64 = d.direction.iter().zip(k.iter()).map(|(a, b)| a * b).sum();
                prop_assert!(along.abs() <= 1e-4 * scale, "component {along:e} along {:?}", d.terms);
            }
            // Aᵀ(Ak − y) = 0: least squares over the supported terms
            let normal = a.transpose() * (&a * &k - &y);
            prop_assert!(normal.amax() <= 1e-4 * scale * cond.singular_values[0].powi(2), "{normal}");
        }
        // the report names exactly the terms the dropped directions involve
        if let Shape::NearZenith(_, _) = shape {
            prop_assert_eq!(&cond.dropped_terms, &["lu²", "lv²", "lu·lv", "lu", "lv"].map(String::from).to_vec());
        }
        // One ring: lu² + lv² − cos²(elevation)·1 is invisible. The report names
        // the terms weighing more than 0.1 in that unit direction, so "1" only
        // while cos² of the elevation is large enough (not for rings near the zenith).
        if let Shape::Ring(n, el) = shape {
            if n >= 5 {
                let c2 = el.to_radians().cos().powi(2);
                let w1 = c2 / (2.0 + c2 * c2).sqrt();
                let mut want = vec!["lu²".to_string(), "lv²".to_string()];
                if w1 > 0.1 + 1e-6 {
                    want.push("1".into());
                }
                if (w1 - 0.1).abs() > 1e-6 {
                    prop_assert_eq!(&cond.dropped_terms, &want);
                }
            }
        }
    }

    /// Any finite range quantises with finite parameters and round-trips every
    /// value of the range within half a step plus the f32 allowance stated in
    /// `src/model/quantise.rs`.
    #[test]
    fn quantisation_of_any_range_round_trips(
        a in prop_oneof![any::<f32>(), -1e-38f32..1e-38, -10.0f32..10.0, -1e30f32..1e30],
        b in prop_oneof![any::<f32>(), -1e-38f32..1e-38, -10.0f32..10.0, -1e30f32..1e30],
        t in 0.0f64..=1.0,
        bits in prop_oneof![Just(Bits::B8), Just(Bits::B16)],
    ) {
        prop_assume!(a.is_finite() && b.is_finite());
        let (lo, hi) = (a.min(b), a.max(b));
        let q = PlaneQuant::for_range(lo, hi, bits);
        prop_assert!(q.scale.is_finite() && q.scale > 0.0 && q.bias.is_finite(), "{q:?}");
        for v in [lo, hi, (lo as f64 + t * (hi as f64 - lo as f64)) as f32] {
            prop_assert!(v.is_finite());
            let back = q.decode(q.encode(v, bits));
            prop_assert!(back.is_finite());
            let err = (back as f64 - v as f64).abs();
            let allowed = q.round_trip_bound(v);
            prop_assert!(err <= allowed as f64, "{lo}..{hi} {bits:?} {v}: back {back}, err {err:e} > {allowed:e} ({q:?})");
        }
        prop_assert!(q.decode(0).is_finite() && q.decode(bits.max_code() as u16).is_finite());
    }

    /// Relighting with any finite quantisation, any codes (also the extremes),
    /// any light (grazing, on and below the horizon) and any k gives the f64
    /// reference's value within the f32 round-off of the terms; k = 0, k < 0
    /// and NaN k give black.
    #[test]
    fn relighting_matches_an_f64_reference_at_any_codes(
        scales in prop::array::uniform6(prop_oneof![
            (-30.0f64..30.0).prop_map(|e| 10f64.powf(e) as f32),
            Just(f32::MIN_POSITIVE),
            Just(1.0 / 255.0),
        ]),
        biases in prop::array::uniform6(prop_oneof![-1e30f32..1e30, -1e5f32..1e5, Just(0.0f32), Just(65535.0)]),
        codes in prop::array::uniform6(prop_oneof![Just(0u16), Just(255), Just(65535), any::<u16>()]),
        color in prop::array::uniform3(prop_oneof![Just(0u16), Just(65535), any::<u16>()]),
        light in prop_oneof![
            (0.0f64..360.0, -90.0f64..=90.0).prop_map(|(a, e)| az_el(a, e)),
            (0.0f64..360.0).prop_map(|a| az_el(a, 0.0)),
            (0.0f64..360.0, 0.0f64..1e-6).prop_map(|(a, e)| az_el(a, e)),
        ],
        k in prop_oneof![Just(0.0f32), 0.0f32..100.0, Just(1.0f32), Just(f32::MAX), Just(f32::NAN), Just(-1.0f32)],
        bits in prop_oneof![Just(Bits::B8), Just(Bits::B16)],
    ) {
        let params = QuantParams {
            bits,
            coef: std::array::from_fn(|j| PlaneQuant { scale: scales[j], bias: biases[j] }),
        };
        let top = bits.max_code() as u16;
        let coef = codes.map(|c| c.min(top));
        let color = color.map(|c| c.min(top));
        let e = TexelEvaluator::new(&params, &light, k);
        let rgb = e.texel(&color, &coef);
        if let Err(msg) = assert_relit_matches_reference(&rgb, &params, &light, k, &color, &coef) {
            prop_assert!(false, "{}", msg);
        }
        if k.is_nan() || k <= 0.0 {
            prop_assert_eq!(rgb, [0.0; 3]);
        }
    }
}

/// A quantisation whose −β·s is beyond f32 (docs/FORMAT.md §7.6): W0 alone
/// would round to infinity, yet the relit value is a finite 5.2e37; the
/// evaluator's power-of-two rescaling gives it within round-off (this case
/// once failed the property test above with f32::MAX).
#[test]
fn weights_beyond_the_f32_range_relight_as_the_f64_reference() {
    let scales = [1.0, 1.18e-38, 1.3e10, 1.0, 1.0, 1.0];
    let biases = [0.0, 0.0, 2.81e29, 0.0, 0.0, 0.0];
    let params = QuantParams {
        bits: Bits::B8,
        coef: std::array::from_fn(|j| PlaneQuant {
            scale: scales[j],
            bias: biases[j],
        }),
    };
    let light = LightDir::new(-0.952, 0.306, 0.0).unwrap();
    let (color, coef) = ([0u16, 0, 1], [0u16; TERMS]);
    let rgb = TexelEvaluator::new(&params, &light, 12.4).texel(&color, &coef);
    assert_relit_matches_reference(&rgb, &params, &light, 12.4, &color, &coef).unwrap();
    assert!(rgb[2] > 1e37 && rgb[2] < 1e38, "{rgb:?}");
    // The per-tile evaluator shares the weights.
    let unit = PlaneQuant {
        scale: 1.0 / 255.0,
        bias: 0.0,
    };
    let tile = TexelEvaluator::for_tile(&[unit; 3], &params.coef, &light, 12.4);
    let per_tile = tile.texel(&color, &coef);
    assert!(
        (per_tile[2] as f64 / rgb[2] as f64 - 1.0).abs() < 1e-5,
        "{per_tile:?} vs {rgb:?}"
    );
}

/// Extreme codes of a texture quantised from ordinary coefficients: every
/// corner of the code cube (each plane at 0 or at the top code), under lights
/// at the zenith, grazing and below the horizon, against the f64 reference;
/// here the allowance is small, so a wrong term, sign or rounding shows.
#[test]
fn extreme_codes_relight_as_the_f64_reference() {
    for bits in [Bits::B8, Bits::B16] {
        let coefs = [-0.7f32, -0.4, 0.3, 0.5, -0.2, 0.6, 0.2, 0.1, -0.3, -0.5, 0.4, 1.2];
        let params = QuantParams::fit([coefs.as_slice()], bits);
        let top = bits.max_code() as u16;
        for corner in 0..64u32 {
            let coef: [u16; TERMS] = std::array::from_fn(|j| if corner >> j & 1 == 1 { top } else { 0 });
            for l in [
                az_el(0.0, 90.0),
                az_el(37.0, 0.0),
                az_el(200.0, -40.0),
                az_el(315.0, 12.0),
            ] {
                for k in [1.0f32, 2.5] {
                    let color = [top, top / 2, 1];
                    let rgb = TexelEvaluator::new(&params, &l, k).texel(&color, &coef);
                    assert_relit_matches_reference(&rgb, &params, &l, k, &color, &coef).unwrap();
                    let [(r, allowed), ..] = reference_texel(&params, &l, k, &color, &coef);
                    assert!(
                        allowed <= 1e-5 * (1.0 + r),
                        "allowance {allowed:e} too loose to test anything"
                    );
                }
            }
        }
    }
}

/// 1000 lights on the hemisphere: full rank, well conditioned, every value
/// finite, and the f32 fit within the bound of the f64 reference.
#[test]
fn a_thousand_lights() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1000);
    let lights: Vec<LightDir> = (0..1000)
        .map(|_| az_el(rng.gen_range(0.0..360.0), rng.gen_range(5.0..90.0)))
        .collect();
    for kind in [Pixels::Zero, Pixels::Saturated, Pixels::Noise, Pixels::Hdr] {
        let imgs = images(kind, &lights, 7);
        let fit = fit_store_serve(&lights, &imgs);
        let solver = LightSolver::new(&lights, DEFAULT_RCOND).unwrap();
        let c = solver.conditioning();
        assert_eq!(c.rank, 6);
        assert!(c.condition_number < 100.0, "{}", c.condition_number);
        let sigma_min = c.singular_values[5];
        for t in 0..(W * H) as usize {
            let ys: Vec<f64> = imgs.iter().map(|im| grey(im)[t] as f64).collect();
            let ynorm = ys.iter().map(|y| y * y).sum::<f64>().sqrt();
            let k64 = reference(&lights, &ys);
            let bound = 8.0 * 1006.0 * EPS32 * ynorm / sigma_min;
            for j in 0..TERMS {
                let d = (fit.maps.coef[t * TERMS + j] as f64 - k64[j]).abs();
                assert!(d <= bound, "{kind:?} texel {t} k{j}: diff {d:e} > {bound:e}");
            }
        }
        if let Pixels::Saturated = kind {
            // constant 1 under every light: f = 1, exactly representable
            for t in 0..(W * H) as usize {
                let k = &fit.maps.coef[t * TERMS..t * TERMS + TERMS];
                let f = eval_f32(k, &az_el(30.0, 40.0).basis_f32());
                assert!((f - 1.0).abs() < 1e-4, "{k:?}");
            }
        }
    }
}

/// Light vectors of any finite magnitude normalise to unit length (no overflow
/// to a zero vector for huge components); zero, tiny and non-finite vectors are
/// refused. Below-horizon vectors are kept as given.
#[test]
fn light_vectors_normalise_at_any_magnitude() {
    for (x, y, z) in [
        (1e300, 0.0, 0.0),
        (1e200, 1e200, 1e200),
        (f64::MAX, f64::MAX, 0.0),
        (-1e300, 2e300, -3e300),
        (1e-7, 1e-7, -1e-7),
        (0.3, -0.4, -0.5),
    ] {
        let l = LightDir::new(x, y, z).unwrap_or_else(|e| panic!("({x}, {y}, {z}): {e}"));
        let n = (l.x * l.x + l.y * l.y + l.z * l.z).sqrt();
        assert!((n - 1.0).abs() < 1e-12, "({x}, {y}, {z}) -> {l:?}");
        assert_eq!(l.x.signum(), x.signum());
        assert_eq!(l.z.signum(), z.signum(), "below-horizon lights keep their sign");
    }
    for (x, y, z) in [
        (0.0, 0.0, 0.0),
        (f64::NAN, 0.0, 1.0),
        (f64::INFINITY, 0.0, 0.0),
        (0.0, -0.0, 0.0),
        // shorter than 1e-12: noise, not a direction (LightDir::new's rule)
        (1e-300, 0.0, 1e-300),
        (5e-324, 0.0, 0.0),
    ] {
        assert!(LightDir::new(x, y, z).is_err(), "({x}, {y}, {z})");
    }
    // the query and .lp parsers agree with LightDir::new
    assert_eq!(
        LightDir::parse("1e300,0,0").unwrap(),
        LightDir::new(1.0, 0.0, 0.0).unwrap()
    );
    let lp = relume::capture::parse_lp("1\na.png 0 1e300 1e300\n", "l.lp").unwrap();
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert!((lp[0].1.y - s).abs() < 1e-15 && (lp[0].1.z - s).abs() < 1e-15);
}

/// Quantisation of planes that are constant, huge or denormal keeps finite
/// parameters and round-trips (fixed cases beside the property above).
#[test]
fn quantisation_edge_planes() {
    for bits in [Bits::B8, Bits::B16] {
        for (lo, hi) in [
            (0.0f32, 0.0f32),
            (1e6, 1e6 + 0.125),
            (-3e38, 3e38),
            (f32::MIN, f32::MAX),
            (0.0, 1e-44),
            (-1e-40, 1e-40),
            (1e30, 1e30),
            (12345.678, 12345.679),
        ] {
            let q = PlaneQuant::for_range(lo, hi, bits);
            assert!(q.scale.is_finite() && q.bias.is_finite(), "{lo}..{hi}: {q:?}");
            for i in 0..=64 {
                let v = (lo as f64 + (hi as f64 - lo as f64) * i as f64 / 64.0) as f32;
                let back = q.decode(q.encode(v, bits));
                let err = (back as f64 - v as f64).abs();
                assert!(
                    back.is_finite() && err <= q.round_trip_bound(v) as f64,
                    "{lo}..{hi} {bits:?}: {v} -> {back} (err {err:e}, bound {:e})",
                    q.round_trip_bound(v)
                );
            }
        }
        // the fit of an all-constant set of planes
        let coefs = vec![0.25f32; 6 * 10];
        let p = QuantParams::fit([coefs.as_slice()], bits);
        assert!(p.coef.iter().all(|c| c.scale.is_finite() && c.bias.is_finite()));
        assert!(p.f_error_bound().is_finite());
    }
}

/// The round-trip allowance `PlaneQuant::round_trip_bound` checked against a
/// brute-force search: over the codes, the values hardest to quantise (the
/// midpoints between consecutive decoded values and their f32 neighbours,
/// and the ends of the range) are encoded and decoded by the real path and
/// their error measured in f64. The bound must hold at every one of them, the
/// search must reach the half step (so it met the hard cases), and where the
/// half step dominates the f32 round-off the bound must be within 5% of the
/// worst error found (a loose bound would let a wrong encoder pass).
#[test]
fn quantisation_bound_is_the_brute_force_worst_case() {
    let below = |v: f32| {
        if v > 0.0 {
            f32::from_bits(v.to_bits() - 1)
        } else {
            v - f32::MIN_POSITIVE
        }
    };
    let above = |v: f32| {
        if v >= 0.0 {
            f32::from_bits(v.to_bits() + 1)
        } else {
            f32::from_bits(v.to_bits() - 1)
        }
    };
    for bits in [Bits::B8, Bits::B16] {
        let top = bits.max_code();
        for (lo, hi) in [
            (-2.0f32, 3.0f32),
            (0.0, 1e-3),
            (-1e-30, 5e-30),
            (-3e38, 3e38),
            (100.0, 100.5),
            (-7.25, -7.0),
        ] {
            let q = PlaneQuant::for_range(lo, hi, bits);
            let decoded = |c: u32| (c as f64 - q.bias as f64) * q.scale as f64;
            let codes: Vec<u32> = (0..top)
                .filter(|&c| top <= 255 || c < 3000 || c > top - 3000 || c % 97 == 0)
                .collect();
            let mut values = vec![lo, hi];
            for &c in &codes {
                let m = ((decoded(c) + decoded(c + 1)) / 2.0) as f32;
                values.extend([below(m), m, above(m), decoded(c) as f32]);
            }
            let (mut worst, mut worst_bound, mut half_step) = (0f64, 0f64, 0f64);
            for &c in &codes {
                half_step = half_step.max((decoded(c + 1) - decoded(c)) / 2.0);
            }
            for v in values.into_iter().filter(|v| (lo..=hi).contains(v)) {
                let back = q.decode(q.encode(v, bits));
                let err = (back as f64 - v as f64).abs();
                let bound = q.round_trip_bound(v) as f64;
                assert!(
                    err <= bound,
                    "{bits:?} {lo}..{hi}: {v} -> {back}, error {err:e} > bound {bound:e} ({q:?})"
                );
                worst = worst.max(err);
                worst_bound = worst_bound.max(bound);
            }
            // Where f32 values are as coarse as the codes (e.g. 16 bits over
            // 100..100.5), every input is a code: nothing to reach.
            let widest = lo.abs().max(hi.abs());
            let ulp = (above(widest) - widest) as f64;
            let fine = ulp * 16.0 < half_step;
            assert!(
                !fine || worst >= 0.99 * half_step,
                "{bits:?} {lo}..{hi}: the search found at most {worst:e}, half a step is {half_step:e}"
            );
            // The f32 round-off of encoding and decoding (a few ε₃₂ of the
            // value and of the largest code term), relative to half a step.
            let (s, b) = (q.scale as f64, q.bias as f64);
            let roundoff = 4.0 * EPS32 * (widest as f64 + (b.abs() + 65536.0) * s) / (0.5 * s);
            if fine && roundoff < 0.04 {
                assert!(
                    worst_bound <= 1.05 * worst,
                    "{bits:?} {lo}..{hi}: bound {worst_bound:e} is loose: worst error found {worst:e}"
                );
            }
        }
    }
}

/// The f error bound `QuantParams::f_error_bound` (quantisation error of the
/// six coefficients, at most half a step each, carried to f for any unit
/// light) checked against a brute-force maximum of Σ_j (scale_j / 2)·|b_j| over
/// a dense grid of the unit disk of (lu, lv): it must not be below it, and for
/// equal scales (where the closed form is exact) it must equal it.
#[test]
fn f_error_bound_is_the_brute_force_maximum() {
    let cases: [[f32; TERMS]; 4] = [
        [1.0; TERMS],
        [0.004, 0.004, 0.004, 0.004, 0.004, 0.004],
        [3.0, 0.5, 1.0, 0.25, 2.0, 0.1],
        [0.01, 0.2, 0.05, 0.3, 0.01, 1.0],
    ];
    for scales in cases {
        let params = QuantParams {
            bits: Bits::B8,
            coef: std::array::from_fn(|j| PlaneQuant {
                scale: scales[j],
                bias: 0.0,
            }),
        };
        let n = 800;
        let mut worst = 0f64;
        for i in 0..=n {
            for j in 0..=n {
                let (lu, lv) = (2.0 * i as f64 / n as f64 - 1.0, 2.0 * j as f64 / n as f64 - 1.0);
                if lu * lu + lv * lv > 1.0 {
                    continue;
                }
                let b = [lu * lu, lv * lv, lu * lv, lu, lv, 1.0];
                let e: f64 = (0..TERMS).map(|t| scales[t] as f64 / 2.0 * b[t].abs()).sum();
                worst = worst.max(e);
            }
        }
        // the grid misses the true maximum by at most its spacing times the slope
        let grid_slack = worst * 4.0 / n as f64;
        let bound = params.f_error_bound() as f64;
        assert!(
            bound >= worst * (1.0 - 1e-6),
            "{scales:?}: bound {bound} < brute-force maximum {worst}"
        );
        if scales.iter().all(|&s| s == scales[0]) {
            assert!(
                bound <= (worst + grid_slack) * (1.0 + 1e-6),
                "{scales:?}: bound {bound} vs brute-force maximum {worst}"
            );
        }
    }
}
