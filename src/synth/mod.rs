//! Synthetic captures with analytic ground truth, so tests and benchmarks never
//! need outside data: renderers of the paper's two experiments (`slippery`, a
//! specular Phong dome, and `bumps`, a Phong bump field) plus a purely diffuse
//! `lambert` scene; the light sets (the paper's icosahedral template, even
//! spreads, held-out lights, families for stability studies); and a writer of
//! capture archives in the format the capture reader takes (docs/CONVENTIONS.md).
//!
//! Frames follow docs/CONVENTIONS.md: texel row 0 is the top; light vectors have x to the
//! right, y up the image, z toward the camera; the camera is orthographic and
//! looks down −z, so the view vector is v = (0, 0, 1). No shadows and no
//! interreflection: every value is a closed-form function of the texel's
//! analytic normal, its albedo and the light.

mod lights;
mod rng;
mod scene;
mod sphere;
mod write;

pub use lights::{
    default_lights, held_out_lights, light_family, spread_lights, LightFamily, DEFAULT_LIGHT_COUNT,
    HELD_MIN_ELEVATION_DEG, HELD_MIN_SEPARATION_DEG, SPREAD_MIN_ELEVATION_DEG,
};
pub use scene::{Material, Scene, SceneData, AMBIENT_GAIN, SLIPPERY_BASE_ALBEDO};
pub use sphere::{SynthSphere, SHADOW_BELOW_DEG, SPHERE_KD, SPHERE_SHININESS};
pub use write::{
    held_path_for, quantise16, quantise8, write_capture, write_capture_with, ImageFormat, SphereCapture,
    SynthOptions, SynthOutput,
};

pub use crate::model::LightDir;

use std::path::PathBuf;

/// Largest accepted image side (texels). Bounds the memory a request can ask for
/// (the scene keeps 24 bytes per texel).
pub const MAX_SIZE: u32 = 16384;

/// Largest accepted number of training or held-out lights.
pub const MAX_LIGHTS: usize = 4096;

/// Errors of the synthetic-capture module.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// An image width or height of 0 or above [`MAX_SIZE`].
    #[error("bad image size {width}×{height} (each side must be 1..={max})", max = MAX_SIZE)]
    BadSize { width: u32, height: u32 },
    /// A light count of 0 (where lights are required) or above [`MAX_LIGHTS`].
    #[error("bad {what} light count {count} (must be {min}..={max})", max = MAX_LIGHTS)]
    BadLightCount {
        what: &'static str,
        count: usize,
        min: usize,
    },
    /// A JPEG quality outside 1..=100.
    #[error("bad JPEG quality {0} (must be 1..=100)")]
    BadQuality(u8),
    /// A scene name other than slippery, bumps, lambert.
    #[error("unknown scene '{0}' (use slippery, bumps or lambert)")]
    UnknownScene(String),
    /// A light-family name other than uniform, ring, zenith, halfplane.
    #[error("unknown light family '{0}' (use uniform, ring, zenith or halfplane)")]
    UnknownFamily(String),
    /// An image-format name other than png8, png16, jpeg[:QUALITY], exr.
    #[error("unknown image format '{0}' (use png8, png16, jpeg, jpeg:QUALITY or exr)")]
    UnknownFormat(String),
    /// Reading or writing a file or folder failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// The zip writer failed on the archive at `path`.
    #[error("{}: writing the zip archive failed: {source}", path.display())]
    Zip {
        path: PathBuf,
        source: zip::result::ZipError,
    },
    /// An image could not be encoded.
    #[error("encoding image '{name}' failed: {message}")]
    Encode { name: String, message: String },
}
