//! The join: point cloud + cameras + language features of one scene directory, matched by image
//! name. Opening only reads headers, so a broken view is reported before any long job starts;
//! views are loaded one at a time afterwards.

mod join;
mod view;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use super::inputs::{CameraSource, SceneInputs, SceneLayout};
use super::language::{read_feature_encoder, FeatureEncoder, ENCODER_FILE};
use super::ply::read_gaussians;
use super::{Camera, Gaussians, SceneError};

pub use join::JoinReport;
pub use view::{LoadedView, ViewSource};

/// The cameras of `source`, and what reading them warned about (COLMAP's skipped images).
pub fn read_cameras(source: &CameraSource) -> Result<(Vec<Camera>, Vec<String>), SceneError> {
    Ok(match source {
        CameraSource::CamerasJson { file } => {
            (super::cameras::read_cameras_json(file)?, Vec::new())
        }
        CameraSource::Colmap { dir, .. } => super::colmap::read_colmap(dir)?,
    })
}

/// A scene, joined and header-checked.
#[derive(Debug, Clone)]
pub struct SceneSource {
    /// Which files were found where.
    pub layout: SceneLayout,
    pub ply_path: PathBuf,
    /// Sorted by name.
    pub views: Vec<ViewSource>,
    pub feature_dim: usize,
    /// What `language_features/encoder.json` says the features speak, when present.
    pub feature_encoder: Option<FeatureEncoder>,
    pub report: JoinReport,
}

impl SceneSource {
    /// One merged scene folder (point cloud, cameras and `language_features/` in it).
    pub fn open(root: &Path) -> Result<SceneSource, SceneError> {
        SceneSource::open_inputs(&SceneInputs::folder(root))
    }

    /// Finds the point cloud and cameras, pairs the language feature files, header-checks every
    /// pair and joins them with the cameras by name.
    pub fn open_inputs(inputs: &SceneInputs) -> Result<SceneSource, SceneError> {
        let layout = inputs.resolve()?;
        let (cameras, warnings) = read_cameras(&layout.cameras)?;
        let joined = join::join(
            &layout.language_features,
            cameras,
            layout.cameras.label(),
            warnings,
        )?;
        let feature_encoder = read_feature_encoder(&layout.language_features)?;
        if let Some(e) = &feature_encoder {
            if e.dim != joined.feature_dim {
                return Err(SceneError::Inconsistent(format!(
                    "{}: says the features are {}-dimensional ({}), they are {}-dimensional",
                    layout.language_features.join(ENCODER_FILE).display(),
                    e.dim,
                    e.name,
                    joined.feature_dim
                )));
            }
        }
        Ok(SceneSource {
            ply_path: layout.ply.clone(),
            layout,
            views: joined.views,
            feature_dim: joined.feature_dim,
            feature_encoder,
            report: joined.report,
        })
    }

    pub fn load_gaussians(&self, with_sh: bool) -> Result<Gaussians, SceneError> {
        read_gaussians(&self.ply_path, with_sh)
    }

    /// Input files with sizes, for provenance (ply, camera file(s), every npy): (path relative
    /// to the data or model folder holding it, bytes). A file that vanished since `open`
    /// reports 0 bytes.
    pub fn input_files(&self) -> Vec<(String, u64)> {
        let mut paths = vec![self.ply_path.clone()];
        paths.extend(self.layout.cameras.files());
        for v in &self.views {
            paths.push(v.segmentation.clone());
            paths.push(v.features.clone());
        }
        paths
            .into_iter()
            .map(|p| {
                let bytes = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
                (self.layout.relative(&p), bytes)
            })
            .collect()
    }
}
