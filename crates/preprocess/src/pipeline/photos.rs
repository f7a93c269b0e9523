//! Which photos a scene has, and whether they are the ones its cameras saw.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use lightsplat_core::scene::Camera;

use crate::PreprocessError;

/// A training photo: its file and its name (the file stem, the key the cameras and
/// `language_features/<name>_s.npy` use).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Photo {
    pub name: String,
    pub path: PathBuf,
}

const PHOTO_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

/// The photos in `dir` (PNG or JPEG, by extension, any case), sorted by file name as
/// LangSplat's `sorted(os.listdir(...))` takes them. Two photos with the same stem
/// (`a.png`, `a.jpg`) would write the same feature files: refused.
pub fn list_photos(dir: &Path) -> Result<Vec<Photo>, PreprocessError> {
    if !dir.is_dir() {
        return Err(PreprocessError::Image {
            path: dir.to_path_buf(),
            reason: "no such folder: preprocessing reads the training photos from the data \
                     folder's images/ (or --images DIR)"
                .into(),
        });
    }
    let mut by_name: BTreeMap<String, PathBuf> = BTreeMap::new();
    let mut files: Vec<PathBuf> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| PreprocessError::io(dir, e))? {
        let path = entry.map_err(|e| PreprocessError::io(dir, e))?.path();
        let is_photo = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| PHOTO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        if is_photo && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    for path in files {
        let Some(name) = path
            .file_stem()
            .and_then(|s| s.to_str())
            .map(str::to_string)
        else {
            return Err(PreprocessError::Image {
                path,
                reason: "its name is not UTF-8".into(),
            });
        };
        if let Some(first) = by_name.get(&name) {
            return Err(PreprocessError::Image {
                path: path.clone(),
                reason: format!(
                    "has the same name as {} (both would write {name}_s.npy): keep one",
                    first.display()
                ),
            });
        }
        by_name.insert(name, path);
    }
    if by_name.is_empty() {
        return Err(PreprocessError::Image {
            path: dir.to_path_buf(),
            reason: "holds no PNG or JPEG photos".into(),
        });
    }
    let mut photos: Vec<Photo> = by_name
        .into_iter()
        .map(|(name, path)| Photo { name, path })
        .collect();
    photos.sort_by(|a, b| a.path.cmp(&b.path));
    Ok(photos)
}

/// The photos checked against the cameras.
#[derive(Debug, Clone, Default)]
pub struct CameraMatch {
    /// The camera size of each photo that has a camera.
    sizes: HashMap<String, (u32, u32)>,
    /// Photos no camera saw (preprocessed anyway, as LangSplat does; distillation skips them).
    pub without_camera: Vec<String>,
}

/// Every camera must have its photo (a camera without one would be a view without features,
/// which distillation skips: most likely a wrong images folder). Photos without a camera
/// are listed.
pub fn match_cameras(photos: &[Photo], cameras: &[Camera]) -> Result<CameraMatch, PreprocessError> {
    let names: HashMap<&str, &Photo> = photos.iter().map(|p| (p.name.as_str(), p)).collect();
    let missing: Vec<&str> = cameras
        .iter()
        .map(|c| c.name.as_str())
        .filter(|n| !names.contains_key(n))
        .collect();
    if !missing.is_empty() {
        let shown: Vec<&str> = missing.iter().take(8).copied().collect();
        return Err(PreprocessError::Invalid(format!(
            "{} of {} cameras have no photo in the images folder: {}{}",
            missing.len(),
            cameras.len(),
            shown.join(", "),
            if missing.len() > shown.len() {
                ", ..."
            } else {
                ""
            }
        )));
    }
    let sizes: HashMap<String, (u32, u32)> = cameras
        .iter()
        .map(|c| (c.name.clone(), (c.width, c.height)))
        .collect();
    let without_camera = photos
        .iter()
        .filter(|p| !sizes.contains_key(&p.name))
        .map(|p| p.name.clone())
        .collect();
    Ok(CameraMatch {
        sizes,
        without_camera,
    })
}

impl CameraMatch {
    /// A photo must have its camera's aspect ratio (within a pixel: 3DGS trainers may have
    /// downscaled the photos by an integer factor, so the size itself may differ).
    pub fn check_size(
        &self,
        photo: &Photo,
        width: usize,
        height: usize,
    ) -> Result<(), PreprocessError> {
        let Some(&(cw, ch)) = self.sizes.get(&photo.name) else {
            return Ok(());
        };
        let expected_h = width as f64 * ch as f64 / cw.max(1) as f64;
        if (expected_h - height as f64).abs() > 1.0 + height as f64 * 0.002 {
            return Err(PreprocessError::Image {
                path: photo.path.clone(),
                reason: format!(
                    "is {width}x{height}, but its camera is {cw}x{ch} (another aspect ratio: \
                     not the photo this camera took?)"
                ),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(name: &str, w: u32, h: u32) -> Camera {
        Camera::look_at(name, [0.0, -3.0, 1.0], [0.0; 3], w, h, 100.0)
    }

    #[test]
    fn photos_are_listed_sorted_by_stem_and_duplicates_refused() {
        let dir = tempfile::tempdir().expect("tmp");
        for f in ["b.png", "a.JPG", "notes.txt", "c.jpeg"] {
            std::fs::write(dir.path().join(f), b"x").expect("write");
        }
        let photos = list_photos(dir.path()).expect("list");
        let names: Vec<&str> = photos.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        std::fs::write(dir.path().join("a.png"), b"x").expect("write");
        let e = list_photos(dir.path()).unwrap_err().to_string();
        assert!(e.contains("same name") && e.contains("a_s.npy"), "{e}");
    }

    #[test]
    fn an_empty_or_missing_images_folder_is_named() {
        let dir = tempfile::tempdir().expect("tmp");
        let e = list_photos(dir.path()).unwrap_err().to_string();
        assert!(e.contains("no PNG or JPEG"), "{e}");
        let e = list_photos(&dir.path().join("images"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("images") && e.contains("no such folder"), "{e}");
    }

    #[test]
    fn cameras_without_photos_fail_and_aspect_mismatches_are_named() {
        let photos = vec![
            Photo {
                name: "a".into(),
                path: "images/a.png".into(),
            },
            Photo {
                name: "extra".into(),
                path: "images/extra.png".into(),
            },
        ];
        let m = match_cameras(&photos, &[camera("a", 800, 600)]).expect("match");
        assert_eq!(m.without_camera, ["extra"]);
        assert!(
            m.check_size(&photos[0], 400, 300).is_ok(),
            "a downscaled photo is fine"
        );
        let e = m.check_size(&photos[0], 600, 600).unwrap_err().to_string();
        assert!(e.contains("a.png") && e.contains("800x600"), "{e}");
        let e = match_cameras(&photos, &[camera("a", 8, 6), camera("zz", 8, 6)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("1 of 2 cameras") && e.contains("zz"), "{e}");
    }
}
