//! Files of a scene or kept edit: the field, the PLY and its `.splat`, cameras, RGB renders.

use std::collections::HashMap;
use std::path::PathBuf;

use axum::body::Body;
use axum::extract::{Path, RawQuery, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Deserialize;
use serde_json::json;

use crate::error::ApiError;

use super::common::*;

pub(super) async fn download_field(
    State(st): St,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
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

/// The PLY a scene (or edit) renders, off the async threads (finding it may load a field).
pub(super) async fn target_ply(st: &AppState, t: &Target) -> Result<PathBuf, ApiError> {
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
pub(super) async fn download_ply(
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
pub(super) async fn serve_file(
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
pub(super) async fn download_splat(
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
pub(super) async fn list_cameras(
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

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RenderQuery {
    pub(super) camera: Option<String>,
}

/// The plain RGB render from a training camera (CPU; seconds on a large scene).
pub(super) async fn render_rgb(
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
