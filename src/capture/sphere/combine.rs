//! One direction per photo from the directions its spheres give: their mean
//! when they agree, else the near light where their rays meet.

use super::*;

/// Combines per-sphere directions of one photo (`hits`: circle, highlight
/// position, direction) into one direction for the image centre.
pub fn combine(
    hits: &[(Circle, [f64; 2], [f64; 3])],
    camera: Camera,
    width: u32,
    height: u32,
) -> ([f64; 3], Combination) {
    let mean = || {
        normalise(
            hits.iter()
                .fold([0.0; 3], |s, h| [s[0] + h.2[0], s[1] + h.2[1], s[2] + h.2[2]]),
        )
    };
    match hits {
        [] => ([0.0, 0.0, 1.0], Combination::Single),
        [one] => (one.2, Combination::Single),
        _ => {
            let spread = hits
                .iter()
                .flat_map(|a| hits.iter().map(move |b| angle_deg(a.2, b.2)))
                .fold(0.0, f64::max);
            if spread < FAR_LIGHT_DEG {
                return (mean(), Combination::Mean);
            }
            if camera != Camera::Orthographic {
                return (mean(), Combination::MeanOfDisagreeing);
            }
            // Rays from the highlight points (on the spheres, spheres centred on
            // the plane z = 0, pixel units, y up) along the reflected directions.
            let rays: Vec<([f64; 3], [f64; 3])> = hits
                .iter()
                .map(|(c, h, d)| {
                    let (nx, ny) = ((h[0] - c.x) / c.r, -(h[1] - c.y) / c.r);
                    let nz = (1.0 - nx * nx - ny * ny).max(0.0).sqrt();
                    ([c.x + c.r * nx, -c.y + c.r * ny, c.r * nz], *d)
                })
                .collect();
            match nearest_point(&rays) {
                Some(p) => {
                    let centre = [f64::from(width) / 2.0, -f64::from(height) / 2.0, 0.0];
                    (
                        normalise([p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]]),
                        Combination::NearLight,
                    )
                }
                None => (mean(), Combination::MeanOfDisagreeing),
            }
        }
    }
}

/// The point minimising the summed squared distance to the rays (origin,
/// unit direction), if it lies in front of every ray and above the plane.
pub(super) fn nearest_point(rays: &[([f64; 3], [f64; 3])]) -> Option<[f64; 3]> {
    // Σ (I − d dᵀ) p = Σ (I − d dᵀ) o.
    let mut a = [[0f64; 3]; 3];
    let mut b = [0f64; 3];
    for (o, d) in rays {
        for i in 0..3 {
            for j in 0..3 {
                let m = if i == j { 1.0 } else { 0.0 } - d[i] * d[j];
                a[i][j] += m;
                b[i] += m * o[j];
            }
        }
    }
    let p = solve3(a, b)?;
    let in_front = rays
        .iter()
        .all(|(o, d)| dot([p[0] - o[0], p[1] - o[1], p[2] - o[2]], *d) > 0.0);
    (in_front && p[2] > 0.0).then_some(p)
}

/// Solves a 3×3 system by Cramer's rule; None when (nearly) singular.
pub(super) fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let scale = a.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max).powi(3);
    if d.abs() <= 1e-9 * scale.max(1e-300) {
        return None;
    }
    let mut out = [0f64; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut m = a;
        for i in 0..3 {
            m[i][k] = b[i];
        }
        *o = det(m) / d;
    }
    Some(out)
}
