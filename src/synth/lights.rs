//! Light sets for synthetic captures: the paper's icosahedral template, even
//! spreads of any count, seeded held-out lights, and families of awkward sets
//! (single ring, zenith cluster, half plane) for stability studies.
//!
//! All sets are deterministic functions of their arguments and lie strictly
//! above the horizon (z > 0). Frames as docs/CONVENTIONS.md: x right, y up the image, z
//! toward the camera.

use std::f64::consts::PI;
use std::str::FromStr;

use super::rng::SplitMix64;
use super::{LightDir, SynthError, MAX_LIGHTS};

/// Number of lights of [`default_lights`].
pub const DEFAULT_LIGHT_COUNT: usize = 40;

/// Lowest elevation (degrees) of [`spread_lights`] and of the `uniform` and
/// `halfplane` families: grazing lights carry little but shading noise.
pub const SPREAD_MIN_ELEVATION_DEG: f64 = 10.0;

/// Lowest elevation (degrees) of [`held_out_lights`].
pub const HELD_MIN_ELEVATION_DEG: f64 = 15.0;

/// Held-out lights keep at least this angle (degrees) from every light they
/// must avoid, so they are genuinely new directions, not near-copies.
pub const HELD_MIN_SEPARATION_DEG: f64 = 2.0;

/// Elevation (degrees) of the `ring` family.
const RING_ELEVATION_DEG: f64 = 30.0;

/// Largest polar angle (degrees from the zenith) of the `zenith` family.
const ZENITH_CLUSTER_DEG: f64 = 10.0;

/// Largest |azimuth| (degrees from +x) of the `halfplane` family; below 90 so
/// every light has lx > 0 strictly.
const HALFPLANE_MAX_AZIMUTH_DEG: f64 = 85.0;

/// Golden angle (radians): successive Fibonacci-spiral points turn by it.
fn golden_angle() -> f64 {
    PI * (3.0 - 5f64.sqrt())
}

/// A direction from spherical angles (radians): azimuth counter-clockwise from
/// +x toward +y, `z` the height on the unit sphere (z = sin elevation).
fn direction(azimuth: f64, z: f64) -> LightDir {
    let r = (1.0 - z * z).max(0.0).sqrt();
    // Components of a unit vector: never zero length, never non-finite.
    LightDir::new(r * azimuth.cos(), r * azimuth.sin(), z).expect("unit vector")
}

/// The paper's template: "a once subdivided icosahedral template ... 40
/// positions". A 2-frequency subdivision (42 vertices, antipodally symmetric)
/// never has more than 21 vertices above a horizon, so the 40 is met by the
/// 3-frequency subdivision (each edge trisected, each face split into 9; 92
/// vertices) in the standard orientation, vertices of the icosahedron at the
/// cyclic permutations of (0, ±1, ±φ): the z axis then passes through the
/// midpoint of the edge (0, ±1, φ). Exactly 40 vertices lie strictly above the
/// horizon (lowest elevation 11.64°); the 12 on the horizon are dropped.
/// Ordered by decreasing elevation, then increasing azimuth in [−180°, 180°).
pub fn default_lights() -> Vec<LightDir> {
    let phi = (1.0 + 5f64.sqrt()) / 2.0;
    let mut vertices: Vec<[f64; 3]> = Vec::with_capacity(12);
    for a in [-1.0, 1.0] {
        for b in [-phi, phi] {
            vertices.push([0.0, a, b]);
            vertices.push([a, b, 0.0]);
            vertices.push([b, 0.0, a]);
        }
    }
    let dist2 = |p: &[f64; 3], q: &[f64; 3]| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>();
    // The icosahedron's edge length is 2 in these coordinates.
    let is_edge = |i: usize, j: usize| (dist2(&vertices[i], &vertices[j]) - 4.0).abs() < 1e-9;
    let frequency = 3;
    let mut points: Vec<[f64; 3]> = Vec::new();
    for i in 0..12 {
        for j in i + 1..12 {
            for k in j + 1..12 {
                if !(is_edge(i, j) && is_edge(j, k) && is_edge(i, k)) {
                    continue;
                }
                for a in 0..=frequency {
                    for b in 0..=frequency - a {
                        let c = frequency - a - b;
                        let mut p = [0.0; 3];
                        for d in 0..3 {
                            p[d] = a as f64 * vertices[i][d]
                                + b as f64 * vertices[j][d]
                                + c as f64 * vertices[k][d];
                        }
                        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                        let p = p.map(|v| v / n);
                        if !points.iter().any(|q| dist2(&p, q) < 1e-18) {
                            points.push(p);
                        }
                    }
                }
            }
        }
    }
    // Vertices on the horizon have z of exactly 0 up to rounding (~1e-16).
    let mut upper: Vec<[f64; 3]> = points.into_iter().filter(|p| p[2] > 1e-9).collect();
    upper.sort_by(|p, q| {
        let (zp, zq) = ((p[2] * 1e9).round(), (q[2] * 1e9).round());
        zq.total_cmp(&zp)
            .then(p[1].atan2(p[0]).total_cmp(&q[1].atan2(q[0])))
    });
    upper
        .into_iter()
        .map(|p| LightDir::new(p[0], p[1], p[2]).expect("unit vector"))
        .collect()
}

/// `n` lights spread evenly (equal area) over the cap above
/// [`SPREAD_MIN_ELEVATION_DEG`]: a Fibonacci spiral, z_i = 1 − (i + ½)/n·(1 −
/// sin 10°), azimuth_i = i·golden angle. Every light is strictly above 10°.
pub fn spread_lights(n: usize) -> Vec<LightDir> {
    fibonacci_cap(n, SPREAD_MIN_ELEVATION_DEG.to_radians().sin(), 0.0)
}

/// Fibonacci spiral over the cap z ≥ z_min, azimuths turned by `offset`.
fn fibonacci_cap(n: usize, z_min: f64, offset: f64) -> Vec<LightDir> {
    (0..n)
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / n as f64 * (1.0 - z_min);
            direction(offset + i as f64 * golden_angle(), z)
        })
        .collect()
}

/// `n` held-out lights: seeded random directions uniform over the cap above
/// [`HELD_MIN_ELEVATION_DEG`], each at least [`HELD_MIN_SEPARATION_DEG`] from
/// every light of `avoid` and from the held lights drawn before it. If 256
/// draws find no such direction (only for absurdly dense sets) the draw
/// farthest from its nearest neighbour is taken, which is still not a copy.
pub fn held_out_lights(n: usize, seed: u64, avoid: &[LightDir]) -> Vec<LightDir> {
    let z_min = HELD_MIN_ELEVATION_DEG.to_radians().sin();
    let min_cos = HELD_MIN_SEPARATION_DEG.to_radians().cos();
    let mut rng = SplitMix64::keyed(seed, &[0x4845_4C44]); // "HELD"
    let mut held: Vec<LightDir> = Vec::with_capacity(n);
    for _ in 0..n {
        let mut best: Option<(f64, LightDir)> = None;
        for _attempt in 0..256 {
            let z = rng.range(z_min, 1.0);
            let candidate = direction(rng.range(-PI, PI), z);
            // The largest cosine is the nearest neighbour.
            let nearest = avoid
                .iter()
                .chain(held.iter())
                .map(|l| l.x * candidate.x + l.y * candidate.y + l.z * candidate.z)
                .fold(f64::NEG_INFINITY, f64::max);
            if best.is_none_or(|(b, _)| nearest < b) {
                best = Some((nearest, candidate));
            }
            if nearest < min_cos {
                break;
            }
        }
        held.push(best.expect("at least one draw").1);
    }
    held
}

/// Families of light sets for stability studies of the fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightFamily {
    /// Evenly spread over the cap above 10° (Fibonacci spiral, seeded turn).
    Uniform,
    /// One ring at 30° elevation, evenly spaced azimuths (seeded turn): lu² + lv²
    /// is constant, so the basis is rank deficient by construction.
    Ring,
    /// Clustered within 10° of the zenith (Fibonacci spiral, seeded turn): lu, lv
    /// are all small and the quadratic terms are poorly determined.
    Zenith,
    /// Only lights with lx > 0 (azimuths within ±85°, above 10°), so the fit
    /// extrapolates to the other half.
    HalfPlane,
}

impl FromStr for LightFamily {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "uniform" => Ok(LightFamily::Uniform),
            "ring" => Ok(LightFamily::Ring),
            "zenith" => Ok(LightFamily::Zenith),
            "halfplane" | "half-plane" => Ok(LightFamily::HalfPlane),
            _ => Err(SynthError::UnknownFamily(s.to_string())),
        }
    }
}

impl LightFamily {
    /// The family's name as [`FromStr`] takes it.
    pub fn name(self) -> &'static str {
        match self {
            LightFamily::Uniform => "uniform",
            LightFamily::Ring => "ring",
            LightFamily::Zenith => "zenith",
            LightFamily::HalfPlane => "halfplane",
        }
    }

    /// `n` lights of this family (1..=[`MAX_LIGHTS`]); `seed` turns the set
    /// about the z axis (and places the half-plane spiral), nothing else.
    pub fn lights(self, n: usize, seed: u64) -> Result<Vec<LightDir>, SynthError> {
        if n == 0 || n > MAX_LIGHTS {
            return Err(SynthError::BadLightCount {
                what: "family",
                count: n,
                min: 1,
            });
        }
        let turn = SplitMix64::keyed(seed, &[self as u64]).range(-PI, PI);
        let spread_z_min = SPREAD_MIN_ELEVATION_DEG.to_radians().sin();
        Ok(match self {
            LightFamily::Uniform => fibonacci_cap(n, spread_z_min, turn),
            LightFamily::Zenith => fibonacci_cap(n, ZENITH_CLUSTER_DEG.to_radians().cos(), turn),
            LightFamily::Ring => {
                let z = RING_ELEVATION_DEG.to_radians().sin();
                (0..n)
                    .map(|i| direction(turn + 2.0 * PI * i as f64 / n as f64, z))
                    .collect()
            }
            LightFamily::HalfPlane => {
                let max_az = HALFPLANE_MAX_AZIMUTH_DEG.to_radians();
                let golden_fraction = (5f64.sqrt() - 1.0) / 2.0;
                let start = turn / (2.0 * PI) + 0.5; // in [0, 1)
                (0..n)
                    .map(|i| {
                        let z = 1.0 - (i as f64 + 0.5) / n as f64 * (1.0 - spread_z_min);
                        let u = (start + i as f64 * golden_fraction).fract();
                        direction(-max_az + 2.0 * max_az * u, z)
                    })
                    .collect()
            }
        })
    }
}

/// `n` lights of the family called `name` ("uniform", "ring", "zenith",
/// "halfplane"); see [`LightFamily::lights`].
pub fn light_family(name: &str, n: usize, seed: u64) -> Result<Vec<LightDir>, SynthError> {
    name.parse::<LightFamily>()?.lights(n, seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn angle_deg(a: &LightDir, b: &LightDir) -> f64 {
        (a.x * b.x + a.y * b.y + a.z * b.z)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    fn elevation_deg(l: &LightDir) -> f64 {
        l.z.asin().to_degrees()
    }

    #[test]
    fn default_lights_are_forty_distinct_upper_hemisphere_unit_vectors() {
        let lights = default_lights();
        assert_eq!(lights.len(), DEFAULT_LIGHT_COUNT);
        for (i, a) in lights.iter().enumerate() {
            assert!((a.x * a.x + a.y * a.y + a.z * a.z - 1.0).abs() < 1e-12);
            assert!(elevation_deg(a) > 11.6 && elevation_deg(a) < 90.0);
            for b in &lights[i + 1..] {
                // Nearest neighbours on the 3-frequency sphere are 20.08° to 23.8° apart.
                assert!(angle_deg(a, b) > 20.0, "{a:?} {b:?}");
            }
        }
        // The standard orientation is mirror symmetric in x and in y, so the set is.
        for a in &lights {
            for mirrored in [(-a.x, a.y), (a.x, -a.y)] {
                assert!(lights
                    .iter()
                    .any(|b| (b.x - mirrored.0).abs() < 1e-9 && (b.y - mirrored.1).abs() < 1e-9));
            }
        }
        // Lowest elevation: asin of the horizon-adjacent vertices, 11.64°.
        let lowest = lights.iter().map(elevation_deg).fold(90.0, f64::min);
        assert!((lowest - 11.64).abs() < 0.01, "{lowest}");
    }

    #[test]
    fn spread_lights_stay_above_ten_degrees_and_cover_the_cap() {
        for n in [1, 6, 40, 100] {
            let lights = spread_lights(n);
            assert_eq!(lights.len(), n);
            assert!(lights.iter().all(|l| elevation_deg(l) > SPREAD_MIN_ELEVATION_DEG));
        }
        let lights = spread_lights(100);
        // Equal-area spread: every direction of the cap is near some light.
        let probe = held_out_lights(200, 3, &[]);
        for p in &probe {
            let nearest = lights.iter().map(|l| angle_deg(l, p)).fold(180.0, f64::min);
            assert!(nearest < 15.0, "{p:?} is {nearest}° from the nearest light");
        }
    }

    #[test]
    fn held_lights_avoid_the_training_set_and_are_seeded() {
        let train = default_lights();
        let held = held_out_lights(30, 9, &train);
        assert_eq!(held.len(), 30);
        for h in &held {
            assert!(elevation_deg(h) >= HELD_MIN_ELEVATION_DEG);
            for t in &train {
                assert!(angle_deg(h, t) >= HELD_MIN_SEPARATION_DEG);
            }
        }
        assert_eq!(held, held_out_lights(30, 9, &train));
        assert_ne!(held, held_out_lights(30, 10, &train));
    }

    #[test]
    fn families_have_their_shapes() {
        let ring = light_family("ring", 12, 1).unwrap();
        assert!(ring
            .iter()
            .all(|l| (elevation_deg(l) - RING_ELEVATION_DEG).abs() < 1e-9));
        let zenith = light_family("zenith", 15, 1).unwrap();
        assert!(zenith
            .iter()
            .all(|l| 90.0 - elevation_deg(l) <= ZENITH_CLUSTER_DEG));
        let half = light_family("halfplane", 50, 2).unwrap();
        assert!(half.iter().all(|l| l.x > 0.0 && l.z > 0.0));
        let uniform = light_family("uniform", 33, 4).unwrap();
        assert_eq!(uniform.len(), 33);
        assert!(uniform
            .iter()
            .all(|l| elevation_deg(l) > SPREAD_MIN_ELEVATION_DEG));
        assert_eq!(uniform, light_family("uniform", 33, 4).unwrap());
        assert!(matches!(
            light_family("spiral", 3, 0),
            Err(SynthError::UnknownFamily(_))
        ));
        assert!(matches!(
            light_family("ring", 0, 0),
            Err(SynthError::BadLightCount { count: 0, .. })
        ));
        assert!(matches!(
            light_family("ring", MAX_LIGHTS + 1, 0),
            Err(SynthError::BadLightCount { .. })
        ));
    }
}
