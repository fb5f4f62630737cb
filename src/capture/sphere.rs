//! Light directions from reflective spheres ("highlight RTI"): the capture has
//! no `.lp`; one or more glossy black spheres in the frame show, in each photo,
//! a specular highlight where the sphere mirrors the light toward the camera.
//!
//! Per photo and sphere: the brightest blob inside the circle, its sub-pixel
//! centroid (weighted by brightness above a threshold halfway between the
//! sphere's body and the peak, so a saturated core counts as a flat plateau),
//! the sphere normal there, and the light direction as the mirror reflection of
//! the view direction about that normal. The camera is orthographic by default
//! (view direction (0, 0, 1) everywhere, right for a long lens far from a small
//! sphere); with a horizontal field of view it is a pinhole at the image centre.
//! Directions are in the light frame of docs/FORMAT.md: x right, y up the image
//! as displayed (after EXIF orientation, see docs/CAPTURES.md), z toward the camera.
//!
//! With several spheres: directions that agree within [`FAR_LIGHT_DEG`] are
//! averaged (a far light; their difference is measurement noise); directions
//! that disagree more come from a near light, whose position is estimated as
//! the point nearest to the reflected rays (orthographic camera only, spheres
//! resting on the object's plane) and the direction given from the image centre.
//!
//! Spheres are given as circles, or found automatically as dark, round regions
//! of the mean photo that show a highlight in most photos (see [`find_spheres`]).
//! Pure functions of decoded images; the capture module decodes and calls them.

use serde::{Deserialize, Serialize};

use super::CaptureError;

mod combine;
mod find;
use crate::model::image::{Image, PixelData};
pub use combine::combine;

pub use find::find_spheres;
#[cfg(test)]
use find::fit_circle;

/// Spheres' directions closer than this (degrees) are averaged; farther apart
/// they are treated as a near light. Twice the 0.5° mean error the detector is
/// tested to, with margin, so noise alone does not trigger the near-light path.
pub const FAR_LIGHT_DEG: f64 = 2.0;

/// Smallest highlight strength (peak above the sphere's body, full scale 1).
const MIN_STRENGTH: f32 = 0.08;

/// A second highlight at least this fraction of the first's strength makes a
/// photo ambiguous.
const AMBIGUOUS_RATIO: f32 = 0.6;

/// Only the disc within this fraction of the radius is searched: the rim mixes
/// sphere and background (and a grazing highlight there is unreliable).
const SEARCH_FRACTION: f64 = 0.97;

/// Smallest sphere radius (pixels) accepted, given or found.
pub const MIN_RADIUS: f64 = 4.0;

/// A sphere in the image: centre (`x`, `y`) and radius `r` in pixels. Pixel
/// (i, j) covers [i, i+1) × [j, j+1), so its centre is (i + ½, j + ½); row 0 is
/// the top of the image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Circle {
    pub x: f64,
    pub y: f64,
    pub r: f64,
}

impl std::str::FromStr for Circle {
    type Err = String;
    /// `X,Y,R` in pixels.
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let bad = || format!("'{s}' is not a sphere circle X,Y,R (pixels)");
        let [x, y, r] = parts[..] else {
            return Err(bad());
        };
        let num = |v: &str| v.parse::<f64>().ok().filter(|v| v.is_finite());
        match (num(x), num(y), num(r)) {
            (Some(x), Some(y), Some(r)) if r > 0.0 => Ok(Circle { x, y, r }),
            _ => Err(bad()),
        }
    }
}

impl std::fmt::Display for Circle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{},{}", self.x, self.y, self.r)
    }
}

impl Circle {
    /// Checks the circle lies inside a `width`×`height` image and is big enough.
    pub fn check_inside(&self, width: u32, height: u32) -> Result<(), CaptureError> {
        let (w, h) = (f64::from(width), f64::from(height));
        let inside =
            self.x - self.r >= 0.0 && self.y - self.r >= 0.0 && self.x + self.r <= w && self.y + self.r <= h;
        if !inside || self.r < MIN_RADIUS {
            return Err(CaptureError::BadSphere {
                circle: self.to_string(),
                reason: if inside {
                    format!("the radius is below {MIN_RADIUS} pixels")
                } else {
                    format!("the circle is not inside the {width}×{height} image")
                },
            });
        }
        Ok(())
    }
}

/// The camera model used to turn a highlight into a direction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "model")]
pub enum Camera {
    /// View direction (0, 0, 1) at every pixel.
    #[default]
    Orthographic,
    /// A pinhole at the image centre with this horizontal field of view.
    Perspective { fov_deg: f64 },
}

/// Luminance in [0, 1] (mean of the channels; integer samples over full scale).
#[derive(Clone, Debug)]
pub struct Luma {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl Luma {
    pub fn from_image(image: &Image) -> Luma {
        let c = image.channels.max(1) as usize;
        let n = image.texels();
        let mean = |get: &dyn Fn(usize) -> f32| -> Vec<f32> {
            (0..n)
                .map(|i| (0..c).map(|k| get(i * c + k)).sum::<f32>() / c as f32)
                .collect()
        };
        let data = match &image.data {
            PixelData::U8(v) => mean(&|i| f32::from(v[i]) / 255.0),
            PixelData::U16(v) => mean(&|i| f32::from(v[i]) / 65535.0),
            PixelData::F32(v) => mean(&|i| v[i]),
        };
        Luma {
            width: image.width,
            height: image.height,
            data,
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width as usize + x]
    }

    /// Bilinear sample at a continuous position (pixel centres at +½), clamped.
    fn sample(&self, x: f64, y: f64) -> f32 {
        let (w, h) = (self.width as usize, self.height as usize);
        let fx = (x - 0.5).clamp(0.0, (w - 1) as f64);
        let fy = (y - 0.5).clamp(0.0, (h - 1) as f64);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (ax, ay) = ((fx - x0 as f64) as f32, (fy - y0 as f64) as f32);
        let top = self.at(x0, y0) * (1.0 - ax) + self.at(x1, y0) * ax;
        let bottom = self.at(x0, y1) * (1.0 - ax) + self.at(x1, y1) * ax;
        top * (1.0 - ay) + bottom * ay
    }
}

/// A highlight found in one sphere of one photo.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Highlight {
    /// Sub-pixel centroid, in the [`Circle`] pixel convention.
    pub x: f64,
    pub y: f64,
    /// Peak above the sphere's body (full scale 1).
    pub strength: f32,
    /// In [0, 1]: 1 − (second highlight's strength / this one's), times
    /// min(1, strength / 0.25) so faint highlights count less.
    pub confidence: f64,
}

/// What the search inside one circle found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HighlightSearch {
    Found(Highlight),
    /// Nothing brighter than the sphere's body by [`MIN_STRENGTH`].
    Missing,
    /// Two separate blobs of similar strength (the second's ratio given).
    Ambiguous {
        ratio: f32,
    },
}

/// The pixel index range [lo, hi) covering [a, b], clamped to [0, n).
fn span(a: f64, b: f64, n: u32) -> (usize, usize) {
    let lo = a.floor().max(0.0) as usize;
    let hi = (b.ceil().max(0.0) as usize).min(n as usize);
    (lo.min(hi), hi)
}

/// Searches the highlight inside `circle` (see the module doc).
pub fn find_highlight(luma: &Luma, circle: &Circle) -> HighlightSearch {
    search_disc(luma, circle).0
}

/// [`find_highlight`] and the median of the searched disc (the sphere's body).
fn search_disc(luma: &Luma, circle: &Circle) -> (HighlightSearch, f32) {
    let rs = circle.r * SEARCH_FRACTION;
    let (x0, x1) = span(circle.x - rs, circle.x + rs, luma.width);
    let (y0, y1) = span(circle.y - rs, circle.y + rs, luma.height);
    let (bw, bh) = (x1 - x0, y1 - y0);
    if bw == 0 || bh == 0 {
        return (HighlightSearch::Missing, 0.0);
    }
    // Pixels of the box, NaN outside the search disc.
    let mut local = vec![f32::NAN; bw * bh];
    let mut inside = Vec::with_capacity(bw * bh);
    for y in y0..y1 {
        let dy = y as f64 + 0.5 - circle.y;
        for x in x0..x1 {
            let dx = x as f64 + 0.5 - circle.x;
            if dx * dx + dy * dy <= rs * rs {
                let v = luma.at(x, y);
                local[(y - y0) * bw + (x - x0)] = v;
                inside.push(v);
            }
        }
    }
    if inside.is_empty() {
        return (HighlightSearch::Missing, 0.0);
    }
    let body = median(&mut inside);
    let (peak_at, peak) =
        local
            .iter()
            .enumerate()
            .filter(|(_, v)| !v.is_nan())
            .fold(
                (0, f32::MIN),
                |best, (i, &v)| if v > best.1 { (i, v) } else { best },
            );
    let strength = peak - body;
    if strength < MIN_STRENGTH {
        return (HighlightSearch::Missing, body);
    }
    let threshold = body + 0.5 * strength;
    // The blob: 8-connected pixels above the threshold around the peak.
    let mut in_blob = vec![false; bw * bh];
    let mut stack = vec![peak_at];
    in_blob[peak_at] = true;
    let (mut sw, mut sx, mut sy) = (0f64, 0f64, 0f64);
    let mut far = 0f64; // squared extent of the blob from the peak
    let (px, py) = ((peak_at % bw) as f64, (peak_at / bw) as f64);
    while let Some(i) = stack.pop() {
        let (lx, ly) = (i % bw, i / bw);
        let weight = f64::from(local[i] - threshold);
        sw += weight;
        sx += weight * (lx as f64);
        sy += weight * (ly as f64);
        far = far.max((lx as f64 - px).powi(2) + (ly as f64 - py).powi(2));
        for (dx, dy) in [
            (-1i64, -1i64),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ] {
            let (nx, ny) = (lx as i64 + dx, ly as i64 + dy);
            if nx < 0 || ny < 0 || nx >= bw as i64 || ny >= bh as i64 {
                continue;
            }
            let j = ny as usize * bw + nx as usize;
            if !in_blob[j] && local[j] > threshold {
                in_blob[j] = true;
                stack.push(j);
            }
        }
    }
    // A second blob: the brightest pixel clear of this one (beyond its extent
    // plus 3 pixels, so the blob's own skirt does not count).
    let clear = (far.sqrt() + 3.0).powi(2);
    let second = local
        .iter()
        .enumerate()
        .filter(|(i, v)| {
            !v.is_nan() && !in_blob[*i] && {
                let (lx, ly) = ((i % bw) as f64, (i / bw) as f64);
                (lx - px).powi(2) + (ly - py).powi(2) > clear
            }
        })
        .map(|(_, &v)| v - body)
        .fold(0f32, f32::max);
    let ratio = (second / strength).clamp(0.0, 1.0);
    if ratio >= AMBIGUOUS_RATIO {
        return (HighlightSearch::Ambiguous { ratio }, body);
    }
    let confidence = f64::from(1.0 - ratio) * f64::from((strength / 0.25).min(1.0));
    let found = Highlight {
        x: x0 as f64 + sx / sw + 0.5,
        y: y0 as f64 + sy / sw + 0.5,
        strength,
        confidence,
    };
    (HighlightSearch::Found(found), body)
}

fn median(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The light direction (unit, light frame) a highlight at (`hx`, `hy`) on
/// `circle` implies, for an image of `width`×`height` seen by `camera`.
pub fn light_from_highlight(
    circle: &Circle,
    hx: f64,
    hy: f64,
    camera: Camera,
    width: u32,
    height: u32,
) -> [f64; 3] {
    match camera {
        Camera::Orthographic => {
            // Normal from the offset in the image (y up), clamped to the disc.
            let (mut nx, mut ny) = ((hx - circle.x) / circle.r, -(hy - circle.y) / circle.r);
            let len2 = nx * nx + ny * ny;
            if len2 > 1.0 {
                let len = len2.sqrt();
                nx /= len;
                ny /= len;
            }
            let nz = (1.0 - nx * nx - ny * ny).max(0.0).sqrt();
            // l = 2 (n·v) n − v with v = (0, 0, 1).
            normalise([2.0 * nz * nx, 2.0 * nz * ny, 2.0 * nz * nz - 1.0])
        }
        Camera::Perspective { fov_deg } => {
            let f = f64::from(width) / 2.0 / (fov_deg.to_radians() / 2.0).tan();
            let ray =
                |x: f64, y: f64| normalise([x - f64::from(width) / 2.0, -(y - f64::from(height) / 2.0), -f]);
            // Sphere of radius 1 at the distance its apparent radius implies.
            let to_centre = ray(circle.x, circle.y);
            let half_angle = (circle.r / f).atan();
            let distance = 1.0 / half_angle.sin();
            let c = to_centre.map(|v| v * distance);
            let d = ray(hx, hy);
            // |t d − c| = 1: t² − 2 t (d·c) + |c|² − 1 = 0, the nearer root (or
            // the tangent point when the ray just misses).
            let b = dot(d, c);
            let disc = (b * b - (dot(c, c) - 1.0)).max(0.0);
            let t = b - disc.sqrt();
            let p = d.map(|v| v * t);
            let n = normalise([p[0] - c[0], p[1] - c[1], p[2] - c[2]]);
            let v = d.map(|x| -x);
            let nv = dot(n, v);
            normalise([
                2.0 * nv * n[0] - v[0],
                2.0 * nv * n[1] - v[1],
                2.0 * nv * n[2] - v[2],
            ])
        }
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalise(v: [f64; 3]) -> [f64; 3] {
    let len = dot(v, v).sqrt().max(1e-300);
    v.map(|c| c / len)
}

/// Angle between two unit vectors, degrees.
pub fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    dot(a, b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// How one photo's direction was made from its spheres.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Combination {
    /// One sphere saw the highlight.
    Single,
    /// Several spheres agreed within [`FAR_LIGHT_DEG`]: their mean.
    Mean,
    /// Several spheres disagreed: a near light, located from their rays.
    NearLight,
    /// Several spheres disagreed but the rays do not meet in front of the
    /// scene (or the camera is perspective): their mean, with a warning.
    MeanOfDisagreeing,
}

/// Sphere settings from the command line or the upload form; each overrides
/// the capture's `capture.json`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SphereOptions {
    /// The spheres; empty: those of capture.json, else found automatically.
    pub circles: Vec<Circle>,
    /// The camera's horizontal field of view (degrees); None: orthographic.
    pub fov_deg: Option<f64>,
    /// Keep the spheres' pixels in the texture (default: masked to black).
    pub keep_pixels: bool,
}

impl Camera {
    /// The camera for an optional horizontal field of view (0 < fov < 180).
    pub fn from_fov(fov_deg: Option<f64>) -> Result<Camera, CaptureError> {
        match fov_deg {
            None => Ok(Camera::Orthographic),
            Some(f) if f.is_finite() && f > 0.0 && f < 180.0 => Ok(Camera::Perspective { fov_deg: f }),
            Some(f) => Err(CaptureError::BadSphere {
                circle: "camera".into(),
                reason: format!("field of view {f}° is not between 0 and 180"),
            }),
        }
    }

    fn describe(self) -> String {
        match self {
            Camera::Orthographic => "orthographic".into(),
            Camera::Perspective { fov_deg } => format!("perspective, horizontal field of view {fov_deg}°"),
        }
    }
}

/// Photos are clipped at this value (full scale 1) before averaging them for
/// [`find_spheres`].
const MEAN_CLIP: f32 = 0.5;

/// A photo's sphere counts as absent when its disc is brighter than twice the
/// photos' typical disc plus this (full scale 1): the scene shows through.
/// "Typical" is the lower quartile of the discs' medians, not their median: a
/// sphere missing from half the photos would otherwise move the median to the
/// scene's level and hide most of them. For a sphere in every photo the two
/// barely differ (its dark body changes little with the light).
const ABSENT_MARGIN: f32 = 0.05;

/// The outcome of [`locate`]: which photos are fitted, their lights, the record.
pub(crate) struct Located {
    /// Indices (into the names given) of the photos kept, in order.
    pub kept: Vec<usize>,
    pub lights: Vec<crate::model::LightDir>,
    pub circles: Vec<Circle>,
    pub report: crate::model::LightDetection,
}

/// Finds every photo's light from the spheres (given, or found when
/// `circles` is empty). `decode` gives photo i's luminance; it is called from
/// several threads, once per photo (twice when the spheres are searched).
pub(crate) fn locate(
    names: &[String],
    width: u32,
    height: u32,
    circles: &[Circle],
    camera: Camera,
    decode: &(dyn Fn(usize) -> Result<Luma, CaptureError> + Sync),
) -> Result<Located, CaptureError> {
    use rayon::prelude::*;
    let total = names.len();
    let batch = rayon::current_num_threads().max(1);
    let found_automatically = circles.is_empty();
    let mut circles = circles.to_vec();
    if found_automatically {
        let mut sum = vec![0f64; width as usize * height as usize];
        for chunk in (0..total).collect::<Vec<_>>().chunks(batch) {
            let lumas: Vec<Luma> = chunk.par_iter().map(|&i| decode(i)).collect::<Result<_, _>>()?;
            for l in &lumas {
                // Clipped, so the trail of highlights barely lifts the sphere's mean.
                sum.iter_mut()
                    .zip(&l.data)
                    .for_each(|(s, &v)| *s += f64::from(v.min(MEAN_CLIP)));
            }
        }
        let mean = Luma {
            width,
            height,
            data: sum.iter().map(|s| (s / total.max(1) as f64) as f32).collect(),
        };
        circles = find_spheres(&mean);
        if circles.is_empty() {
            return Err(CaptureError::NoSphereFound { photos: total });
        }
    }
    // Per photo, per sphere: the search and the disc's body.
    let mut searches: Vec<Vec<(HighlightSearch, f32)>> = Vec::with_capacity(total);
    for chunk in (0..total).collect::<Vec<_>>().chunks(batch) {
        let part: Vec<Vec<(HighlightSearch, f32)>> = chunk
            .par_iter()
            .map(|&i| decode(i).map(|l| circles.iter().map(|c| search_disc(&l, c)).collect()))
            .collect::<Result<_, _>>()?;
        searches.extend(part);
    }
    if found_automatically {
        // Glossy: a highlight in at least half the photos, else a dark disc only.
        let keep: Vec<usize> = (0..circles.len())
            .filter(|&s| {
                let hits = searches
                    .iter()
                    .filter(|p| matches!(p[s].0, HighlightSearch::Found(_)))
                    .count();
                2 * hits >= total
            })
            .collect();
        if keep.is_empty() {
            return Err(CaptureError::NoSphereFound { photos: total });
        }
        circles = keep.iter().map(|&s| circles[s]).collect();
        searches = searches
            .into_iter()
            .map(|p| keep.iter().map(|&s| p[s]).collect())
            .collect();
    }
    for (s, circle) in circles.iter().enumerate() {
        let mut bodies: Vec<f32> = searches.iter().map(|p| p[s].1).collect();
        let quartile = bodies.len() / 4;
        let typical = *bodies.select_nth_unstable_by(quartile, f32::total_cmp).1;
        let absent: Vec<String> = (0..total)
            .filter(|&i| searches[i][s].1 > 2.0 * typical + ABSENT_MARGIN)
            .map(|i| names[i].clone())
            .collect();
        if !absent.is_empty() {
            return Err(CaptureError::SphereNotInAllPhotos {
                circle: circle.to_string(),
                names: absent,
                total,
            });
        }
    }

    let mut photos = Vec::with_capacity(total);
    let (mut kept, mut lights) = (Vec::new(), Vec::new());
    let (mut missing, mut ambiguous, mut disagreeing) = (Vec::new(), Vec::new(), Vec::new());
    let mut lp = String::new();
    for (i, per_sphere) in searches.iter().enumerate() {
        let hits: Vec<(Circle, [f64; 2], [f64; 3], f64)> = per_sphere
            .iter()
            .zip(&circles)
            .filter_map(|((search, _), c)| match search {
                HighlightSearch::Found(h) => Some((
                    *c,
                    [h.x, h.y],
                    light_from_highlight(c, h.x, h.y, camera, width, height),
                    h.confidence,
                )),
                _ => None,
            })
            .collect();
        let highlights = per_sphere
            .iter()
            .map(|(s, _)| match s {
                HighlightSearch::Found(h) => Some([h.x, h.y]),
                _ => None,
            })
            .collect();
        let mut photo = crate::model::PhotoLight {
            name: names[i].clone(),
            status: "ok".into(),
            light: None,
            confidence: 0.0,
            combination: None,
            highlights,
        };
        if hits.is_empty() {
            let any_ambiguous = per_sphere
                .iter()
                .any(|(s, _)| matches!(s, HighlightSearch::Ambiguous { .. }));
            photo.status = if any_ambiguous { "ambiguous" } else { "missing" }.into();
            if any_ambiguous {
                ambiguous.push(names[i].clone());
            } else {
                missing.push(names[i].clone());
            }
            photos.push(photo);
            continue;
        }
        let rays: Vec<(Circle, [f64; 2], [f64; 3])> = hits.iter().map(|h| (h.0, h.1, h.2)).collect();
        let (dir, how) = combine(&rays, camera, width, height);
        let light =
            crate::model::LightDir::new(dir[0], dir[1], dir[2]).map_err(|_| CaptureError::BadSphere {
                circle: circles[0].to_string(),
                reason: format!("no direction from the highlight in '{}'", names[i]),
            })?;
        if how == Combination::MeanOfDisagreeing {
            disagreeing.push(names[i].clone());
        }
        let least = hits.iter().map(|h| h.3).fold(1.0, f64::min);
        photo.confidence = least * hits.len() as f64 / circles.len() as f64;
        photo.light = Some([light.x, light.y, light.z]);
        photo.combination = Some(
            match how {
                Combination::Single => "single",
                Combination::Mean => "mean",
                Combination::NearLight => "near_light",
                Combination::MeanOfDisagreeing => "mean_of_disagreeing",
            }
            .into(),
        );
        lp.push_str(&format!("{} {} {} {}\n", names[i], light.x, light.y, light.z));
        kept.push(i);
        lights.push(light);
        photos.push(photo);
    }
    let needed = 6usize.max(total.div_ceil(2));
    if kept.len() < needed {
        return Err(CaptureError::TooFewHighlights {
            found: kept.len(),
            total,
            needed,
            missing,
            ambiguous,
        });
    }
    let mut warnings = Vec::new();
    if !missing.is_empty() {
        warnings.push(format!(
            "left out, no highlight on the sphere: {}",
            missing.join(", ")
        ));
    }
    if !ambiguous.is_empty() {
        warnings.push(format!(
            "left out, two highlights of similar strength: {}",
            ambiguous.join(", ")
        ));
    }
    if !disagreeing.is_empty() {
        warnings.push(format!(
            "the spheres disagree by more than {FAR_LIGHT_DEG}° and no near-light position fits; their mean is used: {}",
            disagreeing.join(", ")
        ));
    }
    let report = crate::model::LightDetection {
        source: "spheres".into(),
        camera: camera.describe(),
        spheres: circles.iter().map(|c| [c.x, c.y, c.r]).collect(),
        spheres_found: found_automatically,
        photos,
        lp: format!("{}\n{lp}", kept.len()),
        warnings,
    };
    Ok(Located {
        kept,
        lights,
        circles,
        report,
    })
}

/// Sets the pixels of `image` within `circle` (grown by 1.5 pixels, for the
/// anti-aliased rim) to 0: the sphere is no part of the texture.
pub(crate) fn mask(image: &mut Image, circle: &Circle) {
    let r = circle.r + 1.5;
    let c = image.channels.max(1) as usize;
    let w = image.width as usize;
    let (x0, x1) = span(circle.x - r, circle.x + r, image.width);
    let (y0, y1) = span(circle.y - r, circle.y + r, image.height);
    for y in y0..y1 {
        for x in x0..x1 {
            let (dx, dy) = (x as f64 + 0.5 - circle.x, y as f64 + 0.5 - circle.y);
            if dx * dx + dy * dy <= r * r {
                let i = (y * w + x) * c;
                match &mut image.data {
                    PixelData::U8(v) => v[i..i + c].fill(0),
                    PixelData::U16(v) => v[i..i + c].fill(0),
                    PixelData::F32(v) => v[i..i + c].fill(0.0),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circles_parse_and_check() {
        let c: Circle = " 10.5, 20,7 ".parse().unwrap();
        assert_eq!(
            c,
            Circle {
                x: 10.5,
                y: 20.0,
                r: 7.0
            }
        );
        for bad in ["1,2", "1,2,0", "a,b,c", "1,2,3,4", "1,2,inf"] {
            assert!(bad.parse::<Circle>().is_err(), "{bad}");
        }
        assert!(c.check_inside(30, 30).is_ok());
        assert!(matches!(
            c.check_inside(15, 30),
            Err(CaptureError::BadSphere { .. })
        ));
    }

    #[test]
    fn centre_highlight_is_the_camera_direction_and_rim_is_grazing() {
        let c = Circle {
            x: 50.0,
            y: 50.0,
            r: 20.0,
        };
        let l = light_from_highlight(&c, 50.0, 50.0, Camera::Orthographic, 100, 100);
        assert!(angle_deg(l, [0.0, 0.0, 1.0]) < 1e-9);
        // Normal at 45° up the image: light at elevation 0, straight up (+y).
        let s = 20.0 * std::f64::consts::FRAC_1_SQRT_2;
        let l = light_from_highlight(&c, 50.0, 50.0 - s, Camera::Orthographic, 100, 100);
        assert!(angle_deg(l, [0.0, 1.0, 0.0]) < 1e-9, "{l:?}");
        // A very long lens is orthographic.
        let p = light_from_highlight(
            &c,
            50.0,
            50.0 - s,
            Camera::Perspective { fov_deg: 0.01 },
            100,
            100,
        );
        assert!(angle_deg(l, p) < 0.01, "{p:?}");
    }

    #[test]
    fn near_light_is_located_from_two_spheres() {
        // A light at (200, 150, 300) (pixels, y up); spheres at image (50, 100)
        // and (350, 100) of a 400×200 image, radius 20.
        let light = [200.0, 150.0, 300.0];
        let mut hits = Vec::new();
        for cx in [50.0, 350.0] {
            let c = Circle {
                x: cx,
                y: 100.0,
                r: 20.0,
            };
            let centre = [cx, -100.0, 0.0];
            // Find the highlight by bisection-free search: the normal bisecting
            // view (0,0,1) and the direction to the light from the surface point
            // converges by fixed-point iteration.
            let mut n = [0.0, 0.0, 1.0];
            for _ in 0..100 {
                let p = [centre[0] + 20.0 * n[0], centre[1] + 20.0 * n[1], 20.0 * n[2]];
                let to_light = normalise([light[0] - p[0], light[1] - p[1], light[2] - p[2]]);
                n = normalise([to_light[0], to_light[1], to_light[2] + 1.0]);
            }
            let (hx, hy) = (cx + 20.0 * n[0], 100.0 - 20.0 * n[1]);
            let d = light_from_highlight(&c, hx, hy, Camera::Orthographic, 400, 200);
            hits.push((c, [hx, hy], d));
        }
        let (dir, how) = combine(&hits, Camera::Orthographic, 400, 200);
        assert_eq!(how, Combination::NearLight);
        let truth = normalise([200.0 - 200.0, 150.0 + 100.0, 300.0]);
        assert!(angle_deg(dir, truth) < 0.01, "{dir:?} {truth:?}");
        // The same rays under a perspective camera: averaged, flagged.
        assert_eq!(
            combine(&hits, Camera::Perspective { fov_deg: 30.0 }, 400, 200).1,
            Combination::MeanOfDisagreeing
        );
    }

    #[test]
    fn circle_fit_is_exact_on_a_circle() {
        let points: Vec<(f64, f64)> = (0..40)
            .map(|k| {
                let a = f64::from(k) * 0.3;
                (12.5 + 7.25 * a.cos(), -3.0 + 7.25 * a.sin())
            })
            .collect();
        let c = fit_circle(&points).unwrap();
        assert!((c.x - 12.5).abs() < 1e-9 && (c.y + 3.0).abs() < 1e-9 && (c.r - 7.25).abs() < 1e-9);
    }

    fn blob_image(spots: &[(f64, f64, f32)]) -> Luma {
        let (w, h) = (64u32, 64u32);
        let mut data = vec![0.05f32; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                for &(sx, sy, a) in spots {
                    let d2 = (x as f64 + 0.5 - sx).powi(2) + (y as f64 + 0.5 - sy).powi(2);
                    data[(y * w + x) as usize] += a * (-d2 / 4.0).exp() as f32;
                }
            }
        }
        Luma {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn highlight_centroid_is_sub_pixel_and_ambiguity_is_seen() {
        let c = Circle {
            x: 32.0,
            y: 32.0,
            r: 28.0,
        };
        let HighlightSearch::Found(hl) = find_highlight(&blob_image(&[(40.3, 25.7, 0.9)]), &c) else {
            panic!("not found");
        };
        assert!((hl.x - 40.3).abs() < 0.02 && (hl.y - 25.7).abs() < 0.02, "{hl:?}");
        assert!(hl.confidence > 0.98, "{hl:?}");
        let two = blob_image(&[(40.0, 25.0, 0.9), (20.0, 40.0, 0.85)]);
        assert!(matches!(
            find_highlight(&two, &c),
            HighlightSearch::Ambiguous { .. }
        ));
        assert_eq!(find_highlight(&blob_image(&[]), &c), HighlightSearch::Missing);
        // A clipped core: still centred.
        let mut clipped = blob_image(&[(30.6, 33.2, 3.0)]);
        clipped.data.iter_mut().for_each(|v| *v = v.min(1.0));
        let HighlightSearch::Found(hl) = find_highlight(&clipped, &c) else {
            panic!("not found");
        };
        assert!((hl.x - 30.6).abs() < 0.05 && (hl.y - 33.2).abs() < 0.05, "{hl:?}");
    }
}
