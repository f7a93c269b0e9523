//! What `meta.json` holds beside the tensors: the distillation report (parameters, counts,
//! per-stage timings) and the identity of the scene the field was distilled from.

use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::{io_err, Field, FieldError, FORMAT_VERSION};
use crate::fs::file_xxh3;
use crate::params::DistillParams;
use crate::scene::{FeatureEncoder, SceneSource};

/// Wall times per stage, seconds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Reading mask maps and feature tables (overlapped with rendering by a prefetch thread;
    /// this is the time the pipeline waited for it).
    pub load_wait: f64,
    /// The `thresholds=auto` probe (0 for preset thresholds).
    #[serde(default)]
    pub calibrate: f64,
    /// Rasterization with fused injection, all views.
    pub render_inject: f64,
    /// 3D-aware filtering and per-Gaussian assignment.
    pub filter: f64,
    /// Mask graph, components and cluster features.
    pub cluster: f64,
    pub total: f64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    pub gaussians: usize,
    pub views: usize,
    /// Masks of the chosen level listed in the feature tables.
    pub masks_in_tables: usize,
    /// Masks of the chosen level that appear in the mask maps.
    pub masks_visible: usize,
    /// Masks that reached at least one Gaussian with w ≥ τ_contrib.
    pub masks_with_gaussians: usize,
    /// Masks kept by the 3D-aware filter.
    pub masks_kept: usize,
    /// Σ |G_k| over kept masks: the (mask, Gaussian) memberships held for clustering.
    pub kept_memberships: usize,
    pub graph_edges: usize,
    pub overlapping_mask_pairs: usize,
    pub clusters: usize,
    /// Clusters that own at least one Gaussian.
    pub clusters_nonempty: usize,
    pub gaussians_assigned: usize,
    /// Refined method, `composite`: kept masks set aside as composites.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub masks_composite: Option<usize>,
    /// Refined method, `merge`: clusters before the containment pass joined some.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clusters_before_merge: Option<usize>,
    /// Refined method, `coverage`: Gaussians that took their neighbours' cluster (included in
    /// `gaussians_assigned`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaussians_filled: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillReport {
    pub params: DistillParams,
    pub backend: String,
    pub counts: Counts,
    pub timings: Timings,
    /// How `thresholds=auto` derived τ_contrib and τ_noise (absent for preset thresholds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::distill::calibrate::Calibration>,
    /// What the counts say about the thresholds (`distill::diagnose`); empty when healthy.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// Identity of the scene a field was distilled from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneIdentity {
    /// PLY path relative to the data or model folder holding it.
    pub ply: String,
    /// The `iteration_N` of the PLY, when it came from `point_cloud/iteration_N/`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ply_iteration: Option<u64>,
    /// Every iteration that had a PLY (the highest was taken).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ply_iterations: Vec<u64>,
    /// Where the cameras came from (`cameras.json`, `sparse/0 (COLMAP binary)`, ...).
    #[serde(default)]
    pub camera_source: String,
    /// Cameras that had no language features (skipped).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub views_skipped: Vec<String>,
    pub ply_bytes: u64,
    /// xxh3-64 of the PLY file, hex.
    pub ply_xxh3: String,
    pub gaussians: usize,
    /// View names in processing order (the `view` index of the mask provenance).
    pub views: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputFile {
    pub path: String,
    pub bytes: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldMeta {
    pub format_version: u32,
    pub lightsplat_version: String,
    pub created_unix: u64,
    pub feature_dim: usize,
    pub clusters: usize,
    pub scene: SceneIdentity,
    /// The text encoder whose space the features speak, when the scene records it
    /// (`language_features/encoder.json`).
    #[serde(default)]
    pub feature_encoder: Option<FeatureEncoder>,
    pub inputs: Vec<InputFile>,
    pub distill: DistillReport,
    /// The class names of a labelled export's `label` property (index = label), when it was
    /// written with classes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_classes: Option<Vec<String>>,
}

impl FieldMeta {
    /// The metadata of a field just distilled from `source`.
    pub fn describe(
        source: &SceneSource,
        n_gaussians: usize,
        field: &Field,
        report: DistillReport,
    ) -> Result<FieldMeta, FieldError> {
        let ply = &source.ply_path;
        Ok(FieldMeta {
            format_version: FORMAT_VERSION,
            lightsplat_version: env!("CARGO_PKG_VERSION").to_string(),
            created_unix: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            feature_dim: field.dim,
            clusters: field.n_clusters(),
            scene: SceneIdentity {
                ply: source.layout.relative(ply),
                ply_iteration: source.layout.ply_iteration,
                ply_iterations: source.layout.iterations.clone(),
                camera_source: source.layout.cameras.label(),
                views_skipped: source.report.skipped_without_features.clone(),
                ply_bytes: std::fs::metadata(ply).map_err(io_err(ply))?.len(),
                ply_xxh3: file_xxh3(ply).map_err(io_err(ply))?,
                gaussians: n_gaussians,
                views: source.views.iter().map(|v| v.name.clone()).collect(),
            },
            feature_encoder: source.feature_encoder.clone(),
            inputs: source
                .input_files()
                .into_iter()
                .map(|(path, bytes)| InputFile { path, bytes })
                .collect(),
            distill: report,
            label_classes: None,
        })
    }

    /// The metadata of this field's subset for an edited PLY at `ply` with `n_gaussians`: the
    /// scene identity names the new PLY (its size and hash), everything else is kept.
    pub fn for_edited_ply(&self, ply: &Path, n_gaussians: usize) -> Result<FieldMeta, FieldError> {
        let mut meta = self.clone();
        meta.scene.ply = ply
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        meta.scene.ply_iteration = None;
        meta.scene.ply_iterations = Vec::new();
        meta.scene.ply_bytes = std::fs::metadata(ply).map_err(io_err(ply))?.len();
        meta.scene.ply_xxh3 = file_xxh3(ply).map_err(io_err(ply))?;
        meta.scene.gaussians = n_gaussians;
        // Its labels are the export's to name, if it is one.
        meta.label_classes = None;
        Ok(meta)
    }

    /// Refuses a scene whose PLY is not the one the field was distilled from.
    pub fn check_scene(&self, ply_path: &Path, n_gaussians: usize) -> Result<(), FieldError> {
        if n_gaussians != self.scene.gaussians {
            return Err(FieldError::SceneMismatch(format!(
                "{} has {n_gaussians} Gaussians, the field was made for {}",
                ply_path.display(),
                self.scene.gaussians
            )));
        }
        let bytes = std::fs::metadata(ply_path).map_err(io_err(ply_path))?.len();
        if bytes != self.scene.ply_bytes {
            return Err(FieldError::SceneMismatch(format!(
                "{} is {bytes} bytes, the field's PLY was {}",
                ply_path.display(),
                self.scene.ply_bytes
            )));
        }
        let hash = file_xxh3(ply_path).map_err(io_err(ply_path))?;
        if hash != self.scene.ply_xxh3 {
            return Err(FieldError::SceneMismatch(format!(
                "{} has xxh3 {hash}, the field's PLY had {}",
                ply_path.display(),
                self.scene.ply_xxh3
            )));
        }
        Ok(())
    }
}
