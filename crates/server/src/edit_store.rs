//! The kept edits of the ready scenes (`scenes/<id>/edits/<eid>/`: `edit.json`, `scene.ply`,
//! `field/`, and for a selection that names indices `selection.bitmask`), as records in memory and fields
//! loaded on use. A leaf: it knows the files and the records, not the service.
//!
//! Bounded: a record holds its selection compactly ([`StoredSelection`]: an index list keeps
//! only its count, the selected set goes to `selection.bitmask`, one bit per Gaussian), and an
//! edit's field is loaded on first use and may be dropped again under the resident budget.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::{Mutex, RwLock};
use serde::{Deserialize, Deserializer, Serialize};

use lightsplat_core::edit::{Op, SelectionExpr};
use lightsplat_core::field::Field;

use crate::resident::Resident;
use crate::store::Store;

/// What a kept edit selected, as its record keeps it: the selection expression in its JSON
/// form (a flat selection as it always was: exactly one of `text`, `embedding`, `clusters`,
/// `indices_count`, with `mode`/`delta` for a query and `dilate` when it was grown), clusters
/// sorted and each once, and every index list as `indices_count`, the distinct Gaussians it
/// named (the set the edit selected is its `selection.bitmask`, bit i%8 of byte i/8, as
/// `select?format=bitmask` answers).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct StoredSelection(pub serde_json::Value);

impl StoredSelection {
    pub fn of(expr: &SelectionExpr) -> StoredSelection {
        StoredSelection(expr.to_json(true))
    }

    /// A record written before selections were stored compactly kept the request's
    /// selection as given (`{"indices": [...]}` among them): read every index list into its
    /// count.
    fn from_json(v: serde_json::Value) -> Result<StoredSelection, String> {
        if !v.is_object() {
            return Err(format!("a selection is an object, got {v}"));
        }
        Ok(StoredSelection(compact_indices(v)?))
    }
}

fn compact_indices(v: serde_json::Value) -> Result<serde_json::Value, String> {
    use serde_json::Value;
    Ok(match v {
        Value::Object(o) => {
            let mut out = serde_json::Map::new();
            for (k, v) in o {
                if k == "indices" {
                    let mut list: Vec<u32> =
                        serde_json::from_value(v).map_err(|e| e.to_string())?;
                    list.sort_unstable();
                    list.dedup();
                    out.insert("indices_count".into(), list.len().into());
                } else {
                    out.insert(k, compact_indices(v)?);
                }
            }
            Value::Object(out)
        }
        Value::Array(a) if a.iter().any(Value::is_object) => Value::Array(
            a.into_iter()
                .map(compact_indices)
                .collect::<Result<_, _>>()?,
        ),
        v => v,
    })
}

fn stored_selection<'de, D: Deserializer<'de>>(d: D) -> Result<StoredSelection, D::Error> {
    let v = serde_json::Value::deserialize(d)?;
    StoredSelection::from_json(v).map_err(serde::de::Error::custom)
}

/// A kept edit, as `edit.json` and `GET /scenes/{id}/edits/{eid}` show it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EditRecord {
    pub id: String,
    pub scene: String,
    /// Unix seconds.
    pub created: u64,
    pub ops: Vec<Op>,
    #[serde(deserialize_with = "stored_selection")]
    pub selection: StoredSelection,
    pub selected: usize,
    pub gaussians: usize,
    pub edited: usize,
    /// Size of the edit's PLY.
    pub bytes: u64,
}

/// The file an index selection's set is kept in, beside `edit.json`.
pub const SELECTION_BITMASK: &str = "selection.bitmask";

/// A kept edit: its record, and its field loaded on first use.
pub struct EditEntry {
    pub record: EditRecord,
    dir: PathBuf,
    resident: Mutex<Option<Arc<Resident>>>,
    /// One load at a time.
    loading: Mutex<()>,
}

impl EditEntry {
    /// The edit's field in memory, loaded from its folder if it is not.
    pub fn resident(&self) -> Result<Arc<Resident>, String> {
        if let Some(r) = self.loaded() {
            r.touch();
            return Ok(r);
        }
        let _one = self.loading.lock();
        if let Some(r) = self.loaded() {
            return Ok(r);
        }
        let (field, meta) = Field::load(&self.dir.join("field")).map_err(|e| e.to_string())?;
        let r = Arc::new(Resident::edited(field, meta, self.dir.join("scene.ply")));
        *self.resident.lock() = Some(r.clone());
        Ok(r)
    }

    /// The edit's field if it is in memory now.
    pub fn loaded(&self) -> Option<Arc<Resident>> {
        self.resident.lock().clone()
    }

    /// Drops the field from memory (the resident budget); the next use loads it again.
    pub fn evict(&self) {
        *self.resident.lock() = None;
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// The kept edits of every scene.
#[derive(Default)]
pub struct EditStore {
    map: RwLock<HashMap<String, BTreeMap<String, Arc<EditEntry>>>>,
    /// Serializes the commits of new edits (the caps are checked under it).
    commits: Mutex<()>,
}

pub fn edit_dir(store: &Store, scene: &str, eid: &str) -> PathBuf {
    store.scene_dir(scene).join("edits").join(eid)
}

impl EditStore {
    /// Records the kept edits of `scene` found on disk (unreadable ones are reported and
    /// skipped); their fields load on first use.
    pub fn load(&self, store: &Store, scene: &str) {
        let dir = store.scene_dir(scene).join("edits");
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return;
        };
        for e in entries.flatten() {
            if let Some(eid) = e.file_name().to_str() {
                if let Err(err) = self.load_one(store, scene, eid) {
                    tracing::warn!("edit {scene}/{eid}: not loaded ({err})");
                }
            }
        }
    }

    /// Records one kept edit from the local copy.
    pub fn load_one(&self, store: &Store, scene: &str, eid: &str) -> Result<(), String> {
        let dir = edit_dir(store, scene, eid);
        let bytes = std::fs::read(dir.join("edit.json")).map_err(|e| e.to_string())?;
        let record: EditRecord = serde_json::from_slice(&bytes).map_err(|e| e.to_string())?;
        if !dir.join("field").join("field.safetensors").is_file() {
            return Err("its field is missing".into());
        }
        self.insert(record, dir, None);
        Ok(())
    }

    pub fn get(&self, scene: &str, eid: &str) -> Option<Arc<EditEntry>> {
        self.map.read().get(scene).and_then(|m| m.get(eid)).cloned()
    }

    pub fn list(&self, scene: &str) -> Vec<EditRecord> {
        self.map
            .read()
            .get(scene)
            .map(|m| m.values().map(|e| e.record.clone()).collect())
            .unwrap_or_default()
    }

    /// Every kept edit in memory (for the resident budget and /metrics).
    pub fn entries(&self) -> Vec<Arc<EditEntry>> {
        self.map
            .read()
            .values()
            .flat_map(|m| m.values().cloned())
            .collect()
    }

    pub fn remove_scene(&self, scene: &str) {
        self.map.write().remove(scene);
    }

    /// Records a kept edit whose folder is `dir`, with its field if already loaded.
    pub fn insert(&self, record: EditRecord, dir: PathBuf, resident: Option<Arc<Resident>>) {
        let entry = Arc::new(EditEntry {
            record,
            dir,
            resident: Mutex::new(resident),
            loading: Mutex::new(()),
        });
        self.map
            .write()
            .entry(entry.record.scene.clone())
            .or_default()
            .insert(entry.record.id.clone(), entry);
    }

    pub fn remove(&self, scene: &str, eid: &str) -> bool {
        self.map
            .write()
            .get_mut(scene)
            .is_some_and(|m| m.remove(eid).is_some())
    }

    /// Held while a new edit is checked against the caps and committed.
    pub fn commit_lock(&self) -> parking_lot::MutexGuard<'_, ()> {
        self.commits.lock()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_keeps_an_index_selection_as_its_count_and_reads_the_old_form() {
        let expr: SelectionExpr =
            serde_json::from_value(serde_json::json!({"indices": [5, 1, 5, 5, 2], "dilate": 0.5}))
                .unwrap();
        let stored = StoredSelection::of(&expr);
        assert_eq!(
            serde_json::to_value(&stored).unwrap(),
            serde_json::json!({"indices_count": 3, "dilate": 0.5})
        );
        // A record from before: the request's selection as given, duplicates and all.
        let old = serde_json::json!({
            "id": "e", "scene": "s", "created": 1, "ops": [{"op": "remove"}],
            "selection": {"indices": [5, 1, 5, 5, 2], "dilate": 0.5},
            "selected": 3, "gaussians": 10, "edited": 0, "bytes": 100
        });
        let r: EditRecord = serde_json::from_value(old).unwrap();
        assert_eq!(r.selection, stored);
        // A record of the compact flat form, as written before expressions: read as it is.
        let flat = serde_json::json!({"text": "cup", "mode": "multi", "delta": 0.1});
        let text: EditRecord = serde_json::from_value(serde_json::json!({
            "id": "e", "scene": "s", "created": 1, "ops": [{"op": "remove"}],
            "selection": flat.clone(),
            "selected": 3, "gaussians": 10, "edited": 0, "bytes": 100
        }))
        .unwrap();
        assert_eq!(text.selection.0, flat);
        // An expression keeps its shape, its index lists as counts, at any depth.
        let expr: SelectionExpr = serde_json::from_value(serde_json::json!({"difference": [
            {"union": [{"text": "sofa", "mode": "top1"}, {"indices": [1, 2, 2]}]},
            {"shrink": {"radius": 0.1, "of": {"box": {"min": [0, 0, 0], "max": [1, 1, 1]}}}}
        ]}))
        .unwrap();
        let stored = serde_json::to_value(StoredSelection::of(&expr)).unwrap();
        assert_eq!(
            stored["difference"][0]["union"][1],
            serde_json::json!({"indices_count": 2})
        );
        assert_eq!(stored["difference"][1]["shrink"]["radius"], 0.1);
        let back: StoredSelection = serde_json::from_value::<EditRecord>(serde_json::json!({
            "id": "e", "scene": "s", "created": 1, "ops": [{"op": "remove"}],
            "selection": stored.clone(),
            "selected": 3, "gaussians": 10, "edited": 0, "bytes": 100
        }))
        .unwrap()
        .selection;
        assert_eq!(back.0, stored);
    }
}
