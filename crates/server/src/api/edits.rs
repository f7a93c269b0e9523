//! Kept edits: create, list, status, delete; the selection body the edit and export routes share.

use std::collections::HashMap;

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Deserialize;
use serde_json::json;

use lightsplat_core::edit::Op;

use crate::error::ApiError;
use crate::service::{EditSelection, SelectionInput};
use crate::service::{QueryInput, TextOptions};

use super::common::*;
use super::select::{mode_of, no_query_string, text_input, ModeName};

/// A selection in a JSON body: exactly one of `text`, `embedding`, `clusters`, `indices`;
/// `mode`/`delta` for a text or an embedding; `dilate` grows any of them by a radius.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SelectionBody {
    pub(super) text: Option<String>,
    pub(super) embedding: Option<Vec<f32>>,
    pub(super) clusters: Option<Vec<u16>>,
    pub(super) indices: Option<Vec<u32>>,
    pub(super) mode: Option<ModeName>,
    pub(super) delta: Option<f32>,
    pub(super) dilate: Option<f32>,
}

impl SelectionBody {
    pub(super) fn resolve(self) -> Result<EditSelection, ApiError> {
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
pub(super) const MAX_OPS: usize = 64;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct EditBody {
    // Parsed straight into its type (not through a JSON value): a 16 MB index list costs its
    // 4 bytes an index, and a key given twice is refused here as at the top level.
    pub(super) selection: SelectionBody,
    pub(super) ops: Vec<Op>,
    /// Keep the result as an edit of the scene (201, its record) instead of answering the PLY.
    pub(super) store: Option<bool>,
    pub(super) model: Option<String>,
    pub(super) strict: Option<bool>,
}

pub(super) fn edit_json(
    record: &crate::edit_store::EditRecord,
) -> Result<serde_json::Value, ApiError> {
    let mut v = serde_json::to_value(record)
        .map_err(|e| ApiError::Internal(format!("serializing edit {}: {e}", record.id)))?;
    v["links"] = edit_links(&record.scene, &record.id);
    Ok(v)
}

pub(super) async fn create_edit(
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
        always_select: false,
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

pub(super) async fn list_edits(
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

pub(super) async fn edit_status(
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

pub(super) async fn delete_edit(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
) -> Result<StatusCode, ApiError> {
    let t = Target::from_path(params)?;
    let eid = t.eid.unwrap_or_default();
    let service = st.service.clone();
    blocking(move || service.delete_edit(&t.id, &eid)).await?;
    Ok(StatusCode::NO_CONTENT)
}
