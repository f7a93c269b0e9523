//! The distilled field and its on-disk form: `field.safetensors` (tensors, loadable with
//! `safetensors.numpy.load_file`) and `meta.json` (parameters, counts, timings, inputs).

mod io;
pub mod meta;

use std::path::{Path, PathBuf};

pub use meta::{Counts, DistillReport, FieldMeta, InputFile, SceneIdentity, Timings};

/// Cluster id of a Gaussian that belongs to no cluster.
pub const NO_CLUSTER: u16 = u16::MAX;
/// Version of the on-disk layout; bumped on any incompatible change.
pub const FORMAT_VERSION: u32 = 1;
pub const FIELD_FILE: &str = "field.safetensors";
pub const META_FILE: &str = "meta.json";

/// Which mask each provenance row is, and what became of it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MaskProvenance {
    /// Index of the mask's view in `meta.scene.views`.
    pub view: Vec<u32>,
    /// Row of the mask in that view's `<name>_f.npy`.
    pub row: Vec<u32>,
    /// |G_k|: Gaussians it reached with w ≥ τ_contrib.
    pub size: Vec<u32>,
    /// Cluster of the mask, −1 when the 3D-aware filter dropped it.
    pub cluster: Vec<i32>,
}

/// The result of distillation: what stays resident for queries.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Cluster per Gaussian, [`NO_CLUSTER`] for none.
    pub cluster_ids: Vec<u16>,
    /// C × dim, unit-norm rows.
    pub cluster_features: Vec<f32>,
    pub dim: usize,
    /// Gaussians per cluster.
    pub cluster_sizes: Vec<u32>,
    pub masks: MaskProvenance,
}

impl Field {
    pub fn n_clusters(&self) -> usize {
        self.cluster_sizes.len()
    }
    pub fn n_gaussians(&self) -> usize {
        self.cluster_ids.len()
    }
    pub fn cluster_feature(&self, c: usize) -> &[f32] {
        &self.cluster_features[c * self.dim..(c + 1) * self.dim]
    }
    /// The field of the Gaussians where `keep` is true (an edited scene that dropped some):
    /// their ids in order, the cluster table and provenance as they were, sizes recounted.
    pub fn subset(&self, keep: &[bool]) -> Field {
        let cluster_ids: Vec<u16> = self
            .cluster_ids
            .iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(&id, _)| id)
            .collect();
        let mut cluster_sizes = vec![0u32; self.n_clusters()];
        for &id in &cluster_ids {
            if let Some(s) = cluster_sizes.get_mut(id as usize) {
                *s += 1;
            }
        }
        Field {
            cluster_ids,
            cluster_sizes,
            ..self.clone()
        }
    }

    /// Bytes the field keeps in memory for queries (ids + cluster table).
    pub fn resident_bytes(&self) -> usize {
        self.cluster_ids.len() * 2 + self.cluster_features.len() * 4 + self.cluster_sizes.len() * 4
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FieldError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Malformed { path: PathBuf, message: String },
    #[error("{path}: format version {found}, this build reads version {expected}")]
    Version {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("field was distilled from a different scene: {0}")]
    SceneMismatch(String),
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> FieldError + '_ {
    move |source| FieldError::Io {
        path: path.to_path_buf(),
        source,
    }
}
