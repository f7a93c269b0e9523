//! What a COLMAP model's records hold, as the binary and the text readers both give them: the
//! cameras reduced to pinhole intrinsics, the registered images, the camera model names and
//! the quaternion conversions. A leaf of the COLMAP modules: the readers and the writers use
//! it, and `colmap.rs`, which calls them, joins their records into cameras.

/// One COLMAP camera, reduced to pinhole intrinsics.
#[derive(Debug, Clone)]
pub(super) struct Intrinsics {
    pub(super) id: i64,
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) fx: f64,
    pub(super) fy: f64,
    pub(super) cx: f64,
    pub(super) cy: f64,
    /// SIMPLE_RADIAL's k, reported then ignored.
    pub(super) radial_k: f64,
}

/// One registered image.
#[derive(Debug, Clone)]
pub(super) struct Image {
    pub(super) id: i64,
    pub(super) qvec: [f64; 4],
    pub(super) tvec: [f64; 3],
    pub(super) camera_id: i64,
    pub(super) name: String,
}

/// COLMAP model names by id (`colmap/src/colmap/sensor/models.h`), for error messages.
pub(super) fn model_name(id: i64) -> &'static str {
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
pub(super) fn intrinsics_from_model(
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
