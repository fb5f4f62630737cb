//! The hand-written OpenAPI 3.1 document of API v1, served at `/openapi.json`.
//! A test checks that every route of the router appears here.

use crate::model::ColorMode;
use serde_json::{json, Value};

use super::auth::{route_access, Need};

fn query(name: &str, description: &str, schema: Value) -> Value {
    json!({"name": name, "in": "query", "required": false, "description": description, "schema": schema})
}

fn path(name: &str, description: &str, schema: Value) -> Value {
    json!({"name": name, "in": "path", "required": true, "description": description, "schema": schema})
}

fn error(description: &str) -> Value {
    json!({"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}})
}

/// The `security` of an operation with this need (OpenAPI 3.1 lets a bearer
/// requirement name roles: the scope). `{}` in the list: no credential needed.
fn security(need: Need) -> Value {
    match need {
        Need::Public => json!([]),
        Need::Listing => json!([{}, {"bearer": ["read"]}]),
        Need::TextureRead => json!([{}, {"bearer": ["read"]}, {"signedLink": []}]),
        Need::JobRead => json!([{}, {"bearer": ["read"]}]),
        Need::Write => json!([{"bearer": ["write"]}]),
        Need::Admin => json!([{"bearer": ["admin"]}]),
    }
}

/// What the need means, for the operation's description.
fn access_note(need: Need) -> &'static str {
    match need {
        Need::Public => "Public.",
        Need::Listing => "Anyone; private textures (and their jobs) are listed only with a read token or more.",
        Need::TextureRead => "Public texture: anyone. Private texture: a read token or more, or a signed link (exp, sig) to it; otherwise 404 not_found.",
        Need::JobRead => "As the job's texture: a private texture's jobs need a read token or more (404 not_found otherwise).",
        Need::Write => "A write token or more once the server has any token (RELUME_TOKEN or an active stored one).",
        Need::Admin => "An admin token (RELUME_TOKEN is one).",
    }
}

/// The document, with each operation's `security` and `x-relume-access`
/// from the one access table (`auth::route_access`).
pub fn document() -> Value {
    let mut doc = paths_document();
    // the IIIF routes' part from `iiif::openapi`
    if let Some(paths) = doc["paths"].as_object_mut() {
        for (path, item) in super::iiif::openapi::paths() {
            paths.insert(path.to_string(), item);
        }
    }
    for (path, method, need) in route_access() {
        let method = method.as_str().to_ascii_lowercase();
        let op = doc
            .get_mut("paths")
            .and_then(|p| p.get_mut(path))
            .and_then(|p| p.get_mut(&method));
        if let Some(obj) = op.and_then(Value::as_object_mut) {
            obj.insert("security".into(), security(need));
            obj.insert("x-relume-access".into(), json!(access_note(need)));
        }
    }
    doc
}

fn paths_document() -> Value {
    let id = || {
        path(
            "id",
            "Texture id (UUID).",
            json!({"type": "string", "format": "uuid"}),
        )
    };
    let tile_params = || {
        vec![
            id(),
            path(
                "level",
                "Mip level, 0 = full resolution.",
                json!({"type": "integer", "minimum": 0}),
            ),
            path("x", "Tile column.", json!({"type": "integer", "minimum": 0})),
            path(
                "y",
                "Tile row (row 0 at the top).",
                json!({"type": "integer", "minimum": 0}),
            ),
        ]
    };
    let light = query(
        "light",
        "Light direction: `X,Y,Z` (x right, y up the image, z toward the camera; normalised) or \
         `AZIMUTH:ELEVATION` in degrees. Snapped to a 1e-6 grid per component (header X-Relume-Light).",
        json!({"type": "string", "example": "0.3,0.2,0.9"}),
    );
    let k = query(
        "k",
        "Brightness factor ≥ 0 (default 1).",
        json!({"type": "number", "minimum": 0}),
    );
    let quality = query(
        "quality",
        "JPEG quality 1..=100 (default 90).",
        json!({"type": "integer", "minimum": 1, "maximum": 100}),
    );
    let image = |formats: &[&str]| {
        let content: serde_json::Map<String, Value> = formats
            .iter()
            .map(|f| {
                (
                    f.to_string(),
                    json!({"schema": {"type": "string", "format": "binary"}}),
                )
            })
            .collect();
        json!({"description": "The relit image (strong ETag, immutable).", "content": content})
    };
    let mut relight_params = vec![id(), light.clone()];
    relight_params.extend([
        query("level", "Relight this level at its size (not with width/height).", json!({"type": "integer", "minimum": 0})),
        query("width", "Output width; the coarsest level with at least this resolution is used, then area-averaged to size.", json!({"type": "integer", "minimum": 1})),
        query("height", "Output height (default: keep the region's aspect ratio).", json!({"type": "integer", "minimum": 1})),
        query("region", "`X,Y,W,H` in level-0 texels (default the whole texture).", json!({"type": "string"})),
        query("frame", "`TX,TY,TZ;BX,BY,BZ;NX,NY,NZ`: the surface's tangent (texture +x), bitangent (texture +y, up the image) and normal in the frame of `light`, which is then a world-space light turned into the tangent frame as (l·T, l·B, l·N), each normalised (docs/ENGINE.md). Without it, `light` is in the texture's frame.", json!({"type": "string", "example": "1,0,0;0,1,0;0,0,1"})),
        k.clone(),
        query("format", "png (8-bit, default), png16, jpeg, webp, exr.", json!({"type": "string", "enum": ["png", "png16", "jpeg", "jpg", "webp", "exr"]})),
        quality.clone(),
    ]);
    let mut relit_tile_params = tile_params();
    relit_tile_params.push(path(
        "file",
        "relit.png, relit.jpg or relit.webp.",
        json!({"type": "string", "enum": ["relit.png", "relit.jpg", "relit.webp"]}),
    ));
    relit_tile_params.extend([light, k, quality]);
    let mut tile_only = tile_params();
    tile_only.push(query(
        "planes",
        "Comma-separated plane groups to keep (color, coef, residual, normal); default the payload as stored.",
        json!({"type": "string", "example": "color,coef"}),
    ));
    let mut raw_params = tile_params();
    raw_params.push(query(
        "planes",
        "Comma-separated plane groups to send (color, coef, residual, normal); default every group stored. \
         A group the texture does not store is 404 no_such_planes.",
        json!({"type": "string", "example": "color,coef"}),
    ));
    let web_file_params = vec![
        id(),
        path(
            "file",
            "`info.json` or `plane_N.dzi`, N in 0..3.",
            json!({"type": "string", "pattern": "^(info\\.json|plane_[012]\\.dzi)$", "example": "plane_0.dzi"}),
        ),
    ];
    let web_tile_params = vec![
        id(),
        path(
            "dir",
            "`plane_N_files`, N in 0..3.",
            json!({"type": "string", "pattern": "^plane_[012]_files$", "example": "plane_0_files"}),
        ),
        path(
            "level",
            "Deep Zoom level: 0 is 1×1, the top (⌈log2 max(W, H)⌉) full resolution.",
            json!({"type": "integer", "minimum": 0}),
        ),
        path(
            "file",
            "`{x}_{y}.jpg`: tile column and row (row 0 at the top).",
            json!({"type": "string", "pattern": "^[0-9]+_[0-9]+\\.jpg$", "example": "0_0.jpg"}),
        ),
    ];
    let normal_params = vec![
        id(),
        path(
            "level",
            "Mip level, 0 = full resolution.",
            json!({"type": "integer", "minimum": 0}),
        ),
        path("x", "Tile column.", json!({"type": "integer", "minimum": 0})),
        path(
            "file",
            "`{y}.png`: the tile row (row 0 at the top) and `.png`.",
            json!({"type": "string", "pattern": "^[0-9]+\\.png$", "example": "0.png"}),
        ),
    ];
    let page = |what: &str| {
        json!({"200": {"description": what, "content": {"text/html": {"schema": {"type": "string"}}}},
               "304": {"description": "If-None-Match matched (strong ETag, Cache-Control: no-cache)."}})
    };
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "relume",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Relightable textures (colour map + six PTM coefficient maps): upload captures, follow fit jobs, \
                            read manifests and tiles, relight. Errors are {\"error\":{\"code\",\"message\"}}. \
                            With a per-client rate limit configured, any route but /healthz, /readyz and /metrics may \
                            answer 429 rate_limited with Retry-After; CPU work past the server's pool answers 503 \
                            overloaded with Retry-After."
        },
        "components": {
            "securitySchemes": {
                "bearer": {"type": "http", "scheme": "bearer", "description": "Authorization: Bearer TOKEN: RELUME_TOKEN (admin) or a scoped token (rlm_…) from POST /v1/tokens or `relume token create`. Scopes nest: read < write < admin. A bad, expired (token_expired) or revoked (token_revoked) token is 401 wherever credentials are looked at; a too small scope is 403 forbidden."},
                "signedLink": {"type": "apiKey", "in": "query", "name": "sig", "description": "A signed link to one texture: ?exp=UNIX&sig=base64url(HMAC-SHA256(secret, \"GET\\n/v1/textures/{id}\\n\" + exp + \"\\nread\")), from POST /v1/textures/{id}/share or `relume share`; valid for reads under /v1/textures/{id}, /view/{id} and /iiif/3/{id} until exp (then 401 link_expired)."}
            },
            "schemas": {
                "Error": {"type": "object", "required": ["error"], "properties": {"error": {"type": "object", "required": ["code", "message"], "properties": {
                    "code": {"type": "string", "description": "Stable snake_case code, e.g. not_found, not_ready, bad_light, payload_too_large, overloaded."},
                    "message": {"type": "string"}}}}},
                "Submitted": {"type": "object", "properties": {"texture_id": {"type": "string", "format": "uuid"}, "job_id": {"type": ["string", "null"], "format": "uuid"}}},
                "Job": {"type": "object", "properties": {
                    "id": {"type": "string", "format": "uuid"},
                    "state": {"type": "string", "enum": ["queued", "running", "succeeded", "failed"]},
                    "progress": {"type": "number", "minimum": 0, "maximum": 1},
                    "stage": {"type": "string"},
                    "texture_id": {"type": "string", "format": "uuid"},
                    "attempts": {"type": "integer"},
                    "created": {"type": "string", "format": "date-time"},
                    "updated": {"type": "string", "format": "date-time"},
                    "error": {"type": "object", "properties": {"code": {"type": "string"}, "message": {"type": "string"}}}}},
                "TextureSummary": {"type": "object", "properties": {
                    "id": {"type": "string", "format": "uuid"}, "name": {"type": ["string", "null"]},
                    "state": {"type": "string", "enum": ["pending", "ready", "failed"]},
                    "created": {"type": "string", "format": "date-time"},
                    "width": {"type": ["integer", "null"]}, "height": {"type": ["integer", "null"]},
                    "bits": {"type": ["integer", "null"]}, "levels": {"type": ["integer", "null"]},
                    "archive_bytes": {"type": ["integer", "null"]},
                    "source_sha256": {"type": "string", "description": "SHA-256 of the uploaded capture archive."},
                    "job_id": {"type": ["string", "null"], "format": "uuid", "description": "Only in the `hash` listing: the texture's job."}}},
                "Texture": {"type": "object", "description": "The texture manifest (width, height, levels with size and tile grid, tile_size, border, bits, value_space, planes with scale/bias, formula, coefficient_order, lights, fit report, source_sha256, mip_filter) plus id, name, state, created, archive_bytes. A version-2 texture (per-tile quantisation, e.g. uploaded with max_error) also has quantisation \"per_tile\" and storage: the budget, bytes per texel and added RMSE per level (docs/FORMAT.md §5.5).",
                    "additionalProperties": true}
            }
        },
        "paths": {
            "/v1/textures": {
                "post": {
                    "summary": "Upload a capture and queue its fit (or an import: .ptm, .rti, normal maps)",
                    "description": "Body: a capture archive (zip or tar, recognised by content) or multipart/form-data with the images, the .lp and optionally a part named `ambient`; \
                                    or an HP `.ptm` (application/x-ptm, or recognised by its PTM_1.2 magic; LRGB, RGB, LUM, JPEG_LRGB, JPEG_RGB), imported as a texture without a fit, \
                                    or an RTIBuilder HSH `.rti` (application/x-rti, or recognised by its #HSH first line), \
                                    resampled into the biquadratic without a fit; \
                                    or multipart/form-data of maps (a form with a field `normal`): converted without a fit into a texture with `imported_from: \"normals\"` \
                                    (docs/CONVENTIONS.md \"Normals\"). \
                                    The same archive with the same fit options answers 200 with the existing ids.",
                    "parameters": [
                        query("name", "Texture name.", json!({"type": "string"})),
                        query("bits", "8 (default) or 16.", json!({"type": "integer", "enum": [8, 16]})),
                        query("color", "auto (default), ambient or fit.", json!({"type": "string", "enum": ColorMode::ALL.map(ColorMode::as_str)})),
                        query("tile", "Tile size, a power of two in 16..=4096 (default 256).", json!({"type": "integer"})),
                        query("normals", "on (default): store the capture's photometric-stereo normals (the normal plane group) when the lights span three directions; off: store none.", json!({"type": "string", "enum": ["on", "off"]})),
                        query("max_error", "The error budget (docs/FORMAT.md §5.3): a number ≥ 0, the RMSE in 8-bit units (per channel, over the hemisphere of lights above 10°) that storage may add to the relit image, per tile and level, written as a version-2 archive with per-tile quantisation and its storage summary in the manifest (`storage`); or `lossless`: a version-1 archive. Default: 1 (`pipeline::DEFAULT_STORAGE`; `max_error=1` is the same upload). Anything else is 400 bad_parameter.", json!({"oneOf": [{"type": "number", "minimum": 0}, {"type": "string", "enum": ["lossless"]}], "example": 1.0})),
                        query("model", "The model, as `relume fit --model` (docs/MODEL.md §3, docs/FORMAT.md §9): ptm (default) the paper's biquadratic (a version-1 or -2 archive); lrgb, twolobe or rgb that rung of the model ladder for every level-0 tile, auto a rung per tile by cross-validation (a version-3 archive, no normals, no residual). A capture only (an imported .ptm or maps form fails its job), but for an HSH .rti with rgb, which keeps its HSH as it is: rung 4 in its HSH basis (docs/INTERCHANGE.md §4). Any case; a ladder model stores its tiles within max_error (default 1, docs/FORMAT.md §9.5), or with max_error=lossless at a fixed depth per tile at `bits`. Another name is 400 bad_model.", json!({"type": "string", "enum": crate::jobs::params::MODEL_NAMES})),
                        query("visibility", "public or private (default the server's --default-visibility).", json!({"type": "string", "enum": ["public", "private"]}))
                    ],
                    "requestBody": {"required": true, "content": {
                        "application/zip": {"schema": {"type": "string", "format": "binary"}},
                        "application/x-tar": {"schema": {"type": "string", "format": "binary"}},
                        "application/x-ptm": {"schema": {"type": "string", "format": "binary"}},
                        "application/x-rti": {"schema": {"type": "string", "format": "binary"}},
                        "multipart/form-data": {"schema": {"oneOf": [
                            {"type": "object", "description": "A capture: the images, the .lp, optionally a part named `ambient` and a value `spheres`."},
                            {"type": "object", "description": "Maps (detected by the field `normal`; no capture file may come with them).",
                             "required": ["normal"],
                             "properties": {
                                "normal": {"type": "string", "format": "binary", "description": "Tangent-space normal map: 8/16-bit RGB(A) PNG or float RGB(A) OpenEXR (alpha ignored)."},
                                "albedo": {"type": "string", "format": "binary", "description": "Albedo map of the same size: 8/16-bit grey/RGB(A) PNG (values as stored) or OpenEXR (linear); default white."},
                                "specular": {"description": "Blinn-Phong lobe weight: a number in [0, 1], or a grey/RGB map (PNG or EXR, same size; the mean of its channels). Needs `shininess`.",
                                             "oneOf": [{"type": "number", "minimum": 0, "maximum": 1}, {"type": "string", "format": "binary"}]},
                                "shininess": {"type": "number", "exclusiveMinimum": 0, "description": "Blinn-Phong exponent P > 0."},
                                "normal_convention": {"type": "string", "enum": ["gl", "dx"], "description": "gl (default, +Y up) or dx (+Y down)."},
                                "normal_encoding": {"type": "string", "enum": ["unsigned", "signed"], "description": "unsigned (default, n = 2·v − 1; every PNG, EXR from bakers) or signed (n = v; EXR normal passes)."}
                             }}]}}}},
                    "responses": {
                        "202": {"description": "Queued.", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Submitted"}}}},
                        "200": {"description": "Already uploaded with these options.", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Submitted"}}}},
                        "400": error("Bad option, unsafe file name (unsafe_path), broken body; a .ptm that cannot be read (bad_ptm) or uses a format or feature relume does not read (unsupported_ptm); an HSH .rti that cannot be read (bad_rti) or of a kind relume does not read (unsupported_rti); \
                                             a maps form: a map that is not a PNG/EXR or has one channel (bad_map), maps of different sizes (map_size_mismatch), \
                                             a bad specular, shininess, normal_convention or normal_encoding (bad_parameter), no normal or maps mixed with capture files (bad_maps_form); \
                                             a max_error that is not a number ≥ 0 or `lossless` (bad_parameter); a model that is not ptm, lrgb, twolobe, rgb or auto (bad_model)."),
                        "401": error("Missing or wrong token (unauthorized)."),
                        "413": error("Larger than the upload limit (payload_too_large); a .ptm with more texels than the per-image pixel limit (too_large); a map with more pixels than that limit (too_many_pixels)."),
                        "422": error("Not a usable capture (bad archive, .lp, image headers, limits)."),
                        "503": error("Too many queued jobs (overloaded), with Retry-After.")
                    }
                },
                "get": {
                    "summary": "List textures, newest first; or the textures of one archive (by hash)",
                    "description": "With `hash`: the textures fitted from the archive with that SHA-256 (each with its `job_id`), one page, \
                                    `next_cursor` null; an empty list when the server does not have it. With any of `bits`, `color`, `tile` \
                                    as well, only the texture an upload with those options would find (the others at their defaults), \
                                    so a client can skip uploads the server would not fit again.",
                    "parameters": [
                        query("limit", "Page size 1..=500 (default 50).", json!({"type": "integer"})),
                        query("cursor", "next_cursor of the previous page.", json!({"type": "string", "format": "uuid"})),
                        query("hash", "SHA-256 (64 hex digits) of an uploaded capture archive (the bytes of the POST body).", json!({"type": "string", "pattern": "^[0-9a-fA-F]{64}$"})),
                        query("bits", "With hash: fit option filter, as in POST.", json!({"type": "integer", "enum": [8, 16]})),
                        query("color", "With hash: fit option filter, as in POST.", json!({"type": "string", "enum": ColorMode::ALL.map(ColorMode::as_str)})),
                        query("tile", "With hash: fit option filter, as in POST.", json!({"type": "integer"})),
                        query("normals", "With hash: fit option filter, as in POST.", json!({"type": "string", "enum": ["on", "off"]})),
                        query("max_error", "With hash: fit option filter, as in POST (a number ≥ 0 or `lossless`; anything else is 400 bad_parameter).", json!({"oneOf": [{"type": "number", "minimum": 0}, {"type": "string", "enum": ["lossless"]}]})),
                        query("model", "With hash: fit option filter, as in POST (400 bad_model as there).", json!({"type": "string", "enum": crate::jobs::params::MODEL_NAMES}))
                    ],
                    "responses": {
                        "200": {"description": "A page.", "content": {"application/json": {"schema": {"type": "object", "properties": {
                            "textures": {"type": "array", "items": {"$ref": "#/components/schemas/TextureSummary"}},
                            "next_cursor": {"type": ["string", "null"]}}}}}},
                        "400": error("Bad limit or cursor (bad_paging), bad hash or max_error (bad_parameter), bad model (bad_model), bad fit option.")
                    }
                }
            },
            "/v1/textures/{id}": {
                "get": {
                    "summary": "The texture's manifest",
                    "parameters": [id()],
                    "responses": {
                        "200": {"description": "Manifest plus id/name/state/created.", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Texture"}}}},
                        "404": error("Unknown texture (not_found)."),
                        "409": error("Its job is still running (not_ready) or failed (fit_failed).")
                    }
                },
                "delete": {
                    "summary": "Delete the texture and its blobs",
                    "parameters": [id()],
                    "responses": {"204": {"description": "Deleted."}, "401": error("unauthorized"), "403": error("forbidden"), "404": error("not_found")}
                },
                "patch": {
                    "summary": "Change the texture's visibility",
                    "parameters": [id()],
                    "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "required": ["visibility"], "properties": {"visibility": {"type": "string", "enum": ["public", "private"]}}}}}},
                    "responses": {"200": {"description": "{\"id\",\"visibility\"}"}, "400": error("bad_request, bad_parameter"), "401": error("unauthorized"), "403": error("forbidden"), "404": error("not_found")}
                }
            },
            "/v1/textures/{id}/share": {
                "post": {
                    "summary": "A signed link to the texture (its viewer, tiles, relit images, IIIF) for a time",
                    "parameters": [id()],
                    "requestBody": {"required": false, "content": {"application/json": {"schema": {"type": "object", "properties": {"ttl_seconds": {"type": "integer", "minimum": 1, "maximum": 31536000, "description": "Default 3600."}}}}}},
                    "responses": {
                        "200": {"description": "{\"url\": \"/view/{id}?exp=…&sig=…\", \"query\": \"exp=…&sig=…\", \"expires\": RFC 3339}", "content": {"application/json": {"schema": {"type": "object", "properties": {"url": {"type": "string"}, "query": {"type": "string"}, "expires": {"type": "string", "format": "date-time"}}}}}},
                        "400": error("bad_request"), "401": error("unauthorized"), "403": error("forbidden"), "404": error("not_found")
                    }
                }
            },
            "/v1/tokens": {
                "get": {
                    "summary": "List the API tokens (never their texts)",
                    "responses": {"200": {"description": "{\"tokens\": [{\"id\",\"name\",\"scope\",\"created\",\"expires\",\"revoked\",\"active\"}]}"}, "401": error("unauthorized"), "403": error("forbidden")}
                },
                "post": {
                    "summary": "Create a token; its text is in the answer only",
                    "requestBody": {"required": true, "content": {"application/json": {"schema": {"type": "object", "required": ["name", "scope"], "properties": {
                        "name": {"type": "string", "maxLength": 100}, "scope": {"type": "string", "enum": ["read", "write", "admin"]},
                        "ttl_seconds": {"type": "integer", "minimum": 1, "description": "Default: no expiry."}}}}}},
                    "responses": {"201": {"description": "The token's fields and `token` (rlm_…)."}, "400": error("bad_request"), "401": error("unauthorized"), "403": error("forbidden")}
                }
            },
            "/v1/tokens/{id}": {
                "delete": {
                    "summary": "Revoke a token",
                    "parameters": [path("id", "Token id.", json!({"type": "string", "format": "uuid"}))],
                    "responses": {"204": {"description": "Revoked."}, "401": error("unauthorized"), "403": error("forbidden"), "404": error("not_found (unknown or already revoked)")}
                }
            },
            "/v1/textures/{id}/relight": {
                "get": {
                    "summary": "Relight a region at a size",
                    "parameters": relight_params,
                    "responses": {
                        "200": image(&["image/png", "image/jpeg", "image/webp", "image/x-exr"]),
                        "304": {"description": "If-None-Match matched."},
                        "400": error("bad_light, bad_region, bad_level, bad_size, bad_format, bad_quality, bad_k, too_large, missing_parameter."),
                        "404": error("not_found"), "409": error("not_ready"),
                        "503": error("overloaded (Retry-After)")
                    }
                }
            },
            "/v1/textures/{id}/lights.lp": {
                "get": {
                    "summary": "The .lp found for a capture without one (spheres or .dome; docs/CAPTURES.md)",
                    "parameters": [id()],
                    "responses": {
                        "200": {"description": "The detected .lp (text/plain).", "content": {"text/plain": {}}},
                        "404": error("not_found (also when the capture had its own .lp)"), "409": error("not_ready")
                    }
                }
            },
            "/v1/textures/{id}/tiles/{level}/{x}/{y}": {
                "get": {
                    "summary": "A compressed tile payload as stored",
                    "parameters": tile_only,
                    "responses": {
                        "200": {"description": "The payload (strong ETag, immutable).", "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}},
                        "304": {"description": "If-None-Match matched."},
                        "400": error("bad_level, bad_planes"), "404": error("not_found, no_such_tile"), "409": error("not_ready")
                    }
                }
            },
            "/v1/textures/{id}/tiles/{level}/{x}/{y}/{file}": {
                "get": {
                    "summary": "One relit tile (its core, no border)",
                    "parameters": relit_tile_params,
                    "responses": {
                        "200": image(&["image/png", "image/jpeg", "image/webp"]),
                        "304": {"description": "If-None-Match matched."},
                        "400": error("bad_light, bad_level, bad_k, bad_quality"),
                        "404": error("not_found, no_such_tile"), "409": error("not_ready"), "503": error("overloaded")
                    }
                }
            },
            "/v1/textures/{id}/tiles/{level}/{x}/{y}/raw": {
                "get": {
                    "summary": "A tile's codes for GPUs: the raw tile form (docs/FORMAT.md §8)",
                    "description": "16-byte header (RLRW, version, bits, planes, groups, stored size, borders), then the \
                        planes unfiltered, 8-bit or u16 little-endian (version 2: a scale and bias per plane after the header). \
                        A model-ladder texture's tile is raw version 3 (docs/FORMAT.md §8.1): rung, basis, each plane's mode, \
                        scale and bias, then every plane of the rung (planes absent or `all` only: 400 bad_planes for a list). \
                        Content-Encoding zstd or gzip as Accept-Encoding \
                        allows; strong ETag per coding, Vary: Accept-Encoding, Cache-Control immutable.",
                    "parameters": raw_params,
                    "responses": {
                        "200": {"description": "The raw tile.", "content": {"application/vnd.relume.raw-tile": {"schema": {"type": "string", "format": "binary"}}}},
                        "304": {"description": "If-None-Match matched."},
                        "400": error("bad_level, bad_planes (also: a planes list on a model-ladder texture)"), "404": error("not_found, no_such_tile, no_such_planes"),
                        "409": error("not_ready"), "503": error("overloaded")
                    }
                }
            },
            "/v1/textures/{id}/normals/{level}/{x}/{file}": {
                "get": {
                    "summary": "A tile's tangent-space normals, as an RGB PNG",
                    "description": "The normal of each texel of the tile core (no border): the capture's stored \
                        photometric-stereo normal when the texture has the normal plane group, else the light \
                        direction maximising its biquadratic (docs/CONVENTIONS.md, Normals; a model-ladder \
                        texture's from its rung-1 fall-back, docs/INTERCHANGE.md §5); the response header \
                        X-Relume-Normals says which (capture or coefficients). Encoded OpenGL-style: \
                        n = 2·rgb − 1, +Y up the image, 8-bit RGB. Strong ETag, Cache-Control immutable.",
                    "parameters": normal_params,
                    "responses": {
                        "200": image(&["image/png"]),
                        "304": {"description": "If-None-Match matched."},
                        "400": error("bad_level"), "404": error("not_found, no_such_tile"),
                        "409": error("not_ready"), "503": error("overloaded")
                    }
                }
            },
            "/v1/textures/{id}/relight/{file}": {
                "get": {
                    "summary": "The relight web format's info.json or a plane's Deep Zoom descriptor",
                    "description": "The texture as a relight web-format folder in the Deep Zoom layout \
                        (docs/INTERCHANGE.md §2), for OpenLIME's rti layer (layout deepzoom1px): info.json \
                        (type ptm, colorspace lrgb, 9 planes, one material from the texture's quantisation, \
                        quality 95; a model-ladder texture: type hsh, colorspace rgb, 27 planes in 9 images, its \
                        material from a pass over every tile) or plane_N.dzi (TileSize = tile side, Overlap = \
                        border). Equal byte for byte to relume export --format relight --layout deepzoom. Strong \
                        ETag, immutable.",
                    "parameters": web_file_params,
                    "responses": {
                        "200": {"description": "The file.", "content": {"application/json": {"schema": {"type": "object"}}, "application/xml": {"schema": {"type": "string"}}}},
                        "304": {"description": "If-None-Match matched."},
                        "404": error("not_found (another file, or info.json of a linear-light texture)"),
                        "409": error("not_ready")
                    }
                }
            },
            "/v1/textures/{id}/relight/{dir}/{level}/{file}": {
                "get": {
                    "summary": "A Deep Zoom tile of a relight web-format plane, as JPEG",
                    "description": "Tile (x, y) of Deep Zoom level `level` of plane image N (stored level \
                        top − level, the stored tile with its border as the overlap), the plane's three \
                        values as JPEG components (no colour transform, no subsampling). Strong ETag, immutable.",
                    "parameters": web_tile_params,
                    "responses": {
                        "200": image(&["image/jpeg"]),
                        "304": {"description": "If-None-Match matched."},
                        "400": error("bad_level"), "404": error("not_found, no_such_tile"),
                        "409": error("not_ready"), "503": error("overloaded")
                    }
                }
            },
            "/": {"get": {"summary": "Home page: the textures, newest first, and an upload drop zone", "responses": page("The page (embedded in the binary).")}},
            "/view/{id}": {"get": {
                "summary": "The WebGL2 viewer of a texture (its errors shown on the page)",
                "parameters": [id()],
                "responses": page("The viewer page; the view lives in the fragment: #light=X,Y,Z&k=K&zoom=Z&x=X&y=Y[&mode=M].")
            }},
            "/web/{file}": {"get": {
                "summary": "The pages' scripts and style (embedded in the binary)",
                "parameters": [path("file", "File name, e.g. viewer.js.", json!({"type": "string"}))],
                "responses": {"200": {"description": "The file (strong ETag, Cache-Control: no-cache)."}, "304": {"description": "If-None-Match matched."}, "404": error("not_found")}
            }},
            "/v1/jobs": {
                "get": {
                    "summary": "List jobs, newest first",
                    "parameters": [
                        query("state", "Only jobs in this state.", json!({"type": "string", "enum": ["queued", "running", "succeeded", "failed"]})),
                        query("limit", "Page size 1..=500 (default 50).", json!({"type": "integer"})),
                        query("cursor", "next_cursor of the previous page.", json!({"type": "string", "format": "uuid"}))
                    ],
                    "responses": {
                        "200": {"description": "A page.", "content": {"application/json": {"schema": {"type": "object", "properties": {
                            "jobs": {"type": "array", "items": {"$ref": "#/components/schemas/Job"}},
                            "next_cursor": {"type": ["string", "null"]}}}}}},
                        "400": error("Bad limit or cursor (bad_paging), unknown state (bad_parameter).")
                    }
                }
            },
            "/v1/jobs/{id}": {
                "get": {
                    "summary": "A fit job",
                    "parameters": [path("id", "Job id.", json!({"type": "string", "format": "uuid"}))],
                    "responses": {"200": {"description": "The job.", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Job"}}}}, "404": error("not_found")}
                }
            },
            "/v1/jobs/{id}/events": {
                "get": {
                    "summary": "A fit job as Server-Sent Events until it ends",
                    "description": "Events named `job` whose data is the Job JSON, one per change (pushed, also from workers in other processes on PostgreSQL); the stream ends after the final state, or after `event_idle` without a change. At most `max_event_streams` per server.",
                    "parameters": [path("id", "Job id.", json!({"type": "string", "format": "uuid"}))],
                    "responses": {"200": {"description": "text/event-stream", "content": {"text/event-stream": {"schema": {"type": "string"}}}}, "404": error("not_found"), "429": error("too_many_streams (Retry-After)")}
                }
            },
            "/healthz": {"get": {"summary": "Liveness", "responses": {"200": {"description": "{\"status\":\"ok\"}"}}}},
            "/readyz": {"get": {"summary": "Readiness: the database answers", "responses": {"200": {"description": "ready"}, "503": error("database_unavailable")}}},
            "/metrics": {"get": {"summary": "Prometheus metrics", "responses": {"200": {"description": "text/plain; version=0.0.4"}}}},
            "/openapi.json": {"get": {"summary": "This document", "responses": {"200": {"description": "OpenAPI 3.1"}}}}
        }
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    /// The upload's error budget (`max_error`, docs/FORMAT.md §5.3) is
    /// documented on the upload and on the listing's option filter, with
    /// its 400 bad_parameter.
    #[test]
    fn documents_max_error_and_its_error() {
        let doc = super::document();
        for method in ["post", "get"] {
            let op = &doc["paths"]["/v1/textures"][method];
            let param = op["parameters"]
                .as_array()
                .unwrap()
                .iter()
                .find(|p| p["name"] == "max_error")
                .unwrap_or_else(|| panic!("{method} /v1/textures lists no max_error"));
            assert_eq!(param["in"], "query");
            let kinds = param["schema"]["oneOf"].as_array().unwrap();
            assert!(kinds.iter().any(|k| k["type"] == "number" && k["minimum"] == 0));
            assert!(kinds.iter().any(|k| k["enum"] == serde_json::json!(["lossless"])));
            let bad = op["responses"]["400"]["description"].as_str().unwrap();
            assert!(
                bad.contains("max_error") && bad.contains("bad_parameter"),
                "{method}: {bad}"
            );
        }
    }

    /// The document against the router's own route table (`http::routes`,
    /// the list the router is built from): the same paths and methods, no
    /// more and no fewer.
    #[test]
    fn documents_exactly_the_routes_the_router_serves() {
        let doc = super::document();
        let documented: BTreeSet<(String, String)> = doc["paths"]
            .as_object()
            .unwrap()
            .iter()
            .flat_map(|(path, ops)| {
                ops.as_object()
                    .unwrap()
                    .keys()
                    .map(move |m| (path.clone(), m.to_ascii_lowercase()))
            })
            .collect();
        let served: BTreeSet<(String, String)> = crate::http::route_table()
            .into_iter()
            .map(|(path, method)| (path.to_string(), method.as_str().to_ascii_lowercase()))
            .collect();
        assert_eq!(
            documented.difference(&served).collect::<Vec<_>>(),
            Vec::<&(String, String)>::new(),
            "documented but not served"
        );
        assert_eq!(
            served.difference(&documented).collect::<Vec<_>>(),
            Vec::<&(String, String)>::new(),
            "served but not documented"
        );
        for (path, method) in &documented {
            let op = &doc["paths"][path][method];
            assert!(op["responses"].is_object(), "{method} {path} has no responses");
            assert!(op["security"].is_array(), "{method} {path} states no security");
        }
        // the scopes stated are those of the access table
        assert_eq!(
            doc["paths"]["/v1/tokens"]["post"]["security"],
            serde_json::json!([{"bearer": ["admin"]}])
        );
        assert_eq!(doc["paths"]["/healthz"]["get"]["security"], serde_json::json!([]));
        assert_eq!(doc["openapi"], "3.1.0");
    }
}
