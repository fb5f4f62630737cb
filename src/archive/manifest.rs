//! The texture manifest: the JSON metadata stored in every texture archive and
//! served by `GET /v1/textures/{id}`. Its field names are a public interface.

use serde::{Deserialize, Serialize};

use crate::model::{FitReport, LightDir, ValueSpace};

/// Name in `Manifest::format`.
pub const FORMAT_NAME: &str = "relume-texture";
/// Version of the archive layout; readers refuse versions they do not know.
pub const FORMAT_VERSION: u32 = 1;

/// One mip level: its size and tile grid, and the PMTiles zoom it is stored at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelInfo {
    pub level: u32,
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// PMTiles zoom = (levels − 1) − level: level 0 is the largest zoom.
    pub zoom: u8,
}

/// One stored plane: value = (q − bias) · scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneInfo {
    /// `color_r`, `color_g`, `color_b`, `k0`..`k5`, `residual`.
    pub name: String,
    /// `color`, `coef` or `residual`: the group the plane is stored in.
    pub group: String,
    pub scale: f32,
    pub bias: f32,
}

/// Everything a client needs to decode tiles and relight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    pub title: Option<String>,
    pub width: u32,
    pub height: u32,
    pub tile_size: u32,
    pub border: u32,
    pub bits: u32,
    pub value_space: ValueSpace,
    pub levels: Vec<LevelInfo>,
    /// Planes in storage order within their group: colour, then k0..k5, then residual.
    pub planes: Vec<PlaneInfo>,
    /// The relighting formula, for humans and for checking.
    pub formula: String,
    /// The basis term order, k0..k5.
    pub coefficient_order: Vec<String>,
    /// The light set of the capture (normalised), in .lp order.
    pub lights: Vec<LightDir>,
    pub fit: Option<FitReport>,
    /// SHA-256 of the capture archive the texture was fitted from, if known.
    pub source_sha256: Option<String>,
    /// The mip filter that built levels 1.. (`refactor` or `naive`).
    pub mip_filter: String,
}
