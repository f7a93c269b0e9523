//! A joined view ([`ViewSource`]: its camera and its two language feature files, header-checked)
//! and what loading one level of it gives ([`LoadedView`]). A leaf of the dataset's modules: the
//! join makes these, the scene source holds them.

use std::path::PathBuf;

use crate::scene::language::{read_view_features, LEVELS};
use crate::scene::{Camera, SceneError};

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
