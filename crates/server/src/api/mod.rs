//! The HTTP transport: parses requests, calls the [`Service`], formats answers. Every failure
//! is an [`ApiError`]; axum's own rejections are avoided by parsing query strings and bodies
//! here, so even a malformed request gets the JSON error body.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, State};
use axum::http::{header, HeaderMap, HeaderValue};
use axum::middleware::{self};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use serde_json::json;
use tokio::sync::Semaphore;

use lightsplat_core::scene::FeatureEncoder;

use lightsplat_core::cancel::Cancel;

use crate::error::ApiError;
use crate::service::Service;
use crate::store;
use crate::work::WorkGate;

mod auth;
mod edits;
mod export;
mod files;
mod health;
mod scenes;
mod select;

use auth::*;
use edits::*;
use export::*;
use files::*;
use health::*;
use scenes::*;
use select::*;

/// Largest JSON request body (select with an embedding, segment with many classes).
pub const MAX_JSON_BODY: usize = 16 << 20;

pub struct AppState {
    pub service: Arc<Service>,
    /// Bearer token required on every route but /healthz, /readyz and the viewer's files.
    pub api_key: Option<Vec<u8>>,
    pub max_upload: u64,
    /// The budget of whole-scene work (edits, exports, segmentations, renders, `.splat`).
    pub work: WorkGate,
    /// Uploads being unpacked now ([`UNPACK_AT_ONCE`]); the others wait with their body staged.
    pub unpacking: Arc<Semaphore>,
}

/// How many uploads unpack at once: unpacking is disk and inflate work, and many at once only
/// share the disk while each holds its staged bytes longer.
pub const UNPACK_AT_ONCE: usize = 2;

type St = State<Arc<AppState>>;

pub const OPENAPI_YAML: &str = include_str!("../../../../openapi.yaml");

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

fn scene_id(id: &str) -> Result<&str, ApiError> {
    if store::valid_id(id) {
        Ok(id)
    } else {
        Err(ApiError::NotFound(format!("no scene {id:?}")))
    }
}

/// A scene, or one of its kept edits: what the query, render and export routes work on.
#[derive(Clone)]
struct Target {
    id: String,
    eid: Option<String>,
}

impl Target {
    /// From the path parameters `{id}` and, on `/scenes/{id}/edits/{eid}/...`, `{eid}`.
    fn from_path(params: HashMap<String, String>) -> Result<Target, ApiError> {
        let id = params.get("id").map(String::as_str).unwrap_or_default();
        let id = scene_id(id)?.to_string();
        let eid = match params.get("eid") {
            None => None,
            Some(e) if store::valid_id(e) => Some(e.clone()),
            Some(e) => {
                return Err(ApiError::NotFound(format!(
                    "scene {id:?} has no edit {e:?}"
                )))
            }
        };
        Ok(Target { id, eid })
    }

    /// The download name of its files: `<id>` or `<id>-<eid>`.
    fn stem(&self) -> String {
        match &self.eid {
            None => self.id.clone(),
            Some(e) => format!("{}-{e}", self.id),
        }
    }

    /// Whether the scene (or the edit) was deleted (asking a shared store whether the edit is
    /// still there: blocking).
    fn gone(&self, service: &Service) -> bool {
        !service.contains(&self.id)
            || self
                .eid
                .as_deref()
                .is_some_and(|e| service.edit(&self.id, e).is_err())
    }

    fn not_found(&self) -> ApiError {
        match &self.eid {
            None => ApiError::NotFound(format!("no scene {:?}", self.id)),
            Some(e) => ApiError::NotFound(format!("scene {:?} has no edit {e:?}", self.id)),
        }
    }

    /// A request's outcome, with a deletion that raced it settled: when the scene or edit
    /// was deleted while the request read its files, a failure is that deletion's 404 (the
    /// files vanished under the request), never a 500.
    async fn settle<T>(&self, st: &AppState, result: Result<T, ApiError>) -> Result<T, ApiError> {
        match result {
            Err(e) if e.status().is_server_error() => {
                let (service, target) = (st.service.clone(), self.clone());
                match blocking(move || Ok::<_, ApiError>(target.gone(&service))).await {
                    Ok(true) => Err(self.not_found()),
                    _ => Err(e),
                }
            }
            r => r,
        }
    }
}

fn links(id: &str) -> serde_json::Value {
    json!({
        "self": format!("/scenes/{id}"),
        "cancel": format!("/scenes/{id}/cancel"),
        "select": format!("/scenes/{id}/select"),
        "segment": format!("/scenes/{id}/segment"),
        "field": format!("/scenes/{id}/field"),
        "ply": format!("/scenes/{id}/ply"),
        "splat": format!("/scenes/{id}/splat"),
        "cameras": format!("/scenes/{id}/cameras"),
        "cluster_ids": format!("/scenes/{id}/cluster-ids"),
        "render": format!("/scenes/{id}/render"),
        "view": format!("/scenes/{id}/view"),
        "export": format!("/scenes/{id}/export"),
        "edits": format!("/scenes/{id}/edits"),
    })
}

fn edit_links(id: &str, eid: &str) -> serde_json::Value {
    let base = format!("/scenes/{id}/edits/{eid}");
    json!({
        "self": base,
        "scene": format!("/scenes/{id}"),
        "select": format!("{base}/select"),
        "segment": format!("{base}/segment"),
        "ply": format!("{base}/ply"),
        "splat": format!("{base}/splat"),
        "cluster_ids": format!("{base}/cluster-ids"),
        "render": format!("{base}/render"),
        "export": format!("{base}/export"),
    })
}

fn parse_query<T: serde::de::DeserializeOwned>(raw: Option<String>) -> Result<T, ApiError> {
    serde_urlencoded::from_str(raw.as_deref().unwrap_or(""))
        .map_err(|e| ApiError::BadRequest(format!("query string: {e}")))
}

fn parse_json<T: serde::de::DeserializeOwned>(body: &Bytes) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| ApiError::BadRequest(format!("JSON body: {e}")))
}

/// Runs `f` on the blocking pool: everything that touches the disk, a shared store or a
/// field load goes through here, never on an async worker thread.
async fn blocking<T, E>(f: impl FnOnce() -> Result<T, E> + Send + 'static) -> Result<T, ApiError>
where
    T: Send + 'static,
    E: Into<ApiError> + Send + 'static,
{
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::Internal(format!("request task failed: {e}")))?
        .map_err(Into::into)
}

/// A record as the API shows it: the record's fields plus `links`.
fn record_json(r: &store::SceneRecord) -> Result<serde_json::Value, ApiError> {
    let mut v = serde_json::to_value(r)
        .map_err(|e| ApiError::Internal(format!("serializing scene {}: {e}", r.id)))?;
    v["links"] = links(&r.id);
    Ok(v)
}

/// The `encoder` of a JSON answer: `{name, dim}`, null for an embedding query.
fn encoder_json(encoder: Option<&FeatureEncoder>) -> serde_json::Value {
    encoder.map_or(
        serde_json::Value::Null,
        |e| json!({"name": e.name, "dim": e.dim}),
    )
}

/// Sets `headers` on `r`. Header values are visible ASCII: anything else is replaced.
fn set_headers(r: &mut Response, headers: &[(&'static str, String)]) {
    for (k, v) in headers {
        let ascii: String = v
            .chars()
            .map(|c| {
                if c.is_ascii_graphic() || c == ' ' {
                    c
                } else {
                    '?'
                }
            })
            .collect();
        if let Ok(v) = HeaderValue::from_str(&ascii) {
            r.headers_mut().insert(*k, v);
        }
    }
}

/// `X-LightSplat-Encoder` (the encoder of a text query) and `X-LightSplat-Warning`.
fn query_header_list(
    encoder: Option<&FeatureEncoder>,
    warning: Option<&str>,
) -> Vec<(&'static str, String)> {
    let mut out = Vec::new();
    if let Some(e) = encoder {
        out.push(("x-lightsplat-encoder", e.name.clone()));
    }
    if let Some(w) = warning {
        out.push(("x-lightsplat-warning", w.to_string()));
    }
    out
}

/// [`query_header_list`], on every format.
fn query_headers(r: &mut Response, encoder: Option<&FeatureEncoder>, warning: Option<&str>) {
    set_headers(r, &query_header_list(encoder, warning));
}

fn binary(bytes: Vec<u8>, headers: &[(&'static str, String)]) -> Response {
    let mut r = ([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response();
    set_headers(&mut r, headers);
    r
}

/// PLY has no registered media type: answered as bytes, with an attachment name.
const PLY_TYPE: &str = "application/octet-stream";

/// A path removed when dropped: what whole-scene work wrote, gone on every way out (once
/// the finished file is open, removing its name frees it when the download ends).
/// Headers of an answer, as (name, value).
type AnswerHeaders = Vec<(&'static str, String)>;

/// Runs `write` as whole-scene work ([`WorkGate::run`]): it writes a file to the staging path
/// it is given and returns the answer's headers; the work then opens the file and removes its
/// name, and the open file is streamed. A failed or abandoned request leaves nothing in
/// `staging/`: the writers remove partial files, the work removes the rest.
async fn whole_scene_file(
    st: &AppState,
    target: &Target,
    filename: String,
    write: impl FnOnce(&std::path::Path, &Cancel) -> Result<AnswerHeaders, ApiError> + Send + 'static,
) -> Result<Response, ApiError> {
    let path: PathBuf = st
        .service
        .store()
        .staging_dir()
        .join(format!("{}.out.ply", store::new_id()));
    let written = st
        .work
        .run(move |cancel| {
            let staged = tempfile::TempPath::try_from_path(path)
                .map_err(|e| ApiError::Internal(format!("staging the answer: {e}")))?;
            let headers = write(&staged, cancel)?;
            cancel
                .check()
                .map_err(|c| ApiError::from(lightsplat_core::edit::EditError::from(c)))?;
            let file = std::fs::File::open(&staged)
                .map_err(|e| ApiError::Internal(format!("opening the written file: {e}")))?;
            let len = file.metadata().map(|m| m.len()).ok();
            Ok((file, len, headers))
        })
        .await;
    let (file, len, headers) = target.settle(st, written).await?;
    let file = tokio::fs::File::from_std(file);
    let mut r = Response::new(Body::from_stream(tokio_util::io::ReaderStream::new(file)));
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(PLY_TYPE));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{filename}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(len) = len {
        h.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    }
    set_headers(&mut r, &headers);
    Ok(r)
}

#[cfg(test)]
mod tests;

#[doc(hidden)]
pub mod fuzzing;
