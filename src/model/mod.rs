//! The numeric core: the biquadratic basis, the light-set pseudo-inverse, the
//! streaming fit, quantisation, the CPU reference relighter and the
//! conversions between normals and coefficients.
//!
//! Pure and synchronous (no I/O, no async): everything here is a function of
//! its inputs, so it is easy to test against independent references and to
//! benchmark.

pub mod basis;
pub mod budget;
pub mod detection;
pub mod evaluate;
pub mod fit;
pub mod image;
pub mod ladder;
pub mod lightset;
pub mod maps;
pub mod normals;
pub mod quantise;

pub use basis::{tangent_light, LightDir, TERMS, TERM_NAMES};
pub use detection::{LightDetection, PhotoLight};
pub use evaluate::{relight, relight_float, Code, RelitImage, TexelEvaluator};
pub use fit::{fit_images, Accumulator, CaptureNormals, ColorMode, FitReport, FitResult};
pub use image::{Image, PixelData, ValueSpace};
pub use lightset::{Conditioning, LightSolver, DEFAULT_RCOND};
pub use maps::{FloatMaps, QuantMaps, Region};
pub use quantise::{Bits, PlaneQuant, QuantParams};

/// Errors of the numeric core.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelError {
    /// A light vector that is zero, non-finite, or an unparsable light string.
    #[error("bad light: {0}")]
    BadLight(String),
    /// A region string that does not parse or does not fit the texture.
    #[error("bad region: {0}")]
    BadRegion(String),
    /// A bit depth other than 8 or 16.
    #[error("unsupported bit depth {0} (use 8 or 16)")]
    BadBits(u32),
    /// A colour mode other than auto, ambient, fit.
    #[error("unknown colour mode '{0}' (use auto, ambient or fit)")]
    BadColorMode(String),
    /// A light set with no lights.
    #[error("the capture has no lights")]
    NoLights,
    /// An image of width or height 0.
    #[error("the images are empty (0 texels)")]
    EmptyImage,
    /// The number of images disagrees with the number of lights.
    #[error("{images} images for {lights} lights")]
    CountMismatch { lights: usize, images: usize },
    /// An image index outside the light set.
    #[error("image index {0} is outside the light set")]
    LightIndex(usize),
    /// An image was added twice.
    #[error("image {0} was added twice")]
    DuplicateImage(usize),
    /// An image of the light set was never added.
    #[error("image {0} of the light set was never added")]
    MissingImage(usize),
    /// An image whose size differs from the others.
    #[error("image is {}×{}, expected {}×{}", found.0, found.1, expected.0, expected.1)]
    SizeMismatch { expected: (u32, u32), found: (u32, u32) },
    /// `ambient` colour mode without an ambient photo.
    #[error("colour mode 'ambient' needs an ambient photo (ambient.* or capture.json)")]
    NoAmbient,
    /// A Blinn-Phong exponent that is not a finite number > 0.
    #[error("shininess {0} is not a Blinn-Phong exponent: it must be a finite number > 0")]
    BadShininess(f64),
    /// A specular weight outside [0, 1] (or not finite).
    #[error("specular {0} is outside [0, 1]")]
    BadSpecular(f32),
}
