//! Solving every accumulated texel and measuring the fit: maps, residual map
//! and report.

use super::*;

/// What solving an accumulator's texels gives, for a whole image or a band
/// of its rows: [`assemble`] makes the fit's result of a whole image's parts.
pub(super) struct Solved {
    /// The colour mode applied (`ambient` or `fit`).
    pub mode: ColorMode,
    pub maps: FloatMaps,
    pub residual: Vec<f32>,
    /// Per [`BAND_ROWS`]-row band, in order: (ambient fallbacks, Σ RSS,
    /// black texels).
    pub parts: Vec<(u64, f64, u64)>,
    /// The per-light samples the accumulator held (its `first_sample` on).
    pub samples: Vec<Vec<f32>>,
    /// The first-pass normals; None without stereo sums or lights for them.
    pub normals: Option<CaptureNormals>,
}

/// The colour mode a fit applies given whether there is an ambient photo.
pub(super) fn resolve_mode(mode: ColorMode, has_ambient: bool) -> Result<ColorMode, ModelError> {
    Ok(match (mode, has_ambient) {
        (ColorMode::Auto, true) | (ColorMode::Ambient, true) => ColorMode::Ambient,
        (ColorMode::Ambient, false) => return Err(ModelError::NoAmbient),
        (_, _) => ColorMode::Fit,
    })
}

impl Accumulator {
    /// Solves every texel. `ambient` is the ambient photo (same size) when the
    /// mode is `ambient` (or `auto` with a photo).
    pub fn finish(
        self,
        solver: &LightSolver,
        mode: ColorMode,
        ambient: Option<&Image>,
        rmse_unit: f64,
    ) -> Result<FitResult, ModelError> {
        let (width, height, space, stride) = (self.width, self.height, self.space, self.sample_stride);
        let stereo_asked = self.stereo.is_some();
        let s = self.solve(solver, mode, ambient)?;
        Ok(assemble(
            Whole {
                width,
                height,
                space,
                sample_stride: stride,
                stereo_asked,
                rmse_unit,
                sampled: None,
            },
            solver,
            s,
        ))
    }

    /// Solves every accumulated texel (every image must have been added).
    pub(super) fn solve(
        self,
        solver: &LightSolver,
        mode: ColorMode,
        ambient: Option<&Image>,
    ) -> Result<Solved, ModelError> {
        if let Some(missing) = self.added.iter().position(|a| !a) {
            return Err(ModelError::MissingImage(missing));
        }
        let mode = resolve_mode(mode, ambient.is_some())?;
        if let Some(a) = ambient {
            if a.width != self.width || a.height != self.height {
                return Err(ModelError::SizeMismatch {
                    expected: (self.width, self.height),
                    found: (a.width, a.height),
                });
            }
        }
        let (width, height) = (self.width, self.height);
        let normals = self.stereo.as_ref().and_then(|bands| {
            let lights = stereo::StereoLights::new(solver.lights())?;
            Some(stereo::solve_bands(bands, width, height, &lights))
        });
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
        let black_level = self.black_level.unwrap_or(f32::NEG_INFINITY);
        let parts: Vec<(u64, f64, u64)> = self
            .bands
            .into_par_iter()
            .zip(self.peaks.into_par_iter())
            .zip(maps.color.par_chunks_mut(band_texels * 3))
            .zip(maps.coef.par_chunks_mut(band_texels * TERMS))
            .zip(residual.par_chunks_mut(band_texels))
            .enumerate()
            .map(|(b, ((((band, peaks), color), coef), res))| {
                let mut fallback = 0u64;
                let mut rss_sum = 0f64;
                let mut blacks = 0u64;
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
                    // Black texels are not solved: their model is zero, so
                    // their RSS is Σy² exactly. A group of them only is skipped.
                    let black: [bool; LANES] =
                        std::array::from_fn(|l| l < lanes && peaks[t0 + l] <= black_level);
                    let s = if black[..lanes].iter().all(|&b| b) {
                        solve::LaneSolution {
                            base: [[0f32; LANES]; 3],
                            k: [[0f32; LANES]; TERMS],
                            rss: yy,
                            fell_back: [false; LANES],
                        }
                    } else {
                        let mut s = solve_lanes(&k, &yy, &g, amb_lanes.as_ref());
                        for l in (0..lanes).filter(|&l| black[l]) {
                            (0..3).for_each(|c| s.base[c][l] = 0.0);
                            (0..TERMS).for_each(|j| s.k[j][l] = 0.0);
                            s.rss[l] = yy[l];
                            s.fell_back[l] = false;
                        }
                        s
                    };
                    blacks += black.iter().filter(|&&b| b).count() as u64;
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
                (fallback, rss_sum, blacks)
            })
            .collect();
        Ok(Solved {
            mode,
            maps,
            residual,
            parts,
            samples: self.samples,
            normals,
        })
    }
}

/// What [`assemble`] needs to know of the whole image.
pub(super) struct Whole {
    pub width: u32,
    pub height: u32,
    pub space: ValueSpace,
    pub sample_stride: usize,
    /// Whether the stereo sums were accumulated (normals asked for).
    pub stereo_asked: bool,
    pub rmse_unit: f64,
    /// The sampled texels' colour and coefficients, one per sample in order,
    /// when the solved maps are not kept whole (a streamed fit); None: they
    /// are read from the whole maps every `sample_stride` texels.
    pub sampled: Option<FloatMaps>,
}

/// The fit's result from the whole image's solved parts (`s`, its bands'
/// parts in order): the per-light RMSE on the samples and the report. The
/// totals are summed in band order, so the same parts give the same bits
/// however they were computed.
pub(super) fn assemble(whole: Whole, solver: &LightSolver, s: Solved) -> FitResult {
    let Whole {
        width,
        height,
        space,
        sample_stride: stride,
        stereo_asked,
        rmse_unit,
        sampled,
    } = whole;
    let Solved {
        mode,
        maps,
        residual,
        parts,
        samples,
        normals,
    } = s;
    let n_lights = samples.len();
    let texels = width as usize * height as usize;
    let values_per_texel = (3 * n_lights) as f64;
    let (fallback, rss_total, black_texels) = parts
        .iter()
        .fold((0u64, 0f64, 0u64), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    // per-light RMSE on the sample, with the final model
    let n_samples = texels.div_ceil(stride);
    let lights = solver.lights();
    // the same values either way: the sampled texels of the whole maps, or
    // their copies kept as the bands were solved
    let (at, step) = match &sampled {
        Some(s) => (s, 1),
        None => (&maps, stride),
    };
    let per_light: Vec<f64> = (0..n_lights)
        .into_par_iter()
        .map(|i| {
            let b = lights[i].basis_f32();
            let mut sum = 0f64;
            for s in 0..n_samples {
                let t = s * step;
                let f = crate::model::basis::eval_f32(&at.coef[t * TERMS..t * TERMS + TERMS], &b);
                for c in 0..3 {
                    let d = samples[i][s * 3 + c] - at.color[t * 3 + c] * f;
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
    if n_lights < TERMS {
        warnings.push(format!(
                "{n_lights} lights: the full biquadratic needs at least {TERMS}; only the supported terms were fitted"
            ));
    }
    if stereo_asked && normals.is_none() {
        warnings.push(
            "the lights span fewer than three directions: no normals could be estimated from the capture"
                .to_string(),
        );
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
        value_space: space,
        conditioning: cond,
        rmse_unit,
        training_rmse: (rss_total.max(0.0) / (texels as f64 * values_per_texel)).sqrt() * rmse_unit,
        training_rmse_per_light: per_light,
        per_light_sample_texels: n_samples,
        ambient_fallback_texels: fallback,
        black_texels,
        left_out_photos: Vec::new(),
        warnings,
        light_detection: None,
    };
    FitResult {
        maps,
        residual,
        report,
        normals,
    }
}
