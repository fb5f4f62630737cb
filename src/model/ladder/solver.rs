//! One light set's pseudo-inverse for any basis of the ladder, computed once.
//!
//! As `model::lightset` does for the biquadratic: A is N×M, row i = the
//! basis at light i; its SVD by one-sided Jacobi in f64 gives G⁺ = V Σ⁻² Vᵀ
//! over the singular values above `rcond · σ_max`, and P = G⁺ Aᵀ. A dropped
//! singular value removes one direction of coefficient space: the fit is then
//! the minimum-norm least-squares solution, and the report names the terms
//! the dropped direction mixes. Nothing here can produce a NaN from finite
//! lights: a zero matrix has rank 0 and P = 0.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::basis::LightBasis;
use super::LadderError;
use crate::model::lightset::jacobi_svd_any;
use crate::model::LightDir;

/// Relative tolerance under which singular values are dropped: the same 1e-6
/// as the biquadratic's `model::DEFAULT_RCOND` (condition numbers up to 10⁶
/// are kept; exact and round-off degeneracies are dropped).
pub const LADDER_RCOND: f64 = 1e-6;

/// One dropped direction of coefficient space.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DroppedTerms {
    /// The singular value that was dropped.
    pub singular_value: f64,
    /// The terms with a weight above 0.1 in the (unit) invisible direction.
    pub terms: Vec<String>,
}

/// What a light set supports in one basis, for the fit report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BasisConditioning {
    pub lights: usize,
    pub terms: usize,
    pub rank: usize,
    pub rcond: f64,
    /// σ_max / σ_min over the kept singular values (infinite at rank 0).
    pub condition_number: f64,
    /// All M singular values, largest first.
    pub singular_values: Vec<f64>,
    pub dropped: Vec<DroppedTerms>,
}

/// The pseudo-inverse of one light set in one basis.
#[derive(Clone, Debug)]
pub struct BasisSolver {
    terms: usize,
    /// P = G⁺Aᵀ in f32, column-major: column i (M values) weighs image i.
    pinv_cols: Vec<f32>,
    /// G = AᵀA (M×M, f64), the metric of the rank-1 colour split.
    gram: DMatrix<f64>,
    /// A (N×M) and P (M×N) in f64, for the hat matrix H = A·P of the
    /// cross-validation without refits (`cv`).
    design: DMatrix<f64>,
    pinv: DMatrix<f64>,
    conditioning: BasisConditioning,
}

impl BasisSolver {
    /// The solver of `lights` in `basis`; an empty light set is an error, a
    /// non-finite `rcond` means [`LADDER_RCOND`].
    pub fn new(basis: &dyn LightBasis, lights: &[LightDir], rcond: f64) -> Result<Self, LadderError> {
        if lights.is_empty() {
            return Err(LadderError::NoLights);
        }
        let rcond = if rcond.is_finite() && rcond > 0.0 {
            rcond
        } else {
            LADDER_RCOND
        };
        let (n, m) = (lights.len(), basis.terms());
        let rows: Vec<Vec<f64>> = lights.iter().map(|l| basis.row(l)).collect();
        let a = DMatrix::from_fn(n, m, |i, j| rows[i][j]);
        let (sv, v) = jacobi_svd_any(&a);
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by(|&p, &q| sv[q].total_cmp(&sv[p]));
        let sigma: Vec<f64> = order.iter().map(|&i| sv[i]).collect();
        let sigma_max = sigma.first().copied().unwrap_or(0.0);
        let threshold = rcond * sigma_max;
        let mut gram_pinv = DMatrix::<f64>::zeros(m, m);
        let mut dropped = Vec::new();
        let (mut rank, mut kept_min) = (0, f64::INFINITY);
        for (pos, &i) in order.iter().enumerate() {
            let s = sigma[pos];
            let col = v.column(i);
            if s > threshold && s > 0.0 {
                rank += 1;
                kept_min = kept_min.min(s);
                gram_pinv += col * col.transpose() / (s * s);
            } else {
                let terms = (0..m)
                    .filter(|&j| col[j].abs() > 0.1)
                    .map(|j| basis.term_name(j))
                    .collect();
                dropped.push(DroppedTerms {
                    singular_value: s,
                    terms,
                });
            }
        }
        let pinv = &gram_pinv * a.transpose();
        let pinv_cols = (0..n)
            .flat_map(|i| (0..m).map(move |j| (i, j)))
            .map(|(i, j)| pinv[(j, i)] as f32)
            .collect();
        Ok(BasisSolver {
            terms: m,
            pinv_cols,
            gram: a.transpose() * &a,
            pinv,
            conditioning: BasisConditioning {
                lights: n,
                terms: m,
                rank,
                rcond,
                condition_number: if rank > 0 {
                    sigma_max / kept_min
                } else {
                    f64::INFINITY
                },
                singular_values: sigma,
                dropped,
            },
            design: a,
        })
    }

    /// Number of basis terms M.
    pub fn terms(&self) -> usize {
        self.terms
    }

    /// Column i of the pseudo-inverse (the M weights of image i), f32.
    pub fn pinv_col(&self, i: usize) -> &[f32] {
        &self.pinv_cols[i * self.terms..(i + 1) * self.terms]
    }

    /// G = AᵀA.
    pub fn gram(&self) -> &DMatrix<f64> {
        &self.gram
    }

    /// The hat matrix H = A·A⁺ (N×N, f64): the fitted values at every light
    /// are H times the observed ones (the projector onto the kept column
    /// space of A).
    pub fn hat(&self) -> DMatrix<f64> {
        &self.design * &self.pinv
    }

    /// The basis row of light i (row i of A), f64.
    pub fn design_row(&self, i: usize) -> Vec<f64> {
        self.design.row(i).iter().copied().collect()
    }

    /// Every singular value was kept: the fit is the unique least-squares one.
    pub fn full_rank(&self) -> bool {
        self.conditioning.rank == self.terms
    }

    pub fn conditioning(&self) -> &BasisConditioning {
        &self.conditioning
    }
}

#[cfg(test)]
mod tests {
    use super::super::basis::Basis;
    use super::*;

    fn ring(n: usize, el: f64) -> Vec<LightDir> {
        (0..n)
            .map(|i| LightDir::from_azimuth_elevation(360.0 * i as f64 / n as f64, el).unwrap())
            .collect()
    }

    #[test]
    fn biquadratic_solver_equals_the_model_solver() {
        let mut lights = ring(9, 25.0);
        lights.extend(ring(7, 60.0));
        let ours = BasisSolver::new(&Basis::Biquadratic, &lights, LADDER_RCOND).unwrap();
        let theirs = crate::model::LightSolver::new(&lights, crate::model::DEFAULT_RCOND).unwrap();
        for i in 0..lights.len() {
            for (a, b) in ours.pinv_col(i).iter().zip(theirs.pinv_col_f32(i)) {
                assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} vs {b}");
            }
        }
        assert_eq!(ours.conditioning().rank, theirs.conditioning().rank);
    }

    #[test]
    fn one_ring_drops_hsh_terms_without_nan() {
        let s = BasisSolver::new(&Basis::Hsh16, &ring(24, 40.0), LADDER_RCOND).unwrap();
        let c = s.conditioning();
        assert!(c.rank < 16 && !c.dropped.is_empty(), "{c:?}");
        assert!(c.condition_number.is_finite());
        assert!((0..24).all(|i| s.pinv_col(i).iter().all(|v| v.is_finite())));
    }
}
