//! Decoded images as the fit consumes them, and the value-space conversion.
//!
//! Images keep their native sample type (8-bit, 16-bit or float) so a batch of
//! decoded photos costs what the decoder produced, not four bytes per sample.
//! Conversion to model values goes through [`ValueMap`]: integer samples are
//! scaled to [0, 1] (optionally decoded from sRGB to linear), float samples (EXR,
//! linear by definition) are used as they are.

use serde::{Deserialize, Serialize};

/// Samples of one image, interleaved by channel.
#[derive(Clone, Debug, PartialEq)]
pub enum PixelData {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F32(Vec<f32>),
}

/// A decoded image: 1 (grey) or 3 (RGB) channels, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub data: PixelData,
}

impl Image {
    pub fn texels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The sample kind name, for reports.
    pub fn sample_kind(&self) -> SampleKind {
        match self.data {
            PixelData::U8(_) => SampleKind::U8,
            PixelData::U16(_) => SampleKind::U16,
            PixelData::F32(_) => SampleKind::F32,
        }
    }

    /// An RGB f32 image from interleaved values (used by synth and tests).
    pub fn rgb_f32(width: u32, height: u32, data: Vec<f32>) -> Image {
        debug_assert_eq!(data.len(), width as usize * height as usize * 3);
        Image {
            width,
            height,
            channels: 3,
            data: PixelData::F32(data),
        }
    }
}

/// A sample at most this (of full scale) is below the noise floor: codes 0 to 2
/// of 8 bits (0 to 642 of 16). A texel this dark in every photo carries no
/// shading a photo could show above a camera's read noise and JPEG
/// rounding (docs/CAPTURES.md, "What a fit leaves out"). Float (EXR)
/// samples have no scale to take a fraction of: only values ≤ 0 are black.
pub const NOISE_FLOOR: f32 = 2.5 / 255.0;

/// A sample at least this (of full scale) is at the clip value: codes 253 to
/// 255 of 8 bits (64 893 to 65 535 of 16), the tolerance of [`NOISE_FLOOR`]
/// at the other end. Float samples have no clip value.
pub const CLIP_LEVEL: f32 = 1.0 - NOISE_FLOOR;

/// How many texels of an image (or a band of its rows) are clipped: black
/// (every channel at most [`NOISE_FLOOR`]) or saturated (every channel at
/// least [`CLIP_LEVEL`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClipCount {
    pub black: u64,
    pub saturated: u64,
}

impl Image {
    /// Counts the black and the saturated texels ([`ClipCount`]); grey
    /// images have one channel, others are judged on their first three.
    pub fn clip_count(&self) -> ClipCount {
        let ch = (self.channels as usize).max(1);
        let used = ch.min(3);
        // branch-free per texel: its largest channel against the floor, its
        // smallest against the clip value (this runs on every decoded band)
        fn count<T: Copy + PartialOrd>(
            d: &[T],
            ch: usize,
            used: usize,
            floor: T,
            clip: Option<T>,
        ) -> ClipCount {
            let (mut black, mut saturated) = (0u64, 0u64);
            for px in d.chunks_exact(ch) {
                let (mut hi, mut lo) = (px[0], px[0]);
                for &v in &px[1..used] {
                    hi = if v > hi { v } else { hi };
                    lo = if v < lo { v } else { lo };
                }
                black += (hi <= floor) as u64;
                saturated += clip.is_some_and(|c| lo >= c) as u64;
            }
            ClipCount { black, saturated }
        }
        // the integer thresholds: the codes whose value is within the float ones
        let (b8, s8) = ((NOISE_FLOOR * 255.0) as u8, (CLIP_LEVEL * 255.0).ceil() as u8);
        let (b16, s16) = (
            (NOISE_FLOOR * 65535.0) as u16,
            (CLIP_LEVEL * 65535.0).ceil() as u16,
        );
        let n = self.texels() * ch;
        match &self.data {
            PixelData::U8(d) => count(&d[..n.min(d.len())], ch, used, b8, Some(s8)),
            PixelData::U16(d) => count(&d[..n.min(d.len())], ch, used, b16, Some(s16)),
            PixelData::F32(d) => count(&d[..n.min(d.len())], ch, used, 0.0, None),
        }
    }
}

/// The value [`NOISE_FLOOR`] maps to in `space` for integer samples (for
/// float samples, 0): a texel whose every value of every photo is at most
/// this is black ([`crate::model::FitReport::black_texels`]).
pub fn black_level(space: ValueSpace, kind: SampleKind) -> f32 {
    match (kind, space) {
        (SampleKind::F32, _) => 0.0,
        (_, ValueSpace::Encoded) => NOISE_FLOOR,
        (_, ValueSpace::Linear) => srgb_to_linear(NOISE_FLOOR),
    }
}

/// The sample type of the capture's images.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SampleKind {
    U8,
    U16,
    F32,
}

/// In which space the model's values live.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValueSpace {
    /// The values as stored in the files (sRGB-encoded for 8/16-bit images).
    #[default]
    Encoded,
    /// Linear light: sRGB decoded before fitting (EXR input is always linear).
    Linear,
}

impl ValueSpace {
    /// The space's name, as serde writes it (`encoded`, `linear`).
    pub fn as_str(self) -> &'static str {
        match self {
            ValueSpace::Encoded => "encoded",
            ValueSpace::Linear => "linear",
        }
    }
}

/// sRGB transfer function, decode (encoded → linear), both in [0, 1].
#[inline]
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// sRGB transfer function, encode (linear → encoded), both in [0, 1].
#[inline]
pub fn linear_to_srgb(v: f32) -> f32 {
    if v <= 0.003_130_8 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// Sample → model value, by table for integer samples.
pub struct ValueMap {
    space: ValueSpace,
    lut8: Vec<f32>,
    lut16: Vec<f32>,
}

impl ValueMap {
    pub fn new(space: ValueSpace) -> ValueMap {
        let conv = |v: f32| match space {
            ValueSpace::Encoded => v,
            ValueSpace::Linear => srgb_to_linear(v),
        };
        ValueMap {
            space,
            lut8: (0..=255u32).map(|q| conv(q as f32 / 255.0)).collect(),
            lut16: (0..=65535u32).map(|q| conv(q as f32 / 65535.0)).collect(),
        }
    }

    #[inline]
    pub fn u8(&self, q: u8) -> f32 {
        self.lut8[q as usize]
    }

    #[inline]
    pub fn u16(&self, q: u16) -> f32 {
        self.lut16[q as usize]
    }

    /// Writes RGB values of texels [start, start + out.len()/3) of `image`.
    /// Grey images are expanded to three equal channels; non-finite float
    /// samples are the caller's to reject (the capture reader does).
    pub fn rgb_into(&self, image: &Image, start: usize, out: &mut [f32]) {
        let n = out.len() / 3;
        let ch = image.channels as usize;
        match &image.data {
            PixelData::U8(d) => {
                for t in 0..n {
                    let s = (start + t) * ch;
                    for c in 0..3 {
                        out[t * 3 + c] = self.u8(d[s + if ch == 1 { 0 } else { c }]);
                    }
                }
            }
            PixelData::U16(d) => {
                for t in 0..n {
                    let s = (start + t) * ch;
                    for c in 0..3 {
                        out[t * 3 + c] = self.u16(d[s + if ch == 1 { 0 } else { c }]);
                    }
                }
            }
            PixelData::F32(d) => {
                for t in 0..n {
                    let s = (start + t) * ch;
                    for c in 0..3 {
                        out[t * 3 + c] = d[s + if ch == 1 { 0 } else { c }];
                    }
                }
            }
        }
    }
}

impl ValueMap {
    /// Like [`ValueMap::rgb_into`] but planar: `planes` is R, then G, then B,
    /// each `planes.len() / 3` texels long, starting at texel `start`.
    pub fn rgb_planes_into(&self, image: &Image, start: usize, planes: &mut [f32]) {
        let n = planes.len() / 3;
        let ch = image.channels as usize;
        let (r, rest) = planes.split_at_mut(n);
        let (g, b) = rest.split_at_mut(n);
        // One loop per channel count, so the stride is a constant and the
        // loops vectorise.
        macro_rules! convert {
            ($d:expr, $f:expr) => {{
                let d = &$d[start * ch..(start + n) * ch];
                if ch == 3 {
                    for (t, px) in d.chunks_exact(3).enumerate() {
                        r[t] = $f(px[0]);
                        g[t] = $f(px[1]);
                        b[t] = $f(px[2]);
                    }
                } else {
                    for (t, &px) in d.iter().enumerate() {
                        let v = $f(px);
                        r[t] = v;
                        g[t] = v;
                        b[t] = v;
                    }
                }
            }};
        }
        // Encoded integer samples are a plain scale (vectorises); linear ones
        // go through the sRGB table.
        match (&image.data, self.space) {
            (PixelData::U8(d), ValueSpace::Encoded) => convert!(d, |q: u8| q as f32 * (1.0 / 255.0)),
            (PixelData::U16(d), ValueSpace::Encoded) => convert!(d, |q: u16| q as f32 * (1.0 / 65535.0)),
            (PixelData::U8(d), ValueSpace::Linear) => convert!(d, |q| self.u8(q)),
            (PixelData::U16(d), ValueSpace::Linear) => convert!(d, |q| self.u16(q)),
            (PixelData::F32(d), _) => convert!(d, |v: f32| v),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_counts_use_the_tolerances_at_both_ends() {
        let img = |channels: u8, data: PixelData| Image {
            width: (match &data {
                PixelData::U8(d) => d.len(),
                PixelData::U16(d) => d.len(),
                PixelData::F32(d) => d.len(),
            } / channels as usize) as u32,
            height: 1,
            channels,
            data,
        };
        let grey = img(1, PixelData::U8(vec![0, 2, 3, 252, 253, 255]));
        assert_eq!(
            grey.clip_count(),
            ClipCount {
                black: 2,
                saturated: 2
            }
        );
        // a texel is clipped only when every channel is
        let rgb = img(
            3,
            PixelData::U8(vec![0, 0, 0, 0, 9, 0, 255, 254, 253, 255, 255, 10]),
        );
        assert_eq!(
            rgb.clip_count(),
            ClipCount {
                black: 1,
                saturated: 1
            }
        );
        let wide = img(1, PixelData::U16(vec![642, 643, 64892, 64893]));
        assert_eq!(
            wide.clip_count(),
            ClipCount {
                black: 1,
                saturated: 1
            }
        );
        let float = img(1, PixelData::F32(vec![-1.0, 0.0, 1e-9, 1e9]));
        assert_eq!(
            float.clip_count(),
            ClipCount {
                black: 2,
                saturated: 0
            }
        );
        // the mapped floor separates the same codes
        let map = ValueMap::new(ValueSpace::Linear);
        let floor = black_level(ValueSpace::Linear, SampleKind::U8);
        assert!(map.u8(2) <= floor && map.u8(3) > floor);
        assert!(2.0 / 255.0 <= black_level(ValueSpace::Encoded, SampleKind::U8));
        assert!(3.0 / 255.0 > black_level(ValueSpace::Encoded, SampleKind::U8));
    }

    #[test]
    fn srgb_round_trips() {
        for i in 0..=255 {
            let v = i as f32 / 255.0;
            assert!((linear_to_srgb(srgb_to_linear(v)) - v).abs() < 1e-5);
        }
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn planar_and_interleaved_conversions_agree() {
        for space in [ValueSpace::Encoded, ValueSpace::Linear] {
            let map = ValueMap::new(space);
            let img = Image {
                width: 3,
                height: 1,
                channels: 3,
                data: PixelData::U8((0..9).map(|v| v * 30).collect()),
            };
            let (mut a, mut b) = ([0f32; 6], [0f32; 6]);
            map.rgb_into(&img, 1, &mut a);
            map.rgb_planes_into(&img, 1, &mut b);
            for t in 0..2 {
                for c in 0..3 {
                    assert!((a[t * 3 + c] - b[c * 2 + t]).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn grey_expands_and_integers_scale() {
        let map = ValueMap::new(ValueSpace::Encoded);
        let img = Image {
            width: 2,
            height: 1,
            channels: 1,
            data: PixelData::U16(vec![0, 65535]),
        };
        let mut out = [0f32; 6];
        map.rgb_into(&img, 0, &mut out);
        assert_eq!(out, [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }
}
