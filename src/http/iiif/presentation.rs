//! The IIIF Presentation API 3 manifest of a texture: one canvas of the
//! texture's size painted by a `Choice` of images: the identifier's light
//! first (the default a viewer shows), then raking lights from four sides
//! ([`RAKING`]), each with its Image API service, so Mirador and Universal
//! Viewer offer a light picker without a plug-in.

use serde_json::{json, Value};

use crate::archive::Manifest;

use super::identifier::{IdError, ImageId};
use super::info::service_url;

/// The raking lights of the manifest: (label, `AZIMUTH:ELEVATION`), low (20°)
/// from the right, top, left and bottom of the image.
pub const RAKING: [(&str, &str); 4] = [
    ("raking light from the right", "0:20"),
    ("raking light from the top", "90:20"),
    ("raking light from the left", "180:20"),
    ("raking light from the bottom", "270:20"),
];

fn image(base: &str, id: &ImageId, label: &str, manifest: &Manifest) -> Value {
    let service = service_url(base, id);
    json!({
        "id": format!("{service}/full/max/0/default.jpg"),
        "type": "Image",
        "format": "image/jpeg",
        "width": manifest.width,
        "height": manifest.height,
        "label": {"en": [label]},
        "service": [{"id": service, "type": "ImageService3", "profile": "level2"}],
    })
}

/// The manifest document of `id`'s texture.
pub fn document(manifest: &Manifest, id: &ImageId, base: &str) -> Result<Value, IdError> {
    let root = format!("{base}/iiif/3/{}", id.canonical());
    let canvas = format!("{root}/canvas/1");
    let mut choices = vec![image(base, id, "the chosen light", manifest)];
    for (label, light) in RAKING {
        choices.push(image(base, &id.with_light(light)?, label, manifest));
    }
    let title = manifest
        .title
        .clone()
        .unwrap_or_else(|| format!("texture {}", id.texture));
    Ok(json!({
        "@context": "http://iiif.io/api/presentation/3/context.json",
        "id": format!("{root}/manifest.json"),
        "type": "Manifest",
        "label": {"none": [title]},
        "summary": {"en": ["A relightable texture served by relume: each choice is the texture under one light."]},
        "items": [{
            "id": canvas,
            "type": "Canvas",
            "width": manifest.width,
            "height": manifest.height,
            "items": [{
                "id": format!("{root}/page/1"),
                "type": "AnnotationPage",
                "items": [{
                    "id": format!("{root}/annotation/1"),
                    "type": "Annotation",
                    "motivation": "painting",
                    "target": canvas,
                    "body": {"type": "Choice", "items": choices},
                }],
            }],
        }],
    }))
}
