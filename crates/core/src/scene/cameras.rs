//! The 3DGS trainer's `cameras.json`: camera-to-world poses plus focal lengths, principal point
//! at the image centre.

#[cfg(test)]
mod tests;

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::camera_check::{check_camera, check_rotation, check_unique_names};
use super::{image_stem, Camera, SceneError};

/// Tolerance of the orthonormality check; the trainer writes rotations from f32 data.
const ROTATION_TOL: f64 = 1e-3;

#[derive(Debug, Deserialize, Serialize)]
struct JsonCamera {
    /// Only informative; unknown or missing ids are fine since views are joined by name.
    #[serde(default)]
    id: serde_json::Value,
    img_name: String,
    width: u32,
    height: u32,
    /// Camera centre in world coordinates.
    position: [f64; 3],
    /// Camera-to-world rotation, rows.
    rotation: [[f64; 3]; 3],
    fy: f64,
    fx: f64,
}

/// Reads `cameras.json` and converts each entry to world-to-camera form:
/// `R_w2c = rotationᵀ`, `t = −R_w2c · position`, `cx = width/2`, `cy = height/2`.
pub fn read_cameras_json(path: &Path) -> Result<Vec<Camera>, SceneError> {
    let file = File::open(path).map_err(|e| SceneError::io(path, e))?;
    read_cameras_json_from_reader(path, BufReader::new(file))
}

/// [`read_cameras_json`] from an open reader; `path` only names the input in errors.
pub fn read_cameras_json_from_reader(
    path: &Path,
    reader: impl Read,
) -> Result<Vec<Camera>, SceneError> {
    let raw: Vec<JsonCamera> = serde_json::from_reader(reader).map_err(|e| {
        SceneError::malformed(path, format!("not a 3DGS cameras.json camera list: {e}"))
    })?;
    let mut cams = Vec::with_capacity(raw.len());
    for (i, j) in raw.iter().enumerate() {
        let what = format!("camera {i} ({:?})", j.img_name);
        let finite = j
            .position
            .iter()
            .chain(j.rotation.iter().flatten())
            .all(|v| v.is_finite());
        if !finite {
            return Err(SceneError::malformed(
                path,
                format!("{what}: non-finite pose"),
            ));
        }
        check_rotation(path, &what, &j.rotation, ROTATION_TOL)?;
        let r = transpose(&j.rotation);
        let p = j.position;
        let t = [0, 1, 2].map(|k| -(r[k][0] * p[0] + r[k][1] * p[1] + r[k][2] * p[2]));
        let cam = Camera {
            name: image_stem(&j.img_name),
            width: j.width,
            height: j.height,
            fx: j.fx,
            fy: j.fy,
            cx: j.width as f64 / 2.0,
            cy: j.height as f64 / 2.0,
            rotation: r,
            translation: t,
        };
        check_camera(path, &what, &cam)?;
        cams.push(cam);
    }
    check_unique_names(path, &cams)?;
    Ok(cams)
}

/// Writes cameras in the trainer's format (`img_name = name`). The format cannot store a
/// principal point, so a camera whose `cx, cy` is not the image centre is refused rather than
/// silently moved.
pub fn write_cameras_json(path: &Path, cams: &[Camera]) -> Result<(), SceneError> {
    let mut out = Vec::with_capacity(cams.len());
    for (i, c) in cams.iter().enumerate() {
        let off_centre = (c.cx - c.width as f64 / 2.0).abs() > 1e-9 * c.width as f64
            || (c.cy - c.height as f64 / 2.0).abs() > 1e-9 * c.height as f64;
        if off_centre {
            return Err(SceneError::Inconsistent(format!(
                "{}: camera {:?} has principal point ({}, {}) off the image centre, which \
                 cameras.json cannot represent",
                path.display(),
                c.name,
                c.cx,
                c.cy
            )));
        }
        out.push(JsonCamera {
            id: serde_json::Value::from(i),
            img_name: c.name.clone(),
            width: c.width,
            height: c.height,
            position: c.centre(),
            rotation: transpose(&c.rotation),
            fy: c.fy,
            fx: c.fx,
        });
    }
    let io = |e| SceneError::io(path, e);
    let mut w = BufWriter::new(File::create(path).map_err(io)?);
    serde_json::to_writer(&mut w, &out)
        .map_err(|e| SceneError::Inconsistent(format!("{}: {e}", path.display())))?;
    w.flush().map_err(io)
}

fn transpose(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [0, 1, 2].map(|j| m[j][i]))
}
