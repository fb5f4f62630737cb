//! The image request URI of IIIF Image API 3.0 (`{region}/{size}/{rotation}/
//! {quality}.{format}`): parsing into typed values, resolving region and size
//! to pixels of the full image, the canonical URI form, and the relume plan
//! (level, source region, output size) that serves it. Pure functions.
//!
//! Choices where the spec leaves them to the server (docs in `src/http/README.md`):
//! - `pct:` regions: start and end rounded to the nearest pixel (halves up),
//!   then clipped; `pct:n` sizes and the missing side of `w,` / `,h` rounded
//!   to nearest (at least 1), as `/relight` does.
//! - the level: the finest level L whose scale 2^L still covers the region
//!   with the requested pixels (w·2^L ≥ region w and h·2^L ≥ region h); when
//!   the region at level L has exactly the requested size (every tile
//!   OpenSeadragon asks for) the answer is that level's texels, i.e.
//!   `/relight?region=…&level=L`; otherwise it is `/relight?region=…&width=w&height=h`
//!   (the coarsest level with enough texels, area-resampled).

use crate::archive::Manifest;
use crate::model::Region;
use crate::relit::{self, level_region, RelightLimits, RelightPlan, RelitError, SizeRequest};

use super::IiifError;

/// The region parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RegionSpec {
    Full,
    Square,
    Pixels { x: u32, y: u32, w: u32, h: u32 },
    Percent { x: f64, y: f64, w: f64, h: f64 },
}

/// The form of the size parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SizeKind {
    Max,
    Width(u32),
    Height(u32),
    Percent(f64),
    Exact(u32, u32),
    BestFit(u32, u32),
}

/// The size parameter: a form, and whether `^` allows upscaling.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SizeSpec {
    pub upscale: bool,
    pub kind: SizeKind,
}

/// Rotation by a multiple of 90° clockwise, after mirroring (`!`) when asked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rotation {
    pub mirror: bool,
    /// 0..=3 quarter turns clockwise.
    pub quarter_turns: u8,
}

impl Rotation {
    /// No mirror, no turn: the pixels as relit.
    pub fn is_identity(self) -> bool {
        !self.mirror && self.quarter_turns == 0
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quality {
    Default,
    Color,
    Gray,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Jpg,
    Png,
    Webp,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Format::Jpg => "jpg",
            Format::Png => "png",
            Format::Webp => "webp",
        }
    }
}

/// A parsed image request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageRequest {
    pub region: RegionSpec,
    pub size: SizeSpec,
    pub rotation: Rotation,
    pub quality: Quality,
    pub format: Format,
}

/// The server's output limits, as info.json states them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OutputLimits {
    pub max_width: u32,
    pub max_height: u32,
    pub max_area: u64,
}

/// WebP's largest side (the tightest of the served formats), the bound of maxWidth/maxHeight.
pub const MAX_SIDE: u32 = 16383;

impl OutputLimits {
    pub fn of(limits: &RelightLimits) -> OutputLimits {
        let side = limits.max_output_pixels.min(MAX_SIDE as u64) as u32;
        OutputLimits {
            max_width: side,
            max_height: side,
            max_area: limits.max_output_pixels,
        }
    }
}

fn clip(text: &str) -> String {
    text.chars().take(64).collect()
}

fn uint(text: &str) -> Option<u32> {
    // digits only: no sign, no spaces, no exponent
    (!text.is_empty() && text.bytes().all(|b| b.is_ascii_digit()))
        .then(|| text.parse().ok())
        .flatten()
}

fn number(text: &str) -> Option<f64> {
    let ok = !text.is_empty()
        && text.bytes().all(|b| b.is_ascii_digit() || b == b'.')
        && text.bytes().filter(|&b| b == b'.').count() <= 1
        && text != ".";
    ok.then(|| text.parse::<f64>().ok())
        .flatten()
        .filter(|v| v.is_finite())
}

pub fn parse_region(text: &str) -> Result<RegionSpec, IiifError> {
    let bad = |why: &str| IiifError::BadRegion(format!("region '{}' {why}", clip(text)));
    match text {
        "full" => return Ok(RegionSpec::Full),
        "square" => return Ok(RegionSpec::Square),
        _ => {}
    }
    if let Some(pct) = text.strip_prefix("pct:") {
        let v: Vec<f64> = pct
            .split(',')
            .map(number)
            .collect::<Option<_>>()
            .ok_or_else(|| bad("must be pct:x,y,w,h with non-negative numbers"))?;
        if v.len() != 4 {
            return Err(bad("must be pct:x,y,w,h with non-negative numbers"));
        }
        if v[2] <= 0.0 || v[3] <= 0.0 {
            return Err(bad("has a zero width or height"));
        }
        return Ok(RegionSpec::Percent {
            x: v[0],
            y: v[1],
            w: v[2],
            h: v[3],
        });
    }
    let v: Vec<u32> = text
        .split(',')
        .map(uint)
        .collect::<Option<_>>()
        .ok_or_else(|| bad("must be full, square, x,y,w,h (pixels) or pct:x,y,w,h"))?;
    if v.len() != 4 {
        return Err(bad("must be full, square, x,y,w,h (pixels) or pct:x,y,w,h"));
    }
    if v[2] == 0 || v[3] == 0 {
        return Err(bad("has a zero width or height"));
    }
    Ok(RegionSpec::Pixels {
        x: v[0],
        y: v[1],
        w: v[2],
        h: v[3],
    })
}

pub fn parse_size(text: &str) -> Result<SizeSpec, IiifError> {
    let bad = || {
        IiifError::BadSize(format!(
            "size '{}' must be max, w,, ,h, pct:n, w,h or !w,h (each optionally after ^)",
            clip(text)
        ))
    };
    let (upscale, rest) = match text.strip_prefix('^') {
        Some(rest) => (true, rest),
        None => (false, text),
    };
    let positive = |t: &str| uint(t).filter(|&v| v > 0);
    let kind = if rest == "max" {
        SizeKind::Max
    } else if let Some(p) = rest.strip_prefix("pct:") {
        SizeKind::Percent(number(p).filter(|&n| n > 0.0).ok_or_else(bad)?)
    } else {
        let (best, wh) = match rest.strip_prefix('!') {
            Some(wh) => (true, wh),
            None => (false, rest),
        };
        let (w, h) = wh.split_once(',').ok_or_else(bad)?;
        match (w, h, best) {
            ("", "", _) => return Err(bad()),
            (w, "", false) => SizeKind::Width(positive(w).ok_or_else(bad)?),
            ("", h, false) => SizeKind::Height(positive(h).ok_or_else(bad)?),
            (w, h, false) => SizeKind::Exact(positive(w).ok_or_else(bad)?, positive(h).ok_or_else(bad)?),
            (w, h, true) => SizeKind::BestFit(positive(w).ok_or_else(bad)?, positive(h).ok_or_else(bad)?),
        }
    };
    Ok(SizeSpec { upscale, kind })
}

/// Rotations: multiples of 90 (0 … 360) are served; any other angle in 0 … 360
/// is valid IIIF that relume does not implement (501).
pub fn parse_rotation(text: &str) -> Result<Rotation, IiifError> {
    let (mirror, angle) = match text.strip_prefix('!') {
        Some(a) => (true, a),
        None => (false, text),
    };
    let degrees = number(angle)
        .filter(|d| (0.0..=360.0).contains(d))
        .ok_or_else(|| {
            IiifError::BadRotation(format!(
                "rotation '{}' must be a number of degrees in 0..=360, optionally after !",
                clip(text)
            ))
        })?;
    if degrees % 90.0 != 0.0 {
        return Err(IiifError::UnsupportedRotation(clip(text)));
    }
    Ok(Rotation {
        mirror,
        quarter_turns: ((degrees / 90.0) as u8) % 4,
    })
}

/// `{quality}.{format}`.
pub fn parse_quality_format(text: &str) -> Result<(Quality, Format), IiifError> {
    let (quality, format) = text.rsplit_once('.').ok_or_else(|| {
        IiifError::BadFormat(format!(
            "'{}' must be {{quality}}.{{format}}, e.g. default.jpg",
            clip(text)
        ))
    })?;
    let quality = match quality {
        "default" => Quality::Default,
        "color" => Quality::Color,
        "gray" => Quality::Gray,
        "bitonal" => return Err(IiifError::UnsupportedQuality(quality.into())),
        _ => {
            return Err(IiifError::BadQuality(format!(
                "quality '{}' must be default, color, gray or bitonal",
                clip(quality)
            )))
        }
    };
    let format = match format {
        "jpg" => Format::Jpg,
        "png" => Format::Png,
        "webp" => Format::Webp,
        "tif" | "gif" | "jp2" | "pdf" => return Err(IiifError::UnsupportedFormat(format.into())),
        _ => {
            let name = clip(format);
            return Err(IiifError::BadFormat(format!(
                "format '{name}' is not a IIIF format (jpg, png, webp, tif, gif, jp2, pdf)"
            )));
        }
    };
    Ok((quality, format))
}

/// The four path segments after the identifier.
pub fn parse_request(
    region: &str,
    size: &str,
    rotation: &str,
    file: &str,
) -> Result<ImageRequest, IiifError> {
    // Checked in the spec's order of implementation: region, size, rotation, quality, format.
    let region = parse_region(region)?;
    let size = parse_size(size)?;
    let rotation = parse_rotation(rotation)?;
    let (quality, format) = parse_quality_format(file)?;
    Ok(ImageRequest {
        region,
        size,
        rotation,
        quality,
        format,
    })
}

/// The region in pixels of a `width` × `height` image, clipped to it; a region
/// entirely outside is an error (400).
pub fn resolve_region(spec: RegionSpec, width: u32, height: u32) -> Result<Region, IiifError> {
    let (w, h) = (width as u64, height as u64);
    let (x0, y0, x1, y1) = match spec {
        RegionSpec::Full => (0, 0, w, h),
        RegionSpec::Square => {
            let side = w.min(h);
            (
                (w - side) / 2,
                (h - side) / 2,
                (w - side) / 2 + side,
                (h - side) / 2 + side,
            )
        }
        RegionSpec::Pixels { x, y, w: rw, h: rh } => {
            (x as u64, y as u64, x as u64 + rw as u64, y as u64 + rh as u64)
        }
        RegionSpec::Percent { x, y, w: pw, h: ph } => {
            // float-to-int casts saturate: a huge percentage lands outside the image
            let at = |p: f64, full: u64| (p / 100.0 * full as f64).round() as u64;
            (at(x, w), at(y, h), at(x + pw, w), at(y + ph, h))
        }
    };
    let (x1, y1) = (x1.min(w), y1.min(h));
    if x0 >= w || y0 >= h || x1 <= x0 || y1 <= y0 {
        return Err(IiifError::RegionOutside { width, height });
    }
    Ok(Region {
        x: x0 as u32,
        y: y0 as u32,
        w: (x1 - x0) as u32,
        h: (y1 - y0) as u32,
    })
}

/// The largest size of aspect `rw : rh` within the limits, scaled by at most
/// `cap` (1 for `max`, unbounded for `^max`).
fn max_size(rw: u32, rh: u32, limits: &OutputLimits, cap: f64) -> (u32, u32) {
    let (fw, fh) = (rw as f64, rh as f64);
    let scale = (limits.max_width as f64 / fw)
        .min(limits.max_height as f64 / fh)
        .min((limits.max_area as f64 / (fw * fh)).sqrt())
        .min(cap);
    if scale >= 1.0 && cap <= 1.0 {
        return (rw, rh);
    }
    let side = |v: f64| ((v * scale).floor() as u32).max(1);
    let (mut w, mut h) = (side(fw), side(fh));
    // the square root may round up by an ulp: step down until within the area
    while w as u64 * h as u64 > limits.max_area && w.max(h) > 1 {
        if w >= h {
            w -= 1;
        } else {
            h -= 1;
        }
    }
    (w, h)
}

/// The output size for a region: the form's arithmetic, then the checks
/// (no upscaling without `^`; within maxWidth, maxHeight, maxArea).
pub fn resolve_size(spec: SizeSpec, region: Region, limits: &OutputLimits) -> Result<(u32, u32), IiifError> {
    let (rw, rh) = (region.w, region.h);
    let keep = |w: Option<u32>, h: Option<u32>| relit::output_size(region, w, h).expect("a side is given");
    let (w, h) = match spec.kind {
        SizeKind::Max => max_size(rw, rh, limits, if spec.upscale { f64::INFINITY } else { 1.0 }),
        SizeKind::Width(w) => keep(Some(w), None),
        SizeKind::Height(h) => keep(None, Some(h)),
        SizeKind::Percent(n) => {
            let side = |v: u32| (v as f64 * n / 100.0).round().min(u32::MAX as f64) as u32;
            if n > 100.0 && !spec.upscale {
                // more than 100 % is an enlargement even where rounding hides it
                return Err(IiifError::Upscale {
                    width: side(rw),
                    height: side(rh),
                    region_width: rw,
                    region_height: rh,
                });
            }
            (side(rw), side(rh))
        }
        SizeKind::Exact(w, h) => (w, h),
        SizeKind::BestFit(bw, bh) => {
            // Width-bound when bw / rw ≤ bh / rh (exact in integers).
            if bw as u64 * rh as u64 <= bh as u64 * rw as u64 {
                let (w, h) = keep(Some(bw), None);
                (w, h.min(bh))
            } else {
                let (w, h) = keep(None, Some(bh));
                (w.min(bw), h)
            }
        }
    };
    if w == 0 || h == 0 {
        return Err(IiifError::BadSize(format!(
            "the size is {w}×{h} pixels for a region of {rw}×{rh}: ask for at least one pixel"
        )));
    }
    if !spec.upscale && (w > rw || h > rh) {
        return Err(IiifError::Upscale {
            width: w,
            height: h,
            region_width: rw,
            region_height: rh,
        });
    }
    if w > limits.max_width || h > limits.max_height || w as u64 * h as u64 > limits.max_area {
        return Err(IiifError::AboveLimits {
            width: w,
            height: h,
            max_width: limits.max_width,
            max_height: limits.max_height,
            max_area: limits.max_area,
        });
    }
    Ok((w, h))
}

/// The canonical form (Image API 3.0 §4.7) of a resolved request.
pub fn canonical(request: &ImageRequest, region: Region, (w, h): (u32, u32), full: (u32, u32)) -> String {
    let region_part = if (region.x, region.y, region.w, region.h) == (0, 0, full.0, full.1) {
        "full".to_string()
    } else {
        format!("{},{},{},{}", region.x, region.y, region.w, region.h)
    };
    let size_part = if (w, h) == (region.w, region.h) {
        "max".to_string()
    } else if w > region.w || h > region.h {
        format!("^{w},{h}")
    } else {
        format!("{w},{h}")
    };
    let rotation = format!(
        "{}{}",
        if request.rotation.mirror { "!" } else { "" },
        request.rotation.quarter_turns as u32 * 90
    );
    let quality = match request.quality {
        Quality::Default | Quality::Color => "default",
        Quality::Gray => "gray",
    };
    format!(
        "{region_part}/{size_part}/{rotation}/{quality}.{}",
        request.format.extension()
    )
}

/// The level for `size` pixels of `region`: the finest L with size·2^L
/// covering the region (clamped to the pyramid).
pub fn level_for(manifest: &Manifest, region: Region, (w, h): (u32, u32)) -> u32 {
    let levels = manifest.levels.len().max(1) as u32;
    let mut level = 0;
    while level + 1 < levels
        && (((w as u64) << level) < region.w as u64 || ((h as u64) << level) < region.h as u64)
    {
        level += 1;
    }
    level
}

/// The relit plan of a resolved request (see the module documentation).
pub fn plan(
    manifest: &Manifest,
    region: Region,
    size: (u32, u32),
    limits: &RelightLimits,
) -> Result<RelightPlan, RelitError> {
    let level = level_for(manifest, region, size);
    let exact = manifest
        .levels
        .get(level as usize)
        .map(|info| level_region(region, level, info.width, info.height))
        .is_some_and(|at| (at.w, at.h) == size);
    let request = if exact {
        SizeRequest::Level(level)
    } else {
        SizeRequest::Size {
            width: size.0,
            height: Some(size.1),
        }
    };
    relit::plan(manifest, Some(region), request, limits)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: OutputLimits = OutputLimits {
        max_width: 1000,
        max_height: 1000,
        max_area: 250_000,
    };

    fn r(x: u32, y: u32, w: u32, h: u32) -> Region {
        Region { x, y, w, h }
    }

    fn size(text: &str, region: Region) -> Result<(u32, u32), IiifError> {
        resolve_size(parse_size(text)?, region, &LIMITS)
    }

    #[test]
    fn regions_parse_and_resolve() {
        let at = |t: &str| resolve_region(parse_region(t)?, 600, 400);
        assert_eq!(at("full").unwrap(), r(0, 0, 600, 400));
        assert_eq!(at("square").unwrap(), r(100, 0, 400, 400));
        assert_eq!(
            resolve_region(RegionSpec::Square, 300, 500).unwrap(),
            r(0, 100, 300, 300)
        );
        assert_eq!(at("10,20,30,40").unwrap(), r(10, 20, 30, 40));
        // clipped at the edge
        assert_eq!(at("500,300,200,200").unwrap(), r(500, 300, 100, 100));
        assert_eq!(at("pct:10,25,50,50").unwrap(), r(60, 100, 300, 200));
        assert_eq!(at("pct:0,0,100,100").unwrap(), r(0, 0, 600, 400));
        // 33.3 % of 600 = 199.8 → 200; end 66.6 % = 399.6 → 400
        assert_eq!(at("pct:33.3,0,33.3,100").unwrap(), r(200, 0, 200, 400));
        for outside in ["600,0,10,10", "0,400,10,10", "pct:100,0,10,10"] {
            assert!(
                matches!(
                    at(outside),
                    Err(IiifError::RegionOutside {
                        width: 600,
                        height: 400
                    })
                ),
                "{outside}"
            );
        }
        for bad in [
            "",
            "ful",
            "1,2,3",
            "1,2,3,4,5",
            "-1,0,10,10",
            "0,0,0,10",
            "0,0,10,0",
            "pct:",
            "pct:1,2,3",
            "pct:0,0,0,5",
            "1.5,0,10,10",
            " 1,2,3,4",
            "pct:-1,0,10,10",
            "pct:1e2,0,1,1",
        ] {
            assert!(matches!(parse_region(bad), Err(IiifError::BadRegion(_))), "{bad}");
        }
    }

    #[test]
    fn sizes_of_every_form() {
        let region = r(0, 0, 600, 400);
        assert_eq!(size("max", region).unwrap(), (600, 400));
        assert_eq!(size("300,", region).unwrap(), (300, 200));
        assert_eq!(size(",100", region).unwrap(), (150, 100));
        assert_eq!(size("pct:50", region).unwrap(), (300, 200));
        assert_eq!(size("pct:12.5", region).unwrap(), (75, 50));
        assert_eq!(size("200,50", region).unwrap(), (200, 50));
        // best fit: width-bound, height-bound
        assert_eq!(size("!300,300", region).unwrap(), (300, 200));
        assert_eq!(size("!600,100", region).unwrap(), (150, 100));
        // upscaling needs ^
        for up in ["601,", ",401", "pct:101", "601,400", "!700,500"] {
            assert!(matches!(size(up, region), Err(IiifError::Upscale { .. })), "{up}");
        }
        let small = r(0, 0, 60, 40);
        assert_eq!(size("^120,", small).unwrap(), (120, 80));
        assert_eq!(size("^,80", small).unwrap(), (120, 80));
        assert_eq!(size("^pct:200", small).unwrap(), (120, 80));
        assert_eq!(size("^!120,120", small).unwrap(), (120, 80));
        assert_eq!(size("^30,20", small).unwrap(), (30, 20));
        // ^max: to the limits (area 250 000 at 3:2 → 612×408)
        assert_eq!(size("^max", small).unwrap(), (612, 408));
        // max of a region above the area limit is scaled down to it
        assert_eq!(size("max", r(0, 0, 1000, 1000)).unwrap(), (500, 500));
        // above maxWidth / maxArea
        assert!(matches!(
            size("^1001,", small),
            Err(IiifError::AboveLimits { width: 1001, .. })
        ));
        assert!(matches!(
            size("^600,600", small),
            Err(IiifError::AboveLimits { .. })
        ));
        for bad in [
            "", "full", "0,", ",0", "0,0", ",", "!,", "!10,", "pct:0", "pct:x", "^", "10,10,10", "-5,",
            "^^max", "!^10,10", "max,",
        ] {
            assert!(matches!(parse_size(bad), Err(IiifError::BadSize(_))), "{bad}");
        }
        // a percentage rounding to zero pixels
        assert!(matches!(
            size("pct:0.01", r(0, 0, 10, 10)),
            Err(IiifError::BadSize(_))
        ));
    }

    #[test]
    fn rotations_qualities_formats() {
        let rot = |t: &str| parse_rotation(t);
        assert_eq!(
            rot("0").unwrap(),
            Rotation {
                mirror: false,
                quarter_turns: 0
            }
        );
        assert_eq!(
            rot("90").unwrap(),
            Rotation {
                mirror: false,
                quarter_turns: 1
            }
        );
        assert_eq!(
            rot("!180").unwrap(),
            Rotation {
                mirror: true,
                quarter_turns: 2
            }
        );
        assert_eq!(
            rot("270.0").unwrap(),
            Rotation {
                mirror: false,
                quarter_turns: 3
            }
        );
        assert_eq!(
            rot("360").unwrap(),
            Rotation {
                mirror: false,
                quarter_turns: 0
            }
        );
        for unsupported in ["45", "!22.5", "359.9"] {
            assert!(
                matches!(rot(unsupported), Err(IiifError::UnsupportedRotation(_))),
                "{unsupported}"
            );
        }
        for bad in ["", "-90", "361", "x", "!!90", "90!", "1e2"] {
            assert!(matches!(rot(bad), Err(IiifError::BadRotation(_))), "{bad}");
        }
        let qf = parse_quality_format;
        assert_eq!(qf("default.jpg").unwrap(), (Quality::Default, Format::Jpg));
        assert_eq!(qf("color.png").unwrap(), (Quality::Color, Format::Png));
        assert_eq!(qf("gray.webp").unwrap(), (Quality::Gray, Format::Webp));
        assert!(matches!(qf("bitonal.png"), Err(IiifError::UnsupportedQuality(_))));
        assert!(matches!(qf("default.tif"), Err(IiifError::UnsupportedFormat(_))));
        assert!(matches!(qf("default.gif"), Err(IiifError::UnsupportedFormat(_))));
        assert!(matches!(qf("grey.png"), Err(IiifError::BadQuality(_))));
        assert!(matches!(qf("default.bmp"), Err(IiifError::BadFormat(_))));
        assert!(matches!(qf("default"), Err(IiifError::BadFormat(_))));
        assert!(matches!(qf("default.JPG"), Err(IiifError::BadFormat(_))));
    }

    #[test]
    fn canonical_forms() {
        let full = (600, 400);
        let req = |t: [&str; 4]| parse_request(t[0], t[1], t[2], t[3]).unwrap();
        let canon = |t: [&str; 4]| {
            let q = req(t);
            let region = resolve_region(q.region, full.0, full.1).unwrap();
            let size = resolve_size(q.size, region, &LIMITS).unwrap();
            canonical(&q, region, size, full)
        };
        assert_eq!(
            canon(["full", "max", "0", "default.jpg"]),
            "full/max/0/default.jpg"
        );
        assert_eq!(
            canon(["pct:0,0,100,100", "600,", "360", "color.jpg"]),
            "full/max/0/default.jpg"
        );
        assert_eq!(
            canon(["square", "pct:50", "!90", "gray.png"]),
            "100,0,400,400/200,200/!90/gray.png"
        );
        assert_eq!(
            canon(["0,0,60,40", "^!120,120", "0", "default.webp"]),
            "0,0,60,40/^120,80/0/default.webp"
        );
        assert_eq!(
            canon(["500,300,200,200", ",50", "180.0", "default.png"]),
            "500,300,100,100/50,50/180/default.png"
        );
    }
}
