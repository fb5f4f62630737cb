//! info.json (Image API 3.0 §5) of a relit image, and the public base URL the
//! `id`s are built on. Pure functions of the manifest, the identifier and the
//! limits; the handler adds the headers.
//!
//! The base URL (relume's choice, no configuration needed): the scheme of
//! `X-Forwarded-Proto` (http or https; default http), the host of
//! `X-Forwarded-Host`, else `Host`, else the request URI's authority, else
//! `localhost`. A host with characters outside a URI authority is ignored.

use axum::http::{header, HeaderMap, Uri};
use serde_json::{json, Value};

use crate::archive::Manifest;

use super::identifier::ImageId;
use super::request::OutputLimits;

/// The IIIF Image API 3 context.
pub const IMAGE_CONTEXT: &str = "http://iiif.io/api/image/3/context.json";
/// The JSON-LD media type of info.json.
pub const JSON_LD: &str = "application/ld+json;profile=\"http://iiif.io/api/image/3/context.json\"";

fn first_value<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get(name)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(',').next())
        .map(str::trim)
        .filter(|v| !v.is_empty())
}

fn authority_like(host: &str) -> bool {
    host.bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"-._:[]".contains(&b))
}

/// `scheme://host` of the request as its client sees it.
pub fn base_url(headers: &HeaderMap, uri: &Uri) -> String {
    let scheme = match first_value(headers, "x-forwarded-proto") {
        Some(p) if p.eq_ignore_ascii_case("https") => "https",
        _ => "http",
    };
    let host = [
        first_value(headers, "x-forwarded-host"),
        first_value(headers, header::HOST.as_str()),
        uri.authority().map(|a| a.as_str()),
    ]
    .into_iter()
    .flatten()
    .find(|h| authority_like(h))
    .unwrap_or("localhost");
    format!("{scheme}://{host}")
}

/// The image service URL of an identifier (info.json's `id`).
pub fn service_url(base: &str, id: &ImageId) -> String {
    format!("{base}/iiif/3/{}", id.canonical())
}

/// The info.json document.
pub fn document(manifest: &Manifest, id: &ImageId, base: &str, limits: &OutputLimits) -> Value {
    let levels = manifest.levels.len().max(1) as u32;
    let scale_factors: Vec<u64> = (0..levels).map(|l| 1u64 << l).collect();
    // smallest first, as the spec's examples list them
    let sizes: Vec<Value> = manifest
        .levels
        .iter()
        .rev()
        .map(|l| json!({"width": l.width, "height": l.height}))
        .collect();
    let light = &id.light;
    json!({
        "@context": IMAGE_CONTEXT,
        "id": service_url(base, id),
        "type": "ImageService3",
        "protocol": "http://iiif.io/api/image",
        "profile": "level2",
        "width": manifest.width,
        "height": manifest.height,
        "maxWidth": limits.max_width,
        "maxHeight": limits.max_height,
        "maxArea": limits.max_area,
        "tiles": [{
            "width": manifest.tile_size,
            "height": manifest.tile_size,
            "scaleFactors": scale_factors,
        }],
        "sizes": sizes,
        "preferredFormats": ["png"],
        "extraFormats": ["webp"],
        "extraQualities": ["color", "gray"],
        "extraFeatures": ["mirroring", "sizeUpscaling"],
        "service": [{
            "id": format!("{base}/v1/textures/{}/relight", id.texture),
            "type": "relume:RelitImage",
            "label": {"en": ["This image is the texture relit under one light: append ;light=X,Y,Z \
                (or ;light=AZIMUTH:ELEVATION in degrees) and optionally ;k=K to the texture id to \
                name another; the bare texture id is the light straight above (0,0,1)."]},
            "texture": id.texture.to_string(),
            "light": [light.x, light.y, light.z],
            "k": id.k,
        }],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    #[test]
    fn base_urls_from_forwarding_headers() {
        let uri: Uri = "/iiif/3/x/info.json".parse().unwrap();
        let mut h = HeaderMap::new();
        assert_eq!(base_url(&h, &uri), "http://localhost");
        h.insert(header::HOST, HeaderValue::from_static("relume.local:8080"));
        assert_eq!(base_url(&h, &uri), "http://relume.local:8080");
        h.insert("x-forwarded-proto", HeaderValue::from_static("https, http"));
        h.insert("x-forwarded-host", HeaderValue::from_static("images.example.org"));
        assert_eq!(base_url(&h, &uri), "https://images.example.org");
        h.insert("x-forwarded-host", HeaderValue::from_static("evil\"/x"));
        assert_eq!(base_url(&h, &uri), "https://relume.local:8080");
        let absolute: Uri = "http://[::1]:9/iiif".parse().unwrap();
        assert_eq!(base_url(&HeaderMap::new(), &absolute), "http://[::1]:9");
    }
}
