//! The per-texel rank-1 colour × luminance solve, [`LANES`] texels at once.

use super::*;

/// Texels solved at once; every step below is a loop over the lanes, which the
/// compiler turns into SIMD.
pub(crate) const LANES: usize = 8;
pub(crate) type Lanes = [f32; LANES];

pub(super) struct LaneSolution {
    pub(super) base: [Lanes; 3],
    pub(super) k: [Lanes; TERMS],
    pub(super) rss: Lanes,
    pub(super) fell_back: [bool; LANES],
}

/// Solves LANES texels from their accumulated per-channel coefficients (see
/// the module docs). `g` is the Gram matrix; `ambient` the photo's values.
pub(super) fn solve_lanes(
    k: &[[Lanes; TERMS]; 3],
    yy: &Lanes,
    g: &[[f64; TERMS]; TERMS],
    ambient: Option<&[Lanes; 3]>,
) -> LaneSolution {
    // Written as plain loops over the lanes so that LLVM vectorises them.
    // G k_c and S = Kᵀ G K in f64: for a near-degenerate light set (condition
    // number κ) the coefficients are ~κ times the data and Kᵀ G K ≈ |A K|²
    // cancels by ~κ², which in f32 left nothing of S beyond κ ≈ 10³ (a black
    // texel, found by tests/stability.rs). In f64 the error of S is that of K
    // itself, ~κ ε₃₂ |y|².
    let mut gk = [[[0f64; LANES]; TERMS]; 3];
    for c in 0..3 {
        for r in 0..TERMS {
            for m in 0..TERMS {
                let gv = g[r][m];
                for l in 0..LANES {
                    gk[c][r][l] += gv * k[c][m][l] as f64;
                }
            }
        }
    }
    // S = Kᵀ G K, symmetric, packed (00, 11, 22, 01, 02, 12)
    const PAIRS: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];
    let mut s64 = [[0f64; LANES]; 6];
    for (p, &(c, d)) in PAIRS.iter().enumerate() {
        for j in 0..TERMS {
            for l in 0..LANES {
                s64[p][l] += 0.5 * (k[c][j][l] as f64 * gk[d][j][l] + k[d][j][l] as f64 * gk[c][j][l]);
            }
        }
    }
    // the eigenvector only needs S's direction: scale by its trace into f32 range
    let mut s = [[0f32; LANES]; 6];
    for l in 0..LANES {
        let tr = s64[0][l] + s64[1][l] + s64[2][l];
        let inv = if tr > 0.0 && tr.is_finite() { 1.0 / tr } else { 0.0 };
        for p in 0..6 {
            s[p][l] = (s64[p][l] * inv) as f32;
        }
    }
    let mut base = top_eigenvector_lanes(&s);

    let mut fell_back = [false; LANES];
    if let Some(a) = ambient {
        for l in 0..LANES {
            let v = [a[0][l], a[1][l], a[2][l]];
            let m = v[0].max(v[1]).max(v[2]);
            if m > 1e-6 && v.iter().all(|x| x.is_finite()) {
                for c in 0..3 {
                    base[c][l] = v[c].max(0.0) / m;
                }
            } else {
                fell_back[l] = true;
            }
        }
    }
    let mut inv = [0f32; LANES];
    let mut n2 = [0f32; LANES];
    for l in 0..LANES {
        n2[l] = base[0][l] * base[0][l] + base[1][l] * base[1][l] + base[2][l] * base[2][l];
        inv[l] = if n2[l] > 0.0 { 1.0 / n2[l] } else { 0.0 };
    }
    // k_f = K base / n2, and (Σ_c base_c G k_c) = n2 · G k_f
    let mut kf = [[0f32; LANES]; TERMS];
    let mut kf64 = [[0f64; LANES]; TERMS];
    let mut gkf = [[0f64; LANES]; TERMS];
    for j in 0..TERMS {
        for c in 0..3 {
            for l in 0..LANES {
                kf64[j][l] += base[c][l] as f64 * k[c][j][l] as f64;
                gkf[j][l] += base[c][l] as f64 * gk[c][j][l];
            }
        }
    }
    let mut quad = [0f64; LANES];
    for j in 0..TERMS {
        for l in 0..LANES {
            kf64[j][l] *= inv[l] as f64;
            kf[j][l] = kf64[j][l] as f32;
            quad[l] += kf64[j][l] * gkf[j][l];
        }
    }
    // RSS = Σy² − n2 · k_fᵀ G k_f = Σy² − k_f · (n2 G k_f)
    let mut rss = [0f32; LANES];
    for l in 0..LANES {
        rss[l] = (yy[l] as f64 - quad[l]).max(0.0) as f32;
    }
    LaneSolution {
        base,
        k: kf,
        rss,
        fell_back,
    }
}

/// The top eigenvector of symmetric PSD 3×3 matrices (packed 00, 11, 22, 01, 02,
/// 12) by six squarings (S⁶⁴, renormalised by the trace each time), scaled so
/// the largest component is 1 and clamped at 0; zero for a zero matrix. The
/// error in direction is (λ₂/λ₁)⁶⁴, negligible unless the two top eigenvalues
/// are nearly equal, where the choice hardly changes the fit.
pub(super) fn top_eigenvector_lanes(s: &[Lanes; 6]) -> [Lanes; 3] {
    let mut m = *s;
    let normalise = |m: &mut [Lanes; 6]| {
        let mut inv = [0f32; LANES];
        for l in 0..LANES {
            let tr = m[0][l] + m[1][l] + m[2][l];
            inv[l] = if tr > 1e-30 && tr.is_finite() {
                1.0 / tr
            } else {
                0.0
            };
        }
        for e in m.iter_mut() {
            for l in 0..LANES {
                let v = e[l] * inv[l];
                // flush what would become denormal on the next squaring
                e[l] = if v.abs() < 1e-18 { 0.0 } else { v };
            }
        }
    };
    normalise(&mut m);
    for _ in 0..6 {
        let [a, b, c, d, e, f] = m; // 00 11 22 01 02 12
        for l in 0..LANES {
            m[0][l] = a[l] * a[l] + d[l] * d[l] + e[l] * e[l];
            m[1][l] = d[l] * d[l] + b[l] * b[l] + f[l] * f[l];
            m[2][l] = e[l] * e[l] + f[l] * f[l] + c[l] * c[l];
            m[3][l] = a[l] * d[l] + d[l] * b[l] + e[l] * f[l];
            m[4][l] = a[l] * e[l] + d[l] * f[l] + e[l] * c[l];
            m[5][l] = d[l] * e[l] + b[l] * f[l] + f[l] * c[l];
        }
        normalise(&mut m);
    }
    let mut out = [[0f32; LANES]; 3];
    for l in 0..LANES {
        let [a, b, c, d, e, f] = m.map(|x| x[l]);
        // the column with the largest diagonal entry is the best-conditioned copy of u
        let col = if a >= b && a >= c {
            [a, d, e]
        } else if b >= c {
            [d, b, f]
        } else {
            [e, f, c]
        };
        let sign = if col[0] + col[1] + col[2] < 0.0 { -1.0 } else { 1.0 };
        let col = col.map(|v| v * sign);
        let mx = col[0].max(col[1]).max(col[2]);
        if mx > 0.0 && mx.is_finite() {
            for ch in 0..3 {
                out[ch][l] = (col[ch] / mx).max(0.0);
            }
        }
    }
    out
}

/// The best rank-1 colour × luminance factor (base with max channel 1, k_f) of
/// [`LANES`] texels' per-channel models K (lane-major) in the metric `g`: the
/// fit's own solver, which the pyramid uses to re-factor averaged texels.
pub(crate) fn refactor_lanes(
    k: &[[Lanes; TERMS]; 3],
    g: &[[f64; TERMS]; TERMS],
) -> ([Lanes; 3], [Lanes; TERMS]) {
    let s = solve_lanes(k, &[0f32; LANES], g, None);
    (s.base, s.k)
}

/// Top eigenvector of a symmetric PSD 3×3 matrix by power iteration, its sign
/// chosen so the components sum to a non-negative value. None for a zero matrix.
pub(crate) fn top_eigenvector(s: &[[f64; 3]; 3]) -> Option<[f64; 3]> {
    let trace = s[0][0] + s[1][1] + s[2][2];
    if trace.is_nan() || trace <= 1e-30 || !trace.is_finite() {
        return None;
    }
    let c0 = (0..3).max_by(|&a, &b| s[a][a].total_cmp(&s[b][b])).unwrap_or(0);
    let mut v = [s[0][c0], s[1][c0], s[2][c0]];
    for _ in 0..64 {
        let w: [f64; 3] = std::array::from_fn(|r| s[r][0] * v[0] + s[r][1] * v[1] + s[r][2] * v[2]);
        let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        if n.is_nan() || n <= 0.0 {
            return None;
        }
        let w = w.map(|x| x / n);
        let change = (w[0] - v[0]).abs() + (w[1] - v[1]).abs() + (w[2] - v[2]).abs();
        v = w;
        if change < 1e-13 {
            break;
        }
    }
    if v[0] + v[1] + v[2] < 0.0 {
        v = v.map(|x| -x);
    }
    Some(v)
}
