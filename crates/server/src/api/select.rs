//! Queries on a scene or kept edit: select (GET and POST), segment, the selection as a PLY, cluster ids.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use serde_json::json;

use lightsplat_core::edit::Op;
use lightsplat_core::query::{labels_u16, SelectMode, SelectionFormat, DEFAULT_MULTI_DELTA};

use lightsplat_core::cancel::Cancel;

use crate::error::ApiError;
use crate::service::{EditSelection, SelectionInput};
use crate::service::{QueryInput, TextOptions};

use super::common::*;

#[derive(Debug, Clone, Copy, Deserialize, Serialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub(super) enum ModeName {
    #[default]
    Top1,
    Multi,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SelectGet {
    pub(super) q: Option<String>,
    pub(super) mode: Option<ModeName>,
    pub(super) delta: Option<f32>,
    pub(super) negatives: Option<String>,
    pub(super) format: Option<SelectionFormat>,
    pub(super) indices: Option<bool>,
    pub(super) camera: Option<String>,
    pub(super) overlay: Option<bool>,
    pub(super) model: Option<String>,
    pub(super) strict: Option<bool>,
    pub(super) always_select: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SelectPost {
    pub(super) text: Option<String>,
    pub(super) embedding: Option<Vec<f32>>,
    pub(super) mode: Option<ModeName>,
    pub(super) delta: Option<f32>,
    pub(super) negatives: Option<NegativesBody>,
    pub(super) format: Option<SelectionFormat>,
    pub(super) indices: Option<bool>,
    pub(super) camera: Option<String>,
    pub(super) overlay: Option<bool>,
    pub(super) model: Option<String>,
    pub(super) strict: Option<bool>,
    pub(super) always_select: Option<bool>,
}

/// `negatives` in a JSON body: `"canonical"` / `"a,b"` as in the query string, or a list.
#[derive(Deserialize)]
#[serde(untagged)]
pub(super) enum NegativesBody {
    List(Vec<String>),
    Text(String),
}

/// The negative phrases of a select request (none: ranked by cosine).
pub(super) fn negatives_of(list: Option<NegativesBody>) -> Result<Option<Vec<String>>, ApiError> {
    Ok(match list {
        None => None,
        Some(NegativesBody::Text(t)) => Some(lightsplat_core::query::negative_phrases(&t)?),
        // Checked by `Service::select_in`, before anything is encoded.
        Some(NegativesBody::List(l)) => Some(l),
    })
}

pub(super) struct SelectRequest {
    pub(super) input: QueryInput,
    pub(super) mode: SelectMode,
    /// Rank by relevancy against these phrases (LERF's score) instead of the cosine.
    pub(super) negatives: Option<Vec<String>>,
    pub(super) format: SelectionFormat,
    /// JSON: list the indices (default) or only the clusters (a viewer that has the cluster ids).
    pub(super) with_indices: bool,
    pub(super) camera: Option<String>,
    pub(super) overlay: bool,
    pub(super) text: TextOptions,
}

pub(super) fn mode_of(mode: Option<ModeName>, delta: Option<f32>) -> Result<SelectMode, ApiError> {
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

pub(super) fn text_input(text: String) -> Result<QueryInput, ApiError> {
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

pub(super) async fn select_get(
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
            always_select: q.always_select.unwrap_or(false),
        },
    };
    run_select(st, target, req).await
}

/// POST routes take their parameters in the JSON body; a query string is refused rather than
/// silently ignored.
pub(super) fn no_query_string(raw: &Option<String>, route: &str) -> Result<(), ApiError> {
    match raw.as_deref() {
        Some(q) if !q.is_empty() => Err(ApiError::BadRequest(format!(
            "POST {route} takes its parameters in the JSON body, not the query string ({q:?}); \
             move them into the body"
        ))),
        _ => Ok(()),
    }
}

pub(super) async fn select_post(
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
            always_select: b.always_select.unwrap_or(false),
        },
    };
    run_select(st, target, req).await
}

pub(super) async fn run_select(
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
        let matched = answer.match_test.is_none_or(|m| m.matched);
        let meta = [
            ("x-lightsplat-count", count.to_string()),
            ("x-lightsplat-gaussians", n.to_string()),
            ("x-lightsplat-match", matched.to_string()),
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
                "match": matched,
                "best_score": answer.match_test.map(|m| m.best_score),
                "match_score": answer.match_test.and_then(|m| m.score),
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
                let mut r = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
                set_headers(&mut r, &meta);
                r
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
        set_headers(
            &mut response,
            &[("x-lightsplat-match", matched.to_string())],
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
pub(super) struct SegmentBody {
    pub(super) classes: Option<Vec<String>>,
    pub(super) embeddings: Option<Vec<Vec<f32>>>,
    pub(super) format: Option<SegmentFormat>,
    pub(super) model: Option<String>,
    pub(super) strict: Option<bool>,
    /// Label every clustered Gaussian with its most similar class, matching or not.
    pub(super) label_all: Option<bool>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub(super) enum SegmentFormat {
    #[default]
    Json,
    U16,
}

pub(super) async fn segment(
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
        always_select: false,
    };
    let label_all = b.label_all.unwrap_or(false);
    let service = st.service.clone();
    let started = Instant::now();
    let eid = target.eid.clone();
    // Encodes up to --max-classes texts and labels every Gaussian: whole-scene work.
    let response = st
        .work
        .run(move |_| {
            let resident = service.target(&id, eid.as_deref())?;
            let answer = service.segment_in(resident, &inputs, &text, label_all)?;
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

/// `format=ply`: the selected Gaussians alone, every property kept.
pub(super) async fn select_ply(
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

/// Every Gaussian's cluster id, little-endian u16 (65535 = unassigned), in PLY order: what a
/// viewer needs to highlight clusters and to pick one under the cursor.
pub(super) async fn cluster_ids(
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
