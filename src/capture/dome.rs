//! relight's `.dome` light file (a JSON object), read where a capture has no
//! `.lp`: `directions` (unit vectors, as far lights) or `positions` (cm, origin
//! at the image centre on the object's plane), x right, y up the image, z up
//! toward the camera — the `.lp` frame. With directions and a `diameter`, the
//! lights sit on the dome of that diameter whose centre is `verticalOffset`
//! above the plane, and each direction is taken from the image centre to its
//! light. The file names no photos: its lights pair with the capture's photos
//! in name order.

use serde::Deserialize;

use super::CaptureError;
use crate::model::{LightDetection, LightDir, PhotoLight};

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct DomeJson {
    diameter: Option<f64>,
    #[serde(default)]
    vertical_offset: f64,
    positions: Option<Vec<Vector>>,
    directions: Option<Vec<Vector>>,
}

/// A vector as `[x, y, z]` or `{"x":…, "y":…, "z":…}`.
#[derive(Deserialize)]
#[serde(untagged)]
enum Vector {
    Array([f64; 3]),
    Object { x: f64, y: f64, z: f64 },
}

impl Vector {
    fn xyz(&self) -> [f64; 3] {
        match *self {
            Vector::Array(v) => v,
            Vector::Object { x, y, z } => [x, y, z],
        }
    }
}

/// The light directions of a `.dome` file, in file order.
pub fn parse_dome(text: &str, file: &str) -> Result<Vec<LightDir>, CaptureError> {
    let bad = |reason: String| CaptureError::DomeSyntax {
        file: file.to_string(),
        reason,
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let dome: DomeJson =
        serde_json::from_str(text).map_err(|e| bad(format!("not a dome JSON object: {e}")))?;
    let radius = dome.diameter.map(|d| d / 2.0);
    if let Some(r) = radius {
        if !(r.is_finite() && r > 0.0 && dome.vertical_offset.is_finite()) {
            return Err(bad("the diameter must be a positive number".into()));
        }
    }
    let vectors: Vec<[f64; 3]> = match (&dome.positions, &dome.directions) {
        (Some(p), _) if !p.is_empty() => p.iter().map(Vector::xyz).collect(),
        (_, Some(d)) if !d.is_empty() => d
            .iter()
            .map(|v| {
                let [x, y, z] = v.xyz();
                match radius {
                    // On the dome: centre (0, 0, offset), radius r.
                    Some(r) => {
                        let len = (x * x + y * y + z * z).sqrt();
                        let len = if len > 0.0 { len } else { 1.0 };
                        [r * x / len, r * y / len, r * z / len + dome.vertical_offset]
                    }
                    None => [x, y, z],
                }
            })
            .collect(),
        _ => return Err(bad("it has neither positions nor directions".into())),
    };
    vectors
        .iter()
        .enumerate()
        .map(|(i, &[x, y, z])| {
            LightDir::new(x, y, z).map_err(|_| bad(format!("light {} is zero or not finite", i + 1)))
        })
        .collect()
}

/// The record of a dome capture's lights (every photo fitted, confidence 1).
pub(crate) fn report(names: &[String], lights: &[LightDir]) -> LightDetection {
    let mut lp = format!("{}\n", lights.len());
    let photos = names
        .iter()
        .zip(lights)
        .map(|(name, l)| {
            lp.push_str(&format!("{name} {} {} {}\n", l.x, l.y, l.z));
            PhotoLight {
                name: name.clone(),
                status: "ok".into(),
                light: Some([l.x, l.y, l.z]),
                confidence: 1.0,
                combination: None,
                highlights: vec![],
            }
        })
        .collect();
    LightDetection {
        source: "dome".into(),
        camera: "orthographic".into(),
        spheres: vec![],
        spheres_found: false,
        photos,
        lp,
        warnings: vec![format!(
            "the .dome file names no photos: its {} lights are paired with the photos in name order",
            lights.len()
        )],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_positions_and_dome_radius() {
        let d = parse_dome(
            r#"{"directions": [[0, 0, 2], {"x": 1, "y": 0, "z": 1}]}"#,
            "a.dome",
        )
        .unwrap();
        assert_eq!(d[0], LightDir::new(0.0, 0.0, 1.0).unwrap());
        assert!((d[1].x - 0.5f64.sqrt()).abs() < 1e-12);
        // A horizontal direction on a dome of radius 10 centred 5 above the plane:
        // the light is at (10, 0, 5), seen from the image centre.
        let d = parse_dome(
            r#"{"diameter": 20, "verticalOffset": 5, "directions": [[1, 0, 0]]}"#,
            "a.dome",
        )
        .unwrap();
        let want = LightDir::new(10.0, 0.0, 5.0).unwrap();
        assert!((d[0].x - want.x).abs() < 1e-12 && (d[0].z - want.z).abs() < 1e-12);
        let d = parse_dome(r#"{"positions": [[0, 3, 4]]}"#, "a.dome").unwrap();
        assert!((d[0].y - 0.6).abs() < 1e-12);
        for bad in [
            "{}",
            "[1]",
            r#"{"directions": [[0, 0, 0]]}"#,
            r#"{"diameter": -1, "directions": [[0,0,1]]}"#,
        ] {
            assert!(
                matches!(parse_dome(bad, "a.dome"), Err(CaptureError::DomeSyntax { .. })),
                "{bad}"
            );
        }
    }
}
