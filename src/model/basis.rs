//! The biquadratic basis of the light direction and the light vector itself.
//!
//! Conventions (docs/CONVENTIONS.md): x to the right, y up the image, z toward the camera;
//! vectors are normalised on read; (lu, lv) = (lx, ly). Coefficient order is the
//! HP PTM order a0..a5 = [lu², lv², lu·lv, lu, lv, 1].

use super::ModelError;

/// Number of coefficients of the per-texel biquadratic.
pub const TERMS: usize = 6;

/// Human-readable names of the basis terms, in coefficient order.
pub const TERM_NAMES: [&str; TERMS] = ["lu²", "lv²", "lu·lv", "lu", "lv", "1"];

/// A normalised light direction.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LightDir {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl LightDir {
    /// Normalises (x, y, z) (any finite magnitude); a zero, tiny (length ≤
    /// 1e-12) or non-finite vector is an error.
    ///
    /// Lights below the horizon (z < 0) are accepted and kept as given: the
    /// model depends only on (lu, lv) = (x, y), so such a light relights like
    /// its mirror image above the plane. The `.lp` reader and the query parser
    /// (`light=X,Y,Z`) both go through this function, so they agree.
    pub fn new(x: f64, y: f64, z: f64) -> Result<Self, ModelError> {
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            return Err(ModelError::BadLight(format!(
                "light vector ({x}, {y}, {z}) is not finite"
            )));
        }
        // Scale by the largest component first: x² + y² + z² overflows to
        // infinity for components above ~1e154 (and the "normalised" vector
        // became (0, 0, 0)), and underflows for tiny ones.
        let m = x.abs().max(y.abs()).max(z.abs());
        let (sx, sy, sz) = if m > 0.0 {
            (x / m, y / m, z / m)
        } else {
            (0.0, 0.0, 0.0)
        };
        let ns = (sx * sx + sy * sy + sz * sz).sqrt();
        // Below this the direction is noise, not a measurement.
        if m * ns <= 1e-12 {
            return Err(ModelError::BadLight(format!(
                "light vector ({x}, {y}, {z}) has zero length"
            )));
        }
        Ok(LightDir {
            x: sx / ns,
            y: sy / ns,
            z: sz / ns,
        })
    }

    /// From azimuth (degrees, counter-clockwise from +x toward +y) and elevation
    /// (degrees above the texture plane; 90 is the camera axis).
    pub fn from_azimuth_elevation(azimuth_deg: f64, elevation_deg: f64) -> Result<Self, ModelError> {
        if !(azimuth_deg.is_finite() && elevation_deg.is_finite()) {
            return Err(ModelError::BadLight(format!(
                "azimuth/elevation {azimuth_deg}:{elevation_deg} is not finite"
            )));
        }
        if !(-90.0..=90.0).contains(&elevation_deg) {
            return Err(ModelError::BadLight(format!(
                "elevation {elevation_deg} is outside -90..90 degrees"
            )));
        }
        let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
        LightDir::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
    }

    /// Parses what people type: `X,Y,Z` (any finite numbers, normalised) or
    /// `AZIMUTH:ELEVATION` in degrees. Whitespace around fields is accepted.
    pub fn parse(text: &str) -> Result<Self, ModelError> {
        let text = text.trim();
        let number = |s: &str| -> Result<f64, ModelError> {
            s.trim().parse::<f64>().map_err(|_| {
                ModelError::BadLight(format!(
                    "'{}' in light '{text}' is not a number (expected X,Y,Z or AZIMUTH:ELEVATION)",
                    s.trim()
                ))
            })
        };
        if text.contains(':') {
            let parts: Vec<&str> = text.split(':').collect();
            if parts.len() != 2 {
                return Err(ModelError::BadLight(format!(
                    "light '{text}' must be AZIMUTH:ELEVATION in degrees"
                )));
            }
            return LightDir::from_azimuth_elevation(number(parts[0])?, number(parts[1])?);
        }
        let parts: Vec<&str> = text.split(',').collect();
        if parts.len() != 3 {
            return Err(ModelError::BadLight(format!(
                "light '{text}' must be three numbers X,Y,Z or AZIMUTH:ELEVATION"
            )));
        }
        LightDir::new(number(parts[0])?, number(parts[1])?, number(parts[2])?)
    }

    /// The basis row [lu², lv², lu·lv, lu, lv, 1] of this light.
    pub fn basis(&self) -> [f64; TERMS] {
        basis(self.x, self.y)
    }

    /// The basis row in f32, for the evaluators.
    pub fn basis_f32(&self) -> [f32; TERMS] {
        self.basis().map(|v| v as f32)
    }
}

/// The light in a surface's tangent frame: a world-space light `world` seen
/// by a surface with tangent `t` (the texture's +x, toward increasing u),
/// bitangent `b` (the texture's +y, up the image, docs/CONVENTIONS.md) and
/// normal `n`, all in the world frame: (lu, lv, lz) = (l·T, l·B, l·N) with
/// T, B, N normalised first, then normalised as any light ([`LightDir::new`]).
/// T, B, N need not be exactly orthogonal (interpolated frames are not); a
/// light below the surface (l·N < 0) is kept as given, as every relume light
/// is, and relights like its mirror image above the plane.
///
/// A zero or non-finite frame vector, or a light that ends up of zero
/// length in that frame, is [`ModelError::BadLight`].
pub fn tangent_light(world: LightDir, t: [f64; 3], b: [f64; 3], n: [f64; 3]) -> Result<LightDir, ModelError> {
    let unit = |v: [f64; 3], name: &str| -> Result<[f64; 3], ModelError> {
        let d = LightDir::new(v[0], v[1], v[2]).map_err(|_| {
            ModelError::BadLight(format!("tangent frame: {name} {v:?} is zero or not finite"))
        })?;
        Ok([d.x, d.y, d.z])
    };
    let (t, b, n) = (unit(t, "tangent")?, unit(b, "bitangent")?, unit(n, "normal")?);
    let l = [world.x, world.y, world.z];
    let dot = |a: [f64; 3]| a[0] * l[0] + a[1] * l[1] + a[2] * l[2];
    LightDir::new(dot(t), dot(b), dot(n))
}

/// The basis row [lu², lv², lu·lv, lu, lv, 1] at projected coordinates (lu, lv).
#[inline]
pub fn basis(lu: f64, lv: f64) -> [f64; TERMS] {
    [lu * lu, lv * lv, lu * lv, lu, lv, 1.0]
}

/// Evaluates f = Σ k_j · basis_j.
#[inline]
pub fn eval_f32(k: &[f32], b: &[f32; TERMS]) -> f32 {
    k[0] * b[0] + k[1] * b[1] + k[2] * b[2] + k[3] * b[3] + k[4] * b[4] + k[5] * b[5]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_and_rejects_zero() {
        let l = LightDir::new(0.0, 0.0, 2.0).unwrap();
        assert_eq!((l.x, l.y, l.z), (0.0, 0.0, 1.0));
        assert!(LightDir::new(0.0, 0.0, 0.0).is_err());
        assert!(LightDir::new(f64::NAN, 0.0, 1.0).is_err());
    }

    #[test]
    fn parses_negative_leading_values_and_angles() {
        let l = LightDir::parse(" -0.3, 0.2 ,0.9").unwrap();
        let n = (0.09f64 + 0.04 + 0.81).sqrt();
        assert!((l.x + 0.3 / n).abs() < 1e-15 && (l.z - 0.9 / n).abs() < 1e-15);
        let a = LightDir::parse("90:0").unwrap();
        assert!(a.x.abs() < 1e-12 && (a.y - 1.0).abs() < 1e-12 && a.z.abs() < 1e-12);
        let z = LightDir::parse("0:90").unwrap();
        assert!((z.z - 1.0).abs() < 1e-12);
        for bad in [
            "", "1,2", "1,2,3,4", "a,b,c", "0,0,0", "10:100", "1:2:3", "nan,0,1",
        ] {
            assert!(LightDir::parse(bad).is_err(), "{bad:?} should be rejected");
        }
    }

    #[test]
    fn basis_order_is_hp_ptm() {
        assert_eq!(basis(0.5, -0.25), [0.25, 0.0625, -0.125, 0.5, -0.25, 1.0]);
    }

    fn close(l: LightDir, x: f64, y: f64, z: f64) -> bool {
        (l.x - x).abs() < 1e-12 && (l.y - y).abs() < 1e-12 && (l.z - z).abs() < 1e-12
    }

    #[test]
    fn tangent_light_in_the_identity_frame_is_the_light() {
        let l = LightDir::new(0.3, -0.4, 0.8).unwrap();
        let t = tangent_light(l, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]).unwrap();
        assert!(close(t, l.x, l.y, l.z), "{t:?}");
    }

    #[test]
    fn tangent_light_in_a_rotated_frame() {
        // a wall facing +x: T = (0, 1, 0), B = (0, 0, 1), N = (1, 0, 0)
        let l = LightDir::new(0.6, 0.0, 0.8).unwrap();
        let t = tangent_light(l, [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap();
        assert!(close(t, 0.0, 0.8, 0.6), "{t:?}");
        // a frame rotated by 30° about the normal, vectors given unnormalised
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let l = LightDir::new(1.0, 0.0, 1.0).unwrap();
        let r = tangent_light(
            l,
            [2.0 * c, 2.0 * s, 0.0],
            [-3.0 * s, 3.0 * c, 0.0],
            [0.0, 0.0, 5.0],
        )
        .unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(close(r, h * c, -h * s, h), "{r:?}");
        // the projected light keeps its angle to T: lu² + lv² is unchanged
        assert!((r.x * r.x + r.y * r.y - 0.5).abs() < 1e-12);
    }

    #[test]
    fn tangent_light_below_the_horizon_is_kept_and_relights_as_its_mirror() {
        let l = LightDir::new(0.3, 0.4, -0.5).unwrap();
        let t = tangent_light(l, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]).unwrap();
        assert!(t.z < 0.0 && close(t, l.x, l.y, l.z));
        let mirror = LightDir::new(0.3, 0.4, 0.5).unwrap();
        assert_eq!(t.basis(), mirror.basis());
    }

    #[test]
    fn tangent_light_refuses_degenerate_frames() {
        let l = LightDir::new(0.0, 0.0, 1.0).unwrap();
        let e = [1.0, 0.0, 0.0];
        assert!(tangent_light(l, [0.0; 3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]).is_err());
        assert!(tangent_light(l, e, [f64::NAN, 1.0, 0.0], [0.0, 0.0, 1.0]).is_err());
        // a light perpendicular to all three (a flat, degenerate frame): zero length
        assert!(tangent_light(l, e, e, e).is_err());
    }
}
