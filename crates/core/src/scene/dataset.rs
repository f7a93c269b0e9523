//! The join: point cloud + cameras + language features of one scene directory, matched by image
//! name. Opening only reads headers, so a broken view is reported before any long job starts;
//! views are loaded one at a time afterwards.

mod join;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use super::colmap::{find_colmap_files, ColmapFiles};
use super::language::{read_view_features, LEVELS};
use super::ply::{find_point_cloud, read_gaussians};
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

/// A scene directory, joined and header-checked.
#[derive(Debug, Clone)]
pub struct SceneSource {
    pub root: PathBuf,
    pub ply_path: PathBuf,
    /// Sorted by name.
    pub views: Vec<ViewSource>,
    pub feature_dim: usize,
    pub report: JoinReport,
}

/// Where the cameras come from.
#[derive(Debug, Clone)]
enum CameraFiles {
    Json(PathBuf),
    Colmap(ColmapFiles),
}

impl CameraFiles {
    /// `cameras.json` wins over `sparse/0`: it is what the 3DGS trainer actually used.
    fn locate(root: &Path) -> Result<CameraFiles, SceneError> {
        let json = root.join("cameras.json");
        if json.is_file() {
            return Ok(CameraFiles::Json(json));
        }
        let sparse = root.join("sparse/0");
        if sparse.is_dir() {
            return find_colmap_files(&sparse).map(CameraFiles::Colmap);
        }
        Err(SceneError::Missing(format!(
            "no cameras: neither {} nor {} exists",
            json.display(),
            sparse.display()
        )))
    }

    fn label(&self) -> String {
        match self {
            CameraFiles::Json(_) => "cameras.json".into(),
            CameraFiles::Colmap(c) => {
                format!(
                    "sparse/0 (COLMAP {})",
                    if c.binary { "binary" } else { "text" }
                )
            }
        }
    }

    fn paths(&self) -> Vec<PathBuf> {
        match self {
            CameraFiles::Json(p) => vec![p.clone()],
            CameraFiles::Colmap(c) => vec![c.cameras.clone(), c.images.clone()],
        }
    }
}

impl SceneSource {
    /// Finds the point cloud and cameras, pairs the language feature files, header-checks every
    /// pair and joins them with the cameras by name.
    pub fn open(root: &Path) -> Result<SceneSource, SceneError> {
        let ply_path = find_point_cloud(root)?;
        let cam_files = CameraFiles::locate(root)?;
        let (cameras, warnings) = match &cam_files {
            CameraFiles::Json(p) => (super::cameras::read_cameras_json(p)?, Vec::new()),
            CameraFiles::Colmap(_) => super::colmap::read_colmap(&root.join("sparse/0"))?,
        };
        let joined = join::join(root, cameras, cam_files.label(), warnings)?;
        Ok(SceneSource {
            root: root.to_path_buf(),
            ply_path,
            views: joined.views,
            feature_dim: joined.feature_dim,
            report: joined.report,
        })
    }

    pub fn load_gaussians(&self, with_sh: bool) -> Result<Gaussians, SceneError> {
        read_gaussians(&self.ply_path, with_sh)
    }

    /// Input files with sizes, for provenance (ply, camera file(s), every npy):
    /// (path relative to root, bytes). A file that vanished since `open` reports 0 bytes.
    pub fn input_files(&self) -> Vec<(String, u64)> {
        let mut paths = vec![self.ply_path.clone()];
        if let Ok(c) = CameraFiles::locate(&self.root) {
            paths.extend(c.paths());
        }
        for v in &self.views {
            paths.push(v.segmentation.clone());
            paths.push(v.features.clone());
        }
        paths
            .into_iter()
            .map(|p| {
                let bytes = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
                let rel = p.strip_prefix(&self.root).unwrap_or(&p);
                (rel.to_string_lossy().replace('\\', "/"), bytes)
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
