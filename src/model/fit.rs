//! Streaming least-squares fit of colour × biquadratic luminance, per texel.
//!
//! Images arrive one batch at a time, in any order. For every texel the
//! accumulator keeps the per-channel coefficients k_c = P y_c for c ∈ {R, G, B}
//! (18 values; image i adds column i of the pseudo-inverse P times its value)
//! and Σ y² (one value): 19 f32, 76 bytes per texel whatever N is. A batch of B
//! images is added in one pass over the accumulator, band by band, so the band
//! stays in cache. [`Accumulator::finish`] then solves, per texel:
//!
//! - `fit` colour mode: the best rank-1 factor K ≈ k_f · baseᵀ of K = [k_R k_G
//!   k_B] in the metric of the light set's Gram matrix G = AᵀA, which is the
//!   least-squares optimum of base · f over all lights and channels (the error
//!   splits as ‖Y − AK‖² + ‖A(K − k_f baseᵀ)‖²): base ∝ the top eigenvector of
//!   S = Kᵀ G K, found by repeated squaring of S (branch-free, so eight texels
//!   are solved at once in SIMD lanes);
//! - `ambient` colour mode: base = the ambient photo's chromaticity;
//! - in both, k_f = K base / |base|², the least-squares luminance for that base,
//!   and base is scaled so its largest channel is 1;
//! - the residual: RSS = Σy² − |base|² k_fᵀ G k_f, exact in one pass (the
//!   squared error over all N lights and channels of the final model).
//!
//! The per-light training RMSE needs each residual by light, which one pass
//! cannot give exactly; it is measured on a regular sample of texels whose
//! values are kept as they stream by (at most [`SAMPLE_VALUES`] numbers, so
//! memory stays independent of N). The overall RMSE and the residual map are
//! exact.
//!
//! # Accuracy
//! The accumulation is f32; the pseudo-inverse, G and the rank-1 solve's
//! Kᵀ G K are f64. For grey input (base = 1) the fitted coefficients of a texel
//! with values y (one per light) agree with the f64 minimum-norm least-squares
//! solution within, per coefficient,
//!
//! ```text
//! |k_f32 − k_f64| ≤ 8 · (N + 6) · ε · |y|₂ / σ_min,   ε = 2⁻²⁴,
//! ```
//!
//! σ_min the smallest kept singular value of A: the f32 round-off of the data
//! amplified by the condition number κ = σ_max / σ_min (|y|₂ / σ_max is the
//! size of the coefficients of a well-conditioned fit). tests/stability.rs
//! checks it for random, near-degenerate and rank-deficient light sets and for
//! zero, saturated, noisy and HDR (1e-6..1e6) data.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::basis::{LightDir, TERMS};
use super::image::{Image, ValueMap, ValueSpace};
use super::lightset::{Conditioning, LightSolver};
use super::maps::FloatMaps;
use super::ModelError;

const ACC: usize = 3 * TERMS + 1;
/// Rows per accumulator band: the unit of parallel work and of freeing memory.
const BAND_ROWS: usize = 8;
/// At most this many sample values are kept for the per-light RMSE.
pub const SAMPLE_VALUES: usize = 1 << 21;

/// How the colour map is obtained (METHOD.md).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColorMode {
    /// `ambient` when the capture has an ambient photo, else `fit`.
    #[default]
    Auto,
    /// The ambient photo gives base; f is fitted to it.
    Ambient,
    /// base and f jointly, least squares over all channels.
    Fit,
}

impl std::str::FromStr for ColorMode {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(ColorMode::Auto),
            "ambient" => Ok(ColorMode::Ambient),
            "fit" => Ok(ColorMode::Fit),
            other => Err(ModelError::BadColorMode(other.to_string())),
        }
    }
}

/// The fit report kept with the texture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    pub width: u32,
    pub height: u32,
    /// The colour mode that was applied (`ambient` or `fit`).
    pub color_mode: ColorMode,
    pub value_space: ValueSpace,
    pub conditioning: Conditioning,
    /// The unit of the RMSE figures: 255 for [0,1] values (8-bit units), 1 for
    /// float (EXR) input.
    pub rmse_unit: f64,
    /// Training RMSE over all texels, lights and channels (exact).
    pub training_rmse: f64,
    /// Training RMSE per light, in .lp order, on a sample of texels.
    pub training_rmse_per_light: Vec<f64>,
    pub per_light_sample_texels: usize,
    /// Texels where `ambient` mode fell back to `fit` (black ambient photo).
    pub ambient_fallback_texels: u64,
    pub warnings: Vec<String>,
}

/// The result of a fit: float maps, the RMS-residual map, the report.
#[derive(Clone, Debug)]
pub struct FitResult {
    pub maps: FloatMaps,
    /// Per-texel RMS residual over lights and channels, in value units.
    pub residual: Vec<f32>,
    pub report: FitReport,
}

/// Per-texel accumulators for one capture, in bands of [`BAND_ROWS`] rows, each
/// band planar: ACC planes (b_R0..5, b_G0..5, b_B0..5, Σy²) of its texels.
pub struct Accumulator {
    width: u32,
    height: u32,
    lights: usize,
    bands: Vec<Vec<f32>>,
    map: ValueMap,
    space: ValueSpace,
    added: Vec<bool>,
    sample_stride: usize,
    /// samples[light][s * 3 + c]
    samples: Vec<Vec<f32>>,
}

impl Accumulator {
    pub fn new(width: u32, height: u32, lights: usize, space: ValueSpace) -> Result<Self, ModelError> {
        if width == 0 || height == 0 {
            return Err(ModelError::EmptyImage);
        }
        let texels = width as usize * height as usize;
        let band_texels = BAND_ROWS * width as usize;
        // Zeroed by writing, not by calloc: calloc's pages start as the shared
        // zero page, so the first accumulation (which reads before it writes)
        // took a copy-on-write fault and a cross-core TLB shootdown per page —
        // a third of a 2048² fit's time.
        let bands = (0..texels.div_ceil(band_texels))
            .into_par_iter()
            .map(|b| {
                let len = ACC * band_texels.min(texels - b * band_texels);
                let mut band = Vec::with_capacity(len);
                band.resize(len, 0f32);
                band
            })
            .collect();
        let per_light = (SAMPLE_VALUES / (3 * lights.max(1))).max(1);
        let sample_stride = texels.div_ceil(per_light).max(1);
        let n_samples = texels.div_ceil(sample_stride);
        Ok(Accumulator {
            width,
            height,
            lights,
            bands,
            map: ValueMap::new(space),
            space,
            added: vec![false; lights],
            sample_stride,
            samples: (0..lights).map(|_| vec![0f32; n_samples * 3]).collect(),
        })
    }

    /// Adds a batch of images, each with its index in the light set, in one pass.
    pub fn add_batch(&mut self, solver: &LightSolver, batch: &[(usize, &Image)]) -> Result<(), ModelError> {
        if batch.len() > MAX_BATCH {
            for part in batch.chunks(MAX_BATCH) {
                self.add_batch(solver, part)?;
            }
            return Ok(());
        }
        for &(i, img) in batch {
            if i >= self.lights {
                return Err(ModelError::LightIndex(i));
            }
            if img.width != self.width || img.height != self.height {
                return Err(ModelError::SizeMismatch {
                    expected: (self.width, self.height),
                    found: (img.width, img.height),
                });
            }
            if self.added[i] || batch.iter().filter(|&&(j, _)| j == i).count() > 1 {
                return Err(ModelError::DuplicateImage(i));
            }
        }
        if batch.is_empty() {
            return Ok(());
        }
        let band_texels = BAND_ROWS * self.width as usize;
        let map = &self.map;
        let rows: Vec<[f32; TERMS]> = batch.iter().map(|&(i, _)| *solver.pinv_col_f32(i)).collect();
        // Each band is planar (ACC planes of its texels) so every update runs
        // over contiguous floats, which the compiler vectorises. The band is
        // walked in chunks of CHUNK texels so the planes' chunks and the batch's
        // converted values stay in L1/L2 while every image of the batch is added:
        // the band itself is then read from memory once per batch. The scratch is
        // reused across bands (a fresh allocation per band and batch showed up
        // as page faults and TLB shootdowns).
        const CHUNK: usize = 1024;
        let images = batch.len();
        self.bands
            .par_iter_mut()
            .enumerate()
            .for_each_init(Vec::new, |y, (b, band)| {
                let start = b * band_texels;
                let n = band.len() / ACC;
                y.resize(images * 3 * CHUNK, 0f32);
                for t0 in (0..n).step_by(CHUNK) {
                    let m = CHUNK.min(n - t0);
                    for (i, &(_, img)) in batch.iter().enumerate() {
                        map.rgb_planes_into(img, start + t0, &mut y[i * 3 * CHUNK..i * 3 * CHUNK + 3 * m]);
                    }
                    for c in 0..3 {
                        for j in 0..TERMS {
                            let p = (c * TERMS + j) * n + t0;
                            let coefs: [f32; MAX_BATCH] =
                                std::array::from_fn(|i| rows.get(i).map_or(0.0, |a| a[j]));
                            let ys: [&[f32]; MAX_BATCH] = std::array::from_fn(|i| {
                                let o = (i % images) * 3 * CHUNK + c * m;
                                &y[o..o + m]
                            });
                            add_products(&mut band[p..p + m], &coefs[..images], &ys[..images]);
                        }
                    }
                    let p = (ACC - 1) * n + t0;
                    let yy = &mut band[p..p + m];
                    for i in 0..images {
                        let yi = &y[i * 3 * CHUNK..i * 3 * CHUNK + 3 * m];
                        let (yr, rest) = yi.split_at(m);
                        let (yg, yb) = rest.split_at(m);
                        for (d, ((r, g), b)) in yy.iter_mut().zip(yr.iter().zip(yg).zip(yb)) {
                            *d += r * r + g * g + b * b;
                        }
                    }
                }
            });
        let stride = self.sample_stride;
        for &(i, img) in batch {
            let samples = &mut self.samples[i];
            let mut rgb = [0f32; 3];
            for (s, out) in samples.chunks_exact_mut(3).enumerate() {
                self.map.rgb_into(img, s * stride, &mut rgb);
                out.copy_from_slice(&rgb);
            }
            self.added[i] = true;
        }
        Ok(())
    }

    /// Solves every texel. `ambient` is the ambient photo (same size) when the
    /// mode is `ambient` (or `auto` with a photo).
    pub fn finish(
        self,
        solver: &LightSolver,
        mode: ColorMode,
        ambient: Option<&Image>,
        rmse_unit: f64,
    ) -> Result<FitResult, ModelError> {
        if let Some(missing) = self.added.iter().position(|a| !a) {
            return Err(ModelError::MissingImage(missing));
        }
        let mode = match (mode, ambient) {
            (ColorMode::Auto, Some(_)) | (ColorMode::Ambient, Some(_)) => ColorMode::Ambient,
            (ColorMode::Ambient, None) => return Err(ModelError::NoAmbient),
            (_, _) => ColorMode::Fit,
        };
        if let Some(a) = ambient {
            if a.width != self.width || a.height != self.height {
                return Err(ModelError::SizeMismatch {
                    expected: (self.width, self.height),
                    found: (a.width, a.height),
                });
            }
        }
        let (width, height) = (self.width, self.height);
        let texels = width as usize * height as usize;
        let band_texels = BAND_ROWS * width as usize;
        // f64: with a near-degenerate light set K is large and Kᵀ G K cancels
        // (see solve_lanes), so G must not be rounded to f32.
        let g: [[f64; TERMS]; TERMS] =
            std::array::from_fn(|r| std::array::from_fn(|c| solver.gram()[(r, c)]));
        let values_per_texel = (3 * self.lights) as f64;

        let mut maps = FloatMaps::zeros(width, height);
        let mut residual = vec![0f32; texels];
        let map = &self.map;
        let ambient_mode = mode == ColorMode::Ambient;
        let (fallback, rss_total): (u64, f64) = self
            .bands
            .into_par_iter()
            .zip(maps.color.par_chunks_mut(band_texels * 3))
            .zip(maps.coef.par_chunks_mut(band_texels * TERMS))
            .zip(residual.par_chunks_mut(band_texels))
            .enumerate()
            .map(|(b, (((band, color), coef), res))| {
                let mut fallback = 0u64;
                let mut rss_sum = 0f64;
                let n = band.len() / ACC;
                let mut amb = vec![0f32; if ambient_mode { n * 3 } else { 0 }];
                if let (true, Some(a)) = (ambient_mode, ambient) {
                    map.rgb_planes_into(a, b * band_texels, &mut amb);
                }
                for t0 in (0..n).step_by(LANES) {
                    let lanes = LANES.min(n - t0);
                    let mut k = [[[0f32; LANES]; TERMS]; 3];
                    let mut yy = [0f32; LANES];
                    for l in 0..lanes {
                        for c in 0..3 {
                            for j in 0..TERMS {
                                k[c][j][l] = band[(c * TERMS + j) * n + t0 + l];
                            }
                        }
                        yy[l] = band[(ACC - 1) * n + t0 + l];
                    }
                    let amb_lanes = ambient_mode.then(|| {
                        let mut a = [[0f32; LANES]; 3];
                        for l in 0..lanes {
                            for c in 0..3 {
                                a[c][l] = amb[c * n + t0 + l];
                            }
                        }
                        a
                    });
                    let s = solve_lanes(&k, &yy, &g, amb_lanes.as_ref());
                    for l in 0..lanes {
                        let t = t0 + l;
                        for c in 0..3 {
                            color[t * 3 + c] = s.base[c][l];
                        }
                        for j in 0..TERMS {
                            coef[t * TERMS + j] = s.k[j][l];
                        }
                        res[t] = (s.rss[l] as f64 / values_per_texel).sqrt() as f32;
                        rss_sum += s.rss[l] as f64;
                        fallback += s.fell_back[l] as u64;
                    }
                }
                (fallback, rss_sum)
            })
            .reduce(|| (0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));

        // per-light RMSE on the sample, with the final model
        let stride = self.sample_stride;
        let n_samples = texels.div_ceil(stride);
        let lights = solver.lights();
        let per_light: Vec<f64> = (0..self.lights)
            .into_par_iter()
            .map(|i| {
                let b = lights[i].basis_f32();
                let mut sum = 0f64;
                for s in 0..n_samples {
                    let t = s * stride;
                    let f = super::basis::eval_f32(&maps.coef[t * TERMS..t * TERMS + TERMS], &b);
                    for c in 0..3 {
                        let d = self.samples[i][s * 3 + c] - maps.color[t * 3 + c] * f;
                        sum += (d as f64).powi(2);
                    }
                }
                (sum / (3 * n_samples) as f64).sqrt() * rmse_unit
            })
            .collect();

        let mut warnings = Vec::new();
        let cond = solver.conditioning().clone();
        if cond.rank < TERMS {
            warnings.push(format!(
                "the light set supports rank {} of {TERMS}: terms {} are not separable and were fitted minimum-norm",
                cond.rank,
                cond.dropped_terms.join(", ")
            ));
        }
        if self.lights < TERMS {
            warnings.push(format!(
                "{} lights: the full biquadratic needs at least {TERMS}; only the supported terms were fitted",
                self.lights
            ));
        }
        if fallback > 0 {
            warnings.push(format!(
                "{fallback} texels are black in the ambient photo; their colour was fitted from the captures"
            ));
        }
        let report = FitReport {
            width,
            height,
            color_mode: mode,
            value_space: self.space,
            conditioning: cond,
            rmse_unit,
            training_rmse: (rss_total.max(0.0) / (texels as f64 * values_per_texel)).sqrt() * rmse_unit,
            training_rmse_per_light: per_light,
            per_light_sample_texels: n_samples,
            ambient_fallback_texels: fallback,
            warnings,
        };
        Ok(FitResult {
            maps,
            residual,
            report,
        })
    }
}

/// Images a batch may hold ([`Accumulator::add_batch`] splits longer ones).
const MAX_BATCH: usize = 8;

/// dst += Σᵢ aᵢ · xᵢ over up to [`MAX_BATCH`] images, in blocks of 16 floats
/// kept in registers while every image is added: dst is loaded and stored once
/// per batch rather than once per image (the kernel was store-bound).
#[inline]
fn add_products(dst: &mut [f32], a: &[f32], x: &[&[f32]]) {
    let blocks = dst.len() / 16;
    for b in 0..blocks {
        let d = &mut dst[b * 16..b * 16 + 16];
        let mut r = [0f32; 16];
        r.copy_from_slice(d);
        for (&ai, xi) in a.iter().zip(x) {
            let xs = &xi[b * 16..b * 16 + 16];
            for l in 0..16 {
                r[l] += ai * xs[l];
            }
        }
        d.copy_from_slice(&r);
    }
    for t in blocks * 16..dst.len() {
        for (&ai, xi) in a.iter().zip(x) {
            dst[t] += ai * xi[t];
        }
    }
}

/// Texels solved at once; every step below is a loop over the lanes, which the
/// compiler turns into SIMD.
pub(crate) const LANES: usize = 8;
pub(crate) type Lanes = [f32; LANES];

struct LaneSolution {
    base: [Lanes; 3],
    k: [Lanes; TERMS],
    rss: Lanes,
    fell_back: [bool; LANES],
}

/// Solves LANES texels from their accumulated per-channel coefficients (see
/// the module docs). `g` is the Gram matrix; `ambient` the photo's values.
fn solve_lanes(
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
fn top_eigenvector_lanes(s: &[Lanes; 6]) -> [Lanes; 3] {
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

/// Fits an in-memory capture in one call (synthetic data, tests, benchmarks).
pub fn fit_images(
    lights: &[LightDir],
    images: &[Image],
    ambient: Option<&Image>,
    mode: ColorMode,
    space: ValueSpace,
    rcond: f64,
) -> Result<FitResult, ModelError> {
    let first = images.first().ok_or(ModelError::NoLights)?;
    if images.len() != lights.len() {
        return Err(ModelError::CountMismatch {
            lights: lights.len(),
            images: images.len(),
        });
    }
    let solver = LightSolver::new(lights, rcond)?;
    let mut acc = Accumulator::new(first.width, first.height, lights.len(), space)?;
    let unit = match first.data {
        super::image::PixelData::F32(_) => 1.0,
        _ => 255.0,
    };
    for (start, chunk) in images.chunks(4).enumerate() {
        let batch: Vec<(usize, &Image)> = chunk
            .iter()
            .enumerate()
            .map(|(i, img)| (start * 4 + i, img))
            .collect();
        acc.add_batch(&solver, &batch)?;
    }
    acc.finish(&solver, mode, ambient, unit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::basis::eval_f32;
    use crate::model::image::PixelData;
    use rand::{Rng, SeedableRng};

    fn dome(n_ring: usize) -> Vec<LightDir> {
        let mut v = Vec::new();
        for el in [20.0, 45.0, 70.0] {
            for i in 0..n_ring {
                v.push(LightDir::from_azimuth_elevation(360.0 * i as f64 / n_ring as f64 + el, el).unwrap());
            }
        }
        v.push(LightDir::new(0.0, 0.0, 1.0).unwrap());
        v
    }

    /// Renders base · f for known per-texel maps, as float images.
    fn render(maps: &FloatMaps, lights: &[LightDir]) -> Vec<Image> {
        lights
            .iter()
            .map(|l| {
                let b = l.basis_f32();
                let mut d = Vec::with_capacity(maps.texels() * 3);
                for t in 0..maps.texels() {
                    let f = eval_f32(&maps.coef[t * 6..t * 6 + 6], &b);
                    for c in 0..3 {
                        d.push(maps.color[t * 3 + c] * f);
                    }
                }
                Image::rgb_f32(maps.width, maps.height, d)
            })
            .collect()
    }

    fn random_maps(w: u32, h: u32, seed: u64) -> FloatMaps {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        let mut m = FloatMaps::zeros(w, h);
        for t in 0..m.texels() {
            let mut base = [
                rng.gen_range(0.05..1.0f32),
                rng.gen_range(0.05..1.0),
                rng.gen_range(0.05..1.0),
            ];
            let mx = base.iter().cloned().fold(0f32, f32::max);
            base.iter_mut().for_each(|v| *v /= mx);
            m.color[t * 3..t * 3 + 3].copy_from_slice(&base);
            let k = [
                rng.gen_range(-0.5..0.1f32),
                rng.gen_range(-0.5..0.1),
                rng.gen_range(-0.2..0.2),
                rng.gen_range(-0.3..0.3),
                rng.gen_range(-0.3..0.3),
                rng.gen_range(0.4..0.9),
            ];
            m.coef[t * 6..t * 6 + 6].copy_from_slice(&k);
        }
        m
    }

    #[test]
    fn recovers_known_float_maps_exactly() {
        let lights = dome(8);
        let truth = random_maps(13, 7, 1);
        let images = render(&truth, &lights);
        let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
        assert_eq!(r.report.color_mode, ColorMode::Fit);
        for t in 0..truth.texels() {
            for j in 0..6 {
                let (a, b) = (r.maps.coef[t * 6 + j], truth.coef[t * 6 + j]);
                assert!((a - b).abs() < 1e-4, "texel {t} k{j}: {a} vs {b}");
            }
            for c in 0..3 {
                assert!((r.maps.color[t * 3 + c] - truth.color[t * 3 + c]).abs() < 1e-4);
            }
            assert!(r.residual[t] < 1e-3);
        }
        assert!(r.report.training_rmse < 0.05, "{}", r.report.training_rmse);
    }

    #[test]
    fn ambient_mode_uses_the_photo_chromaticity() {
        let lights = dome(6);
        let truth = random_maps(5, 4, 2);
        let images = render(&truth, &lights);
        // ambient photo: base times some brightness
        let amb: Vec<f32> = truth.color.iter().map(|c| c * 0.37).collect();
        let ambient = Image::rgb_f32(5, 4, amb);
        let r = fit_images(
            &lights,
            &images,
            Some(&ambient),
            ColorMode::Auto,
            ValueSpace::Encoded,
            1e-6,
        )
        .unwrap();
        assert_eq!(r.report.color_mode, ColorMode::Ambient);
        for (a, b) in r.maps.coef.iter().zip(&truth.coef) {
            assert!((a - b).abs() < 1e-4);
        }
        assert!(matches!(
            fit_images(
                &lights,
                &images,
                None,
                ColorMode::Ambient,
                ValueSpace::Encoded,
                1e-6
            ),
            Err(ModelError::NoAmbient)
        ));
    }

    /// Independent per-texel f64 least squares (nalgebra SVD solve per texel)
    /// of the per-channel model, then the exact best rank-1 over all channels by
    /// a full SVD of G^{1/2} K: the streaming fit must match it to 1e-4 relative.
    #[test]
    fn equals_independent_f64_least_squares() {
        use nalgebra::{DMatrix, DVector};
        let lights = dome(7);
        let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
        let (w, h) = (6u32, 5u32);
        // noisy, not exactly representable data: 8-bit images
        let images: Vec<Image> = lights
            .iter()
            .map(|_| Image {
                width: w,
                height: h,
                channels: 3,
                data: PixelData::U8((0..w * h * 3).map(|_| rng.gen_range(0..=255u8)).collect()),
            })
            .collect();
        let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
        let a = DMatrix::from_fn(lights.len(), 6, |i, j| lights[i].basis()[j]);
        let svd_a = a.clone().svd(true, true);
        for t in 0..(w * h) as usize {
            // per-channel least squares
            let mut kmat = DMatrix::zeros(6, 3);
            for c in 0..3 {
                let y = DVector::from_fn(lights.len(), |i, _| match &images[i].data {
                    PixelData::U8(d) => d[t * 3 + c] as f64 / 255.0,
                    _ => unreachable!(),
                });
                let k = svd_a.solve(&y, 1e-12).unwrap();
                kmat.set_column(c, &k);
            }
            // reconstruction A K, best rank-1 of it in the plain Frobenius norm
            let recon = &a * &kmat;
            let svd = recon.clone().svd(true, true);
            let (i0, _) = svd.singular_values.argmax();
            let u = svd.u.as_ref().unwrap().column(i0) * svd.singular_values[i0];
            let v = svd.v_t.as_ref().unwrap().row(i0).transpose();
            let best = &u * v.transpose(); // N×3
            let ours = DMatrix::from_fn(lights.len(), 3, |i, c| {
                let f = eval_f32(&r.maps.coef[t * 6..t * 6 + 6], &lights[i].basis_f32()) as f64;
                f * r.maps.color[t * 3 + c] as f64
            });
            let scale = best.norm().max(1e-9);
            let diff = (&ours - &best).norm() / scale;
            assert!(diff < 1e-4, "texel {t}: relative difference {diff}");
        }
    }

    #[test]
    fn residual_matches_direct_computation() {
        let lights = dome(5);
        let mut rng = rand::rngs::SmallRng::seed_from_u64(4);
        let images: Vec<Image> = lights
            .iter()
            .map(|_| Image::rgb_f32(3, 3, (0..27).map(|_| rng.gen_range(0.0..1.0f32)).collect()))
            .collect();
        let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
        let mut total = 0f64;
        for t in 0..9 {
            let mut sum = 0f64;
            for (i, l) in lights.iter().enumerate() {
                let f = eval_f32(&r.maps.coef[t * 6..t * 6 + 6], &l.basis_f32());
                let PixelData::F32(d) = &images[i].data else {
                    unreachable!()
                };
                for c in 0..3 {
                    sum += ((d[t * 3 + c] - r.maps.color[t * 3 + c] * f) as f64).powi(2);
                }
            }
            total += sum;
            let direct = (sum / (3 * lights.len()) as f64).sqrt();
            assert!(
                (direct - r.residual[t] as f64).abs() < 1e-4,
                "{direct} vs {}",
                r.residual[t]
            );
        }
        let overall = (total / (27 * lights.len()) as f64).sqrt();
        assert!((overall - r.report.training_rmse).abs() < 1e-4);
        // the sample covers every texel here, so the per-light figures are exact
        assert_eq!(r.report.per_light_sample_texels, 9);
        let mean_sq: f64 = r
            .report
            .training_rmse_per_light
            .iter()
            .map(|v| v * v)
            .sum::<f64>()
            / lights.len() as f64;
        assert!((mean_sq.sqrt() - overall).abs() < 1e-4);
    }

    #[test]
    fn single_ring_fits_minimum_norm_and_reports() {
        let lights: Vec<LightDir> = (0..10)
            .map(|i| LightDir::from_azimuth_elevation(36.0 * i as f64, 35.0).unwrap())
            .collect();
        let truth = random_maps(4, 4, 5);
        let images = render(&truth, &lights);
        let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
        assert_eq!(r.report.conditioning.rank, 5);
        assert!(r.report.warnings.iter().any(|w| w.contains("lu², lv², 1")));
        assert!(r.maps.coef.iter().all(|v| v.is_finite()));
        // the training data are still reproduced exactly
        assert!(r.report.training_rmse < 0.01 * 255.0);
    }

    #[test]
    fn rejects_wrong_sizes_duplicates_and_missing_images() {
        let lights = dome(3);
        let solver = LightSolver::new(&lights, 1e-6).unwrap();
        let mut acc = Accumulator::new(2, 2, lights.len(), ValueSpace::Encoded).unwrap();
        let ok = Image::rgb_f32(2, 2, vec![0.5; 12]);
        let bad = Image::rgb_f32(3, 2, vec![0.5; 18]);
        assert!(matches!(
            acc.add_batch(&solver, &[(0, &bad)]),
            Err(ModelError::SizeMismatch { .. })
        ));
        acc.add_batch(&solver, &[(0, &ok)]).unwrap();
        assert!(matches!(
            acc.add_batch(&solver, &[(0, &ok)]),
            Err(ModelError::DuplicateImage(0))
        ));
        assert!(matches!(
            acc.finish(&solver, ColorMode::Fit, None, 255.0),
            Err(ModelError::MissingImage(1))
        ));
    }

    #[test]
    fn lane_eigenvectors_match_power_iteration_in_f64() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(11);
        for _ in 0..200 {
            // S = Σ w wᵀ over a few random non-negative colour vectors
            let mut s = [[0f64; 3]; 3];
            for _ in 0..3 {
                let w: [f64; 3] = std::array::from_fn(|_| rng.gen_range(0.0..1.0));
                for a in 0..3 {
                    for b in 0..3 {
                        s[a][b] += w[a] * w[b];
                    }
                }
            }
            let want = top_eigenvector(&s).unwrap();
            let m = want[0].max(want[1]).max(want[2]);
            let packed = [s[0][0], s[1][1], s[2][2], s[0][1], s[0][2], s[1][2]].map(|v| [v as f32; LANES]);
            let got = top_eigenvector_lanes(&packed);
            for c in 0..3 {
                assert!((got[c][3] as f64 - want[c] / m).abs() < 1e-4, "{s:?}: {c}");
            }
        }
        assert_eq!(top_eigenvector_lanes(&[[0f32; LANES]; 6])[0], [0f32; LANES]);
    }

    #[test]
    fn black_and_saturated_texels_are_finite() {
        let lights = dome(4);
        let images: Vec<Image> = lights
            .iter()
            .enumerate()
            .map(|(i, _)| Image::rgb_f32(2, 1, vec![0.0, 0.0, 0.0, 1.0, 1.0, (i % 2) as f32]))
            .collect();
        let r = fit_images(&lights, &images, None, ColorMode::Fit, ValueSpace::Encoded, 1e-6).unwrap();
        assert_eq!(&r.maps.color[0..3], &[0.0, 0.0, 0.0]);
        assert!(r
            .maps
            .coef
            .iter()
            .chain(&r.maps.color)
            .chain(&r.residual)
            .all(|v| v.is_finite()));
    }
}
