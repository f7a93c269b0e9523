//! Edits over HTTP: an operation list on a selection of a ready scene, written as a PLY for the
//! client to download, or kept as a derived scene (see [`crate::edit_store`]) that renders
//! with the scene's cameras and answers queries. Exports (labels, segmentation colours, the
//! selection alone) are written the same way. Knows no HTTP: the transport hands in parsed
//! requests and streams the files.
//!
//! Every function here is whole-scene work: it runs under a place of the work budget
//! (`crate::work`) and checks the [`Cancel`] it is given, so an abandoned request stops and
//! removes what it wrote.

use std::path::Path;
use std::sync::Arc;

use serde::Deserialize;

use lightsplat_core::cancel::Cancel;
use lightsplat_core::edit::{
    self, EditSummary, Op, Plan, QueryLeaf, SelectionExpr, SelectorInputs,
};
use lightsplat_core::query::{self, labels_u16, SelectMode};
use lightsplat_core::scene::ply::PlyStream;

use crate::edit_store::{edit_dir, EditEntry, EditRecord, StoredSelection, SELECTION_BITMASK};
use crate::resident::Resident;
use crate::service::ServiceError;
use crate::service::{QueryInput, Service, TextOptions};
use crate::store;

/// What an edit or export selects.
#[derive(Debug, Clone)]
pub enum SelectionInput {
    /// The clusters a text or an embedding selects under `mode`.
    Query {
        input: QueryInput,
        mode: SelectMode,
    },
    Clusters(Vec<u16>),
    Indices(Vec<u32>),
    /// A selection expression (union, intersection, difference, boxes, spheres, grow, shrink
    /// of selectors), its query leaves' modes filled in.
    Expr(SelectionExpr),
}

/// A selection with its dilation radius.
#[derive(Debug, Clone)]
pub struct EditSelection {
    pub what: SelectionInput,
    pub dilate: Option<f32>,
}

impl EditSelection {
    /// The selection as one expression (a dilation is a grow of it).
    pub fn expr(&self) -> SelectionExpr {
        let leaf = match &self.what {
            SelectionInput::Query { input, mode } => SelectionExpr::Query {
                query: match input {
                    QueryInput::Text(t) => QueryLeaf::Text(t.clone()),
                    QueryInput::Embedding(e) => QueryLeaf::Embedding(e.clone()),
                },
                mode: Some(*mode),
            },
            SelectionInput::Clusters(c) => SelectionExpr::Clusters(c.clone()),
            SelectionInput::Indices(i) => SelectionExpr::Indices(i.clone()),
            SelectionInput::Expr(e) => e.clone(),
        };
        match self.dilate {
            Some(radius) => SelectionExpr::Grow {
                radius,
                of: Box::new(leaf),
            },
            None => leaf,
        }
    }
}

/// A kept edit's record of `expr`: the expression, cluster lists sorted and each once, index
/// lists as their count (the set goes to `selection.bitmask`).
fn stored(expr: &SelectionExpr) -> StoredSelection {
    StoredSelection::of(&sorted_clusters(expr.clone()))
}

fn sorted_clusters(e: SelectionExpr) -> SelectionExpr {
    let all = |v: Vec<SelectionExpr>| v.into_iter().map(sorted_clusters).collect();
    match e {
        SelectionExpr::Clusters(mut c) => {
            c.sort_unstable();
            c.dedup();
            SelectionExpr::Clusters(c)
        }
        SelectionExpr::Union(v) => SelectionExpr::Union(all(v)),
        SelectionExpr::Intersection(v) => SelectionExpr::Intersection(all(v)),
        SelectionExpr::Difference(a, b) => {
            SelectionExpr::Difference(Box::new(sorted_clusters(*a)), Box::new(sorted_clusters(*b)))
        }
        SelectionExpr::Grow { radius, of } => SelectionExpr::Grow {
            radius,
            of: Box::new(sorted_clusters(*of)),
        },
        SelectionExpr::Shrink { radius, of } => SelectionExpr::Shrink {
            radius,
            of: Box::new(sorted_clusters(*of)),
        },
        e => e,
    }
}

/// What writing an edit did.
pub struct EditOutcome {
    pub summary: EditSummary,
    pub plan: Plan,
    /// A text selection's warning (see [`lightsplat_core::query::encoder_warning`]); the
    /// distinct warnings of an expression's texts, joined by "; ".
    pub warning: Option<String>,
    pub selected: usize,
    /// Per Gaussian: selected.
    pub mask: Vec<bool>,
}

/// What to export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExportKind {
    Labels,
    #[serde(alias = "colours")]
    Colors,
    Selection,
}

/// A selection resolved on a scene: a flag per Gaussian, the positions when they were read, a
/// text query's warning.
struct Masked {
    mask: Vec<bool>,
    positions: Option<Vec<[f32; 3]>>,
    warning: Option<String>,
}

/// An export: what kind, the classes (labels, colours) or the selection (selection alone).
pub struct ExportRequest {
    pub kind: ExportKind,
    pub classes: Vec<QueryInput>,
    pub selection: Option<EditSelection>,
    pub text: TextOptions,
}

fn no_edit(id: &str, eid: &str) -> ServiceError {
    ServiceError::NotFound(format!("scene {id:?} has no edit {eid:?}"))
}

impl Service {
    /// The selection as a flag per Gaussian of `resident`, with the warning a text query
    /// carries (or its refusal under `strict`).
    fn edit_mask(
        &self,
        resident: &Resident,
        ply: &PlyStream,
        selection: &EditSelection,
        text: &TextOptions,
        needs_positions: bool,
        cancel: &Cancel,
    ) -> Result<Masked, ServiceError> {
        let expr = selection.expr();
        let positions = if needs_positions || expr.needs_positions() {
            Some(ply.positions(cancel).map_err(edit::EditError::from)?)
        } else {
            None
        };
        // Every query leaf through the one text path, each with its warning (or its refusal
        // under `strict`).
        let mut embeddings = Vec::new();
        let mut warnings: Vec<String> = Vec::new();
        // A query that names nothing in the scene selects nothing (unless always_select).
        let mut matched = Vec::new();
        let mut unmatched: Vec<String> = Vec::new();
        for leaf in expr.query_leaves() {
            cancel.check().map_err(edit::EditError::from)?;
            let input = match leaf {
                QueryLeaf::Text(t) => QueryInput::Text(t.clone()),
                QueryLeaf::Embedding(e) => QueryInput::Embedding(e.clone()),
            };
            let (embedding, warning, names_something) =
                self.checked_embedding(resident, &input, text)?;
            let keep = names_something || text.always_select;
            matched.push(keep);
            if keep {
                embeddings.push(embedding);
            } else {
                unmatched.push(match leaf {
                    QueryLeaf::Text(t) => format!("{t:?}"),
                    QueryLeaf::Embedding(_) => "an embedding".into(),
                });
            }
            if let Some(w) = warning.filter(|w| !warnings.contains(w)) {
                warnings.push(w);
            }
        }
        if !unmatched.is_empty() {
            warnings.push(format!(
                "no match: {} names nothing in this scene and selects nothing \
                 (always_select=true takes its best clusters)",
                unmatched.join(", ")
            ));
        }
        let expr = expr.without_unmatched(&matched);
        let warning = (!warnings.is_empty()).then(|| warnings.join("; "));
        let inputs = SelectorInputs {
            embeddings: &embeddings,
            positions: positions.as_deref(),
            // The HTTP routes fill each leaf's mode when they read the request; this is the
            // same default for a selection built in code.
            default_mode: SelectMode::Top1,
        };
        let mask = edit::evaluate(&resident.field, &expr, &inputs, cancel)?;
        if !unmatched.is_empty() && !mask.contains(&true) {
            return Err(ServiceError::InvalidEdit(format!(
                "no match: {} names nothing in this scene, so the selection is empty and \
                 nothing was edited (always_select=true edits its best clusters)",
                unmatched.join(", ")
            )));
        }
        Ok(Masked {
            mask,
            positions,
            warning,
        })
    }

    /// Kept edit `eid` of scene `id`. With a shared backing, the store says whether it still
    /// exists (another replica may have deleted it) and supplies it if this process has none.
    pub fn edit(&self, id: &str, eid: &str) -> Result<Arc<EditEntry>, ServiceError> {
        if !store::valid_id(eid) {
            return Err(no_edit(id, eid));
        }
        if self.backing.shared() {
            if !self.backing.fetch_edit(id, eid)? {
                self.edits.remove(id, eid);
                return Err(no_edit(id, eid));
            }
            if self.edits.get(id, eid).is_none() {
                self.edits
                    .load_one(self.store(), id, eid)
                    .map_err(|e| ServiceError::Internal(format!("loading edit {eid}: {e}")))?;
            }
        }
        self.edits.get(id, eid).ok_or_else(|| no_edit(id, eid))
    }

    /// Scene `id`'s kept edits (with a shared backing, every process's).
    pub fn edit_records(&self, id: &str) -> Result<Vec<EditRecord>, ServiceError> {
        match self.backing.shared_edits(id)? {
            None => Ok(self.edits.list(id)),
            Some(records) => {
                let mut out: Vec<EditRecord> = records
                    .iter()
                    .filter_map(|b| serde_json::from_slice(b).ok())
                    .collect();
                out.sort_by(|a, b| a.id.cmp(&b.id));
                Ok(out)
            }
        }
    }

    /// Applies `ops` to the selection of `resident` (scene `id` or one of its edits) and
    /// writes the edited PLY to `out` (nothing is left there on an error or a cancel).
    #[allow(clippy::too_many_arguments)]
    pub fn edit_to_file(
        &self,
        id: &str,
        resident: &Resident,
        selection: &EditSelection,
        ops: &[Op],
        text: &TextOptions,
        out: &Path,
        cancel: &Cancel,
    ) -> Result<EditOutcome, ServiceError> {
        let ply_path = self.ply_path(id, resident)?;
        let ply = PlyStream::open(&ply_path).map_err(|e| ServiceError::Internal(e.to_string()))?;
        if ply.count() != resident.field.n_gaussians() {
            return Err(ServiceError::Internal(format!(
                "the PLY has {} Gaussians, the field {}",
                ply.count(),
                resident.field.n_gaussians()
            )));
        }
        let Masked {
            mask,
            positions,
            warning,
        } = self.edit_mask(
            resident,
            &ply,
            selection,
            text,
            Plan::needs_positions(ops),
            cancel,
        )?;
        let selected = mask.iter().filter(|&&m| m).count();
        let plan = Plan::new(&mask, ops, positions.as_deref())?;
        drop(positions);
        let summary = edit::write_edited(&ply_path, &plan, out, cancel)?;
        Ok(EditOutcome {
            summary,
            plan,
            warning,
            selected,
            mask,
        })
    }

    /// Refuses a new kept edit of scene `id` past the caps: `adding` more PLY bytes (0 before
    /// the edit is written) would exceed `--max-kept-edit-bytes`, or the scene has
    /// `--max-kept-edits` already.
    fn check_edit_caps(&self, id: &str, adding: u64) -> Result<(), ServiceError> {
        let records = self.edit_records(id)?;
        let limits = &self.config.limits;
        if records.len() >= limits.max_kept_edits {
            return Err(ServiceError::TooManyEdits(format!(
                "scene {id} has {} kept edits, as many as this server keeps per scene \
                 (--max-kept-edits {}); delete one first",
                records.len(),
                limits.max_kept_edits
            )));
        }
        let kept: u64 = records.iter().map(|r| r.bytes).sum();
        if kept.saturating_add(adding) > limits.max_kept_edit_bytes
            || (adding == 0 && kept >= limits.max_kept_edit_bytes)
        {
            return Err(ServiceError::TooLarge(format!(
                "scene {id}'s kept edits hold {kept} bytes of PLY{}; this server keeps at most \
                 {} per scene (--max-kept-edit-bytes); delete some first",
                if adding > 0 {
                    format!(" and this one would add {adding}")
                } else {
                    String::new()
                },
                limits.max_kept_edit_bytes
            )));
        }
        Ok(())
    }

    /// Applies `ops` and keeps the result as an edit of scene `id`.
    pub fn store_edit(
        &self,
        id: &str,
        selection: &EditSelection,
        ops: &[Op],
        text: &TextOptions,
        cancel: &Cancel,
    ) -> Result<(EditRecord, Option<String>), ServiceError> {
        let resident = self.resident(id)?;
        // Refused before any work when the scene's edits are at a cap already.
        self.check_edit_caps(id, 0)?;
        let eid = store::new_id();
        let dir = edit_dir(self.store(), id, &eid);
        let tmp = self.store().staging_dir().join(format!("edit-{eid}"));
        std::fs::create_dir_all(&tmp)
            .map_err(|e| ServiceError::Internal(format!("staging an edit: {e}")))?;
        let internal =
            |what: &str, e: &dyn std::fmt::Display| ServiceError::Internal(format!("{what}: {e}"));
        let result = (|| {
            let ply = tmp.join("scene.ply");
            let EditOutcome {
                summary,
                plan,
                warning,
                selected,
                mask,
            } = self.edit_to_file(id, &resident, selection, ops, text, &ply, cancel)?;
            cancel.check().map_err(edit::EditError::from)?;
            let field = resident.field.subset(&plan.keep);
            let meta = resident
                .meta
                .for_edited_ply(&ply, field.n_gaussians())
                .map_err(|e| internal("describing the edit's field", &e))?;
            field
                .save(&tmp.join("field"), &meta)
                .map_err(|e| internal("saving the edit's field", &e))?;
            // Indices are kept as a count in the record; the Gaussians the selection picked
            // are kept here, so the edit can be told again.
            let expr = selection.expr();
            if expr.has_indices() {
                let bits = query::Selection {
                    clusters: Vec::new(),
                    indices: (0..mask.len() as u32)
                        .filter(|&i| mask[i as usize])
                        .collect(),
                }
                .bitmask(mask.len());
                lightsplat_core::fs::write_atomic(&tmp.join(SELECTION_BITMASK), &bits)
                    .map_err(|e| internal("writing the selection", &e))?;
            }
            let record = EditRecord {
                id: eid.clone(),
                scene: id.to_string(),
                created: store::now(),
                ops: ops.to_vec(),
                selection: stored(&expr),
                selected,
                gaussians: summary.written,
                edited: summary.edited,
                bytes: summary.bytes,
            };
            let json = serde_json::to_vec_pretty(&record)
                .map_err(|e| internal("serializing the edit", &e))?;
            lightsplat_core::fs::write_atomic(&tmp.join("edit.json"), &json)
                .map_err(|e| internal("writing edit.json", &e))?;
            cancel.check().map_err(edit::EditError::from)?;
            // The caps again, with this edit's size, and the commit, one edit at a time.
            let _commit = self.edits.commit_lock();
            self.check_edit_caps(id, summary.bytes)?;
            self.in_scene_dir(id, || {
                let edits = dir.parent().unwrap_or(&dir);
                lightsplat_core::fs::create_dir_durable(edits)
                    .and_then(|_| lightsplat_core::fs::rename_durable(&tmp, &dir))
                    .map_err(|e| internal("storing the edit", &e))?;
                self.edits.insert(
                    record.clone(),
                    dir.clone(),
                    Some(Arc::new(Resident::edited(
                        field,
                        meta,
                        dir.join("scene.ply"),
                    ))),
                );
                // Shared with the other replicas before the 201.
                if let Err(e) = self.backing.commit_edit(id, &eid, &json) {
                    self.edits.remove(id, &eid);
                    let _ = std::fs::remove_dir_all(&dir);
                    return Err(e.into());
                }
                Ok(())
            })?;
            Ok((record, warning))
        })();
        if tmp.exists() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        if result.is_ok() {
            self.enforce_resident_budget(None);
        }
        result
    }

    /// Deletes a kept edit. A request reading it meanwhile finishes (it holds its files
    /// open) or finds it gone (404); a file being cached into its folder waits or is refused.
    pub fn delete_edit(&self, id: &str, eid: &str) -> Result<(), ServiceError> {
        self.edit(id, eid)?;
        self.backing.remove_edit(id, eid)?;
        self.in_scene_dir_exclusive(id, || {
            if !self.edits.remove(id, eid) {
                return Err(no_edit(id, eid)); // deleted by a request beside this one
            }
            let dir = edit_dir(self.store(), id, eid);
            match std::fs::remove_dir_all(&dir) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    Err(ServiceError::Internal(format!("removing the edit: {e}")))
                }
                _ => Ok(()),
            }
        })
    }

    /// Writes an export of scene `id` to `out`: the scene with `cluster_id`/`label`, in
    /// segmentation colours (by class with `classes`, else by cluster), or the selection alone.
    pub fn export_to_file(
        &self,
        id: &str,
        eid: Option<&str>,
        req: &ExportRequest,
        out: &Path,
        cancel: &Cancel,
    ) -> Result<(EditSummary, Option<String>), ServiceError> {
        let ExportRequest {
            kind,
            classes,
            selection,
            text,
        } = req;
        let resident = self.target(id, eid)?;
        let ply_path = self.ply_path(id, &resident)?;
        let labels = if classes.is_empty() {
            None
        } else {
            Some(self.segment_in(resident.clone(), classes, text, false)?)
        };
        cancel.check().map_err(edit::EditError::from)?;
        let warning = labels.as_ref().and_then(|a| a.warning.clone());
        let summary = match *kind {
            ExportKind::Labels => {
                let n = resident.field.n_gaussians();
                let labels = labels
                    .map(|a| labels_u16(&a.value))
                    .unwrap_or_else(|| vec![query::NO_LABEL_U16; n]);
                // Each label's name in the header: the class text, or which embedding.
                let names: Vec<String> = classes
                    .iter()
                    .enumerate()
                    .map(|(k, c)| match c {
                        QueryInput::Text(t) => t.trim().to_string(),
                        QueryInput::Embedding(_) => format!("embedding {k}"),
                    })
                    .collect();
                edit::write_labelled(
                    &ply_path,
                    &resident.field.cluster_ids,
                    &labels,
                    &names,
                    out,
                    cancel,
                )?
            }
            ExportKind::Colors => {
                let groups = labels
                    .map(|a| labels_u16(&a.value))
                    .unwrap_or_else(|| resident.field.cluster_ids.clone());
                edit::write_segmentation_colours(&ply_path, &groups, out, cancel)?
            }
            ExportKind::Selection => {
                let selection = selection.as_ref().ok_or_else(|| {
                    ServiceError::InvalidInput(
                        "as=selection needs a selection (text, embedding, clusters, indices, box, \
                         sphere or a combination)"
                            .into(),
                    )
                })?;
                let o = self.edit_to_file(
                    id,
                    &resident,
                    selection,
                    &[Op::Extract {}],
                    text,
                    out,
                    cancel,
                )?;
                return Ok((o.summary, o.warning));
            }
        };
        Ok((summary, warning))
    }
}
