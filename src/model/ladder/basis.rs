//! The luminance bases of the ladder: the paper's biquadratic, RTIViewer's
//! hemispherical harmonics (HSH) of order 3 and 4, and bivariate polynomials
//! of degree 3 and 4 in (lu, lv). Exact definitions and term orders:
//! docs/MODEL.md §2. Every basis is a function of (lu, lv) only, as the
//! biquadratic is (docs/CONVENTIONS.md): a light below the horizon relights
//! like its mirror image above it.

use std::f64::consts::PI;

use crate::model::basis as ptm;
use crate::model::LightDir;

/// Largest number of terms of any basis here (HSH order 4).
pub const MAX_TERMS: usize = 16;

/// A basis of functions of the light direction, in a fixed term order.
pub trait LightBasis {
    /// Number of terms M.
    fn terms(&self) -> usize;
    /// The basis row at projected light coordinates (lu, lv): `out[..M]`.
    fn row_into(&self, lu: f64, lv: f64, out: &mut [f64]);
    /// The name of term j, for reports of dropped directions.
    fn term_name(&self, j: usize) -> String;

    /// The basis row at a light, as a vector of M values.
    fn row(&self, l: &LightDir) -> Vec<f64> {
        let mut out = vec![0.0; self.terms()];
        self.row_into(l.x, l.y, &mut out);
        out
    }
}

/// The bases of the ladder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Basis {
    /// The paper's biquadratic [lu², lv², lu·lv, lu, lv, 1] (= `model::basis`).
    Biquadratic,
    /// RTIViewer's hemispherical harmonics H0…H8 (order 3).
    Hsh9,
    /// RTIViewer's hemispherical harmonics H0…H15 (order 4).
    Hsh16,
    /// All monomials lu^a·lv^b with a + b ≤ 3, the biquadratic's six first.
    Poly3,
    /// All monomials lu^a·lv^b with a + b ≤ 4, the biquadratic's six first.
    Poly4,
}

impl Basis {
    /// Every basis, in the order reports list them.
    pub const ALL: [Basis; 5] = [
        Basis::Biquadratic,
        Basis::Hsh9,
        Basis::Hsh16,
        Basis::Poly3,
        Basis::Poly4,
    ];

    /// The candidates for rung 2's higher-order luminance basis.
    pub const HIGHER: [Basis; 4] = [Basis::Hsh9, Basis::Hsh16, Basis::Poly3, Basis::Poly4];

    /// The basis' short name (`ptm`, `hsh9`, `hsh16`, `poly3`, `poly4`).
    pub fn name(self) -> &'static str {
        match self {
            Basis::Biquadratic => "ptm",
            Basis::Hsh9 => "hsh9",
            Basis::Hsh16 => "hsh16",
            Basis::Poly3 => "poly3",
            Basis::Poly4 => "poly4",
        }
    }

    /// The basis of a name of [`Basis::name`].
    pub fn from_name(name: &str) -> Option<Basis> {
        Basis::ALL.into_iter().find(|b| b.name() == name.trim())
    }
}

/// Exponents (a, b) of lu^a·lv^b of the polynomial bases, in term order: the
/// biquadratic's six in HP PTM order, then degree 3 by falling a, then degree
/// 4 by falling a.
pub const POLY_EXPONENTS: [(u32, u32); 15] = [
    (2, 0),
    (0, 2),
    (1, 1),
    (1, 0),
    (0, 1),
    (0, 0),
    (3, 0),
    (2, 1),
    (1, 2),
    (0, 3),
    (4, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 4),
];

/// cos θ of a light at (lu, lv) for the HSH: lz = √(1 − lu² − lv²), with θ
/// clamped to π/2 − 0.04 as RTIViewer clamps grazing lights.
fn hsh_cos_theta(lu: f64, lv: f64) -> f64 {
    let lz = (1.0 - lu * lu - lv * lv).max(0.0).sqrt();
    lz.max((PI / 2.0 - 0.04).cos())
}

/// The HSH row H0…H{terms−1} (RTIViewer's functions and normalisation).
fn hsh_row(terms: usize, lu: f64, lv: f64, h: &mut [f64]) {
    let c = hsh_cos_theta(lu, lv);
    let c2 = c * c;
    let s = (c - c2).max(0.0).sqrt();
    // cos/sin of φ, 2φ, 3φ without trigonometry; φ = 0 at the zenith, where
    // every φ-dependent term has a factor s = 0 anyway.
    let r = (lu * lu + lv * lv).sqrt();
    let (c1, s1) = if r > 0.0 { (lu / r, lv / r) } else { (1.0, 0.0) };
    let (c2p, s2p) = (c1 * c1 - s1 * s1, 2.0 * s1 * c1);
    let (c3p, s3p) = (c2p * c1 - s2p * s1, s2p * c1 + c2p * s1);
    h[0] = 1.0 / (2.0 * PI).sqrt();
    h[1] = (6.0 / PI).sqrt() * c1 * s;
    h[2] = (3.0 / (2.0 * PI)).sqrt() * (2.0 * c - 1.0);
    h[3] = (6.0 / PI).sqrt() * s1 * s;
    h[4] = (30.0 / PI).sqrt() * c2p * (c2 - c);
    h[5] = (30.0 / PI).sqrt() * c1 * (2.0 * c - 1.0) * s;
    h[6] = (5.0 / (2.0 * PI)).sqrt() * (1.0 - 6.0 * c + 6.0 * c2);
    h[7] = (30.0 / PI).sqrt() * s1 * (2.0 * c - 1.0) * s;
    h[8] = (30.0 / PI).sqrt() * s2p * (c2 - c);
    if terms > 9 {
        let s3 = s * s * s;
        let p = 1.0 - 5.0 * c + 5.0 * c2;
        h[9] = 2.0 * (35.0 / PI).sqrt() * c3p * s3;
        h[10] = (210.0 / PI).sqrt() * c2p * (2.0 * c - 1.0) * (c2 - c);
        h[11] = 2.0 * (21.0 / PI).sqrt() * c1 * s * p;
        h[12] = (7.0 / (2.0 * PI)).sqrt() * (-1.0 + 12.0 * c - 30.0 * c2 + 20.0 * c2 * c);
        h[13] = 2.0 * (21.0 / PI).sqrt() * s1 * s * p;
        h[14] = (210.0 / PI).sqrt() * s2p * (2.0 * c - 1.0) * (c2 - c);
        h[15] = 2.0 * (35.0 / PI).sqrt() * s3p * s3;
    }
}

impl LightBasis for Basis {
    fn terms(&self) -> usize {
        match self {
            Basis::Biquadratic => ptm::TERMS,
            Basis::Hsh9 => 9,
            Basis::Hsh16 => 16,
            Basis::Poly3 => 10,
            Basis::Poly4 => 15,
        }
    }

    fn row_into(&self, lu: f64, lv: f64, out: &mut [f64]) {
        match self {
            Basis::Biquadratic => out[..ptm::TERMS].copy_from_slice(&ptm::basis(lu, lv)),
            Basis::Hsh9 | Basis::Hsh16 => hsh_row(self.terms(), lu, lv, out),
            Basis::Poly3 | Basis::Poly4 => {
                for (o, &(a, b)) in out.iter_mut().zip(&POLY_EXPONENTS[..self.terms()]) {
                    *o = lu.powi(a as i32) * lv.powi(b as i32);
                }
            }
        }
    }

    fn term_name(&self, j: usize) -> String {
        match self {
            Basis::Biquadratic => ptm::TERM_NAMES[j].to_string(),
            Basis::Hsh9 | Basis::Hsh16 => format!("H{j}"),
            Basis::Poly3 | Basis::Poly4 => {
                let (a, b) = POLY_EXPONENTS[j];
                match (a, b) {
                    (0, 0) => "1".into(),
                    _ => format!("lu^{a}·lv^{b}"),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn biquadratic_is_the_paper_basis_bit_for_bit() {
        for (lu, lv) in [(0.5, -0.25), (0.0, 0.0), (-0.7, 0.3), (0.123, 0.987)] {
            let mut row = [0.0; 6];
            Basis::Biquadratic.row_into(lu, lv, &mut row);
            assert_eq!(row, ptm::basis(lu, lv));
        }
    }

    #[test]
    fn poly_bases_extend_the_biquadratic() {
        let mut row = [0.0; 15];
        Basis::Poly4.row_into(0.5, -0.25, &mut row);
        assert_eq!(row[..6], ptm::basis(0.5, -0.25));
        assert_eq!(row[6], 0.125);
        assert_eq!(row[9], -0.015625);
        assert_eq!(row[12], 0.25 * 0.0625);
        assert_eq!(Basis::Poly3.terms(), 10);
    }

    #[test]
    fn hsh_zenith_and_constant_term() {
        let mut h = [0.0; 16];
        Basis::Hsh16.row_into(0.0, 0.0, &mut h);
        assert!((h[0] - 1.0 / (2.0 * PI).sqrt()).abs() < 1e-15);
        // at the zenith c = 1, s = 0: only the m = 0 terms remain
        for j in [1, 3, 4, 5, 7, 8, 9, 10, 11, 13, 14, 15] {
            assert_eq!(h[j], 0.0, "H{j}");
        }
        assert!((h[2] - (3.0 / (2.0 * PI)).sqrt()).abs() < 1e-15);
        assert!((h[6] - (5.0 / (2.0 * PI)).sqrt()).abs() < 1e-15);
        assert!((h[12] - (7.0 / (2.0 * PI)).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn names_round_trip() {
        for b in Basis::ALL {
            assert_eq!(Basis::from_name(b.name()), Some(b));
        }
        assert_eq!(Basis::from_name("hsh27"), None);
    }
}
