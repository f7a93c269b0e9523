//! The join: point cloud + cameras + language features of one scene directory, matched by image
//! name. Opening only reads headers, so a broken view is reported before any long job starts;
//! views are loaded one at a time afterwards.

mod join;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use super::inputs::{CameraSource, SceneInputs, SceneLayout};
use super::language::{
    read_feature_encoder, read_view_features, FeatureEncoder, ENCODER_FILE, LEVELS,
};
use super::ply::read_gaussians;
use super::{Camera, Gaussians, SceneError};

/// A joined view, not yet loaded.
#[derive(Debug, Clone)]
pub struct ViewSource {
    pub name: String,
    /// At the image resolution.
    pub camera: Camera,
    pub segmentation: PathBuf,
    pub features: PathBuf,
    pub mask_width: u32,
    pub mask_height: u32,
    pub n_features: usize,
    pub feature_dim: usize,
}

/// One view's masks of one level, ready for distillation.
#[derive(Debug, Clone)]
pub struct LoadedView {
    pub name: String,
    /// Scaled to the mask resolution (`Camera::resized`) when it differs from the image's.
    pub camera: Camera,
    /// `mask_height·mask_width`, row-major; local index 0..K-1 into `features`, -1 = background.
    pub mask_ids: Vec<i32>,
    /// K × dim: the chosen level's rows, in table order.
    pub features: Vec<f32>,
    /// For each local mask, its row in `<name>_f.npy` (provenance).
    pub feature_rows: Vec<u32>,
    pub dim: usize,
    /// How many of the K masks appear at least once in the map.
    pub masks_visible: usize,
}

/// What the join did, for the user.
#[derive(Debug, Clone, Default)]
pub struct JoinReport {
    /// `cameras.json`, `sparse/0 (COLMAP binary)` or `sparse/0 (COLMAP text)`.
    pub camera_source: String,
    pub joined: Vec<String>,
    pub skipped_without_features: Vec<String>,
    pub warnings: Vec<String>,
}

impl JoinReport {
    /// One human line, e.g. "16 views joined from cameras.json; 2 cameras without language
    /// features skipped: a, b".
    pub fn summary(&self) -> String {
        let n = self.joined.len();
        let mut s = format!(
            "{n} view{} joined from {}",
            if n == 1 { "" } else { "s" },
            self.camera_source
        );
        let k = self.skipped_without_features.len();
        if k > 0 {
            // Long lists would swamp the line; the full list is in the report.
            const SHOWN: usize = 10;
            let mut names = self
                .skipped_without_features
                .iter()
                .take(SHOWN)
                .cloned()
                .collect::<Vec<_>>()
                .join(", ");
            if k > SHOWN {
                names.push_str(&format!(" and {} more", k - SHOWN));
            }
            let plural = if k == 1 { "camera" } else { "cameras" };
            s.push_str(&format!(
                "; {k} {plural} without language features skipped: {names}"
            ));
        }
        let w = self.warnings.len();
        if w > 0 {
            s.push_str(&format!("; {w} warning{}", if w == 1 { "" } else { "s" }));
        }
        s
    }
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
        let (cameras, warnings) = match &layout.cameras {
            CameraSource::CamerasJson { file } => {
                (super::cameras::read_cameras_json(file)?, Vec::new())
            }
            CameraSource::Colmap { dir, .. } => super::colmap::read_colmap(dir)?,
        };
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

impl ViewSource {
    /// The camera at the mask maps' resolution (what distillation renders), without reading
    /// the maps.
    pub fn mask_camera(&self) -> Camera {
        if (self.camera.width, self.camera.height) == (self.mask_width, self.mask_height) {
            self.camera.clone()
        } else {
            self.camera.resized(self.mask_width, self.mask_height)
        }
    }

    /// Loads level `level` (0..=3; LERF-OVS uses 3) of this view.
    pub fn load(&self, level: usize) -> Result<LoadedView, SceneError> {
        if level >= LEVELS {
            return Err(SceneError::Inconsistent(format!(
                "view {}: language feature level {level} out of range 0..={}",
                self.name,
                LEVELS - 1
            )));
        }
        let v = read_view_features(&self.segmentation, &self.features, level)?;
        let same = v.width == self.mask_width as usize
            && v.height == self.mask_height as usize
            && v.dim == self.feature_dim;
        if !same {
            return Err(SceneError::Inconsistent(format!(
                "view {}: {} or {} changed since the scene was opened",
                self.name,
                self.segmentation.display(),
                self.features.display()
            )));
        }
        Ok(LoadedView {
            name: self.name.clone(),
            camera: self.mask_camera(),
            mask_ids: v.mask_ids,
            features: v.features,
            feature_rows: v.feature_rows,
            dim: v.dim,
            masks_visible: v.masks_visible,
        })
    }
}
