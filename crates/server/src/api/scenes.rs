//! Scenes: list, status, cancel, delete, and uploads (streamed to disk, unpacked on the blocking pool).

use crate::preprocessing::PreprocessMode;
use axum::body::{Body, Bytes};
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use futures_util::StreamExt;
use serde_json::json;
use tokio::io::AsyncWriteExt;

use lightsplat_core::distill::{DistillOverrides, DistillParams};

use crate::error::ApiError;

use super::common::*;
use super::select::no_query_string;

pub(super) async fn list_scenes(State(st): St) -> Result<Json<serde_json::Value>, ApiError> {
    let scenes = st
        .service
        .list()
        .iter()
        .map(record_json)
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Json(json!({ "scenes": scenes })))
}

pub(super) async fn scene_status(
    State(st): St,
    Path(id): Path<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let id = scene_id(&id)?;
    Ok(Json(record_json(&st.service.get(id)?)?))
}

pub(super) async fn cancel_scene(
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

pub(super) async fn delete_scene(
    State(st): St,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let id = scene_id(&id)?.to_string();
    let service = st.service.clone();
    blocking(move || service.delete(&id)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// An upload's query string: `name` and the distillation overrides (the same
/// [`DistillOverrides`] the command line takes).
pub(super) struct UploadQuery {
    pub(super) name: Option<String>,
    pub(super) params: DistillParams,
    pub(super) preprocess: PreprocessMode,
}

pub(super) fn parse_upload_query(raw: Option<String>) -> Result<UploadQuery, ApiError> {
    let mut pairs: Vec<(String, String)> = parse_query(raw)?;
    let mut name = None;
    let mut preprocess = None;
    pairs.retain(|(k, v)| match k.as_str() {
        "name" => {
            name = Some(v.clone());
            false
        }
        "preprocess" => {
            preprocess = Some(v.clone());
            false
        }
        _ => true,
    });
    let preprocess: PreprocessMode = match preprocess {
        Some(v) => v.parse().map_err(ApiError::BadRequest)?,
        None => PreprocessMode::Auto,
    };
    // The rest is the overrides; re-encoded so serde checks names and values in one place.
    let rest = serde_urlencoded::to_string(&pairs)
        .map_err(|e| ApiError::BadRequest(format!("query string: {e}")))?;
    let overrides: DistillOverrides = parse_query(Some(rest))?;
    let params = overrides.resolve().map_err(ApiError::BadRequest)?;
    if let Some(n) = &name {
        check_scene_name(n)?;
    }
    Ok(UploadQuery {
        name,
        params,
        preprocess,
    })
}

/// Longest scene name accepted, in characters.
pub const MAX_NAME_CHARS: usize = 256;

/// A scene name is shown in lists and written to logs: bounded, and no control characters
/// (a newline in a name would forge log lines).
pub(super) fn check_scene_name(name: &str) -> Result<(), ApiError> {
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

pub(super) const ARCHIVE_TYPES: &[&str] = &[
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

pub(super) async fn upload_scene(
    State(st): St,
    headers: HeaderMap,
    RawQuery(raw): RawQuery,
    body: Body,
) -> Response {
    let mut stream = body.into_data_stream();
    match receive_upload(&st, &headers, raw, &mut stream).await {
        Ok(r) => {
            st.service.metrics.uploads_accepted.inc();
            r
        }
        Err(e) => {
            st.service.metrics.uploads_refused.inc();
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

pub(super) async fn receive_upload(
    st: &AppState,
    headers: &HeaderMap,
    raw: Option<String>,
    stream: &mut axum::body::BodyDataStream,
) -> Result<Response, ApiError> {
    let q = parse_upload_query(raw)?;
    let params = q.params;
    let preprocess = q.preprocess;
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
        service.submit_archive(&path, name, params, preprocess)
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
