//! Glossy black spheres painted into synthetic photos, as highlight RTI puts
//! them in the frame: the capture then needs no `.lp`, its lights are found
//! from the highlights (src/capture/sphere.rs) and compared with the truth.
//!
//! The sphere is seen by the scene's orthographic camera (view v = (0, 0, 1)):
//! at image offset (dx, dy) from its centre, radius r, its normal is
//! (dx/r, −dy/r, √(1 − …)) (y up). Shading is Blinn-Phong like the scenes,
//! grey albedo 1 with k_d = [`SPHERE_KD`] (black) and a white highlight of
//! strength `gloss`, exponent [`SPHERE_SHININESS`] (a highlight a few pixels
//! wide, as on a polished ball). Each pixel averages 4×4 samples, so the rim is
//! anti-aliased and the highlight integrated over the pixel as a sensor does.
//! Options for the awkward cases the detector must survive or refuse: a
//! highlight clipped by a gloss above 1, the sphere partly shadowed for low
//! lights, the sphere only in the first photos, a second highlight of equal
//! strength.

use super::LightDir;

/// Diffuse coefficient of the black sphere.
pub const SPHERE_KD: f32 = 0.04;
/// Blinn-Phong exponent of the sphere's highlight.
pub const SPHERE_SHININESS: i32 = 600;
/// Lights below this elevation (degrees) shadow part of the sphere when
/// [`SynthSphere::shadow_low_lights`] is set.
pub const SHADOW_BELOW_DEG: f64 = 30.0;

/// One sphere to paint, and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynthSphere {
    /// Centre and radius in pixels (pixel (i, j) spans [i, i+1) × [j, j+1)).
    pub x: f64,
    pub y: f64,
    pub r: f64,
    /// Highlight strength (1: peaks at about full scale; above 1 clips).
    pub gloss: f32,
    /// For lights below [`SHADOW_BELOW_DEG`], the sphere's side away from the
    /// light (beyond a chord 0.2 r toward the light from the centre) gets no
    /// direct light, as when the object shadows it; the highlight stays lit.
    pub shadow_low_lights: bool,
    /// Paint the sphere only into the first `n` light photos.
    pub only_first: Option<usize>,
    /// A second light mirrored through the image's vertical axis (−x, y, z) adds
    /// a highlight of equal strength: an ambiguous photo.
    pub twin_highlight: bool,
}

impl SynthSphere {
    /// The default placement for a `size`² image: radius size/6, centred
    /// 1.25 radii from the bottom-right corner.
    pub fn default_for(size: u32) -> SynthSphere {
        let r = f64::from(size) / 6.0;
        let c = f64::from(size) - 1.25 * r;
        SynthSphere {
            x: c,
            y: c,
            r,
            gloss: 1.0,
            shadow_low_lights: false,
            only_first: None,
            twin_highlight: false,
        }
    }

    /// Paints the sphere into `rgb` (RGB interleaved, row 0 at the top) as lit
    /// by `light`, photo number `index` of the light photos (None: the ambient
    /// photo, which shows the sphere under uniform light: k_d · ½ grey).
    pub fn paint(
        &self,
        rgb: &mut [f32],
        width: u32,
        height: u32,
        light: Option<&LightDir>,
        index: Option<usize>,
    ) {
        if let (Some(n), Some(i)) = (self.only_first, index) {
            if i >= n {
                return;
            }
        }
        const SUB: usize = 4;
        let (x0, x1) = (
            (self.x - self.r).floor().max(0.0) as u32,
            ((self.x + self.r).ceil().max(0.0) as u32).min(width),
        );
        let (y0, y1) = (
            (self.y - self.r).floor().max(0.0) as u32,
            ((self.y + self.r).ceil().max(0.0) as u32).min(height),
        );
        let lights: Vec<[f64; 3]> = match light {
            None => vec![],
            Some(l) if self.twin_highlight => vec![[l.x, l.y, l.z], [-l.x, l.y, l.z]],
            Some(l) => vec![[l.x, l.y, l.z]],
        };
        let shadow_dir = light.and_then(|l| {
            let elevation = l.z.clamp(-1.0, 1.0).asin().to_degrees();
            let len = (l.x * l.x + l.y * l.y).sqrt();
            (self.shadow_low_lights && elevation < SHADOW_BELOW_DEG && len > 1e-9)
                .then(|| [l.x / len, l.y / len])
        });
        for y in y0..y1 {
            for x in x0..x1 {
                let (mut covered, mut sum) = (0usize, 0f64);
                for sy in 0..SUB {
                    for sx in 0..SUB {
                        let px = f64::from(x) + (sx as f64 + 0.5) / SUB as f64;
                        let py = f64::from(y) + (sy as f64 + 0.5) / SUB as f64;
                        let (nx, ny) = ((px - self.x) / self.r, -(py - self.y) / self.r);
                        let rho2 = nx * nx + ny * ny;
                        if rho2 > 1.0 {
                            continue;
                        }
                        covered += 1;
                        let n = [nx, ny, (1.0 - rho2).sqrt()];
                        if light.is_none() {
                            sum += f64::from(SPHERE_KD) * 0.5;
                            continue;
                        }
                        if let Some(d) = shadow_dir {
                            if nx * d[0] + ny * d[1] < 0.2 {
                                continue; // shadowed: no direct light
                            }
                        }
                        for l in &lights {
                            sum += self.shade(n, *l);
                        }
                    }
                }
                if covered == 0 {
                    continue;
                }
                let coverage = covered as f32 / (SUB * SUB) as f32;
                let value = (sum / covered as f64) as f32;
                let i = 3 * (y as usize * width as usize + x as usize);
                for c in &mut rgb[i..i + 3] {
                    *c = *c * (1.0 - coverage) + value * coverage;
                }
            }
        }
    }

    fn shade(&self, n: [f64; 3], l: [f64; 3]) -> f64 {
        let n_dot_l = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
        if n_dot_l <= 0.0 {
            return 0.0;
        }
        let h = [l[0], l[1], l[2] + 1.0];
        let len = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt().max(1e-300);
        let n_dot_h = ((n[0] * h[0] + n[1] * h[1] + n[2] * h[2]) / len).max(0.0);
        f64::from(SPHERE_KD) * n_dot_l + f64::from(self.gloss) * n_dot_h.powi(SPHERE_SHININESS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_brightest_pixel_is_the_mirror_point() {
        let s = SynthSphere::default_for(120);
        let mut rgb = vec![0.5f32; 120 * 120 * 3];
        // Light at elevation 30° from +x: the normal bisects it and the view,
        // at 30° from the camera axis, so the highlight is r·sin 30° right.
        let l = LightDir::new(30f64.to_radians().cos(), 0.0, 0.5).unwrap();
        s.paint(&mut rgb, 120, 120, Some(&l), Some(0));
        let (mut best, mut at) = (0f32, 0usize);
        for (i, v) in rgb.chunks(3).enumerate() {
            if v[0] > best {
                (best, at) = (v[0], i);
            }
        }
        let (x, y) = ((at % 120) as f64 + 0.5, (at / 120) as f64 + 0.5);
        assert!(
            (x - (s.x + s.r * 0.5)).abs() <= 1.0 && (y - s.y).abs() <= 1.0,
            "{x} {y}"
        );
        assert!(best > 0.4 && best < 1.1, "{best}");
        // Outside the sphere nothing changed; inside it is dark away from the highlight.
        assert_eq!(rgb[0], 0.5);
        let centre = 3 * (s.y as usize * 120 + (s.x - s.r * 0.5) as usize);
        assert!(rgb[centre] < 0.05);
    }
}
