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

use crate::preprocessing::PreprocessMode;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use lightsplat_core::distill::{Counts, DistillParams, Timings};
use lightsplat_core::fs::{rename_durable, write_atomic};

/// What a running job is doing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStage {
    /// Opening the scene and reading the Gaussians.
    #[default]
    Loading,
    /// Computing the language features from the photos (SAM masks, CLIP features); the
    /// record's `views_done`/`views_total` count photos meanwhile.
    Preprocess,
    /// Probing a few views for `thresholds=auto`.
    Calibrate,
    /// Rendering the views with fused feature injection.
    Inject,
    /// 3D-aware filtering, the mask graph and its components.
    Cluster,
    /// Writing the field.
    Saving,
}

/// Why a job failed, for clients to act on: a stable code and a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobErrorCode {
    /// The scene's files are unusable (malformed, missing, inconsistent).
    InvalidScene,
    /// The distillation parameters cannot be used on this scene.
    InvalidParameters,
    /// The scene is beyond what a field can hold (too many clusters or Gaussians).
    TooLarge,
    /// The renderer failed (GPU device lost, out of GPU memory, ...).
    RenderFailed,
    /// Writing or loading the field failed on the server's side.
    Storage,
    /// Preprocessing the photos failed in its models (ONNX Runtime, SAM, CLIP).
    PreprocessFailed,
    /// A bug: the job panicked.
    Internal,
}

/// A failed job's error, as every API error: `{code, message}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobFailure {
    pub code: JobErrorCode,
    pub message: String,
}

impl JobFailure {
    pub fn new(code: JobErrorCode, message: impl Into<String>) -> Self {
        JobFailure {
            code,
            message: message.into(),
        }
    }
}

impl<'de> Deserialize<'de> for JobFailure {
    /// Also reads the plain-string errors that records written before error codes hold.
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Stored {
            Structured { code: JobErrorCode, message: String },
            Plain(String),
        }
        Ok(match Stored::deserialize(d)? {
            Stored::Structured { code, message } => JobFailure { code, message },
            Stored::Plain(message) => JobFailure {
                code: JobErrorCode::Internal,
                message,
            },
        })
    }
}

/// Where a scene's job stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum JobState {
    Queued,
    Running {
        stage: JobStage,
        views_done: usize,
        views_total: usize,
    },
    Ready {
        counts: Counts,
        timings: Timings,
        /// Bytes this scene keeps in memory for queries (field, cluster table).
        resident_bytes: usize,
        /// What the counts say about the thresholds (few masks kept, ...); absent when healthy.
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        warnings: Vec<String>,
        /// With `thresholds=auto`: the τ_contrib and τ_noise derived and what the probe measured.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        calibration: Option<Box<lightsplat_core::distill::calibrate::Calibration>>,
    },
    Failed {
        error: JobFailure,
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

    /// A job in this state is over (it will not run again by itself).
    pub fn is_final(&self) -> bool {
        matches!(
            self,
            JobState::Ready { .. } | JobState::Failed { .. } | JobState::Canceled
        )
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRecord {
    pub id: String,
    pub name: String,
    pub params: DistillParams,
    /// Seconds since the Unix epoch: when the upload was acknowledged (the job enqueued).
    pub created: u64,
    /// Last change of the record.
    pub updated: u64,
    /// When a worker last started the job.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started: Option<u64>,
    /// When the job reached a final state (ready, failed, canceled).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finished: Option<u64>,
    /// How many times a worker has started this job (a restart after a crash adds one).
    pub attempts: u32,
    /// The upload's `preprocess=`: whether the job computes the language features first.
    #[serde(default, skip_serializing_if = "PreprocessMode::is_auto")]
    pub preprocess: PreprocessMode,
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
        write_atomic(&self.scene_dir(&record.id).join("scene.json"), &bytes)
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
        rename_durable(&dir, &trash)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_old_plain_errors_still_read() {
        let record = SceneRecord {
            id: "abc".into(),
            name: "room".into(),
            params: DistillParams::default(),
            created: 1,
            updated: 2,
            started: Some(2),
            finished: None,
            attempts: 1,
            preprocess: PreprocessMode::Auto,
            state: JobState::Running {
                stage: JobStage::Inject,
                views_done: 3,
                views_total: 9,
            },
        };
        let json = serde_json::to_string(&record).unwrap();
        assert!(json.contains("\"stage\":\"inject\""), "{json}");
        assert_eq!(serde_json::from_str::<SceneRecord>(&json).unwrap(), record);

        let failed = SceneRecord {
            state: JobState::Failed {
                error: JobFailure::new(JobErrorCode::InvalidScene, "no PLY"),
            },
            ..record.clone()
        };
        let json = serde_json::to_value(&failed).unwrap();
        assert_eq!(json["error"]["code"], "invalid_scene");
        assert_eq!(json["error"]["message"], "no PLY");

        // A record written before error codes and start/finish times existed.
        let mut old = serde_json::to_value(&failed).unwrap();
        old["error"] = serde_json::json!("the PLY is truncated");
        old.as_object_mut().unwrap().remove("started");
        let read: SceneRecord = serde_json::from_value(old).unwrap();
        assert_eq!(
            read.state,
            JobState::Failed {
                error: JobFailure::new(JobErrorCode::Internal, "the PLY is truncated")
            }
        );
        assert_eq!(read.started, None);
    }
}
