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
pub mod plan;
mod resample;

pub use self::core::{decode_core, read_core, CorePlanes, Output, TileCore};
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
            core.relight_into(&eval, part, region, out);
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

/// The encoded bytes of a plan: 8-bit formats of a native-size plan straight
/// from the evaluator to samples, everything else through the values.
pub fn encode_plan(
    cores: &[&TileCore],
    plan: &RelightPlan,
    params: &QuantParams,
    light: &LightDir,
    k: f32,
    space: ValueSpace,
    format: OutputFormat,
) -> Result<Vec<u8>, RelitError> {
    let eight_bit = matches!(
        format,
        OutputFormat::Png8 | OutputFormat::Jpeg { .. } | OutputFormat::Webp
    );
    if eight_bit && plan.is_native() {
        let mut rgb = vec![0u8; plan.source.texels() * 3];
        relight_cores(
            cores,
            plan.source,
            params,
            light,
            k,
            &mut Output::Rgb8 { rgb: &mut rgb, space },
        );
        return Ok(image_out::encode_rgb8(&rgb, plan.width, plan.height, format)?);
    }
    let image = relight_plan(cores, plan, params, light, k);
    Ok(image_out::encode(&image, space, format)?)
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
