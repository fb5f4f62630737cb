//! Fitting any rung from N observations per texel, and the f32 evaluator.
//!
//! One pass over the images accumulates, per texel and channel, the
//! least-squares coefficients K_c = P y_c in the rung's basis (P the light
//! set's pseudo-inverse, [`BasisSolver`]): image i adds column i of P times
//! its value, so no image is needed twice. Everything after is per texel and
//! exact least squares, because every rung is linear in K once the base
//! colour is fixed (docs/MODEL.md §3):
//!
//! - base: the ambient photo's colour, or the best rank-1 colour × luminance
//!   factor of K in the light set's metric G = AᵀA (top eigenvector of
//!   Kᵀ G K, as `model::fit` does), scaled so its largest channel is 1;
//! - rungs 1 and 2: k = K·base / |base|² (the least-squares luminance);
//! - rung 3: in the orthonormal colour frame e1 = base/|base|, e2 = the part
//!   of white orthogonal to e1, the model's e1 component is any function of
//!   the basis and its e2 component is the specular alone, and it has no e3
//!   component; so the joint least squares splits into g1 = K·e1 and
//!   g2 = K·e2, re-expressed as f_s = g2 / (√3 ν) and
//!   f_d = (g1 − (w·e1) g2 / ν) / |base| (w = white/√3, ν = |w − (w·e1)e1|);
//! - rung 4: K itself.

use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::basis::LightBasis;
use super::solver::{BasisConditioning, BasisSolver, LADDER_RCOND};
use super::{LadderError, Rung};
use crate::model::fit::top_eigenvector;
use crate::model::LightDir;

/// Below this ν (the base's distance from grey, as the sine of its angle to
/// white) rung 3's specular cannot be told from the diffuse by colour: the
/// texel's specular is absorbed into f_d (exactly, as the model then is
/// rung 2's) and the report counts it.
pub const GREY_NU: f64 = 1e-3;

/// The captured values: N images of width × height RGB texels (interleaved,
/// row 0 at the top), one per light, and optionally the ambient photo.
#[derive(Clone, Debug)]
pub struct Observations<'a> {
    width: u32,
    height: u32,
    lights: &'a [LightDir],
    images: Vec<&'a [f32]>,
    ambient: Option<&'a [f32]>,
}

impl<'a> Observations<'a> {
    /// Checks counts and sizes (nothing is allocated from them).
    pub fn new(
        width: u32,
        height: u32,
        lights: &'a [LightDir],
        images: Vec<&'a [f32]>,
        ambient: Option<&'a [f32]>,
    ) -> Result<Self, LadderError> {
        if lights.is_empty() {
            return Err(LadderError::NoLights);
        }
        if width == 0 || height == 0 {
            return Err(LadderError::EmptyImage);
        }
        if images.len() != lights.len() {
            return Err(LadderError::CountMismatch {
                lights: lights.len(),
                images: images.len(),
            });
        }
        let expected = width as usize * height as usize * 3;
        for (index, img) in images.iter().chain(ambient.iter()).enumerate() {
            if img.len() != expected {
                return Err(LadderError::ImageLength {
                    index,
                    expected,
                    found: img.len(),
                });
            }
        }
        Ok(Observations {
            width,
            height,
            lights,
            images,
            ambient,
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn lights(&self) -> &[LightDir] {
        self.lights
    }

    /// Image i (RGB interleaved).
    pub fn image(&self, i: usize) -> &[f32] {
        self.images[i]
    }

    pub fn has_ambient(&self) -> bool {
        self.ambient.is_some()
    }
}

/// Where the base colour of rungs 1–3 comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BaseColour {
    /// The best rank-1 colour × luminance factor of the rung's per-channel fit.
    #[default]
    Fitted,
    /// The ambient photo's colour (texels where it is black fall back to fitted).
    Ambient,
}

/// Options of a ladder fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitOptions {
    pub base: BaseColour,
    /// Relative singular-value threshold ([`LADDER_RCOND`]).
    pub rcond: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            base: BaseColour::Fitted,
            rcond: LADDER_RCOND,
        }
    }
}

/// A rectangle of texels, every `stride`-th in each direction (1: all).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TexelSet {
    pub x0: u32,
    pub y0: u32,
    pub width: u32,
    pub height: u32,
    pub stride: u32,
}

impl TexelSet {
    /// Every texel of a width × height image.
    pub fn full(width: u32, height: u32) -> TexelSet {
        TexelSet::region(0, 0, width, height)
    }

    /// Every texel of a rectangle.
    pub fn region(x0: u32, y0: u32, width: u32, height: u32) -> TexelSet {
        TexelSet {
            x0,
            y0,
            width,
            height,
            stride: 1,
        }
    }

    /// The same rectangle, every `stride`-th texel (0 counts as 1).
    pub fn strided(self, stride: u32) -> TexelSet {
        TexelSet {
            stride: stride.max(1),
            ..self
        }
    }

    /// Texels per row of the set.
    pub fn cols(&self) -> usize {
        self.width.div_ceil(self.stride.max(1)) as usize
    }

    /// Rows of the set.
    pub fn rows(&self) -> usize {
        self.height.div_ceil(self.stride.max(1)) as usize
    }

    /// Number of texels.
    pub fn len(&self) -> usize {
        self.cols() * self.rows()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Image coordinates of the set's texel (col, row).
    pub fn texel(&self, col: usize, row: usize) -> (u32, u32) {
        let s = self.stride.max(1);
        (self.x0 + col as u32 * s, self.y0 + row as u32 * s)
    }

    fn check(&self, width: u32, height: u32) -> Result<(), LadderError> {
        let inside = self.x0.checked_add(self.width).is_some_and(|e| e <= width)
            && self.y0.checked_add(self.height).is_some_and(|e| e <= height);
        if self.is_empty() || !inside {
            return Err(LadderError::BadTexelSet(format!(
                "{}×{} at ({}, {}) stride {} in a {width}×{height} image",
                self.width, self.height, self.x0, self.y0, self.stride
            )));
        }
        Ok(())
    }
}

/// A fitted rung on a texel set: `coefs` holds [`Rung::coefficients`] f32 per
/// texel, texels row by row, in the layout of docs/MODEL.md §3:
/// rungs 1–2 [base_R, base_G, base_B, k_0 … k_{M−1}]; rung 3 [base_R, base_G,
/// base_B, d_0 … d_{M−1}, s_0 … s_{M−1}]; rung 4 [R_0 … R_{M−1}, G_0 …, B_0 …].
#[derive(Clone, Debug, PartialEq)]
pub struct LadderMaps {
    pub rung: Rung,
    pub set: TexelSet,
    pub coefs: Vec<f32>,
}

/// The basis row of `rung` at a light, in f32 for the evaluator.
pub fn basis_row_f32(rung: Rung, l: &LightDir) -> Vec<f32> {
    rung.basis().row(l).into_iter().map(|v| v as f32).collect()
}

/// The relit RGB of one texel's coefficients `c` at basis row `b` (f32),
/// clamped at 0 as relume's relighter is.
#[inline]
pub fn eval_texel(rung: Rung, c: &[f32], b: &[f32]) -> [f32; 3] {
    let m = b.len();
    let dot = |k: &[f32]| k.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
    match rung {
        Rung::Ptm | Rung::Lrgb(_) => {
            let f = dot(&c[3..3 + m]);
            [0, 1, 2].map(|ch| (c[ch] * f).max(0.0))
        }
        Rung::TwoLobe(_) => {
            let (fd, fs) = (dot(&c[3..3 + m]), dot(&c[3 + m..3 + 2 * m]));
            [0, 1, 2].map(|ch| (c[ch] * fd + fs).max(0.0))
        }
        Rung::Rgb(_) => [0, 1, 2].map(|ch| dot(&c[ch * m..(ch + 1) * m]).max(0.0)),
    }
}

impl LadderMaps {
    /// Coefficients of texel i of the set.
    pub fn texel(&self, i: usize) -> &[f32] {
        let n = self.rung.coefficients();
        &self.coefs[i * n..(i + 1) * n]
    }

    /// The set relit at `l`: RGB interleaved, texels row by row.
    pub fn relight(&self, l: &LightDir) -> Vec<f32> {
        let b = basis_row_f32(self.rung, l);
        let n = self.rung.coefficients();
        let mut out = vec![0f32; self.set.len() * 3];
        out.par_chunks_mut(3 * 1024)
            .zip(self.coefs.par_chunks(n * 1024))
            .for_each(|(o, c)| {
                for (ot, ct) in o.chunks_exact_mut(3).zip(c.chunks_exact(n)) {
                    ot.copy_from_slice(&eval_texel(self.rung, ct, &b));
                }
            });
        out
    }
}

/// What a fit did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LadderReport {
    pub rung: Rung,
    pub base: BaseColour,
    /// The light set in the rung's basis: rank, condition number, dropped terms.
    pub conditioning: BasisConditioning,
    /// Rung 3 texels whose base is grey within [`GREY_NU`] (specular absorbed
    /// into the diffuse lobe); 0 for the other rungs.
    pub grey_texels: u64,
    /// Ambient-colour texels that fell back to the fitted colour (black ambient).
    pub ambient_fallback_texels: u64,
}

/// A fitted rung and its report.
#[derive(Clone, Debug)]
pub struct LadderFit {
    pub maps: LadderMaps,
    pub report: LadderReport,
}

/// Fits `rung` on every texel from every light.
pub fn fit(obs: &Observations, rung: Rung, opts: &FitOptions) -> Result<LadderFit, LadderError> {
    let all: Vec<usize> = (0..obs.lights.len()).collect();
    let set = TexelSet::full(obs.width, obs.height);
    let mut fits = fit_rungs(obs, &[rung], &all, set, opts)?;
    Ok(fits.remove(0))
}

/// Fits several rungs on a texel set from the lights `lights` (indices into
/// the observations); rungs sharing a basis share its one accumulation pass.
/// The fits are returned in the order of `rungs`.
pub fn fit_rungs(
    obs: &Observations,
    rungs: &[Rung],
    lights: &[usize],
    set: TexelSet,
    opts: &FitOptions,
) -> Result<Vec<LadderFit>, LadderError> {
    set.check(obs.width, obs.height)?;
    if lights.is_empty() {
        return Err(LadderError::NoLights);
    }
    if let Some(&bad) = lights.iter().find(|&&i| i >= obs.lights.len()) {
        return Err(LadderError::LightIndex(bad));
    }
    if opts.base == BaseColour::Ambient && obs.ambient.is_none() {
        return Err(LadderError::NoAmbient);
    }
    let dirs: Vec<LightDir> = lights.iter().map(|&i| obs.lights[i]).collect();
    let mut out: Vec<Option<LadderFit>> = vec![None; rungs.len()];
    let mut bases: Vec<_> = rungs.iter().map(|r| r.basis()).collect();
    bases.sort_by_key(|b| b.name());
    bases.dedup();
    for basis in bases {
        let solver = BasisSolver::new(&basis, &dirs, opts.rcond)?;
        let k = accumulate(obs, &solver, lights, &set);
        for (slot, &rung) in rungs.iter().enumerate() {
            if rung.basis() == basis {
                out[slot] = Some(finish_all(obs, rung, &solver, &k, set, opts));
            }
        }
    }
    Ok(out
        .into_iter()
        .map(|f| f.expect("every rung's basis is fitted"))
        .collect())
}

/// Per-texel, per-channel least-squares coefficients K (3·M f32 per texel,
/// channel-major) of the set's texels from `lights`.
pub(super) fn accumulate(
    obs: &Observations,
    solver: &BasisSolver,
    lights: &[usize],
    set: &TexelSet,
) -> Vec<f32> {
    let m = solver.terms();
    let cols = set.cols();
    let width = obs.width as usize;
    let stride = set.stride.max(1) as usize;
    let mut k = vec![0f32; set.len() * 3 * m];
    k.par_chunks_mut(cols * 3 * m).enumerate().for_each(|(r, row)| {
        let y = set.y0 as usize + r * stride;
        let first = (y * width + set.x0 as usize) * 3;
        for (p, &li) in lights.iter().enumerate() {
            let col = solver.pinv_col(p);
            let img = &obs.images[li][first..];
            for (c, acc) in row.chunks_exact_mut(3 * m).enumerate() {
                let v = &img[c * stride * 3..c * stride * 3 + 3];
                for ch in 0..3 {
                    let a = &mut acc[ch * m..(ch + 1) * m];
                    for (aj, pj) in a.iter_mut().zip(col) {
                        *aj += pj * v[ch];
                    }
                }
            }
        }
    });
    k
}

/// Solves every texel of the set for `rung` from its accumulated K.
pub(super) fn finish_all(
    obs: &Observations,
    rung: Rung,
    solver: &BasisSolver,
    k: &[f32],
    set: TexelSet,
    opts: &FitOptions,
) -> LadderFit {
    let m = solver.terms();
    let n = rung.coefficients();
    let cols = set.cols();
    let gram = solver.gram();
    let ambient = match opts.base {
        BaseColour::Ambient => obs.ambient,
        BaseColour::Fitted => None,
    };
    let width = obs.width as usize;
    let mut coefs = vec![0f32; set.len() * n];
    let (grey, fallback) = coefs
        .par_chunks_mut(cols * n)
        .zip(k.par_chunks(cols * 3 * m))
        .enumerate()
        .map(|(r, (out_row, k_row))| {
            let (mut grey, mut fallback) = (0u64, 0u64);
            for c in 0..cols {
                let amb = ambient.map(|a| {
                    let (x, y) = set.texel(c, r);
                    let i = (y as usize * width + x as usize) * 3;
                    [a[i], a[i + 1], a[i + 2]]
                });
                let note = finish_texel(
                    rung,
                    m,
                    &k_row[c * 3 * m..(c + 1) * 3 * m],
                    gram,
                    amb,
                    &mut out_row[c * n..(c + 1) * n],
                );
                grey += note.grey as u64;
                fallback += note.ambient_fallback as u64;
            }
            (grey, fallback)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    LadderFit {
        maps: LadderMaps { rung, set, coefs },
        report: LadderReport {
            rung,
            base: opts.base,
            conditioning: solver.conditioning().clone(),
            grey_texels: grey,
            ambient_fallback_texels: fallback,
        },
    }
}

/// What happened at one texel.
#[derive(Default)]
struct TexelNote {
    grey: bool,
    ambient_fallback: bool,
}

/// One texel: `k` its per-channel coefficients (channel-major, f32), `gram`
/// the light set's G; writes the rung's coefficients into `out` (see the
/// module docs for the algebra). f64 throughout.
fn finish_texel(
    rung: Rung,
    m: usize,
    k: &[f32],
    gram: &DMatrix<f64>,
    ambient: Option<[f32; 3]>,
    out: &mut [f32],
) -> TexelNote {
    let mut note = TexelNote::default();
    if let Rung::Rgb(_) = rung {
        out.copy_from_slice(k);
        return note;
    }
    let kc = |ch: usize| channel(k, m, ch);
    let (base, fallback) = texel_base(m, k, gram, ambient);
    note.ambient_fallback = fallback;
    let n2 = base.iter().map(|b| b * b).sum::<f64>();
    out[..3].copy_from_slice(&base.map(|b| b as f32));
    // K·e for a colour vector e: Σ_c e_c K_c
    let project = |e: [f64; 3], j: usize| -> f64 { (0..3).map(|ch| e[ch] * f64::from(kc(ch)[j])).sum() };
    match rung {
        Rung::Ptm | Rung::Lrgb(_) => {
            for j in 0..m {
                out[3 + j] = (project(base, j) / n2) as f32;
            }
        }
        Rung::TwoLobe(_) => {
            let norm = n2.sqrt();
            let e1 = base.map(|b| b / norm);
            let w = 1.0 / 3f64.sqrt();
            let we1 = w * (e1[0] + e1[1] + e1[2]);
            let d = e1.map(|e| w - we1 * e);
            let nu = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if nu < GREY_NU {
                note.grey = true;
                for j in 0..m {
                    out[3 + j] = (project(e1, j) / norm) as f32;
                    out[3 + m + j] = 0.0;
                }
            } else {
                let e2 = d.map(|x| x / nu);
                for j in 0..m {
                    let (g1, g2) = (project(e1, j), project(e2, j));
                    out[3 + m + j] = (g2 / (3f64.sqrt() * nu)) as f32;
                    out[3 + j] = ((g1 - we1 * g2 / nu) / norm) as f32;
                }
            }
        }
        Rung::Rgb(_) => unreachable!("handled above"),
    }
    note
}

/// The base colour of rungs 1–3 at one texel (largest channel 1): the
/// ambient photo's, else the fitted one; and whether an ambient colour was
/// given but black (so the fitted one was used).
pub(super) fn texel_base(
    m: usize,
    k: &[f32],
    gram: &DMatrix<f64>,
    ambient: Option<[f32; 3]>,
) -> ([f64; 3], bool) {
    let from_ambient = ambient.and_then(|v| {
        let mx = v[0].max(v[1]).max(v[2]);
        (mx > 1e-6 && v.iter().all(|x| x.is_finite())).then(|| v.map(|x| f64::from(x.max(0.0) / mx)))
    });
    let fallback = ambient.is_some() && from_ambient.is_none();
    (from_ambient.unwrap_or_else(|| fitted_base(m, k, gram)), fallback)
}

/// The colour projector Q (3×3, row-major) of `rung` at a texel of base
/// colour `base`: once the base is fixed, every rung's least-squares fit of
/// the three channels is Q applied to the per-channel fit K (rungs 1–2: the
/// projection on the base; rung 3: on the plane of the base and white, or on
/// the base alone within [`GREY_NU`] of grey, as [`fit`] does; rung 4: the
/// identity). `cv` uses it to get every rung's held-out values from rung 4's.
pub(super) fn colour_projector(rung: Rung, base: [f64; 3]) -> [[f64; 3]; 3] {
    let outer =
        |e: [f64; 3]| -> [[f64; 3]; 3] { std::array::from_fn(|r| std::array::from_fn(|c| e[r] * e[c])) };
    let norm = base.iter().map(|b| b * b).sum::<f64>().sqrt();
    let e1 = base.map(|b| b / norm);
    match rung {
        Rung::Rgb(_) => std::array::from_fn(|r| std::array::from_fn(|c| f64::from(u8::from(r == c)))),
        Rung::Ptm | Rung::Lrgb(_) => outer(e1),
        Rung::TwoLobe(_) => {
            let w = 1.0 / 3f64.sqrt();
            let we1 = w * (e1[0] + e1[1] + e1[2]);
            let d = e1.map(|e| w - we1 * e);
            let nu = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let p1 = outer(e1);
            if nu < GREY_NU {
                return p1;
            }
            let p2 = outer(d.map(|x| x / nu));
            std::array::from_fn(|r| std::array::from_fn(|c| p1[r][c] + p2[r][c]))
        }
    }
}

/// Channel `ch`'s M coefficients of a texel's channel-major K.
fn channel(k: &[f32], m: usize, ch: usize) -> &[f32] {
    &k[ch * m..(ch + 1) * m]
}

/// The best rank-1 colour of per-channel coefficients in the metric G: the top
/// eigenvector of Kᵀ G K, largest channel 1, clamped at 0; grey when K is zero.
fn fitted_base(m: usize, k: &[f32], gram: &DMatrix<f64>) -> [f64; 3] {
    let kc = |ch: usize| channel(k, m, ch);
    let mut gk = [[0f64; super::MAX_TERMS]; 3];
    for (ch, g) in gk.iter_mut().enumerate() {
        let k = kc(ch);
        for r in 0..m {
            g[r] = (0..m).map(|c| gram[(r, c)] * f64::from(k[c])).sum();
        }
    }
    let s: [[f64; 3]; 3] = std::array::from_fn(|a| {
        std::array::from_fn(|b| (0..m).map(|j| f64::from(kc(a)[j]) * gk[b][j]).sum())
    });
    let v = top_eigenvector(&s).map(|v| v.map(|x| x.max(0.0)));
    match v {
        Some(v) if v[0].max(v[1]).max(v[2]) > 0.0 => {
            let mx = v[0].max(v[1]).max(v[2]);
            v.map(|x| x / mx)
        }
        _ => [1.0; 3],
    }
}
