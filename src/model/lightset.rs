//! The light matrix of one light set and its pseudo-inverse, computed once.
//!
//! A is N×6, row i = basis(l_i). Its SVD (f64, one-sided Jacobi) gives the pseudo-inverse
//! P = V Σ⁺ Uᵀ and the Gram pseudo-inverse G⁺ = V Σ⁻² Vᵀ, where singular values
//! below `rcond · σ_max` are dropped. Dropping a singular value removes one
//! direction of coefficient space; the fit then returns the minimum-norm solution
//! of the supported terms, and the report names the terms that the dropped
//! directions mix (e.g. one elevation ring: lu² + lv² − sin²θ · 1 is invisible).
//!
//! Streaming applies P one image at a time: k = P y = Σ_i P[:, i] · y_i, so each
//! image adds its column of P times its value to every texel's coefficients,
//! and no image is needed twice. Accumulating k (rather than Aᵀy and solving
//! with G⁺ at the end) keeps the f32 accumulation error at ~√N · ε · |k|
//! instead of amplifying it by G⁺'s condition number.

use nalgebra::{DMatrix, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use super::basis::{LightDir, TERMS, TERM_NAMES};
use super::ModelError;

/// Default relative tolerance under which singular values are dropped.
///
/// 1e-6 keeps every light set whose terms are separable at all (condition
/// numbers up to 10⁶, where 8-bit noise is amplified at most ~10⁶/√N) and drops
/// exact or round-off-level degeneracies such as a single elevation ring.
pub const DEFAULT_RCOND: f64 = 1e-6;

/// One dropped direction of coefficient space, as a report can show it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DroppedDirection {
    /// The singular value that was dropped.
    pub singular_value: f64,
    /// The (unit) coefficient-space direction the light set cannot see.
    pub direction: [f64; TERMS],
    /// The terms with a weight above 0.1 in that direction: they are inseparable.
    pub terms: Vec<String>,
}

/// What the light set supports, for the fit report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conditioning {
    pub lights: usize,
    pub rank: usize,
    pub rcond: f64,
    /// σ_max / σ_min over the kept singular values.
    pub condition_number: f64,
    /// All six singular values, largest first.
    pub singular_values: Vec<f64>,
    pub dropped: Vec<DroppedDirection>,
    /// Sorted, de-duplicated names of the terms involved in dropped directions.
    pub dropped_terms: Vec<String>,
}

/// The pseudo-inverse of one light set, ready to be applied to every texel.
#[derive(Clone, Debug)]
pub struct LightSolver {
    lights: Vec<LightDir>,
    /// Columns of the pseudo-inverse P = G⁺Aᵀ in f32: image i's texel values are
    /// multiplied by column i and added to the texel's coefficients.
    pinv_cols_f32: Vec<[f32; TERMS]>,
    /// G⁺ = V Σ⁻² Vᵀ over the kept singular values.
    gram_pinv: SMatrix<f64, TERMS, TERMS>,
    /// G = AᵀA.
    gram: SMatrix<f64, TERMS, TERMS>,
    conditioning: Conditioning,
}

impl LightSolver {
    /// Builds the solver; fails only for an empty light set.
    pub fn new(lights: &[LightDir], rcond: f64) -> Result<Self, ModelError> {
        if lights.is_empty() {
            return Err(ModelError::NoLights);
        }
        let rcond = if rcond.is_finite() && rcond > 0.0 {
            rcond
        } else {
            DEFAULT_RCOND
        };
        let n = lights.len();
        let a = DMatrix::from_fn(n, TERMS, |i, j| lights[i].basis()[j]);
        // One-sided Jacobi, not nalgebra's bidiagonal SVD: for light sets with
        // an exact degeneracy and a repeated singular value (any single ring
        // of lights: a zero σ and a symmetric pair), nalgebra 0.33 returned
        // vectors off by up to 1e-2, so the "least-squares" fit missed the
        // normal equations by as much (tests/stability.rs found it). Jacobi is
        // accurate to round-off in every singular vector and works for N < 6
        // too (the missing rows are zero columns of the rotated matrix).
        let (sv, v) = jacobi_svd(&a);
        let mut order: Vec<usize> = (0..TERMS).collect();
        order.sort_by(|&p, &q| sv[q].total_cmp(&sv[p]));
        let sigma: Vec<f64> = order.iter().map(|&i| sv[i]).collect();
        let sigma_max = sigma.first().copied().unwrap_or(0.0);
        let threshold = rcond * sigma_max;

        let mut gram_pinv = SMatrix::<f64, TERMS, TERMS>::zeros();
        let mut dropped = Vec::new();
        let mut kept_min = f64::INFINITY;
        let mut rank = 0;
        for (pos, &i) in order.iter().enumerate() {
            let s = sigma[pos];
            let v: SVector<f64, TERMS> = SVector::from_fn(|j, _| v[(j, i)]);
            if s > threshold && s > 0.0 {
                rank += 1;
                kept_min = kept_min.min(s);
                gram_pinv += v * v.transpose() / (s * s);
            } else {
                // Make the direction's sign canonical: largest component positive.
                let big = (0..TERMS)
                    .max_by(|&p, &q| v[p].abs().total_cmp(&v[q].abs()))
                    .unwrap_or(0);
                let sign = if v[big] < 0.0 { -1.0 } else { 1.0 };
                let direction: [f64; TERMS] = std::array::from_fn(|j| sign * v[j]);
                let terms = (0..TERMS)
                    .filter(|&j| direction[j].abs() > 0.1)
                    .map(|j| TERM_NAMES[j].to_string())
                    .collect();
                dropped.push(DroppedDirection {
                    singular_value: s,
                    direction,
                    terms,
                });
            }
        }
        let mut dropped_terms: Vec<String> = Vec::new();
        for j in 0..TERMS {
            if dropped.iter().any(|d| d.direction[j].abs() > 0.1) {
                dropped_terms.push(TERM_NAMES[j].to_string());
            }
        }
        let gram_dyn = a.transpose() * &a;
        let gram = SMatrix::<f64, TERMS, TERMS>::from_fn(|r, c| gram_dyn[(r, c)]);
        let condition_number = if rank > 0 {
            sigma_max / kept_min
        } else {
            f64::INFINITY
        };
        let pinv_cols_f32 = lights
            .iter()
            .map(|l| {
                let row = l.basis();
                std::array::from_fn(|r| (0..TERMS).map(|c| gram_pinv[(r, c)] * row[c]).sum::<f64>() as f32)
            })
            .collect();
        Ok(LightSolver {
            lights: lights.to_vec(),
            pinv_cols_f32,
            gram_pinv,
            gram,
            conditioning: Conditioning {
                lights: n,
                rank,
                rcond,
                condition_number,
                singular_values: sigma,
                dropped,
                dropped_terms,
            },
        })
    }

    pub fn lights(&self) -> &[LightDir] {
        &self.lights
    }

    /// Column i of the pseudo-inverse in f32: the weights of image i.
    pub fn pinv_col_f32(&self, i: usize) -> &[f32; TERMS] {
        &self.pinv_cols_f32[i]
    }

    pub fn gram(&self) -> &SMatrix<f64, TERMS, TERMS> {
        &self.gram
    }

    pub fn gram_pinv(&self) -> &SMatrix<f64, TERMS, TERMS> {
        &self.gram_pinv
    }

    /// G⁺ in f32, row-major, for the per-texel solve.
    pub fn gram_pinv_f32(&self) -> [[f32; TERMS]; TERMS] {
        std::array::from_fn(|r| std::array::from_fn(|c| self.gram_pinv[(r, c)] as f32))
    }

    pub fn conditioning(&self) -> &Conditioning {
        &self.conditioning
    }

    /// The pseudo-inverse P (6×N, f64): k = P y. Used by references and tests.
    pub fn pinv(&self) -> DMatrix<f64> {
        let n = self.lights.len();
        DMatrix::from_fn(TERMS, n, |r, i| {
            let row = self.lights[i].basis();
            (0..TERMS).map(|c| self.gram_pinv[(r, c)] * row[c]).sum()
        })
    }
}

/// The singular values and right singular vectors (columns of V) of the N×6
/// matrix `a`: [`jacobi_svd_any`] in fixed-size form.
fn jacobi_svd(a: &DMatrix<f64>) -> ([f64; TERMS], SMatrix<f64, TERMS, TERMS>) {
    let (sigma, v) = jacobi_svd_any(a);
    (
        std::array::from_fn(|j| sigma[j]),
        SMatrix::<f64, TERMS, TERMS>::from_fn(|r, c| v[(r, c)]),
    )
}

/// The singular values and right singular vectors (columns of V) of any N×M
/// matrix `a` (also N < M), by one-sided (Hestenes) Jacobi: rotate pairs of
/// columns of a copy of `a` until all are orthogonal; the column norms are
/// then the singular values and the accumulated rotations V. Unordered;
/// accurate to round-off in every singular vector, also for repeated and
/// zero singular values (where nalgebra's bidiagonal SVD was not). Shared
/// with the model ladder's bases (`model::ladder::solver`).
pub(crate) fn jacobi_svd_any(a: &DMatrix<f64>) -> (Vec<f64>, DMatrix<f64>) {
    let (rows, m) = a.shape();
    let mut u = a.clone();
    let mut v = DMatrix::<f64>::identity(m, m);
    for _sweep in 0..80 {
        let mut rotated = false;
        for p in 0..m {
            for q in p + 1..m {
                let (mut alpha, mut beta, mut gamma) = (0f64, 0f64, 0f64);
                for i in 0..rows {
                    let (x, y) = (u[(i, p)], u[(i, q)]);
                    alpha += x * x;
                    beta += y * y;
                    gamma += x * y;
                }
                if gamma == 0.0 || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                for i in 0..rows {
                    let (x, y) = (u[(i, p)], u[(i, q)]);
                    u[(i, p)] = c * x - s * y;
                    u[(i, q)] = s * x + c * y;
                }
                for i in 0..m {
                    let (x, y) = (v[(i, p)], v[(i, q)]);
                    v[(i, p)] = c * x - s * y;
                    v[(i, q)] = s * x + c * y;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    ((0..m).map(|j| u.column(j).norm()).collect(), v)
}

/// The Gram matrix of the basis over the upper hemisphere, uniform in solid
/// angle: the metric in which "error over all lights" is measured when no light
/// set is given (mip filtering, imported textures). Closed form: for a unit
/// vector uniform on the hemisphere, E[lu²] = E[lv²] = 1/3, E[lu⁴] = E[lv⁴] = 1/5,
/// E[lu² lv²] = 1/15, odd moments vanish.
pub fn hemisphere_gram() -> SMatrix<f64, TERMS, TERMS> {
    let mut g = SMatrix::<f64, TERMS, TERMS>::zeros();
    let (m2, m4, m22) = (1.0 / 3.0, 1.0 / 5.0, 1.0 / 15.0);
    // order: lu², lv², lu·lv, lu, lv, 1
    g[(0, 0)] = m4;
    g[(1, 1)] = m4;
    g[(0, 1)] = m22;
    g[(1, 0)] = m22;
    g[(2, 2)] = m22;
    g[(3, 3)] = m2;
    g[(4, 4)] = m2;
    g[(5, 5)] = 1.0;
    g[(0, 5)] = m2;
    g[(5, 0)] = m2;
    g[(1, 5)] = m2;
    g[(5, 1)] = m2;
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(n: usize, elevation_deg: f64) -> Vec<LightDir> {
        (0..n)
            .map(|i| LightDir::from_azimuth_elevation(360.0 * i as f64 / n as f64, elevation_deg).unwrap())
            .collect()
    }

    #[test]
    fn pinv_solves_an_exact_system() {
        let mut lights = ring(8, 30.0);
        lights.extend(ring(8, 60.0));
        lights.push(LightDir::new(0.0, 0.0, 1.0).unwrap());
        let s = LightSolver::new(&lights, DEFAULT_RCOND).unwrap();
        assert_eq!(s.conditioning().rank, 6);
        let k = [0.3, -0.2, 0.1, 0.5, -0.4, 0.7];
        let y: Vec<f64> = lights
            .iter()
            .map(|l| l.basis().iter().zip(&k).map(|(b, c)| b * c).sum())
            .collect();
        let p = s.pinv();
        for (r, want) in k.iter().enumerate() {
            let got: f64 = (0..lights.len()).map(|i| p[(r, i)] * y[i]).sum();
            assert!((got - want).abs() < 1e-12, "k{r}: {got} vs {want}");
        }
    }

    #[test]
    fn single_ring_drops_the_radial_direction() {
        let s = LightSolver::new(&ring(12, 40.0), DEFAULT_RCOND).unwrap();
        let c = s.conditioning();
        assert_eq!(c.rank, 5);
        assert_eq!(c.dropped_terms, vec!["lu²", "lv²", "1"]);
        // the invisible direction is lu² + lv² − cos²(40°)·1, up to scale
        let d = c.dropped[0].direction;
        let cos2 = 40f64.to_radians().cos().powi(2);
        assert!((d[0] - d[1]).abs() < 1e-9 && (d[5] / d[0] + cos2).abs() < 1e-9);
    }

    #[test]
    fn rings_solve_the_normal_equations() {
        // A single ring has a zero singular value and a repeated pair; the fit
        // must still be least squares: Aᵀ(A P y − y) = 0.
        for (n, el) in [(5, 38.13), (8, 69.4), (12, 27.0), (7, 39.0)] {
            let lights = ring(n, el);
            let s = LightSolver::new(&lights, DEFAULT_RCOND).unwrap();
            assert_eq!(s.conditioning().rank, 5);
            let a = DMatrix::from_fn(n, TERMS, |i, j| lights[i].basis()[j]);
            let y = nalgebra::DVector::from_fn(n, |i, _| ((i as f64) * 0.37).sin().abs());
            let k = s.pinv() * &y;
            let normal = a.transpose() * (&a * &k - &y);
            assert!(normal.amax() < 1e-12, "ring {n}@{el}: {normal}");
            // and k has no component along the invisible direction
            let d = s.conditioning().dropped[0].direction;
            let along: f64 = (0..TERMS).map(|j| d[j] * k[j]).sum();
            assert!(along.abs() < 1e-12);
        }
    }

    #[test]
    fn fewer_than_six_lights_gives_rank_n() {
        let s = LightSolver::new(&ring(4, 45.0), DEFAULT_RCOND).unwrap();
        assert!(s.conditioning().rank <= 4);
        assert_eq!(s.conditioning().singular_values.len(), 6);
        assert!(LightSolver::new(&[], DEFAULT_RCOND).is_err());
    }

    #[test]
    fn hemisphere_gram_matches_monte_carlo() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        let mut g = SMatrix::<f64, TERMS, TERMS>::zeros();
        let n = 200_000;
        for _ in 0..n {
            // uniform on the hemisphere: z uniform in [0,1], azimuth uniform
            let z: f64 = rng.gen();
            let phi: f64 = rng.gen::<f64>() * std::f64::consts::TAU;
            let r = (1.0 - z * z).sqrt();
            let b = super::super::basis::basis(r * phi.cos(), r * phi.sin());
            for i in 0..TERMS {
                for j in 0..TERMS {
                    g[(i, j)] += b[i] * b[j] / n as f64;
                }
            }
        }
        let h = hemisphere_gram();
        assert!((g - h).abs().max() < 5e-3, "{g} vs {h}");
    }
}
