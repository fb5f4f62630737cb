//! The CPU reference relighter: C_c = k · base_c · f(lu, lv), in f32.
//!
//! Every other path (tiles, the server, viewers) is checked against this one, and
//! the server uses this very code on decoded tiles, so it is written once, here.
//!
//! For a light l and the plane quantisation (scale s_j, bias β_j), f of codes q is
//!
//! ```text
//! f = Σ_j (q_j − β_j) s_j b_j(l) = w₀ + Σ_j q_j w_j,   w_j = s_j b_j,  w₀ = −Σ_j β_j s_j b_j
//! ```
//!
//! with w computed once per light in f64 and rounded to f32. Output values are in
//! the texture's value space, clamped to [0, ∞) and finite; writers clamp to the
//! range of their format (see `codec::image_out`).

use super::basis::{LightDir, TERMS};
use super::maps::{FloatMaps, QuantMaps, Region};
use super::quantise::{PlaneQuant, QuantParams};
use super::ModelError;

/// A relit RGB image (interleaved, row 0 at the top), values ≥ 0.
#[derive(Clone, Debug, PartialEq)]
pub struct RelitImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<f32>,
}

/// Per-light constants of the quantised evaluator (per light and tile for
/// tiles that carry their own quantisation, docs/FORMAT.md §7.5).
#[derive(Clone, Copy, Debug)]
pub struct TexelEvaluator {
    w: [f32; TERMS],
    w0: f32,
    /// Version 1: k / (2^bits − 1), colour code → base, times brightness.
    /// Per-tile quantisation: k itself.
    color_gain: f32,
    /// Per-tile quantisation only: each colour plane's (scale, bias), base_c =
    /// (q_c − bias) · scale.
    color_quant: Option<[PlaneQuant; 3]>,
    /// Per-tile quantisation only: the 2^e of [`weights`] (1 for every
    /// texture relume writes), applied after the colour so that k · f, with
    /// f beyond f32, never overflows where base · k · f is finite.
    tile_range: f32,
}

impl TexelEvaluator {
    pub fn new(params: &QuantParams, light: &LightDir, k: f32) -> TexelEvaluator {
        let (w, w0, range) = weights(&params.coef, light);
        TexelEvaluator {
            w,
            w0,
            color_gain: brightness(k) / params.bits.max_code() as f32 * range,
            color_quant: None,
            tile_range: 1.0,
        }
    }

    /// The evaluator of one tile that carries its own quantisation
    /// (docs/FORMAT.md §7.5): the same weights from the tile's coefficient
    /// planes (constant and absent planes as their codes-and-quantisation
    /// reading), and base_c = (q_c − bias_c) · scale_c from its colour planes.
    pub fn for_tile(
        color: &[PlaneQuant; 3],
        coef: &[PlaneQuant; TERMS],
        light: &LightDir,
        k: f32,
    ) -> TexelEvaluator {
        let (w, w0, range) = weights(coef, light);
        TexelEvaluator {
            w,
            w0,
            color_gain: brightness(k),
            color_quant: Some(*color),
            tile_range: range,
        }
    }

    /// Relit RGB of one texel from its codes.
    #[inline]
    pub fn texel(&self, color: &[u16], coef: &[u16]) -> [f32; 3] {
        if let Some(q) = &self.color_quant {
            return self.texel_per_tile(q, color, coef);
        }
        let g = self.color_gain * self.luminance(coef);
        [
            clamp_value(color[0] as f32 * g),
            clamp_value(color[1] as f32 * g),
            clamp_value(color[2] as f32 * g),
        ]
    }
}

impl TexelEvaluator {
    /// f of docs/FORMAT.md §7.2 from the coefficient codes, summed in the
    /// documented order (both colour quantisations share it).
    #[inline]
    fn luminance(&self, coef: &[u16]) -> f32 {
        let w = &self.w;
        self.w0
            + coef[0] as f32 * w[0]
            + coef[1] as f32 * w[1]
            + coef[2] as f32 * w[2]
            + coef[3] as f32 * w[3]
            + coef[4] as f32 * w[4]
            + coef[5] as f32 * w[5]
    }

    /// [`TexelEvaluator::texel`] with per-tile colour quantisation.
    #[inline]
    fn texel_per_tile(&self, q: &[PlaneQuant; 3], color: &[u16], coef: &[u16]) -> [f32; 3] {
        let g = self.color_gain * self.luminance(coef);
        let range = self.tile_range;
        std::array::from_fn(|c| clamp_value(((color[c] as f32 - q[c].bias) * q[c].scale) * g * range))
    }
}

/// w_j = f32(s_j·b_j) and W0 = f32(−Σ β_j s_j b_j), in f64 (docs/FORMAT.md §7.2),
/// and the factor 2^e (1 for every texture relume writes) the gain is to be
/// multiplied by: when f = W0 + Σ q_j w_j could leave the f32 range (a
/// manifest whose −β·s exceeds what an f32 coefficient can be, §7.6), the
/// weights are scaled by 2^−e and the gain by 2^e. Powers of two scale f32
/// values exactly, so the result is the f32 evaluation without overflow of
/// the partial sums, not `inf` where the relit value itself is finite.
fn weights(coef: &[PlaneQuant; TERMS], light: &LightDir) -> ([f32; TERMS], f32, f32) {
    let b = light.basis();
    let mut w = [0f64; TERMS];
    let mut w0 = 0f64;
    for j in 0..TERMS {
        let s = coef[j].scale as f64;
        w[j] = s * b[j];
        w0 -= coef[j].bias as f64 * s * b[j];
    }
    // A bound on |f| and on every partial sum, for codes up to 16 bits.
    let bound = w0.abs() + w.iter().map(|w| w.abs() * 65535.0).sum::<f64>();
    let e = if bound.is_finite() && bound > SUM_LIMIT {
        ((bound / SUM_LIMIT).log2().ceil() as i32).min(127)
    } else {
        0
    };
    let down = 2f64.powi(-e);
    (
        w.map(|w| (w * down) as f32),
        (w0 * down) as f32,
        2f64.powi(e) as f32,
    )
}

/// The bound on |f| above which the weights are scaled down: 2^120, so the
/// seven-term sum stays well inside f32's 2^128. (e ≤ 127 keeps 2^e finite;
/// |β·s| of f32 numbers is below 2^256, so only sums beyond 2^247 may still
/// saturate.)
const SUM_LIMIT: f64 = 1.329_227_995_784_916e36;

/// k if finite and ≥ 0, else 0.
fn brightness(k: f32) -> f32 {
    if k.is_finite() {
        k.max(0.0)
    } else {
        0.0
    }
}

/// A stored code: 8-bit planes are read as 8-bit, 16-bit as 16-bit.
pub trait Code: Copy + Send + Sync + 'static {
    fn value(self) -> f32;
}

impl Code for u8 {
    #[inline(always)]
    fn value(self) -> f32 {
        self as f32
    }
}

impl Code for u16 {
    #[inline(always)]
    fn value(self) -> f32 {
        self as f32
    }
}

/// Texels per run of [`TexelEvaluator::planar`] that keeps its intermediate
/// values on the stack (and in L1).
pub const PLANAR_RUN: usize = 256;

impl TexelEvaluator {
    /// Relit RGB (interleaved) of `rgb.len() / 3` texels from planar codes:
    /// `color[c][i]` and `coef[j][i]` are the codes of texel i. Bit for bit
    /// the values of [`TexelEvaluator::texel`] (the same f32 operations in the
    /// same order, one texel per SIMD lane), as plain loops LLVM vectorises.
    pub fn planar<T: Code>(&self, color: [&[T]; 3], coef: [&[T]; TERMS], rgb: &mut [f32]) {
        self.planar_with(color, coef, rgb, clamp_value);
    }

    /// [`TexelEvaluator::planar`] with each value v (before [`clamp_value`])
    /// mapped by `sample` in the same pass: `sample = clamp_value` gives the
    /// values, an 8-bit conversion such as `codec::image_out::encoded_u8`
    /// (which clamps itself) the samples an encoder takes, with no float
    /// image. Per run of [`PLANAR_RUN`] texels: f for every texel (codes to
    /// f32, the weighted sum), then per channel base · f mapped by `sample`
    /// into planar stack arrays, then one interleaving pass; every loop is
    /// over slices of the run's exact length (no bounds checks) with no
    /// branch per texel (the clamps are selects), so each vectorises.
    /// Panics if a plane is shorter than `out.len() / 3` codes.
    #[inline]
    pub fn planar_with<T: Code, O: Copy + Default>(
        &self,
        color: [&[T]; 3],
        coef: [&[T]; TERMS],
        out: &mut [O],
        sample: impl Fn(f32) -> O + Copy,
    ) {
        let n = out.len() / 3;
        let (w, w0, gain) = (self.w, self.w0, self.color_gain);
        let mut start = 0;
        while start < n {
            let len = PLANAR_RUN.min(n - start);
            let end = start + len;
            let mut g = [0f32; PLANAR_RUN];
            let g = &mut g[..len];
            let [k0, k1, k2, k3, k4, k5] = coef.map(|c| &c[start..end]);
            let (k0, k1, k2, k3, k4, k5) = (
                &k0[..len],
                &k1[..len],
                &k2[..len],
                &k3[..len],
                &k4[..len],
                &k5[..len],
            );
            for i in 0..len {
                let f = w0
                    + k0[i].value() * w[0]
                    + k1[i].value() * w[1]
                    + k2[i].value() * w[2]
                    + k3[i].value() * w[3]
                    + k4[i].value() * w[4]
                    + k5[i].value() * w[5];
                g[i] = gain * f;
            }
            let mut planes = [[O::default(); PLANAR_RUN]; 3];
            for (c, plane) in planes.iter_mut().enumerate() {
                let (src, dst) = (&color[c][start..end], &mut plane[..len]);
                match &self.color_quant {
                    None => {
                        for i in 0..len {
                            dst[i] = sample(src[i].value() * g[i]);
                        }
                    }
                    Some(q) => {
                        let (bias, scale, range) = (q[c].bias, q[c].scale, self.tile_range);
                        for i in 0..len {
                            // × range: exact (a power of two, 1 in practice)
                            dst[i] = sample(((src[i].value() - bias) * scale) * g[i] * range);
                        }
                    }
                }
            }
            let [r, gr, b] = &planes;
            let (r, gr, b) = (&r[..len], &gr[..len], &b[..len]);
            let texels = out[start * 3..end * 3].chunks_exact_mut(3);
            for (((px, &r), &gr), &b) in texels.zip(r).zip(gr).zip(b) {
                px[0] = r;
                px[1] = gr;
                px[2] = b;
            }
            start = end;
        }
    }
}

/// Clamps to [0, f32::MAX]; NaN becomes 0.
#[inline(always)]
pub fn clamp_value(v: f32) -> f32 {
    if v > 0.0 {
        v.min(f32::MAX)
    } else {
        0.0
    }
}

/// Relights a region of quantised maps (the reference path).
pub fn relight(maps: &QuantMaps, region: Region, light: &LightDir, k: f32) -> Result<RelitImage, ModelError> {
    region.check_inside(maps.width, maps.height)?;
    let eval = TexelEvaluator::new(&maps.params, light, k);
    let mut rgb = Vec::with_capacity(region.texels() * 3);
    for y in region.y..region.y + region.h {
        for x in region.x..region.x + region.w {
            let t = y as usize * maps.width as usize + x as usize;
            rgb.extend_from_slice(&eval.texel(
                &maps.color[t * 3..t * 3 + 3],
                &maps.coef[t * TERMS..t * TERMS + TERMS],
            ));
        }
    }
    Ok(RelitImage {
        width: region.w,
        height: region.h,
        rgb,
    })
}

/// Relights unquantised maps (for measuring what quantisation costs).
pub fn relight_float(
    maps: &FloatMaps,
    region: Region,
    light: &LightDir,
    k: f32,
) -> Result<RelitImage, ModelError> {
    region.check_inside(maps.width, maps.height)?;
    let b = light.basis_f32();
    let mut rgb = Vec::with_capacity(region.texels() * 3);
    for y in region.y..region.y + region.h {
        for x in region.x..region.x + region.w {
            let t = y as usize * maps.width as usize + x as usize;
            let f = super::basis::eval_f32(&maps.coef[t * TERMS..t * TERMS + TERMS], &b);
            for c in 0..3 {
                rgb.push(clamp_value(k * maps.color[t * 3 + c] * f));
            }
        }
    }
    Ok(RelitImage {
        width: region.w,
        height: region.h,
        rgb,
    })
}

/// RMSE between two images of equal size, in the units of the values times `unit`
/// (255 gives 8-bit units for [0, 1] values). Each value is clamped to [0, 1]
/// first when `clamp01` is set, as an 8-bit output would be.
pub fn rmse(a: &[f32], b: &[f32], unit: f64, clamp01: bool) -> f64 {
    assert_eq!(a.len(), b.len());
    if a.is_empty() {
        return 0.0;
    }
    let c = |v: f32| if clamp01 { v.clamp(0.0, 1.0) } else { v } as f64;
    let sum: f64 = a.iter().zip(b).map(|(&x, &y)| (c(x) - c(y)).powi(2)).sum();
    (sum / a.len() as f64).sqrt() * unit
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::quantise::Bits;
    use crate::model::ValueSpace;

    fn maps() -> FloatMaps {
        let mut m = FloatMaps::zeros(4, 3);
        for t in 0..12 {
            m.color[t * 3..t * 3 + 3].copy_from_slice(&[1.0, 0.5, 0.25]);
            m.coef[t * 6..t * 6 + 6].copy_from_slice(&[-0.2, -0.1, 0.05, 0.3, 0.1, 0.6 + t as f32 * 0.01]);
        }
        m
    }

    /// The quantised path against the float path, within the error that the
    /// quantisation of this texel's own coefficients and colour carries to
    /// the output (measured per texel by encoding and decoding, then
    /// propagated through C = base·f by hand), not within a bound taken
    /// from the code under test.
    #[test]
    fn quantised_path_matches_float_within_bound() {
        let m = maps();
        for bits in [Bits::B8, Bits::B16] {
            let q = m.quantise(bits);
            for l in ["0,0,1", "0.7,0.1,0.3", "-1,0,0", "0,-1,0.001"] {
                let light = LightDir::parse(l).unwrap();
                let (lu, lv) = (light.x, light.y);
                let b = [lu * lu, lv * lv, lu * lv, lu, lv, 1.0];
                let a = relight(&q, Region::full(4, 3), &light, 1.0).unwrap();
                let r = relight_float(&m, Region::full(4, 3), &light, 1.0).unwrap();
                for t in 0..12 {
                    let k = &m.coef[t * 6..t * 6 + 6];
                    let f: f64 = (0..6).map(|j| k[j] as f64 * b[j]).sum();
                    // |f_q − f| ≤ Σ |δ_j|·|b_j|, δ_j the round-trip error of k_j
                    let df: f64 = (0..6)
                        .map(|j| {
                            let p = &q.params.coef[j];
                            let delta = (p.decode(q.coef[t * 6 + j]) as f64 - k[j] as f64).abs();
                            assert!(delta <= 0.5 * p.scale as f64 * 1.05, "{bits:?} k{j}: {delta}");
                            delta * b[j].abs()
                        })
                        .sum();
                    for c in 0..3 {
                        let base = m.color[t * 3 + c] as f64;
                        let base_q = crate::model::quantise::decode_color(q.color[t * 3 + c], bits) as f64;
                        // |b_q f_q − b f| ≤ |b_q − b|·|f| + b_q·|f_q − f|, plus f32 round-off
                        let bound = (base_q - base).abs() * f.abs() + base_q * df + 1e-6;
                        let (x, y) = (a.rgb[t * 3 + c], r.rgb[t * 3 + c]);
                        assert!(
                            (x - y).abs() as f64 <= bound,
                            "{bits:?} {l} texel {t}: {x} vs {y} (bound {bound:e})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn region_and_k_are_honoured() {
        let m = maps().quantise(Bits::B16);
        let light = LightDir::parse("0,0,1").unwrap();
        let full = relight(&m, Region::full(4, 3), &light, 1.0).unwrap();
        let part = relight(
            &m,
            Region {
                x: 1,
                y: 2,
                w: 3,
                h: 1,
            },
            &light,
            2.0,
        )
        .unwrap();
        assert_eq!((part.width, part.height), (3, 1));
        let t = 2 * 4 + 1;
        assert!((part.rgb[0] - 2.0 * full.rgb[t * 3]).abs() < 1e-6);
        let zero = relight(&m, Region::full(4, 3), &light, 0.0).unwrap();
        assert!(zero.rgb.iter().all(|&v| v == 0.0));
        assert!(relight(
            &m,
            Region {
                x: 3,
                y: 0,
                w: 2,
                h: 1
            },
            &light,
            1.0
        )
        .is_err());
    }

    #[test]
    fn outputs_are_finite_and_clamped_at_extremes() {
        let mut m = maps();
        m.coef[0] = 1e30;
        m.coef[6] = -1e30;
        let q = m.quantise(Bits::B8);
        for l in ["1,0,0", "0,1,0", "-0.70710678,0.70710678,0", "0,0,1"] {
            let light = LightDir::parse(l).unwrap();
            let img = relight(&q, Region::full(4, 3), &light, 1e30).unwrap();
            assert!(img.rgb.iter().all(|v| v.is_finite() && *v >= 0.0), "{l}");
        }
    }

    /// The evaluator before the fused pass (verbatim but for the field
    /// access): per run, f into a stack array, then the values, clamped,
    /// written interleaved.
    fn planar_before<T: Code>(e: &TexelEvaluator, color: [&[T]; 3], coef: [&[T]; TERMS], rgb: &mut [f32]) {
        let n = rgb.len() / 3;
        let mut start = 0;
        while start < n {
            let len = PLANAR_RUN.min(n - start);
            let end = start + len;
            let mut g = [0f32; PLANAR_RUN];
            let g = &mut g[..len];
            let c: [&[T]; TERMS] = std::array::from_fn(|j| &coef[j][start..end]);
            for i in 0..len {
                let f = e.w0
                    + c[0][i].value() * e.w[0]
                    + c[1][i].value() * e.w[1]
                    + c[2][i].value() * e.w[2]
                    + c[3][i].value() * e.w[3]
                    + c[4][i].value() * e.w[4]
                    + c[5][i].value() * e.w[5];
                g[i] = e.color_gain * f;
            }
            let (r, gr, b) = (
                &color[0][start..end],
                &color[1][start..end],
                &color[2][start..end],
            );
            let out = &mut rgb[start * 3..end * 3];
            match &e.color_quant {
                None => {
                    for (i, px) in out.chunks_exact_mut(3).enumerate() {
                        px[0] = clamp_value(r[i].value() * g[i]);
                        px[1] = clamp_value(gr[i].value() * g[i]);
                        px[2] = clamp_value(b[i].value() * g[i]);
                    }
                }
                Some(q) => {
                    let base = |v: f32, c: usize| (v - q[c].bias) * q[c].scale;
                    for (i, px) in out.chunks_exact_mut(3).enumerate() {
                        px[0] = clamp_value(base(r[i].value(), 0) * g[i]);
                        px[1] = clamp_value(base(gr[i].value(), 1) * g[i]);
                        px[2] = clamp_value(base(b[i].value(), 2) * g[i]);
                    }
                }
            }
            start = end;
        }
    }

    fn random_planes<T: Code>(seed: u64, n: usize, code: impl Fn(u32) -> T) -> Vec<T> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        (0..9 * n).map(|_| code(rng.gen())).collect()
    }

    /// The fused 8-bit pass equals the former two passes (values, then
    /// `to_u8_into`) and `planar` equals the former values, bit for bit, on
    /// random and adversarial codes (0, the largest, constant planes), both
    /// depths, both colour quantisations, both value spaces, odd lengths.
    #[test]
    fn fused_samples_equal_the_two_pass_samples() {
        use crate::codec::image_out::{encoded_u8, linear_u8, to_u8_into};
        fn check<T: Code>(planes: &[T], n: usize, e: &TexelEvaluator) {
            let p: [&[T]; 9] = std::array::from_fn(|i| &planes[i * n..(i + 1) * n]);
            let (color, coef) = ([p[0], p[1], p[2]], std::array::from_fn(|j| p[3 + j]));
            let mut want = vec![0f32; n * 3];
            planar_before(e, color, coef, &mut want);
            let mut got = vec![0f32; n * 3];
            e.planar(color, coef, &mut got);
            if let Some(i) = (0..n * 3).find(|&i| got[i].to_bits() != want[i].to_bits()) {
                let t = i / 3;
                let codes: Vec<f32> = p.iter().map(|q| q[t].value()).collect();
                panic!(
                    "value {i} (texel {t}): {} vs {} before; codes {codes:?}, {e:?}",
                    got[i], want[i]
                );
            }
            for space in [ValueSpace::Encoded, ValueSpace::Linear] {
                let mut want8 = vec![0u8; n * 3];
                to_u8_into(&want, space, &mut want8);
                let mut got8 = vec![0u8; n * 3];
                match space {
                    ValueSpace::Encoded => e.planar_with(color, coef, &mut got8, encoded_u8),
                    ValueSpace::Linear => e.planar_with(color, coef, &mut got8, linear_u8()),
                }
                assert_eq!(got8, want8, "{space:?}");
            }
        }
        let n = 2 * PLANAR_RUN + 37;
        let lights = ["0,0,1", "0.6,-0.3,0.2", "-1,0,0", "0,1,0.0001"];
        for bits in [Bits::B8, Bits::B16] {
            let max = bits.max_code();
            let params = QuantParams::fit([&[-3.0f32, 2.0, -1.0, 1.5, -0.5, 2.5][..]], bits);
            let color_quant = [
                PlaneQuant {
                    scale: 0.01,
                    bias: 3.0,
                },
                PlaneQuant {
                    scale: 1.0,
                    bias: -0.7,
                }, // a constant plane's reading
                PlaneQuant {
                    scale: 1.0,
                    bias: 0.0,
                }, // an absent plane's
            ];
            for light in lights {
                let l = LightDir::parse(light).unwrap();
                for k in [0.0, 1.0, 2.5, f32::INFINITY] {
                    let evals = [
                        TexelEvaluator::new(&params, &l, k),
                        TexelEvaluator::for_tile(&color_quant, &params.coef, &l, k),
                    ];
                    for e in &evals {
                        // random, all 0, all max, constant, alternating extremes
                        let patterns: [Box<dyn Fn(usize) -> u32>; 5] = [
                            Box::new(|_| 0),
                            Box::new(move |_| max),
                            Box::new(move |_| max / 3),
                            Box::new(move |i| if i % 2 == 0 { 0 } else { max }),
                            Box::new(move |i| (i as u32).wrapping_mul(2_654_435_761) & max),
                        ];
                        for pat in &patterns {
                            let planes: Vec<u32> = (0..9 * n).map(pat).collect();
                            match bits {
                                Bits::B8 => check(&planes.iter().map(|&q| q as u8).collect::<Vec<_>>(), n, e),
                                Bits::B16 => {
                                    check(&planes.iter().map(|&q| q as u16).collect::<Vec<_>>(), n, e)
                                }
                            }
                        }
                        check(&random_planes(7, n, |r| r as u8), n, e);
                    }
                }
            }
        }
    }

    /// The evaluator on one 256² tile to 8-bit samples: before (values of a
    /// row, then `to_u8_into`) and fused, against a copy of the planes as the
    /// floor, medians of 301 on one core. Run with `cargo test --release
    /// --lib model::evaluate -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn measure_evaluator() {
        use crate::codec::image_out::{encoded_u8, to_u8_into};
        fn median_ms(f: &mut dyn FnMut()) -> f64 {
            let mut v: Vec<f64> = (0..301)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            v.sort_by(f64::total_cmp);
            v[150]
        }
        fn run<T: Code>(bits: Bits, planes: &[T]) {
            let n = 256 * 256;
            let params = QuantParams::fit([&[-1.0f32, 1.0, -0.5, 0.5, 0.0, 1.0][..]], bits);
            let e = TexelEvaluator::new(&params, &LightDir::parse("0.3,0.4,0.8").unwrap(), 1.0);
            let mut rgb = vec![0u8; n * 3];
            let bytes = std::mem::size_of_val(planes);
            let src: Vec<u8> = vec![1; bytes];
            let mut dst = vec![0u8; bytes];
            let floor = median_ms(&mut || {
                dst.copy_from_slice(std::hint::black_box(&src));
                std::hint::black_box(&dst);
            });
            let row = |i: usize, y: usize| &planes[i * n + y * 256..i * n + (y + 1) * 256];
            let mut scratch = vec![0f32; 768];
            let before = median_ms(&mut || {
                for y in 0..256 {
                    let coef = std::array::from_fn(|j| row(3 + j, y));
                    planar_before(&e, [row(0, y), row(1, y), row(2, y)], coef, &mut scratch);
                    to_u8_into(&scratch, ValueSpace::Encoded, &mut rgb[y * 768..(y + 1) * 768]);
                }
                std::hint::black_box(&rgb);
            });
            let fused = median_ms(&mut || {
                for y in 0..256 {
                    let coef = std::array::from_fn(|j| row(3 + j, y));
                    e.planar_with(
                        [row(0, y), row(1, y), row(2, y)],
                        coef,
                        &mut rgb[y * 768..(y + 1) * 768],
                        encoded_u8,
                    );
                }
                std::hint::black_box(&rgb);
            });
            println!(
                "{}-bit 256² tile to 8-bit RGB: before {before:.4} ms ({:.1}× floor), fused {fused:.4} ms ({:.1}× floor); \
                 floor (copy of the planes' {bytes} bytes) {floor:.4} ms",
                bits.count(),
                before / floor,
                fused / floor
            );
        }
        let n = 256 * 256;
        run(Bits::B8, &random_planes(1, n, |r| r as u8));
        run(Bits::B16, &random_planes(1, n, |r| r as u16));
    }
}
