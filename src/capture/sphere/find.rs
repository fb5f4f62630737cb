//! Finding the spheres automatically: dark, round regions of the mean photo,
//! refined to sub-pixel circles.

use super::combine::solve3;
use super::*;

/// Finds spheres in the mean of the photos (see the module doc): connected
/// regions darker than a third of the mean photo's median, not touching the
/// border, round (filling 85–110 % of the disc of their bounding box, box
/// sides within 10 %) and at least [`MIN_RADIUS`]; each refined to sub-pixel
/// by fitting a circle to the edge crossings along 180 rays. Whether a region
/// is glossy (shows highlights) is for the caller to check. Returns them
/// ordered left to right.
pub fn find_spheres(mean: &Luma) -> Vec<Circle> {
    let (w, h) = (mean.width as usize, mean.height as usize);
    if w < 3 || h < 3 {
        return vec![];
    }
    // Thresholds part of the way from the darkest percent (inside a sphere
    // that covers more than 1 % of the frame) to the median (the scene): the
    // lowest separates a sphere from dark surroundings, the higher ones keep
    // a sphere whose mean is lifted (by shadows or highlights) whole.
    let mut all = mean.data.clone();
    let mid = median(&mut all);
    let percent = all.len() / 100;
    let darkest = *all.select_nth_unstable_by(percent, f32::total_cmp).1;
    let mut found: Vec<Circle> = Vec::new();
    for fraction in THRESHOLD_FRACTIONS {
        let threshold = darkest + (mid - darkest) * fraction;
        for c in dark_round_regions(mean, threshold) {
            let seen = found
                .iter()
                .any(|f| ((f.x - c.x).powi(2) + (f.y - c.y).powi(2)).sqrt() < f.r.max(c.r));
            if !seen {
                found.push(c);
            }
        }
    }
    found.sort_by(|a, b| a.x.total_cmp(&b.x));
    found
}

/// Where between the darkest percent and the median [`find_spheres`] cuts.
pub(super) const THRESHOLD_FRACTIONS: [f32; 3] = [0.15, 0.25, 0.4];

/// The round regions darker than `threshold` (see [`find_spheres`]).
pub(super) fn dark_round_regions(mean: &Luma, threshold: f32) -> Vec<Circle> {
    let (w, h) = (mean.width as usize, mean.height as usize);
    let dark: Vec<bool> = mean.data.iter().map(|&v| v < threshold).collect();
    let mut label = vec![u32::MAX; w * h];
    let mut found = Vec::new();
    for start in 0..w * h {
        if !dark[start] || label[start] != u32::MAX {
            continue;
        }
        // 4-connected component; its bounding box and pixel count.
        let id = start as u32; // unique: each component starts at its own pixel
        let mut stack = vec![start];
        label[start] = id;
        let (mut minx, mut maxx, mut miny, mut maxy) = (w, 0, h, 0);
        let mut count = 0usize;
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            count += 1;
            (minx, maxx, miny, maxy) = (minx.min(x), maxx.max(x), miny.min(y), maxy.max(y));
            let mut push = |j: usize| {
                if dark[j] && label[j] == u32::MAX {
                    label[j] = id;
                    stack.push(j);
                }
            };
            if x > 0 {
                push(i - 1);
            }
            if x + 1 < w {
                push(i + 1);
            }
            if y > 0 {
                push(i - w);
            }
            if y + 1 < h {
                push(i + w);
            }
        }
        let touches_border = minx == 0 || miny == 0 || maxx == w - 1 || maxy == h - 1;
        let (bw, bh) = ((maxx - minx + 1) as f64, (maxy - miny + 1) as f64);
        let r = (bw + bh) / 4.0;
        if touches_border || r < MIN_RADIUS || (bw - bh).abs() > 0.1 * bw.max(bh) {
            continue;
        }
        // Fill of the box's inscribed disc, counting holes (highlight trails
        // brighten the mean inside the sphere) as filled.
        let (cx, cy) = ((minx + maxx + 1) as f64 / 2.0, (miny + maxy + 1) as f64 / 2.0);
        let mut in_disc = 0usize;
        let mut dark_in_disc = 0usize;
        for y in miny..=maxy {
            for x in minx..=maxx {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    in_disc += 1;
                    dark_in_disc += usize::from(label[y * w + x] == id);
                }
            }
        }
        let fill = count as f64 / (std::f64::consts::PI * r * r);
        if !(0.85..=1.1).contains(&fill) || (dark_in_disc as f64) < 0.85 * in_disc as f64 {
            continue;
        }
        if let Some(c) = refine_circle(mean, &Circle { x: cx, y: cy, r }) {
            found.push(c);
        }
    }
    found
}

/// Sub-pixel circle: along 180 rays from the rough centre, where the mean
/// crosses halfway between the sphere's body and the ring around it; a least-
/// squares circle through the crossings, refitted once without outliers.
pub(super) fn refine_circle(mean: &Luma, rough: &Circle) -> Option<Circle> {
    let ring = |from: f64, to: f64| -> f32 {
        let mut v = Vec::new();
        for k in 0..360 {
            let a = f64::from(k).to_radians();
            for s in 0..8 {
                let d = rough.r * (from + (to - from) * f64::from(s) / 7.0);
                v.push(mean.sample(rough.x + d * a.cos(), rough.y + d * a.sin()));
            }
        }
        median(&mut v)
    };
    let inside = ring(0.0, 0.8);
    if ring(1.2, 1.4) <= inside {
        return None;
    }
    // Two rounds: rays from the rough centre, then from the first fit's.
    let mut circle = *rough;
    for _ in 0..2 {
        let mut points = Vec::new();
        for k in 0..180 {
            let a = f64::from(k * 2).to_radians();
            let (ux, uy) = (a.cos(), a.sin());
            let at = |d: f64| mean.sample(circle.x + d * ux, circle.y + d * uy);
            // This ray's own background: the midpoint adapts to a brighter or
            // darker scene on each side, which a global one would turn into a
            // shift of the centre.
            let mut ring: Vec<f32> = (0..5)
                .map(|s| at(circle.r * (1.15 + 0.05 * f64::from(s))))
                .collect();
            let outside = median(&mut ring);
            if outside <= inside + MIN_STRENGTH / 2.0 {
                continue;
            }
            let edge = (inside + outside) / 2.0;
            let mut prev: Option<(f64, f32)> = None;
            let mut d = 0.6 * circle.r;
            while d <= 1.15 * circle.r {
                let v = at(d);
                if let Some((pd, pv)) = prev {
                    if pv < edge && v >= edge {
                        let t = f64::from((edge - pv) / (v - pv));
                        let e = pd + t * (d - pd);
                        points.push((circle.x + e * ux, circle.y + e * uy));
                        break;
                    }
                }
                prev = Some((d, v));
                d += 0.25;
            }
        }
        let first = fit_circle(&points)?;
        let kept: Vec<(f64, f64)> = points
            .iter()
            .copied()
            .filter(|&(x, y)| (((x - first.x).powi(2) + (y - first.y).powi(2)).sqrt() - first.r).abs() < 1.5)
            .collect();
        if kept.len() < 90 {
            return None;
        }
        circle = fit_circle(&kept)?;
    }
    (circle.r >= MIN_RADIUS).then_some(circle)
}

/// Kåsa's algebraic circle fit: x² + y² + D x + E y + F = 0 in least squares.
pub(super) fn fit_circle(points: &[(f64, f64)]) -> Option<Circle> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |s, p| (s.0 + p.0 / n, s.1 + p.1 / n));
    // Centred coordinates keep the normal equations well conditioned.
    let mut a = [[0f64; 3]; 3];
    let mut b = [0f64; 3];
    for &(x, y) in points {
        let (u, v) = (x - mx, y - my);
        let row = [u, v, 1.0];
        let rhs = -(u * u + v * v);
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * rhs;
        }
    }
    let [d, e, f] = solve3(a, b)?;
    let (cu, cv) = (-d / 2.0, -e / 2.0);
    let r2 = cu * cu + cv * cv - f;
    (r2 > 0.0).then(|| Circle {
        x: cu + mx,
        y: cv + my,
        r: r2.sqrt(),
    })
}
