//! The kept edits of the ready scenes (`scenes/<id>/edits/<eid>/`: `edit.json`, `scene.ply`,
//! `field/`, and for an index selection `selection.bitmask`), as records in memory and fields
//! loaded on use. A leaf: it knows the files and the records, not the service.
//!
//! Bounded: a record holds its selection compactly ([`StoredSelection`]: an index selection
//! keeps only its count, its set goes to `selection.bitmask`, one bit per Gaussian), and an
//! edit's field is loaded on first use and may be dropped again under the resident budget.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::{Mutex, RwLock};
use serde::{Deserialize, Deserializer, Serialize};

use lightsplat_core::edit::Op;
use lightsplat_core::field::Field;

use crate::resident::Resident;
use crate::store::Store;

/// What a kept edit selected, as its record keeps it: exactly one of `text`, `embedding`,
/// `clusters` (sorted, each once) or `indices_count`, with `mode`/`delta` for a query and
/// `dilate` when it was grown.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredSelection {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub embedding: Option<Vec<f32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clusters: Option<Vec<u16>>,
    /// An index selection: how many distinct Gaussians it named (the set itself is the edit's
    /// `selection.bitmask`, bit i%8 of byte i/8, as `select?format=bitmask` answers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub indices_count: Option<usize>,
    /// `top1` or `multi` (a text or embedding selection).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dilate: Option<f32>,
}

impl StoredSelection {
    /// A record written before selections were stored compactly kept the request's
    /// selection as given (`{"indices": [...]}` among them): read it into the compact form.
    fn from_json(v: serde_json::Value) -> Result<StoredSelection, String> {
        let mut v = v;
        let indices = v.as_object_mut().and_then(|o| o.remove("indices"));
        let mut s: StoredSelection = serde_json::from_value(v).map_err(|e| e.to_string())?;
        if let Some(list) = indices {
            let list: Vec<u32> = serde_json::from_value(list).map_err(|e| e.to_string())?;
            let mut list = list;
            list.sort_unstable();
            list.dedup();
            s.indices_count = Some(list.len());
        }
        Ok(s)
    }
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
        let stored = StoredSelection {
            indices_count: Some(3),
            dilate: Some(0.5),
            ..Default::default()
        };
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
        let text: EditRecord = serde_json::from_value(serde_json::json!({
            "id": "e", "scene": "s", "created": 1, "ops": [{"op": "remove"}],
            "selection": {"text": "cup", "mode": "multi", "delta": 0.1},
            "selected": 3, "gaussians": 10, "edited": 0, "bytes": 100
        }))
        .unwrap();
        assert_eq!(text.selection.text.as_deref(), Some("cup"));
        assert_eq!(text.selection.mode.as_deref(), Some("multi"));
    }
}
