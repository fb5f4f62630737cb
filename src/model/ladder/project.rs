//! Projecting a ladder texel onto another basis: how a texture of any rung
//! reaches a reader that knows one fixed model (the relight web format's
//! HSH of order 3, which OpenLIME and relight-cli show; docs/INTERCHANGE.md).
//!
//! Every rung's relit colour is, per channel, one function of its basis
//! (docs/MODEL.md §3): C_c = e_cᵀ f(l) with the channel's lobe vector e_c =
//! base_c·k (rungs 1–2), base_c·d + s (rung 3) or K_c (rung 4). The
//! least-squares fit of C_c by a target basis t over the budget's hemisphere
//! of lights (elevation ≥ 10°, uniform in solid angle) is the fixed linear
//! map h_c = P e_c, P = G_tt⁻¹ G_tf, and the mean squared error it leaves
//! is exactly e_cᵀ R e_c with R = G_ff − G_tfᵀ P: no sampling per texel.
//! The fit is of the unclamped function (relume clamps at 0 after it, as a
//! viewer does); a rung already in the target basis maps exactly (P = I).

use nalgebra::DMatrix;

use super::basis::{Basis, LightBasis, MAX_TERMS};
use super::budget::cross_gram;
use super::{LadderError, Rung};

/// 8-bit units per value unit.
const UNIT: f64 = 255.0;

/// Channel `c`'s lobe vector of a texel of `rung` with coefficients `coefs`
/// (the rung's planes in storage order, docs/MODEL.md §3) into `out[..M]`.
#[inline]
pub fn channel_lobe(rung: Rung, coefs: &[f64], c: usize, out: &mut [f64]) {
    let m = rung.basis().terms();
    for (j, o) in out[..m].iter_mut().enumerate() {
        *o = match rung {
            Rung::Ptm | Rung::Lrgb(_) => coefs[c] * coefs[3 + j],
            Rung::TwoLobe(_) => coefs[c] * coefs[3 + j] + coefs[3 + m + j],
            Rung::Rgb(_) => coefs[c * m + j],
        };
    }
}

/// The least-squares map from one basis to another over the budget's
/// hemisphere, with the error it leaves.
#[derive(Clone, Debug)]
pub struct Projection {
    pub from: Basis,
    pub to: Basis,
    /// P, row-major N × M (N the target's terms, M the source's).
    p: Vec<f64>,
    /// R, row-major M × M (zero when the bases are one).
    r: Vec<f64>,
}

impl Projection {
    /// The projection of `from` onto `to`. Refused (never expected for the
    /// ladder's bases) when `to`'s Gram matrix is not positive definite.
    pub fn new(from: Basis, to: Basis) -> Result<Projection, LadderError> {
        let (m, n) = (from.terms(), to.terms());
        if from == to {
            let mut p = vec![0.0; n * m];
            for j in 0..m {
                p[j * m + j] = 1.0;
            }
            return Ok(Projection {
                from,
                to,
                p,
                r: vec![0.0; m * m],
            });
        }
        let g_tt = DMatrix::from_row_slice(n, n, &super::budget::gram(to));
        let g_tf = DMatrix::from_row_slice(n, m, &cross_gram(to, from));
        let g_ff = DMatrix::from_row_slice(m, m, &super::budget::gram(from));
        let chol = g_tt.cholesky().ok_or_else(|| {
            LadderError::BadProjection(format!(
                "the Gram matrix of {} is not positive definite",
                to.name()
            ))
        })?;
        let p = chol.solve(&g_tf);
        let r = &g_ff - g_tf.transpose() * &p;
        let rows = |a: &DMatrix<f64>| {
            (0..a.nrows())
                .flat_map(|i| (0..a.ncols()).map(move |j| (i, j)))
                .map(|(i, j)| a[(i, j)])
                .collect::<Vec<f64>>()
        };
        Ok(Projection {
            from,
            to,
            p: rows(&p),
            r: rows(&r),
        })
    }

    /// h = P e: the target coefficients of one channel's lobe vector `e` (M
    /// values) into `out[..N]`.
    #[inline]
    pub fn apply(&self, e: &[f64], out: &mut [f64]) {
        let (m, n) = (self.from.terms(), self.to.terms());
        for (i, o) in out[..n].iter_mut().enumerate() {
            *o = self.p[i * m..(i + 1) * m].iter().zip(e).map(|(a, b)| a * b).sum();
        }
    }

    /// eᵀ R e: the mean squared error (value units²) over the hemisphere
    /// that the projection leaves on one channel of lobe vector `e`.
    #[inline]
    pub fn residual(&self, e: &[f64]) -> f64 {
        let m = self.from.terms();
        let mut s = 0.0;
        for i in 0..m {
            let row = &self.r[i * m..(i + 1) * m];
            s += e[i] * row.iter().zip(e).map(|(a, b)| a * b).sum::<f64>();
        }
        // R is positive semi-definite: a negative value is rounding
        s.max(0.0)
    }

    /// A texel of `rung` (coefficients `coefs`, storage order) in the target
    /// basis: `out[3·j + c]` is term j of channel c (the web format's RGB
    /// plane order), and the texel's per-channel mean squared error in 8-bit
    /// units² is returned. `rung`'s basis must be [`Projection::from`].
    pub fn texel(&self, rung: Rung, coefs: &[f64], out: &mut [f64]) -> f64 {
        debug_assert_eq!(rung.basis(), self.from);
        let m = self.from.terms();
        let n = self.to.terms();
        let (mut e, mut h) = ([0.0; MAX_TERMS], [0.0; MAX_TERMS]);
        let mut mse = 0.0;
        for c in 0..3 {
            channel_lobe(rung, coefs, c, &mut e[..m]);
            self.apply(&e[..m], &mut h[..n]);
            for j in 0..n {
                out[3 * j + c] = h[j];
            }
            mse += self.residual(&e[..m]);
        }
        mse * UNIT * UNIT / 3.0
    }
}

/// The projections of every basis of the ladder onto one target basis: what
/// a reader of one fixed model needs for tiles of any rung.
#[derive(Clone, Debug)]
pub struct ProjectionSet {
    pub to: Basis,
    /// Indexed by the position of the source basis in [`Basis::ALL`].
    from: Vec<Projection>,
}

impl ProjectionSet {
    pub fn new(to: Basis) -> Result<ProjectionSet, LadderError> {
        let from = Basis::ALL
            .iter()
            .map(|&b| Projection::new(b, to))
            .collect::<Result<Vec<_>, LadderError>>()?;
        Ok(ProjectionSet { to, from })
    }

    /// The projection of `basis` onto the target.
    pub fn from(&self, basis: Basis) -> &Projection {
        let i = Basis::ALL
            .iter()
            .position(|&b| b == basis)
            .expect("every basis is in Basis::ALL");
        &self.from[i]
    }
}

/// What a projection costs on a set of texels: the per-channel mean squared
/// error over the hemisphere (8-bit units²), summed, and the worst texel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProjectionReport {
    /// Texels measured.
    pub texels: u64,
    /// Sum over texels of the per-channel mean squared error, 8-bit units².
    pub sum_mse: f64,
    /// The largest texel's RMSE, 8-bit units.
    pub worst_rmse: f64,
}

impl ProjectionReport {
    /// Adds one texel's per-channel mean squared error (8-bit units²).
    #[inline]
    pub fn add(&mut self, mse: f64) {
        self.texels += 1;
        self.sum_mse += mse;
        self.worst_rmse = self.worst_rmse.max(mse.sqrt());
    }

    /// The RMSE over texels and lights, 8-bit units (per channel).
    pub fn rmse(&self) -> f64 {
        if self.texels == 0 {
            0.0
        } else {
            (self.sum_mse / self.texels as f64).sqrt()
        }
    }

    /// Both reports' texels.
    pub fn merge(self, other: ProjectionReport) -> ProjectionReport {
        ProjectionReport {
            texels: self.texels + other.texels,
            sum_mse: self.sum_mse + other.sum_mse,
            worst_rmse: self.worst_rmse.max(other.worst_rmse),
        }
    }
}

/// Rung 1, the paper's model (C_c = base_c · kᵀb(l), b the biquadratic), of
/// a texel of any rung: the fall-back of every reader that knows only that
/// model (KTX2 and the engines, PTM, EXR and PNG maps; docs/INTERCHANGE.md).
///
/// Each channel's function is first projected onto the biquadratic (q_c =
/// P e_c, [`Projection`]); the three are then one colour times one
/// luminance at best in the G-metric: base ∝ the leading eigenvector v of
/// the 3 × 3 Gram matrix YᵀY of the channels (Y = Lᵀ[q_R q_G q_B], G = L
/// Lᵀ), cut at 0 and scaled to a largest channel of 1, and k = Σ_c base_c
/// q_c / Σ_c base_c², the exact minimiser for that colour. A rung-1 texel
/// comes back as itself (up to that scaling of its colour), with error 0
/// up to rounding.
#[derive(Clone, Debug)]
pub struct PtmFallback {
    to_biquadratic: ProjectionSet,
    /// Lᵀ, row-major 6 × 6 (G = L Lᵀ, the biquadratic's Gram matrix).
    lt: [[f64; 6]; 6],
}

impl PtmFallback {
    /// One fall-back for the process (its projections cost a quadrature
    /// over the hemisphere per basis, ~tens of ms: built once).
    pub fn shared() -> Result<&'static PtmFallback, LadderError> {
        static SHARED: std::sync::OnceLock<Result<PtmFallback, String>> = std::sync::OnceLock::new();
        SHARED
            .get_or_init(|| PtmFallback::new().map_err(|e| e.to_string()))
            .as_ref()
            .map_err(|e| LadderError::BadProjection(e.clone()))
    }

    pub fn new() -> Result<PtmFallback, LadderError> {
        let to_biquadratic = ProjectionSet::new(Basis::Biquadratic)?;
        let g = DMatrix::from_row_slice(6, 6, &super::budget::gram(Basis::Biquadratic));
        let chol = g.cholesky().ok_or_else(|| {
            LadderError::BadProjection("the biquadratic's Gram matrix is not positive definite".into())
        })?;
        let l = chol.l();
        let mut lt = [[0.0; 6]; 6];
        for (i, row) in lt.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = l[(j, i)];
            }
        }
        Ok(PtmFallback { to_biquadratic, lt })
    }

    /// |Lᵀ d|² = dᵀ G d.
    #[inline]
    fn quad(&self, d: &[f64; 6]) -> f64 {
        self.lt
            .iter()
            .map(|row| row.iter().zip(d).map(|(a, b)| a * b).sum::<f64>().powi(2))
            .sum()
    }

    /// The rung-1 colour and coefficients of a texel of `rung` (coefficients
    /// `coefs` in storage order) into `color` and `k`, and the per-channel
    /// mean squared error over the hemisphere it adds, 8-bit units².
    pub fn texel(&self, rung: Rung, coefs: &[f64], color: &mut [f64; 3], k: &mut [f64; 6]) -> f64 {
        let proj = self.to_biquadratic.from(rung.basis());
        let m = rung.basis().terms();
        let mut e = [0.0; MAX_TERMS];
        let mut q = [[0.0; 6]; 3];
        let mut residual = 0.0;
        for (c, qc) in q.iter_mut().enumerate() {
            channel_lobe(rung, coefs, c, &mut e[..m]);
            proj.apply(&e[..m], qc);
            residual += proj.residual(&e[..m]);
        }
        // Y = Lᵀ Q: its 3 × 3 Gram matrix is the channels' QᵀGQ
        let y = q.map(|qc| {
            self.lt
                .map(|row| row.iter().zip(&qc).map(|(a, b)| a * b).sum::<f64>())
        });
        let s: [[f64; 3]; 3] =
            std::array::from_fn(|i| std::array::from_fn(|j| (0..6).map(|r| y[i][r] * y[j][r]).sum::<f64>()));
        // the fit's own eigen-solver (sign: components summing to ≥ 0)
        let v = crate::model::fit::top_eigenvector(&s).map_or([0.0; 3], |v| v.map(|x| x.max(0.0)));
        let peak = v.iter().copied().fold(0.0, f64::max);
        if peak <= 0.0 || !peak.is_finite() {
            *color = [0.0; 3];
            *k = [0.0; 6];
            let energy: f64 = q.iter().map(|qc| self.quad(qc)).sum();
            return (residual + energy) * UNIT * UNIT / 3.0;
        }
        *color = v.map(|x| x / peak);
        let b2: f64 = color.iter().map(|b| b * b).sum();
        for (j, kj) in k.iter_mut().enumerate() {
            *kj = (0..3).map(|c| color[c] * q[c][j]).sum::<f64>() / b2;
        }
        let mut rank1 = 0.0;
        for c in 0..3 {
            let d = [0, 1, 2, 3, 4, 5].map(|j| q[c][j] - color[c] * k[j]);
            rank1 += self.quad(&d);
        }
        (residual + rank1) * UNIT * UNIT / 3.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::budget::hemisphere_lights;
    use rand::{Rng, SeedableRng};

    /// The projection against an independent least-squares fit of sampled
    /// relit values (nalgebra SVD over a dense set of hemisphere lights) and
    /// its residual against the sampled mean squared error.
    #[test]
    fn projection_is_the_least_squares_fit_over_the_hemisphere() {
        let lights = hemisphere_lights(120, 24);
        let mut rng = rand::rngs::SmallRng::seed_from_u64(15);
        for rung in [
            Rung::Ptm,
            Rung::Lrgb(Basis::Hsh16),
            Rung::TwoLobe(Basis::Hsh16),
            Rung::Rgb(Basis::Poly4),
        ] {
            let proj = Projection::new(rung.basis(), Basis::Hsh9).unwrap();
            let coefs: Vec<f64> = (0..rung.coefficients())
                .map(|_| rng.gen_range(-1.0..1.0))
                .collect();
            let mut out = [0.0; 27];
            let mse = proj.texel(rung, &coefs, &mut out);
            let m = rung.basis().terms();
            let t = DMatrix::from_fn(lights.len(), 9, |i, j| {
                Basis::Hsh9
                    .row(&crate::model::LightDir::new(lights[i][0], lights[i][1], lights[i][2]).unwrap())[j]
            });
            let mut sampled = 0.0;
            for c in 0..3 {
                let mut e = [0.0; MAX_TERMS];
                channel_lobe(rung, &coefs, c, &mut e[..m]);
                let y = nalgebra::DVector::from_fn(lights.len(), |i, _| {
                    let l = crate::model::LightDir::new(lights[i][0], lights[i][1], lights[i][2]).unwrap();
                    rung.basis()
                        .row(&l)
                        .iter()
                        .zip(&e[..m])
                        .map(|(a, b)| a * b)
                        .sum::<f64>()
                });
                let h = t.clone().svd(true, true).solve(&y, 1e-12).unwrap();
                for j in 0..9 {
                    assert!(
                        (h[j] - out[3 * j + c]).abs() < 2e-3 * (1.0 + h[j].abs()),
                        "{rung:?} c{c} H{j}: {} vs {}",
                        out[3 * j + c],
                        h[j]
                    );
                }
                sampled += (&t * &h - &y).norm_squared() / lights.len() as f64;
            }
            let sampled = sampled * UNIT * UNIT / 3.0;
            assert!(
                (mse - sampled).abs() <= 0.02 * sampled + 1e-9,
                "{rung:?}: {mse} vs sampled {sampled}"
            );
            assert!(mse > 0.0, "{rung:?}: another basis leaves an error");
        }
    }

    #[test]
    fn a_rung_in_the_target_basis_maps_exactly() {
        let proj = Projection::new(Basis::Hsh9, Basis::Hsh9).unwrap();
        let rung = Rung::Lrgb(Basis::Hsh9);
        let coefs: Vec<f64> = (0..12).map(|i| 0.1 * i as f64 - 0.3).collect();
        let mut out = [0.0; 27];
        assert_eq!(proj.texel(rung, &coefs, &mut out), 0.0);
        for c in 0..3 {
            for j in 0..9 {
                assert_eq!(out[3 * j + c], coefs[c] * coefs[3 + j]);
            }
        }
    }

    /// A rung-1 texel comes back as itself; another rung's fall-back error
    /// is the sampled mean squared difference of the two relit colours.
    #[test]
    fn the_ptm_fallback_keeps_rung_1_and_measures_the_others() {
        let fb = PtmFallback::new().unwrap();
        let (mut color, mut k) = ([0.0; 3], [0.0; 6]);
        let ptm = [0.4, 0.8, 0.2, 0.1, -0.2, 0.05, 0.3, 0.1, 0.6];
        let mse = fb.texel(Rung::Ptm, &ptm, &mut color, &mut k);
        assert!(mse < 1e-9, "{mse}");
        for c in 0..3 {
            for j in 0..6 {
                let (a, b) = (color[c] * k[j], ptm[c] * ptm[3 + j]);
                assert!((a - b).abs() < 1e-9, "c{c} k{j}: {a} vs {b}");
            }
        }
        assert_eq!(color[1], 1.0, "largest channel 1");
        let lights: Vec<crate::model::LightDir> = hemisphere_lights(200, 24)
            .iter()
            .map(|l| crate::model::LightDir::new(l[0], l[1], l[2]).unwrap())
            .collect();
        let mut rng = rand::rngs::SmallRng::seed_from_u64(16);
        for rung in [
            Rung::Lrgb(Basis::Hsh16),
            Rung::TwoLobe(Basis::Hsh16),
            Rung::Rgb(Basis::Hsh16),
        ] {
            let coefs: Vec<f64> = (0..rung.coefficients())
                .map(|_| rng.gen_range(0.0..1.0))
                .collect();
            let mse = fb.texel(rung, &coefs, &mut color, &mut k);
            let m = rung.basis().terms();
            let mut sampled = 0.0;
            for l in &lights {
                let fb_row = Basis::Biquadratic.row(l);
                let row = rung.basis().row(l);
                let kl: f64 = k.iter().zip(&fb_row).map(|(a, b)| a * b).sum();
                for c in 0..3 {
                    let mut e = [0.0; MAX_TERMS];
                    channel_lobe(rung, &coefs, c, &mut e[..m]);
                    let truth: f64 = e[..m].iter().zip(&row).map(|(a, b)| a * b).sum();
                    sampled += (truth - color[c] * kl).powi(2);
                }
            }
            let sampled = sampled / (3 * lights.len()) as f64 * UNIT * UNIT;
            assert!(
                (mse - sampled).abs() <= 0.02 * sampled + 1e-6,
                "{rung:?}: {mse} vs sampled {sampled}"
            );
            assert!(color.iter().all(|&c| (0.0..=1.0).contains(&c)), "{color:?}");
        }
    }
}
