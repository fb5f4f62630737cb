//! Streaming least-squares fit of colour × biquadratic luminance, per texel.
//!
//! Images arrive one batch at a time, in any order. For every texel the
//! accumulator keeps the per-channel coefficients k_c = P y_c for c ∈ {R, G, B}
//! (18 values; image i adds column i of the pseudo-inverse P times its value)
//! and Σ y² (one value): 19 f32, 76 bytes per texel whatever N is, and the
//! largest value seen (4 bytes). A batch of B
//! images is added in one pass over the accumulator, band by band, so the band
//! stays in cache. [`Accumulator::finish`] then solves, per texel:
//!
//! - a texel whose largest value is at most the noise floor
//!   ([`image::black_level`]) is black: not solved, its model zero, its RSS
//!   Σy² (and counted in the report);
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
use super::image::{self, Image, ValueMap, ValueSpace};
use super::lightset::{Conditioning, LightSolver};
use super::maps::FloatMaps;
use super::ModelError;

mod accumulate;
mod band;
mod finish;
mod solve;
mod stereo;

pub use band::{BandedFit, SolvedRows, BAND_BYTES_PER_TEXEL};

use solve::solve_lanes;
pub(crate) use solve::{refactor_lanes, top_eigenvector, LANES};
pub use stereo::{
    normal_mips, normals_possible, CaptureNormals, StereoRefiner, SHADOW_LEVEL, SPECULAR_CONE_DEG,
    SPECULAR_MARGIN,
};

const ACC: usize = 3 * TERMS + 1;
/// Rows per accumulator band: the unit of parallel work and of freeing memory.
const BAND_ROWS: usize = 8;
/// At most this many sample values are kept for the per-light RMSE.
pub const SAMPLE_VALUES: usize = 1 << 21;

/// How the colour map is obtained (docs/CONVENTIONS.md).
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

impl ColorMode {
    /// Every mode, in the order the documentation lists them.
    pub const ALL: [ColorMode; 3] = [ColorMode::Auto, ColorMode::Ambient, ColorMode::Fit];

    /// The mode's name: what `--color`/`?color=` take, serde writes and reports show.
    pub fn as_str(self) -> &'static str {
        match self {
            ColorMode::Auto => "auto",
            ColorMode::Ambient => "ambient",
            ColorMode::Fit => "fit",
        }
    }
}

impl std::fmt::Display for ColorMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for ColorMode {
    type Err = ModelError;
    /// A name of [`ColorMode::as_str`], case and surrounding blanks aside.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let name = s.trim().to_ascii_lowercase();
        ColorMode::ALL
            .into_iter()
            .find(|m| m.as_str() == name)
            .ok_or(ModelError::BadColorMode(name))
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
    /// Texels below the noise floor in every photo ([`image::NOISE_FLOOR`]):
    /// not solved: their colour and coefficients are zero.
    /// Not written when 0, so archives of captures without them are as before.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub black_texels: u64,
    /// Photos left out of the light matrix: clipped (black or saturated) in
    /// at least [`CLIPPED_PHOTO_SHARE`] of their texels. Not written when none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub left_out_photos: Vec<LeftOutPhoto>,
    pub warnings: Vec<String>,
    /// How the lights were obtained when the capture had no `.lp` (spheres or
    /// a `.dome` file): the detected `.lp`, per-photo confidences, warnings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light_detection: Option<crate::model::LightDetection>,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// A photo carries no shading to fit when at least this share of its texels
/// is clipped, black or saturated ([`image::ClipCount`]): it is left out of
/// the light matrix, not fitted as data.
pub const CLIPPED_PHOTO_SHARE: f64 = 0.995;

/// A photo the fit left out, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LeftOutPhoto {
    /// Its name in the capture.
    pub name: String,
    /// The share of its texels below the noise floor.
    pub black: f64,
    /// The share of its texels at the clip value.
    pub saturated: f64,
}

impl LeftOutPhoto {
    /// The photo `name` with `counts` of its `texels`, if it is to be left
    /// out ([`CLIPPED_PHOTO_SHARE`]).
    pub fn judge(name: &str, counts: image::ClipCount, texels: u64) -> Option<LeftOutPhoto> {
        let share = |n: u64| n as f64 / texels.max(1) as f64;
        let (black, saturated) = (share(counts.black), share(counts.saturated));
        (black + saturated >= CLIPPED_PHOTO_SHARE).then(|| LeftOutPhoto {
            name: name.to_string(),
            black,
            saturated,
        })
    }

    /// The report's warning about it.
    pub fn warning(&self) -> String {
        let what = if self.black >= CLIPPED_PHOTO_SHARE {
            "black"
        } else if self.saturated >= CLIPPED_PHOTO_SHARE {
            "saturated"
        } else {
            "black or saturated"
        };
        format!(
            "photo '{}' left out of the fit: {:.1}% of its texels are {what} ({:.1}% black, {:.1}% saturated)",
            self.name,
            100.0 * (self.black + self.saturated),
            100.0 * self.black,
            100.0 * self.saturated
        )
    }
}

/// The result of a fit: float maps, the RMS-residual map, the report.
#[derive(Clone, Debug)]
pub struct FitResult {
    pub maps: FloatMaps,
    /// Per-texel RMS residual over lights and channels, in value units.
    pub residual: Vec<f32>,
    pub report: FitReport,
    /// Normals by photometric stereo in the same pass (the first, shadow-
    /// rejecting estimate; [`StereoRefiner`] is the robust second pass). None
    /// unless asked for ([`Accumulator::with_normals`]) or when the lights span
    /// fewer than three directions.
    pub normals: Option<CaptureNormals>,
}

/// Per-texel accumulators for one capture, or for a band of its rows
/// ([`Accumulator::for_rows`]), in bands of [`BAND_ROWS`] rows, each band
/// planar: ACC planes (b_R0..5, b_G0..5, b_B0..5, Σy²) of its texels.
pub struct Accumulator {
    width: u32,
    /// Rows accumulated (the image's height, or the band's).
    height: u32,
    lights: usize,
    bands: Vec<Vec<f32>>,
    map: ValueMap,
    space: ValueSpace,
    added: Vec<bool>,
    /// The image's texel index of the first accumulated texel (0 for a whole image).
    first_texel: usize,
    /// Texels between per-light samples, over the whole image.
    sample_stride: usize,
    /// The image's index of the first sample held (0 for a whole image).
    first_sample: usize,
    /// samples[light][s * 3 + c], s counted from `first_sample`
    samples: Vec<Vec<f32>>,
    /// Photometric-stereo sums, banded like `bands` (stereo::SUMS planes).
    stereo: Option<Vec<Vec<f32>>>,
    /// The stereo samples' mapping when it differs from the fit's.
    stereo_map: Option<ValueMap>,
    /// Per band, every texel's largest value over the images and channels
    /// added: a texel at most [`image::black_level`] in every photo is black,
    /// left unsolved (zero) and counted ([`FitReport::black_texels`]).
    peaks: Vec<Vec<f32>>,
    /// The black level of the images added (set by the first batch, from
    /// its sample kind).
    black_level: Option<f32>,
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
    fit_in_memory(lights, images, ambient, mode, space, rcond, None)
}

/// Robust passes [`fit_images_with_normals`] makes after the first.
pub const STEREO_REFINEMENTS: usize = 2;

/// [`fit_images`] with the photometric-stereo normals: the first pass's
/// shadow-rejecting estimate, then [`STEREO_REFINEMENTS`] robust passes over
/// the images (in memory here, so each is cheap).
pub fn fit_images_with_normals(
    lights: &[LightDir],
    images: &[Image],
    ambient: Option<&Image>,
    mode: ColorMode,
    space: ValueSpace,
    rcond: f64,
) -> Result<FitResult, ModelError> {
    fit_in_memory(lights, images, ambient, mode, space, rcond, Some(space))
}

/// [`fit_images_with_normals`] with the stereo samples mapped into
/// `stereo_space` ([`Accumulator::with_normals_in`]): `Linear` for sRGB photos.
pub fn fit_images_with_normals_in(
    lights: &[LightDir],
    images: &[Image],
    ambient: Option<&Image>,
    mode: ColorMode,
    space: ValueSpace,
    rcond: f64,
    stereo_space: ValueSpace,
) -> Result<FitResult, ModelError> {
    fit_in_memory(lights, images, ambient, mode, space, rcond, Some(stereo_space))
}

/// The in-memory fit in batches of 4 images; with `normals` (the stereo
/// samples' space), the stereo sums too and the robust refinement passes.
fn fit_in_memory(
    lights: &[LightDir],
    images: &[Image],
    ambient: Option<&Image>,
    mode: ColorMode,
    space: ValueSpace,
    rcond: f64,
    normals: Option<ValueSpace>,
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
    if let Some(stereo_space) = normals {
        acc = acc.with_normals_in(stereo_space);
    }
    let unit = match first.data {
        super::image::PixelData::F32(_) => 1.0,
        _ => 255.0,
    };
    let batches = || {
        images.chunks(4).enumerate().map(|(start, chunk)| {
            chunk
                .iter()
                .enumerate()
                .map(|(i, img)| (start * 4 + i, img))
                .collect::<Vec<(usize, &Image)>>()
        })
    };
    for batch in batches() {
        acc.add_batch(&solver, &batch)?;
    }
    let mut result = acc.finish(&solver, mode, ambient, unit)?;
    if let Some(stereo_space) = normals {
        if let Some(first) = result.normals.take() {
            let all: Vec<(usize, &Image)> = images.iter().enumerate().collect();
            result.normals = Some(stereo::refine(
                first,
                &all,
                lights,
                stereo_space,
                STEREO_REFINEMENTS,
            )?);
        }
    }
    Ok(result)
}

#[cfg(test)]
mod tests;
