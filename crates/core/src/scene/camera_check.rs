//! Checks shared by every camera reader, so cameras.json and COLMAP reject the same defects.

use std::collections::HashSet;
use std::path::Path;

use super::{Camera, SceneError};

/// Finite numbers, positive focal lengths and size. `what` names the camera in the message.
pub(crate) fn check_camera(path: &Path, what: &str, c: &Camera) -> Result<(), SceneError> {
    if c.width == 0 || c.height == 0 {
        return Err(SceneError::malformed(
            path,
            format!(
                "{what}: image size {}x{} must be positive",
                c.width, c.height
            ),
        ));
    }
    let numbers = [c.fx, c.fy, c.cx, c.cy]
        .into_iter()
        .chain(c.rotation.iter().flatten().copied())
        .chain(c.translation);
    if numbers.into_iter().any(|v| !v.is_finite()) {
        return Err(SceneError::malformed(
            path,
            format!("{what}: non-finite camera parameter"),
        ));
    }
    // `!(x > 0)` rather than `x <= 0` to be explicit that NaN fails too (already excluded above).
    if !(c.fx > 0.0 && c.fy > 0.0) {
        return Err(SceneError::malformed(
            path,
            format!(
                "{what}: focal length must be positive (fx={}, fy={})",
                c.fx, c.fy
            ),
        ));
    }
    Ok(())
}

/// A rotation matrix: R·Rᵀ = I within `tol` and det = +1 (a reflection would mirror the scene).
pub(crate) fn check_rotation(
    path: &Path,
    what: &str,
    r: &[[f64; 3]; 3],
    tol: f64,
) -> Result<(), SceneError> {
    let mut worst = 0f64;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((dot - want).abs());
        }
    }
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    // `!(..)` so that NaN entries fail as well.
    if !(worst <= tol && det > 0.0) {
        return Err(SceneError::malformed(
            path,
            format!(
                "{what}: rotation is not orthonormal (max |R·Rᵀ − I| = {worst:.3e}, det = {det:.6})"
            ),
        ));
    }
    Ok(())
}

/// Join keys must be unique, otherwise two views would silently share language features.
pub(crate) fn check_unique_names(path: &Path, cams: &[Camera]) -> Result<(), SceneError> {
    let mut seen = HashSet::new();
    let mut dups: Vec<&str> = cams
        .iter()
        .filter(|c| !seen.insert(c.name.as_str()))
        .map(|c| c.name.as_str())
        .collect();
    if dups.is_empty() {
        return Ok(());
    }
    dups.sort_unstable();
    dups.dedup();
    Err(SceneError::malformed(
        path,
        format!(
            "duplicate image names (after dropping extensions): {}",
            dups.join(", ")
        ),
    ))
}
