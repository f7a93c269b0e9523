//! What every route family shares: the state, path ids and targets, parsing, the blocking
//! pool, and the answer helpers.

use crate::error::ApiError;
use crate::service::Service;
use crate::store;
use crate::work::WorkGate;
use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use lightsplat_core::cancel::Cancel;
use lightsplat_core::scene::FeatureEncoder;
use serde_json::json;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use tokio::sync::Semaphore;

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

pub(crate) type St = State<Arc<AppState>>;

pub const OPENAPI_YAML: &str = include_str!("../../../../openapi.yaml");

pub(crate) fn scene_id(id: &str) -> Result<&str, ApiError> {
    if store::valid_id(id) {
        Ok(id)
    } else {
        Err(ApiError::NotFound(format!("no scene {id:?}")))
    }
}

/// A scene, or one of its kept edits: what the query, render and export routes work on.
#[derive(Clone)]
pub(crate) struct Target {
    pub(crate) id: String,
    pub(crate) eid: Option<String>,
}

impl Target {
    /// From the path parameters `{id}` and, on `/scenes/{id}/edits/{eid}/...`, `{eid}`.
    pub(crate) fn from_path(params: HashMap<String, String>) -> Result<Target, ApiError> {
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
    pub(crate) fn stem(&self) -> String {
        match &self.eid {
            None => self.id.clone(),
            Some(e) => format!("{}-{e}", self.id),
        }
    }

    /// Whether the scene (or the edit) was deleted (asking a shared store whether the edit is
    /// still there: blocking).
    pub(crate) fn gone(&self, service: &Service) -> bool {
        !service.contains(&self.id)
            || self
                .eid
                .as_deref()
                .is_some_and(|e| service.edit(&self.id, e).is_err())
    }

    pub(crate) fn not_found(&self) -> ApiError {
        match &self.eid {
            None => ApiError::NotFound(format!("no scene {:?}", self.id)),
            Some(e) => ApiError::NotFound(format!("scene {:?} has no edit {e:?}", self.id)),
        }
    }

    /// A request's outcome, with a deletion that raced it settled: when the scene or edit
    /// was deleted while the request read its files, a failure is that deletion's 404 (the
    /// files vanished under the request), never a 500.
    pub(crate) async fn settle<T>(
        &self,
        st: &AppState,
        result: Result<T, ApiError>,
    ) -> Result<T, ApiError> {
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

pub(crate) fn links(id: &str) -> serde_json::Value {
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

pub(crate) fn edit_links(id: &str, eid: &str) -> serde_json::Value {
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

pub(crate) fn parse_query<T: serde::de::DeserializeOwned>(
    raw: Option<String>,
) -> Result<T, ApiError> {
    serde_urlencoded::from_str(raw.as_deref().unwrap_or(""))
        .map_err(|e| ApiError::BadRequest(format!("query string: {e}")))
}

pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(body: &Bytes) -> Result<T, ApiError> {
    serde_json::from_slice(body).map_err(|e| ApiError::BadRequest(format!("JSON body: {e}")))
}

/// Runs `f` on the blocking pool: everything that touches the disk, a shared store or a
/// field load goes through here, never on an async worker thread.
pub(crate) async fn blocking<T, E>(
    f: impl FnOnce() -> Result<T, E> + Send + 'static,
) -> Result<T, ApiError>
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
pub(crate) fn record_json(r: &store::SceneRecord) -> Result<serde_json::Value, ApiError> {
    let mut v = serde_json::to_value(r)
        .map_err(|e| ApiError::Internal(format!("serializing scene {}: {e}", r.id)))?;
    v["links"] = links(&r.id);
    Ok(v)
}

/// The `encoder` of a JSON answer: `{name, dim}`, null for an embedding query.
pub(crate) fn encoder_json(encoder: Option<&FeatureEncoder>) -> serde_json::Value {
    encoder.map_or(
        serde_json::Value::Null,
        |e| json!({"name": e.name, "dim": e.dim}),
    )
}

/// Sets `headers` on `r`. Header values are visible ASCII: anything else is replaced.
pub(crate) fn set_headers(r: &mut Response, headers: &[(&'static str, String)]) {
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
pub(crate) fn query_header_list(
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
pub(crate) fn query_headers(
    r: &mut Response,
    encoder: Option<&FeatureEncoder>,
    warning: Option<&str>,
) {
    set_headers(r, &query_header_list(encoder, warning));
}

pub(crate) fn binary(bytes: Vec<u8>, headers: &[(&'static str, String)]) -> Response {
    let mut r = ([(header::CONTENT_TYPE, "application/octet-stream")], bytes).into_response();
    set_headers(&mut r, headers);
    r
}

/// PLY has no registered media type: answered as bytes, with an attachment name.
pub(crate) const PLY_TYPE: &str = "application/octet-stream";

/// A path removed when dropped: what whole-scene work wrote, gone on every way out (once
/// the finished file is open, removing its name frees it when the download ends).
/// Headers of an answer, as (name, value).
pub(crate) type AnswerHeaders = Vec<(&'static str, String)>;

/// Runs `write` as whole-scene work ([`WorkGate::run`]): it writes a file to the staging path
/// it is given and returns the answer's headers; the work then opens the file and removes its
/// name, and the open file is streamed. A failed or abandoned request leaves nothing in
/// `staging/`: the writers remove partial files, the work removes the rest.
pub(crate) async fn whole_scene_file(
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
