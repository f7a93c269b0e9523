//! Liveness, readiness, metrics and the OpenAPI document.

use axum::extract::State;
use axum::http::{header, HeaderMap};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::json;

use crate::error::ApiError;
use crate::metrics::Snapshot;

use super::auth::has_key;
use super::common::*;

pub(super) async fn healthz() -> Json<serde_json::Value> {
    Json(json!({"status": "ok"}))
}

pub(super) async fn readyz(
    State(st): St,
    headers: HeaderMap,
) -> Result<Json<serde_json::Value>, ApiError> {
    let s = &st.service;
    // The encoder's error names its model file; that is for the key holder (and the log).
    let details = has_key(&st, &headers);
    if s.shutdown.load(std::sync::atomic::Ordering::SeqCst) {
        return Err(ApiError::ShuttingDown);
    }
    // A replica that cannot reach its shared store refuses every write: not ready (it still
    // answers the scenes it holds in memory to whoever asks).
    if !s.backing.available() {
        return Err(ApiError::StoreUnavailable(format!(
            "the shared store ({}) is not connected: writes are refused until it is back; \
             scenes resident here are still answered",
            s.backing.kind()
        )));
    }
    let (waiting, capacity) = {
        let s = s.clone();
        blocking(move || Ok::<_, ApiError>(s.queue_depth())).await?
    };
    Ok(Json(json!({
        "status": "ready",
        "backend": s.backend_name(),
        "text_encoder": match s.encoder_status() {
            Ok(list) => json!({
                "available": true,
                "models": list.iter().map(|(name, dim)| json!({"name": name, "dim": dim})).collect::<Vec<_>>(),
            }),
            Err(e) if details => json!({"available": false, "error": e}),
            Err(_) => json!({
                "available": false,
                "error": "the text encoder did not open; the cause is in the server log and in /readyz with the API key",
            }),
        },
        "preprocess": match s.preprocess_status() {
            Ok(p) => json!({"available": true, "sam": p.sam, "masks_per_prompt": p.masks_per_prompt,
                "backend": p.backend, "execution_provider": p.execution_provider,
                "clip_image": p.clip_image, "points_per_side": p.points_per_side,
                "crop_layers": p.crop_layers}),
            Err(e) if details => json!({"available": false, "error": e}),
            Err(_) => json!({"available": false, "error": "preprocessing is unavailable; the cause is in the server log and in /readyz with the API key"}),
        },
        "queue": {"waiting": waiting, "capacity": capacity},
        "store": {"kind": s.backing.kind(), "available": s.backing.available()},
    })))
}

pub(super) async fn metrics(State(st): St) -> Response {
    let s = &st.service;
    let (by_state, bytes, gaussians) = s.census();
    let by_state: Vec<(&'static str, usize)> = by_state.into_iter().collect();
    let (queue_depth, queue_capacity) = {
        let s = s.clone();
        blocking(move || Ok::<_, ApiError>(s.queue_depth()))
            .await
            .unwrap_or((0, 0))
    };
    let body = s.metrics.render(&Snapshot {
        queue_depth,
        queue_capacity,
        scenes_by_state: &by_state,
        resident_bytes: bytes,
        resident_gaussians: gaussians,
        work_running: st.work.running(),
        work_pending: st.work.pending(),
        stale_jobs_removed: s.backing.stale_jobs_removed(),
    });
    ([(header::CONTENT_TYPE, crate::metrics::CONTENT_TYPE)], body).into_response()
}

pub(super) async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}
