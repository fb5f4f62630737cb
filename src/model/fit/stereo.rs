//! Photometric stereo in the fit's streaming pass (docs/CONVENTIONS.md,
//! "Normals from the capture").
//!
//! Per texel nine more sums over the lights: M = Σ w·l·lᵀ (6 values) and
//! b = Σ w·y·l (3), y the luminance (mean of R, G, B) and w ∈ {0, 1} whether
//! the sample is kept. Then g = M⁻¹ b = ρ·n, the Lambertian albedo times the
//! normal. With every w = 1 this is the pseudo-inverse of the N × 3 light
//! matrix applied to the luminance; the weights reject, per texel:
//!
//! - in the first pass, samples darker than [`SHADOW_LEVEL`]: in attached
//!   shadow y = 0 says nothing of n·l (kept, they pull the normal toward the
//!   lights that lit it);
//! - in the robust pass ([`StereoRefiner`]), given the previous estimate
//!   g₀ = ρ₀·n₀, also the samples it predicts in shadow, those brighter than
//!   its Lambert prediction g₀·l by more than [`SPECULAR_MARGIN`], and those
//!   whose half vector h = normalize(l + v) lies within [`SPECULAR_CONE_DEG`]
//!   of n₀, where a highlight would be. The value test alone does not do: a
//!   least-squares g₀ has absorbed part of the highlight, so the highlight's
//!   samples hardly exceed its prediction (measured on the bump scene: p95
//!   10.9° with it alone). The geometric test removes the lights around the
//!   mirror direction whatever the highlight's strength; it needs lights
//!   elsewhere, which the confidence then reports.
//!
//! A texel whose kept lights no longer span three directions falls back to the
//! unweighted light set's M. Its confidence is λ_min(M_kept) / λ_min(M_all),
//! clamped to [0, 1]: 1 when the rejections left the light set's conditioning,
//! toward 0 as they leave too few lights to pin the normal.

use rayon::prelude::*;

use super::BAND_ROWS;
use crate::model::basis::LightDir;
use crate::model::image::{Image, ValueMap};
use crate::model::ModelError;

/// Sums per texel: M00, M11, M22, M01, M02, M12, b0, b1, b2.
pub(super) const SUMS: usize = 9;

/// Luminance (full scale 1) below which a sample counts as shadowed: two 8-bit
/// codes, above the rounding of a black pixel and below any lit value that
/// matters to the estimate.
pub const SHADOW_LEVEL: f32 = 2.0 / 255.0;

/// How much brighter than the first estimate's Lambert prediction (relative,
/// plus [`SHADOW_LEVEL`] absolute) a sample may be before the robust pass
/// rejects it as specular.
pub const SPECULAR_MARGIN: f32 = 0.05;

/// Half-angle (degrees) between n₀ and a light's half vector within which the
/// robust pass rejects the light as possibly specular: the Blinn–Phong lobe of
/// exponent 12 is down to (cos 20°)¹² = 0.47 there.
pub const SPECULAR_CONE_DEG: f32 = 20.0;

/// Kept lights whose λ_min is below this fraction of the light set's fall back
/// to the light set's unweighted M (the normal is then the classic estimate).
const MIN_KEPT_CONDITIONING: f64 = 0.02;

/// Normals estimated from a capture: level 0, one per texel, rows top first.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureNormals {
    pub width: u32,
    pub height: u32,
    /// Unit normals in the light frame ((0, 0, 1) for black texels).
    pub normals: Vec<[f32; 3]>,
    /// The Lambertian luminance albedo ρ = |g| (value units, full scale 1).
    pub albedo: Vec<f32>,
    /// Per texel in [0, 1] (module docs).
    pub confidence: Vec<f32>,
    /// Texels whose kept lights fell back to the whole light set's M.
    pub fallbacks: u64,
}

/// The light set's side of the estimate: the lights and the unweighted M.
#[derive(Clone, Debug)]
pub(super) struct StereoLights {
    lights: Vec<[f32; 3]>,
    m_all: [f64; 6],
    lambda_all: f64,
}

impl StereoLights {
    /// None when the lights span fewer than three directions (no normal can be
    /// estimated from them).
    pub(super) fn new(lights: &[LightDir]) -> Option<StereoLights> {
        let mut m = [0f64; 6];
        for l in lights {
            add_outer(&mut m, [l.x, l.y, l.z], 1.0);
        }
        let lambda = min_eigenvalue(&m);
        let trace = m[0] + m[1] + m[2];
        (lambda > 1e-6 * trace).then(|| StereoLights {
            lights: lights
                .iter()
                .map(|l| [l.x as f32, l.y as f32, l.z as f32])
                .collect(),
            m_all: m,
            lambda_all: lambda,
        })
    }
}

/// Whether normals can be estimated from `lights`: at least three lights
/// spanning three directions (the rule of [`super::Accumulator::with_normals`]).
pub fn normals_possible(lights: &[LightDir]) -> bool {
    lights.len() >= 3 && StereoLights::new(lights).is_some()
}

fn add_outer(m: &mut [f64; 6], l: [f64; 3], w: f64) {
    m[0] += w * l[0] * l[0];
    m[1] += w * l[1] * l[1];
    m[2] += w * l[2] * l[2];
    m[3] += w * l[0] * l[1];
    m[4] += w * l[0] * l[2];
    m[5] += w * l[1] * l[2];
}

/// The smallest eigenvalue of a symmetric 3 × 3 matrix (packed 00, 11, 22,
/// 01, 02, 12), by the trigonometric closed form.
fn min_eigenvalue(m: &[f64; 6]) -> f64 {
    let [a, b, c, d, e, f] = *m;
    let p1 = d * d + e * e + f * f;
    let q = (a + b + c) / 3.0;
    if p1 <= 1e-30 * (q * q).max(1e-300) {
        return a.min(b).min(c);
    }
    let p2 = (a - q).powi(2) + (b - q).powi(2) + (c - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    // B = (M − q I) / p; r = det(B) / 2
    let (ba, bb, bc, bd, be, bf) = ((a - q) / p, (b - q) / p, (c - q) / p, d / p, e / p, f / p);
    let det = ba * (bb * bc - bf * bf) - bd * (bd * bc - bf * be) + be * (bd * bf - bb * be);
    let r = (det / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos()
}

/// Solves M g = b (packed M); None when M is singular.
fn solve3(m: &[f64; 6], b: [f64; 3]) -> Option<[f64; 3]> {
    let [a, bb, c, d, e, f] = *m;
    // adjugate of [[a d e] [d bb f] [e f c]]
    let c00 = bb * c - f * f;
    let c01 = e * f - d * c;
    let c02 = d * f - bb * e;
    let c11 = a * c - e * e;
    let c12 = d * e - a * f;
    let c22 = a * bb - d * d;
    let det = a * c00 + d * c01 + e * c02;
    if !det.is_finite() || det.abs() <= 1e-300 {
        return None;
    }
    Some([
        (c00 * b[0] + c01 * b[1] + c02 * b[2]) / det,
        (c01 * b[0] + c11 * b[1] + c12 * b[2]) / det,
        (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det,
    ])
}

/// Adds one chunk of a batch to a band's sums. `band` is planar (SUMS planes
/// of `n` texels), the chunk starts at texel `t0` of the band and holds `m`
/// texels; `y` holds, per image (`stride` values apart), its R, G and B
/// planes of `m` values each; `prior` (planar g₀, 3 planes of the band's `n` texels) turns on the
/// robust rejection.
///
/// Per light, the chunk's luminances and 0/1 weights are computed first, then
/// each of the nine planes is updated in one branch-free loop (w·value, w ∈
/// {0, 1}, so the sums are those of adding the kept samples only), which the
/// compiler vectorises: a branch per texel and sample made the first pass
/// cost as much again as the fit.
#[allow(clippy::too_many_arguments)]
pub(super) fn add_chunk(
    band: &mut [f32],
    n: usize,
    t0: usize,
    m: usize,
    y: &[f32],
    stride: usize,
    lights: &[[f32; 3]],
    prior: Option<&[f32]>,
) {
    let mut lum = [0f32; CHUNK_MAX];
    let mut w = [0f32; CHUNK_MAX];
    // cos(cone) · ρ₀ per texel: the same for every light, so out of their loop
    let mut cone_rho = [0f32; CHUNK_MAX];
    let cone = SPECULAR_CONE_DEG.to_radians().cos();
    for start in (0..m).step_by(CHUNK_MAX) {
        let len = CHUNK_MAX.min(m - start);
        let at = t0 + start;
        if let Some(g) = prior {
            let (gx, gy, gz) = (
                &g[at..at + len],
                &g[n + at..n + at + len],
                &g[2 * n + at..2 * n + at + len],
            );
            for t in 0..len {
                let (x, yv, z) = (gx[t], gy[t], gz[t]);
                cone_rho[t] = cone * (x * x + yv * yv + z * z).sqrt();
            }
        }
        for (i, l) in lights.iter().enumerate() {
            let yi = &y[i * stride..i * stride + 3 * m];
            let (yr, rest) = yi.split_at(m);
            let (yg, yb) = rest.split_at(m);
            let (yr, yg, yb) = (
                &yr[start..start + len],
                &yg[start..start + len],
                &yb[start..start + len],
            );
            for t in 0..len {
                lum[t] = (yr[t] + yg[t] + yb[t]) * (1.0 / 3.0);
                w[t] = if lum[t] > SHADOW_LEVEL { 1.0 } else { 0.0 };
            }
            if let Some(g) = prior {
                // the half vector with v = (0, 0, 1)
                let hz = l[2] + 1.0;
                let hl = (l[0] * l[0] + l[1] * l[1] + hz * hz).sqrt().max(1e-12);
                let h = [l[0] / hl, l[1] / hl, hz / hl];
                let (gx, gy, gz) = (
                    &g[at..at + len],
                    &g[n + at..n + at + len],
                    &g[2 * n + at..2 * n + at + len],
                );
                for t in 0..len {
                    let (x, yv, z) = (gx[t], gy[t], gz[t]);
                    let pred = x * l[0] + yv * l[1] + z * l[2];
                    let gh = x * h[0] + yv * h[1] + z * h[2];
                    let keep = pred > SHADOW_LEVEL
                        && lum[t] <= pred * (1.0 + SPECULAR_MARGIN) + SHADOW_LEVEL
                        && gh <= cone_rho[t];
                    if !keep {
                        w[t] = 0.0;
                    }
                }
            }
            let outer = [
                l[0] * l[0],
                l[1] * l[1],
                l[2] * l[2],
                l[0] * l[1],
                l[0] * l[2],
                l[1] * l[2],
            ];
            for (p, o) in outer.iter().enumerate() {
                let plane = &mut band[p * n + at..p * n + at + len];
                for (d, wt) in plane.iter_mut().zip(&w[..len]) {
                    *d += wt * o;
                }
            }
            for (c, lc) in l.iter().enumerate() {
                let plane = &mut band[(6 + c) * n + at..(6 + c) * n + at + len];
                for ((d, wt), v) in plane.iter_mut().zip(&w[..len]).zip(&lum[..len]) {
                    *d += wt * v * lc;
                }
            }
        }
    }
}

/// Texels per pass of [`add_chunk`]'s scratch (on the stack).
const CHUNK_MAX: usize = 256;

/// A texel's estimate from its sums: g = M⁻¹ b (the light set's M when the
/// kept lights are too ill-conditioned), as unit normal, albedo |g| and
/// confidence. None when no g could be solved (the texel keeps the defaults
/// (0, 0, 1), 0, 0). The bool says whether it fell back to the light set's M.
///
/// Without `confidence` (a pass whose estimate is only the next pass's prior)
/// the fallback is decided by whether M − τI is positive semidefinite, τ the
/// conditioning limit (the same test as λ_min(M) ≥ τ, without the closed
/// form's acos and cos, a third of a pass's cost), and the confidence is 0.
#[inline]
fn solve_texel(
    m: &[f64; 6],
    b: [f64; 3],
    lights: &StereoLights,
    confidence: bool,
) -> (Option<([f32; 3], f32, f32)>, bool) {
    let (kept, ratio) = if confidence {
        let ratio = min_eigenvalue(m) / lights.lambda_all;
        (ratio >= MIN_KEPT_CONDITIONING, ratio)
    } else {
        (
            at_least_eigenvalue(m, MIN_KEPT_CONDITIONING * lights.lambda_all),
            0.0,
        )
    };
    let g = if kept {
        solve3(m, b)
    } else {
        solve3(&lights.m_all, b)
    };
    let Some(g) = g else { return (None, !kept) };
    let len = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    if len > 1e-12 && len.is_finite() {
        let n = g.map(|v| (v / len) as f32);
        (Some((n, len as f32, ratio.clamp(0.0, 1.0) as f32)), !kept)
    } else {
        (None, !kept)
    }
}

/// Whether every eigenvalue of the symmetric M (packed as in
/// [`min_eigenvalue`]) is at least `tau`: M − τI is positive semidefinite,
/// i.e. all its principal minors are ≥ 0.
fn at_least_eigenvalue(m: &[f64; 6], tau: f64) -> bool {
    let [a, b, c, d, e, f] = *m;
    let (a, b, c) = (a - tau, b - tau, c - tau);
    if a < 0.0 || b < 0.0 || c < 0.0 {
        return false;
    }
    let (m01, m02, m12) = (a * b - d * d, a * c - e * e, b * c - f * f);
    if m01 < 0.0 || m02 < 0.0 || m12 < 0.0 {
        return false;
    }
    a * m12 - d * (d * c - f * e) + e * (d * f - b * e) >= 0.0
}

/// Solves every texel of the bands (each planar, SUMS planes).
pub(super) fn solve_bands(
    bands: &[Vec<f32>],
    width: u32,
    height: u32,
    lights: &StereoLights,
) -> CaptureNormals {
    let texels = width as usize * height as usize;
    let mut normals = vec![[0f32, 0.0, 1.0]; texels];
    let mut albedo = vec![0f32; texels];
    let mut confidence = vec![0f32; texels];
    let band_texels = BAND_ROWS * width as usize;
    let fallbacks: u64 = bands
        .par_iter()
        .zip(normals.par_chunks_mut(band_texels))
        .zip(albedo.par_chunks_mut(band_texels))
        .zip(confidence.par_chunks_mut(band_texels))
        .map(|(((band, nrm), alb), conf)| {
            let n = band.len() / SUMS;
            let mut fell = 0u64;
            for t in 0..n {
                let m: [f64; 6] = std::array::from_fn(|p| band[p * n + t] as f64);
                let b: [f64; 3] = std::array::from_fn(|c| band[(6 + c) * n + t] as f64);
                let (solved, fell_back) = solve_texel(&m, b, lights, true);
                fell += fell_back as u64;
                if let Some((v, a, c)) = solved {
                    nrm[t] = v;
                    alb[t] = a;
                    conf[t] = c;
                }
            }
            fell
        })
        .sum();
    CaptureNormals {
        width,
        height,
        normals,
        albedo,
        confidence,
        fallbacks,
    }
}

/// Texels per chunk of [`refine`]: the chunk's samples of every photo (40
/// photos: 3 · 40 · 512 · 4 bytes = 240 KB) stay in a core's L2 cache through
/// every pass.
const REFINE_CHUNK: usize = 512;

/// `passes` robust passes of `first` over `images` (every light once, rows
/// as `first`'s), fused: the texels are independent, so each chunk of
/// texels makes every pass on its photos' samples, converted once and kept
/// in cache, where a [`StereoRefiner`] per pass converts and streams every
/// photo again. The result is the same, bit for bit, as `passes` refiners in
/// turn, but for the fallback of the passes before the last, decided by
/// [`at_least_eigenvalue`] (which can differ from the closed form only for a
/// λ_min within rounding of the limit).
pub fn refine(
    first: CaptureNormals,
    images: &[(usize, &Image)],
    lights: &[LightDir],
    space: crate::model::ValueSpace,
    passes: usize,
) -> Result<CaptureNormals, ModelError> {
    if passes == 0 {
        return Ok(first);
    }
    let stereo = StereoLights::new(lights).ok_or(ModelError::NoLights)?;
    let mut added = vec![false; lights.len()];
    for &(i, img) in images {
        if i >= added.len() {
            return Err(ModelError::LightIndex(i));
        }
        if img.width != first.width || img.height != first.height {
            return Err(ModelError::SizeMismatch {
                expected: (first.width, first.height),
                found: (img.width, img.height),
            });
        }
        if std::mem::replace(&mut added[i], true) {
            return Err(ModelError::DuplicateImage(i));
        }
    }
    if let Some(missing) = added.iter().position(|a| !a) {
        return Err(ModelError::MissingImage(missing));
    }
    let map = ValueMap::new(space);
    let order: Vec<[f32; 3]> = images.iter().map(|&(i, _)| stereo.lights[i]).collect();
    let mut out = first;
    let photos = images.len();
    let stereo = &stereo;
    let fallbacks: u64 = out
        .normals
        .par_chunks_mut(REFINE_CHUNK)
        .zip(out.albedo.par_chunks_mut(REFINE_CHUNK))
        .zip(out.confidence.par_chunks_mut(REFINE_CHUNK))
        .enumerate()
        .map_init(
            || (Vec::new(), Vec::new(), Vec::new()),
            |(y, sums, prior), (c, ((nrm, alb), conf))| {
                let (start, m) = (c * REFINE_CHUNK, nrm.len());
                y.resize(photos * 3 * m, 0f32);
                for (i, &(_, img)) in images.iter().enumerate() {
                    map.rgb_planes_into(img, start, &mut y[i * 3 * m..(i + 1) * 3 * m]);
                }
                let mut fell = 0u64;
                for pass in 0..passes {
                    let last = pass + 1 == passes;
                    // g₀ = ρ·n as the previous pass left it (StereoRefiner::new)
                    prior.clear();
                    prior.resize(3 * m, 0f32);
                    for (t, (v, a)) in nrm.iter().zip(alb.iter()).enumerate() {
                        for ch in 0..3 {
                            prior[ch * m + t] = v[ch] * a;
                        }
                    }
                    sums.clear();
                    sums.resize(SUMS * m, 0f32);
                    add_chunk(sums, m, 0, m, y, 3 * m, &order, Some(prior));
                    for t in 0..m {
                        let mm: [f64; 6] = std::array::from_fn(|p| sums[p * m + t] as f64);
                        let b: [f64; 3] = std::array::from_fn(|ch| sums[(6 + ch) * m + t] as f64);
                        let (solved, fell_back) = solve_texel(&mm, b, stereo, last);
                        fell += (last && fell_back) as u64;
                        (nrm[t], alb[t], conf[t]) = solved.unwrap_or(([0.0, 0.0, 1.0], 0.0, 0.0));
                    }
                }
                fell
            },
        )
        .sum();
    out.fallbacks = fallbacks;
    Ok(out)
}

/// Allocates zeroed sum bands matching the accumulator's bands.
pub(super) fn zero_bands(width: u32, height: u32) -> Vec<Vec<f32>> {
    let texels = width as usize * height as usize;
    let band_texels = BAND_ROWS * width as usize;
    (0..texels.div_ceil(band_texels))
        .into_par_iter()
        .map(|b| vec![0f32; SUMS * band_texels.min(texels - b * band_texels)])
        .collect()
}

/// Mip levels 1, 2, … (down to 1 × 1) of level-0 normals: level L's texel
/// averages the level-0 texels of its 2^L × 2^L block that exist, the unit
/// normals summed and renormalised (docs/FORMAT.md, "Normal plane"), albedo and
/// confidence as plain means. Sums are carried down the levels unnormalised,
/// so each level is exactly the renormalised block average of level 0, not an
/// average of averages.
pub fn normal_mips(level0: &CaptureNormals) -> Vec<CaptureNormals> {
    let (mut w, mut h) = (level0.width as usize, level0.height as usize);
    // per texel: Σn (3), Σρ, Σconfidence, count
    let mut sums: Vec<[f64; 6]> = level0
        .normals
        .iter()
        .zip(&level0.albedo)
        .zip(&level0.confidence)
        .map(|((n, &a), &c)| [n[0] as f64, n[1] as f64, n[2] as f64, a as f64, c as f64, 1.0])
        .collect();
    let mut out = Vec::new();
    while w > 1 || h > 1 {
        let (pw, ph) = (w.div_ceil(2), h.div_ceil(2));
        let mut parent = vec![[0f64; 6]; pw * ph];
        for y in 0..h {
            for x in 0..w {
                let (s, p) = (&sums[y * w + x], &mut parent[(y / 2) * pw + x / 2]);
                for k in 0..6 {
                    p[k] += s[k];
                }
            }
        }
        let mut level = CaptureNormals {
            width: pw as u32,
            height: ph as u32,
            normals: Vec::with_capacity(pw * ph),
            albedo: Vec::with_capacity(pw * ph),
            confidence: Vec::with_capacity(pw * ph),
            fallbacks: 0,
        };
        for p in &parent {
            let len = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            level.normals.push(if len > 1e-12 {
                [(p[0] / len) as f32, (p[1] / len) as f32, (p[2] / len) as f32]
            } else {
                [0.0, 0.0, 1.0]
            });
            level.albedo.push((p[3] / p[5]) as f32);
            level.confidence.push((p[4] / p[5]) as f32);
        }
        out.push(level);
        sums = parent;
        (w, h) = (pw, ph);
    }
    out
}

/// The robust second pass: the same sums, with the samples the first
/// estimate explains badly rejected (module docs). Images are added a batch at
/// a time, in any order, each once.
pub struct StereoRefiner {
    width: u32,
    height: u32,
    lights: StereoLights,
    map: ValueMap,
    bands: Vec<Vec<f32>>,
    /// Planar g₀ = ρ·n per band.
    prior: Vec<Vec<f32>>,
    added: Vec<bool>,
}

impl StereoRefiner {
    /// A refiner of `first` (the first pass's estimate) for the capture's
    /// lights and value mapping.
    pub fn new(
        first: &CaptureNormals,
        lights: &[LightDir],
        space: crate::model::ValueSpace,
    ) -> Result<StereoRefiner, ModelError> {
        let lights_s = StereoLights::new(lights).ok_or(ModelError::NoLights)?;
        let band_texels = BAND_ROWS * first.width as usize;
        let prior = first
            .normals
            .chunks(band_texels)
            .zip(first.albedo.chunks(band_texels))
            .map(|(nrm, alb)| {
                let n = nrm.len();
                let mut p = vec![0f32; 3 * n];
                for (t, (v, a)) in nrm.iter().zip(alb).enumerate() {
                    for c in 0..3 {
                        p[c * n + t] = v[c] * a;
                    }
                }
                p
            })
            .collect();
        Ok(StereoRefiner {
            width: first.width,
            height: first.height,
            lights: lights_s,
            map: ValueMap::new(space),
            bands: zero_bands(first.width, first.height),
            prior,
            added: vec![false; lights.len()],
        })
    }

    /// Adds a batch of images, each with its index in the light set.
    pub fn add_batch(&mut self, batch: &[(usize, &Image)]) -> Result<(), ModelError> {
        for &(i, img) in batch {
            if i >= self.added.len() {
                return Err(ModelError::LightIndex(i));
            }
            if img.width != self.width || img.height != self.height {
                return Err(ModelError::SizeMismatch {
                    expected: (self.width, self.height),
                    found: (img.width, img.height),
                });
            }
            if self.added[i] {
                return Err(ModelError::DuplicateImage(i));
            }
            self.added[i] = true;
        }
        const CHUNK: usize = 1024;
        let band_texels = BAND_ROWS * self.width as usize;
        let map = &self.map;
        let lights: Vec<[f32; 3]> = batch.iter().map(|&(i, _)| self.lights.lights[i]).collect();
        self.bands
            .par_iter_mut()
            .zip(self.prior.par_iter())
            .enumerate()
            .for_each_init(Vec::new, |y, (b, (band, prior))| {
                let start = b * band_texels;
                let n = band.len() / SUMS;
                y.resize(batch.len() * 3 * CHUNK, 0f32);
                for t0 in (0..n).step_by(CHUNK) {
                    let m = CHUNK.min(n - t0);
                    for (i, &(_, img)) in batch.iter().enumerate() {
                        map.rgb_planes_into(img, start + t0, &mut y[i * 3 * CHUNK..i * 3 * CHUNK + 3 * m]);
                    }
                    add_chunk(band, n, t0, m, y, 3 * CHUNK, &lights, Some(prior));
                }
            });
        Ok(())
    }

    /// The refined estimate; every image must have been added.
    pub fn finish(self) -> Result<CaptureNormals, ModelError> {
        if let Some(missing) = self.added.iter().position(|a| !a) {
            return Err(ModelError::MissingImage(missing));
        }
        Ok(solve_bands(&self.bands, self.width, self.height, &self.lights))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::fit::{fit_images_with_normals, Accumulator, ColorMode};
    use crate::model::image::PixelData;
    use crate::model::lightset::{LightSolver, DEFAULT_RCOND};
    use crate::model::normals::angle_deg;
    use crate::model::ValueSpace;
    use crate::synth::{default_lights, quantise8, spread_lights, Scene, SceneData};

    /// 8-bit renders of a synth scene, as `relume synth --format png8` writes them.
    fn capture(scene: Scene, size: u32, lights: &[LightDir]) -> (SceneData, Vec<Image>) {
        let data = SceneData::new(scene, size, size, 7);
        let images = lights
            .iter()
            .map(|l| Image {
                width: size,
                height: size,
                channels: 3,
                data: PixelData::U8(data.render(l).iter().map(|&v| quantise8(v)).collect()),
            })
            .collect();
        (data, images)
    }

    /// Mean and 95th percentile of the angular error (degrees) against the scene.
    fn errors(data: &SceneData, est: &CaptureNormals) -> (f64, f64) {
        let w = est.width;
        let mut e: Vec<f64> = (0..est.normals.len())
            .map(|t| angle_deg(est.normals[t], data.normal(t as u32 % w, t as u32 / w)))
            .collect();
        let mean = e.iter().sum::<f64>() / e.len() as f64;
        e.sort_by(f64::total_cmp);
        (mean, e[e.len() * 95 / 100])
    }

    fn first_pass(lights: &[LightDir], images: &[Image]) -> CaptureNormals {
        let solver = LightSolver::new(lights, DEFAULT_RCOND).unwrap();
        let mut acc = Accumulator::new(
            images[0].width,
            images[0].height,
            lights.len(),
            ValueSpace::Encoded,
        )
        .unwrap()
        .with_normals();
        let batch: Vec<(usize, &Image)> = images.iter().enumerate().collect();
        acc.add_batch(&solver, &batch).unwrap();
        acc.finish(&solver, ColorMode::Fit, None, 255.0)
            .unwrap()
            .normals
            .unwrap()
    }

    /// Angular errors against the scene's normals, (mean, p95) in degrees,
    /// of the first pass and after the robust passes, and the robust
    /// estimate; the errors from the fitted coefficients are only printed
    /// (`--nocapture`, the README's table).
    struct Figures {
        first: (f64, f64),
        robust: (f64, f64),
        est: CaptureNormals,
    }

    fn figures(scene: Scene, size: u32, lights: &[LightDir]) -> Figures {
        let (data, images) = capture(scene, size, lights);
        let first = errors(&data, &first_pass(lights, &images));
        let fit = fit_images_with_normals(
            lights,
            &images,
            None,
            ColorMode::Fit,
            ValueSpace::Encoded,
            DEFAULT_RCOND,
        )
        .unwrap();
        let est = fit.normals.unwrap();
        let robust = errors(&data, &est);
        let from_coefs = errors(
            &data,
            &CaptureNormals {
                normals: crate::model::normals::normals_of_float(&fit.maps).normals,
                ..est.clone()
            },
        );
        eprintln!(
            "{scene:?}, {} lights: first pass mean {:.3}° p95 {:.3}°; robust mean {:.3}° p95 {:.3}°; from coefficients mean {:.3}° p95 {:.3}°",
            lights.len(),
            first.0, first.1, robust.0, robust.1, from_coefs.0, from_coefs.1
        );
        Figures { first, robust, est }
    }

    /// The fused passes ([`refine`]) against a [`StereoRefiner`] per pass,
    /// images added in batches of 3: the same normals, albedo, confidence and
    /// fallbacks, bit for bit, on a glossy scene with shadows and highlights
    /// and a size that is no multiple of the chunk.
    #[test]
    fn fused_refinement_is_the_refiner_chain_to_the_bit() {
        for (scene, size, lights) in [
            (Scene::Bumps, 45, spread_lights(24)),
            (Scene::Slippery, 37, default_lights()),
        ] {
            let (_, images) = capture(scene, size, &lights);
            let first = first_pass(&lights, &images);
            let mut chained = first.clone();
            for _ in 0..crate::model::fit::STEREO_REFINEMENTS {
                let mut refiner = StereoRefiner::new(&chained, &lights, ValueSpace::Encoded).unwrap();
                let all: Vec<(usize, &Image)> = images.iter().enumerate().collect();
                for batch in all.chunks(3) {
                    refiner.add_batch(batch).unwrap();
                }
                chained = refiner.finish().unwrap();
            }
            let all: Vec<(usize, &Image)> = images.iter().enumerate().collect();
            let fused = refine(
                first,
                &all,
                &lights,
                ValueSpace::Encoded,
                crate::model::fit::STEREO_REFINEMENTS,
            )
            .unwrap();
            let bits = |n: &CaptureNormals| -> Vec<u32> {
                n.normals
                    .iter()
                    .flatten()
                    .chain(&n.albedo)
                    .chain(&n.confidence)
                    .map(|v| v.to_bits())
                    .collect()
            };
            assert_eq!(fused.fallbacks, chained.fallbacks, "{scene:?}");
            let (a, b) = (bits(&fused), bits(&chained));
            assert_eq!(a.len(), b.len());
            let differing = a.iter().zip(&b).filter(|(x, y)| x != y).count();
            assert_eq!(differing, 0, "{scene:?}: {differing} values differ");
        }
    }

    /// [`at_least_eigenvalue`] against the closed form on random symmetric
    /// positive semidefinite matrices (sums of outer products, as M is) and
    /// limits around their λ_min.
    #[test]
    fn semidefinite_test_agrees_with_the_closed_form() {
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        for _ in 0..2000 {
            let mut m = [0f64; 6];
            let k = 1 + (next() * 6.0) as usize;
            for _ in 0..k {
                let l = [next() * 2.0 - 1.0, next() * 2.0 - 1.0, next()];
                add_outer(&mut m, l, 1.0);
            }
            let lambda = min_eigenvalue(&m);
            let trace = m[0] + m[1] + m[2];
            // limits as the fit sets them (a share of the light set's λ_min,
            // far above rounding at M's scale), near λ_min when it has one
            let mut limits = vec![0.02 * trace, 0.3 * trace];
            if lambda > 1e-6 * trace {
                limits.extend([0.5, 0.9, 0.999, 1.001, 1.1, 2.0].map(|f| lambda * f));
            }
            for tau in limits {
                assert_eq!(
                    at_least_eigenvalue(&m, tau),
                    lambda >= tau,
                    "{m:?} τ {tau} λ {lambda}"
                );
                checked += 1;
            }
        }
        assert!(checked > 5000, "{checked}");
    }

    #[test]
    fn lambert_scene_normals_within_one_degree() {
        for lights in [default_lights(), spread_lights(24), spread_lights(80)] {
            let f = figures(Scene::Lambert, 96, &lights);
            let (mean, mean1) = (f.robust.0, f.first.0);
            assert!(mean <= 1.0 && mean1 <= 1.0, "{mean} {mean1}");
            assert!(f.est.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
        }
    }

    #[test]
    fn bump_scene_normals_reject_highlights() {
        for lights in [default_lights(), spread_lights(24), spread_lights(80)] {
            let (mean, p95) = figures(Scene::Bumps, 128, &lights).robust;
            assert!(mean <= 3.0 && p95 <= 10.0, "mean {mean} p95 {p95}");
        }
    }

    /// An sRGB-encoded capture (what a camera writes): the renders encoded
    /// with the sRGB curve, then quantised to 8 bits; normals (mean, p95) with
    /// the stereo samples as stored and linearised.
    fn srgb_figures(scene: Scene, size: u32) -> ((f64, f64), (f64, f64)) {
        use crate::model::image::linear_to_srgb;
        let lights = default_lights();
        let data = SceneData::new(scene, size, size, 7);
        let images: Vec<Image> = lights
            .iter()
            .map(|l| Image {
                width: size,
                height: size,
                channels: 3,
                data: PixelData::U8(
                    data.render(l)
                        .iter()
                        .map(|&v| quantise8(linear_to_srgb(v.clamp(0.0, 1.0))))
                        .collect(),
                ),
            })
            .collect();
        let run = |stereo: ValueSpace| {
            let fit = crate::model::fit::fit_images_with_normals_in(
                &lights,
                &images,
                None,
                ColorMode::Fit,
                ValueSpace::Encoded,
                DEFAULT_RCOND,
                stereo,
            )
            .unwrap();
            errors(&data, &fit.normals.unwrap())
        };
        (run(ValueSpace::Encoded), run(ValueSpace::Linear))
    }

    #[test]
    fn linearising_an_srgb_capture_helps_the_stereo() {
        for (scene, size) in [(Scene::Lambert, 96), (Scene::Bumps, 128)] {
            let (stored, linear) = srgb_figures(scene, size);
            eprintln!(
                "{scene:?} {size}², sRGB-encoded 8-bit capture, 40 lights: stereo on the stored values mean {:.3}° p95 {:.3}°, linearised mean {:.3}° p95 {:.3}°",
                stored.0, stored.1, linear.0, linear.1
            );
            assert!(linear.0 < stored.0, "{scene:?}: {linear:?} vs {stored:?}");
            if scene == Scene::Lambert {
                assert!(linear.0 <= 1.0, "{linear:?}");
            }
        }
    }

    #[test]
    fn mips_are_the_renormalised_block_average_of_level_0() {
        let lights = default_lights();
        // odd sizes: partial blocks at the right and bottom edges
        let (_, images) = capture(Scene::Bumps, 45, &lights);
        let fit = fit_images_with_normals(
            &lights,
            &images,
            None,
            ColorMode::Fit,
            ValueSpace::Encoded,
            DEFAULT_RCOND,
        )
        .unwrap();
        let level0 = fit.normals.unwrap();
        let mips = normal_mips(&level0);
        assert_eq!(mips.len(), 6, "45 → 23 → 12 → 6 → 3 → 2 → 1");
        assert_eq!((mips[5].width, mips[5].height), (1, 1));
        let mut worst: f64 = 0.0;
        for (l, level) in mips.iter().enumerate() {
            let block = 1usize << (l + 1);
            for py in 0..level.height as usize {
                for px in 0..level.width as usize {
                    let mut sum = [0f64; 3];
                    for y in py * block..((py + 1) * block).min(45) {
                        for x in px * block..((px + 1) * block).min(45) {
                            let n = level0.normals[y * 45 + x];
                            (0..3).for_each(|c| sum[c] += n[c] as f64);
                        }
                    }
                    let expect = sum.map(|v| v as f32);
                    let got = level.normals[py * level.width as usize + px];
                    worst = worst.max(angle_deg(got, expect));
                    let len = got.iter().map(|v| v * v).sum::<f32>().sqrt();
                    assert!((len - 1.0).abs() < 1e-5, "level {} not unit: {len}", l + 1);
                }
            }
        }
        eprintln!("mips vs block average of level 0: worst {worst:.2e}°");
        assert!(worst <= 1e-3, "{worst}");
    }

    #[test]
    fn coplanar_lights_give_no_normals_and_say_so() {
        // every light in the x–z plane: M has rank 2
        let lights: Vec<LightDir> = (0..9)
            .map(|i| {
                LightDir::from_azimuth_elevation(if i % 2 == 0 { 0.0 } else { 180.0 }, 20.0 + 8.0 * i as f64)
                    .unwrap()
            })
            .collect();
        let (_, images) = capture(Scene::Lambert, 16, &lights);
        let fit = fit_images_with_normals(
            &lights,
            &images,
            None,
            ColorMode::Fit,
            ValueSpace::Encoded,
            DEFAULT_RCOND,
        )
        .unwrap();
        assert!(fit.normals.is_none());
        assert!(
            fit.report
                .warnings
                .iter()
                .any(|w| w.contains("no normals could be estimated")),
            "{:?}",
            fit.report.warnings
        );
    }
}
