//! Edits over HTTP: an operation list on a selection of a ready scene, written as a PLY for the
//! client to download, or kept as a derived scene (`scenes/<id>/edits/<eid>/`: `edit.json`,
//! `scene.ply`, `field/`) that renders with the scene's cameras and answers queries. Exports
//! (labels, segmentation colours, the selection alone) are written the same way. Knows no
//! HTTP: the transport hands in parsed requests and streams the files.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::RwLock;
use serde::{Deserialize, Serialize};

use lightsplat_core::edit::{self, EditSummary, Op, Plan, Selector};
use lightsplat_core::field::Field;
use lightsplat_core::query::{self, labels_u16, SelectMode};
use lightsplat_core::scene::ply::PlyStream;

use crate::error::ApiError;
use crate::service::{QueryInput, Resident, Service, TextOptions};
use crate::store::{self, Store};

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
}

/// A selection with its dilation radius.
#[derive(Debug, Clone)]
pub struct EditSelection {
    pub what: SelectionInput,
    pub dilate: Option<f32>,
}

/// A kept edit, as `edit.json` and `GET /scenes/{id}/edits/{eid}` show it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EditRecord {
    pub id: String,
    pub scene: String,
    /// Unix seconds.
    pub created: u64,
    pub ops: Vec<Op>,
    /// The request's selection, as given.
    pub selection: serde_json::Value,
    pub selected: usize,
    pub gaussians: usize,
    pub edited: usize,
    pub bytes: u64,
}

/// A kept edit in memory.
pub struct EditEntry {
    pub record: EditRecord,
    pub resident: Arc<Resident>,
}

/// The kept edits of every scene.
#[derive(Default)]
pub struct EditStore {
    map: RwLock<HashMap<String, BTreeMap<String, Arc<EditEntry>>>>,
}

fn edit_dir(store: &Store, scene: &str, eid: &str) -> PathBuf {
    store.scene_dir(scene).join("edits").join(eid)
}

impl EditStore {
    /// Loads the kept edits of `scene` from disk (unreadable ones are reported and skipped).
    pub fn load(&self, store: &Store, scene: &str) {
        let dir = store.scene_dir(scene).join("edits");
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return;
        };
        for e in entries.flatten() {
            if let Some(eid) = e.file_name().to_str() {
                if let Err(err) = self.load_one(store, scene, eid) {
                    tracing::warn!("edit {}: not loaded ({err})", e.path().display());
                }
            }
        }
    }

    /// Loads one kept edit from the local copy.
    fn load_one(&self, store: &Store, scene: &str, eid: &str) -> Result<(), String> {
        let d = edit_dir(store, scene, eid);
        let bytes = std::fs::read(d.join("edit.json")).map_err(|e| e.to_string())?;
        let record: EditRecord = serde_json::from_slice(&bytes).map_err(|e| e.to_string())?;
        let (field, meta) = Field::load(&d.join("field")).map_err(|e| e.to_string())?;
        self.insert(Arc::new(EditEntry {
            record,
            resident: Arc::new(Resident::edited(field, meta, d.join("scene.ply"))),
        }));
        Ok(())
    }

    pub fn get(&self, scene: &str, eid: &str) -> Result<Arc<EditEntry>, ApiError> {
        self.map
            .read()
            .get(scene)
            .and_then(|m| m.get(eid))
            .cloned()
            .ok_or_else(|| ApiError::NotFound(format!("scene {scene:?} has no edit {eid:?}")))
    }

    pub fn list(&self, scene: &str) -> Vec<EditRecord> {
        self.map
            .read()
            .get(scene)
            .map(|m| m.values().map(|e| e.record.clone()).collect())
            .unwrap_or_default()
    }

    pub fn remove_scene(&self, scene: &str) {
        self.map.write().remove(scene);
    }

    fn insert(&self, entry: Arc<EditEntry>) {
        self.map
            .write()
            .entry(entry.record.scene.clone())
            .or_default()
            .insert(entry.record.id.clone(), entry);
    }

    fn remove(&self, scene: &str, eid: &str) -> bool {
        self.map
            .write()
            .get_mut(scene)
            .is_some_and(|m| m.remove(eid).is_some())
    }
}

/// What writing an edit did.
pub struct EditOutcome {
    pub summary: EditSummary,
    pub plan: Plan,
    /// A text selection's warning (see [`lightsplat_core::query::encoder_warning`]).
    pub warning: Option<String>,
    pub selected: usize,
}

/// What to export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExportKind {
    Labels,
    #[serde(alias = "colors")]
    Colours,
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
    ) -> Result<Masked, ApiError> {
        let positions = if needs_positions || selection.dilate.is_some() {
            Some(
                ply.positions()
                    .map_err(|e| ApiError::Internal(e.to_string()))?,
            )
        } else {
            None
        };
        let (selector, warning) = match &selection.what {
            SelectionInput::Query { input, mode } => {
                let (embedding, encoder) = self.embedding(resident, input, text)?;
                let warning = Service::check_text(resident, encoder, &embedding, text)?;
                (
                    Selector::Query {
                        embedding,
                        mode: *mode,
                    },
                    warning,
                )
            }
            SelectionInput::Clusters(c) => (Selector::Clusters(c.clone()), None),
            SelectionInput::Indices(i) => (Selector::Indices(i.clone()), None),
        };
        let dilate = match (selection.dilate, positions.as_deref()) {
            (Some(r), Some(p)) => Some((r, p)),
            _ => None,
        };
        let mask = edit::select(&resident.field, &selector, dilate)?;
        Ok(Masked {
            mask,
            positions,
            warning,
        })
    }

    /// Kept edit `eid` of scene `id`. With a shared backing, the store says whether it still
    /// exists (another replica may have deleted it) and supplies it if this process has none.
    pub fn edit(&self, id: &str, eid: &str) -> Result<Arc<EditEntry>, ApiError> {
        if !store::valid_id(eid) {
            return Err(ApiError::NotFound(format!(
                "scene {id:?} has no edit {eid:?}"
            )));
        }
        if self.backing.shared() {
            if !self.backing.fetch_edit(id, eid)? {
                self.edits.remove(id, eid);
                return Err(ApiError::NotFound(format!(
                    "scene {id:?} has no edit {eid:?}"
                )));
            }
            if self.edits.get(id, eid).is_err() {
                self.edits
                    .load_one(self.store(), id, eid)
                    .map_err(|e| ApiError::Internal(format!("loading edit {eid}: {e}")))?;
            }
        }
        self.edits.get(id, eid)
    }

    /// Scene `id`'s kept edits (with a shared backing, every process's).
    pub fn edit_records(&self, id: &str) -> Result<Vec<EditRecord>, ApiError> {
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

    /// The scene `id`, or its kept edit `eid`.
    pub fn target(&self, id: &str, eid: Option<&str>) -> Result<Arc<Resident>, ApiError> {
        match eid {
            None => self.resident(id),
            Some(eid) => {
                // The scene must still be there (and ready) for its edits to be.
                self.resident(id)?;
                Ok(self.edit(id, eid)?.resident.clone())
            }
        }
    }

    /// Applies `ops` to the selection of `resident` (scene `id` or one of its edits) and
    /// writes the edited PLY to `out`.
    pub fn edit_to_file(
        &self,
        id: &str,
        resident: &Resident,
        selection: &EditSelection,
        ops: &[Op],
        text: &TextOptions,
        out: &Path,
    ) -> Result<EditOutcome, ApiError> {
        let ply_path = self.ply_path(id, resident)?;
        let ply = PlyStream::open(&ply_path).map_err(|e| ApiError::Internal(e.to_string()))?;
        if ply.count() != resident.field.n_gaussians() {
            return Err(ApiError::Internal(format!(
                "the PLY has {} Gaussians, the field {}",
                ply.count(),
                resident.field.n_gaussians()
            )));
        }
        let Masked {
            mask,
            positions,
            warning,
        } = self.edit_mask(resident, &ply, selection, text, Plan::needs_positions(ops))?;
        let selected = mask.iter().filter(|&&m| m).count();
        let plan = Plan::new(&mask, ops, positions.as_deref())?;
        let summary = edit::write_edited(&ply_path, &plan, out)?;
        Ok(EditOutcome {
            summary,
            plan,
            warning,
            selected,
        })
    }

    /// Applies `ops` and keeps the result as an edit of scene `id`.
    pub fn store_edit(
        &self,
        id: &str,
        selection: &EditSelection,
        selection_json: serde_json::Value,
        ops: &[Op],
        text: &TextOptions,
    ) -> Result<(EditRecord, Option<String>), ApiError> {
        let resident = self.resident(id)?;
        let eid = store::new_id();
        let dir = edit_dir(self.store(), id, &eid);
        let tmp = self.store().staging_dir().join(format!("edit-{eid}"));
        std::fs::create_dir_all(&tmp)
            .map_err(|e| ApiError::Internal(format!("staging an edit: {e}")))?;
        let result = (|| {
            let ply = tmp.join("scene.ply");
            let EditOutcome {
                summary,
                plan,
                warning,
                selected,
            } = self.edit_to_file(id, &resident, selection, ops, text, &ply)?;
            let field = resident.field.subset(&plan.keep);
            let meta = resident
                .meta
                .for_edited_ply(&ply, field.n_gaussians())
                .map_err(|e| ApiError::Internal(e.to_string()))?;
            field
                .save(&tmp.join("field"), &meta)
                .map_err(|e| ApiError::Internal(e.to_string()))?;
            let record = EditRecord {
                id: eid.clone(),
                scene: id.to_string(),
                created: store::now(),
                ops: ops.to_vec(),
                selection: selection_json,
                selected,
                gaussians: summary.written,
                edited: summary.edited,
                bytes: summary.bytes,
            };
            let json = serde_json::to_vec_pretty(&record)
                .map_err(|e| ApiError::Internal(e.to_string()))?;
            lightsplat_core::fs::write_atomic(&tmp.join("edit.json"), &json)
                .map_err(|e| ApiError::Internal(format!("writing edit.json: {e}")))?;
            lightsplat_core::fs::create_dir_durable(dir.parent().unwrap_or(&dir))
                .map_err(|e| ApiError::Internal(format!("storing the edit: {e}")))?;
            lightsplat_core::fs::rename_durable(&tmp, &dir)
                .map_err(|e| ApiError::Internal(format!("storing the edit: {e}")))?;
            let (field, meta) =
                Field::load(&dir.join("field")).map_err(|e| ApiError::Internal(e.to_string()))?;
            self.edits.insert(Arc::new(EditEntry {
                record: record.clone(),
                resident: Arc::new(Resident::edited(field, meta, dir.join("scene.ply"))),
            }));
            // Shared with the other replicas before the 201.
            if let Err(e) = self.backing.commit_edit(id, &eid, &json) {
                self.edits.remove(id, &eid);
                let _ = std::fs::remove_dir_all(&dir);
                return Err(e.into());
            }
            // A scene deleted while its edit was written takes the edit with it.
            if self.resident(id).is_err() {
                self.edits.remove(id, &eid);
                let _ = std::fs::remove_dir_all(&dir);
                return Err(ApiError::NotFound(format!("no scene {id:?}")));
            }
            Ok((record, warning))
        })();
        if tmp.exists() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        result
    }

    /// Deletes a kept edit.
    pub fn delete_edit(&self, id: &str, eid: &str) -> Result<(), ApiError> {
        self.edit(id, eid)?;
        self.backing.remove_edit(id, eid)?;
        self.edits.remove(id, eid);
        let dir = edit_dir(self.store(), id, eid);
        std::fs::remove_dir_all(&dir)
            .map_err(|e| ApiError::Internal(format!("removing the edit: {e}")))
    }

    /// Writes an export of scene `id` to `out`: the scene with `cluster_id`/`label`, in
    /// segmentation colours (by class with `classes`, else by cluster), or the selection alone.
    pub fn export_to_file(
        &self,
        id: &str,
        eid: Option<&str>,
        req: &ExportRequest,
        out: &Path,
    ) -> Result<(EditSummary, Option<String>), ApiError> {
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
            Some(self.segment_in(resident.clone(), classes, text)?)
        };
        let warning = labels.as_ref().and_then(|a| a.warning.clone());
        let summary = match *kind {
            ExportKind::Labels => {
                let n = resident.field.n_gaussians();
                let labels = labels
                    .map(|a| labels_u16(&a.value))
                    .unwrap_or_else(|| vec![query::NO_LABEL_U16; n]);
                edit::write_labelled(&ply_path, &resident.field.cluster_ids, &labels, out)?
            }
            ExportKind::Colours => {
                let groups = labels
                    .map(|a| labels_u16(&a.value))
                    .unwrap_or_else(|| resident.field.cluster_ids.clone());
                edit::write_segmentation_colours(&ply_path, &groups, out)?
            }
            ExportKind::Selection => {
                let selection = selection.as_ref().ok_or_else(|| {
                    ApiError::BadRequest(
                        "as=selection needs a selection (text, embedding, clusters or indices)"
                            .into(),
                    )
                })?;
                let o = self.edit_to_file(id, &resident, selection, &[Op::Extract], text, out)?;
                return Ok((o.summary, o.warning));
            }
        };
        Ok((summary, warning))
    }
}
