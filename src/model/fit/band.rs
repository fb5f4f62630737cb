//! The fit a band of rows at a time: every photo's rows of one band are
//! added, the band is solved and, with normals, its robust stereo passes run
//! on the same rows, before the next band is read. Only the band's
//! accumulators and rows are alive besides the output maps, so the decode
//! side's memory does not grow with the image or the photo count, and no
//! photo is decoded twice.
//!
//! The texels see the same sums in the same order as in the whole-image
//! [`Accumulator`] (bands start on [`BAND_ROWS`] boundaries, the per-band
//! totals are summed in order), so the result is the same to the bit.

use super::finish::{assemble, Solved, Whole};
use super::*;

/// Bytes per texel a band needs besides its photo rows, at most (with
/// normals): the accumulator (76) and its peak value (4, for the black
/// texels), the stereo sums (36), the robust pass's sums and prior (48) and
/// the band's solved maps, residual and normals (60).
pub const BAND_BYTES_PER_TEXEL: usize = 76 + 4 + 36 + 48 + 60;

/// One band's solved rows, as [`BandedFit::solve_band_with`] hands them out.
pub struct SolvedRows {
    /// The band's first row in the image.
    pub y0: u32,
    /// The band's colour and coefficient maps (`width × rows`).
    pub maps: FloatMaps,
    /// The band's residual map, one value per texel.
    pub residual: Vec<f32>,
    /// The band's normals after the robust passes; None without normals.
    pub normals: Option<CaptureNormals>,
}

/// A fit fed band by band ([`BandedFit::next_rows`] says how many rows the
/// next band must have).
pub struct BandedFit<'s> {
    solver: &'s LightSolver,
    width: u32,
    height: u32,
    space: ValueSpace,
    /// The stereo samples' value space; None: no normals asked for.
    stereo: Option<ValueSpace>,
    mode: ColorMode,
    band_rows: u32,
    /// Rows fitted so far.
    done: u32,
    /// Whether the solved rows are kept in whole-image maps ([`BandedFit::new`])
    /// or only handed out ([`BandedFit::streamed`]).
    keep: bool,
    solved: Solved,
    /// The colour and coefficients of the per-light sample texels, one per
    /// sample: what the per-light RMSE needs of the maps once they are gone.
    sampled: FloatMaps,
    sample_stride: usize,
}

impl<'s> BandedFit<'s> {
    /// A fit of a `width × height` capture for `solver`'s lights, in bands of
    /// about `band_rows` rows (rounded up to a multiple of [`BAND_ROWS`]);
    /// `stereo`: the stereo samples' value space when normals are asked for.
    /// The solved rows are kept: [`BandedFit::finish`] returns whole maps.
    pub fn new(
        solver: &'s LightSolver,
        width: u32,
        height: u32,
        space: ValueSpace,
        stereo: Option<ValueSpace>,
        mode: ColorMode,
        band_rows: u32,
    ) -> Result<Self, ModelError> {
        Self::make(solver, width, height, space, stereo, mode, band_rows, true)
    }

    /// As [`BandedFit::new`], but nothing image-sized is kept: each band's
    /// rows are handed to the caller by [`BandedFit::solve_band_with`] and
    /// [`BandedFit::finish_streamed`] returns the report alone.
    pub fn streamed(
        solver: &'s LightSolver,
        width: u32,
        height: u32,
        space: ValueSpace,
        stereo: Option<ValueSpace>,
        mode: ColorMode,
        band_rows: u32,
    ) -> Result<Self, ModelError> {
        Self::make(solver, width, height, space, stereo, mode, band_rows, false)
    }

    #[allow(clippy::too_many_arguments)]
    fn make(
        solver: &'s LightSolver,
        width: u32,
        height: u32,
        space: ValueSpace,
        stereo: Option<ValueSpace>,
        mode: ColorMode,
        band_rows: u32,
        keep: bool,
    ) -> Result<Self, ModelError> {
        if width == 0 || height == 0 {
            return Err(ModelError::EmptyImage);
        }
        let lights = solver.lights().len();
        let texels = width as usize * height as usize;
        let sample_stride = accumulate::sample_stride(texels, lights);
        let n_samples = texels.div_ceil(sample_stride);
        let step = BAND_ROWS as u32;
        let (mw, mh) = if keep { (width, height) } else { (0, 0) };
        Ok(BandedFit {
            solver,
            width,
            height,
            space,
            stereo,
            mode,
            band_rows: band_rows.max(1).div_ceil(step) * step,
            done: 0,
            keep,
            solved: Solved {
                mode,
                maps: FloatMaps::zeros(mw, mh),
                residual: vec![0f32; mw as usize * mh as usize],
                parts: Vec::new(),
                samples: (0..lights).map(|_| vec![0f32; n_samples * 3]).collect(),
                normals: None,
            },
            sampled: FloatMaps::zeros(n_samples as u32, 1),
            sample_stride,
        })
    }

    /// Rows of the next band: 0 when every row was fitted.
    pub fn next_rows(&self) -> u32 {
        self.band_rows.min(self.height - self.done)
    }

    /// Rows fitted so far.
    pub fn rows_done(&self) -> u32 {
        self.done
    }

    /// Adds the next band: every light's rows (`width × next_rows()` images,
    /// each with its index in the light set) and the ambient photo's when the
    /// colour comes from it; solves the band and runs its robust stereo passes.
    pub fn add_band(
        &mut self,
        images: &[(usize, &Image)],
        ambient: Option<&Image>,
    ) -> Result<(), ModelError> {
        self.add_band_with(images, ambient, &mut |_| {})
    }

    /// As [`BandedFit::add_band`], calling `phase` as each phase ends
    /// (`accumulate`, `solve`, `normals`): how a caller times them. The rows
    /// go into the whole maps (a fit made by [`BandedFit::new`]).
    pub fn add_band_with(
        &mut self,
        images: &[(usize, &Image)],
        ambient: Option<&Image>,
        phase: &mut dyn FnMut(&'static str),
    ) -> Result<(), ModelError> {
        let band = self.solve_band_with(images, ambient, phase)?;
        if !self.keep {
            return Ok(());
        }
        let (w, h) = (self.width, self.height);
        let out = &mut self.solved;
        let (t0, n) = (band.y0 as usize * w as usize, band.residual.len());
        out.maps.color[t0 * 3..(t0 + n) * 3].copy_from_slice(&band.maps.color);
        out.maps.coef[t0 * TERMS..(t0 + n) * TERMS].copy_from_slice(&band.maps.coef);
        out.residual[t0..t0 + n].copy_from_slice(&band.residual);
        if let Some(normals) = band.normals {
            let all = out.normals.get_or_insert_with(|| CaptureNormals {
                width: w,
                height: h,
                normals: vec![[0.0, 0.0, 1.0]; w as usize * h as usize],
                albedo: vec![0.0; w as usize * h as usize],
                confidence: vec![0.0; w as usize * h as usize],
                fallbacks: 0,
            });
            all.normals[t0..t0 + n].copy_from_slice(&normals.normals);
            all.albedo[t0..t0 + n].copy_from_slice(&normals.albedo);
            all.confidence[t0..t0 + n].copy_from_slice(&normals.confidence);
            all.fallbacks += normals.fallbacks;
        }
        Ok(())
    }

    /// Fits the next band as [`BandedFit::add_band_with`] does and returns
    /// its solved rows; a streamed fit keeps of them only the per-light
    /// sample texels and the report's sums.
    pub fn solve_band_with(
        &mut self,
        images: &[(usize, &Image)],
        ambient: Option<&Image>,
        phase: &mut dyn FnMut(&'static str),
    ) -> Result<SolvedRows, ModelError> {
        let rows = self.next_rows();
        if rows == 0 {
            return Err(ModelError::SizeMismatch {
                expected: (self.width, 0),
                found: (self.width, images.first().map_or(0, |(_, i)| i.height)),
            });
        }
        let (w, y0) = (self.width, self.done);
        let lights = self.solver.lights().len();
        let mut acc = Accumulator::for_rows(w, self.height, y0, rows, lights, self.space)?;
        if let Some(space) = self.stereo {
            acc = acc.with_normals_in(space);
        }
        let first_sample = acc.first_sample;
        acc.add_batch(self.solver, images)?;
        phase("accumulate");
        let band = acc.solve(self.solver, self.mode, ambient)?;
        let out = &mut self.solved;
        out.mode = band.mode;
        let t0 = y0 as usize * w as usize;
        out.parts.extend_from_slice(&band.parts);
        for (all, part) in out.samples.iter_mut().zip(&band.samples) {
            all[first_sample * 3..first_sample * 3 + part.len()].copy_from_slice(part);
        }
        // the sample texels' maps: sample s is texel s · stride
        let in_band = band.samples.first().map_or(0, |p| p.len() / 3);
        for s in first_sample..first_sample + in_band {
            let t = s * self.sample_stride - t0;
            self.sampled.color[s * 3..s * 3 + 3].copy_from_slice(&band.maps.color[t * 3..t * 3 + 3]);
            self.sampled.coef[s * TERMS..(s + 1) * TERMS]
                .copy_from_slice(&band.maps.coef[t * TERMS..(t + 1) * TERMS]);
        }
        phase("solve");
        let normals = match band.normals {
            Some(mut normals) => {
                let space = self.stereo.unwrap_or(self.space);
                normals = stereo::refine(normals, images, self.solver.lights(), space, STEREO_REFINEMENTS)?;
                if !self.keep {
                    // what the report needs to know: that there were normals
                    let seen = out.normals.get_or_insert_with(|| CaptureNormals {
                        width: 0,
                        height: 0,
                        normals: Vec::new(),
                        albedo: Vec::new(),
                        confidence: Vec::new(),
                        fallbacks: 0,
                    });
                    seen.fallbacks += normals.fallbacks;
                }
                Some(normals)
            }
            None => None,
        };
        phase(if self.stereo.is_some() { "normals" } else { "solve" });
        self.done += rows;
        Ok(SolvedRows {
            y0,
            maps: band.maps,
            residual: band.residual,
            normals,
        })
    }

    fn whole(&self, rmse_unit: f64) -> Result<Whole, ModelError> {
        if self.done < self.height {
            return Err(ModelError::SizeMismatch {
                expected: (self.width, self.height),
                found: (self.width, self.done),
            });
        }
        Ok(Whole {
            width: self.width,
            height: self.height,
            space: self.space,
            sample_stride: self.sample_stride,
            stereo_asked: self.stereo.is_some(),
            rmse_unit,
            sampled: None,
        })
    }

    /// The fit's result once every band was added; `rmse_unit` as in
    /// [`Accumulator::finish`]. A streamed fit's maps are empty (0 × 0).
    pub fn finish(self, rmse_unit: f64) -> Result<FitResult, ModelError> {
        let mut whole = self.whole(rmse_unit)?;
        if !self.keep {
            whole.sampled = Some(self.sampled);
        }
        Ok(assemble(whole, self.solver, self.solved))
    }

    /// The report of a streamed fit once every band was added (the same as
    /// [`BandedFit::finish`]'s of a kept fit of the same bands).
    pub fn finish_streamed(self, rmse_unit: f64) -> Result<FitReport, ModelError> {
        let mut whole = self.whole(rmse_unit)?;
        whole.sampled = Some(self.sampled);
        Ok(assemble(whole, self.solver, self.solved).report)
    }
}
