//! The model ladder (issue 19): four linear models of a texel's colour under
//! a light, each fitted with one pseudo-inverse per light set, so fitting
//! stays a streaming linear map of the images and mips stay exact in
//! coefficient space. docs/MODEL.md defines every basis and rung exactly.
//!
//! 1. [`Rung::Ptm`]: the paper's LRGB biquadratic, C_c = base_c · Σ_j k_j b_j(l).
//! 2. [`Rung::Lrgb`]: the same with a higher-order luminance basis.
//! 3. [`Rung::TwoLobe`]: dichromatic, C_c = base_c · f_d(l) + f_s(l), an
//!    uncoloured specular lobe with its own coefficients.
//! 4. [`Rung::Rgb`]: one function per channel, C_c = f_c(l).
//!
//! [`cv`] measures each rung's leave-k-lights-out error per tile (without
//! refits: the hat-matrix identity) and picks a rung per tile by held-out
//! error against coded bytes ([`rate`]). Pure and synchronous; this layer
//! does not touch the archive format (a later step wires it in).

#![forbid(unsafe_code)]

pub mod basis;
pub mod budget;
pub mod cv;
pub mod fit;
pub mod project;
pub mod rate;
pub mod solver;

pub use basis::{Basis, LightBasis, MAX_TERMS, POLY_EXPONENTS};
pub use budget::LadderMetric;
pub use cv::{
    choose, cross_validate, cross_validate_refit, fit_auto, AutoFit, Chooser, CvOptions, TileCv,
    DEFAULT_BUDGET, DEFAULT_TOLERANCE, LEAVE_ONE_OUT,
};
pub use fit::{
    fit, fit_rungs, BaseColour, FitOptions, LadderFit, LadderMaps, LadderReport, Observations, TexelSet,
};
pub use project::{channel_lobe, Projection};
pub use rate::code_planes;
pub use solver::{BasisConditioning, BasisSolver, DroppedTerms, LADDER_RCOND};

/// rung 2's luminance basis, chosen by measured held-out accuracy and
/// conditioning (docs/MODEL.md §4: `relume bench ladder`).
pub const LADDER_BASIS: Basis = Basis::Hsh16;

/// Errors of the model ladder.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LadderError {
    /// A light set with no lights.
    #[error("the light set has no lights")]
    NoLights,
    /// Images of width or height 0.
    #[error("the images are empty (0 texels)")]
    EmptyImage,
    /// The number of images disagrees with the number of lights.
    #[error("{images} images for {lights} lights")]
    CountMismatch { lights: usize, images: usize },
    /// A light index outside the observations' light set.
    #[error("light index {0} is outside the light set")]
    LightIndex(usize),
    /// An image (or the ambient photo) whose length is not width·height·3.
    #[error("image {index} has {found} values, expected {expected} (width·height·3)")]
    ImageLength {
        index: usize,
        expected: usize,
        found: usize,
    },
    /// The ambient colour was asked for but the observations have no ambient photo.
    #[error("base colour 'ambient' needs an ambient photo")]
    NoAmbient,
    /// A texel set (region and stride) that is empty or outside the image.
    #[error("bad texel set: {0}")]
    BadTexelSet(String),
    /// Cross-validation options that cannot be used (fewer than 2 folds, more
    /// folds than lights, a zero tile side).
    #[error("bad cross-validation options: {0}")]
    BadCv(String),
    /// The byte coder (zstd) failed while pricing a rung's planes.
    #[error("coding the coefficient planes: {0}")]
    Compress(String),
    /// A projection onto a basis whose Gram matrix cannot be inverted.
    #[error("projection: {0}")]
    BadProjection(String),
}

/// One rung of the ladder and its luminance basis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Rung {
    /// Rung 1: colour × the paper's biquadratic (3 + 6 coefficients).
    Ptm,
    /// Rung 2: colour × a higher-order luminance basis (3 + M).
    Lrgb(Basis),
    /// Rung 3: coloured diffuse + uncoloured specular, one basis each (3 + 2M).
    TwoLobe(Basis),
    /// Rung 4: one function per channel (3M).
    Rgb(Basis),
}

impl Rung {
    /// The four rungs with `basis` as the higher-order basis.
    pub fn ladder(basis: Basis) -> [Rung; 4] {
        [
            Rung::Ptm,
            Rung::Lrgb(basis),
            Rung::TwoLobe(basis),
            Rung::Rgb(basis),
        ]
    }

    /// The rung's luminance basis.
    pub fn basis(self) -> Basis {
        match self {
            Rung::Ptm => Basis::Biquadratic,
            Rung::Lrgb(b) | Rung::TwoLobe(b) | Rung::Rgb(b) => b,
        }
    }

    /// 1 to 4.
    pub fn level(self) -> u8 {
        match self {
            Rung::Ptm => 1,
            Rung::Lrgb(_) => 2,
            Rung::TwoLobe(_) => 3,
            Rung::Rgb(_) => 4,
        }
    }

    /// Float coefficients stored per texel (the layout of [`LadderMaps`]).
    pub fn coefficients(self) -> usize {
        let m = self.basis().terms();
        match self {
            Rung::Ptm | Rung::Lrgb(_) => 3 + m,
            Rung::TwoLobe(_) => 3 + 2 * m,
            Rung::Rgb(_) => 3 * m,
        }
    }

    /// `ptm`, `lrgb-hsh16`, `twolobe-hsh16`, `rgb-hsh16`, ….
    pub fn name(self) -> String {
        match self {
            Rung::Ptm => "ptm".into(),
            Rung::Lrgb(b) => format!("lrgb-{}", b.name()),
            Rung::TwoLobe(b) => format!("twolobe-{}", b.name()),
            Rung::Rgb(b) => format!("rgb-{}", b.name()),
        }
    }
}
