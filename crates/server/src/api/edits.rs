//! Kept edits: create, list, status, delete; the selection body the edit and export routes share.

use std::collections::HashMap;

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Deserialize;
use serde_json::json;

use lightsplat_core::edit::{Op, QueryLeaf, SelectionExpr};

use crate::error::ApiError;
use crate::service::TextOptions;
use crate::service::{EditSelection, SelectionInput};

use super::common::*;
use super::select::{mode_of, no_query_string, text_input};

/// A selection in a JSON body: a selection expression in core's JSON form
/// ([`SelectionExpr`]), the flat selection of before included: exactly one of `text`,
/// `embedding`, `clusters`, `indices`, `box`, `sphere`, `union`, `intersection`,
/// `difference`, `grow`, `shrink`; `mode`/`delta` for a text or an embedding; `dilate` grows
/// a leaf. Its structure and bounds are refused while parsing (400), its numbers by
/// [`SelectionBody::resolve`] (422 invalid_edit, as a bad dilation always was).
#[derive(Deserialize)]
#[serde(transparent)]
pub(super) struct SelectionBody(pub(super) SelectionExpr);

impl SelectionBody {
    pub(super) fn resolve(self) -> Result<EditSelection, ApiError> {
        // A leaf without a mode takes the select routes' default, filled in now so the kept
        // edit's record names the mode it used.
        let expr = self.0.with_default_mode(mode_of(None, None)?);
        for leaf in expr.query_leaves() {
            if let QueryLeaf::Text(t) = leaf {
                text_input(t.clone())?; // empty or too long: 400, as on the select routes
            }
        }
        expr.check().map_err(ApiError::from)?;
        Ok(EditSelection {
            what: SelectionInput::Expr(expr),
            dilate: None,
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
    pub(super) always_select: Option<bool>,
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
        always_select: b.always_select.unwrap_or(false),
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
