//! Pairing `language_features/<name>_{s,f}.npy`, checking their headers, and matching them to
//! cameras by name.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use super::view::ViewSource;
use crate::scene::language::{read_header_info, Scalar};
use crate::scene::{Camera, SceneError};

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

pub(super) struct Joined {
    pub views: Vec<ViewSource>,
    pub feature_dim: usize,
    pub report: JoinReport,
}

/// Aspect ratios of mask and image may differ this much before it is worth a warning.
const ASPECT_TOL: f64 = 0.01;

/// One header-checked feature pair.
struct Pair {
    seg: PathBuf,
    feat: PathBuf,
    mask_height: u32,
    mask_width: u32,
    rows: usize,
    dim: usize,
}

pub(super) fn join(
    lang_dir: &Path,
    cameras: Vec<Camera>,
    camera_source: String,
    mut warnings: Vec<String>,
) -> Result<Joined, SceneError> {
    for w in &warnings {
        tracing::warn!("{w}");
    }
    let pairs = find_pairs(lang_dir)?;
    let mut checked = BTreeMap::new();
    for (name, (seg, feat)) in pairs {
        checked.insert(name, check_pair(seg, feat)?);
    }
    let feature_dim = common_dim(&checked)?;

    let mut cams: HashMap<String, Camera> =
        cameras.into_iter().map(|c| (c.name.clone(), c)).collect();
    let orphans: Vec<&str> = checked
        .keys()
        .filter(|n| !cams.contains_key(*n))
        .map(String::as_str)
        .collect();
    if !orphans.is_empty() {
        return Err(SceneError::Inconsistent(format!(
            "{}: language features without a camera in {camera_source}: {}",
            lang_dir.display(),
            orphans.join(", ")
        )));
    }

    let mut views = Vec::with_capacity(checked.len());
    for (name, p) in checked {
        // Present: every name without a camera was rejected above.
        let Some(camera) = cams.remove(&name) else {
            continue;
        };
        let img_aspect = camera.width as f64 / camera.height as f64;
        let mask_aspect = p.mask_width as f64 / p.mask_height as f64;
        if (mask_aspect / img_aspect - 1.0).abs() > ASPECT_TOL {
            let w = format!(
                "view {name}: mask maps are {}x{} but the image is {}x{} (aspect ratio differs); \
                 intrinsics are scaled per axis",
                p.mask_width, p.mask_height, camera.width, camera.height
            );
            tracing::warn!("{w}");
            warnings.push(w);
        }
        views.push(ViewSource {
            name,
            camera,
            segmentation: p.seg,
            features: p.feat,
            mask_width: p.mask_width,
            mask_height: p.mask_height,
            n_features: p.rows,
            feature_dim: p.dim,
        });
    }

    let mut skipped: Vec<String> = cams.into_keys().collect();
    skipped.sort();
    if !skipped.is_empty() {
        tracing::warn!(
            "{} cameras without language features skipped: {}",
            skipped.len(),
            skipped.join(", ")
        );
    }
    if views.is_empty() {
        return Err(SceneError::Inconsistent(format!(
            "no view has both a camera ({camera_source}) and language features ({})",
            lang_dir.display()
        )));
    }
    let report = JoinReport {
        camera_source,
        joined: views.iter().map(|v| v.name.clone()).collect(),
        skipped_without_features: skipped,
        warnings,
    };
    Ok(Joined {
        views,
        feature_dim,
        report,
    })
}

/// `<name>_s.npy` ↔ `<name>_f.npy`; a file without its partner is an error listing all of them.
fn find_pairs(dir: &Path) -> Result<BTreeMap<String, (PathBuf, PathBuf)>, SceneError> {
    if !dir.is_dir() {
        return Err(SceneError::Missing(format!(
            "no language features: {} does not exist",
            dir.display()
        )));
    }
    let mut seg: BTreeMap<String, PathBuf> = BTreeMap::new();
    let mut feat: BTreeMap<String, PathBuf> = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(|e| SceneError::io(dir, e))? {
        let entry = entry.map_err(|e| SceneError::io(dir, e))?;
        let file = entry.file_name();
        // Non-UTF-8 names cannot match a camera name anyway.
        let Some(file) = file.to_str() else { continue };
        if let Some(n) = file.strip_suffix("_s.npy") {
            seg.insert(n.to_string(), entry.path());
        } else if let Some(n) = file.strip_suffix("_f.npy") {
            feat.insert(n.to_string(), entry.path());
        }
    }
    let lonely_s: Vec<&str> = seg
        .keys()
        .filter(|n| !feat.contains_key(*n))
        .map(String::as_str)
        .collect();
    let lonely_f: Vec<&str> = feat
        .keys()
        .filter(|n| !seg.contains_key(*n))
        .map(String::as_str)
        .collect();
    if !lonely_s.is_empty() || !lonely_f.is_empty() {
        let mut parts = Vec::new();
        if !lonely_s.is_empty() {
            parts.push(format!("_s.npy without _f.npy: {}", lonely_s.join(", ")));
        }
        if !lonely_f.is_empty() {
            parts.push(format!("_f.npy without _s.npy: {}", lonely_f.join(", ")));
        }
        return Err(SceneError::Inconsistent(format!(
            "{}: unpaired language feature files ({})",
            dir.display(),
            parts.join("; ")
        )));
    }
    Ok(seg
        .into_iter()
        .filter_map(|(n, s)| feat.remove(&n).map(|f| (n, (s, f))))
        .collect())
}

fn check_pair(seg: PathBuf, feat: PathBuf) -> Result<Pair, SceneError> {
    let s = read_header_info(&seg)?;
    let (h, w) = match s.shape.as_slice() {
        &[4, h, w] => (h, w),
        other => {
            return Err(SceneError::malformed(
                &seg,
                format!("expected shape (4, H, W), found {other:?}"),
            ))
        }
    };
    let dim32 = |v: u64, what: &str| match u32::try_from(v) {
        Ok(v) if v > 0 => Ok(v),
        _ => Err(SceneError::malformed(
            &seg,
            format!("invalid mask {what} {v}"),
        )),
    };
    let (mask_height, mask_width) = (dim32(h, "height")?, dim32(w, "width")?);
    let f = read_header_info(&feat)?;
    let (rows, dim) = match f.shape.as_slice() {
        &[n, d] => (n, d),
        other => {
            return Err(SceneError::malformed(
                &feat,
                format!("expected shape (N, D), found {other:?}"),
            ))
        }
    };
    if f.scalar != Scalar::F32 {
        return Err(SceneError::malformed(
            &feat,
            format!("expected float32 features, found dtype {}", f.descr),
        ));
    }
    let big = |v: u64| SceneError::malformed(&feat, format!("dimension {v} too large"));
    let rows = usize::try_from(rows).map_err(|_| big(rows))?;
    let dim = usize::try_from(dim).map_err(|_| big(dim))?;
    if dim == 0 {
        return Err(SceneError::malformed(&feat, "feature dimension is 0"));
    }
    Ok(Pair {
        seg,
        feat,
        mask_height,
        mask_width,
        rows,
        dim,
    })
}

/// Every view must have the same feature dimension; otherwise name who has which.
fn common_dim(pairs: &BTreeMap<String, Pair>) -> Result<usize, SceneError> {
    let mut by_dim: BTreeMap<usize, Vec<&str>> = BTreeMap::new();
    for (name, p) in pairs {
        by_dim.entry(p.dim).or_default().push(name);
    }
    if by_dim.len() > 1 {
        let groups: Vec<String> = by_dim
            .iter()
            .map(|(d, names)| format!("D={d} in {}", names.join(", ")))
            .collect();
        return Err(SceneError::Inconsistent(format!(
            "language feature dimensions differ between views: {}",
            groups.join("; ")
        )));
    }
    Ok(by_dim.keys().next().copied().unwrap_or(0))
}
