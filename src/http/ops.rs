//! Operational routes: liveness, readiness (the database answers), Prometheus
//! metrics and the OpenAPI document.

use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::json;

use super::error::ApiError;
use super::metrics::CacheStats;
use super::AppState;

/// `GET /healthz`: the process is up.
pub async fn healthz() -> Response {
    Json(json!({"status": "ok"})).into_response()
}

/// `GET /readyz`: the metadata database answers.
pub async fn readyz(State(state): State<Arc<AppState>>) -> Result<Response, ApiError> {
    match state.meta().ping().await {
        Ok(()) => Ok(Json(json!({"status": "ready", "database": state.meta().backend()})).into_response()),
        Err(e) => Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "database_unavailable",
            e.to_string(),
        )),
    }
}

/// `GET /metrics`: Prometheus text format. When the database does not answer,
/// the job gauges are left out and `relume_database_up` is 0 (the process's
/// own metrics are still worth scraping), instead of reporting zero jobs.
pub async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    let jobs = match state.meta().count_jobs().await {
        Ok(counts) => Some(counts),
        Err(e) => {
            tracing::warn!(error = %e, "metrics: counting jobs failed");
            None
        }
    };
    let c = &state.caches;
    let caches: [&dyn CacheStats; 5] = [&c.index, &c.tiles, &c.decoded, &c.relit, &*c.spares];
    let text = state.metrics.render(jobs.as_deref(), &caches, state.cpu.stats());
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")],
        text,
    )
        .into_response()
}

/// `GET /openapi.json`.
pub async fn openapi() -> Response {
    Json(super::openapi::document()).into_response()
}
