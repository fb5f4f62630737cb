//! `GET /v1/textures/{id}/relight`: a relit region at a requested size (see
//! `render` for how level, region and size are decided). Responses are cached
//! by [`super::RelitKey`] and carry strong ETags.

use std::sync::Arc;

use axum::extract::{Path, RawQuery, State};
use axum::http::HeaderMap;
use axum::response::Response;

use super::error::{cpu_error, ApiError};
use super::params::{parse_format, parse_k, parse_light, parse_region, parse_size, QueryMap};
use super::render::{self, LightKey};
use super::textures::ready_archive;
use super::tiles::{cached_response, etag_of};
use super::{AppState, CachedBody, RelitKey, X_RELUME_LEVEL, X_RELUME_LIGHT};

/// The relit image response (200 or 304), naming the light and level used.
pub(crate) fn relit_response(headers: &HeaderMap, body: &CachedBody, key: &RelitKey) -> Response {
    let light = key
        .light
        .light()
        .map(|l| format!("{},{},{}", l.x, l.y, l.z))
        .unwrap_or_default();
    cached_response(
        headers,
        body,
        key.format.content_type(),
        &[
            (X_RELUME_LIGHT, light),
            (X_RELUME_LEVEL, key.plan.level.to_string()),
        ],
    )
}

pub async fn relight(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let q = QueryMap::parse(raw.as_deref());
    let light = parse_light(q.get("light"))?;
    let size = parse_size(q.get("level"), q.get("width"), q.get("height"))?;
    let region = parse_region(q.get("region"))?;
    let k = parse_k(q.get("k"))?;
    let format = parse_format(q.get("format"), q.get("quality"))?;
    let open = ready_archive(&state, &id).await?;
    let plan = render::plan(&open.index.manifest, region, size, &state.config.relight)?;
    let key = RelitKey {
        texture: open.texture,
        plan,
        light: LightKey::of(&light),
        k: k.to_bits(),
        format,
    };
    if let Some(body) = state.caches.relit.get(&key) {
        return Ok(relit_response(&headers, &body, &key));
    }
    let space = open.index.manifest.value_space;
    let encoded = state
        .cpu
        .run(move || -> Result<Vec<u8>, render::RenderError> {
            let light = key.light.light()?;
            let image = render::render(&open.index, &open.source, &plan, &light, k)?;
            render::encode(&image, space, format)
        })
        .await
        .map_err(|e| cpu_error(&e, state.config.retry_after_secs))??;
    let body = Arc::new(CachedBody {
        etag: etag_of(&encoded),
        bytes: encoded.into(),
    });
    state
        .caches
        .relit
        .insert(key, body.clone(), body.bytes.len() as u64 + 256);
    Ok(relit_response(&headers, &body, &key))
}
