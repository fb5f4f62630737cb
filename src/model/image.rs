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
