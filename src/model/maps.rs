//! The colour map and the six coefficient maps of one texture level.
//!
//! Both keep texels interleaved (3 colour values, 6 coefficients per texel, row
//! 0 at the top) because every consumer (fit, filter, evaluator) works texel by
//! texel; the tile codec converts to planar order for storage.
//!
//! Colour map convention: base ∈ [0, 1] with its largest channel equal to 1 (the
//! chromaticity; black texels have base 0), so the luminance lives entirely in
//! the coefficients. Both colour modes produce this one format, and an 8-bit map
//! keeps full precision in dark texels.

use serde::{Deserialize, Serialize};

use super::basis::TERMS;
use super::quantise::{decode_color, encode_color, Bits, QuantParams};
use super::ModelError;

/// A rectangle in texels of some level: x, y of its top-left corner, w, h.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Region {
    pub x: u32,
    pub y: u32,
    pub w: u32,
    pub h: u32,
}

impl Region {
    pub fn full(width: u32, height: u32) -> Region {
        Region {
            x: 0,
            y: 0,
            w: width,
            h: height,
        }
    }

    /// Parses `X,Y,W,H` (non-negative integers, W and H at least 1).
    pub fn parse(text: &str) -> Result<Region, ModelError> {
        let parts: Vec<&str> = text.trim().split(',').map(str::trim).collect();
        let bad = || ModelError::BadRegion(format!("region '{text}' must be X,Y,W,H in texels"));
        if parts.len() != 4 {
            return Err(bad());
        }
        let mut v = [0u32; 4];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p.parse().map_err(|_| bad())?;
        }
        if v[2] == 0 || v[3] == 0 {
            return Err(ModelError::BadRegion(format!(
                "region '{text}' is empty (width and height must be at least 1)"
            )));
        }
        Ok(Region {
            x: v[0],
            y: v[1],
            w: v[2],
            h: v[3],
        })
    }

    /// Checks that the region lies inside a width × height image.
    pub fn check_inside(&self, width: u32, height: u32) -> Result<(), ModelError> {
        let fits = |o: u32, s: u32, max: u32| o.checked_add(s).is_some_and(|e| e <= max);
        if self.w == 0 || self.h == 0 || !fits(self.x, self.w, width) || !fits(self.y, self.h, height) {
            return Err(ModelError::BadRegion(format!(
                "region {},{},{},{} is not inside the {width}×{height} texture",
                self.x, self.y, self.w, self.h
            )));
        }
        Ok(())
    }

    pub fn texels(&self) -> usize {
        self.w as usize * self.h as usize
    }
}

/// Unquantised maps: base colour (3 per texel) and coefficients (6 per texel).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatMaps {
    pub width: u32,
    pub height: u32,
    pub color: Vec<f32>,
    pub coef: Vec<f32>,
}

impl FloatMaps {
    pub fn zeros(width: u32, height: u32) -> FloatMaps {
        let n = width as usize * height as usize;
        FloatMaps {
            width,
            height,
            color: vec![0.0; n * 3],
            coef: vec![0.0; n * TERMS],
        }
    }

    pub fn texels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The 18-coefficient per-channel model of texel t: base_c · k_j, channel-major.
    #[inline]
    pub fn channel_model(&self, t: usize) -> [[f32; TERMS]; 3] {
        let k = &self.coef[t * TERMS..t * TERMS + TERMS];
        std::array::from_fn(|c| std::array::from_fn(|j| self.color[t * 3 + c] * k[j]))
    }

    /// Quantises with parameters fitted to these maps alone.
    pub fn quantise(&self, bits: Bits) -> QuantMaps {
        let params = QuantParams::fit([self.coef.as_slice()], bits);
        self.quantise_with(params)
    }

    /// Quantises with given parameters (e.g. shared by all levels of a pyramid).
    pub fn quantise_with(&self, params: QuantParams) -> QuantMaps {
        let mut coef = vec![0u16; self.coef.len()];
        params.encode_coefs(&self.coef, &mut coef);
        let color = self.color.iter().map(|&c| encode_color(c, params.bits)).collect();
        QuantMaps {
            width: self.width,
            height: self.height,
            params,
            color,
            coef,
        }
    }
}

/// Quantised maps, as stored: codes for colour (3 per texel) and coefficients
/// (6 per texel), both in u16 whatever the bit depth.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantMaps {
    pub width: u32,
    pub height: u32,
    pub params: QuantParams,
    pub color: Vec<u16>,
    pub coef: Vec<u16>,
}

impl QuantMaps {
    pub fn texels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The stored values, dequantised.
    pub fn dequantise(&self) -> FloatMaps {
        let mut coef = vec![0f32; self.coef.len()];
        self.params.decode_coefs(&self.coef, &mut coef);
        FloatMaps {
            width: self.width,
            height: self.height,
            color: self
                .color
                .iter()
                .map(|&q| decode_color(q, self.params.bits))
                .collect(),
            coef,
        }
    }

    /// Copies a region out as its own maps (same quantisation).
    pub fn crop(&self, r: Region) -> Result<QuantMaps, ModelError> {
        r.check_inside(self.width, self.height)?;
        let mut color = Vec::with_capacity(r.texels() * 3);
        let mut coef = Vec::with_capacity(r.texels() * TERMS);
        for y in r.y..r.y + r.h {
            let row = y as usize * self.width as usize;
            let (a, b) = (row + r.x as usize, row + (r.x + r.w) as usize);
            color.extend_from_slice(&self.color[a * 3..b * 3]);
            coef.extend_from_slice(&self.coef[a * TERMS..b * TERMS]);
        }
        Ok(QuantMaps {
            width: r.w,
            height: r.h,
            params: self.params,
            color,
            coef,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_parsing_and_bounds() {
        let r = Region::parse("1, 2,3,4").unwrap();
        assert_eq!((r.x, r.y, r.w, r.h), (1, 2, 3, 4));
        assert!(r.check_inside(4, 6).is_ok());
        assert!(r.check_inside(3, 6).is_err());
        for bad in ["1,2,3", "a,b,c,d", "0,0,0,1", "-1,0,1,1", "1,2,3,4,5"] {
            assert!(Region::parse(bad).is_err(), "{bad}");
        }
        let huge = Region {
            x: u32::MAX,
            y: 0,
            w: 2,
            h: 1,
        };
        assert!(huge.check_inside(10, 10).is_err());
    }

    #[test]
    fn crop_copies_the_right_texels() {
        let mut m = FloatMaps::zeros(3, 2);
        for t in 0..6 {
            m.coef[t * 6 + 5] = t as f32;
            m.color[t * 3] = 1.0;
        }
        let q = m.quantise(Bits::B16);
        let c = q
            .crop(Region {
                x: 1,
                y: 1,
                w: 2,
                h: 1,
            })
            .unwrap()
            .dequantise();
        assert!((c.coef[5] - 4.0).abs() < 1e-3 && (c.coef[11] - 5.0).abs() < 1e-3);
    }
}
