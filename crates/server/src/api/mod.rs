//! The HTTP transport: parses requests, calls the [`Service`], formats answers. Every failure
//! is an [`ApiError`]; axum's own rejections are avoided by parsing query strings and bodies
//! here, so even a malformed request gets the JSON error body.

use std::sync::Arc;

use axum::extract::DefaultBodyLimit;
use axum::middleware::{self};
use axum::routing::{get, post};
use axum::Router;

mod auth;
mod common;
mod edits;
mod export;
mod files;
mod health;
mod scenes;
mod select;

pub use common::{AppState, MAX_JSON_BODY, OPENAPI_YAML, UNPACK_AT_ONCE};

use auth::{method_not_allowed, no_route, require_key};
use edits::{create_edit, delete_edit, edit_status, list_edits};
use export::{export, export_get};
use files::{download_field, download_ply, download_splat, list_cameras, render_rgb};
use health::{healthz, metrics, openapi, readyz};
use scenes::{cancel_scene, delete_scene, list_scenes, scene_status, upload_scene};
use select::{cluster_ids, segment, select_get, select_post};

pub fn router(state: Arc<AppState>) -> Router {
    let protected = Router::new()
        .route("/metrics", get(metrics))
        .route("/openapi.yaml", get(openapi))
        .route("/scenes", get(list_scenes).post(upload_scene))
        .route("/scenes/{id}", get(scene_status).delete(delete_scene))
        .route("/scenes/{id}/cancel", post(cancel_scene))
        .route("/scenes/{id}/field", get(download_field))
        .route("/scenes/{id}/cameras", get(list_cameras))
        .route("/scenes/{id}/edits", get(list_edits).post(create_edit))
        .route(
            "/scenes/{id}/edits/{eid}",
            get(edit_status).delete(delete_edit),
        )
        // What a scene and each of its kept edits both answer, declared once.
        .nest("/scenes/{id}", target_routes())
        .nest("/scenes/{id}/edits/{eid}", target_routes())
        .route_layer(middleware::from_fn_with_state(state.clone(), require_key));
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        // The viewer's pages and files: no data in them, so no key (the page sends it).
        .merge(crate::web::routes())
        .merge(protected)
        .fallback(no_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(MAX_JSON_BODY))
        .with_state(state)
}

/// The routes of a [`Target`]: mounted under `/scenes/{id}` and `/scenes/{id}/edits/{eid}`.
fn target_routes() -> Router<Arc<AppState>> {
    Router::new()
        .route("/select", get(select_get).post(select_post))
        .route("/segment", post(segment))
        .route("/ply", get(download_ply))
        .route("/splat", get(download_splat))
        .route("/cluster-ids", get(cluster_ids))
        .route("/render", get(render_rgb))
        .route("/export", get(export_get).post(export))
}

/// A distributed-mode worker's routes: health, readiness and metrics; everything else is an
/// api replica's (404 here).
pub fn worker_router(state: Arc<AppState>) -> Router {
    let protected = Router::new()
        .route("/metrics", get(metrics))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_key));
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .merge(protected)
        .fallback(no_route)
        .method_not_allowed_fallback(method_not_allowed)
        .with_state(state)
}

#[cfg(test)]
mod tests;

#[doc(hidden)]
pub mod fuzzing;
