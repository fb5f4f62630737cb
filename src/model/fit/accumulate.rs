//! Adding images to the per-texel accumulators, a batch at a time.

use super::*;

impl Accumulator {
    pub fn new(width: u32, height: u32, lights: usize, space: ValueSpace) -> Result<Self, ModelError> {
        Self::for_rows(width, height, 0, height, lights, space)
    }

    /// Accumulators for rows `y0 .. y0 + rows` of a `width × height` image:
    /// images added are those rows only (`width × rows`). The per-light
    /// samples are the whole image's that fall in the band, so bands solved
    /// one after the other give the whole image's fit ([`super::BandedFit`]).
    pub fn for_rows(
        width: u32,
        height: u32,
        y0: u32,
        rows: u32,
        lights: usize,
        space: ValueSpace,
    ) -> Result<Self, ModelError> {
        if width == 0 || height == 0 || rows == 0 {
            return Err(ModelError::EmptyImage);
        }
        if y0.checked_add(rows).is_none_or(|end| end > height) {
            return Err(ModelError::SizeMismatch {
                expected: (width, height - y0.min(height)),
                found: (width, rows),
            });
        }
        let image_texels = width as usize * height as usize;
        let first_texel = y0 as usize * width as usize;
        let texels = width as usize * rows as usize;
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
            .collect::<Vec<Vec<f32>>>();
        let peaks = bands
            .iter()
            .map(|b| vec![f32::NEG_INFINITY; b.len() / ACC])
            .collect();
        let sample_stride = sample_stride(image_texels, lights);
        let first_sample = first_texel.div_ceil(sample_stride);
        let n_samples = (first_texel + texels).div_ceil(sample_stride) - first_sample;
        Ok(Accumulator {
            width,
            height: rows,
            lights,
            bands,
            map: ValueMap::new(space),
            space,
            added: vec![false; lights],
            first_texel,
            sample_stride,
            first_sample,
            samples: (0..lights).map(|_| vec![0f32; n_samples * 3]).collect(),
            stereo: None,
            stereo_map: None,
            peaks,
            black_level: None,
        })
    }

    /// Adds the photometric-stereo sums (36 bytes per texel more): the result
    /// then carries the first-pass normals ([`FitResult::normals`]). The
    /// stereo samples are the fit's values.
    pub fn with_normals(mut self) -> Self {
        self.stereo = Some(stereo::zero_bands(self.width, self.height));
        self.stereo_map = None;
        self
    }

    /// As [`Accumulator::with_normals`], the stereo samples mapped into
    /// `space` instead of the fit's (the biquadratic fit is unchanged): with
    /// `Linear`, the samples of an `encoded` fit of sRGB photos are linearised
    /// for the stereo sums only, since n·l is linear in radiance.
    pub fn with_normals_in(mut self, space: ValueSpace) -> Self {
        self = self.with_normals();
        if space != self.space {
            self.stereo_map = Some(ValueMap::new(space));
        }
        self
    }

    /// Adds a batch of images, each with its index in the light set, in one pass.
    pub fn add_batch(&mut self, solver: &LightSolver, batch: &[(usize, &Image)]) -> Result<(), ModelError> {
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
        let kind = batch[0].1.sample_kind();
        self.black_level
            .get_or_insert(image::black_level(self.space, kind));
        let band_texels = BAND_ROWS * self.width as usize;
        let map = &self.map;
        let stereo_map = self.stereo_map.as_ref();
        let rows: Vec<[f32; TERMS]> = batch.iter().map(|&(i, _)| *solver.pinv_col_f32(i)).collect();
        let light_dirs: Vec<[f32; 3]> = batch
            .iter()
            .map(|&(i, _)| {
                let l = &solver.lights()[i];
                [l.x as f32, l.y as f32, l.z as f32]
            })
            .collect();
        let stereo_bands: Vec<Option<&mut Vec<f32>>> = match self.stereo.as_mut() {
            Some(s) => s.iter_mut().map(Some).collect(),
            None => (0..self.bands.len()).map(|_| None).collect(),
        };

        // Each band is planar (ACC planes of its texels) so every update runs
        // over contiguous floats, which the compiler vectorises. The band is
        // walked in chunks of CHUNK texels, and every image of the call is
        // added to a chunk, MAX_BATCH at a time, before the next chunk: the
        // planes' chunks and the converted values stay in L1/L2, so the band is
        // read from memory once per call however many images it adds (each
        // texel's sums still take the images in order, as batch by batch).
        // The scratch is reused across bands (a fresh allocation per band and
        // batch showed up as page faults and TLB shootdowns).
        const CHUNK: usize = 1024;
        self.bands
            .par_iter_mut()
            .zip(self.peaks.par_iter_mut())
            .zip(stereo_bands.into_par_iter())
            .enumerate()
            .for_each_init(
                || (Vec::new(), Vec::new()),
                |(y, ys2), (b, ((band, peaks), mut stereo_band))| {
                    let start = b * band_texels;
                    let n = band.len() / ACC;
                    y.resize(MAX_BATCH * 3 * CHUNK, 0f32);
                    for t0 in (0..n).step_by(CHUNK) {
                        let m = CHUNK.min(n - t0);
                        for (g, group) in batch.chunks(MAX_BATCH).enumerate() {
                            let images = group.len();
                            let rows = &rows[g * MAX_BATCH..g * MAX_BATCH + images];
                            let light_dirs = &light_dirs[g * MAX_BATCH..g * MAX_BATCH + images];
                            for (i, &(_, img)) in group.iter().enumerate() {
                                map.rgb_planes_into(
                                    img,
                                    start + t0,
                                    &mut y[i * 3 * CHUNK..i * 3 * CHUNK + 3 * m],
                                );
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
                            let peak = &mut peaks[t0..t0 + m];
                            for i in 0..images {
                                let yi = &y[i * 3 * CHUNK..i * 3 * CHUNK + 3 * m];
                                let (yr, rest) = yi.split_at(m);
                                let (yg, yb) = rest.split_at(m);
                                for ((d, k), ((r, g), b)) in
                                    yy.iter_mut().zip(peak.iter_mut()).zip(yr.iter().zip(yg).zip(yb))
                                {
                                    *d += r * r + g * g + b * b;
                                    *k = k.max(r.max(*g).max(*b));
                                }
                            }
                            if let Some(sb) = stereo_band.as_deref_mut() {
                                let ns = sb.len() / stereo::SUMS;
                                let samples: &[f32] = match stereo_map {
                                    Some(smap) => {
                                        ys2.resize(MAX_BATCH * 3 * CHUNK, 0f32);
                                        for (i, &(_, img)) in group.iter().enumerate() {
                                            let o = i * 3 * CHUNK;
                                            smap.rgb_planes_into(img, start + t0, &mut ys2[o..o + 3 * m]);
                                        }
                                        ys2
                                    }
                                    None => y,
                                };
                                stereo::add_chunk(sb, ns, t0, m, samples, 3 * CHUNK, light_dirs, None);
                            }
                        }
                    }
                },
            );
        let stride = self.sample_stride;
        let (first_sample, first_texel) = (self.first_sample, self.first_texel);
        for &(i, img) in batch {
            let samples = &mut self.samples[i];
            let mut rgb = [0f32; 3];
            for (s, out) in samples.chunks_exact_mut(3).enumerate() {
                self.map
                    .rgb_into(img, (first_sample + s) * stride - first_texel, &mut rgb);
                out.copy_from_slice(&rgb);
            }
            self.added[i] = true;
        }
        Ok(())
    }
}

/// Texels between the per-light samples of a `texels`-texel image fitted
/// from `lights` lights: at most [`SAMPLE_VALUES`] values are kept.
pub(super) fn sample_stride(texels: usize, lights: usize) -> usize {
    let per_light = (SAMPLE_VALUES / (3 * lights.max(1))).max(1);
    texels.div_ceil(per_light).max(1)
}

/// Images added to a chunk of texels at once ([`Accumulator::add_batch`]
/// takes longer batches this many at a time).
pub(super) const MAX_BATCH: usize = 8;

/// dst += Σᵢ aᵢ · xᵢ over up to [`MAX_BATCH`] images, in blocks of 16 floats
/// kept in registers while every image is added: dst is loaded and stored once
/// per batch rather than once per image (the kernel was store-bound).
#[inline]
pub(super) fn add_products(dst: &mut [f32], a: &[f32], x: &[&[f32]]) {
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
