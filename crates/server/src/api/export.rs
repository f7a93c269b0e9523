//! Export: an edited, extracted or labelled PLY of a scene or kept edit.

use std::collections::HashMap;
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::response::Response;
use serde::Deserialize;

use lightsplat_core::edit::selector::FlatSelection;
use lightsplat_core::edit::LeafMode;

use crate::error::ApiError;
use crate::service::{ExportKind, ExportRequest};
use crate::service::{QueryInput, TextOptions};

use super::common::*;
use super::edits::SelectionBody;
use super::files::target_ply;
use super::select::{no_query_string, text_input, ModeName};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ExportBody {
    #[serde(rename = "as")]
    pub(super) kind: ExportKind,
    pub(super) classes: Option<Vec<String>>,
    pub(super) embeddings: Option<Vec<Vec<f32>>>,
    pub(super) selection: Option<SelectionBody>,
    pub(super) model: Option<String>,
    pub(super) strict: Option<bool>,
    pub(super) always_select: Option<bool>,
}

/// `GET .../export?as=...`: the same export with its parameters in the query string; lists
/// are comma-separated (`classes=chair,table`, `clusters=3,7`), `q` selects by text.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ExportQuery {
    #[serde(rename = "as")]
    pub(super) kind: Option<ExportKind>,
    pub(super) classes: Option<String>,
    pub(super) q: Option<String>,
    pub(super) clusters: Option<String>,
    pub(super) mode: Option<ModeName>,
    pub(super) delta: Option<f32>,
    pub(super) dilate: Option<f32>,
    pub(super) model: Option<String>,
    pub(super) strict: Option<bool>,
    pub(super) always_select: Option<bool>,
}

pub(super) fn comma_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::to_string)
        .collect()
}

pub(super) async fn export_get(
    State(st): St,
    Path(params): Path<HashMap<String, String>>,
    RawQuery(raw): RawQuery,
) -> Result<Response, ApiError> {
    let t = Target::from_path(params)?;
    let q: ExportQuery = parse_query(raw)?;
    let kind = q
        .kind
        .ok_or_else(|| ApiError::BadRequest("missing as=labels|colors|selection".into()))?;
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
        let flat = FlatSelection {
            text: q.q,
            clusters,
            mode: q.mode.map(|m| match m {
                ModeName::Top1 => LeafMode::Top1,
                ModeName::Multi => LeafMode::Multi,
            }),
            delta: q.delta,
            dilate: q.dilate,
            ..Default::default()
        };
        Some(SelectionBody(
            flat.into_expr().map_err(ApiError::BadRequest)?,
        ))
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
        always_select: q.always_select,
    };
    run_export(st, t, body).await
}

pub(super) async fn export(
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

pub(super) async fn run_export(
    st: Arc<AppState>,
    t: Target,
    b: ExportBody,
) -> Result<Response, ApiError> {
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
                "as=selection needs a selection ({\"text\": ...}, {\"clusters\": [...]}, \
                 {\"indices\": [...]} or an expression such as {\"union\": [...]})"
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
            "classes apply to as=labels and as=colors".into(),
        ));
    }
    let request = ExportRequest {
        kind: b.kind,
        classes,
        selection,
        text: TextOptions {
            model: b.model,
            strict: b.strict.unwrap_or(false),
            always_select: b.always_select.unwrap_or(false),
        },
    };
    // The scene (or edit) must be there before a place is spent on it.
    target_ply(&st, &t).await?;
    let kind_name = match b.kind {
        ExportKind::Labels => "labels",
        // The file's name as it always was (colors is the value's name, colours read too).
        ExportKind::Colors => "colours",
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
