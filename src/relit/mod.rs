//! From stored tiles to relit pixels: the one path of the server (`/relight`,
//! relit tiles) and `relume relight`. Pure and synchronous; the server adds
//! its caches and single-flight loading on top (`http::source`).
//!
//! 1. [`plan`] decides the level, the region at that level and the output
//!    size (see `plan` for the rules);
//! 2. the tiles under that region are decoded into [`TileCore`]s (planar
//!    codes, 8-bit kept as 8-bit);
//! 3. [`TexelEvaluator::planar`] relights them with the reference arithmetic
//!    of `model::evaluate` (bit for bit `model::relight`'s values);
//! 4. an output of the region's own size goes straight to 8-bit samples for
//!    PNG, JPEG and WebP ([`Output::Rgb8`]); otherwise the values are
//!    resampled by area averaging ([`resample`]) and encoded by
//!    `codec::image_out`.

pub mod core;
pub mod ladder;
pub mod plan;
mod resample;
mod spare;

pub use self::core::{
    decode_core, decode_core_into, read_core, CorePlanes, CoreQuant, Output, TileCore, CORE_PLANES,
};
pub use self::spare::SparePlanes;
pub use crate::codec::tile::PlanesShape;
pub use plan::{
    level_region, output_size, plan, tile_core, tiles_under, RelightLimits, RelightPlan, SizeRequest,
};
pub use resample::resample;

use crate::archive::{ArchiveError, ArchiveIndex, RangeRead};
use crate::codec::image_out::{self, ImageOutError, OutputFormat};
use crate::model::{LightDir, ModelError, QuantParams, Region, RelitImage, TexelEvaluator, ValueSpace};

/// Why a relit image could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RelitError {
    /// An output size of zero, or level and size asked for together.
    #[error("bad output size: {0}")]
    BadSize(String),
    /// An output or source larger than the configured limit.
    #[error("{what} of {value} is more than the limit of {limit}; ask for a smaller size, level or region")]
    TooLarge {
        what: &'static str,
        value: u64,
        limit: u64,
    },
    /// A bad region or light (from the model's checks).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The archive could not be read, or a level or tile outside the pyramid.
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// The image encoder refused or failed.
    #[error(transparent)]
    Encode(#[from] ImageOutError),
}

/// The relit values of `region` (texels of one level) from the cores of the
/// tiles under it (any order; every texel of the region must be covered).
pub fn relight_cores(
    cores: &[&TileCore],
    region: Region,
    params: &QuantParams,
    light: &LightDir,
    k: f32,
    out: &mut Output<'_>,
) {
    let eval = TexelEvaluator::new(params, light, k);
    for core in cores {
        if let Some(part) = overlap(core.region, region) {
            core.relight_into(&core.evaluator(&eval, light, k), part, region, out);
        }
    }
}

fn overlap(a: Region, b: Region) -> Option<Region> {
    let (x0, y0) = (a.x.max(b.x), a.y.max(b.y));
    let x1 = (a.x + a.w).min(b.x + b.w);
    let y1 = (a.y + a.h).min(b.y + b.h);
    (x1 > x0 && y1 > y0).then_some(Region {
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
    })
}

/// The relit image of a plan from the cores under its source region,
/// resampled to the plan's size when that differs.
pub fn relight_plan(
    cores: &[&TileCore],
    plan: &RelightPlan,
    params: &QuantParams,
    light: &LightDir,
    k: f32,
) -> RelitImage {
    let mut rgb = vec![0f32; plan.source.texels() * 3];
    relight_cores(
        cores,
        plan.source,
        params,
        light,
        k,
        &mut Output::Values(&mut rgb),
    );
    let image = RelitImage {
        width: plan.source.w,
        height: plan.source.h,
        rgb,
    };
    resample(&image, plan.width, plan.height)
}

/// The 8-bit samples of a plan (interleaved RGB, row 0 at the top): what
/// every 8-bit encoder is given. A native-size plan goes straight from the
/// evaluator to samples; a resampled one through the values and `to_u8`.
pub fn rgb8_plan(
    cores: &[&TileCore],
    plan: &RelightPlan,
    params: &QuantParams,
    light: &LightDir,
    k: f32,
    space: ValueSpace,
) -> Vec<u8> {
    if plan.is_native() {
        let mut rgb = vec![0u8; plan.source.texels() * 3];
        relight_cores(
            cores,
            plan.source,
            params,
            light,
            k,
            &mut Output::Rgb8 { rgb: &mut rgb, space },
        );
        return rgb;
    }
    image_out::to_u8(&relight_plan(cores, plan, params, light, k), space)
}

/// The encoded bytes of a plan: 8-bit formats through [`rgb8_plan`],
/// everything else through the values.
pub fn encode_plan(
    cores: &[&TileCore],
    plan: &RelightPlan,
    params: &QuantParams,
    light: &LightDir,
    k: f32,
    space: ValueSpace,
    format: OutputFormat,
) -> Result<Vec<u8>, RelitError> {
    Ok(encode_plan_timed(cores, plan, params, light, k, space, format)?.0)
}

/// As [`encode_plan`], with how long the relighting took (the rest is the
/// encoder's): the server's stage profile (`/metrics`, issue 15).
pub fn encode_plan_timed(
    cores: &[&TileCore],
    plan: &RelightPlan,
    params: &QuantParams,
    light: &LightDir,
    k: f32,
    space: ValueSpace,
    format: OutputFormat,
) -> Result<(Vec<u8>, std::time::Duration), RelitError> {
    let start = std::time::Instant::now();
    let eight_bit = matches!(
        format,
        OutputFormat::Png8 | OutputFormat::Jpeg { .. } | OutputFormat::Webp
    );
    if eight_bit {
        let rgb = rgb8_plan(cores, plan, params, light, k, space);
        let relit = start.elapsed();
        return Ok((
            image_out::encode_rgb8(&rgb, plan.width, plan.height, format)?,
            relit,
        ));
    }
    let image = relight_plan(cores, plan, params, light, k);
    let relit = start.elapsed();
    Ok((image_out::encode(&image, space, format)?, relit))
}

/// Reads the tiles of a plan from a range source and relights them (what
/// `relume relight` does, the server's path without its caches).
pub fn render(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    plan: &RelightPlan,
    light: &LightDir,
    k: f32,
) -> Result<RelitImage, RelitError> {
    if index.manifest.is_ladder() {
        return ladder::render_ladder(index, src, plan, light, k);
    }
    let cores = read_cores(index, src, plan)?;
    let refs: Vec<&TileCore> = cores.iter().collect();
    Ok(relight_plan(&refs, plan, &index.quant_params(), light, k))
}

/// The cores under a plan's source region, decoded in parallel.
pub fn read_cores(
    index: &ArchiveIndex,
    src: &(dyn RangeRead + Sync),
    plan: &RelightPlan,
) -> Result<Vec<TileCore>, RelitError> {
    use rayon::prelude::*;
    let tiles = tiles_under(&index.manifest, plan.source);
    let payloads = tiles
        .iter()
        .map(|&(x, y)| crate::archive::read_tile(index, src, plan.level, x, y).map(|p| (x, y, p)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(payloads
        .into_par_iter()
        .map(|(x, y, p)| decode_core(index, &p, plan.level, x, y))
        .collect::<Result<Vec<_>, _>>()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Bits, PlaneQuant, TERMS};
    use rand::{Rng, SeedableRng};

    /// The f64 reference of one 8-bit sample, written from the model's
    /// definition: codes dequantised in f64, f = Σ k_j b_j with the basis
    /// [lu², lv², lu lv, lu, lv, 1], C = k · base · f, clamped to [0, 1] and
    /// rounded to nearest.
    fn reference(codes: &[u32; 9], params: &QuantParams, light: &LightDir, k: f64) -> [u8; 3] {
        let max = params.bits.max_code() as f64;
        let (lu, lv) = (light.x, light.y);
        let basis = [lu * lu, lv * lv, lu * lv, lu, lv, 1.0];
        let f: f64 = (0..TERMS)
            .map(|j| {
                (codes[3 + j] as f64 - params.coef[j].bias as f64) * params.coef[j].scale as f64 * basis[j]
            })
            .sum();
        std::array::from_fn(|c| {
            let v = (k * (codes[c] as f64 / max) * f).clamp(0.0, 1.0);
            (v * 255.0).round() as u8
        })
    }

    fn random_params(rng: &mut impl Rng, bits: Bits) -> QuantParams {
        let max = bits.max_code() as f32;
        QuantParams {
            bits,
            coef: std::array::from_fn(|_| {
                let (lo, hi) = (rng.gen_range(-3.0f32..0.0), rng.gen_range(0.01f32..3.0));
                let scale = (hi - lo) / max;
                PlaneQuant {
                    scale,
                    bias: -lo / scale,
                }
            }),
        }
    }

    /// A core of w × h texels at (x, y) whose codes are `code(plane, texel)`.
    fn core(region: Region, bits: Bits, code: impl Fn(usize, usize) -> u32) -> TileCore {
        let n = region.texels();
        let codes: Vec<u32> = (0..CORE_PLANES * n).map(|i| code(i / n, i % n)).collect();
        let planes = match bits {
            Bits::B8 => CorePlanes::U8(codes.iter().map(|&c| c as u8).collect()),
            Bits::B16 => CorePlanes::U16(codes.iter().map(|&c| c as u16).collect()),
        };
        TileCore {
            region,
            planes,
            quant: None,
        }
    }

    fn codes_of(core: &TileCore, t: usize) -> [u32; 9] {
        let n = core.region.texels();
        std::array::from_fn(|p| match &core.planes {
            CorePlanes::U8(v) => v[p * n + t] as u32,
            CorePlanes::U16(v) => v[p * n + t] as u32,
        })
    }

    fn random_light(rng: &mut impl Rng) -> LightDir {
        loop {
            let (x, y) = (rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
            let z: f64 = rng.gen_range(0.0..1.0);
            if let Ok(l) = LightDir::new(x, y, z) {
                return l;
            }
        }
    }

    /// Relights `cores` over `region` to 8-bit samples and checks every sample
    /// against the f64 reference (within 1) and the values against
    /// `model::relight`'s arithmetic (`TexelEvaluator::texel`, bit for bit).
    fn check(cores: &[TileCore], region: Region, params: &QuantParams, light: &LightDir, k: f32) {
        let refs: Vec<&TileCore> = cores.iter().collect();
        let mut rgb = vec![0u8; region.texels() * 3];
        let space = ValueSpace::Encoded;
        relight_cores(
            &refs,
            region,
            params,
            light,
            k,
            &mut Output::Rgb8 { rgb: &mut rgb, space },
        );
        let mut values = vec![0f32; region.texels() * 3];
        relight_cores(&refs, region, params, light, k, &mut Output::Values(&mut values));
        let eval = TexelEvaluator::new(params, light, k);
        for y in region.y..region.y + region.h {
            for x in region.x..region.x + region.w {
                let core = cores
                    .iter()
                    .find(|c| overlap(c.region, Region { x, y, w: 1, h: 1 }).is_some())
                    .unwrap();
                let t = ((y - core.region.y) * core.region.w + (x - core.region.x)) as usize;
                let codes = codes_of(core, t);
                let o = ((y - region.y) * region.w + (x - region.x)) as usize * 3;
                let want = reference(&codes, params, light, k as f64);
                for c in 0..3 {
                    let got = rgb[o + c];
                    assert!(
                        got.abs_diff(want[c]) <= 1,
                        "texel ({x}, {y}) channel {c}: {got} vs f64 {} (codes {codes:?}, {light:?}, k {k})",
                        want[c]
                    );
                }
                let c16: Vec<u16> = codes.iter().map(|&c| c as u16).collect();
                let texel = eval.texel(&c16[..3], &c16[3..]);
                assert_eq!(&values[o..o + 3], &texel[..], "texel ({x}, {y})");
            }
        }
    }

    #[test]
    fn relit_samples_equal_the_f64_reference_within_one() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(15);
        for bits in [Bits::B8, Bits::B16] {
            let max = bits.max_code();
            for round in 0..12 {
                let params = random_params(&mut rng, bits);
                // Two cores side by side (odd sizes: runs that are not a
                // multiple of any vector width), a region across both.
                let a = Region {
                    x: 0,
                    y: 0,
                    w: 37,
                    h: 9,
                };
                let b = Region {
                    x: 37,
                    y: 0,
                    w: 300,
                    h: 9,
                };
                let cores: Vec<TileCore> = [a, b]
                    .iter()
                    .map(|&r| {
                        let codes: Vec<u32> = (0..CORE_PLANES * r.texels())
                            .map(|_| rng.gen_range(0..=max))
                            .collect();
                        core(r, bits, |p, t| codes[p * r.texels() + t])
                    })
                    .collect();
                let region = Region {
                    x: 5,
                    y: 1,
                    w: 320,
                    h: 7,
                };
                let k = if round % 3 == 0 {
                    1.0
                } else {
                    rng.gen_range(0.0..2.0)
                };
                check(&cores, region, &params, &random_light(&mut rng), k);
            }
        }
    }

    #[test]
    fn relit_samples_at_extreme_codes_equal_the_f64_reference() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(21);
        for bits in [Bits::B8, Bits::B16] {
            let max = bits.max_code();
            let region = Region {
                x: 0,
                y: 0,
                w: 64,
                h: 4,
            };
            // Every code 0, every code max, a constant plane, alternating
            // extremes, full colour with zero coefficient codes.
            let patterns: [Box<dyn Fn(usize, usize) -> u32>; 5] = [
                Box::new(|_, _| 0),
                Box::new(move |_, _| max),
                Box::new(move |_, _| max / 3),
                Box::new(move |p, t| if (p + t) % 2 == 0 { 0 } else { max }),
                Box::new(move |p, _| if p < 3 { max } else { 0 }),
            ];
            for code in patterns {
                let cores = [core(region, bits, code)];
                for light in ["0,0,1", "1,0,0", "0,-1,0", "-0.70710678,0.70710678,0.001"] {
                    for k in [0.0, 1.0, 1.7] {
                        let params = random_params(&mut rng, bits);
                        let l = LightDir::parse(light).unwrap();
                        check(&cores, region, &params, &l, k);
                    }
                }
            }
        }
    }
}
