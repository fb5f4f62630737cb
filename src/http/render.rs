//! Relit images from a texture archive, the way the server computes them:
//!
//! 1. the requested region (level-0 texels, default the whole texture) is
//!    mapped to each level (floor of the start, ceiling of the end, divided by
//!    2^L);
//! 2. the level is the one asked for (`level=L`), or for `width=W[&height=H]`
//!    the coarsest level whose mapped region has at least W × H texels (level
//!    0 when none has), or level 0 when neither is given;
//! 3. only the tiles under that region are read (`archive::read_region`) and
//!    relit by the reference evaluator (`model::relight`), so the result is
//!    the CPU evaluator's, value for value;
//! 4. when W × H is not the mapped region's size, the relit image is resampled
//!    by area averaging (`pipeline::resample`, the one `relume relight` uses:
//!    every output pixel is the mean of the source area it covers, pixels
//!    weighted by overlap; for enlargement this is the nearest pixel, blended
//!    at pixel seams);
//! 5. the image is encoded by `codec::image_out`.
//!
//! The light is snapped to a grid of 10⁻⁶ per component ([`LightKey`]) before
//! relighting, so that the response is a function of the cache key: two
//! requests within 10⁻⁶ (about 0.00006°) of each other get the same bytes, and
//! the `X-Relume-Light` header says which light was used.

use crate::archive::{self, ArchiveError, ArchiveIndex, Manifest, RangeRead};
use crate::codec::image_out::OutputFormat;
use crate::http::config::RelightLimits;
use crate::model::{self, LightDir, ModelError, QuantMaps, Region, RelitImage, ValueSpace};

/// Why a relit image could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A level outside the texture's pyramid.
    #[error("level {level} does not exist (the texture has levels 0..{levels})")]
    BadLevel { level: u32, levels: u32 },
    /// An output size of zero, or a width/height that does not parse.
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
    /// The archive could not be read.
    #[error(transparent)]
    Archive(#[from] ArchiveError),
    /// The image encoder refused or failed.
    #[error(transparent)]
    Encode(#[from] crate::codec::image_out::ImageOutError),
}

/// What size the client asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeRequest {
    /// Level 0, the region's own size.
    Native,
    /// This level, the region's size there.
    Level(u32),
    /// This output size; a missing height keeps the region's aspect ratio.
    Size { width: u32, height: Option<u32> },
}

/// The computation decided for a request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RelightPlan {
    pub level: u32,
    /// The region in texels of `level`.
    pub source: Region,
    pub width: u32,
    pub height: u32,
}

/// The region (level-0 texels) mapped to a level of size `lw` × `lh`.
pub fn level_region(region0: Region, level: u32, lw: u32, lh: u32) -> Region {
    let shift = level.min(63);
    let down = |v: u64| v >> shift;
    let up = |v: u64| (v + (1u64 << shift) - 1) >> shift;
    let (x0, y0) = (down(region0.x as u64), down(region0.y as u64));
    let x1 = up(region0.x as u64 + region0.w as u64).min(lw as u64).max(x0 + 1);
    let y1 = up(region0.y as u64 + region0.h as u64).min(lh as u64).max(y0 + 1);
    Region {
        x: x0 as u32,
        y: y0 as u32,
        w: (x1 - x0) as u32,
        h: (y1 - y0) as u32,
    }
}

/// Decides level, source region and output size.
pub fn plan(
    manifest: &Manifest,
    region0: Option<Region>,
    size: SizeRequest,
    limits: &RelightLimits,
) -> Result<RelightPlan, RenderError> {
    let region0 = region0.unwrap_or(Region::full(manifest.width, manifest.height));
    region0.check_inside(manifest.width, manifest.height)?;
    let levels = manifest.levels.len() as u32;
    let at = |level: u32| -> Result<Region, RenderError> {
        let info = manifest
            .levels
            .get(level as usize)
            .ok_or(RenderError::BadLevel { level, levels })?;
        Ok(level_region(region0, level, info.width, info.height))
    };
    let plan = match size {
        SizeRequest::Native => {
            let source = at(0)?;
            RelightPlan {
                level: 0,
                source,
                width: source.w,
                height: source.h,
            }
        }
        SizeRequest::Level(level) => {
            let source = at(level)?;
            RelightPlan {
                level,
                source,
                width: source.w,
                height: source.h,
            }
        }
        SizeRequest::Size { width, height } => {
            if width == 0 || height == Some(0) {
                return Err(RenderError::BadSize("width and height must be at least 1".into()));
            }
            let (width, height) =
                crate::pipeline::output_size(region0, Some(width), height).expect("a width is given");
            check(
                "output pixels",
                width as u64 * height as u64,
                limits.max_output_pixels,
            )?;
            let mut chosen = (0, at(0)?);
            for level in (0..levels).rev() {
                let source = at(level)?;
                if source.w >= width && source.h >= height {
                    chosen = (level, source);
                    break;
                }
            }
            RelightPlan {
                level: chosen.0,
                source: chosen.1,
                width,
                height,
            }
        }
    };
    check(
        "output pixels",
        plan.width as u64 * plan.height as u64,
        limits.max_output_pixels,
    )?;
    check(
        "source texels",
        plan.source.texels() as u64,
        limits.max_source_texels,
    )?;
    Ok(plan)
}

fn check(what: &'static str, value: u64, limit: u64) -> Result<(), RenderError> {
    if value > limit {
        return Err(RenderError::TooLarge { what, value, limit });
    }
    Ok(())
}

/// The core (no border) of tile (x, y) of a level, in texels of that level.
pub fn tile_core(manifest: &Manifest, level: u32, x: u32, y: u32) -> Result<Region, RenderError> {
    let levels = manifest.levels.len() as u32;
    let info = manifest
        .levels
        .get(level as usize)
        .ok_or(RenderError::BadLevel { level, levels })?;
    if x >= info.tiles_x || y >= info.tiles_y || manifest.tile_size == 0 {
        return Err(ArchiveError::NoSuchTile { level, x, y }.into());
    }
    let ts = manifest.tile_size as u64;
    let (x0, y0) = (x as u64 * ts, y as u64 * ts);
    if x0 >= info.width as u64 || y0 >= info.height as u64 {
        return Err(ArchiveError::NoSuchTile { level, x, y }.into());
    }
    Ok(Region {
        x: x0 as u32,
        y: y0 as u32,
        w: (info.width as u64 - x0).min(ts) as u32,
        h: (info.height as u64 - y0).min(ts) as u32,
    })
}

/// Reads the plan's region and relights it (then resamples if needed).
pub fn render(
    index: &ArchiveIndex,
    src: &dyn RangeRead,
    plan: &RelightPlan,
    light: &LightDir,
    k: f32,
) -> Result<RelitImage, RenderError> {
    let maps = archive::read_region(index, src, plan.level, plan.source)?;
    relight_maps(&maps, plan.width, plan.height, light, k)
}

/// Relights whole maps and resamples to `width` × `height` when that differs.
pub fn relight_maps(
    maps: &QuantMaps,
    width: u32,
    height: u32,
    light: &LightDir,
    k: f32,
) -> Result<RelitImage, RenderError> {
    let image = model::relight(maps, Region::full(maps.width, maps.height), light, k)?;
    if (image.width, image.height) == (width, height) {
        return Ok(image);
    }
    // The resampler of `relume relight`, so that sized responses equal the
    // CLI's value for value (a separate f64 version differed in the last bit).
    Ok(crate::pipeline::resample(&image, width, height))
}

/// Steps per unit of a light component in [`LightKey`].
pub const LIGHT_STEPS: f64 = 1e6;

/// A light direction quantised to 10⁻⁶ per component: the cache key of relit
/// responses, and the light they are computed with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LightKey {
    x: i32,
    y: i32,
    z: i32,
}

impl LightKey {
    pub fn of(light: &LightDir) -> LightKey {
        let q = |v: f64| (v.clamp(-1.0, 1.0) * LIGHT_STEPS).round() as i32;
        LightKey {
            x: q(light.x),
            y: q(light.y),
            z: q(light.z),
        }
    }

    /// The (normalised) light this key stands for.
    pub fn light(&self) -> Result<LightDir, ModelError> {
        LightDir::new(
            self.x as f64 / LIGHT_STEPS,
            self.y as f64 / LIGHT_STEPS,
            self.z as f64 / LIGHT_STEPS,
        )
    }
}

/// The light the server relights with for a requested light.
pub fn snap_light(light: &LightDir) -> Result<LightDir, ModelError> {
    LightKey::of(light).light()
}

/// Image formats of relit responses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ImageFormat {
    Png8,
    Png16,
    Jpeg { quality: u8 },
    Webp,
    Exr,
}

/// JPEG quality when none is asked for.
pub const DEFAULT_JPEG_QUALITY: u8 = crate::codec::image_out::DEFAULT_JPEG_QUALITY;

impl ImageFormat {
    /// `png` (8-bit), `png16`, `jpeg`/`jpg`, `webp`, `exr`; `quality` 1..=100 for JPEG.
    pub fn parse(format: Option<&str>, quality: Option<u8>) -> Option<ImageFormat> {
        let quality = quality.unwrap_or(DEFAULT_JPEG_QUALITY);
        Some(match format.unwrap_or("png").to_ascii_lowercase().as_str() {
            "png" => ImageFormat::Png8,
            "png16" => ImageFormat::Png16,
            "jpeg" | "jpg" => ImageFormat::Jpeg { quality },
            "webp" => ImageFormat::Webp,
            "exr" => ImageFormat::Exr,
            _ => return None,
        })
    }

    pub fn content_type(self) -> &'static str {
        match self {
            ImageFormat::Png8 | ImageFormat::Png16 => "image/png",
            ImageFormat::Jpeg { .. } => "image/jpeg",
            ImageFormat::Webp => "image/webp",
            ImageFormat::Exr => "image/x-exr",
        }
    }

    /// The encoder's name of this format.
    pub fn output_format(self) -> OutputFormat {
        match self {
            ImageFormat::Png8 => OutputFormat::Png8,
            ImageFormat::Png16 => OutputFormat::Png16,
            ImageFormat::Jpeg { quality } => OutputFormat::Jpeg { quality },
            ImageFormat::Webp => OutputFormat::Webp,
            ImageFormat::Exr => OutputFormat::Exr,
        }
    }
}

/// Encodes a relit image (the one call into `codec::image_out`).
pub fn encode(image: &RelitImage, space: ValueSpace, format: ImageFormat) -> Result<Vec<u8>, RenderError> {
    Ok(crate::codec::image_out::encode(
        image,
        space,
        format.output_format(),
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::archive::LevelInfo;

    fn manifest(width: u32, height: u32, tile: u32) -> Manifest {
        let mut levels = Vec::new();
        let (mut w, mut h, mut l) = (width, height, 0);
        loop {
            levels.push(LevelInfo {
                level: l,
                width: w,
                height: h,
                tiles_x: w.div_ceil(tile),
                tiles_y: h.div_ceil(tile),
                zoom: 0,
            });
            if w == 1 && h == 1 {
                break;
            }
            l += 1;
            w = width.div_ceil(1 << l).max(1);
            h = height.div_ceil(1 << l).max(1);
        }
        Manifest {
            format: archive::FORMAT_NAME.into(),
            version: archive::FORMAT_VERSION,
            title: None,
            width,
            height,
            tile_size: tile,
            border: 1,
            bits: 8,
            value_space: ValueSpace::Encoded,
            levels,
            planes: Vec::new(),
            formula: String::new(),
            coefficient_order: Vec::new(),
            lights: Vec::new(),
            fit: None,
            source_sha256: None,
            mip_filter: "refactor".into(),
        }
    }

    #[test]
    fn regions_map_to_levels_by_floor_and_ceiling() {
        let r = Region {
            x: 3,
            y: 5,
            w: 10,
            h: 1,
        };
        assert_eq!(level_region(r, 0, 100, 100), r);
        assert_eq!(
            level_region(r, 1, 50, 50),
            Region {
                x: 1,
                y: 2,
                w: 6,
                h: 1
            }
        );
        assert_eq!(
            level_region(r, 2, 25, 25),
            Region {
                x: 0,
                y: 1,
                w: 4,
                h: 1
            }
        );
        // Clipped to the level, never empty.
        assert_eq!(level_region(Region::full(101, 7), 1, 51, 4), Region::full(51, 4));
        assert_eq!(level_region(Region::full(101, 7), 7, 1, 1), Region::full(1, 1));
    }

    #[test]
    fn plans_choose_the_coarsest_sufficient_level() {
        let m = manifest(1000, 600, 256); // levels 1000, 500, 250, 125, 63, 32, …
        let lim = RelightLimits::default();
        let p = plan(&m, None, SizeRequest::Native, &lim).unwrap();
        assert_eq!((p.level, p.width, p.height), (0, 1000, 600));
        let p = plan(&m, None, SizeRequest::Level(2), &lim).unwrap();
        assert_eq!(
            (p.level, p.source, p.width, p.height),
            (2, Region::full(250, 150), 250, 150)
        );
        // 200 wide: level 2 (250) is the coarsest with at least 200; height keeps the aspect.
        let p = plan(
            &m,
            None,
            SizeRequest::Size {
                width: 200,
                height: None,
            },
            &lim,
        )
        .unwrap();
        assert_eq!((p.level, p.width, p.height), (2, 200, 120));
        // Exactly a level's size: that level, no resampling.
        let p = plan(
            &m,
            None,
            SizeRequest::Size {
                width: 125,
                height: Some(75),
            },
            &lim,
        )
        .unwrap();
        assert_eq!(
            (p.level, p.source, p.width, p.height),
            (3, Region::full(125, 75), 125, 75)
        );
        // Larger than level 0: level 0, enlarged.
        let p = plan(
            &m,
            None,
            SizeRequest::Size {
                width: 2000,
                height: None,
            },
            &lim,
        )
        .unwrap();
        assert_eq!((p.level, p.width, p.height), (0, 2000, 1200));
        // A region: its own size decides.
        let region = Region {
            x: 100,
            y: 100,
            w: 400,
            h: 200,
        };
        let p = plan(
            &m,
            Some(region),
            SizeRequest::Size {
                width: 100,
                height: None,
            },
            &lim,
        )
        .unwrap();
        assert_eq!(
            (p.level, p.source, p.width, p.height),
            (
                2,
                Region {
                    x: 25,
                    y: 25,
                    w: 100,
                    h: 50
                },
                100,
                50
            )
        );
    }

    #[test]
    fn plans_refuse_bad_requests() {
        let m = manifest(1000, 600, 256);
        let lim = RelightLimits {
            max_output_pixels: 1_000_000,
            max_source_texels: 500_000,
        };
        let levels = m.levels.len() as u32;
        assert!(matches!(
            plan(&m, None, SizeRequest::Level(levels), &lim),
            Err(RenderError::BadLevel { level, .. }) if level == levels
        ));
        let outside = Region {
            x: 900,
            y: 0,
            w: 200,
            h: 10,
        };
        assert!(matches!(
            plan(&m, Some(outside), SizeRequest::Native, &lim),
            Err(RenderError::Model(ModelError::BadRegion(_)))
        ));
        assert!(matches!(
            plan(
                &m,
                None,
                SizeRequest::Size {
                    width: 0,
                    height: None
                },
                &lim
            ),
            Err(RenderError::BadSize(_))
        ));
        // 600 000 source texels at level 0.
        assert!(matches!(
            plan(&m, None, SizeRequest::Native, &lim),
            Err(RenderError::TooLarge {
                what: "source texels",
                value: 600_000,
                ..
            })
        ));
        assert!(matches!(
            plan(
                &m,
                None,
                SizeRequest::Size {
                    width: 2000,
                    height: Some(1000)
                },
                &lim
            ),
            Err(RenderError::TooLarge {
                what: "output pixels",
                ..
            })
        ));
    }

    #[test]
    fn tile_cores_are_clipped_to_the_level() {
        let m = manifest(600, 300, 256);
        assert_eq!(
            tile_core(&m, 0, 0, 0).unwrap(),
            Region {
                x: 0,
                y: 0,
                w: 256,
                h: 256
            }
        );
        assert_eq!(
            tile_core(&m, 0, 2, 1).unwrap(),
            Region {
                x: 512,
                y: 256,
                w: 88,
                h: 44
            }
        );
        assert!(matches!(
            tile_core(&m, 0, 3, 0),
            Err(RenderError::Archive(ArchiveError::NoSuchTile { x: 3, .. }))
        ));
        assert!(matches!(
            tile_core(&m, 99, 0, 0),
            Err(RenderError::BadLevel { level: 99, .. })
        ));
    }

    fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> RelitImage {
        let mut rgb = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let v = f(x, y);
                rgb.extend_from_slice(&[v, 2.0 * v, 0.5]);
            }
        }
        RelitImage {
            width: w,
            height: h,
            rgb,
        }
    }

    #[test]
    fn area_resampling_averages_covered_areas() {
        // 4×2 → 2×1: each output pixel is the mean of a 2×2 block.
        let img = image(4, 2, |x, y| (x + 4 * y) as f32);
        let out = crate::pipeline::resample(&img, 2, 1);
        assert_eq!((out.width, out.height), (2, 1));
        assert_eq!(out.rgb, vec![2.5, 5.0, 0.5, 4.5, 9.0, 0.5]);
        // 3 → 2: the middle source pixel is split half and half.
        let img = image(3, 1, |x, _| [0.0, 3.0, 6.0][x as usize]);
        let out = crate::pipeline::resample(&img, 2, 1);
        // (0·1 + 3·0.5)/1.5 = 1, (3·0.5 + 6·1)/1.5 = 5
        assert!(
            (out.rgb[0] - 1.0).abs() < 1e-6 && (out.rgb[3] - 5.0).abs() < 1e-6,
            "{:?}",
            out.rgb
        );
        // Enlarging 2 → 4 repeats pixels.
        let img = image(2, 1, |x, _| x as f32);
        let out = crate::pipeline::resample(&img, 4, 1);
        let reds: Vec<f32> = out.rgb.chunks(3).map(|p| p[0]).collect();
        assert_eq!(reds, vec![0.0, 0.0, 1.0, 1.0]);
        // Same size: identity.
        let img = image(5, 3, |x, y| (x * y) as f32 * 0.1);
        assert_eq!(crate::pipeline::resample(&img, 5, 3), img);
    }

    #[test]
    fn light_keys_quantise_and_snap() {
        // Components far from a grid boundary (0.6, 0, 0.8), moved by 2e-7.
        let a = LightDir::parse("0.6,0,0.8").unwrap();
        let b = LightDir::new(a.x + 2e-7, a.y - 2e-7, a.z).unwrap();
        assert_eq!(LightKey::of(&a), LightKey::of(&b));
        assert_eq!(
            LightKey::of(&a),
            LightKey {
                x: 600_000,
                y: 0,
                z: 800_000
            }
        );
        let c = LightDir::parse("0.61,0,0.8").unwrap();
        assert_ne!(LightKey::of(&a), LightKey::of(&c));
        let s = snap_light(&a).unwrap();
        assert!((s.x - a.x).abs() < 2e-6 && (s.y - a.y).abs() < 2e-6 && (s.z - a.z).abs() < 2e-6);
        assert_eq!(
            snap_light(&LightDir::parse("0,0,1").unwrap()).unwrap(),
            LightDir::new(0.0, 0.0, 1.0).unwrap()
        );
    }

    #[test]
    fn formats_parse() {
        assert_eq!(ImageFormat::parse(None, None), Some(ImageFormat::Png8));
        assert_eq!(
            ImageFormat::parse(Some("JPG"), Some(70)),
            Some(ImageFormat::Jpeg { quality: 70 })
        );
        assert_eq!(
            ImageFormat::parse(Some("jpeg"), None),
            Some(ImageFormat::Jpeg { quality: 90 })
        );
        assert_eq!(ImageFormat::parse(Some("png16"), None), Some(ImageFormat::Png16));
        assert_eq!(
            ImageFormat::parse(Some("exr"), None).unwrap().content_type(),
            "image/x-exr"
        );
        assert_eq!(ImageFormat::parse(Some("gif"), None), None);
    }
}
