//! The planner of relit images, shared by the server (`/relight`, relit
//! tiles) and `relume relight`:
//!
//! 1. the requested region (level-0 texels, default the whole texture) is
//!    mapped to each level (floor of the start, ceiling of the end, divided by
//!    2^L, clamped to the level, never empty);
//! 2. the level is the one asked for ([`SizeRequest::Level`]), or for an
//!    output size the coarsest level whose mapped region has at least that
//!    many texels each way (level 0 when none has), or level 0;
//! 3. a missing output height keeps the region's aspect ratio
//!    ([`output_size`]).
//!
//! A level outside the pyramid is [`ArchiveError::NoSuchLevel`], the one error
//! for it in the crate.

use crate::archive::{ArchiveError, Manifest};
use crate::model::Region;

use super::RelitError;

/// Limits on one relit image (memory per request is bounded by these).
#[derive(Clone, Debug, PartialEq)]
pub struct RelightLimits {
    /// Pixels of one relit image (width × height of the output).
    pub max_output_pixels: u64,
    /// Texels read from the archive for one relit image (the region at the chosen level).
    pub max_source_texels: u64,
}

impl Default for RelightLimits {
    fn default() -> Self {
        RelightLimits {
            max_output_pixels: 4096 * 4096,
            max_source_texels: 4096 * 4096,
        }
    }
}

impl RelightLimits {
    /// No limit (the command line, which relights what its user asks for).
    pub fn none() -> RelightLimits {
        RelightLimits {
            max_output_pixels: u64::MAX,
            max_source_texels: u64::MAX,
        }
    }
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
    /// This output height; the width keeps the region's aspect ratio.
    Height(u32),
}

impl SizeRequest {
    /// The request of `level` or `width`/`height` options (as `relume relight`
    /// takes them); both together is [`RelitError::BadSize`].
    pub fn from_options(
        level: Option<u32>,
        width: Option<u32>,
        height: Option<u32>,
    ) -> Result<SizeRequest, RelitError> {
        match (level, width, height) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => Err(RelitError::BadSize(
                "give either level or width/height, not both".into(),
            )),
            (Some(level), None, None) => Ok(SizeRequest::Level(level)),
            (None, Some(width), height) => Ok(SizeRequest::Size { width, height }),
            (None, None, Some(height)) => Ok(SizeRequest::Height(height)),
            (None, None, None) => Ok(SizeRequest::Native),
        }
    }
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

impl RelightPlan {
    /// True when the output is the source region's own size (no resampling).
    pub fn is_native(&self) -> bool {
        (self.source.w, self.source.h) == (self.width, self.height)
    }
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

/// The output size for a requested width and/or height of a level-0 region: a
/// missing side keeps the region's aspect ratio (rounded, at least 1). None when
/// neither is given (the level's own size).
pub fn output_size(region0: Region, width: Option<u32>, height: Option<u32>) -> Option<(u32, u32)> {
    let other = |given: u32, num: u32, den: u32| -> u32 {
        (given as f64 * num as f64 / den.max(1) as f64)
            .round()
            .clamp(1.0, u32::MAX as f64) as u32
    };
    match (width, height) {
        (Some(w), Some(h)) => Some((w, h)),
        (Some(w), None) => Some((w, other(w, region0.h, region0.w))),
        (None, Some(h)) => Some((other(h, region0.w, region0.h), h)),
        (None, None) => None,
    }
}

/// Decides level, source region and output size.
pub fn plan(
    manifest: &Manifest,
    region0: Option<Region>,
    size: SizeRequest,
    limits: &RelightLimits,
) -> Result<RelightPlan, RelitError> {
    let region0 = region0.unwrap_or(Region::full(manifest.width, manifest.height));
    region0.check_inside(manifest.width, manifest.height)?;
    let levels = manifest.levels.len() as u32;
    let at = |level: u32| -> Result<Region, RelitError> {
        let info = manifest
            .levels
            .get(level as usize)
            .ok_or(ArchiveError::NoSuchLevel(level))?;
        Ok(level_region(region0, level, info.width, info.height))
    };
    let sized = |width: Option<u32>, height: Option<u32>| -> Result<RelightPlan, RelitError> {
        if width == Some(0) || height == Some(0) {
            return Err(RelitError::BadSize("width and height must be at least 1".into()));
        }
        let (width, height) = output_size(region0, width, height).expect("a side is given");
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
        Ok(RelightPlan {
            level: chosen.0,
            source: chosen.1,
            width,
            height,
        })
    };
    let plan = match size {
        SizeRequest::Native | SizeRequest::Level(_) => {
            let level = match size {
                SizeRequest::Level(level) => level,
                _ => 0,
            };
            let source = at(level)?;
            RelightPlan {
                level,
                source,
                width: source.w,
                height: source.h,
            }
        }
        SizeRequest::Size { width, height } => sized(Some(width), height)?,
        SizeRequest::Height(height) => sized(None, Some(height))?,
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

fn check(what: &'static str, value: u64, limit: u64) -> Result<(), RelitError> {
    if value > limit {
        return Err(RelitError::TooLarge { what, value, limit });
    }
    Ok(())
}

/// The core (no border) of tile (x, y) of a level, in texels of that level.
pub fn tile_core(manifest: &Manifest, level: u32, x: u32, y: u32) -> Result<Region, RelitError> {
    let info = manifest
        .levels
        .get(level as usize)
        .ok_or(ArchiveError::NoSuchLevel(level))?;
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

/// The tiles (x, y) of a level whose cores a region of that level overlaps,
/// row by row.
pub fn tiles_under(manifest: &Manifest, region: Region) -> Vec<(u32, u32)> {
    let t = manifest.tile_size.max(1);
    let (x_end, y_end) = (region.x + region.w, region.y + region.h);
    let mut tiles = Vec::new();
    for ty in region.y / t..=(y_end - 1) / t {
        for tx in region.x / t..=(x_end - 1) / t {
            tiles.push((tx, ty));
        }
    }
    tiles
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::archive::LevelInfo;
    use crate::model::{ModelError, ValueSpace};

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
            format: crate::archive::FORMAT_NAME.into(),
            version: crate::archive::FORMAT_VERSION,
            quantisation: None,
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
            imported_from: None,
            import_rmse: None,
            storage: None,
            model: None,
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
            Err(RelitError::Archive(ArchiveError::NoSuchLevel(level))) if level == levels
        ));
        let outside = Region {
            x: 900,
            y: 0,
            w: 200,
            h: 10,
        };
        assert!(matches!(
            plan(&m, Some(outside), SizeRequest::Native, &lim),
            Err(RelitError::Model(ModelError::BadRegion(_)))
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
            Err(RelitError::BadSize(_))
        ));
        // 600 000 source texels at level 0.
        assert!(matches!(
            plan(&m, None, SizeRequest::Native, &lim),
            Err(RelitError::TooLarge {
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
            Err(RelitError::TooLarge {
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
            Err(RelitError::Archive(ArchiveError::NoSuchTile { x: 3, .. }))
        ));
        assert!(matches!(
            tile_core(&m, 99, 0, 0),
            Err(RelitError::Archive(ArchiveError::NoSuchLevel(99)))
        ));
    }

    #[test]
    fn size_options_and_tiles_under_a_region() {
        assert_eq!(
            SizeRequest::from_options(None, None, None).unwrap(),
            SizeRequest::Native
        );
        assert_eq!(
            SizeRequest::from_options(Some(2), None, None).unwrap(),
            SizeRequest::Level(2)
        );
        assert!(matches!(
            SizeRequest::from_options(Some(2), Some(3), None),
            Err(RelitError::BadSize(_))
        ));
        // Height alone keeps the aspect: 300 of 600 rows is level 1 (500×300).
        let m = manifest(1000, 600, 256);
        let size = SizeRequest::from_options(None, None, Some(300)).unwrap();
        let p = plan(&m, None, size, &RelightLimits::none()).unwrap();
        assert_eq!((p.level, p.width, p.height), (1, 500, 300));
        let r = Region {
            x: 255,
            y: 0,
            w: 258,
            h: 256,
        };
        assert_eq!(tiles_under(&m, r), vec![(0, 0), (1, 0), (2, 0)]);
        assert_eq!(
            tiles_under(
                &m,
                Region {
                    x: 256,
                    y: 256,
                    w: 1,
                    h: 300
                }
            ),
            vec![(1, 1), (1, 2)]
        );
    }

    #[test]
    fn a_missing_side_keeps_the_region_aspect() {
        let tall = Region {
            x: 0,
            y: 0,
            w: 3,
            h: 64,
        };
        assert_eq!(output_size(tall, Some(2), None), Some((2, 43)));
        assert_eq!(output_size(tall, None, Some(16)), Some((1, 16)));
        assert_eq!(output_size(tall, None, None), None);
        let m = manifest(64, 64, 32);
        let lim = RelightLimits::none();
        // width 2 implies height 43: level 1 (2×32) is too short
        let p = plan(
            &m,
            Some(tall),
            SizeRequest::Size {
                width: 2,
                height: None,
            },
            &lim,
        )
        .unwrap();
        assert_eq!((p.level, p.source), (0, tall));
        // height 16 implies width 1: level 2 (1×16) is the coarsest
        let p = plan(&m, Some(tall), SizeRequest::Height(16), &lim).unwrap();
        assert_eq!(
            (p.level, p.source),
            (
                2,
                Region {
                    x: 0,
                    y: 0,
                    w: 1,
                    h: 16
                }
            )
        );
    }
}
