//! Where a scene's files are, as users have them: the two folders LangSplat and 3DGS write (the
//! data folder `-s DATA` with `images/`, `sparse/0/`, `language_features/`; the model folder
//! `-m MODEL` with `point_cloud/iteration_N/point_cloud.ply` and `cameras.json`), one merged
//! folder, or explicit files. Resolution says which PLY (iteration), which camera source and
//! which feature folder it took, so a user can see it; a missing piece is an error that names
//! what was looked for and which folder a user probably forgot.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::colmap::find_colmap_files;
use super::SceneError;

/// What a user points at. Any field may be absent; each piece is taken from the explicit option
/// first, then the model folder, then the data folder (language features: the data folder
/// first).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SceneInputs {
    /// The data folder (LangSplat `-s`), or a merged scene folder.
    pub source: Option<PathBuf>,
    /// The 3DGS model folder (LangSplat `-m`).
    pub model: Option<PathBuf>,
    /// An explicit PLY file.
    pub ply: Option<PathBuf>,
    /// An explicit `cameras.json` file, or a COLMAP sparse folder (`sparse/0`, or a folder
    /// holding `sparse/0`).
    pub cameras: Option<PathBuf>,
    /// An explicit `language_features` folder.
    pub language_features: Option<PathBuf>,
}

/// Where the cameras came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CameraSource {
    /// A 3DGS trainer's `cameras.json`.
    CamerasJson { file: PathBuf },
    /// A COLMAP model (binary or text).
    Colmap {
        dir: PathBuf,
        binary: bool,
        cameras: PathBuf,
        images: PathBuf,
    },
}

impl CameraSource {
    pub fn files(&self) -> Vec<PathBuf> {
        match self {
            CameraSource::CamerasJson { file } => vec![file.clone()],
            CameraSource::Colmap {
                cameras, images, ..
            } => vec![cameras.clone(), images.clone()],
        }
    }

    /// `cameras.json`, `sparse/0 (COLMAP binary)`, ...: for messages.
    pub fn label(&self) -> String {
        match self {
            CameraSource::CamerasJson { file } => file
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "cameras.json".into()),
            CameraSource::Colmap { dir, binary, .. } => format!(
                "{} (COLMAP {})",
                short(dir),
                if *binary { "binary" } else { "text" }
            ),
        }
    }
}

/// The last two components of a path (`sparse/0`), for short labels.
fn short(p: &Path) -> String {
    let parts: Vec<_> = p.components().rev().take(2).collect();
    parts
        .into_iter()
        .rev()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// What resolution found.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SceneLayout {
    /// The data folder and the model folder as given (the same folder for a merged scene).
    pub source: Option<PathBuf>,
    pub model: Option<PathBuf>,
    pub ply: PathBuf,
    /// The `iteration_N` the PLY belongs to (`None` for a plain `point_cloud.ply`).
    pub ply_iteration: Option<u64>,
    /// Every iteration with a PLY next to the chosen one (the highest is taken).
    pub iterations: Vec<u64>,
    pub cameras: CameraSource,
    pub language_features: PathBuf,
}

impl SceneLayout {
    /// One line for the user: which PLY, which cameras, which features.
    pub fn summary(&self) -> String {
        let iteration = match (self.ply_iteration, self.iterations.len()) {
            (Some(n), k) if k > 1 => format!(
                " (iteration {n}, the highest of {})",
                self.iterations
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            (Some(n), _) => format!(" (iteration {n})"),
            (None, _) => String::new(),
        };
        format!(
            "point cloud {}{iteration}; cameras from {}; language features in {}",
            self.ply.display(),
            self.cameras.label(),
            self.language_features.display()
        )
    }

    /// The folder a file is shown relative to: the data or model folder holding it.
    pub fn relative(&self, path: &Path) -> String {
        for root in [&self.source, &self.model].into_iter().flatten() {
            if let Ok(rel) = path.strip_prefix(root) {
                return rel.to_string_lossy().replace('\\', "/");
            }
        }
        path.to_string_lossy().replace('\\', "/")
    }
}

fn check_folder(p: &Path, what: &str) -> Result<(), SceneError> {
    if !p.exists() {
        return Err(SceneError::Missing(format!(
            "the {what} {} does not exist",
            p.display()
        )));
    }
    if !p.is_dir() {
        return Err(SceneError::Missing(format!(
            "the {what} {} is not a folder",
            p.display()
        )));
    }
    Ok(())
}

/// A PLY and its iteration, in `dir` (`point_cloud.ply`, or the highest
/// `point_cloud/iteration_<N>/point_cloud.ply`).
pub(crate) fn find_ply(dir: &Path) -> Option<(PathBuf, Option<u64>, Vec<u64>)> {
    let direct = dir.join("point_cloud.ply");
    if direct.is_file() {
        return Some((direct, None, Vec::new()));
    }
    let mut found: Vec<(u64, PathBuf)> = Vec::new();
    // A missing or unreadable directory simply means "no iterations".
    if let Ok(entries) = std::fs::read_dir(dir.join("point_cloud")) {
        for entry in entries.flatten() {
            let name = entry.file_name();
            let Some(n) = name
                .to_str()
                .and_then(|s| s.strip_prefix("iteration_"))
                .and_then(|s| s.parse::<u64>().ok())
            else {
                continue;
            };
            let candidate = entry.path().join("point_cloud.ply");
            if candidate.is_file() {
                found.push((n, candidate));
            }
        }
    }
    // Numerically: "iteration_7000" < "iteration_30000" although not as strings.
    found.sort_by_key(|(n, _)| *n);
    let iterations: Vec<u64> = found.iter().map(|(n, _)| *n).collect();
    found.pop().map(|(n, p)| (p, Some(n), iterations))
}

/// The iteration an explicit PLY path names (`.../iteration_30000/point_cloud.ply`).
fn iteration_of(ply: &Path) -> Option<u64> {
    ply.parent()?
        .file_name()?
        .to_str()?
        .strip_prefix("iteration_")?
        .parse()
        .ok()
}

/// Cameras in `dir`: `cameras.json`, else `sparse/0`.
fn find_cameras(dir: &Path, json_only: bool) -> Result<Option<CameraSource>, SceneError> {
    let json = dir.join("cameras.json");
    if json.is_file() {
        return Ok(Some(CameraSource::CamerasJson { file: json }));
    }
    if json_only {
        return Ok(None);
    }
    let sparse = dir.join("sparse/0");
    if sparse.is_dir() {
        return colmap_source(&sparse).map(Some);
    }
    Ok(None)
}

fn colmap_source(dir: &Path) -> Result<CameraSource, SceneError> {
    let f = find_colmap_files(dir)?;
    Ok(CameraSource::Colmap {
        dir: dir.to_path_buf(),
        binary: f.binary,
        cameras: f.cameras,
        images: f.images,
    })
}

fn looks_like_data(dir: &Path) -> bool {
    ["images", "sparse", "language_features"]
        .iter()
        .any(|d| dir.join(d).is_dir())
}

fn looks_like_model(dir: &Path) -> bool {
    dir.join("point_cloud").is_dir() || dir.join("cfg_args").is_file()
}

impl SceneInputs {
    /// One merged scene folder (everything in it).
    pub fn folder(dir: impl Into<PathBuf>) -> Self {
        let dir = dir.into();
        SceneInputs {
            source: Some(dir.clone()),
            model: Some(dir),
            ..Default::default()
        }
    }

    /// Finds the pieces.
    pub fn resolve(&self) -> Result<SceneLayout, SceneError> {
        if let Some(s) = &self.source {
            check_folder(s, "scene (data) folder")?;
        }
        if let Some(m) = &self.model {
            check_folder(m, "model folder")?;
        }
        let folders: Vec<&PathBuf> = {
            let mut v: Vec<&PathBuf> = [&self.model, &self.source].into_iter().flatten().collect();
            v.dedup();
            v
        };
        if folders.is_empty()
            && (self.ply.is_none() || self.cameras.is_none() || self.language_features.is_none())
        {
            return Err(SceneError::Missing(
                "no scene given: a scene folder, -s DATA with -m MODEL, or --ply, --cameras and \
                 --language-features"
                    .into(),
            ));
        }

        let (ply, ply_iteration, iterations) = self.resolve_ply(&folders)?;

        let cameras = self.resolve_cameras(&folders)?.ok_or_else(|| {
            SceneError::Missing(format!(
                "no cameras: no cameras.json and no sparse/0 in {}",
                folders
                    .iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" or ")
            ))
        })?;

        let language_features = match &self.language_features {
            Some(p) => {
                check_folder(p, "language features folder")?;
                p.clone()
            }
            None => [&self.source, &self.model]
                .into_iter()
                .flatten()
                .map(|d| d.join("language_features"))
                .find(|d| d.is_dir())
                .ok_or_else(|| self.missing_features())?,
        };
        Ok(SceneLayout {
            source: self.source.clone(),
            model: self.model.clone(),
            ply,
            ply_iteration,
            iterations,
            cameras,
            language_features,
        })
    }

    /// The point cloud alone (preprocessing needs neither cameras nor features): the explicit
    /// `--ply`, else the highest `point_cloud/iteration_N/` (or `point_cloud.ply`) in the folders.
    pub fn point_cloud(&self) -> Result<PathBuf, SceneError> {
        let mut folders: Vec<&PathBuf> =
            [&self.model, &self.source].into_iter().flatten().collect();
        folders.dedup();
        Ok(self.resolve_ply(&folders)?.0)
    }

    fn resolve_ply(
        &self,
        folders: &[&PathBuf],
    ) -> Result<(PathBuf, Option<u64>, Vec<u64>), SceneError> {
        Ok(match &self.ply {
            Some(p) => {
                if !p.is_file() {
                    return Err(SceneError::Missing(format!(
                        "the point cloud {} does not exist",
                        p.display()
                    )));
                }
                (p.clone(), iteration_of(p), Vec::new())
            }
            None => folders
                .iter()
                .find_map(|d| find_ply(d))
                .ok_or_else(|| self.missing_ply(folders))?,
        })
    }

    /// The cameras alone (for preprocessing, which needs neither the point cloud nor
    /// features): the explicit `--cameras`, else `cameras.json` in either folder, else the
    /// data folder's COLMAP model; `None` when there is none.
    pub fn cameras_only(&self) -> Result<Option<CameraSource>, SceneError> {
        let mut folders: Vec<&PathBuf> =
            [&self.model, &self.source].into_iter().flatten().collect();
        folders.dedup();
        self.resolve_cameras(&folders)
    }

    fn resolve_cameras(&self, folders: &[&PathBuf]) -> Result<Option<CameraSource>, SceneError> {
        Ok(Some(match &self.cameras {
            Some(p) if p.is_file() => CameraSource::CamerasJson { file: p.clone() },
            Some(p) if p.is_dir() => {
                if find_colmap_files(p).is_ok() {
                    colmap_source(p)?
                } else if p.join("sparse/0").is_dir() {
                    colmap_source(&p.join("sparse/0"))?
                } else {
                    return Err(SceneError::Missing(format!(
                        "--cameras {}: no COLMAP model there (cameras.bin + images.bin or \
                         cameras.txt + images.txt, directly or in sparse/0)",
                        p.display()
                    )));
                }
            }
            Some(p) => {
                return Err(SceneError::Missing(format!(
                    "the cameras {} do not exist",
                    p.display()
                )))
            }
            None => {
                // cameras.json anywhere first (it is what the 3DGS trainer actually used), then
                // the data folder's COLMAP model.
                for d in folders {
                    if let Some(c) = find_cameras(d, true)? {
                        return Ok(Some(c));
                    }
                }
                for d in [&self.source, &self.model].into_iter().flatten() {
                    if let Some(c) = find_cameras(d, false)? {
                        return Ok(Some(c));
                    }
                }
                return Ok(None);
            }
        }))
    }

    fn missing_ply(&self, folders: &[&PathBuf]) -> SceneError {
        let looked = folders
            .iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(" or ");
        let hint = match (&self.source, &self.model) {
            (Some(s), _) if s.join("field.safetensors").is_file() => format!(
                "; {} is a field written by distill, not a scene folder (commands that read \
                 a field take it first, and the scene after it: FIELD SCENE)",
                s.display()
            ),
            (Some(s), Some(m)) if s == m && looks_like_data(s) => format!(
                "; {} looks like a LangSplat/COLMAP data folder — the point cloud is in the 3DGS \
                 model folder: pass -s {} -m MODEL (or --ply FILE)",
                s.display(),
                s.display()
            ),
            _ => String::new(),
        };
        SceneError::Missing(format!(
            "no point cloud in {looked}: expected point_cloud.ply or \
             point_cloud/iteration_<N>/point_cloud.ply{hint}"
        ))
    }

    fn missing_features(&self) -> SceneError {
        let looked: Vec<String> = [&self.source, &self.model]
            .into_iter()
            .flatten()
            .map(|d| d.join("language_features").display().to_string())
            .collect();
        let hint = match (&self.source, &self.model) {
            (Some(s), Some(m)) if s == m && looks_like_model(m) => format!(
                "; {} looks like a 3DGS model folder — LangSplat's preprocessing writes \
                 language_features/ into the data folder: pass -s DATA -m {}",
                m.display(),
                m.display()
            ),
            _ => String::new(),
        };
        let mut looked = looked;
        looked.dedup();
        SceneError::Missing(format!(
            "no language features: {} does not exist (LangSplat writes <image>_s.npy and \
             <image>_f.npy there){hint}",
            looked.join(" or ")
        ))
    }

    /// An unpacked upload: a merged scene folder, or a data folder and a model folder side by
    /// side (each found by what it holds), after unwrapping single folders that hold only one
    /// folder.
    pub fn discover(root: &Path) -> Result<SceneInputs, SceneError> {
        let mut dir = root.to_path_buf();
        loop {
            let entries = list_dir(&dir)?;
            let is_piece = |p: &Path| find_ply(p).is_some() || p.join("language_features").is_dir();
            if is_piece(&dir) {
                break;
            }
            match entries.as_slice() {
                [only] if only.is_dir() => dir = only.clone(),
                _ => break,
            }
        }
        let merged = SceneInputs::folder(&dir);
        if find_ply(&dir).is_some() && dir.join("language_features").is_dir() {
            return Ok(merged);
        }
        let children: Vec<PathBuf> = list_dir(&dir)?.into_iter().filter(|p| p.is_dir()).collect();
        let mut data: Vec<&PathBuf> = children
            .iter()
            .filter(|c| c.join("language_features").is_dir())
            .collect();
        // Photos to be preprocessed: the data folder is the one with images/ (and no PLY).
        if data.is_empty() {
            data = children
                .iter()
                .filter(|c| c.join("images").is_dir() && find_ply(c).is_none())
                .collect();
        }
        let models: Vec<&PathBuf> = children.iter().filter(|c| find_ply(c).is_some()).collect();
        match (data.as_slice(), models.as_slice()) {
            ([d], [m]) if d != m => Ok(SceneInputs {
                source: Some((*d).clone()),
                model: Some((*m).clone()),
                ..Default::default()
            }),
            // Not a two-folder layout: resolve as one folder, whose error says what is missing.
            _ => Ok(merged),
        }
    }
}

/// The entries of `dir`, sorted, without hidden ones and archivers' metadata (`__MACOSX`).
fn list_dir(dir: &Path) -> Result<Vec<PathBuf>, SceneError> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| SceneError::io(dir, e))? {
        let e = e.map_err(|e| SceneError::io(dir, e))?;
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with('.') || name == "__MACOSX" {
            continue;
        }
        out.push(e.path());
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(p: &Path) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, b"").unwrap();
    }

    /// A data folder (sparse/0 text model, language_features/) and a model folder
    /// (cameras.json, two iterations) under `root`.
    fn two_folders(root: &Path) -> (PathBuf, PathBuf) {
        let (data, model) = (root.join("data"), root.join("output"));
        touch(&data.join("sparse/0/cameras.txt"));
        touch(&data.join("sparse/0/images.txt"));
        touch(&data.join("language_features/frame_1_s.npy"));
        touch(&model.join("cameras.json"));
        for n in [7000, 30000, 500] {
            touch(&model.join(format!("point_cloud/iteration_{n}/point_cloud.ply")));
        }
        (data, model)
    }

    #[test]
    fn two_folders_resolve_to_the_highest_iteration_and_the_trainers_cameras() {
        let tmp = tempfile::tempdir().unwrap();
        let (data, model) = two_folders(tmp.path());
        let inputs = SceneInputs {
            source: Some(data.clone()),
            model: Some(model.clone()),
            ..Default::default()
        };
        let l = inputs.resolve().unwrap();
        assert_eq!(l.ply_iteration, Some(30000));
        assert_eq!(l.iterations, vec![500, 7000, 30000]);
        assert_eq!(
            l.cameras,
            CameraSource::CamerasJson {
                file: model.join("cameras.json")
            }
        );
        assert_eq!(l.language_features, data.join("language_features"));
        assert_eq!(
            l.relative(&l.ply),
            "point_cloud/iteration_30000/point_cloud.ply"
        );
        assert!(l
            .summary()
            .contains("iteration 30000, the highest of 500, 7000, 30000"));

        // Explicit files win; a COLMAP folder works as --cameras (directly or holding sparse/0).
        let explicit = SceneInputs {
            ply: Some(model.join("point_cloud/iteration_7000/point_cloud.ply")),
            cameras: Some(data.clone()),
            ..inputs.clone()
        };
        let l = explicit.resolve().unwrap();
        assert_eq!(l.ply_iteration, Some(7000));
        assert!(matches!(
            l.cameras,
            CameraSource::Colmap { binary: false, .. }
        ));
        assert_eq!(l.cameras.label(), "sparse/0 (COLMAP text)");
    }

    #[test]
    fn a_missing_piece_names_what_was_looked_for_and_the_folder_probably_forgotten() {
        let tmp = tempfile::tempdir().unwrap();
        let (data, model) = two_folders(tmp.path());
        let e = SceneInputs::folder(&data)
            .resolve()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no point cloud") && e.contains("-m MODEL"),
            "{e}"
        );
        let e = SceneInputs::folder(&model)
            .resolve()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no language features") && e.contains("-s DATA"),
            "{e}"
        );
        let e = SceneInputs::folder(tmp.path().join("nowhere"))
            .resolve()
            .unwrap_err()
            .to_string();
        assert!(e.contains("nowhere does not exist"), "{e}");
        let e = SceneInputs {
            source: Some(data.clone()),
            model: Some(model.clone()),
            ply: Some(tmp.path().join("x.ply")),
            ..Default::default()
        }
        .resolve()
        .unwrap_err()
        .to_string();
        assert!(e.contains("x.ply does not exist"), "{e}");
        assert!(SceneInputs::default().resolve().is_err());
    }

    #[test]
    fn uploads_are_discovered_in_either_layout() {
        let tmp = tempfile::tempdir().unwrap();
        // Two folders inside one wrapping folder, with an archiver's metadata beside them.
        let wrap = tmp.path().join("up/room");
        let (data, model) = two_folders(&wrap);
        std::fs::create_dir_all(tmp.path().join("up/__MACOSX")).unwrap();
        let found = SceneInputs::discover(&tmp.path().join("up")).unwrap();
        assert_eq!(found.source, Some(data));
        assert_eq!(found.model, Some(model));
        // One merged folder, wrapped twice.
        let merged = tmp.path().join("m/a/scene");
        touch(&merged.join("point_cloud.ply"));
        touch(&merged.join("language_features/v_s.npy"));
        let found = SceneInputs::discover(&tmp.path().join("m")).unwrap();
        assert_eq!(found, SceneInputs::folder(&merged));
    }
}
