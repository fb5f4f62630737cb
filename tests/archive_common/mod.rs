//! Synthetic maps shared by the archive tests: a random-bump height field
//! whose normals give PTM-like Lambertian coefficients, under a colour field.
#![allow(dead_code, clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use relume::model::{Bits, FloatMaps, LightDir, QuantMaps, QuantParams};

/// Lambertian shading n·l with √(1 − r²) ≈ 1 − r²/2: the biquadratic a PTM
/// fit of a matte surface approximates.
fn lambert_coefs(n: [f64; 3], albedo: f64) -> [f32; 6] {
    let [nx, ny, nz] = n;
    [-nz / 2.0, -nz / 2.0, 0.0, nx, ny, nz].map(|v| (v * albedo) as f32)
}

/// w × h maps of random Gaussian bumps (radius 1.5..6 texels). Colour is a
/// smooth field plus, with `painted_bumps`, a tint on each bump, so colour
/// and shading vary together (where a naive mip filter goes wrong).
pub fn bump_maps(w: u32, h: u32, seed: u64, painted_bumps: bool) -> FloatMaps {
    bump_maps_tinted(w, h, seed, if painted_bumps { 0.05 } else { 0.0 })
}

/// As [`bump_maps`], each bump's tint up to ±`tint` per channel.
pub fn bump_maps_tinted(w: u32, h: u32, seed: u64, tint_amp: f64) -> FloatMaps {
    let painted_bumps = tint_amp > 0.0;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let n_bumps = (w as usize * h as usize / 24).max(1);
    struct Bump {
        x: f64,
        y: f64,
        r: f64,
        a: f64,
        tint: [f64; 3],
    }
    let bumps: Vec<Bump> = (0..n_bumps)
        .map(|_| Bump {
            x: rng.gen_range(0.0..w as f64),
            y: rng.gen_range(0.0..h as f64),
            r: rng.gen_range(1.5..6.0),
            a: rng.gen_range(-1.5..1.5),
            tint: std::array::from_fn(|_| rng.gen_range(-1.0..1.0) * tint_amp),
        })
        .collect();
    let mut m = FloatMaps::zeros(w, h);
    let phase: [f64; 3] = [
        rng.gen_range(0.0..6.3),
        rng.gen_range(0.0..6.3),
        rng.gen_range(0.0..6.3),
    ];
    for y in 0..h as usize {
        for x in 0..w as usize {
            let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
            // gradient of the height along +x and along +row; y up the image is −row
            let (mut gx, mut grow) = (0.0, 0.0);
            let mut tint = [0.0; 3];
            for b in &bumps {
                let (dx, dy) = (fx - b.x, fy - b.y);
                let d2 = dx * dx + dy * dy;
                if d2 > 9.0 * b.r * b.r {
                    continue;
                }
                let g = b.a * (-d2 / (2.0 * b.r * b.r)).exp();
                gx += -g * dx / (b.r * b.r) * b.r;
                grow += -g * dy / (b.r * b.r) * b.r;
                if painted_bumps {
                    let wgt = (-d2 / (2.0 * b.r * b.r)).exp();
                    for c in 0..3 {
                        tint[c] += b.tint[c] * wgt;
                    }
                }
            }
            let gy_up = -grow;
            let len = (gx * gx + gy_up * gy_up + 1.0).sqrt();
            let n = [-gx / len, -gy_up / len, 1.0 / len];
            let albedo: [f64; 3] = std::array::from_fn(|c| {
                let s = 0.55 + 0.3 * ((fx * 0.006 + fy * 0.004) * (c as f64 + 1.0) + phase[c]).sin();
                (s + tint[c]).clamp(0.05, 1.0)
            });
            let top = albedo.iter().cloned().fold(0.0, f64::max);
            let t = y * w as usize + x;
            for c in 0..3 {
                m.color[t * 3 + c] = (albedo[c] / top) as f32;
            }
            m.coef[t * 6..t * 6 + 6].copy_from_slice(&lambert_coefs(n, top * 0.9));
        }
    }
    m
}

/// Random quantised maps (every code uniformly random): the worst case for compression.
pub fn random_quant(w: u32, h: u32, bits: Bits, seed: u64) -> QuantMaps {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let top = bits.max_code();
    let n = w as usize * h as usize;
    let params = QuantParams::fit(
        [[-1.0f32, -0.5, 0.0, 0.5, 1.0, 2.0, 1.0, 0.5, 0.25, -0.5, 0.0, 0.0].as_slice()],
        bits,
    );
    QuantMaps {
        width: w,
        height: h,
        params,
        color: (0..n * 3).map(|_| rng.gen_range(0..=top) as u16).collect(),
        coef: (0..n * 6).map(|_| rng.gen_range(0..=top) as u16).collect(),
    }
}

/// Lights held out from any training set: a jittered dome from 25° to 80°.
pub fn held_out_lights(n: usize, seed: u64) -> Vec<LightDir> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            LightDir::from_azimuth_elevation(rng.gen_range(0.0..360.0), rng.gen_range(25.0..80.0)).unwrap()
        })
        .collect()
}
