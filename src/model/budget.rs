//! The metric of the error budget (`relume fit --max-error E`, issue 17,
//! docs/FORMAT.md §5.3): how much a change of the stored values adds to the
//! relit image, averaged over a dense hemisphere of lights, and the classic
//! allocation of a budget between independent uniform quantisers.
//!
//! # The metric
//! The relit colour of a texel (docs/FORMAT.md §1, brightness k = 1) is
//! C_c(l) = base_c · f(l) = K_cᵀ b(l), with K_c = base_c · k the 6 per-channel
//! coefficients and b(l) = [lu², lv², lu·lv, lu, lv, 1] (basis order of
//! docs/CONVENTIONS.md). For lights l uniform in solid angle over the
//! hemisphere above [`MIN_ELEVATION_DEG`], let
//!
//! ```text
//! G = mean_l b(l) b(l)ᵀ                 (6 × 6, [`gram`])
//! ```
//!
//! Then the light-mean squared difference of two texels' relit colours,
//! summed over the channels, is exactly
//!
//! ```text
//! Σ_c mean_l (K'_cᵀ b − K_cᵀ b)² = Σ_c (K'_c − K_c)ᵀ G (K'_c − K_c)
//! ```
//!
//! in the texture's value units (C = 1 full scale); × 255² in 8-bit units.
//! Two special cases carry the allocation: a coefficient error δk alone
//! adds (Σ_c base_c²) · δkᵀ G δk · 255², and a colour error δbase_c alone
//! adds δbase_c² · (kᵀ G k) · 255² (k the texel's own coefficients). The
//! budget is an RMSE **per channel** (the unit of the held-out RMSE figures:
//! mean over texels, channels and lights), so the per-texel MSE is this sum
//! over 3 ([`Metric::texel_mse`]). The output clamps C to [0, 1]; clamping
//! only moves two values closer, so the metric bounds the clamped error from
//! above.

use super::basis::{basis, TERMS};

/// Lowest elevation of the budget's hemisphere of lights, degrees: lights
/// grazing the surface are not how textures are looked at, and the
/// biquadratic is least trustworthy there.
pub const MIN_ELEVATION_DEG: f64 = 10.0;

/// 8-bit units per value unit.
const UNIT: f64 = 255.0;

/// G = mean of b(l) b(l)ᵀ over lights uniform in solid angle with elevation
/// ≥ [`MIN_ELEVATION_DEG`], in closed form. With a = sin(10°), the height z
/// of such a light is uniform in [a, 1] (Archimedes), its azimuth uniform,
/// r² = lu² + lv² = 1 − z², and
///
/// ```text
/// E[z²] = (1 + a + a²)/3,  E[z⁴] = (1 + a + a² + a³ + a⁴)/5
/// E[lu²] = E[r²]/2,  E[lu⁴] = 3 E[r⁴]/8,  E[lu² lv²] = E[r⁴]/8
/// ```
///
/// (odd moments vanish by symmetry). At a = 0 these are the whole
/// hemisphere's 1/3, 1/5, 1/15.
pub fn gram() -> [[f64; TERMS]; TERMS] {
    let a = MIN_ELEVATION_DEG.to_radians().sin();
    let ez2 = (1.0 + a + a * a) / 3.0;
    let ez4 = (1.0 + a + a * a + a * a * a + a * a * a * a) / 5.0;
    let er2 = 1.0 - ez2;
    let er4 = 1.0 - 2.0 * ez2 + ez4;
    let (m2, m4, m22) = (er2 / 2.0, 3.0 * er4 / 8.0, er4 / 8.0);
    let mut g = [[0.0; TERMS]; TERMS];
    // order: lu², lv², lu·lv, lu, lv, 1
    g[0][0] = m4;
    g[1][1] = m4;
    g[0][1] = m22;
    g[1][0] = m22;
    g[2][2] = m22;
    g[3][3] = m2;
    g[4][4] = m2;
    g[5][5] = 1.0;
    g[0][5] = m2;
    g[5][0] = m2;
    g[1][5] = m2;
    g[5][1] = m2;
    g
}

/// A dense deterministic set of lights of the budget's hemisphere, equal in
/// solid angle: `rings` heights at the midpoints of equal steps of z in
/// [sin 10°, 1] (equal steps of z are equal areas), each with `per_ring`
/// azimuths. The mean of b bᵀ over them converges to [`gram`] as h² in the
/// step h of z (exactly in azimuth for `per_ring` ≥ 5: the terms are
/// trigonometric polynomials of degree ≤ 4).
pub fn hemisphere_lights(rings: usize, per_ring: usize) -> Vec<[f64; 3]> {
    let a = MIN_ELEVATION_DEG.to_radians().sin();
    let mut out = Vec::with_capacity(rings * per_ring);
    for i in 0..rings {
        let z = a + (1.0 - a) * (i as f64 + 0.5) / rings as f64;
        let r = (1.0 - z * z).max(0.0).sqrt();
        for j in 0..per_ring {
            // a half-step offset between rings: no azimuth is favoured
            let phi = std::f64::consts::TAU * (j as f64 + 0.5 * (i % 2) as f64) / per_ring as f64;
            out.push([r * phi.cos(), r * phi.sin(), z]);
        }
    }
    out
}

/// The G-metric with its Cholesky factor, for many quadratic forms.
#[derive(Clone, Debug)]
pub struct Metric {
    g: [[f64; TERMS]; TERMS],
    /// Lower triangular L with G = L Lᵀ, so dᵀ G d = |Lᵀ d|².
    l: [[f64; TERMS]; TERMS],
}

impl Default for Metric {
    fn default() -> Self {
        Metric::new()
    }
}

impl Metric {
    pub fn new() -> Metric {
        let g = gram();
        let mut l = [[0.0; TERMS]; TERMS];
        for i in 0..TERMS {
            for j in 0..=i {
                let s: f64 = g[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
                l[i][j] = if i == j { s.max(0.0).sqrt() } else { s / l[j][j] };
            }
        }
        Metric { g, l }
    }

    /// The Gram matrix G.
    pub fn g(&self) -> &[[f64; TERMS]; TERMS] {
        &self.g
    }

    /// dᵀ G d.
    #[inline]
    pub fn quad(&self, d: &[f64; TERMS]) -> f64 {
        let mut s = 0.0;
        for j in 0..TERMS {
            // (Lᵀ d)_j = Σ_{i ≥ j} L[i][j] d_i
            let mut v = 0.0;
            for i in j..TERMS {
                v += self.l[i][j] * d[i];
            }
            s += v * v;
        }
        s
    }

    /// The light-mean squared difference, per channel in 8-bit units², of
    /// a texel relit from (base, k) and from (base2, k2) (module docs):
    /// Σ_c (base2_c k2 − base_c k)ᵀ G (…) · 255² / 3.
    #[inline]
    pub fn texel_mse(&self, base: &[f32; 3], k: &[f32; TERMS], base2: &[f32; 3], k2: &[f32; TERMS]) -> f64 {
        let mut s = 0.0;
        for c in 0..3 {
            let d: [f64; TERMS] =
                std::array::from_fn(|j| base2[c] as f64 * k2[j] as f64 - base[c] as f64 * k[j] as f64);
            s += self.quad(&d);
        }
        s * UNIT * UNIT / 3.0
    }

    /// The per-channel MSE (8-bit units²) a coefficient error δk adds at a
    /// texel of colour `base`: (Σ_c base_c²) · δkᵀ G δk · 255² / 3.
    pub fn coef_mse(&self, base: &[f32; 3], dk: &[f64; TERMS]) -> f64 {
        let b2: f64 = base.iter().map(|&b| b as f64 * b as f64).sum();
        b2 * self.quad(dk) * UNIT * UNIT / 3.0
    }

    /// The per-channel MSE (8-bit units²) a colour error δbase adds at a
    /// texel of coefficients `k`: (Σ_c δbase_c²) · kᵀ G k · 255² / 3.
    pub fn color_mse(&self, k: &[f32; TERMS], dbase: &[f64; 3]) -> f64 {
        let k64 = k.map(f64::from);
        dbase.iter().map(|d| d * d).sum::<f64>() * self.quad(&k64) * UNIT * UNIT / 3.0
    }
}

/// Mean of b(l) b(l)ᵀ over explicit lights (x, y, z), normalised on read.
pub fn gram_of(lights: &[[f64; 3]]) -> [[f64; TERMS]; TERMS] {
    let mut g = [[0.0; TERMS]; TERMS];
    for l in lights {
        let n = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let b = basis(l[0] / n, l[1] / n);
        for i in 0..TERMS {
            for j in 0..TERMS {
                g[i][j] += b[i] * b[j];
            }
        }
    }
    let n = lights.len().max(1) as f64;
    g.map(|row| row.map(|v| v / n))
}

/// How a budget is shared by independent planes: plane j either takes its
/// `drop` cost (stored constant or absent: a fixed MSE) or is quantised
/// with error variance step²/12 weighted by `weight` (MSE per unit²
/// variance). The classic reverse water-filling: with a level θ, a plane
/// whose drop cost is ≤ θ is dropped, every other is quantised to MSE θ
/// (step_j² · weight_j = 12 θ, the same for all: the allocation that
/// minimises the summed log-steps, hence the rate, at high rate), and θ is
/// the largest level with Σ_j min(drop_j, θ) ≤ `total` (the budget, an MSE).
/// Returns θ; `f64::INFINITY` when dropping every plane fits the budget.
pub fn water_level(drop: &[f64], total: f64) -> f64 {
    let sum: f64 = drop.iter().sum();
    if sum <= total {
        return f64::INFINITY;
    }
    let mut sorted: Vec<f64> = drop.to_vec();
    sorted.sort_by(f64::total_cmp);
    // with the i smallest dropped, the rest (n − i) share what is left
    let mut dropped = 0.0;
    let n = sorted.len();
    for (i, &d) in sorted.iter().enumerate() {
        let theta = (total - dropped) / (n - i) as f64;
        if theta < d {
            return theta.max(0.0);
        }
        dropped += d;
    }
    // unreachable by the sum check, kept total for rounding
    total.max(0.0) / n.max(1) as f64
}

/// The uniform quantisation step whose error variance step²/12, weighted by
/// `weight`, is the MSE `theta`; infinite for a plane of no weight.
pub fn step_for(theta: f64, weight: f64) -> f64 {
    if weight <= 0.0 {
        f64::INFINITY
    } else {
        (12.0 * theta / weight).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{relight_float, FloatMaps, LightDir, Region};
    use rand::{Rng, SeedableRng};

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-300)
    }

    #[test]
    fn the_closed_form_is_the_mean_over_a_dense_hemisphere() {
        let g = gram();
        let brute = gram_of(&hemisphere_lights(4000, 16));
        for i in 0..TERMS {
            for j in 0..TERMS {
                if g[i][j] == 0.0 {
                    assert!(brute[i][j].abs() < 1e-12, "({i}, {j}) = {}", brute[i][j]);
                } else {
                    assert!(
                        rel(brute[i][j], g[i][j]) < 1e-6,
                        "({i}, {j}): {} vs {}",
                        brute[i][j],
                        g[i][j]
                    );
                }
            }
        }
        // and the whole hemisphere's moments at 0°, as a check of the algebra
        assert!((g[3][3] - 1.0 / 3.0).abs() < 0.05 && g[3][3] < 1.0 / 3.0);
        // lights by elevation/azimuth through the model's own parser agree
        let lights: Vec<[f64; 3]> = hemisphere_lights(50, 7)
            .iter()
            .map(|l| {
                let el = l[2].asin().to_degrees();
                let az = l[1].atan2(l[0]).to_degrees();
                let d = LightDir::from_azimuth_elevation(az, el).unwrap();
                [d.x, d.y, d.z]
            })
            .collect();
        assert!(lights
            .iter()
            .all(|l| l[2] >= MIN_ELEVATION_DEG.to_radians().sin() - 1e-12));
        let m = Metric::new();
        for i in 0..TERMS {
            let d: [f64; TERMS] = std::array::from_fn(|j| if i == j { 1.0 } else { 0.3 });
            let direct: f64 = (0..TERMS)
                .flat_map(|a| (0..TERMS).map(move |b| (a, b)))
                .map(|(a, b)| d[a] * g[a][b] * d[b])
                .sum();
            assert!(rel(m.quad(&d), direct) < 1e-12);
        }
    }

    /// Relit images of random texels and perturbations over the dense
    /// lights (and over random ones): their MSE is the metric's.
    #[test]
    fn relit_images_differ_by_the_metric() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(17);
        let dense: Vec<LightDir> = hemisphere_lights(400, 12)
            .iter()
            .map(|l| LightDir::new(l[0], l[1], l[2]).unwrap())
            .collect();
        let a = MIN_ELEVATION_DEG.to_radians().sin();
        let random: Vec<LightDir> = (0..40_000)
            .map(|_| {
                let z = a + (1.0 - a) * rng.gen::<f64>();
                let phi = rng.gen::<f64>() * std::f64::consts::TAU;
                let r = (1.0 - z * z).sqrt();
                LightDir::new(r * phi.cos(), r * phi.sin(), z).unwrap()
            })
            .collect();
        let m = Metric::new();
        let (w, h) = (4u32, 2u32);
        let n = (w * h) as usize;
        // f > 0 and base > 0 everywhere: no clamping, so the metric is exact
        let mut maps = FloatMaps::zeros(w, h);
        for t in 0..n {
            for c in 0..3 {
                maps.color[t * 3 + c] = rng.gen_range(0.3..1.0);
            }
            let k: [f32; TERMS] = [
                rng.gen_range(-0.1..0.1),
                rng.gen_range(-0.1..0.1),
                rng.gen_range(-0.1..0.1),
                rng.gen_range(-0.2..0.2),
                rng.gen_range(-0.2..0.2),
                rng.gen_range(0.5..0.7),
            ];
            maps.coef[t * TERMS..t * TERMS + TERMS].copy_from_slice(&k);
        }
        let mut coef_only = maps.clone();
        let mut color_only = maps.clone();
        let mut both = maps.clone();
        let (mut e_coef, mut e_color, mut e_both) = (0.0, 0.0, 0.0);
        for t in 0..n {
            let base: [f32; 3] = std::array::from_fn(|c| maps.color[t * 3 + c]);
            let k: [f32; TERMS] = std::array::from_fn(|j| maps.coef[t * TERMS + j]);
            let dk: [f32; TERMS] = std::array::from_fn(|_| rng.gen_range(-0.02..0.02));
            let db: [f32; 3] = std::array::from_fn(|_| rng.gen_range(-0.05..0.05));
            let k2: [f32; TERMS] = std::array::from_fn(|j| k[j] + dk[j]);
            let b2: [f32; 3] = std::array::from_fn(|c| base[c] + db[c]);
            // the metric of the values as stored (f32), as the relighter sees them
            let dk64: [f64; TERMS] = std::array::from_fn(|j| k2[j] as f64 - k[j] as f64);
            let db64: [f64; 3] = std::array::from_fn(|c| b2[c] as f64 - base[c] as f64);
            e_coef += m.coef_mse(&base, &dk64);
            e_color += m.color_mse(&k, &db64);
            e_both += m.texel_mse(&base, &k, &b2, &k2);
            assert!(rel(m.texel_mse(&base, &k, &base, &k2), m.coef_mse(&base, &dk64)) < 1e-9);
            assert!(rel(m.texel_mse(&base, &k, &b2, &k), m.color_mse(&k, &db64)) < 1e-9);
            coef_only.coef[t * TERMS..t * TERMS + TERMS].copy_from_slice(&k2);
            color_only.color[t * 3..t * 3 + 3].copy_from_slice(&b2);
            both.coef[t * TERMS..t * TERMS + TERMS].copy_from_slice(&k2);
            both.color[t * 3..t * 3 + 3].copy_from_slice(&b2);
        }
        let relit_mse = |lights: &[LightDir], other: &FloatMaps| -> f64 {
            let region = Region::full(w, h);
            let mut s = 0.0;
            for l in lights {
                let a = relight_float(&maps, region, l, 1.0).unwrap().rgb;
                let b = relight_float(other, region, l, 1.0).unwrap().rgb;
                s += a
                    .iter()
                    .zip(&b)
                    .map(|(&x, &y)| ((x as f64 - y as f64) * 255.0).powi(2))
                    .sum::<f64>();
            }
            s / (lights.len() * n * 3) as f64
        };
        let n = n as f64;
        for (what, other, metric) in [
            ("coefficients", &coef_only, e_coef / n),
            ("colour", &color_only, e_color / n),
            ("both", &both, e_both / n),
        ] {
            // dense lights: the quadrature's own error (~1e-6) plus the f32 relighting
            let dense_mse = relit_mse(&dense, other);
            assert!(
                rel(dense_mse, metric) < 1e-3,
                "{what}: dense {dense_mse} vs metric {metric}"
            );
            // random lights: Monte Carlo, 40 000 samples
            let random_mse = relit_mse(&random, other);
            assert!(
                rel(random_mse, metric) < 0.03,
                "{what}: random {random_mse} vs metric {metric}"
            );
        }
    }

    #[test]
    fn water_filling_shares_the_budget() {
        // everything fits: drop all
        assert_eq!(water_level(&[1.0, 2.0], 3.0), f64::INFINITY);
        // one cheap plane dropped, the other two share the rest
        let theta = water_level(&[0.5, 10.0, 10.0], 4.5);
        assert!((theta - 2.0).abs() < 1e-12, "{theta}");
        // none dropped: equal shares
        let theta = water_level(&[10.0, 10.0, 10.0], 3.0);
        assert!((theta - 1.0).abs() < 1e-12);
        // zero budget: nothing but free planes
        assert_eq!(water_level(&[0.0, 1.0], 0.0), 0.0);
        for drop in [[0.1, 0.7, 3.0, 9.0], [5.0, 5.0, 0.0, 1.0]] {
            for total in [0.05, 0.5, 2.0, 7.0] {
                let t = water_level(&drop, total);
                let used: f64 = drop.iter().map(|&d| d.min(t)).sum();
                assert!((used - total).abs() < 1e-9, "{drop:?} {total}: θ {t} uses {used}");
            }
        }
        // the step of a share: w · s²/12 = θ
        let s = step_for(0.25, 3.0);
        assert!((3.0 * s * s / 12.0 - 0.25).abs() < 1e-12);
        assert_eq!(step_for(1.0, 0.0), f64::INFINITY);
    }
}
