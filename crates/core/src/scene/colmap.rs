//! COLMAP sparse models (`sparse/0`): cameras and image poses, binary or text.
//!
//! Only pinhole-like models are accepted; the rasterizer has no distortion model, so anything
//! with real distortion is refused rather than rendered subtly wrong.

mod binary;
mod text;

#[cfg(test)]
mod tests;

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use super::camera_check::{check_camera, check_unique_names};
use super::{image_stem, Camera, SceneError};

pub use binary::write_colmap_binary;
pub use text::write_colmap_text;

/// Which files of a sparse model were found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColmapFiles {
    pub cameras: PathBuf,
    pub images: PathBuf,
    pub binary: bool,
}

/// `cameras.bin` + `images.bin` if both exist, else `cameras.txt` + `images.txt`.
pub fn find_colmap_files(sparse_dir: &Path) -> Result<ColmapFiles, SceneError> {
    for (ext, binary) in [("bin", true), ("txt", false)] {
        let cameras = sparse_dir.join(format!("cameras.{ext}"));
        let images = sparse_dir.join(format!("images.{ext}"));
        if cameras.is_file() && images.is_file() {
            return Ok(ColmapFiles {
                cameras,
                images,
                binary,
            });
        }
    }
    Err(SceneError::Missing(format!(
        "no COLMAP model in {}: need cameras.bin + images.bin or cameras.txt + images.txt",
        sparse_dir.display()
    )))
}

/// Reads the model and returns one camera per image (name = image file stem) plus warnings.
pub fn read_colmap(sparse_dir: &Path) -> Result<(Vec<Camera>, Vec<String>), SceneError> {
    let files = find_colmap_files(sparse_dir)?;
    let open = |path: &Path| -> Result<(BufReader<File>, u64), SceneError> {
        let f = File::open(path).map_err(|e| SceneError::io(path, e))?;
        let len = f.metadata().map_err(|e| SceneError::io(path, e))?.len();
        Ok((BufReader::new(f), len))
    };
    read_colmap_from_readers(&files, open(&files.cameras)?, open(&files.images)?)
}

/// [`read_colmap`] from open readers of the two files and their lengths, `(reader, len)`;
/// `files` says whether they are binary and names them in errors.
pub fn read_colmap_from_readers(
    files: &ColmapFiles,
    cameras: (impl BufRead, u64),
    images: (impl BufRead, u64),
) -> Result<(Vec<Camera>, Vec<String>), SceneError> {
    let (intrinsics, images) = if files.binary {
        (
            binary::read_cameras(&files.cameras, cameras.0, cameras.1)?,
            binary::read_images(&files.images, images.0, images.1)?,
        )
    } else {
        (
            text::read_cameras(&files.cameras, cameras.0)?,
            text::read_images(&files.images, images.0)?,
        )
    };

    let mut warnings = Vec::new();
    let mut by_id: HashMap<i64, &Intrinsics> = HashMap::new();
    for c in &intrinsics {
        if by_id.insert(c.id, c).is_some() {
            return Err(SceneError::malformed(
                &files.cameras,
                format!("duplicate camera id {}", c.id),
            ));
        }
        if c.radial_k != 0.0 {
            warnings.push(format!(
                "{}: camera {} is SIMPLE_RADIAL with k = {}; distortion ignored (treated as 0)",
                files.cameras.display(),
                c.id,
                c.radial_k
            ));
        }
    }

    let mut cams = Vec::with_capacity(images.len());
    for im in &images {
        let what = format!("image {} ({:?})", im.id, im.name);
        let intr = by_id.get(&im.camera_id).ok_or_else(|| {
            SceneError::malformed(
                &files.images,
                format!("{what} references unknown camera id {}", im.camera_id),
            )
        })?;
        let rotation = rotation_from_quaternion(im.qvec).ok_or_else(|| {
            SceneError::malformed(
                &files.images,
                format!("{what}: zero or non-finite quaternion"),
            )
        })?;
        let cam = Camera {
            name: image_stem(&im.name),
            width: intr.width,
            height: intr.height,
            fx: intr.fx,
            fy: intr.fy,
            cx: intr.cx,
            cy: intr.cy,
            rotation,
            translation: im.tvec,
        };
        check_camera(&files.images, &what, &cam)?;
        cams.push(cam);
    }
    check_unique_names(&files.images, &cams)?;
    Ok((cams, warnings))
}

/// One COLMAP camera, reduced to pinhole intrinsics.
#[derive(Debug, Clone)]
struct Intrinsics {
    id: i64,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// SIMPLE_RADIAL's k, reported then ignored.
    radial_k: f64,
}

/// One registered image.
#[derive(Debug, Clone)]
struct Image {
    id: i64,
    qvec: [f64; 4],
    tvec: [f64; 3],
    camera_id: i64,
    name: String,
}

/// COLMAP model names by id (`colmap/src/colmap/sensor/models.h`), for error messages.
fn model_name(id: i64) -> &'static str {
    match id {
        0 => "SIMPLE_PINHOLE",
        1 => "PINHOLE",
        2 => "SIMPLE_RADIAL",
        3 => "RADIAL",
        4 => "OPENCV",
        5 => "OPENCV_FISHEYE",
        6 => "FULL_OPENCV",
        7 => "FOV",
        8 => "SIMPLE_RADIAL_FISHEYE",
        9 => "RADIAL_FISHEYE",
        10 => "THIN_PRISM_FISHEYE",
        11 => "RAD_TAN_THIN_PRISM_FISHEYE",
        _ => "unknown",
    }
}

/// Builds intrinsics from a model and its parameters; `Err` carries the message (the caller adds
/// the file).
fn intrinsics_from_model(
    id: i64,
    model: &str,
    width: u64,
    height: u64,
    params: &[f64],
) -> Result<Intrinsics, String> {
    let (fx, fy, cx, cy, k) = match (model, params) {
        ("SIMPLE_PINHOLE", &[f, cx, cy]) => (f, f, cx, cy, 0.0),
        ("PINHOLE", &[fx, fy, cx, cy]) => (fx, fy, cx, cy, 0.0),
        ("SIMPLE_RADIAL", &[f, cx, cy, k]) => (f, f, cx, cy, k),
        ("SIMPLE_PINHOLE" | "PINHOLE" | "SIMPLE_RADIAL", _) => {
            return Err(format!(
                "camera {id}: {model} with {} parameters",
                params.len()
            ))
        }
        _ => {
            return Err(format!(
                "camera {id}: unsupported camera model {model}; only SIMPLE_PINHOLE, PINHOLE and \
                 SIMPLE_RADIAL are supported (undistort the images first)"
            ))
        }
    };
    let dim = |v: u64, which: &str| -> Result<u32, String> {
        match u32::try_from(v) {
            Ok(v) if v > 0 => Ok(v),
            _ => Err(format!("camera {id}: invalid {which} {v}")),
        }
    };
    if ![fx, fy, cx, cy, k].iter().all(|v| v.is_finite()) {
        return Err(format!("camera {id}: non-finite parameter"));
    }
    if !(fx > 0.0 && fy > 0.0) {
        return Err(format!(
            "camera {id}: focal length must be positive (fx={fx}, fy={fy})"
        ));
    }
    Ok(Intrinsics {
        id,
        width: dim(width, "width")?,
        height: dim(height, "height")?,
        fx,
        fy,
        cx,
        cy,
        radial_k: k,
    })
}

/// Rotation matrix of the quaternion (w, x, y, z), normalized first; `None` if it is zero or
/// not finite.
pub fn rotation_from_quaternion(q: [f64; 4]) -> Option<[[f64; 3]; 3]> {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !(n.is_finite() && n > 0.0) {
        return None;
    }
    Some(crate::math::unit_quaternion_matrix(q.map(|c| c / n)))
}

/// Unit quaternion (w, x, y, z) with w ≥ 0 of a rotation matrix (Shepperd's method, stable for
/// every rotation).
pub fn quaternion_from_rotation(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    };
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    q.map(|c| sign * c / n)
}
