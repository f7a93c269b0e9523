//! LangSplat language features: `<name>_s.npy` (4 mask maps of global mask ids, -1 background)
//! and `<name>_f.npy` (one CLIP feature row per mask, levels in order).

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use super::SceneError;
use crate::npy;
pub use crate::npy::{NpyInfo, Scalar};

/// Number of SAM levels LangSplat stores: default, s, m, l.
pub const LEVELS: usize = 4;

/// The file in `language_features/` that says which text encoder's embedding space the
/// features speak (LangSplat does not write one; `lightsplat synth` does, and a user may).
pub const ENCODER_FILE: &str = "encoder.json";

/// The CLIP (text tower) whose embedding space a scene's features speak: a name, the
/// dimension, and where known the xxh3-64 of the ONNX text tower (`lightsplat embed` and the
/// server compare it with the encoder they query with).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FeatureEncoder {
    pub name: String,
    pub dim: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xxh3: Option<String>,
    /// The image tower that computed the features, when lightsplat's preprocessing did
    /// (`lightsplat preprocess`); LangSplat's own preprocessing records none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<TowerIdentity>,
}

/// A model file by name and the xxh3-64 of its bytes.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TowerIdentity {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xxh3: Option<String>,
}

/// `language_features/encoder.json`, when present.
pub fn read_feature_encoder(dir: &Path) -> Result<Option<FeatureEncoder>, SceneError> {
    let path = dir.join(ENCODER_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let bytes = std::fs::read(&path).map_err(|e| SceneError::io(&path, e))?;
    if bytes.len() > 64 << 10 {
        return Err(SceneError::malformed(&path, "larger than 64 KiB"));
    }
    serde_json::from_slice(&bytes).map(Some).map_err(|e| {
        SceneError::malformed(
            &path,
            format!("expected {{\"name\", \"dim\"[, \"xxh3\", \"image\"]}}: {e}"),
        )
    })
}

/// Writes `language_features/encoder.json`.
pub fn write_feature_encoder(dir: &Path, encoder: &FeatureEncoder) -> Result<(), SceneError> {
    let path = dir.join(ENCODER_FILE);
    let json = serde_json::to_vec_pretty(encoder)
        .map_err(|e| SceneError::malformed(&path, e.to_string()))?;
    crate::fs::write_atomic(&path, &json).map_err(|e| SceneError::io(&path, e))
}

/// Header-only check (shape, dtype, order, file length); cheap enough to run on every view
/// before a long job.
pub fn read_header_info(path: &Path) -> Result<NpyInfo, SceneError> {
    npy::read_info(path)
}

/// The shape of a `.npy` file, from its header alone.
pub fn read_header_shape(path: &Path) -> Result<Vec<u64>, SceneError> {
    Ok(npy::read_info(path)?.shape)
}

/// One level of a segmentation file, with the row range of the feature table it owns.
#[derive(Debug, Clone)]
pub struct LevelMap {
    pub level: usize,
    pub height: usize,
    pub width: usize,
    /// `height·width` global mask ids (rows of `_f.npy`), -1 = background.
    pub ids: Vec<i32>,
    /// First feature row of this level: 1 + the largest id of the lower levels (0 if none).
    pub start: u32,
    /// One past this level's last row (= start of the next level) for levels 0..2; `None` for
    /// the last level, which runs to the end of the feature table.
    pub end: Option<u32>,
    /// Largest id per level (-1 if a level is all background), to check against the table.
    pub level_max: [i64; LEVELS],
}

/// Reads `<name>_s.npy` (shape `(4, H, W)`) and returns level `level`. Every value must be an
/// integer, -1 or ≥ 0; the level's ids must lie above all ids of lower levels.
pub fn read_segmentation(path: &Path, level: usize) -> Result<LevelMap, SceneError> {
    let bad = |m: String| SceneError::malformed(path, m);
    if level >= LEVELS {
        // A caller error, not a defect of the file.
        return Err(SceneError::Inconsistent(format!(
            "{}: level {level} out of range 0..={}",
            path.display(),
            LEVELS - 1
        )));
    }
    let info = npy::read_info(path)?;
    let (h, w) = match info.shape.as_slice() {
        &[4, h, w] => (to_usize(path, h)?, to_usize(path, w)?),
        s => return Err(bad(format!("expected shape (4, H, W), found {s:?}"))),
    };
    let plane = h * w; // fits: 4·h·w elements are in the file
                       // One pass over the file keeps only the level asked for (4 bytes a pixel): holding all four
                       // levels as read, then as ids, cost ~50 bytes a pixel (1.4 GB for 4000×3000 views).
    let mut ids = Vec::with_capacity(plane);
    let mut level_max = [-1i64; LEVELS];
    // The level of element i is i / plane, followed as the elements come in order (no
    // division per pixel).
    let (mut l, mut level_end) = (0usize, plane);
    visit_ids(path, &info, |i, id| {
        while i >= level_end && l < LEVELS {
            l += 1;
            level_end += plane;
        }
        if let Some(m) = level_max.get_mut(l) {
            *m = (*m).max(i64::from(id));
        }
        if l == level {
            ids.push(id);
        }
    })?;
    let below = |l: usize| {
        level_max
            .get(..l)
            .and_then(|s| s.iter().copied().max())
            .unwrap_or(-1)
    };
    // Ids fit in i32 (checked in visit_ids), so these do in u32.
    let start = (below(level) + 1) as u32;
    let end = (level + 1 < LEVELS).then(|| (below(level + 1) + 1) as u32);
    if let Some(&low) = ids.iter().filter(|&&v| v >= 0).min() {
        if (low as u32) < start {
            return Err(bad(format!(
                "level {level} has mask id {low}, which belongs to a lower level (level {level} \
                 starts at {start}); levels must use increasing id ranges"
            )));
        }
    }
    Ok(LevelMap {
        level,
        height: h,
        width: w,
        ids,
        start,
        end,
        level_max,
    })
}

/// Every value as an i32 id with its element index, rejecting non-integers, NaN and negatives
/// other than -1.
fn visit_ids(
    path: &Path,
    info: &NpyInfo,
    mut visit: impl FnMut(usize, i32),
) -> Result<(), SceneError> {
    // Element indices fit in usize: the file holds every element.
    let mut take = |i: u64, v: f64| {
        visit(i as usize, id_of(path, i as usize, v)?);
        Ok(())
    };
    match info.scalar {
        Scalar::F32 => npy::for_each::<f32>(path, info, |i, x| take(i, x.into())),
        Scalar::F64 => npy::for_each::<f64>(path, info, &mut take),
        Scalar::I16 => npy::for_each::<i16>(path, info, |i, x| take(i, x.into())),
        Scalar::I32 => npy::for_each::<i32>(path, info, |i, x| take(i, x.into())),
        // i64 → f64 is exact for every valid id (< 2^31); larger values fail the range check.
        Scalar::I64 => npy::for_each::<i64>(path, info, |i, x| take(i, x as f64)),
    }
}

#[inline(always)]
fn id_of(path: &Path, index: usize, v: f64) -> Result<i32, SceneError> {
    // An integer in [−1, i32::MAX] (NaN and ±∞ fail the range): the same test as
    // `v.fract() == 0.0` with the range, without the library's `trunc` per pixel.
    if (-1.0..=i32::MAX as f64).contains(&v) && (v as i32) as f64 == v {
        Ok(v as i32)
    } else {
        Err(invalid_id(path, index, v))
    }
}

#[cold]
fn invalid_id(path: &Path, index: usize, v: f64) -> SceneError {
    SceneError::malformed(
        path,
        format!("invalid mask id {v} at element {index} (expected -1 or an integer ≥ 0)"),
    )
}

fn to_usize(path: &Path, v: u64) -> Result<usize, SceneError> {
    usize::try_from(v).map_err(|_| SceneError::malformed(path, format!("dimension {v} too large")))
}

/// The feature table of one view.
#[derive(Debug, Clone)]
pub struct FeatureTable {
    pub rows: usize,
    pub dim: usize,
    /// `rows × dim`, row-major.
    pub data: Vec<f32>,
}

/// Reads `<name>_f.npy`: float32 `(N, D)`, every value finite.
pub fn read_features(path: &Path) -> Result<FeatureTable, SceneError> {
    let info = npy::read_info(path)?;
    let (rows, dim) = match info.shape.as_slice() {
        &[n, d] => (to_usize(path, n)?, to_usize(path, d)?),
        s => {
            return Err(SceneError::malformed(
                path,
                format!("expected shape (N, D), found {s:?}"),
            ))
        }
    };
    if info.scalar != Scalar::F32 {
        return Err(SceneError::malformed(
            path,
            format!("expected float32 features, found dtype {}", info.descr),
        ));
    }
    // Mask ids are i32 in every map, so a longer table cannot be addressed (and row numbers
    // must fit the u32 provenance).
    if rows > i32::MAX as usize {
        return Err(SceneError::malformed(
            path,
            format!("{rows} feature rows exceed i32 mask ids"),
        ));
    }
    let data = npy::read_data::<f32>(path, &info)?;
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(SceneError::malformed(
            path,
            format!(
                "non-finite feature value in row {} (column {})",
                i / dim.max(1),
                i % dim.max(1)
            ),
        ));
    }
    Ok(FeatureTable { rows, dim, data })
}

/// One view's masks at one level, re-indexed locally (see `LoadedView`).
#[derive(Debug, Clone)]
pub struct ViewFeatures {
    pub width: usize,
    pub height: usize,
    /// Local index 0..K-1 into `features`, -1 = background.
    pub mask_ids: Vec<i32>,
    /// K × dim: the level's rows of the table, in table order.
    pub features: Vec<f32>,
    /// Table row of each local mask.
    pub feature_rows: Vec<u32>,
    pub dim: usize,
    /// Local masks that appear at least once in the map.
    pub masks_visible: usize,
}

/// Reads a segmentation/feature pair and extracts level `level`.
pub fn read_view_features(
    seg_path: &Path,
    feat_path: &Path,
    level: usize,
) -> Result<ViewFeatures, SceneError> {
    let map = read_segmentation(seg_path, level)?;
    let table = read_features(feat_path)?;
    for (l, &m) in map.level_max.iter().enumerate() {
        if m >= table.rows as i64 {
            return Err(SceneError::malformed(
                seg_path,
                format!(
                    "level {l} has mask id {m}, outside the feature table {} ({} rows)",
                    feat_path.display(),
                    table.rows
                ),
            ));
        }
    }
    // After the check above every level's ids are < rows, so start ≤ end ≤ rows.
    let start = map.start as usize;
    let end = map.end.map_or(table.rows, |e| e as usize).max(start);
    let features = table
        .data
        .get(start * table.dim..end * table.dim)
        .ok_or_else(|| SceneError::malformed(feat_path, "feature rows out of range"))?
        .to_vec();
    let k = end - start;
    let mut seen = vec![false; k];
    let mut mask_ids = Vec::with_capacity(map.ids.len());
    for &id in &map.ids {
        if id < 0 {
            mask_ids.push(-1);
            continue;
        }
        // read_segmentation guarantees start ≤ id < end; checked again rather than trusted.
        let local = (id as usize)
            .checked_sub(start)
            .filter(|&l| l < k)
            .ok_or_else(|| {
                SceneError::malformed(
                    seg_path,
                    format!("level {level} mask id {id} outside its level"),
                )
            })?;
        if let Some(s) = seen.get_mut(local) {
            *s = true;
        }
        mask_ids.push(local as i32);
    }
    Ok(ViewFeatures {
        width: map.width,
        height: map.height,
        mask_ids,
        features,
        feature_rows: (map.start..map.start + k as u32).collect(),
        dim: table.dim,
        masks_visible: seen.iter().filter(|&&s| s).count(),
    })
}

/// Paths of a view's two files.
pub fn feature_paths(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{name}_s.npy")),
        dir.join(format!("{name}_f.npy")),
    )
}

/// Writes `<name>_s.npy` (float32 `(4, h, w)` from `seg`, global ids) and `<name>_f.npy`
/// (float32 `(N, dim)`), as LangSplat's preprocessing does. For tests and synthetic scenes.
pub fn write_language_features(
    dir: &Path,
    name: &str,
    seg: &[i32],
    h: usize,
    w: usize,
    features: &[f32],
    dim: usize,
) -> Result<(), SceneError> {
    let (s_path, f_path) = feature_paths(dir, name);
    if seg.len() != LEVELS * h * w {
        return Err(SceneError::Inconsistent(format!(
            "{}: segmentation has {} values, expected 4·{h}·{w}",
            s_path.display(),
            seg.len()
        )));
    }
    if dim == 0 || !features.len().is_multiple_of(dim) {
        return Err(SceneError::Inconsistent(format!(
            "{}: {} feature values are not a multiple of dim {dim}",
            f_path.display(),
            features.len()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| SceneError::io(dir, e))?;
    let seg_f: Vec<f32> = seg.iter().map(|&v| v as f32).collect();
    npy::write(&s_path, &[LEVELS as u64, h as u64, w as u64], &seg_f)?;
    npy::write(
        &f_path,
        &[(features.len() / dim) as u64, dim as u64],
        features,
    )
}
