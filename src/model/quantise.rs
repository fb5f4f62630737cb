//! Per-plane quantisation of the coefficient and colour maps (docs/CONVENTIONS.md).
//!
//! Stored coefficient k = (q − bias) · scale, q an unsigned 8- or 16-bit integer
//! rounded to nearest (the HP PTM convention, with a real-valued bias so the full
//! code range covers [min, max] of the plane). Colour is stored as q = round(c ·
//! (2^bits − 1)), c ∈ [0, 1].
//!
//! # Error bound
//! Rounding to nearest moves each coefficient by at most scale_j / 2. For a unit
//! light, |lu² | + |lv²| ≤ 1, |lu·lv| ≤ 1/2 and |lu| + |lv| ≤ √2, so the error the
//! quantisation adds to f is at most
//!
//! ```text
//! Δf ≤ ½ · ( max(s0, s1) + s2 / 2 + √2 · max(s3, s4) + s5 )
//! ```
//!
//! ([`QuantParams::f_error_bound`]), plus float round-off. A constant plane gets
//! scale 1 (any finite value would do) and reproduces its value exactly up to
//! f32 rounding. scale and bias are always finite.
//!
//! The float round-off matters when a plane's range is narrow next to its
//! magnitude (say [10⁶, 10⁶ + 0.1]): bias is then about −10⁶ / scale, far
//! beyond f32's 24-bit integers, and q − bias loses low bits. Per value the
//! round trip is within ([`PlaneQuant::round_trip_bound`])
//!
//! ```text
//! |decode(encode(v)) − v| ≤ scale / 2 + 4ε · (|v| + (|bias| + 2¹⁶) · scale),  ε = 2⁻²⁴
//! ```
//!
//! i.e. half a step plus a few f32 ulps of the plane's magnitude, which no f32
//! value of that magnitude can beat (tests/stability.rs checks it for every
//! finite range, denormal and huge ones included).

use serde::{Deserialize, Serialize};

use super::basis::TERMS;
use super::ModelError;

/// Bit depth of stored planes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Bits {
    #[serde(rename = "8")]
    B8,
    #[serde(rename = "16")]
    B16,
}

impl Bits {
    pub fn from_u32(bits: u32) -> Result<Bits, ModelError> {
        match bits {
            8 => Ok(Bits::B8),
            16 => Ok(Bits::B16),
            other => Err(ModelError::BadBits(other)),
        }
    }
    pub fn count(self) -> u32 {
        match self {
            Bits::B8 => 8,
            Bits::B16 => 16,
        }
    }
    /// The largest code, 2^bits − 1.
    pub fn max_code(self) -> u32 {
        (1u32 << self.count()) - 1
    }
    pub fn bytes(self) -> usize {
        self.count() as usize / 8
    }
}

/// Quantisation of one plane: value = (q − bias) · scale.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneQuant {
    pub scale: f32,
    pub bias: f32,
}

impl PlaneQuant {
    /// The parameters that map [min, max] onto the full code range of `bits`.
    /// Non-finite or inverted ranges fall back to a safe constant mapping.
    pub fn for_range(min: f32, max: f32, bits: Bits) -> PlaneQuant {
        let top = bits.max_code() as f64;
        let (min, max) = (min as f64, max as f64);
        if !(min.is_finite() && max.is_finite()) || max < min {
            return PlaneQuant {
                scale: 1.0,
                bias: 0.0,
            };
        }
        let span = max - min;
        // A constant (or denormal-width) plane: code 0 stands for the value.
        let scale = if span > f64::from(f32::MIN_POSITIVE) * top {
            span / top
        } else {
            1.0
        };
        let mut scale = scale as f32;
        // Round-trip through f32 must still cover max; widen by an ulp if not.
        if (top * scale as f64 + min) < max {
            scale = f32::from_bits(scale.to_bits() + 1);
        }
        let mut bias = (-min / scale as f64) as f32;
        // A range reaching f32::MAX: the ulp of widening (or rounding of bias)
        // can make the top (or bottom) code decode to infinity in f32. Narrow
        // by ulps until both ends decode finite; encode clamps what is outside.
        let top32 = top as f32;
        for _ in 0..8 {
            if ((top32 - bias) * scale).is_finite() && ((0.0 - bias) * scale).is_finite() {
                break;
            }
            scale = f32::from_bits(scale.to_bits() - 1);
            bias = (-min / scale as f64) as f32;
        }
        if !(scale.is_finite() && bias.is_finite()) {
            return PlaneQuant {
                scale: 1.0,
                bias: 0.0,
            };
        }
        PlaneQuant { scale, bias }
    }

    /// Nearest code of `value` (clamped to the code range; NaN maps to the code of 0).
    #[inline]
    pub fn encode(&self, value: f32, bits: Bits) -> u16 {
        let top = bits.max_code() as f32;
        let q = (value / self.scale + self.bias).round();
        if q.is_nan() {
            let zero = self.bias.round();
            return zero.clamp(0.0, top) as u16;
        }
        q.clamp(0.0, top) as u16
    }

    #[inline]
    pub fn decode(&self, q: u16) -> f32 {
        (q as f32 - self.bias) * self.scale
    }

    /// The largest |decode(encode(v)) − v| for a value v inside the plane's
    /// range: half a step, plus the f32 round-off of encoding and decoding,
    /// 4ε · (|v| + (|bias| + 2¹⁶) · scale) with ε = 2⁻²⁴ (see the module docs).
    pub fn round_trip_bound(&self, value: f32) -> f32 {
        let eps = f64::from(f32::EPSILON) / 2.0;
        let (s, b) = (f64::from(self.scale), f64::from(self.bias));
        (0.5 * s + 4.0 * eps * (f64::from(value).abs() + (b.abs() + 65536.0) * s)) as f32
    }
}

/// The quantisation of all six coefficient planes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantParams {
    pub bits: Bits,
    pub coef: [PlaneQuant; TERMS],
}

impl QuantParams {
    /// Parameters covering the per-plane ranges of interleaved coefficients
    /// (6 per texel) drawn from any number of slices (e.g. all mip levels).
    pub fn fit<'a>(coefs: impl IntoIterator<Item = &'a [f32]>, bits: Bits) -> QuantParams {
        let mut min = [f32::INFINITY; TERMS];
        let mut max = [f32::NEG_INFINITY; TERMS];
        for slice in coefs {
            for texel in slice.chunks_exact(TERMS) {
                for j in 0..TERMS {
                    let v = texel[j];
                    if v.is_finite() {
                        min[j] = min[j].min(v);
                        max[j] = max[j].max(v);
                    }
                }
            }
        }
        let coef = std::array::from_fn(|j| {
            if min[j] > max[j] {
                // empty or all non-finite: represent 0
                PlaneQuant::for_range(0.0, 0.0, bits)
            } else {
                PlaneQuant::for_range(min[j], max[j], bits)
            }
        });
        QuantParams { bits, coef }
    }

    /// The worst-case error that quantisation adds to f, for any unit light.
    pub fn f_error_bound(&self) -> f32 {
        let s: [f32; TERMS] = std::array::from_fn(|j| self.coef[j].scale);
        0.5 * (s[0].max(s[1]) + s[2] / 2.0 + std::f32::consts::SQRT_2 * s[3].max(s[4]) + s[5])
    }

    pub fn encode_coefs(&self, k: &[f32], out: &mut [u16]) {
        for (j, (q, v)) in out.iter_mut().zip(k).enumerate() {
            *q = self.coef[j % TERMS].encode(*v, self.bits);
        }
    }

    pub fn decode_coefs(&self, q: &[u16], out: &mut [f32]) {
        for (j, (v, c)) in out.iter_mut().zip(q).enumerate() {
            *v = self.coef[j % TERMS].decode(*c);
        }
    }
}

/// Colour quantisation: q = round(c · (2^bits − 1)), c clamped to [0, 1].
#[inline]
pub fn encode_color(c: f32, bits: Bits) -> u16 {
    let top = bits.max_code() as f32;
    if c.is_nan() {
        return 0;
    }
    (c.clamp(0.0, 1.0) * top).round() as u16
}

#[inline]
pub fn decode_color(q: u16, bits: Bits) -> f32 {
    q as f32 / bits.max_code() as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::basis::{basis, eval_f32};

    #[test]
    fn constant_plane_has_finite_params_and_round_trips() {
        for bits in [Bits::B8, Bits::B16] {
            for v in [0.0f32, 1.5, -3.25, 1e-40, 1e30] {
                let q = PlaneQuant::for_range(v, v, bits);
                assert!(q.scale.is_finite() && q.bias.is_finite());
                let back = q.decode(q.encode(v, bits));
                assert!((back - v).abs() <= v.abs() * 1e-6, "{v} -> {back}");
            }
        }
    }

    #[test]
    fn round_trip_within_half_a_step() {
        for bits in [Bits::B8, Bits::B16] {
            let q = PlaneQuant::for_range(-2.0, 3.0, bits);
            for i in 0..=1000 {
                let v = -2.0 + 5.0 * i as f32 / 1000.0;
                let err = (q.decode(q.encode(v, bits)) - v).abs();
                assert!(err <= q.scale * 0.5 * (1.0 + 1e-4), "{v}: {err}");
            }
            // the ends map to the ends of the code range
            assert_eq!(q.encode(-2.0, bits), 0);
            assert_eq!(q.encode(3.0, bits) as u32, bits.max_code());
        }
    }

    #[test]
    fn huge_and_denormal_ranges_stay_finite() {
        for (lo, hi) in [(-1e38f32, 1e38f32), (0.0, 1e-44), (f32::MIN, f32::MAX)] {
            let q = PlaneQuant::for_range(lo, hi, Bits::B8);
            assert!(q.scale.is_finite() && q.bias.is_finite(), "{lo}..{hi}: {q:?}");
            assert!(q.decode(0).is_finite() && q.decode(255).is_finite());
        }
        assert_eq!(PlaneQuant::for_range(f32::NAN, 1.0, Bits::B8).scale, 1.0);
    }

    #[test]
    fn f_error_stays_within_the_documented_bound() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        for bits in [Bits::B8, Bits::B16] {
            let coefs: Vec<f32> = (0..6000).map(|_| rng.gen_range(-2.0..3.0)).collect();
            let params = QuantParams::fit([coefs.as_slice()], bits);
            let bound = params.f_error_bound();
            let mut q = vec![0u16; coefs.len()];
            let mut back = vec![0f32; coefs.len()];
            params.encode_coefs(&coefs, &mut q);
            params.decode_coefs(&q, &mut back);
            let mut worst = 0f32;
            for t in 0..1000 {
                let theta: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                let r: f64 = rng.gen_range(0.0..=1.0f64).sqrt();
                let b = basis(r * theta.cos(), r * theta.sin()).map(|v| v as f32);
                let k = &coefs[(t % 1000) * 6..(t % 1000) * 6 + 6];
                let kq = &back[(t % 1000) * 6..(t % 1000) * 6 + 6];
                worst = worst.max((eval_f32(k, &b) - eval_f32(kq, &b)).abs());
            }
            assert!(worst <= bound * 1.001, "{bits:?}: {worst} > {bound}");
            // and the bound is not vacuous: within 4x of what we observed
            assert!(bound < worst * 4.0, "{bits:?}: bound {bound} vs {worst}");
        }
    }
}
