//! Reading what users already have on disk: INRIA 3DGS PLY, 3DGS `cameras.json`, COLMAP
//! `sparse/0`, LangSplat `language_features`, and the join of all of them into views.
//!
//! Every reader returns [`SceneError`], which always names the file and the defect.

mod camera_check;
pub mod cameras;
pub mod colmap;
pub mod dataset;
pub mod inputs;
pub mod language;
pub mod ply;
#[cfg(test)]
mod test_util;

use std::path::PathBuf;

pub use dataset::{read_cameras, JoinReport, LoadedView, SceneSource, ViewSource};
pub use inputs::{CameraSource, SceneInputs, SceneLayout};
pub use language::{FeatureEncoder, TowerIdentity};

/// Activated 3DGS parameters, structure-of-arrays (one entry per Gaussian).
#[derive(Debug, Clone, Default)]
pub struct Gaussians {
    /// World-space centres.
    pub positions: Vec<[f32; 3]>,
    /// Activated scales: `exp(scale_i)` of the PLY.
    pub scales: Vec<[f32; 3]>,
    /// Unit quaternions, **(w, x, y, z)**.
    pub rotations: Vec<[f32; 4]>,
    /// Activated opacities: `sigmoid(opacity)` of the PLY.
    pub opacities: Vec<f32>,
    /// Spherical-harmonics degree, 0..=3.
    pub sh_degree: u8,
    /// SH coefficients, `len() == N * (deg+1)^2 * 3`, laid out `[n][coeff j][channel c]`
    /// (coefficient 0 is `f_dc`). May be empty when colour was not loaded.
    pub sh: Vec<f32>,
}

impl Gaussians {
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
    /// Number of SH coefficients per channel: (deg+1)^2.
    pub fn sh_coeffs(&self) -> usize {
        let d = self.sh_degree as usize + 1;
        d * d
    }
}

/// A pinhole camera. Intrinsics follow COLMAP's convention (principal point measured from the
/// image's top-left corner, pixel centres at +0.5), so pixel *index* coordinates are
/// `u = fx·x/z + cx − 0.5`, `v = fy·y/z + cy − 0.5`. For `cameras.json`, `cx = W/2`, `cy = H/2`,
/// which gives INRIA's `u = fx·x/z + (W−1)/2`.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Image name without extension (the join key).
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// World-to-camera rotation, row-major: `X_cam = R · X_world + t`. OpenCV axes.
    pub rotation: [[f64; 3]; 3],
    /// World-to-camera translation.
    pub translation: [f64; 3],
}

impl Camera {
    /// A pinhole camera at `eye` looking at `target` with z up (world), centred principal point and
    /// focal length `f` in pixels; OpenCV axes (x right, y down, z forward).
    pub fn look_at(
        name: &str,
        eye: [f64; 3],
        target: [f64; 3],
        width: u32,
        height: u32,
        f: f64,
    ) -> Camera {
        let norm = |v: [f64; 3]| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / n, v[1] / n, v[2] / n]
        };
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let fwd = norm([target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]]);
        let right = norm(cross(fwd, [0.0, 0.0, 1.0]));
        let down = cross(fwd, right);
        let rotation = [right, down, fwd];
        let t = [
            -(rotation[0][0] * eye[0] + rotation[0][1] * eye[1] + rotation[0][2] * eye[2]),
            -(rotation[1][0] * eye[0] + rotation[1][1] * eye[1] + rotation[1][2] * eye[2]),
            -(rotation[2][0] * eye[0] + rotation[2][1] * eye[1] + rotation[2][2] * eye[2]),
        ];
        Camera {
            name: name.into(),
            width,
            height,
            fx: f,
            fy: f,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            rotation,
            translation: t,
        }
    }

    /// Camera centre in world coordinates: `-Rᵀ t`.
    pub fn centre(&self) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            -(r[0][0] * t[0] + r[1][0] * t[1] + r[2][0] * t[2]),
            -(r[0][1] * t[0] + r[1][1] * t[1] + r[2][1] * t[2]),
            -(r[0][2] * t[0] + r[1][2] * t[1] + r[2][2] * t[2]),
        ]
    }

    /// The same camera at another resolution (mask maps smaller than the image): intrinsics scale
    /// with the image size.
    pub fn resized(&self, width: u32, height: u32) -> Camera {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Camera {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            ..self.clone()
        }
    }
}

/// Errors of every scene reader. Each names the file and the defect.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file exists but its content is wrong (bad magic, truncated, wrong dtype/shape, NaN, ...).
    #[error("{path}: {message}")]
    Malformed { path: PathBuf, message: String },
    /// Something required is missing from the scene directory.
    #[error("{0}")]
    Missing(String),
    /// Inputs disagree with each other (duplicate names, features without a camera, ...).
    #[error("{0}")]
    Inconsistent(String),
    /// The reading was called off (a server's client went away).
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

impl SceneError {
    pub fn malformed(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        SceneError::Malformed {
            path: path.into(),
            message: message.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SceneError::Io {
            path: path.into(),
            source,
        }
    }
}

/// The join key of an image: its file name without directory and extension
/// (`images/frame_00053.jpg` -> `frame_00053`).
pub fn image_stem(name: &str) -> String {
    let base = name.rsplit(['/', '\\']).next().unwrap_or(name);
    match base.rfind('.') {
        Some(i) if i > 0 => base[..i].to_string(),
        _ => base.to_string(),
    }
}
