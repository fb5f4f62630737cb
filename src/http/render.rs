//! Relit responses, the one path of `/relight` and relit tiles: a plan
//! (`relit::plan`), the relit-response cache, the tiles claimed from the tile
//! source (`source`, single flight), then one CPU task that reads (from a
//! local file) and decodes the tiles this request leads, relights, encodes
//! (`relit::encode_plan`) and hashes the ETag, timing each stage for
//! `/metrics` (`metrics::RelitStages`). A request that decoded a tile
//! then has the next spare core buffer made (`relit::SparePlanes`) on a
//! blocking thread, after its response is computed.
//!
//! The light is snapped to a grid of 10⁻⁶ per component ([`LightKey`]) before
//! relighting, so that the response is a function of the cache key: two
//! requests within 10⁻⁶ (about 0.00006°) of each other get the same bytes, and
//! the `X-Relume-Light` header says which light was used.

use std::sync::Arc;
use std::time::Instant;

use axum::http::HeaderMap;
use axum::response::Response;

use super::caching::{cached_response, etag_of};
use super::error::{cpu_error, ApiError};
use super::metrics::{RelitPath, RelitStage};
use super::{AppState, CachedBody, OpenArchive, RelitKey, ResponseKey, X_RELUME_LEVEL, X_RELUME_LIGHT};
use crate::codec::image_out::OutputFormat;
use crate::model::{LightDir, ModelError};
use crate::relit::ladder::PlacedTile;
use crate::relit::{self, RelightPlan, RelitError};

/// The relit response of `plan` (200 or 304), from the relit cache or computed.
pub async fn relit(
    state: &Arc<AppState>,
    open: Arc<OpenArchive>,
    plan: RelightPlan,
    light: &LightDir,
    k: f32,
    format: OutputFormat,
    headers: &HeaderMap,
) -> Result<Response, ApiError> {
    let key = RelitKey {
        texture: open.texture,
        plan,
        light: LightKey::of(light),
        k: k.to_bits(),
        format,
    };
    if let Some(body) = state.caches.relit.get(&ResponseKey::Relit(key)) {
        return Ok(relit_response(headers, &body, &key));
    }
    let light = key.light.light()?;
    let tiles = relit::tiles_under(&open.index.manifest, plan.source);
    if open.index.manifest.is_ladder() {
        return ladder_relit(state, open, plan, &light, k, format, headers, key, &tiles).await;
    }
    let started = Instant::now();
    let claimed = super::source::claim(state, &open, plan.level, &tiles).await?;
    let claim = started.elapsed();
    let decodes = claimed.decodes();
    let one_tile = tiles.len() == 1;
    let stages_of = state.clone();
    // One CPU task from stored bytes to the response body, its ETag included
    // (hashing the image is CPU work too, and each hand-over between threads
    // costs a wake-up, dearest on a loaded machine).
    let queued = Instant::now();
    let task = move || -> Result<CachedBody, RelitError> {
        let start = Instant::now();
        let queue = start - queued;
        let cores = claimed.decode(&open.index)?;
        let decode = start.elapsed();
        let cores: Vec<&relit::TileCore> = cores.iter().map(|c| &**c).collect();
        let m = &open.index.manifest;
        let encode_start = Instant::now();
        let (encoded, relight) = relit::encode_plan_timed(
            &cores,
            &plan,
            &open.index.quant_params(),
            &light,
            k,
            m.value_space,
            format,
        )?;
        let encode = encode_start.elapsed().saturating_sub(relight);
        let hash_start = Instant::now();
        let body = cached_body(encoded);
        let times = [claim, queue, decode, relight, encode, hash_start.elapsed()];
        record_stages(&stages_of, decodes, times);
        Ok(body)
    };
    let body = run_task(state, one_tile, task).await;
    // The next spare core buffer is made now that this response is computed,
    // on a blocking thread: off this request's path (`relit::SparePlanes`).
    if decodes && state.caches.spares.wants_refill() {
        let spares = state.caches.spares.clone();
        tokio::task::spawn_blocking(move || spares.refill());
    }
    Ok(keep_and_answer(state, headers, key, body??))
}

/// The body of an encoded relit image with its ETag (computed on the CPU
/// task: hashing the image is CPU work too).
fn cached_body(encoded: Vec<u8>) -> CachedBody {
    CachedBody {
        etag: etag_of(&encoded),
        bytes: encoded.into(),
    }
}

/// Keeps a computed relit body in the relit cache and answers with it.
fn keep_and_answer(state: &AppState, headers: &HeaderMap, key: RelitKey, body: CachedBody) -> Response {
    let body = Arc::new(body);
    state.caches.relit.insert(
        ResponseKey::Relit(key),
        body.clone(),
        body.bytes.len() as u64 + 256,
    );
    relit_response(headers, &body, &key)
}

/// A ladder texture's relit response (docs/FORMAT.md §9): its tiles claimed
/// from the tile source as cores are (decoded cache, single flight), the led
/// ones read and decoded on the response's one CPU task, then relit and
/// encoded there, each stage timed as the biquadratic path's.
#[allow(clippy::too_many_arguments)]
async fn ladder_relit(
    state: &Arc<AppState>,
    open: Arc<OpenArchive>,
    plan: RelightPlan,
    light: &LightDir,
    k: f32,
    format: OutputFormat,
    headers: &HeaderMap,
    key: RelitKey,
    tiles: &[(u32, u32)],
) -> Result<Response, ApiError> {
    let started = Instant::now();
    let claimed = super::source::claim::<PlacedTile>(state, &open, plan.level, tiles).await?;
    let claim = started.elapsed();
    let decodes = claimed.decodes();
    let light = *light;
    let stages_of = state.clone();
    let queued = Instant::now();
    let task = move || -> Result<CachedBody, RelitError> {
        let start = Instant::now();
        let queue = start - queued;
        let placed = claimed.decode(&open.index)?;
        let decode = start.elapsed();
        let relight_start = Instant::now();
        let image = relit::ladder::ladder_plan_image(&placed, &plan, &light, k);
        let relight = relight_start.elapsed();
        let encode_start = Instant::now();
        let encoded = crate::codec::image_out::encode(&image, open.index.manifest.value_space, format)?;
        let encode = encode_start.elapsed();
        let hash_start = Instant::now();
        let body = cached_body(encoded);
        let times = [claim, queue, decode, relight, encode, hash_start.elapsed()];
        record_stages(&stages_of, decodes, times);
        Ok(body)
    };
    let body = run_task(state, tiles.len() == 1, task).await??;
    Ok(keep_and_answer(state, headers, key, body))
}

/// Runs a relit response's one CPU task: a relit tile's is short, so in
/// place on this worker (`CpuPool::run_short`); a larger one on the pool.
async fn run_task(
    state: &AppState,
    one_tile: bool,
    task: impl FnOnce() -> Result<CachedBody, RelitError> + Send + 'static,
) -> Result<Result<CachedBody, RelitError>, ApiError> {
    if one_tile {
        state.cpu.run_short(task).await
    } else {
        state.cpu.run(task).await
    }
    .map_err(|e| cpu_error(&e, state.config.retry_after_secs))
}

/// Adds a computed relit response's stage times (claim, queue, decode,
/// relight, encode, hash) to `/metrics`, on the cold path when it decoded a
/// tile.
fn record_stages(state: &AppState, decoded_a_tile: bool, times: [std::time::Duration; 6]) {
    let path = if decoded_a_tile {
        RelitPath::Cold
    } else {
        RelitPath::Decoded
    };
    let stages: [(RelitStage, std::time::Duration); 6] =
        std::array::from_fn(|i| (RelitStage::ALL[i], times[i]));
    state.metrics.relit.record(path, &stages);
}

/// The relit image response (200 or 304), naming the light and level used.
fn relit_response(headers: &HeaderMap, body: &CachedBody, key: &RelitKey) -> Response {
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

/// Steps per unit of a light component in [`LightKey`].
pub const LIGHT_STEPS: f64 = 1e6;

/// A light direction quantised to 10⁻⁶ per component: the cache key of relit
/// responses, and the light they are computed with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LightKey {
    x: i32,
    y: i32,
    z: i32,
}

impl LightKey {
    pub fn of(light: &LightDir) -> LightKey {
        let q = |v: f64| (v.clamp(-1.0, 1.0) * LIGHT_STEPS).round() as i32;
        LightKey {
            x: q(light.x),
            y: q(light.y),
            z: q(light.z),
        }
    }

    /// The (normalised) light this key stands for.
    pub fn light(&self) -> Result<LightDir, ModelError> {
        LightDir::new(
            self.x as f64 / LIGHT_STEPS,
            self.y as f64 / LIGHT_STEPS,
            self.z as f64 / LIGHT_STEPS,
        )
    }
}

/// The light the server relights with for a requested light.
pub fn snap_light(light: &LightDir) -> Result<LightDir, ModelError> {
    LightKey::of(light).light()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn light_keys_quantise_and_snap() {
        // Components far from a grid boundary (0.6, 0, 0.8), moved by 2e-7.
        let a = LightDir::parse("0.6,0,0.8").unwrap();
        let b = LightDir::new(a.x + 2e-7, a.y - 2e-7, a.z).unwrap();
        assert_eq!(LightKey::of(&a), LightKey::of(&b));
        assert_eq!(
            LightKey::of(&a),
            LightKey {
                x: 600_000,
                y: 0,
                z: 800_000
            }
        );
        let c = LightDir::parse("0.61,0,0.8").unwrap();
        assert_ne!(LightKey::of(&a), LightKey::of(&c));
        let s = snap_light(&a).unwrap();
        assert!((s.x - a.x).abs() < 2e-6 && (s.y - a.y).abs() < 2e-6 && (s.z - a.z).abs() < 2e-6);
        assert_eq!(
            snap_light(&LightDir::parse("0,0,1").unwrap()).unwrap(),
            LightDir::new(0.0, 0.0, 1.0).unwrap()
        );
    }
}
