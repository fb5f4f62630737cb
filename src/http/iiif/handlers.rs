//! The `/iiif/3/` routes. Every answer, errors included, carries
//! `Access-Control-Allow-Origin: *` (IIIF viewers load images from other
//! origins); errors are IIIF-style plain text (`http::error::plain_text`).
//! Texture access goes through `textures::ready_archive`, the read path of
//! `/relight`, behind the same middleware.

use std::sync::Arc;

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode, Uri};
use axum::response::{IntoResponse, Response};

use super::identifier::ImageId;
use super::request::{self, Format, ImageRequest, OutputLimits, Quality};
use super::{info, pixels, presentation};
use crate::codec::image_out::{self, OutputFormat, DEFAULT_JPEG_QUALITY};
use crate::http::caching::{cached_response, etag_of};
use crate::http::error::{cpu_error, plain_text, ApiError};
use crate::http::render::snap_light;
use crate::http::textures::ready_archive;
use crate::http::{AppState, CachedBody, OpenArchive, X_RELUME_LEVEL, X_RELUME_LIGHT};
use crate::relit::{self, RelightPlan, RelitError};

/// The JSON-LD context of info.json as a Link header, sent with plain JSON.
const CONTEXT_LINK: &str = "<http://iiif.io/api/image/3/context.json>;\
    rel=\"http://www.w3.org/ns/json-ld#context\";type=\"application/ld+json\"";

fn with_cors(mut response: Response) -> Response {
    response
        .headers_mut()
        .insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, HeaderValue::from_static("*"));
    response
}

fn finish(result: Result<Response, ApiError>) -> Response {
    with_cors(result.unwrap_or_else(plain_text))
}

fn json_response(headers: &HeaderMap, doc: &serde_json::Value) -> Response {
    // JSON-LD only when the client asks for it (Image API 3.0 §5), else plain JSON.
    let ld = headers
        .get_all(header::ACCEPT)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .any(|v| v.contains("application/ld+json"));
    let content_type = if ld { info::JSON_LD } else { "application/json" };
    let mut response = doc.to_string().into_response();
    let h = response.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    // the id is built from these headers: a shared cache must not mix them
    h.insert(
        header::VARY,
        HeaderValue::from_static("Accept, Host, X-Forwarded-Host, X-Forwarded-Proto"),
    );
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    response
}

/// `GET /iiif/3/{identifier}/info.json`.
pub async fn info_json(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    uri: Uri,
) -> Response {
    finish(
        async {
            let id = ImageId::parse(&id)?;
            let open = ready_archive(&state, &id.texture.to_string()).await?;
            let base = info::base_url(&headers, &uri);
            let limits = OutputLimits::of(&state.config.relight);
            let doc = info::document(&open.index.manifest, &id, &base, &limits);
            let mut response = json_response(&headers, &doc);
            let plain_json = response.headers()[header::CONTENT_TYPE] == "application/json";
            let h = response.headers_mut();
            h.insert(
                header::LINK,
                HeaderValue::from_static("<http://iiif.io/api/image/3/level2.json>;rel=\"profile\""),
            );
            if plain_json {
                // plain JSON names its JSON-LD context in a header (§5.1)
                h.append(header::LINK, HeaderValue::from_static(CONTEXT_LINK));
            }
            Ok::<_, ApiError>(response)
        }
        .await,
    )
}

/// `GET /iiif/3/{identifier}`: 303 to its info.json.
pub async fn redirect(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    uri: Uri,
) -> Response {
    finish(
        async {
            let id = ImageId::parse(&id)?;
            ready_archive(&state, &id.texture.to_string()).await?;
            let location = format!(
                "{}/info.json",
                info::service_url(&info::base_url(&headers, &uri), &id)
            );
            let mut response = StatusCode::SEE_OTHER.into_response();
            if let Ok(v) = HeaderValue::from_str(&location) {
                response.headers_mut().insert(header::LOCATION, v);
            }
            Ok::<_, ApiError>(response)
        }
        .await,
    )
}

/// `GET /iiif/3/{identifier}/manifest.json`: the Presentation API 3 manifest.
pub async fn manifest(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    headers: HeaderMap,
    uri: Uri,
) -> Response {
    finish(
        async {
            let id = ImageId::parse(&id)?;
            let open = ready_archive(&state, &id.texture.to_string()).await?;
            let base = info::base_url(&headers, &uri);
            let doc = presentation::document(&open.index.manifest, &id, &base)?;
            let mut response = json_response(&headers, &doc);
            // the Presentation context for JSON-LD clients
            if response.headers()[header::CONTENT_TYPE] != "application/json" {
                response.headers_mut().insert(
                    header::CONTENT_TYPE,
                    HeaderValue::from_static(
                        "application/ld+json;profile=\"http://iiif.io/api/presentation/3/context.json\"",
                    ),
                );
            }
            Ok::<_, ApiError>(response)
        }
        .await,
    )
}

fn output_format(format: Format) -> OutputFormat {
    match format {
        Format::Jpg => OutputFormat::Jpeg {
            quality: DEFAULT_JPEG_QUALITY,
        },
        Format::Png => OutputFormat::Png8,
        Format::Webp => OutputFormat::Webp,
    }
}

/// `GET /iiif/3/{identifier}/{region}/{size}/{rotation}/{quality}.{format}`.
pub async fn image(
    State(state): State<Arc<AppState>>,
    Path((id, region, size, rotation, file)): Path<(String, String, String, String, String)>,
    headers: HeaderMap,
    uri: Uri,
) -> Response {
    finish(
        async {
            let id = ImageId::parse(&id)?;
            let request = request::parse_request(&region, &size, &rotation, &file)?;
            let open = ready_archive(&state, &id.texture.to_string()).await?;
            let m = &open.index.manifest;
            let region = request::resolve_region(request.region, m.width, m.height)?;
            let limits = OutputLimits::of(&state.config.relight);
            let out = request::resolve_size(request.size, region, &limits)?;
            let canonical = format!(
                "<{}/{}>;rel=\"canonical\"",
                info::service_url(&info::base_url(&headers, &uri), &id),
                request::canonical(&request, region, out, (m.width, m.height))
            );
            let plan = request::plan(m, region, out, &state.config.relight)?;
            let format = output_format(request.format);
            let plain = request.rotation.is_identity() && request.quality != Quality::Gray;
            let mut response = if plain {
                // exactly the /relight response of this plan: same cache, same bytes
                crate::http::render::relit(&state, open, plan, &id.light, id.k, format, &headers).await?
            } else {
                transformed(&state, open, plan, &id, &request, format, &headers).await?
            };
            if let Ok(v) = HeaderValue::from_str(&canonical) {
                response.headers_mut().insert(header::LINK, v);
            }
            Ok::<_, ApiError>(response)
        }
        .await,
    )
}

/// Where a transformed answer's samples come from.
enum Source {
    /// A biquadratic texture's decoded cores (the shared cache, single flight).
    Cores(crate::http::source::Claimed),
    /// A model-ladder texture's tiles (the shared decoded cache).
    Ladder(crate::http::source::Claimed<crate::relit::ladder::PlacedTile>),
}

/// A gray, mirrored or rotated answer: the plan's 8-bit samples through the
/// same tile source and CPU pool as every relit response, then `pixels`.
/// Not kept in the relit cache (its key has no place for the transform);
/// clients and proxies cache it by its strong ETag.
async fn transformed(
    state: &Arc<AppState>,
    open: Arc<OpenArchive>,
    plan: RelightPlan,
    id: &ImageId,
    request: &ImageRequest,
    format: OutputFormat,
    headers: &HeaderMap,
) -> Result<Response, ApiError> {
    let light = snap_light(&id.light)?;
    let (k, rotation, gray) = (id.k, request.rotation, request.quality == Quality::Gray);
    let tiles = relit::tiles_under(&open.index.manifest, plan.source);
    // the plan's 8-bit samples from the decoded tiles, as its /relight response
    let source = if open.index.manifest.is_ladder() {
        Source::Ladder(crate::http::source::claim(state, &open, plan.level, &tiles).await?)
    } else {
        Source::Cores(crate::http::source::claim(state, &open, plan.level, &tiles).await?)
    };
    let encoded = state
        .cpu
        .run(move || -> Result<Vec<u8>, RelitError> {
            let space = open.index.manifest.value_space;
            let mut rgb = match source {
                Source::Cores(claimed) => {
                    let cores = claimed.decode(&open.index)?;
                    let cores: Vec<&relit::TileCore> = cores.iter().map(|c| &**c).collect();
                    relit::rgb8_plan(&cores, &plan, &open.index.quant_params(), &light, k, space)
                }
                Source::Ladder(claimed) => {
                    let placed = claimed.decode(&open.index)?;
                    let image = relit::ladder::ladder_plan_image(&placed, &plan, &light, k);
                    crate::codec::image_out::to_u8(&image, space)
                }
            };
            if gray {
                pixels::to_gray(&mut rgb);
            }
            let (rgb, w, h) = pixels::mirror_rotate(
                &rgb,
                plan.width,
                plan.height,
                rotation.mirror,
                rotation.quarter_turns,
            );
            Ok(image_out::encode_rgb8(&rgb, w, h, format)?)
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    let body = CachedBody {
        etag: etag_of(&encoded),
        bytes: encoded.into(),
    };
    Ok(cached_response(
        headers,
        &body,
        format.content_type(),
        &[
            (X_RELUME_LIGHT, format!("{},{},{}", light.x, light.y, light.z)),
            (X_RELUME_LEVEL, plan.level.to_string()),
        ],
    ))
}
