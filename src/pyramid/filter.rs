//! The 2 × 2 reduction kernels (see the module docs of `pyramid` for which
//! children a parent averages).
//!
//! Refactor, per parent texel, in f32, eight parents at a time (the fit's own
//! SIMD solver, so levels and fit factor alike):
//! 1. K_c = mean over the children of base_c · k (the 18 per-channel
//!    coefficients; relit colour is linear in them, so this average is exact).
//! 2. S = Kᵀ G K (3 × 3), G = [`hemisphere_gram`]: Σ_cd of S is the squared
//!    size of the relit colour integrated over the hemisphere of lights.
//! 3. base = top eigenvector of S, scaled to max channel 1 (negative components
//!    clamped to 0, as in the fit); k = Σ_c base_c K_c / |base|² — the best
//!    luminance for that colour in any metric. base·kᵀ is then the best rank-1
//!    approximation of K in the G metric, i.e. the colour × luminance whose relit
//!    image is closest to the averaged children's over all lights.
//!
//! A texel whose children are all black (S = 0) gets base 0 and k 0.

use rayon::prelude::*;

use super::MipFilter;
use crate::model::fit::{refactor_lanes, LANES};
use crate::model::lightset::hemisphere_gram;
use crate::model::{FloatMaps, TERMS};

/// The children of parent (px, py) in a child level of size cw × ch: the x and
/// y ranges that exist.
#[inline]
fn children(px: usize, py: usize, cw: usize, ch: usize) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
    (2 * px..(2 * px + 2).min(cw), 2 * py..(2 * py + 2).min(ch))
}

/// Reduces interleaved values (`channels` per texel) by the equal-weight box
/// over the children that exist. Used for the naive filter and for measuring.
pub(crate) fn reduce_interleaved(values: &[f32], width: u32, height: u32, channels: usize) -> Vec<f32> {
    let (cw, ch) = (width as usize, height as usize);
    let (pw, ph) = (cw.div_ceil(2), ch.div_ceil(2));
    let mut out = vec![0f32; pw * ph * channels];
    out.par_chunks_mut(pw * channels)
        .enumerate()
        .for_each(|(py, row)| {
            let mut acc = vec![0f64; channels];
            for px in 0..pw {
                let (xs, ys) = children(px, py, cw, ch);
                let n = (xs.len() * ys.len()) as f64;
                acc.iter_mut().for_each(|a| *a = 0.0);
                for y in ys {
                    for x in xs.clone() {
                        let t = (y * cw + x) * channels;
                        for (a, v) in acc.iter_mut().zip(&values[t..t + channels]) {
                            *a += *v as f64;
                        }
                    }
                }
                for (o, a) in row[px * channels..(px + 1) * channels].iter_mut().zip(&acc) {
                    *o = (*a / n) as f32;
                }
            }
        });
    out
}

/// The next level of `child` with the given filter.
pub fn reduce_maps(child: &FloatMaps, filter: MipFilter) -> FloatMaps {
    let (pw, ph) = (child.width.div_ceil(2), child.height.div_ceil(2));
    match filter {
        MipFilter::Naive => FloatMaps {
            width: pw,
            height: ph,
            color: reduce_interleaved(&child.color, child.width, child.height, 3),
            coef: reduce_interleaved(&child.coef, child.width, child.height, TERMS),
        },
        MipFilter::Refactor => reduce_refactor(child),
    }
}

fn reduce_refactor(child: &FloatMaps) -> FloatMaps {
    let (cw, ch) = (child.width as usize, child.height as usize);
    let mut parent = FloatMaps::zeros(child.width.div_ceil(2), child.height.div_ceil(2));
    let pw = parent.width as usize;
    let gm = hemisphere_gram();
    let g: [[f64; TERMS]; TERMS] = std::array::from_fn(|r| std::array::from_fn(|c| gm[(r, c)]));
    parent
        .color
        .par_chunks_mut(pw * 3)
        .zip(parent.coef.par_chunks_mut(pw * TERMS))
        .enumerate()
        .for_each(|(py, (color_row, coef_row))| {
            // LANES parents at a time, so the re-factoring runs as SIMD
            for p0 in (0..pw).step_by(LANES) {
                let lanes = LANES.min(pw - p0);
                let mut k = [[[0f32; LANES]; TERMS]; 3];
                for l in 0..lanes {
                    let (xs, ys) = children(p0 + l, py, cw, ch);
                    let inv_n = 1.0 / (xs.len() * ys.len()) as f32;
                    for y in ys {
                        for x in xs.clone() {
                            let t = y * cw + x;
                            let base = &child.color[t * 3..t * 3 + 3];
                            let coef = &child.coef[t * TERMS..t * TERMS + TERMS];
                            for c in 0..3 {
                                let b = base[c] * inv_n;
                                for j in 0..TERMS {
                                    k[c][j][l] += b * coef[j];
                                }
                            }
                        }
                    }
                }
                let (base, kf) = refactor_lanes(&k, &g);
                for l in 0..lanes {
                    let px = p0 + l;
                    for c in 0..3 {
                        color_row[px * 3 + c] = base[c][l];
                    }
                    for j in 0..TERMS {
                        coef_row[px * TERMS + j] = kf[j][l];
                    }
                }
            }
        });
    parent
}

/// The next level of an RMS-residual map: sqrt of the mean of the children's squares.
pub fn reduce_residual(child: &[f32], width: u32, height: u32) -> Vec<f32> {
    let (cw, ch) = (width as usize, height as usize);
    let (pw, ph) = (cw.div_ceil(2), ch.div_ceil(2));
    let mut out = vec![0f32; pw * ph];
    out.par_chunks_mut(pw).enumerate().for_each(|(py, row)| {
        for (px, o) in row.iter_mut().enumerate() {
            let (xs, ys) = children(px, py, cw, ch);
            let n = (xs.len() * ys.len()) as f64;
            let mut sum = 0f64;
            for y in ys {
                for x in xs.clone() {
                    let v = child[y * cw + x] as f64;
                    sum += v * v;
                }
            }
            *o = (sum / n).sqrt() as f32;
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::fit::top_eigenvector;

    /// Reference: the best rank-1 colour × luminance of the per-channel model K in metric G, in f64
    /// with power iteration (independent of the SIMD solver).
    fn refactor(k: &[[f64; TERMS]; 3], g: &[[f64; TERMS]; TERMS]) -> ([f64; 3], [f64; TERMS]) {
        let gk: [[f64; TERMS]; 3] =
            std::array::from_fn(|c| std::array::from_fn(|r| (0..TERMS).map(|j| g[r][j] * k[c][j]).sum()));
        let mut s = [[0f64; 3]; 3];
        for c in 0..3 {
            for d in 0..3 {
                s[c][d] = (0..TERMS).map(|j| k[c][j] * gk[d][j]).sum();
            }
        }
        // symmetrise against round-off (top_eigenvector assumes a symmetric matrix)
        for c in 0..3 {
            for d in c + 1..3 {
                let m = 0.5 * (s[c][d] + s[d][c]);
                s[c][d] = m;
                s[d][c] = m;
            }
        }
        let base = top_eigenvector(&s)
            .map(|u| {
                let m = u[0].max(u[1]).max(u[2]);
                if m > 0.0 {
                    u.map(|v| (v / m).max(0.0))
                } else {
                    [0.0; 3]
                }
            })
            .unwrap_or([0.0; 3]);
        let n2 = base[0] * base[0] + base[1] * base[1] + base[2] * base[2];
        if !(n2 > 0.0 && n2.is_finite()) {
            return ([0.0; 3], [0.0; TERMS]);
        }
        let kf = std::array::from_fn(|j| (0..3).map(|c| base[c] * k[c][j]).sum::<f64>() / n2);
        (base, kf)
    }

    #[test]
    fn simd_refactor_matches_the_f64_reference_on_odd_sizes() {
        // 5×3: parents with 4, 2 and 1 children; colours and shading vary together
        let (w, h) = (5u32, 3u32);
        let mut child = FloatMaps::zeros(w, h);
        let mut seed = 0x9e37_79b9u32;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as f32 / u32::MAX as f32
        };
        for v in child.color.iter_mut() {
            *v = rnd();
        }
        for v in child.coef.iter_mut() {
            *v = rnd() * 2.0 - 1.0;
        }
        let parent = reduce_maps(&child, MipFilter::Refactor);
        assert_eq!((parent.width, parent.height), (3, 2));
        let gm = hemisphere_gram();
        let g: [[f64; TERMS]; TERMS] = std::array::from_fn(|r| std::array::from_fn(|c| gm[(r, c)]));
        for py in 0..2usize {
            for px in 0..3usize {
                let (xs, ys) = children(px, py, w as usize, h as usize);
                let n = (xs.len() * ys.len()) as f64;
                let mut k = [[0f64; TERMS]; 3];
                for y in ys {
                    for x in xs.clone() {
                        let t = y * w as usize + x;
                        for c in 0..3 {
                            for j in 0..TERMS {
                                k[c][j] +=
                                    child.color[t * 3 + c] as f64 * child.coef[t * TERMS + j] as f64 / n;
                            }
                        }
                    }
                }
                let (b, f) = refactor(&k, &g);
                let t = py * 3 + px;
                // compare the products base_c · k_j, which is what relighting sees
                for c in 0..3 {
                    for j in 0..TERMS {
                        let want = b[c] * f[j];
                        let got = (parent.color[t * 3 + c] * parent.coef[t * TERMS + j]) as f64;
                        assert!(
                            (got - want).abs() < 1e-4,
                            "parent {px},{py} c{c} j{j}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn refactor_of_a_rank1_model_is_exact() {
        let base = [0.25, 1.0, 0.5];
        let kf = [-0.3, -0.2, 0.05, 0.4, -0.1, 0.8];
        let k: [[f64; TERMS]; 3] = std::array::from_fn(|c| kf.map(|v| v * base[c]));
        let gm = hemisphere_gram();
        let g = std::array::from_fn(|r| std::array::from_fn(|c| gm[(r, c)]));
        let (b, f) = refactor(&k, &g);
        for c in 0..3 {
            assert!((b[c] - base[c]).abs() < 1e-12, "{b:?}");
        }
        for j in 0..TERMS {
            assert!((f[j] - kf[j]).abs() < 1e-12, "{f:?}");
        }
        assert_eq!(refactor(&[[0.0; TERMS]; 3], &g), ([0.0; 3], [0.0; TERMS]));
    }

    #[test]
    fn residual_is_rms_of_existing_children() {
        // 3×1: parent 0 has children 0,1; parent 1 has child 2 only
        let r = reduce_residual(&[3.0, 4.0, 2.0], 3, 1);
        assert_eq!(r.len(), 2);
        assert!((r[0] - (12.5f32).sqrt()).abs() < 1e-6);
        assert_eq!(r[1], 2.0);
    }
}
