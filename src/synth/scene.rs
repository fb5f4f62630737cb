//! The three synthetic scenes and their analytic renderer.
//!
//! Each scene is a height field z(s, t) with a closed-form gradient, a colour
//! texture (albedo) and one material, all deterministic functions of the seed.
//! Scene coordinates are resolution independent: s = (x + ½ − W/2)/R to the
//! right and t = (H/2 − (row + ½))/R **up** (row 0 is the top), R = min(W, H)/2,
//! so the inscribed disc has radius 1 and a scene looks the same at any size.
//! The normal in the light frame is normalize(−∂z/∂s, −∂z/∂t, 1): the sign of
//! the row derivative is flipped by t running up.
//!
//! Shading (Phong with the Blinn half vector, as the paper's Eq. 1 with I_p = 1
//! and k_a = 0), per channel c:
//!
//! ```text
//! value_c = albedo_c · k_d · max(0, n·l) + k_s · max(0, n·h)^n,  h = normalize(l + v)
//! ```
//!
//! with v = (0, 0, 1) and a white specular colour; the specular term is zero
//! where n·l ≤ 0 (a light behind the surface lights nothing). No shadows, no
//! interreflection. The normals and albedo are computed once (24 bytes per
//! texel); each render is then a few multiply-adds per texel, parallel over rows.

use std::fmt;
use std::str::FromStr;

use rayon::prelude::*;

use super::rng::SplitMix64;
use super::{LightDir, SynthError, MAX_SIZE};

/// Factor of the ambient ("well-proportioned environment light") image:
/// ambient_c = AMBIENT_GAIN · albedo_c. The diffuse response to a uniform white
/// environment is proportional to the albedo whatever the normal; the factor 1
/// (rather than k_d) keeps the full 8-bit range for the colour map, and any
/// constant factor is absorbed by f in the ambient-mode fit. Like the paper's
/// Eq. 4 the colour map carries no specular term.
pub const AMBIENT_GAIN: f32 = 1.0;

/// Albedo of the flat base under the `slippery` dome: a neutral grey table, so
/// a base texel's value can be computed by hand.
pub const SLIPPERY_BASE_ALBEDO: [f32; 3] = [0.5, 0.5, 0.5];

/// Footprint radius of the `slippery` dome (scene units; the inscribed disc is 1).
const DOME_RADIUS: f64 = 0.8;
/// Slope of the dome at its rim (degrees): a spherical cap, not a hemisphere,
/// so the rim stays inside the range a biquadratic can follow.
const DOME_RIM_SLOPE_DEG: f64 = 60.0;

/// Cell size of the `bumps` grid (scene units): 8 cells across the short side.
const BUMP_CELL: f64 = 0.25;
/// Bump footprint radius range, as fractions of the cell.
const BUMP_RADIUS: (f64, f64) = (0.30, 0.38);
/// Largest offset of a bump centre from its cell centre, per axis, as a fraction
/// of the cell. With the radius this keeps every bump inside its own cell
/// (0.08 + 0.38 < 0.5), so bumps never overlap and the slope bound is exact.
const BUMP_JITTER: f64 = 0.08;
/// Range of the steepest slope of a bump (degrees).
const BUMP_SLOPE_DEG: (f64, f64) = (20.0, 45.0);
/// Fraction of cells holding a dent (negative height) rather than a bump.
const BUMP_DENT_FRACTION: f64 = 0.2;
/// max over r of |d/dr (1 − r²/R²)³| · R, reached at r = R/√5: 96 / (25 √5).
const BUMP_PROFILE_MAX_SLOPE: f64 = 1.717_295_567_588_399;

/// Radius of the undulating disc of `lambert`; the corners outside are flat.
const LAMBERT_RADIUS: f64 = 0.85;
/// Slope amplitude (degrees) of each of the two `lambert` waves.
const LAMBERT_WAVE_SLOPE_DEG: f64 = 12.0;

/// Which synthetic scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Scene {
    /// The paper's specular object: a smooth spherical-cap dome (footprint
    /// radius 0.8, rim slope 60°) with a smooth colour texture over a flat grey
    /// base; Phong k_a/k_d/k_s = 0/0.4/0.6, n = 12.
    Slippery,
    /// The paper's bump object: a grid of seeded, non-overlapping bumps and
    /// dents (profile (1 − r²/R²)³, steepest slopes 20°–45°) under a checker
    /// colour texture; Phong k_d = 0.8, k_s = 0.2, n = 12.
    Bumps,
    /// Purely diffuse: albedo · max(0, n·l) over a gentle undulation (slopes
    /// up to about 20°) of a disc of radius 0.85, flat corners, smooth colour.
    Lambert,
}

impl Scene {
    /// The scene's name as [`FromStr`] takes it.
    pub fn name(self) -> &'static str {
        match self {
            Scene::Slippery => "slippery",
            Scene::Bumps => "bumps",
            Scene::Lambert => "lambert",
        }
    }

    /// The scene's material.
    pub fn material(self) -> Material {
        match self {
            Scene::Slippery => Material {
                kd: 0.4,
                ks: 0.6,
                shininess: 12,
            },
            Scene::Bumps => Material {
                kd: 0.8,
                ks: 0.2,
                shininess: 12,
            },
            Scene::Lambert => Material {
                kd: 1.0,
                ks: 0.0,
                shininess: 1,
            },
        }
    }
}

impl fmt::Display for Scene {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Scene {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "slippery" => Ok(Scene::Slippery),
            "bumps" => Ok(Scene::Bumps),
            "lambert" => Ok(Scene::Lambert),
            _ => Err(SynthError::UnknownScene(s.to_string())),
        }
    }
}

/// Phong coefficients of a scene (k_a = 0, white light of intensity 1, white
/// specular colour).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Diffuse coefficient (multiplies the albedo).
    pub kd: f32,
    /// Specular coefficient.
    pub ks: f32,
    /// Phong exponent n.
    pub shininess: i32,
}

/// A plane wave sin(kx·s + ky·t + phase).
#[derive(Clone, Copy, Debug)]
struct Wave {
    kx: f64,
    ky: f64,
    phase: f64,
}

impl Wave {
    /// A wave of angular frequency in [k_lo, k_hi), random direction and phase.
    fn random(rng: &mut SplitMix64, k_lo: f64, k_hi: f64) -> Wave {
        let k = rng.range(k_lo, k_hi);
        let dir = rng.range(0.0, std::f64::consts::TAU);
        Wave {
            kx: k * dir.cos(),
            ky: k * dir.sin(),
            phase: rng.range(0.0, std::f64::consts::TAU),
        }
    }
    fn arg(&self, s: f64, t: f64) -> f64 {
        self.kx * s + self.ky * t + self.phase
    }
}

/// A smooth colour texture: per channel 0.6 + 0.2·sin(w₁) + 0.2·sin(w₂), so
/// every albedo lies in [0.2, 1].
#[derive(Clone, Debug)]
struct SmoothColour {
    waves: [[Wave; 2]; 3],
}

impl SmoothColour {
    fn random(rng: &mut SplitMix64, k_lo: f64, k_hi: f64) -> Self {
        let mut wave = || [Wave::random(rng, k_lo, k_hi), Wave::random(rng, k_lo, k_hi)];
        SmoothColour {
            waves: [wave(), wave(), wave()],
        }
    }
    fn at(&self, s: f64, t: f64) -> [f64; 3] {
        self.waves
            .map(|w| 0.6 + 0.2 * w[0].arg(s, t).sin() + 0.2 * w[1].arg(s, t).sin())
    }
}

/// The seeded parameters of a scene; `texel` evaluates normal and albedo.
enum Params {
    Slippery {
        colour: SmoothColour,
    },
    Bumps {
        seed: u64,
        light: [f64; 3],
        dark: [f64; 3],
    },
    Lambert {
        waves: [(Wave, f64); 2],
        colour: SmoothColour,
    },
}

impl Params {
    fn new(scene: Scene, seed: u64) -> Params {
        let mut rng = SplitMix64::keyed(seed, &[scene as u64]);
        match scene {
            // Two to five periods across the dome.
            Scene::Slippery => Params::Slippery {
                colour: SmoothColour::random(&mut rng, 3.0, 8.0),
            },
            Scene::Bumps => {
                let light = [0; 3].map(|_| rng.range(0.55, 0.95));
                let dark = [0; 3].map(|_| rng.range(0.25, 0.6));
                Params::Bumps { seed, light, dark }
            }
            Scene::Lambert => {
                let amplitude_slope = LAMBERT_WAVE_SLOPE_DEG.to_radians().tan();
                let mut wave = || {
                    let w = Wave::random(&mut rng, 4.0, 8.0);
                    let k = (w.kx * w.kx + w.ky * w.ky).sqrt();
                    (w, amplitude_slope / k)
                };
                let waves = [wave(), wave()];
                Params::Lambert {
                    waves,
                    colour: SmoothColour::random(&mut rng, 4.0, 12.0),
                }
            }
        }
    }

    /// (∂z/∂s, ∂z/∂t) and albedo at scene point (s, t).
    fn texel(&self, s: f64, t: f64) -> ([f64; 2], [f64; 3]) {
        match self {
            Params::Slippery { colour } => {
                let r2 = s * s + t * t;
                if r2 >= DOME_RADIUS * DOME_RADIUS {
                    let base = SLIPPERY_BASE_ALBEDO.map(f64::from);
                    return ([0.0, 0.0], base);
                }
                // Sphere of radius ρ centred below the base so that it meets the
                // base at r = DOME_RADIUS with slope DOME_RIM_SLOPE_DEG.
                let rho = DOME_RADIUS / DOME_RIM_SLOPE_DEG.to_radians().sin();
                let zc = (rho * rho - r2).sqrt();
                ([-s / zc, -t / zc], colour.at(s, t))
            }
            Params::Bumps { seed, light, dark } => {
                let gradient = bump_gradient(*seed, s, t);
                // Checker squares of one cell, shifted by half a cell so their
                // edges cross the bumps rather than follow them.
                let p = ((s + BUMP_CELL / 2.0) / BUMP_CELL).floor() as i64;
                let q = ((t + BUMP_CELL / 2.0) / BUMP_CELL).floor() as i64;
                let base = if (p + q).rem_euclid(2) == 0 { light } else { dark };
                let shade = SplitMix64::keyed(*seed, &[p as u64, q as u64, 0xC0]).range(0.8, 1.0);
                (gradient, base.map(|v| v * shade))
            }
            Params::Lambert { waves, colour } => {
                let r2 = s * s + t * t;
                let r1 = LAMBERT_RADIUS * LAMBERT_RADIUS;
                if r2 >= r1 {
                    return ([0.0, 0.0], colour.at(s, t));
                }
                // z = w·g with window w = (1 − r²/r₁²)², g a sum of two waves.
                let u = 1.0 - r2 / r1;
                let w = u * u;
                let (dw_ds, dw_dt) = (-4.0 * u * s / r1, -4.0 * u * t / r1);
                let (mut g, mut dg_ds, mut dg_dt) = (0.0, 0.0, 0.0);
                for (wave, amplitude) in waves {
                    let a = wave.arg(s, t);
                    g += amplitude * a.sin();
                    dg_ds += amplitude * a.cos() * wave.kx;
                    dg_dt += amplitude * a.cos() * wave.ky;
                }
                ([w * dg_ds + g * dw_ds, w * dg_dt + g * dw_dt], colour.at(s, t))
            }
        }
    }
}

/// Gradient of the bump field: the texel's own cell holds at most one bump.
fn bump_gradient(seed: u64, s: f64, t: f64) -> [f64; 2] {
    let i = (s / BUMP_CELL).floor() as i64;
    let j = (t / BUMP_CELL).floor() as i64;
    let mut rng = SplitMix64::keyed(seed, &[i as u64, j as u64, 0xB0]);
    let cx = (i as f64 + 0.5 + rng.range(-BUMP_JITTER, BUMP_JITTER)) * BUMP_CELL;
    let cy = (j as f64 + 0.5 + rng.range(-BUMP_JITTER, BUMP_JITTER)) * BUMP_CELL;
    let radius = rng.range(BUMP_RADIUS.0, BUMP_RADIUS.1) * BUMP_CELL;
    let slope = rng.range(BUMP_SLOPE_DEG.0, BUMP_SLOPE_DEG.1).to_radians().tan();
    let sign = if rng.unit() < BUMP_DENT_FRACTION {
        -1.0
    } else {
        1.0
    };
    let height = sign * radius * slope / BUMP_PROFILE_MAX_SLOPE;
    let (ds, dt) = (s - cx, t - cy);
    let u = 1.0 - (ds * ds + dt * dt) / (radius * radius);
    if u <= 0.0 {
        return [0.0, 0.0];
    }
    // z = height · u³, ∂z/∂s = height · 3u² · (−2 ds / R²).
    let k = -6.0 * height * u * u / (radius * radius);
    [k * ds, k * dt]
}

/// A scene evaluated on a texel grid: normals and albedo per texel, ready to
/// render under any light.
#[derive(Clone, Debug)]
pub struct SceneData {
    pub width: u32,
    pub height: u32,
    scene: Scene,
    material: Material,
    /// Unit normals in the light frame (x right, y up, z toward the camera).
    normals: Vec<[f32; 3]>,
    /// Albedo in [0.2, 1] per channel.
    albedo: Vec<[f32; 3]>,
}

impl SceneData {
    /// Evaluates `scene` on a `width`×`height` grid for `seed`.
    ///
    /// # Panics
    /// If a side is 0 or above [`MAX_SIZE`]; [`SceneData::try_new`] reports it instead.
    pub fn new(scene: Scene, width: u32, height: u32, seed: u64) -> SceneData {
        match SceneData::try_new(scene, width, height, seed) {
            Ok(data) => data,
            Err(e) => panic!("SceneData::new: {e}"),
        }
    }

    /// Evaluates `scene` on a `width`×`height` grid for `seed`; sides must be
    /// 1..=[`MAX_SIZE`].
    pub fn try_new(scene: Scene, width: u32, height: u32, seed: u64) -> Result<SceneData, SynthError> {
        if width == 0 || height == 0 || width > MAX_SIZE || height > MAX_SIZE {
            return Err(SynthError::BadSize { width, height });
        }
        let params = Params::new(scene, seed);
        let (w, h) = (width as usize, height as usize);
        let half_side = f64::from(width.min(height)) / 2.0;
        let mut normals = vec![[0f32; 3]; w * h];
        let mut albedo = vec![[0f32; 3]; w * h];
        normals
            .par_chunks_mut(w)
            .zip(albedo.par_chunks_mut(w))
            .enumerate()
            .for_each(|(row, (normal_row, albedo_row))| {
                let t = (f64::from(height) / 2.0 - (row as f64 + 0.5)) / half_side;
                for x in 0..w {
                    let s = (x as f64 + 0.5 - f64::from(width) / 2.0) / half_side;
                    let (gradient, colour) = params.texel(s, t);
                    let n = [-gradient[0], -gradient[1], 1.0];
                    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                    normal_row[x] = n.map(|v| (v / len) as f32);
                    albedo_row[x] = colour.map(|v| v as f32);
                }
            });
        Ok(SceneData {
            width,
            height,
            scene,
            material: scene.material(),
            normals,
            albedo,
        })
    }

    /// Which scene this is.
    pub fn scene(&self) -> Scene {
        self.scene
    }

    /// The scene's material.
    pub fn material(&self) -> Material {
        self.material
    }

    /// Unit normal at texel (x, y) (y = row, 0 at the top), in the light frame.
    pub fn normal(&self, x: u32, y: u32) -> [f32; 3] {
        self.normals[self.index(x, y)]
    }

    /// Albedo at texel (x, y).
    pub fn albedo(&self, x: u32, y: u32) -> [f32; 3] {
        self.albedo[self.index(x, y)]
    }

    fn index(&self, x: u32, y: u32) -> usize {
        assert!(
            x < self.width && y < self.height,
            "texel ({x}, {y}) is outside the scene"
        );
        y as usize * self.width as usize + x as usize
    }

    /// The RGB value at texel (x, y) under `light` (see the module doc).
    pub fn render_texel(&self, x: u32, y: u32, light: &LightDir) -> [f32; 3] {
        let i = self.index(x, y);
        Shader::new(self.material, light).shade(&self.normals[i], &self.albedo[i])
    }

    /// The image under `light`: RGB interleaved, row 0 at the top, unclamped
    /// (values are ≥ 0 and, for these materials, ≤ 1 up to rounding).
    pub fn render(&self, light: &LightDir) -> Vec<f32> {
        let mut out = vec![0f32; self.normals.len() * 3];
        self.render_into(light, &mut out);
        out
    }

    /// [`SceneData::render`] into a caller's buffer of width·height·3 values.
    ///
    /// # Panics
    /// If `out` has another length.
    pub fn render_into(&self, light: &LightDir, out: &mut [f32]) {
        assert_eq!(
            out.len(),
            self.normals.len() * 3,
            "render buffer has the wrong length"
        );
        let shader = Shader::new(self.material, light);
        let w = self.width as usize;
        out.par_chunks_mut(w * 3).enumerate().for_each(|(row, out_row)| {
            let normals = &self.normals[row * w..(row + 1) * w];
            let albedo = &self.albedo[row * w..(row + 1) * w];
            for (x, (n, a)) in normals.iter().zip(albedo).enumerate() {
                out_row[3 * x..3 * x + 3].copy_from_slice(&shader.shade(n, a));
            }
        });
    }

    /// The ambient ("well-proportioned environment light") image:
    /// [`AMBIENT_GAIN`] · albedo, RGB interleaved, row 0 at the top.
    pub fn render_ambient(&self) -> Vec<f32> {
        self.albedo
            .iter()
            .flat_map(|a| a.map(|v| AMBIENT_GAIN * v))
            .collect()
    }
}

/// One light's constants for the per-texel Phong evaluation.
struct Shader {
    material: Material,
    light: [f32; 3],
    half: [f32; 3],
}

impl Shader {
    fn new(material: Material, light: &LightDir) -> Shader {
        // h = normalize(l + v), v = (0, 0, 1); l is a unit vector with z > −1 for
        // any light that can light anything, and l = −v lights nothing anyway.
        let (hx, hy, hz) = (light.x, light.y, light.z + 1.0);
        let len = (hx * hx + hy * hy + hz * hz).sqrt().max(1e-300);
        Shader {
            material,
            light: [light.x as f32, light.y as f32, light.z as f32],
            half: [(hx / len) as f32, (hy / len) as f32, (hz / len) as f32],
        }
    }

    #[inline]
    fn shade(&self, n: &[f32; 3], albedo: &[f32; 3]) -> [f32; 3] {
        let l = &self.light;
        let n_dot_l = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
        if n_dot_l <= 0.0 {
            return [0.0; 3];
        }
        let diffuse = self.material.kd * n_dot_l;
        let specular = if self.material.ks > 0.0 {
            let h = &self.half;
            let n_dot_h = (n[0] * h[0] + n[1] * h[1] + n[2] * h[2]).max(0.0);
            self.material.ks * n_dot_h.powi(self.material.shininess)
        } else {
            0.0
        };
        albedo.map(|a| a * diffuse + specular)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn light(x: f64, y: f64, z: f64) -> LightDir {
        LightDir::new(x, y, z).unwrap()
    }

    #[test]
    fn bad_sizes_are_errors() {
        for (w, h) in [(0, 8), (8, 0), (MAX_SIZE + 1, 8)] {
            assert!(matches!(
                SceneData::try_new(Scene::Lambert, w, h, 0),
                Err(SynthError::BadSize { .. })
            ));
        }
    }

    #[test]
    fn normals_are_unit_and_albedo_in_range() {
        for scene in [Scene::Slippery, Scene::Bumps, Scene::Lambert] {
            let data = SceneData::new(scene, 48, 40, 5);
            for y in 0..40 {
                for x in 0..48 {
                    let n = data.normal(x, y);
                    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                    assert!((len - 1.0).abs() < 1e-6 && n[2] > 0.0);
                    assert!(data.albedo(x, y).iter().all(|a| (0.2..=1.0).contains(a)));
                }
            }
        }
    }

    #[test]
    fn dome_normals_follow_the_light_frame() {
        // Right of the centre the dome faces +x; ABOVE the centre (smaller
        // row) it faces +y, because y runs up the image.
        let data = SceneData::new(Scene::Slippery, 64, 64, 1);
        let right = data.normal(44, 32);
        let up = data.normal(32, 12);
        assert!(right[0] > 0.3 && right[1].abs() < 0.05);
        assert!(up[1] > 0.3 && up[0].abs() < 0.05);
        // So a light from up the image lights the top of the dome more.
        let from_top = light(0.0, 0.7, 0.7);
        assert!(data.render_texel(32, 12, &from_top)[0] > data.render_texel(32, 52, &from_top)[0]);
    }

    #[test]
    fn dome_normal_is_the_sphere_normal() {
        // At scene point (s, t) inside the cap the normal is (s, t, √(ρ² − r²))/ρ.
        let data = SceneData::new(Scene::Slippery, 100, 100, 1);
        let (x, y) = (70u32, 40u32);
        let s = (x as f64 + 0.5 - 50.0) / 50.0;
        let t = (50.0 - (y as f64 + 0.5)) / 50.0;
        let rho = 0.8 / 60f64.to_radians().sin();
        let expected = [s / rho, t / rho, (rho * rho - s * s - t * t).sqrt() / rho];
        let n = data.normal(x, y);
        for c in 0..3 {
            assert!((f64::from(n[c]) - expected[c]).abs() < 1e-6, "{n:?} {expected:?}");
        }
    }

    #[test]
    fn bump_slopes_stay_within_45_degrees_and_reach_steep() {
        let data = SceneData::new(Scene::Bumps, 200, 200, 3);
        let mut steepest = 0f64;
        for y in 0..200 {
            for x in 0..200 {
                let nz = f64::from(data.normal(x, y)[2]);
                steepest = steepest.max(nz.acos().to_degrees());
            }
        }
        assert!(steepest <= 45.0 + 1e-3 && steepest > 35.0, "{steepest}");
    }

    #[test]
    fn lambert_is_gentle_with_flat_corners() {
        let data = SceneData::new(Scene::Lambert, 128, 128, 6);
        let mut steepest = 0f64;
        for y in 0..128 {
            for x in 0..128 {
                let nz = f64::from(data.normal(x, y)[2]);
                steepest = steepest.max(nz.acos().to_degrees());
            }
        }
        assert!(steepest > 10.0 && steepest < 30.0, "{steepest}");
        assert_eq!(data.normal(127, 0)[2], 1.0);
    }

    #[test]
    fn render_matches_render_texel_and_is_non_negative() {
        let data = SceneData::new(Scene::Bumps, 33, 17, 2);
        let l = light(-0.3, 0.4, 0.8);
        let image = data.render(&l);
        assert_eq!(image.len(), 33 * 17 * 3);
        for y in 0..17 {
            for x in 0..33 {
                let i = 3 * (y as usize * 33 + x as usize);
                assert_eq!(&image[i..i + 3], &data.render_texel(x, y, &l));
            }
        }
        assert!(image.iter().all(|v| *v >= 0.0 && *v <= 1.0 + 1e-6));
    }

    #[test]
    fn ambient_is_the_albedo() {
        let data = SceneData::new(Scene::Lambert, 9, 7, 4);
        let ambient = data.render_ambient();
        assert_eq!(&ambient[3 * (2 * 9 + 5)..3 * (2 * 9 + 5) + 3], &data.albedo(5, 2));
    }

    #[test]
    fn scene_names_parse() {
        for scene in [Scene::Slippery, Scene::Bumps, Scene::Lambert] {
            assert_eq!(scene.name().parse::<Scene>().unwrap(), scene);
        }
        assert!(matches!(
            "teapot".parse::<Scene>(),
            Err(SynthError::UnknownScene(_))
        ));
    }
}
