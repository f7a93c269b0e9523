//! What the server keeps on disk, under `--data`:
//!
//! ```text
//! scenes/<id>/scene.json   the record (name, parameters, job state), replaced atomically
//! scenes/<id>/input/       the uploaded scene, staged before the upload is acknowledged
//! scenes/<id>/field/       field.safetensors + meta.json once the job is done
//! staging/                 uploads being received or checked (never acknowledged; purged on start)
//! trash/                   deleted scenes on their way out (purged on start)
//! ```
//!
//! A record is written before the 202 is sent, so a scene the client heard about survives a
//! kill -9; a job found `queued` or `running` on start is queued again.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::distill::{Counts, DistillParams, Timings};

/// Where a scene's job stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum JobState {
    Queued,
    Running {
        /// `loading`, `inject` (rendering views and injecting features), `cluster`, `saving`.
        stage: String,
        views_done: usize,
        views_total: usize,
    },
    Ready {
        counts: Counts,
        timings: Timings,
        /// Bytes this scene keeps in memory for queries (field, cluster table).
        resident_bytes: usize,
    },
    Failed {
        error: String,
    },
    Canceled,
}

impl JobState {
    pub fn name(&self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running { .. } => "running",
            JobState::Ready { .. } => "ready",
            JobState::Failed { .. } => "failed",
            JobState::Canceled => "canceled",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    pub id: String,
    pub name: String,
    pub params: DistillParams,
    /// Seconds since the Unix epoch.
    pub created: u64,
    pub updated: u64,
    /// How many times a worker has started this job (a restart after a crash adds one).
    pub attempts: u32,
    #[serde(flatten)]
    pub state: JobState,
}

pub fn now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

#[derive(Debug, Clone)]
pub struct Store {
    pub root: PathBuf,
}

impl Store {
    /// Opens (creating) the data directory and clears what was never acknowledged.
    pub fn open(root: &Path) -> std::io::Result<Store> {
        for d in ["scenes", "staging", "trash"] {
            std::fs::create_dir_all(root.join(d))?;
        }
        for d in ["staging", "trash"] {
            for e in std::fs::read_dir(root.join(d))?.flatten() {
                let p = e.path();
                let r = if p.is_dir() {
                    std::fs::remove_dir_all(&p)
                } else {
                    std::fs::remove_file(&p)
                };
                if let Err(err) = r {
                    tracing::warn!("could not clear {}: {err}", p.display());
                }
            }
        }
        Ok(Store {
            root: root.to_path_buf(),
        })
    }

    pub fn scene_dir(&self, id: &str) -> PathBuf {
        self.root.join("scenes").join(id)
    }
    pub fn input_dir(&self, id: &str) -> PathBuf {
        self.scene_dir(id).join("input")
    }
    pub fn field_dir(&self, id: &str) -> PathBuf {
        self.scene_dir(id).join("field")
    }
    pub fn staging_dir(&self) -> PathBuf {
        self.root.join("staging")
    }

    pub fn save(&self, record: &SceneRecord) -> std::io::Result<()> {
        let bytes = serde_json::to_vec_pretty(record).map_err(std::io::Error::other)?;
        crate::field::write_atomic(&self.scene_dir(&record.id).join("scene.json"), &bytes)
    }

    /// Every readable record; unreadable ones are reported and skipped (never fatal).
    pub fn load_all(&self) -> Vec<SceneRecord> {
        let mut out = Vec::new();
        let Ok(dir) = std::fs::read_dir(self.root.join("scenes")) else {
            return out;
        };
        for e in dir.flatten() {
            let path = e.path().join("scene.json");
            if !path.is_file() {
                // A directory without a record was never acknowledged (or a delete raced a
                // finishing job): remove it.
                tracing::warn!("removing {} (no scene.json)", e.path().display());
                let _ = std::fs::remove_dir_all(e.path());
                continue;
            }
            match std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<SceneRecord>(&b).map_err(|e| e.to_string()))
            {
                Ok(r) if e.file_name().to_str() == Some(r.id.as_str()) => out.push(r),
                Ok(r) => tracing::warn!(
                    "{}: id {} does not match its directory; skipped",
                    path.display(),
                    r.id
                ),
                Err(err) => {
                    tracing::warn!("{}: unreadable record ({err}); skipped", path.display())
                }
            }
        }
        out.sort_by(|a, b| (a.created, &a.id).cmp(&(b.created, &b.id)));
        out
    }

    /// Moves a scene out of `scenes/` at once (so a crash cannot bring it back), then deletes
    /// it.
    pub fn remove(&self, id: &str) -> std::io::Result<()> {
        let dir = self.scene_dir(id);
        if !dir.exists() {
            return Ok(());
        }
        let trash = self
            .root
            .join("trash")
            .join(format!("{id}-{}", rand::random::<u32>()));
        std::fs::rename(&dir, &trash)?;
        std::fs::remove_dir_all(&trash)
    }
}

/// A fresh scene id: 16 hex digits.
pub fn new_id() -> String {
    format!("{:016x}", rand::random::<u64>())
}

/// Ids are ours (hex) or `demo`; anything else cannot name a scene, and is never joined into a
/// path.
pub fn valid_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
}
