//! IIIF Image API 3.0 (compliance level 2) and a Presentation API 3 manifest
//! for relit images, under `/iiif/3/`. A texture is one IIIF image per light:
//! the identifier is the texture id, optionally followed by `;light=…` and
//! `;k=…` (`identifier`). Every image answer is a relit image of the one
//! relit path (`http::render`, `relit::plan`): rotation 0 in colour is
//! exactly the `/relight` response of the same plan (same cache, same bytes);
//! gray, mirroring and quarter turns transform those 8-bit samples (`pixels`).
//!
//! Jobs: `identifier` (the light in the identifier), `request` (the image
//! request URI: parsing, sizes, canonical form, the plan), `pixels` (gray,
//! mirror, rotation), `info` (info.json and the public base URL),
//! `presentation` (the manifest), `handlers` (the routes), `openapi` (their
//! part of `/openapi.json`). Errors are [`IiifError`]; `http::error` maps them.

mod handlers;
pub mod identifier;
mod info;
pub mod openapi;
pub mod pixels;
mod presentation;
pub mod request;

pub(crate) use handlers::{image, info_json, manifest, redirect};

/// Why a IIIF request cannot be answered (400 bad syntax or values, 501 valid
/// IIIF that relume does not implement; `http::error::iiif_error`).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IiifError {
    /// An identifier part after the texture id that is not `light=…` or `k=…`, or given twice.
    #[error("identifier part '{0}' is not light=X,Y,Z, light=AZ:EL or k=K (each at most once)")]
    BadIdentifier(String),
    /// A region that does not parse, or is empty.
    #[error("{0}")]
    BadRegion(String),
    /// A region entirely outside the image.
    #[error("the region lies outside the {width}×{height} image")]
    RegionOutside { width: u32, height: u32 },
    /// A size that does not parse, or is zero pixels.
    #[error("{0}")]
    BadSize(String),
    /// A size larger than the region without `^`.
    #[error("{width}×{height} is larger than the {region_width}×{region_height} region: enlarging needs ^ before the size")]
    Upscale {
        width: u32,
        height: u32,
        region_width: u32,
        region_height: u32,
    },
    /// A size beyond maxWidth, maxHeight or maxArea.
    #[error("{width}×{height} is beyond this server's limits (maxWidth {max_width}, maxHeight {max_height}, maxArea {max_area})")]
    AboveLimits {
        width: u32,
        height: u32,
        max_width: u32,
        max_height: u32,
        max_area: u64,
    },
    /// A rotation that is not a number of degrees in 0..=360.
    #[error("{0}")]
    BadRotation(String),
    /// A rotation that is not a multiple of 90 degrees (valid IIIF, not implemented).
    #[error("rotation '{0}' is not implemented: only 0, 90, 180, 270 (optionally mirrored with !)")]
    UnsupportedRotation(String),
    /// A quality that is not one of the IIIF qualities.
    #[error("{0}")]
    BadQuality(String),
    /// `bitonal` (valid IIIF, not implemented).
    #[error("quality '{0}' is not implemented: use default, color or gray")]
    UnsupportedQuality(String),
    /// A format that is not a IIIF format, or no `.format`.
    #[error("{0}")]
    BadFormat(String),
    /// tif, gif, jp2, pdf (valid IIIF, not implemented).
    #[error("format '{0}' is not implemented: use jpg, png or webp")]
    UnsupportedFormat(String),
}
