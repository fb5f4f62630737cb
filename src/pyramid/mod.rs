//! Mip pyramids of the colour and coefficient maps, filtered in coefficient
//! space, and of the RMS-residual map.
//!
//! Level maths (docs/CONVENTIONS.md): level L of a W × H texture is
//! max(1, ⌈W / 2^L⌉) × max(1, ⌈H / 2^L⌉), down to 1 × 1. Because
//! ⌈⌈n / 2⌉ / 2⌉ = ⌈n / 4⌉, each level is the 2 × 2 reduction of the one below.
//!
//! # The 2 × 2 reduction, exactly
//! Parent texel (px, py) has the children (x, y) of the level below with
//! x ∈ {2px, 2px + 1}, y ∈ {2py, 2py + 1} that exist (x < child width, y < child
//! height): 4 children inside, 2 along the last column or row of an odd-sized
//! level, 1 in the corner where both are odd. It is a box filter over the
//! children that exist, each with weight 1/n: no texel is dropped or counted
//! twice, and Σ_parents n·value = Σ_children value for anything averaged linearly.
//!
//! What is averaged depends on [`MipFilter`]: relit colour C_c = base_c · f is
//! linear in the 18 per-channel coefficients K_c = base_c · k but not in
//! (base, k) separately, so [`MipFilter::Refactor`] averages K and then
//! re-factors it to the best colour × luminance ([`filter`]). The residual map is
//! combined as an RMS: sqrt of the mean of the children's squares.

mod filter;
mod measure;

use rayon::prelude::*;

pub use filter::{reduce_maps, reduce_residual};
pub use measure::mip_error;

use crate::model::{Bits, FloatMaps, PlaneQuant, QuantMaps, QuantParams};

/// Errors of the pyramid module.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PyramidError {
    /// A mip filter name other than `refactor` or `naive`.
    #[error("unknown mip filter '{0}' (use refactor or naive)")]
    UnknownFilter(String),
}

/// How colour and coefficients of the children are combined into a parent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum MipFilter {
    /// Average the per-channel models K_c = base_c · k, then re-factor each parent
    /// to the best rank-1 colour × luminance over all lights (hemisphere metric).
    #[default]
    Refactor,
    /// Average colour and coefficients separately (cheaper, biased where colour
    /// and shading vary together; kept as the baseline).
    Naive,
}

impl MipFilter {
    /// The name stored in the manifest: `refactor` or `naive`.
    pub fn name(self) -> &'static str {
        match self {
            MipFilter::Refactor => "refactor",
            MipFilter::Naive => "naive",
        }
    }
}

impl std::str::FromStr for MipFilter {
    type Err = PyramidError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "refactor" => Ok(MipFilter::Refactor),
            "naive" => Ok(MipFilter::Naive),
            other => Err(PyramidError::UnknownFilter(other.to_string())),
        }
    }
}

impl std::fmt::Display for MipFilter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One side of a level: max(1, ⌈n / 2^level⌉).
fn reduce_dim(n: u32, level: u32) -> u32 {
    if level >= 32 {
        return 1; // ⌈n / 2^L⌉ ≤ 1 for every u32 n once 2^L ≥ 2^32
    }
    let d = 1u64 << level;
    (n as u64).div_ceil(d).max(1) as u32
}

/// Size of level `level` of a width × height texture.
pub fn level_size(width: u32, height: u32, level: u32) -> (u32, u32) {
    (reduce_dim(width, level), reduce_dim(height, level))
}

/// Number of levels down to 1 × 1: 1 + ⌈log2 max(W, H)⌉ (0 for an empty texture).
pub fn level_count(width: u32, height: u32) -> u32 {
    if width == 0 || height == 0 {
        return 0;
    }
    let m = width.max(height);
    1 + (32 - (m - 1).leading_zeros())
}

/// One level of a pyramid: its index and size.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LevelSize {
    pub level: u32,
    pub width: u32,
    pub height: u32,
}

/// Iterator over the levels of a texture, level 0 first.
#[derive(Clone, Debug)]
pub struct Levels {
    width: u32,
    height: u32,
    next: u32,
    count: u32,
}

impl Iterator for Levels {
    type Item = LevelSize;
    fn next(&mut self) -> Option<LevelSize> {
        if self.next >= self.count {
            return None;
        }
        let level = self.next;
        self.next += 1;
        let (width, height) = level_size(self.width, self.height, level);
        Some(LevelSize { level, width, height })
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = (self.count - self.next) as usize;
        (n, Some(n))
    }
}

impl ExactSizeIterator for Levels {}

/// The levels of a width × height texture, level 0 first.
pub fn levels(width: u32, height: u32) -> Levels {
    Levels {
        width,
        height,
        next: 0,
        count: level_count(width, height),
    }
}

/// A full pyramid: `levels[0]` is level 0; `residual[L]` is the RMS-residual map
/// of level L (empty when the pyramid was built without one).
#[derive(Clone, Debug, PartialEq)]
pub struct Pyramid {
    pub levels: Vec<FloatMaps>,
    pub residual: Vec<Vec<f32>>,
}

/// Builds all levels from level 0 (copied into `levels[0]`; see [`build_from`]
/// to move it in instead). `residual0` is level 0's residual map, or empty.
///
/// # Panics
/// If the maps' vectors do not match their width × height, or `residual0` is
/// neither empty nor one value per texel (programming errors, not input errors).
pub fn build(level0: &FloatMaps, residual0: &[f32], filter: MipFilter) -> Pyramid {
    build_from(level0.clone(), residual0.to_vec(), filter)
}

/// As [`build`], taking level 0 by value: the extra memory is then only the
/// levels above 0, about 1/3 of level 0.
pub fn build_from(level0: FloatMaps, residual0: Vec<f32>, filter: MipFilter) -> Pyramid {
    let n = level0.texels();
    assert!(
        level0.color.len() == n * 3 && level0.coef.len() == n * crate::model::TERMS,
        "level 0 maps do not match their {}×{} size",
        level0.width,
        level0.height
    );
    assert!(
        residual0.is_empty() || residual0.len() == n,
        "the residual map has {} values for {n} texels",
        residual0.len()
    );
    let count = level_count(level0.width, level0.height) as usize;
    let with_residual = !residual0.is_empty();
    let mut levels = Vec::with_capacity(count);
    let mut residual = Vec::with_capacity(if with_residual { count } else { 0 });
    levels.push(level0);
    if with_residual {
        residual.push(residual0);
    }
    for l in 1..count {
        let child = &levels[l - 1];
        let parent = reduce_maps(child, filter);
        if with_residual {
            let r = reduce_residual(&residual[l - 1], child.width, child.height);
            residual.push(r);
        }
        levels.push(parent);
    }
    Pyramid { levels, residual }
}

impl Pyramid {
    /// Coefficient quantisation shared by all levels (covers every level's range).
    pub fn quant_params(&self, bits: Bits) -> QuantParams {
        QuantParams::fit(self.levels.iter().map(|m| m.coef.as_slice()), bits)
    }

    /// Quantisation of the residual plane over all levels (None without residual).
    pub fn residual_quant(&self, bits: Bits) -> Option<PlaneQuant> {
        if self.residual.is_empty() {
            return None;
        }
        let (lo, hi) = self
            .residual
            .par_iter()
            .flat_map_iter(|r| r.iter().copied())
            .filter(|v| v.is_finite())
            .fold(
                || (f32::INFINITY, f32::NEG_INFINITY),
                |(lo, hi), v| (lo.min(v), hi.max(v)),
            )
            .reduce(
                || (f32::INFINITY, f32::NEG_INFINITY),
                |a, b| (a.0.min(b.0), a.1.max(b.1)),
            );
        Some(if lo > hi {
            PlaneQuant::for_range(0.0, 0.0, bits)
        } else {
            PlaneQuant::for_range(lo, hi, bits)
        })
    }

    /// Every level quantised with the shared [`Pyramid::quant_params`].
    pub fn quantise(&self, bits: Bits) -> Vec<QuantMaps> {
        let params = self.quant_params(bits);
        self.levels.par_iter().map(|m| m.quantise_with(params)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_count_matches_iterated_halving() {
        for (w, h) in [
            (1, 1),
            (2, 1),
            (3, 5),
            (1000, 17),
            (4096, 4096),
            (4097, 3),
            (u32::MAX, 1),
        ] {
            let (mut a, mut b, mut n) = (w as u64, h as u64, 1);
            while a > 1 || b > 1 {
                a = a.div_ceil(2);
                b = b.div_ceil(2);
                n += 1;
            }
            assert_eq!(level_count(w, h), n, "{w}×{h}");
            assert_eq!(level_size(w, h, n - 1), (1, 1));
            assert_eq!(levels(w, h).len(), n as usize);
        }
        assert_eq!(level_count(0, 5), 0);
        assert_eq!(level_size(5, 3, 40), (1, 1));
    }

    #[test]
    fn filter_names_round_trip() {
        for f in [MipFilter::Refactor, MipFilter::Naive] {
            assert_eq!(f.name().parse::<MipFilter>().unwrap(), f);
        }
        assert_eq!(
            "box".parse::<MipFilter>(),
            Err(PyramidError::UnknownFilter("box".into()))
        );
    }
}
