//! The HTTP transport: parses requests, calls the [`Service`], formats answers. Every failure
//! is an [`ApiError`]; axum's own rejections are avoided by parsing query strings and bodies
//! here, so even a malformed request gets the JSON error body.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, Path, RawQuery, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, StatusCode, Uri};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures_util::StreamExt;
use serde::{Deserialize, Serialize};
use serde_json::json;
use subtle::ConstantTimeEq;
use tokio::io::AsyncWriteExt;
use tokio::sync::Semaphore;

use lightsplat_core::distill::{DistillOverrides, DistillParams};
use lightsplat_core::edit::Op;
use lightsplat_core::query::{labels_u16, SelectMode, SelectionFormat, DEFAULT_MULTI_DELTA};
use lightsplat_core::scene::FeatureEncoder;

use lightsplat_core::cancel::Cancel;

use crate::error::ApiError;
use crate::metrics::Snapshot;
use crate::service::{EditSelection, ExportKind, ExportRequest, SelectionInput};
use crate::service::{QueryInput, Service, TextOptions};
use crate::store;
use crate::work::WorkGate;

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

pub const OPENAPI_YAML: &str = include_str!("../../../openapi.yaml");

pub fn router(state: Arc<AppState>) -> Router {
    let protected = Router::new()
        .route("/metrics", get(metrics))
        .route("/openapi.yaml", get(openapi))
        .route("/scenes", get(list_scenes).post(upload_scene))
        .route("/scenes/{id}", get(scene_status).delete(delete_scene))
        .route("/scenes/{id}/cancel", post(cancel_scene))
        .route("/scenes/{id}/select", get(select_get).post(select_post))
        .route("/scenes/{id}/segment", post(segment))
        .route("/scenes/{id}/field", get(download_field))
        .route("/scenes/{id}/ply", get(download_ply))
        .route("/scenes/{id}/splat", get(download_splat))
        .route("/scenes/{id}/cameras", get(list_cameras))
        .route("/scenes/{id}/cluster-ids", get(cluster_ids))
        .route("/scenes/{id}/render", get(render_rgb))
        .route("/scenes/{id}/export", get(export_get).post(export))
        .route("/scenes/{id}/edits", get(list_edits).post(create_edit))
        .route(
            "/scenes/{id}/edits/{eid}",
            get(edit_status).delete(delete_edit),
        )
        .route(
            "/scenes/{id}/edits/{eid}/select",
            get(select_get).post(select_post),
        )
        .route("/scenes/{id}/edits/{eid}/segment", post(segment))
        .route("/scenes/{id}/edits/{eid}/ply", get(download_ply))
        .route("/scenes/{id}/edits/{eid}/splat", get(download_splat))
        .route("/scenes/{id}/edits/{eid}/cluster-ids", get(cluster_ids))
        .route("/scenes/{id}/edits/{eid}/render", get(render_rgb))
        .route(
            "/scenes/{id}/edits/{eid}/export",
            get(export_get).post(export),
        )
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

/// Whether `headers` carry the server's key (always true on a server without one).
fn has_key(st: &AppState, headers: &HeaderMap) -> bool {
    carries_key(st.api_key.as_deref(), headers)
}

/// Whether `headers` carry `key` as a bearer token (always true without a key).
fn carries_key(key: Option<&[u8]>, headers: &HeaderMap) -> bool {
    let Some(key) = key else {
        return true;
    };
    // RFC 7235: the scheme is case-insensitive ("bearer", "BEARER").
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim_start().split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, token)| token.trim())
        .unwrap_or("");
    bool::from(given.as_bytes().ct_eq(key))
}

async fn require_key(State(st): St, req: Request, next: Next) -> Response {
    if has_key(&st, req.headers()) {
        return next.run(req).await;
    }
    // The body is not read: the connection is closed after the answer, so a refused client's
    // unread body cannot be taken for its next request.
    let mut r = ApiError::Unauthorized.into_response();
    r.headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    r
}

async fn no_route(uri: Uri) -> ApiError {
    ApiError::NoRoute(format!("no route {}", uri.path()))
}

async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::MethodNotAllowed {
        method: method.to_string(),
        path: uri.path().to_string(),
    }
}

async fn healthz() -> Json<serde_json::Value> {
    Json(json!({"status": "ok"}))
}

async fn readyz(State(st): St, headers: HeaderMap) -> Result<Json<serde_json::Value>, ApiError> {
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
        "queue": {"waiting": waiting, "capacity": capacity},
        "store": {"kind": s.backing.kind(), "available": s.backing.available()},
    })))
}

async fn metrics(State(st): St) -> Response {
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
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        body,
    )
        .into_response()
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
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

async fn list_scenes(State(st): St) -> Result<Json<serde_json::Value>, ApiError> {
    let scenes = st
        .service
        .list()
        .iter()
        .map(record_json)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Json(json!({ "scenes": scenes })))
}

async fn scene_status(
    State(st): St,
    Path(id): Path<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let id = scene_id(&id)?;
    Ok(Json(record_json(&st.service.get(id)?)?))
}

async fn cancel_scene(
    State(st): St,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
) -> Result<Json<serde_json::Value>, ApiError> {
    no_query_string(&raw, "/scenes/{id}/cancel")?;
    let id = scene_id(&id)?.to_string();
    let service = st.service.clone();
    let record = blocking(move || service.cancel(&id)).await?;
    Ok(Json(record_json(&record)?))
}

async fn delete_scene(State(st): St, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    let id = scene_id(&id)?.to_string();
    let service = st.service.clone();
    blocking(move || service.delete(&id)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// An upload's query string: `name` and the distillation overrides (the same
/// [`DistillOverrides`] the command line takes).
struct UploadQuery {
    name: Option<String>,
    params: DistillParams,
}

fn parse_upload_query(raw: Option<String>) -> Result<UploadQuery, ApiError> {
    let mut pairs: Vec<(String, String)> = parse_query(raw)?;
    let mut name = None;
    pairs.retain(|(k, v)| {
        if k == "name" {
            name = Some(v.clone());
            false
        } else {
            true
        }
    });
    // The rest is the overrides; re-encoded so serde checks names and values in one place.
    let rest = serde_urlencoded::to_string(&pairs)
        .map_err(|e| ApiError::BadRequest(format!("query string: {e}")))?;
    let overrides: DistillOverrides = parse_query(Some(rest))?;
    let params = overrides.resolve().map_err(ApiError::BadRequest)?;
    if let Some(n) = &name {
        check_scene_name(n)?;
    }
    Ok(UploadQuery { name, params })
}

/// Longest scene name accepted, in characters.
pub const MAX_NAME_CHARS: usize = 256;

/// A scene name is shown in lists and written to logs: bounded, and no control characters
/// (a newline in a name would forge log lines).
fn check_scene_name(name: &str) -> Result<(), ApiError> {
    if name.chars().count() > MAX_NAME_CHARS {
        return Err(ApiError::BadRequest(format!(
            "name is longer than {MAX_NAME_CHARS} characters"
        )));
    }
    if let Some(c) = name.chars().find(|c| c.is_control()) {
        return Err(ApiError::BadRequest(format!(
            "name holds the control character {c:?}; use printable text"
        )));
    }
    Ok(())
}

const ARCHIVE_TYPES: &[&str] = &[
    "application/x-tar",
    "application/tar",
    "application/gzip",
    "application/x-gzip",
    "application/x-gtar",
    "application/x-compressed-tar",
    "application/tar+gzip",
    "application/zip",
    "application/x-zip-compressed",
    "application/octet-stream",
];

async fn upload_scene(
    State(st): St,
    headers: HeaderMap,
    RawQuery(raw): RawQuery,
    body: Body,
) -> Response {
    use std::sync::atomic::Ordering::Relaxed;
    let mut stream = body.into_data_stream();
    match receive_upload(&st, &headers, raw, &mut stream).await {
        Ok(r) => {
            st.service.metrics.uploads_accepted.fetch_add(1, Relaxed);
            r
        }
        Err(e) => {
            st.service.metrics.uploads_refused.fetch_add(1, Relaxed);
            // A refusal can come before the body is read. Read (and drop) a bounded rest of it
            // so an ordinary client, still sending, gets the answer instead of a broken pipe;
            // beyond the bound, or after 10 s, the connection is closed.
            let drain = async {
                let mut left: i64 = 64 << 20;
                while left > 0 {
                    match stream.next().await {
                        Some(Ok(chunk)) => left -= chunk.len() as i64,
                        _ => break,
                    }
                }
            };
            let _ = tokio::time::timeout(std::time::Duration::from_secs(10), drain).await;
            let mut r = e.into_response();
            r.headers_mut()
                .insert(header::CONNECTION, HeaderValue::from_static("close"));
            r
        }
    }
}

async fn receive_upload(
    st: &AppState,
    headers: &HeaderMap,
    raw: Option<String>,
    stream: &mut axum::body::BodyDataStream,
) -> Result<Response, ApiError> {
    let q = parse_upload_query(raw)?;
    let params = q.params;
    // A form upload (curl -F scene=@room.tgz, Python requests files=): the archive is its file
    // part. Otherwise the body is the archive.
    let mut boundary = None;
    if let Some(ct) = headers.get(header::CONTENT_TYPE) {
        let raw_ct = ct.to_str().unwrap_or("");
        let ct = raw_ct
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_lowercase();
        if ct == "multipart/form-data" {
            boundary = Some(multer::parse_boundary(raw_ct).map_err(|e| {
                ApiError::BadRequest(format!(
                    "multipart/form-data without a usable boundary: {e}"
                ))
            })?);
        } else if !ARCHIVE_TYPES.contains(&ct.as_str()) {
            return Err(ApiError::UnsupportedMediaType(format!(
                "content type {ct:?}; send the scene as a tar, tar.gz or zip archive ({}), or \
                 as the file of a multipart/form-data form",
                ARCHIVE_TYPES.join(", ")
            )));
        }
    }
    let too_large = || {
        ApiError::TooLarge(format!(
            "the upload exceeds the server's limit of {} bytes (--max-upload)",
            st.max_upload
        ))
    };
    if let Some(len) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
    {
        if len > st.max_upload {
            return Err(too_large());
        }
    }
    {
        let s = st.service.clone();
        blocking(move || s.check_accepting()).await?;
    }
    // Stream the body to disk: scenes are gigabytes, memory is not. The guard removes the
    // partial file on every way out, a timeout or a vanished client dropping this future
    // included.
    let path = st.service.upload_path();
    // A partial upload on disk: removed when dropped, unless kept for the unpacking.
    let upload_file = tempfile::TempPath::try_from_path(path.clone())
        .map_err(|e| ApiError::Internal(format!("staging the upload: {e}")))?;
    // The body's bytes count against the server-wide staging budget until this returns.
    let mut reservation = crate::archive::Reservation::new(&st.service.staging);
    let written = async {
        let mut file = tokio::fs::File::create(&path)
            .await
            .map_err(|e| ApiError::Internal(format!("staging the upload: {e}")))?;
        let mut total = 0u64;
        let mut write = |chunk: Bytes| {
            total += chunk.len() as u64;
            let over = total > st.max_upload;
            let staged = reservation.add(chunk.len() as u64);
            async move {
                if over {
                    return Err(too_large());
                }
                staged?;
                Ok(chunk)
            }
        };
        match &boundary {
            None => {
                while let Some(chunk) = stream.next().await {
                    let chunk = chunk
                        .map_err(|e| ApiError::BadRequest(format!("reading the upload: {e}")))?;
                    let chunk = write(chunk).await?;
                    file.write_all(&chunk)
                        .await
                        .map_err(|e| ApiError::Internal(format!("staging the upload: {e}")))?;
                }
            }
            Some(boundary) => {
                let mut form = multer::Multipart::new(stream.by_ref(), boundary.clone());
                let bad = |e: multer::Error| {
                    ApiError::BadRequest(format!("reading the multipart/form-data upload: {e}"))
                };
                let mut found = false;
                while let Some(mut part) = form.next_field().await.map_err(bad)? {
                    if part.file_name().is_none() {
                        continue; // a text field: parameters go in the query string
                    }
                    if found {
                        return Err(ApiError::BadRequest(
                            "the form has more than one file; send one scene archive".into(),
                        ));
                    }
                    found = true;
                    while let Some(chunk) = part.chunk().await.map_err(bad)? {
                        let chunk = write(chunk).await?;
                        file.write_all(&chunk)
                            .await
                            .map_err(|e| ApiError::Internal(format!("staging the upload: {e}")))?;
                    }
                }
                if !found {
                    return Err(ApiError::BadRequest(
                        "the multipart/form-data upload has no file part (curl -F scene=@room.tgz)"
                            .into(),
                    ));
                }
            }
        }
        // Written out (tokio's file finishes its in-flight write) before unpacking reads it.
        // Not fsynced: the body is deleted once unpacked, and what it unpacks to is flushed
        // by one syncfs before the 202 (an fsync here flushed the whole body a second time).
        file.flush()
            .await
            .map_err(|e| ApiError::Internal(format!("staging the upload: {e}")))?;
        Ok(total)
    }
    .await;
    written?;
    // A turn to unpack; while waiting, the body stays staged (and counted), and a dropped
    // request still removes it (`upload_file` is armed until the blocking job takes over).
    let turn = st
        .unpacking
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::ShuttingDown)?;
    // From here the blocking job owns the file (it removes it whatever happens, even when this
    // future is dropped while it runs).
    let _ = upload_file.keep(); // the unpacking owns the file now (it removes it)
    let service = st.service.clone();
    let name = q.name.clone();
    let record = blocking(move || {
        let _turn = turn;
        service.submit_archive(&path, name, params)
    })
    .await?;
    let location = format!("/scenes/{}", record.id);
    let body = json!({
        "id": record.id,
        "name": record.name,
        "status": record.state.name(),
        "links": links(&record.id),
    });
    let mut response = (StatusCode::ACCEPTED, Json(body)).into_response();
    if let Ok(v) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
enum ModeName {
    #[default]
    Top1,
    Multi,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SelectGet {
    q: Option<String>,
    mode: Option<ModeName>,
    delta: Option<f32>,
    negatives: Option<String>,
    format: Option<SelectionFormat>,
    indices: Option<bool>,
    camera: Option<String>,
    overlay: Option<bool>,
    model: Option<String>,
    strict: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SelectPost {
    text: Option<String>,
    embedding: Option<Vec<f32>>,
    mode: Option<ModeName>,
    delta: Option<f32>,
    negatives: Option<NegativesBody>,
    format: Option<SelectionFormat>,
    indices: Option<bool>,
    camera: Option<String>,
    overlay: Option<bool>,
    model: Option<String>,
    strict: Option<bool>,
}

/// `negatives` in a JSON body: `"canonical"` / `"a,b"` as in the query string, or a list.
#[derive(Deserialize)]
#[serde(untagged)]
enum NegativesBody {
    List(Vec<String>),
    Text(String),
}

/// The negative phrases of a select request (none: ranked by cosine).
fn negatives_of(list: Option<NegativesBody>) -> Result<Option<Vec<String>>, ApiError> {
    Ok(match list {
        None => None,
        Some(NegativesBody::Text(t)) => Some(lightsplat_core::query::negative_phrases(&t)?),
        // Checked by `Service::select_in`, before anything is encoded.
        Some(NegativesBody::List(l)) => Some(l),
    })
}

struct SelectRequest {
    input: QueryInput,
    mode: SelectMode,
    /// Rank by relevancy against these phrases (LERF's score) instead of the cosine.
    negatives: Option<Vec<String>>,
    format: SelectionFormat,
    /// JSON: list the indices (default) or only the clusters (a viewer that has the cluster ids).
    with_indices: bool,
    camera: Option<String>,
    overlay: bool,
    text: TextOptions,
}

fn mode_of(mode: Option<ModeName>, delta: Option<f32>) -> Result<SelectMode, ApiError> {
    if let Some(d) = delta {
        if !(d.is_finite() && d >= 0.0) {
            return Err(ApiError::BadRequest(format!(
                "delta must be a finite number ≥ 0, got {d}"
            )));
        }
    }
    match (mode.unwrap_or_default(), delta) {
        (ModeName::Top1, Some(_)) => Err(ApiError::BadRequest(
            "delta applies to mode=multi only".into(),
        )),
        (ModeName::Top1, None) => Ok(SelectMode::Top1),
        (ModeName::Multi, d) => Ok(SelectMode::Multi {
            delta: d.unwrap_or(DEFAULT_MULTI_DELTA),
        }),
    }
}

fn text_input(text: String) -> Result<QueryInput, ApiError> {
    if text.trim().is_empty() {
        return Err(ApiError::BadRequest("the query text is empty".into()));
    }
    if text.len() > 4096 {
        return Err(ApiError::BadRequest(
            "the query text is longer than 4096 bytes".into(),
        ));
    }
    Ok(QueryInput::Text(text))
}

async fn select_get(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let target = Target::from_path(params)?;
    let q: SelectGet = parse_query(raw)?;
    let text =
        q.q.ok_or_else(|| ApiError::BadRequest("missing q (the query text)".into()))?;
    let req = SelectRequest {
        input: text_input(text)?,
        mode: mode_of(q.mode, q.delta)?,
        negatives: negatives_of(q.negatives.map(NegativesBody::Text))?,
        format: q.format.unwrap_or_default(),
        with_indices: q.indices.unwrap_or(true),
        camera: q.camera,
        overlay: q.overlay.unwrap_or(false),
        text: TextOptions {
            model: q.model,
            strict: q.strict.unwrap_or(false),
        },
    };
    run_select(st, target, req).await
}

/// POST routes take their parameters in the JSON body; a query string is refused rather than
/// silently ignored.
fn no_query_string(raw: &Option<String>, route: &str) -> Result<(), ApiError> {
    match raw.as_deref() {
        Some(q) if !q.is_empty() => Err(ApiError::BadRequest(format!(
            "POST {route} takes its parameters in the JSON body, not the query string ({q:?}); \
             move them into the body"
        ))),
        _ => Ok(()),
    }
}

async fn select_post(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
    body: Bytes,
) -> Result<Response, ApiError> {
    no_query_string(&raw, "/scenes/{id}/select")?;
    let target = Target::from_path(params)?;
    let b: SelectPost = parse_json(&body)?;
    let input = match (b.text, b.embedding) {
        (Some(t), None) => text_input(t)?,
        (None, Some(e)) => QueryInput::Embedding(e),
        (Some(_), Some(_)) => {
            return Err(ApiError::BadRequest(
                "give text or embedding, not both".into(),
            ))
        }
        (None, None) => return Err(ApiError::BadRequest("give text or embedding".into())),
    };
    let req = SelectRequest {
        input,
        mode: mode_of(b.mode, b.delta)?,
        negatives: negatives_of(b.negatives)?,
        format: b.format.unwrap_or_default(),
        with_indices: b.indices.unwrap_or(true),
        camera: b.camera,
        overlay: b.overlay.unwrap_or(false),
        text: TextOptions {
            model: b.model,
            strict: b.strict.unwrap_or(false),
        },
    };
    run_select(st, target, req).await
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

async fn run_select(
    st: Arc<AppState>,
    target: Target,
    req: SelectRequest,
) -> Result<Response, ApiError> {
    if req.format == SelectionFormat::Png && req.camera.is_none() {
        return Err(ApiError::BadRequest(
            "format=png needs camera=NAME (a training camera of the scene)".into(),
        ));
    }
    if req.format == SelectionFormat::Ply {
        return select_ply(&st, target, req).await;
    }
    let service = st.service.clone();
    let started = Instant::now();
    let id = target.id.clone();
    let eid = target.eid.clone();
    let format = req.format;
    let answer = move |_: &Cancel| -> Result<Response, ApiError> {
        let resident = service.target(&id, eid.as_deref())?;
        let answer = service.select_in(
            resident,
            &req.input,
            req.mode,
            req.negatives.as_deref(),
            &req.text,
        )?;
        let (resident, sel) = (&answer.resident, &answer.value);
        let n = resident.field.n_gaussians();
        let count = sel.indices.len();
        let meta = [
            ("x-lightsplat-count", count.to_string()),
            ("x-lightsplat-gaussians", n.to_string()),
        ];
        let mut response = match req.format {
            SelectionFormat::Json => Json(json!({
                "scene": id,
                "mode": req.mode,
                "negatives": req.negatives,
                "clusters": sel.clusters,
                "count": count,
                "gaussians": n,
                "indices": if req.with_indices { json!(sel.indices) } else { serde_json::Value::Null },
                "encoder": encoder_json(answer.encoder.as_ref()),
                "warning": answer.warning,
            }))
            .into_response(),
            SelectionFormat::Indices => {
                let mut r = (
                    [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
                    sel.indices_text(),
                )
                    .into_response();
                for (k, v) in &meta {
                    if let Ok(v) = HeaderValue::from_str(v) {
                        r.headers_mut().insert(*k, v);
                    }
                }
                r
            }
            SelectionFormat::U32 => binary(sel.u32_le(), &meta),
            SelectionFormat::Bitmask => binary(sel.bitmask(n), &meta),
            SelectionFormat::Png => {
                let camera = req.camera.as_deref().unwrap_or_default();
                let png = service.render_png(&id, resident, sel, camera, req.overlay)?;
                ([(header::CONTENT_TYPE, "image/png")], png).into_response()
            }
            SelectionFormat::Ply => {
                return Err(ApiError::Internal(
                    "format=ply is answered by select_ply".into(),
                ))
            }
        };
        query_headers(
            &mut response,
            answer.encoder.as_ref(),
            answer.warning.as_deref(),
        );
        Ok(response)
    };
    // A PNG renders the whole scene (and an overlay reads its colours): whole-scene work.
    // The other formats copy rows of the cluster index.
    let response = if format == SelectionFormat::Png {
        st.work.run(answer).await
    } else {
        blocking(move || answer(&Cancel::never())).await
    };
    st.service
        .metrics
        .select
        .observe(started.elapsed().as_secs_f64());
    target.settle(&st, response).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SegmentBody {
    classes: Option<Vec<String>>,
    embeddings: Option<Vec<Vec<f32>>>,
    format: Option<SegmentFormat>,
    model: Option<String>,
    strict: Option<bool>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
enum SegmentFormat {
    #[default]
    Json,
    U16,
}

async fn segment(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
    body: Bytes,
) -> Result<Response, ApiError> {
    no_query_string(&raw, "/scenes/{id}/segment")?;
    let target = Target::from_path(params)?;
    let id = target.id.clone();
    let b: SegmentBody = parse_json(&body)?;
    let (names, inputs): (Vec<Option<String>>, Vec<QueryInput>) = match (b.classes, b.embeddings) {
        (Some(c), None) => {
            let mut inputs = Vec::new();
            for t in &c {
                inputs.push(text_input(t.clone())?);
            }
            (c.into_iter().map(Some).collect(), inputs)
        }
        (None, Some(e)) => (
            vec![None; e.len()],
            e.into_iter().map(QueryInput::Embedding).collect(),
        ),
        _ => {
            return Err(ApiError::BadRequest(
                "give exactly one of classes (texts) or embeddings".into(),
            ))
        }
    };
    if inputs.len() > 65534 {
        return Err(ApiError::BadRequest("more than 65534 classes".into()));
    }
    let format = b.format.unwrap_or_default();
    let text = TextOptions {
        model: b.model,
        strict: b.strict.unwrap_or(false),
    };
    let service = st.service.clone();
    let started = Instant::now();
    let eid = target.eid.clone();
    // Encodes up to --max-classes texts and labels every Gaussian: whole-scene work.
    let response = st
        .work
        .run(move |_| {
            let resident = service.target(&id, eid.as_deref())?;
            let answer = service.segment_in(resident, &inputs, &text)?;
            let (resident, labels) = (&answer.resident, &answer.value);
            let mut response = match format {
                SegmentFormat::U16 => {
                    let bytes: Vec<u8> = labels_u16(labels)
                        .into_iter()
                        .flat_map(u16::to_le_bytes)
                        .collect();
                    binary(
                        bytes,
                        &[("x-lightsplat-gaussians", labels.len().to_string())],
                    )
                }
                SegmentFormat::Json => {
                    let mut counts = vec![0usize; inputs.len()];
                    let mut unlabeled = 0usize;
                    for &l in labels {
                        match usize::try_from(l).ok().and_then(|i| counts.get_mut(i)) {
                            Some(c) => *c += 1,
                            None => unlabeled += 1,
                        }
                    }
                    let classes: Vec<serde_json::Value> = names
                        .iter()
                        .zip(&counts)
                        .enumerate()
                        .map(|(i, (name, n))| json!({"index": i, "name": name, "gaussians": n}))
                        .collect();
                    Json(json!({
                        "scene": id,
                        "gaussians": resident.field.n_gaussians(),
                        "classes": classes,
                        "unlabeled": unlabeled,
                        "encoder": encoder_json(answer.encoder.as_ref()),
                        "warning": answer.warning,
                    }))
                    .into_response()
                }
            };
            query_headers(
                &mut response,
                answer.encoder.as_ref(),
                answer.warning.as_deref(),
            );
            Ok(response)
        })
        .await;
    st.service
        .metrics
        .segment
        .observe(started.elapsed().as_secs_f64());
    target.settle(&st, response).await
}

async fn download_field(State(st): St, Path(id): Path<String>) -> Result<Response, ApiError> {
    let target = Target {
        id: scene_id(&id)?.to_string(),
        eid: None,
    };
    let id = target.id.clone();
    let service = st.service.clone();
    // Open before answering: a field deleted meanwhile is a 404, and once open it is read
    // whole whatever happens to its name.
    let opened = blocking(move || {
        let path = service.field_path(&id)?;
        std::fs::File::open(&path)
            .map_err(|e| ApiError::Internal(format!("opening {}: {e}", path.display())))
    })
    .await;
    let file = tokio::fs::File::from_std(target.settle(&st, opened).await?);
    let id = &target.id;
    let len = file.metadata().await.map(|m| m.len()).ok();
    let stream = tokio_util::io::ReaderStream::new(file);
    let mut r = Response::new(Body::from_stream(stream));
    let h = r.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{id}.safetensors\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    if let Some(len) = len {
        h.insert(header::CONTENT_LENGTH, HeaderValue::from(len));
    }
    Ok(r)
}

/// `format=ply`: the selected Gaussians alone, every property kept.
async fn select_ply(
    st: &AppState,
    target: Target,
    req: SelectRequest,
) -> Result<Response, ApiError> {
    let service = st.service.clone();
    let filename = format!("{}-selection.ply", target.stem());
    let started = Instant::now();
    let (id, eid) = (target.id.clone(), target.eid.clone());
    let response = whole_scene_file(st, &target, filename, move |out, cancel| {
        let resident = service.target(&id, eid.as_deref())?;
        let answer = service.select_in(
            resident.clone(),
            &req.input,
            req.mode,
            req.negatives.as_deref(),
            &req.text,
        )?;
        let selection = EditSelection {
            what: SelectionInput::Indices(answer.value.indices.clone()),
            dilate: None,
        };
        let outcome = service.edit_to_file(
            &id,
            &resident,
            &selection,
            &[Op::Extract {}],
            &req.text,
            out,
            cancel,
        )?;
        let mut headers = vec![
            ("x-lightsplat-count", outcome.selected.to_string()),
            (
                "x-lightsplat-gaussians",
                resident.field.n_gaussians().to_string(),
            ),
        ];
        headers.extend(query_header_list(
            answer.encoder.as_ref(),
            answer.warning.as_deref(),
        ));
        Ok(headers)
    })
    .await;
    st.service
        .metrics
        .select
        .observe(started.elapsed().as_secs_f64());
    response
}

/// A selection in a JSON body: exactly one of `text`, `embedding`, `clusters`, `indices`;
/// `mode`/`delta` for a text or an embedding; `dilate` grows any of them by a radius.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SelectionBody {
    text: Option<String>,
    embedding: Option<Vec<f32>>,
    clusters: Option<Vec<u16>>,
    indices: Option<Vec<u32>>,
    mode: Option<ModeName>,
    delta: Option<f32>,
    dilate: Option<f32>,
}

impl SelectionBody {
    fn resolve(self) -> Result<EditSelection, ApiError> {
        let given = [
            self.text.is_some(),
            self.embedding.is_some(),
            self.clusters.is_some(),
            self.indices.is_some(),
        ];
        if given.iter().filter(|&&g| g).count() != 1 {
            return Err(ApiError::BadRequest(
                "the selection needs exactly one of text, embedding, clusters or indices".into(),
            ));
        }
        let query = |input| -> Result<SelectionInput, ApiError> {
            Ok(SelectionInput::Query {
                input,
                mode: mode_of(self.mode, self.delta)?,
            })
        };
        let what = if let Some(t) = self.text {
            query(text_input(t)?)?
        } else if let Some(e) = self.embedding {
            query(QueryInput::Embedding(e))?
        } else {
            if self.mode.is_some() || self.delta.is_some() {
                return Err(ApiError::BadRequest(
                    "mode and delta apply to a text or embedding selection".into(),
                ));
            }
            match (self.clusters, self.indices) {
                (Some(c), _) => SelectionInput::Clusters(c),
                (_, Some(i)) => SelectionInput::Indices(i),
                _ => return Err(ApiError::Internal("selection kind".into())),
            }
        };
        if let Some(r) = self.dilate {
            // Refused as the core refuses it (422 invalid_edit), whichever route it came by.
            lightsplat_core::edit::check_dilation_radius(r).map_err(ApiError::from)?;
        }
        Ok(EditSelection {
            what,
            dilate: self.dilate,
        })
    }
}

/// Most operations one edit takes.
const MAX_OPS: usize = 64;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EditBody {
    // Parsed straight into its type (not through a JSON value): a 16 MB index list costs its
    // 4 bytes an index, and a key given twice is refused here as at the top level.
    selection: SelectionBody,
    ops: Vec<Op>,
    /// Keep the result as an edit of the scene (201, its record) instead of answering the PLY.
    store: Option<bool>,
    model: Option<String>,
    strict: Option<bool>,
}

fn edit_json(record: &crate::edit_store::EditRecord) -> Result<serde_json::Value, ApiError> {
    let mut v = serde_json::to_value(record)
        .map_err(|e| ApiError::Internal(format!("serializing edit {}: {e}", record.id)))?;
    v["links"] = edit_links(&record.scene, &record.id);
    Ok(v)
}

async fn create_edit(
    State(st): St,
    Path(id): Path<String>,
    RawQuery(raw): RawQuery,
    body: Bytes,
) -> Result<Response, ApiError> {
    no_query_string(&raw, "/scenes/{id}/edits")?;
    let id = scene_id(&id)?.to_string();
    let b: EditBody = parse_json(&body)?;
    if b.ops.is_empty() {
        return Err(ApiError::BadRequest(
            "ops is empty: give at least one operation".into(),
        ));
    }
    if b.ops.len() > MAX_OPS {
        return Err(ApiError::BadRequest(format!(
            "{} operations; at most {MAX_OPS} per edit",
            b.ops.len()
        )));
    }
    for op in &b.ops {
        op.check()?;
    }
    let selection = b.selection.resolve()?;
    let text = TextOptions {
        model: b.model,
        strict: b.strict.unwrap_or(false),
    };
    let target = Target {
        id: id.clone(),
        eid: None,
    };
    // The scene must be ready before a place is spent on it.
    let service = st.service.clone();
    let ready = blocking(move || service.resident(&id).map(|_| id)).await;
    let id = target.settle(&st, ready).await?;
    let service = st.service.clone();
    let ops = b.ops;
    if b.store.unwrap_or(false) {
        let stored = st
            .work
            .run(move |cancel| {
                service
                    .store_edit(&id, &selection, &ops, &text, cancel)
                    .map_err(ApiError::from)
            })
            .await;
        let (record, warning) = target.settle(&st, stored).await?;
        let mut v = edit_json(&record)?;
        v["warning"] = json!(warning);
        let location = format!("/scenes/{}/edits/{}", record.scene, record.id);
        let mut r = (StatusCode::CREATED, Json(v)).into_response();
        if let Ok(v) = HeaderValue::from_str(&location) {
            r.headers_mut().insert(header::LOCATION, v);
        }
        set_headers(&mut r, &query_header_list(None, warning.as_deref()));
        return Ok(r);
    }
    let filename = format!("{id}-edited.ply");
    whole_scene_file(&st, &target, filename, move |out, cancel| {
        let resident = service.resident(&id)?;
        let o = service.edit_to_file(&id, &resident, &selection, &ops, &text, out, cancel)?;
        let mut headers = vec![
            ("x-lightsplat-selected", o.selected.to_string()),
            ("x-lightsplat-gaussians", o.summary.written.to_string()),
            ("x-lightsplat-edited", o.summary.edited.to_string()),
        ];
        headers.extend(query_header_list(None, o.warning.as_deref()));
        Ok(headers)
    })
    .await
}

async fn list_edits(
    State(st): St,
    Path(id): Path<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let id = scene_id(&id)?.to_string();
    let service = st.service.clone();
    // A shared store lists every replica's edits: a network call, off the async threads.
    let records = blocking(move || {
        service.get(&id)?;
        service.edit_records(&id)
    })
    .await?;
    let edits = records
        .iter()
        .map(edit_json)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Json(json!({ "edits": edits })))
}

async fn edit_status(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let t = Target::from_path(params)?;
    let (id, eid) = (t.id.clone(), t.eid.clone().unwrap_or_default());
    let service = st.service.clone();
    let record = blocking(move || {
        service.get(&id)?;
        Ok::<_, ApiError>(service.edit(&id, &eid)?.record.clone())
    })
    .await?;
    Ok(Json(edit_json(&record)?))
}

async fn delete_edit(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
) -> Result<StatusCode, ApiError> {
    let t = Target::from_path(params)?;
    let eid = t.eid.unwrap_or_default();
    let service = st.service.clone();
    blocking(move || service.delete_edit(&t.id, &eid)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// The PLY a scene (or edit) renders, off the async threads (finding it may load a field).
async fn target_ply(st: &AppState, t: &Target) -> Result<PathBuf, ApiError> {
    let service = st.service.clone();
    let (id, eid) = (t.id.clone(), t.eid.clone());
    let found = blocking(move || {
        let resident = service.target(&id, eid.as_deref())?;
        service.ply_path(&id, &resident)
    })
    .await;
    t.settle(st, found).await
}

/// The PLY a scene (its upload's) or an edit renders, with HTTP range requests and
/// `Last-Modified` (a viewer or a download manager resumes a large scene).
async fn download_ply(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    req: Request,
) -> Result<Response, ApiError> {
    let t = Target::from_path(params)?;
    let path = target_ply(&st, &t).await?;
    serve_file(&st, &t, &path, &format!("{}.ply", t.stem()), req).await
}

/// Serves `path` (ranges as RFC 9110 has them, see [`crate::ranges`]; `Last-Modified`) as
/// bytes named `filename`. A file that vanished because its scene or edit was deleted is a 404.
async fn serve_file(
    st: &AppState,
    target: &Target,
    path: &std::path::Path,
    filename: &str,
    mut req: Request,
) -> Result<Response, ApiError> {
    use tower::ServiceExt;
    let meta = tokio::fs::metadata(path)
        .await
        .map_err(|e| ApiError::Internal(format!("reading {}: {e}", path.display())));
    let meta = target.settle(st, meta).await?;
    crate::ranges::normalize(req.headers_mut(), meta.len(), meta.modified().ok());
    let served = tower_http::services::ServeFile::new(path)
        .oneshot(req)
        .await
        .map_err(|e| ApiError::Internal(format!("serving {}: {e}", path.display())))?;
    let mut r = served.map(Body::new);
    if r.status() == StatusCode::NOT_FOUND {
        return target
            .settle(
                st,
                Err(ApiError::Internal(format!("{} is missing", path.display()))),
            )
            .await;
    }
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(PLY_TYPE));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{filename}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(r)
}

/// The scene (or edit) as a compact `.splat` (32 B per Gaussian, PLY order, no SH beyond the
/// DC colour): what the viewer downloads for large scenes. Written once beside the PLY (as
/// whole-scene work, into `staging/` and renamed into place unless the scene or edit was
/// deleted meanwhile), then served like the PLY.
async fn download_splat(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    req: Request,
) -> Result<Response, ApiError> {
    let t = Target::from_path(params)?;
    let ply = target_ply(&st, &t).await?;
    let cache = crate::service::splat_cache_path(&ply);
    if !cache.is_file() {
        let service = st.service.clone();
        let (id, eid) = (t.id.clone(), t.eid.clone());
        let target = cache.clone();
        let written = st
            .work
            .run(move |cancel| {
                service
                    .write_splat_cache(&id, eid.as_deref(), &ply, &target, cancel)
                    .map_err(ApiError::from)
            })
            .await;
        t.settle(&st, written).await?;
    }
    serve_file(&st, &t, &cache, &format!("{}.splat", t.stem()), req).await
}

/// The scene's training cameras: OpenCV pinhole intrinsics (COLMAP's principal point), the
/// world-to-camera rotation (row-major) and translation, and the camera centre.
async fn list_cameras(
    State(st): St,
    Path(id): Path<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let t = Target {
        id: scene_id(&id)?.to_string(),
        eid: None,
    };
    let (service, id) = (st.service.clone(), t.id.clone());
    let known = blocking(move || {
        let resident = service.resident(&id)?;
        Ok::<_, ApiError>(resident.render_data().map(|d| d.cameras.clone()))
    })
    .await;
    let cameras = match t.settle(&st, known).await? {
        Some(c) => c,
        // The first call loads the scene's geometry with its cameras: whole-scene work.
        None => {
            let (service, id) = (st.service.clone(), t.id.clone());
            let loaded = st
                .work
                .run(move |_| {
                    let resident = service.resident(&id)?;
                    Ok(service.render_data(&id, &resident)?.cameras.clone())
                })
                .await;
            t.settle(&st, loaded).await?
        }
    };
    let list: Vec<serde_json::Value> = cameras
        .iter()
        .map(|c| {
            json!({
                "name": c.name,
                "width": c.width,
                "height": c.height,
                "fx": c.fx,
                "fy": c.fy,
                "cx": c.cx,
                "cy": c.cy,
                "rotation": c.rotation,
                "translation": c.translation,
                "position": c.centre(),
            })
        })
        .collect();
    Ok(Json(json!({ "cameras": list })))
}

/// Every Gaussian's cluster id, little-endian u16 (65535 = unassigned), in PLY order: what a
/// viewer needs to highlight clusters and to pick one under the cursor.
async fn cluster_ids(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
) -> Result<Response, ApiError> {
    let t = Target::from_path(params)?;
    let (service, id, eid) = (st.service.clone(), t.id.clone(), t.eid.clone());
    let answer = blocking(move || {
        let resident = service.target(&id, eid.as_deref())?;
        let ids = &resident.field.cluster_ids;
        let bytes: Vec<u8> = ids.iter().flat_map(|v| v.to_le_bytes()).collect();
        Ok::<_, ApiError>(binary(
            bytes,
            &[
                ("x-lightsplat-gaussians", ids.len().to_string()),
                (
                    "x-lightsplat-clusters",
                    resident.field.n_clusters().to_string(),
                ),
            ],
        ))
    })
    .await;
    t.settle(&st, answer).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RenderQuery {
    camera: Option<String>,
}

/// The plain RGB render from a training camera (CPU; seconds on a large scene).
async fn render_rgb(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let t = Target::from_path(params)?;
    let q: RenderQuery = parse_query(raw)?;
    let camera = q.camera.ok_or_else(|| {
        ApiError::BadRequest("missing camera=NAME (a training camera of the scene)".into())
    })?;
    let service = st.service.clone();
    let (id, eid) = (t.id.clone(), t.eid.clone());
    let png = st
        .work
        .run(move |_| {
            let resident = service.target(&id, eid.as_deref())?;
            Ok(service.render_rgb_png(&id, &resident, &camera)?)
        })
        .await;
    let png = t.settle(&st, png).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExportBody {
    #[serde(rename = "as")]
    kind: ExportKind,
    classes: Option<Vec<String>>,
    embeddings: Option<Vec<Vec<f32>>>,
    selection: Option<SelectionBody>,
    model: Option<String>,
    strict: Option<bool>,
}

/// `GET .../export?as=...`: the same export with its parameters in the query string; lists
/// are comma-separated (`classes=chair,table`, `clusters=3,7`), `q` selects by text.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExportQuery {
    #[serde(rename = "as")]
    kind: Option<ExportKind>,
    classes: Option<String>,
    q: Option<String>,
    clusters: Option<String>,
    mode: Option<ModeName>,
    delta: Option<f32>,
    dilate: Option<f32>,
    model: Option<String>,
    strict: Option<bool>,
}

fn comma_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::to_string)
        .collect()
}

async fn export_get(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let t = Target::from_path(params)?;
    let q: ExportQuery = parse_query(raw)?;
    let kind = q
        .kind
        .ok_or_else(|| ApiError::BadRequest("missing as=labels|colours|selection".into()))?;
    let clusters = match &q.clusters {
        None => None,
        Some(c) => Some(
            comma_list(c)
                .iter()
                .map(|v| {
                    v.parse::<u16>().map_err(|_| {
                        ApiError::BadRequest(format!("clusters: {v:?} is not a cluster id"))
                    })
                })
                .collect::<Result<Vec<u16>, _>>()?,
        ),
    };
    // Built as the POST body's selection is, not through JSON: a NaN in the query string
    // stays a NaN (and is refused) instead of becoming null (and the default).
    let selection = if q.q.is_some() || clusters.is_some() || q.dilate.is_some() {
        Some(SelectionBody {
            text: q.q,
            embedding: None,
            clusters,
            indices: None,
            mode: q.mode,
            delta: q.delta,
            dilate: q.dilate,
        })
    } else {
        if q.mode.is_some() || q.delta.is_some() {
            return Err(ApiError::BadRequest(
                "mode and delta apply to a selection (q=TEXT)".into(),
            ));
        }
        None
    };
    let body = ExportBody {
        kind,
        classes: q.classes.as_deref().map(comma_list),
        embeddings: None,
        selection,
        model: q.model,
        strict: q.strict,
    };
    run_export(st, t, body).await
}

async fn export(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
    body: Bytes,
) -> Result<Response, ApiError> {
    no_query_string(&raw, "/scenes/{id}/export")?;
    let t = Target::from_path(params)?;
    let b: ExportBody = parse_json(&body)?;
    run_export(st, t, b).await
}

async fn run_export(st: Arc<AppState>, t: Target, b: ExportBody) -> Result<Response, ApiError> {
    let classes: Vec<QueryInput> = match (b.classes, b.embeddings) {
        (None, None) => Vec::new(),
        (Some(c), None) => c.into_iter().map(text_input).collect::<Result<_, _>>()?,
        (None, Some(e)) => e.into_iter().map(QueryInput::Embedding).collect(),
        (Some(_), Some(_)) => {
            return Err(ApiError::BadRequest(
                "give classes (texts) or embeddings, not both".into(),
            ))
        }
    };
    if classes.len() > 65534 {
        return Err(ApiError::BadRequest("more than 65534 classes".into()));
    }
    let selection = match (b.selection, b.kind) {
        (Some(v), ExportKind::Selection) => Some(v.resolve()?),
        (None, ExportKind::Selection) => {
            return Err(ApiError::BadRequest(
                "as=selection needs a selection ({\"text\": ...}, {\"clusters\": [...]} or \
                 {\"indices\": [...]})"
                    .into(),
            ))
        }
        (Some(_), _) => {
            return Err(ApiError::BadRequest(
                "a selection applies to as=selection only".into(),
            ))
        }
        (None, _) => None,
    };
    if b.kind == ExportKind::Selection && !classes.is_empty() {
        return Err(ApiError::BadRequest(
            "classes apply to as=labels and as=colours".into(),
        ));
    }
    let request = ExportRequest {
        kind: b.kind,
        classes,
        selection,
        text: TextOptions {
            model: b.model,
            strict: b.strict.unwrap_or(false),
        },
    };
    // The scene (or edit) must be there before a place is spent on it.
    target_ply(&st, &t).await?;
    let kind_name = match b.kind {
        ExportKind::Labels => "labels",
        ExportKind::Colours => "colours",
        ExportKind::Selection => "selection",
    };
    let filename = format!("{}-{kind_name}.ply", t.stem());
    let service = st.service.clone();
    let (id, eid) = (t.id.clone(), t.eid.clone());
    whole_scene_file(&st, &t, filename, move |out, cancel| {
        let (summary, warning) =
            service.export_to_file(&id, eid.as_deref(), &request, out, cancel)?;
        let mut headers = vec![("x-lightsplat-gaussians", summary.written.to_string())];
        headers.extend(query_header_list(None, warning.as_deref()));
        Ok(headers)
    })
    .await
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `(METHOD, path)` of every route the router declares, read from this file's source.
    pub fn declared_routes() -> Vec<(String, String)> {
        let src = include_str!("api.rs");
        // The router's body, with rustfmt's line breaks inside a `.route(...)` joined.
        let start = src.find("pub fn router(").expect("router()");
        let body = &src[start..];
        let body = &body[..body.find("\n}\n").expect("end of router()")];
        let flat: String = body.split_whitespace().collect::<Vec<_>>().join(" ");
        let mut out = Vec::new();
        for call in flat.split(".route(").skip(1) {
            let call = call.trim_start();
            let Some(rest) = call.strip_prefix('"') else {
                continue;
            };
            let Some((path, handlers)) = rest.split_once('"') else {
                continue;
            };
            // The handlers up to the next builder call on the router.
            let handlers = handlers.split(".route_layer(").next().unwrap_or(handlers);
            for m in ["get", "post", "delete", "put", "patch"] {
                if handlers.contains(&format!(" {m}(")) || handlers.contains(&format!(".{m}(")) {
                    out.push((m.to_uppercase(), path.to_string()));
                }
            }
        }
        out.sort();
        out
    }

    /// `(METHOD, path)` of every operation in openapi.yaml.
    fn documented_routes() -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut in_paths = false;
        let mut path = None;
        for line in OPENAPI_YAML.lines() {
            if line.starts_with("paths:") {
                in_paths = true;
                continue;
            }
            if in_paths && !line.starts_with(' ') && !line.is_empty() {
                in_paths = false;
            }
            if !in_paths {
                continue;
            }
            if let Some(p) = line.strip_prefix("  /") {
                path = Some(format!("/{}", p.trim_end_matches(':')));
            } else if let (Some(p), Some(m)) = (&path, line.strip_prefix("    ")) {
                let m = m.trim_end_matches(':');
                if ["get", "post", "delete", "put", "patch"].contains(&m) {
                    out.push((m.to_uppercase(), p.clone()));
                }
            }
        }
        out.sort();
        out
    }

    #[test]
    fn every_route_is_documented_and_every_documented_route_exists() {
        let declared = declared_routes();
        assert!(declared.len() >= 12, "{declared:?}");
        assert_eq!(declared, documented_routes(), "router vs openapi.yaml");
        assert!(OPENAPI_YAML.starts_with("openapi: 3.1"), "OpenAPI 3.1");
    }
}

/// The request parsers of the routes above, for the fuzz targets in `fuzz/` (not an API: no
/// stability, no semantics beyond "bad input is an error, never a panic").
#[doc(hidden)]
pub mod fuzzing {
    use super::*;

    /// Parses `raw` as each route's query string (upload, select, render, export).
    pub fn parse_query_strings(raw: &str) {
        let raw = || Some(raw.to_string());
        let _ = parse_upload_query(raw());
        if let Ok(q) = parse_query::<SelectGet>(raw()) {
            let _ = q.q.map(text_input);
            let _ = mode_of(q.mode, q.delta);
        }
        let _ = parse_query::<RenderQuery>(raw());
        if let Ok(q) = parse_query::<ExportQuery>(raw()) {
            let _ = q.clusters.as_deref().map(comma_list);
            let _ = q.classes.as_deref().map(comma_list);
        }
    }

    /// The key check on an arbitrary `Authorization` value, against a fixed key: what it
    /// accepts must carry the bearer scheme and the key; a server without a key accepts all.
    pub fn check_authorization(raw: &[u8]) {
        const KEY: &[u8] = b"fuzz-key-0123";
        let mut headers = HeaderMap::new();
        // What hyper would refuse never reaches the check.
        let Ok(value) = HeaderValue::from_bytes(raw) else {
            return;
        };
        headers.insert(header::AUTHORIZATION, value);
        assert!(carries_key(None, &headers));
        if carries_key(Some(KEY), &headers) {
            let text = std::str::from_utf8(raw).expect("an accepted value is text");
            let (scheme, token) = text
                .trim_start()
                .split_once(' ')
                .expect("an accepted value has a scheme");
            assert!(scheme.eq_ignore_ascii_case("bearer"), "scheme {scheme:?}");
            assert_eq!(token.trim().as_bytes(), KEY);
        }
        // Duplicated headers: the first one decides, and none of this panics.
        if let Ok(v) = HeaderValue::from_bytes(raw) {
            headers.append(header::AUTHORIZATION, v);
        }
        let _ = carries_key(Some(KEY), &headers);
    }

    /// A route's `{id}` and `{eid}` path parameters (split at the first `/`): whatever is
    /// accepted names a file inside the store, never a path out of it.
    pub fn check_path_ids(raw: &str) {
        let (id, eid) = match raw.split_once('/') {
            Some((id, eid)) => (id, Some(eid)),
            None => (raw, None),
        };
        let mut params = HashMap::new();
        params.insert("id".to_string(), id.to_string());
        if let Some(e) = eid {
            params.insert("eid".to_string(), e.to_string());
        }
        let safe = |s: &str| {
            !s.is_empty()
                && s.len() <= 64
                && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
        };
        if let Ok(t) = Target::from_path(params) {
            assert!(safe(&t.id), "accepted id {:?}", t.id);
            assert!(
                t.eid.as_deref().is_none_or(safe),
                "accepted eid {:?}",
                t.eid
            );
            assert!(!t.stem().contains(['/', '\\', '.']), "stem {:?}", t.stem());
        }
        if let Ok(id) = scene_id(id) {
            assert!(safe(id), "accepted id {id:?}");
        }
    }

    /// Parses `body` as each route's JSON body (select, segment, edit, export).
    pub fn parse_json_bodies(body: &[u8]) {
        let body = Bytes::copy_from_slice(body);
        let _ = parse_json::<SelectPost>(&body);
        let _ = parse_json::<SegmentBody>(&body);
        if let Ok(e) = parse_json::<EditBody>(&body) {
            for op in &e.ops {
                let _ = op.check();
            }
            let _ = e.selection.resolve();
        }
        if let Ok(e) = parse_json::<ExportBody>(&body) {
            let _ = e.selection.map(SelectionBody::resolve);
        }
    }
}
