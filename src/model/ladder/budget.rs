//! The error budget's metric for ladder tiles (docs/FORMAT.md §9.5,
//! `relume fit --model X --max-error E`): the Gram matrix G of a rung's
//! basis over the budget's hemisphere of lights (elevation ≥ 10°, uniform in
//! solid angle, as [`crate::model::budget`] for the biquadratic), and the
//! exact light-mean squared difference of two texels' relit colours for
//! every rung of MODEL.md §3.
//!
//! Each rung's relit colour is linear in lobes of the basis: rungs 1–2
//! C_c = base_c · kᵀb, rung 3 C_c = base_c · dᵀb + sᵀb, rung 4 C_c = K_cᵀb.
//! With e_c the difference of channel c's lobe vectors (e.g. base'_c k' −
//! base_c k), the light-mean squared difference is Σ_c e_cᵀ G e_c; per
//! channel (÷ 3) and × 255² in 8-bit units, as the version-2 budget.

use super::basis::{Basis, LightBasis, MAX_TERMS};
use super::project::channel_lobe;
use super::Rung;
use crate::model::budget::MIN_ELEVATION_DEG;

/// 8-bit units per value unit.
const UNIT: f64 = 255.0;

/// Rings of the quadrature in the height substitution (see [`gram`]).
const RINGS: usize = 2048;
/// Azimuths per ring: every basis product is a trigonometric polynomial of
/// degree ≤ 6 in the azimuth (HSH order 4: m ≤ 3), or ≤ 8 for poly4, so 24
/// equally spaced azimuths integrate them exactly.
const AZIMUTHS: usize = 24;

/// G = mean of b(l) b(l)ᵀ over lights uniform in solid angle with
/// elevation ≥ 10°, row-major M × M, by quadrature ([`cross_gram`] of the
/// basis with itself, made exactly symmetric). For the biquadratic it agrees
/// with the closed form of `model::budget::gram` to ~1e-7 (tested).
pub fn gram(basis: Basis) -> Vec<f64> {
    let m = basis.terms();
    let mut g = cross_gram(basis, basis);
    for p in 0..m {
        for q in p + 1..m {
            g[q * m + p] = g[p * m + q];
        }
    }
    g
}

/// The mean of a(l) b(l)ᵀ over the budget's hemisphere of lights (row-major
/// A × B, A and B the two bases' terms), by quadrature. The height z is
/// uniform in [a, 1] (a = sin 10°); the HSH terms carry √(1 − z) (sin θ),
/// whose derivative is singular at the zenith, so z = 1 − (1 − a)·u² (dz ∝
/// u du, √(1 − z) ∝ u, smooth in u) and the midpoint rule in u converges as
/// h²; azimuths are exact (see [`AZIMUTHS`]).
pub fn cross_gram(a: Basis, b: Basis) -> Vec<f64> {
    let (ma, mb) = (a.terms(), b.terms());
    let lowest = MIN_ELEVATION_DEG.to_radians().sin();
    let mut g = vec![0.0; ma * mb];
    let (mut ra, mut rb) = ([0.0; MAX_TERMS], [0.0; MAX_TERMS]);
    let mut total = 0.0;
    for i in 0..RINGS {
        let u = (i as f64 + 0.5) / RINGS as f64;
        let z = 1.0 - (1.0 - lowest) * u * u;
        let r = (1.0 - z * z).max(0.0).sqrt();
        // dz = 2(1 − a) u du: the ring's weight ∝ u
        let weight = u;
        for j in 0..AZIMUTHS {
            let phi = std::f64::consts::TAU * (j as f64 + 0.5) / AZIMUTHS as f64;
            let (lu, lv) = (r * phi.cos(), r * phi.sin());
            a.row_into(lu, lv, &mut ra[..ma]);
            b.row_into(lu, lv, &mut rb[..mb]);
            for p in 0..ma {
                let wp = weight * ra[p];
                // with a = b only the upper triangle: [`gram`] mirrors it
                let first = if a == b { p } else { 0 };
                for q in first..mb {
                    g[p * mb + q] += wp * rb[q];
                }
            }
            total += weight;
        }
    }
    for v in &mut g {
        *v /= total;
    }
    g
}

/// The budget metric of one basis: its Gram matrix.
#[derive(Clone, Debug)]
pub struct LadderMetric {
    pub basis: Basis,
    m: usize,
    g: Vec<f64>,
}

impl LadderMetric {
    pub fn new(basis: Basis) -> LadderMetric {
        LadderMetric {
            basis,
            m: basis.terms(),
            g: gram(basis),
        }
    }

    /// M, the basis' terms.
    pub fn terms(&self) -> usize {
        self.m
    }

    /// G[i][j].
    #[inline]
    pub fn g(&self, i: usize, j: usize) -> f64 {
        self.g[i * self.m + j]
    }

    /// eᵀ G e for a lobe vector of M values.
    #[inline]
    pub fn quad(&self, e: &[f64]) -> f64 {
        let m = self.m;
        let mut s = 0.0;
        for i in 0..m {
            let row = &self.g[i * m..(i + 1) * m];
            // the symmetric form: the diagonal once, the upper triangle twice
            let mut t = 0.5 * row[i] * e[i];
            for j in i + 1..m {
                t += row[j] * e[j];
            }
            s += 2.0 * e[i] * t;
        }
        s
    }

    /// The light-mean squared difference, per channel in 8-bit units², of a
    /// texel of rung `rung` relit from coefficients `a` and from `b` (both
    /// the rung's P coefficients in storage order, MODEL.md §3).
    pub fn texel_mse(&self, rung: Rung, a: &[f64], b: &[f64]) -> f64 {
        let m = self.m;
        let (mut ea, mut e) = ([0.0; MAX_TERMS], [0.0; MAX_TERMS]);
        let mut s = 0.0;
        for c in 0..3 {
            channel_lobe(rung, a, c, &mut ea[..m]);
            channel_lobe(rung, b, c, &mut e[..m]);
            for (x, y) in e[..m].iter_mut().zip(&ea[..m]) {
                *x -= y;
            }
            s += self.quad(&e[..m]);
        }
        s * UNIT * UNIT / 3.0
    }

    /// Per plane of rung `rung` at a texel of coefficients `c`: the
    /// per-channel MSE (8-bit units²) a unit error of that plane alone adds
    /// (MODEL.md §3's models): a colour plane of rungs 1–3 the lobe's own
    /// form (kᵀGk, rung 3 dᵀGd), a term j of the lobe multiplied by the
    /// colour Σ_c base_c² G_jj, rung 3's specular term 3·G_jj, rung 4's
    /// G_jj; × 255² / 3. Exact for one plane's error; the cross terms of
    /// several are what the writer measures.
    pub fn plane_weights(&self, rung: Rung, c: &[f64], out: &mut [f64]) {
        let m = self.m;
        let k = UNIT * UNIT / 3.0;
        match rung {
            Rung::Ptm | Rung::Lrgb(_) | Rung::TwoLobe(_) => {
                let lobe = self.quad(&c[3..3 + m]);
                let b2: f64 = (0..3).map(|ch| c[ch] * c[ch]).sum();
                out[..3].fill(lobe * k);
                for j in 0..m {
                    out[3 + j] = b2 * self.g(j, j) * k;
                }
                if let Rung::TwoLobe(_) = rung {
                    for j in 0..m {
                        out[3 + m + j] = 3.0 * self.g(j, j) * k;
                    }
                }
            }
            Rung::Rgb(_) => {
                for ch in 0..3 {
                    for j in 0..m {
                        out[ch * m + j] = self.g(j, j) * k;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::budget;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_quadrature_is_the_biquadratic_closed_form() {
        let g = gram(Basis::Biquadratic);
        let closed = budget::gram();
        for i in 0..6 {
            for j in 0..6 {
                assert!(
                    (g[i * 6 + j] - closed[i][j]).abs() < 1e-6,
                    "({i}, {j}): {} vs {}",
                    g[i * 6 + j],
                    closed[i][j]
                );
            }
        }
    }

    /// The quadrature of hsh16 against the same mean over random lights
    /// uniform in solid angle (Monte Carlo, 400 000 lights: within 5
    /// standard errors of each entry) and against the old midpoint rule in z
    /// with many rings (budget::hemisphere_lights).
    #[test]
    fn hsh16_gram_matches_sampled_lights() {
        let g = gram(Basis::Hsh16);
        let m = 16;
        let a = MIN_ELEVATION_DEG.to_radians().sin();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(19);
        let samples = 400_000;
        let (mut sum, mut sq) = (vec![0.0; m * m], vec![0.0; m * m]);
        let mut row = [0.0; 16];
        for _ in 0..samples {
            let z = a + (1.0 - a) * rng.gen::<f64>();
            let phi = rng.gen::<f64>() * std::f64::consts::TAU;
            let r = (1.0 - z * z).sqrt();
            Basis::Hsh16.row_into(r * phi.cos(), r * phi.sin(), &mut row);
            for i in 0..m {
                for j in 0..m {
                    let v = row[i] * row[j];
                    sum[i * m + j] += v;
                    sq[i * m + j] += v * v;
                }
            }
        }
        for i in 0..m * m {
            let mean = sum[i] / samples as f64;
            let sd = ((sq[i] / samples as f64 - mean * mean).max(0.0) / samples as f64).sqrt();
            assert!(
                (mean - g[i]).abs() <= 5.0 * sd + 1e-9,
                "entry {i}: sampled {mean} ± {sd}, quadrature {}",
                g[i]
            );
        }
        let dense = budget::hemisphere_lights(20_000, 24);
        let mut brute = vec![0.0; m * m];
        for l in &dense {
            Basis::Hsh16.row_into(l[0], l[1], &mut row);
            for i in 0..m {
                for j in 0..m {
                    brute[i * m + j] += row[i] * row[j] / dense.len() as f64;
                }
            }
        }
        for i in 0..m * m {
            assert!(
                (brute[i] - g[i]).abs() < 1e-5,
                "entry {i}: {} vs {}",
                brute[i],
                g[i]
            );
        }
        // positive definite on the diagonal, symmetric
        for i in 0..m {
            assert!(g[i * m + i] > 0.0);
            for j in 0..m {
                assert_eq!(g[i * m + j], g[j * m + i]);
            }
        }
    }

    /// Lights uniform in solid angle above 10° with their weights, by a
    /// rule independent of [`gram`]'s (other rings and azimuths: 6000 × 30,
    /// the same height substitution, whose weight ∝ u makes the weighted
    /// mean the mean over the hemisphere).
    fn brute_lights() -> Vec<([f64; 2], f64)> {
        let a = MIN_ELEVATION_DEG.to_radians().sin();
        let (rings, azimuths) = (6000, 30);
        let mut out = Vec::with_capacity(rings * azimuths);
        for i in 0..rings {
            let u = (i as f64 + 0.5) / rings as f64;
            let z = 1.0 - (1.0 - a) * u * u;
            let r = (1.0 - z * z).max(0.0).sqrt();
            for j in 0..azimuths {
                let phi = std::f64::consts::TAU * (j as f64 + 0.25) / azimuths as f64;
                out.push(([r * phi.cos(), r * phi.sin()], u));
            }
        }
        out
    }

    /// texel_mse is the mean over many lights of the relit difference for
    /// every rung (no clamping: the lobes are evaluated unclamped) within
    /// 1e-6 relative, on random texels and random differences, and the
    /// plane weights are the exact cost of one plane's error.
    #[test]
    fn texel_mse_is_the_light_mean_of_relit_differences() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        let lights = brute_lights();
        let total: f64 = lights.iter().map(|l| l.1).sum();
        for rung in Rung::ladder(Basis::Hsh16)
            .into_iter()
            .chain(Rung::ladder(Basis::Poly4))
            .chain([Rung::Lrgb(Basis::Hsh9), Rung::Lrgb(Basis::Poly3)])
        {
            let metric = LadderMetric::new(rung.basis());
            let m = metric.terms();
            let p = rung.coefficients();
            let a: Vec<f64> = (0..p).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let b: Vec<f64> = a.iter().map(|v| v + rng.gen_range(-0.05..0.05)).collect();
            let relit = |c: &[f64], row: &[f64]| -> [f64; 3] {
                let dot = |k: &[f64]| k.iter().zip(row).map(|(x, y)| x * y).sum::<f64>();
                match rung {
                    Rung::Ptm | Rung::Lrgb(_) => [0, 1, 2].map(|ch| c[ch] * dot(&c[3..3 + m])),
                    Rung::TwoLobe(_) => {
                        [0, 1, 2].map(|ch| c[ch] * dot(&c[3..3 + m]) + dot(&c[3 + m..3 + 2 * m]))
                    }
                    Rung::Rgb(_) => [0, 1, 2].map(|ch| dot(&c[ch * m..(ch + 1) * m])),
                }
            };
            let mut row = vec![0.0; m];
            let mut sum = 0.0;
            for (l, weight) in &lights {
                rung.basis().row_into(l[0], l[1], &mut row);
                let (x, y) = (relit(&a, &row), relit(&b, &row));
                sum += weight * (0..3).map(|ch| (x[ch] - y[ch]).powi(2)).sum::<f64>();
            }
            let dense = sum / total * 255.0 * 255.0 / 3.0;
            let exact = metric.texel_mse(rung, &a, &b);
            assert!(exact > 0.0);
            assert!(
                (dense - exact).abs() <= 1e-6 * exact,
                "{}: dense {dense} vs metric {exact}",
                rung.name()
            );
            // one plane moved by δ: weight · δ²
            let mut w = vec![0.0; p];
            metric.plane_weights(rung, &a, &mut w);
            for i in 0..p {
                let mut moved = a.clone();
                moved[i] += 0.01;
                let cost = metric.texel_mse(rung, &a, &moved);
                assert!(
                    (cost - w[i] * 1e-4).abs() <= 1e-9 * cost.max(1e-12) + 1e-12,
                    "{} plane {i}: {cost} vs {}",
                    rung.name(),
                    w[i] * 1e-4
                );
            }
        }
    }
}
