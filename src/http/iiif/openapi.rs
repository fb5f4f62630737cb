//! The `/iiif/3/` part of `/openapi.json` (merged into `http::openapi::document`).

use serde_json::{json, Value};

fn path(name: &str, description: &str) -> Value {
    json!({"name": name, "in": "path", "required": true, "description": description, "schema": {"type": "string"}})
}

fn text_error(description: &str) -> Value {
    json!({"description": description, "content": {"text/plain": {"schema": {"type": "string"}}}})
}

/// (path, path item) of every IIIF route.
pub fn paths() -> Vec<(&'static str, Value)> {
    let id = path(
        "id",
        "IIIF identifier: a texture id (UUID), optionally followed by `;light=X,Y,Z` or \
         `;light=AZIMUTH:ELEVATION` and `;k=K` (as /relight's light= and k=; `%3B` for `;` is \
         accepted). The bare id means the light (0,0,1).",
    );
    let json_doc = |what: &str| {
        json!({"description": what, "content": {
            "application/json": {"schema": {"type": "object"}},
            "application/ld+json": {"schema": {"type": "object"}}}})
    };
    vec![
        (
            "/iiif/3/{id}",
            json!({"get": {
                "summary": "IIIF Image API 3 base URI: 303 to its info.json",
                "parameters": [id],
                "responses": {"303": {"description": "Location: …/info.json"},
                    "400": text_error("bad_light, bad_k, bad_identifier"), "404": text_error("not_found")}
            }}),
        ),
        (
            "/iiif/3/{id}/info.json",
            json!({"get": {
                "summary": "IIIF Image API 3 image information (level 2)",
                "description": "application/ld+json;profile=\"http://iiif.io/api/image/3/context.json\" when Accept asks \
                    for application/ld+json, else application/json; Access-Control-Allow-Origin: *.",
                "parameters": [id],
                "responses": {"200": json_doc("info.json"),
                    "400": text_error("bad_light, bad_k, bad_identifier"), "404": text_error("not_found"),
                    "409": text_error("not_ready")}
            }}),
        ),
        (
            "/iiif/3/{id}/manifest.json",
            json!({"get": {
                "summary": "IIIF Presentation API 3 manifest: one canvas, a Choice of lights (this one, four raking)",
                "parameters": [id],
                "responses": {"200": json_doc("The manifest."),
                    "400": text_error("bad_light, bad_k, bad_identifier"), "404": text_error("not_found"),
                    "409": text_error("not_ready")}
            }}),
        ),
        (
            "/iiif/3/{id}/{region}/{size}/{rotation}/{file}",
            json!({"get": {
                "summary": "IIIF Image API 3 image request: the relit region, sized, rotated, in a quality and format",
                "parameters": [
                    id,
                    path("region", "full, square, x,y,w,h (level-0 pixels) or pct:x,y,w,h."),
                    path("size", "max, w,, ,h, pct:n, w,h, !w,h, each optionally after ^ (upscaling up to maxWidth/maxArea)."),
                    path("rotation", "0, 90, 180, 270, optionally after ! (mirror first)."),
                    path("file", "{quality}.{format}: default, color or gray; jpg, png or webp.")
                ],
                "responses": {
                    "200": {"description": "The image (strong ETag, immutable; Link rel=canonical).", "content": {
                        "image/jpeg": {}, "image/png": {}, "image/webp": {}}},
                    "304": {"description": "If-None-Match matched."},
                    "400": text_error("bad_region, bad_size, too_large, bad_rotation, bad_quality, bad_format, bad_light, bad_k, bad_identifier"),
                    "404": text_error("not_found"), "409": text_error("not_ready"),
                    "501": text_error("unsupported_rotation (not a multiple of 90), unsupported_quality (bitonal), unsupported_format (tif, gif, jp2, pdf)"),
                    "503": text_error("overloaded")
                }
            }}),
        ),
    ]
}
