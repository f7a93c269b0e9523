//! COLMAP sparse models (`sparse/0`): cameras and image poses, binary or text.
//!
//! Only pinhole-like models are accepted; the rasterizer has no distortion model, so anything
//! with real distortion is refused rather than rendered subtly wrong.

mod binary;
mod model;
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
use model::Intrinsics;
pub use model::{quaternion_from_rotation, rotation_from_quaternion};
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
