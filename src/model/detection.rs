//! How a capture's light directions were obtained when it had no `.lp`: the
//! record kept in the fit report (and served as `lights.lp`). Plain data; the
//! capture reader (src/capture/sphere.rs, the `.dome` reader) fills it in.

use serde::{Deserialize, Serialize};

/// Lights found from reflective spheres, or read from a `.dome` file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightDetection {
    /// `"spheres"` or `"dome"`.
    pub source: String,
    /// The camera assumed: `"orthographic"` or `"perspective, horizontal field of view F°"`.
    pub camera: String,
    /// The spheres used, `[x, y, r]` in pixels (pixel (i, j) spans [i, i+1) × [j, j+1)).
    pub spheres: Vec<[f64; 3]>,
    /// Whether the spheres were found automatically (not given).
    pub spheres_found: bool,
    /// Every photo considered, in name order, with its outcome.
    pub photos: Vec<PhotoLight>,
    /// The `.lp` of the photos that were fitted (count line, then `name x y z`).
    pub lp: String,
    /// Photos left out and other doubts, one sentence each.
    pub warnings: Vec<String>,
}

/// One photo's light.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhotoLight {
    pub name: String,
    /// `"ok"` (fitted), `"missing"` (no highlight) or `"ambiguous"` (two of similar strength).
    pub status: String,
    /// The direction used (x right, y up the image, z toward the camera), when fitted.
    pub light: Option<[f64; 3]>,
    /// In [0, 1]: the least confident sphere's highlight confidence (see docs/CAPTURES.md).
    pub confidence: f64,
    /// How the spheres' directions were combined: `single`, `mean`,
    /// `near_light` or `mean_of_disagreeing`.
    pub combination: Option<String>,
    /// Per sphere, the highlight centroid `[x, y]` in pixels, or null.
    pub highlights: Vec<Option<[f64; 2]>>,
}
