//! Writing and reading a field's directory: `field.safetensors` and `meta.json`, durably on
//! the way out and checked on the way in. Beside [`Field`] rather than in `mod.rs` so that the
//! field and its error type, which `meta.rs` builds on, do not import the metadata back.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use super::meta::FieldMeta;
use super::{
    io_err, Field, FieldError, MaskProvenance, FIELD_FILE, FORMAT_VERSION, META_FILE, NO_CLUSTER,
};
use crate::fs::write_atomic;

/// Largest field file we agree to read into memory (a 100M-Gaussian field is ~200 MB).
const MAX_FIELD_BYTES: u64 = 8 << 30;

fn malformed(path: &Path, message: impl Into<String>) -> FieldError {
    FieldError::Malformed {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn le_bytes<T: bytemuck::Pod>(v: &[T]) -> &[u8] {
    // safetensors is little-endian; so is every target this crate builds for.
    const _: () = assert!(cfg!(target_endian = "little"));
    bytemuck::cast_slice(v)
}

impl Field {
    /// Writes `field.safetensors` and `meta.json` into `dir` (created if needed), durably: the
    /// files are fsynced and renamed into place, and a directory made here is fsynced into its
    /// parent.
    pub fn save(&self, dir: &Path, meta: &FieldMeta) -> Result<(), FieldError> {
        crate::fs::create_dir_durable(dir).map_err(io_err(dir))?;
        let path = dir.join(FIELD_FILE);
        let c = self.n_clusters();
        let m = self.masks.view.len();
        let view = |dtype, shape: Vec<usize>, data| {
            TensorView::new(dtype, shape, data)
                .map_err(|e| malformed(&path, format!("building tensor: {e}")))
        };
        let tensors = vec![
            (
                "cluster_ids",
                view(
                    Dtype::U16,
                    vec![self.n_gaussians()],
                    le_bytes(&self.cluster_ids),
                )?,
            ),
            (
                "cluster_features",
                view(
                    Dtype::F32,
                    vec![c, self.dim],
                    le_bytes(&self.cluster_features),
                )?,
            ),
            (
                "cluster_sizes",
                view(Dtype::U32, vec![c], le_bytes(&self.cluster_sizes))?,
            ),
            (
                "mask_view",
                view(Dtype::U32, vec![m], le_bytes(&self.masks.view))?,
            ),
            (
                "mask_row",
                view(Dtype::U32, vec![m], le_bytes(&self.masks.row))?,
            ),
            (
                "mask_size",
                view(Dtype::U32, vec![m], le_bytes(&self.masks.size))?,
            ),
            (
                "mask_cluster",
                view(Dtype::I32, vec![m], le_bytes(&self.masks.cluster))?,
            ),
        ];
        // One metadata entry: safetensors keeps metadata in a HashMap, whose order differs from
        // run to run, so two entries would make the same field two different files. The producer
        // and everything else are in meta.json.
        let info = HashMap::from([("format_version".to_string(), FORMAT_VERSION.to_string())]);
        let bytes = safetensors::serialize(tensors, Some(info))
            .map_err(|e| malformed(&path, format!("serializing: {e}")))?;
        write_atomic(&path, &bytes).map_err(io_err(&path))?;
        let meta_path = dir.join(META_FILE);
        let json =
            serde_json::to_vec_pretty(meta).map_err(|e| malformed(&meta_path, e.to_string()))?;
        write_atomic(&meta_path, &json).map_err(io_err(&meta_path))?;
        Ok(())
    }

    /// Reads a field directory, checking version, dtypes, shapes and internal consistency.
    pub fn load(dir: &Path) -> Result<(Field, FieldMeta), FieldError> {
        let meta_path = dir.join(META_FILE);
        if !dir.is_dir() {
            return Err(malformed(
                dir,
                "no such field folder (distill writes one with --out)",
            ));
        }
        if !meta_path.is_file() && !dir.join(FIELD_FILE).is_file() {
            let scene_like = dir.join("language_features").is_dir()
                || dir.join("point_cloud").is_dir()
                || dir.join("point_cloud.ply").is_file();
            return Err(malformed(
                dir,
                if scene_like {
                    "this is a scene folder, not a field: distill it first \
                     (`lightsplat distill SCENE --out FIELD`), then pass FIELD first and the \
                     scene after it (`lightsplat render FIELD SCENE ...`)"
                } else {
                    "not a field folder: no meta.json or field.safetensors (distill writes them)"
                },
            ));
        }
        let meta_bytes = std::fs::read(&meta_path).map_err(io_err(&meta_path))?;
        let version: serde_json::Value = serde_json::from_slice(&meta_bytes)
            .map_err(|e| malformed(&meta_path, format!("not JSON: {e}")))?;
        let found = version
            .get("format_version")
            .and_then(|v| v.as_u64())
            .unwrap_or(0) as u32;
        if found != FORMAT_VERSION {
            return Err(FieldError::Version {
                path: meta_path,
                found,
                expected: FORMAT_VERSION,
            });
        }
        let meta: FieldMeta = serde_json::from_slice(&meta_bytes)
            .map_err(|e| malformed(&meta_path, e.to_string()))?;

        let path = dir.join(FIELD_FILE);
        let len = std::fs::metadata(&path).map_err(io_err(&path))?.len();
        if len > MAX_FIELD_BYTES {
            return Err(malformed(
                &path,
                format!("{len} bytes is larger than any field this build accepts"),
            ));
        }
        let bytes = std::fs::read(&path).map_err(io_err(&path))?;
        let st = SafeTensors::deserialize(&bytes)
            .map_err(|e| malformed(&path, format!("not safetensors: {e}")))?;
        let get =
            |name: &str, dtype: Dtype, ndim: usize| -> Result<(Vec<usize>, &[u8]), FieldError> {
                let t = st
                    .tensor(name)
                    .map_err(|_| malformed(&path, format!("tensor {name} missing")))?;
                if t.dtype() != dtype || t.shape().len() != ndim {
                    return Err(malformed(
                        &path,
                        format!(
                            "tensor {name} is {:?} {:?}, expected {dtype:?} with {ndim} dims",
                            t.dtype(),
                            t.shape()
                        ),
                    ));
                }
                Ok((t.shape().to_vec(), t.data()))
            };
        let (ids_shape, ids) = get("cluster_ids", Dtype::U16, 1)?;
        let (feat_shape, feats) = get("cluster_features", Dtype::F32, 2)?;
        let (sizes_shape, sizes) = get("cluster_sizes", Dtype::U32, 1)?;
        let cluster_ids: Vec<u16> = bytemuck::pod_collect_to_vec(ids);
        let cluster_features: Vec<f32> = bytemuck::pod_collect_to_vec(feats);
        let cluster_sizes: Vec<u32> = bytemuck::pod_collect_to_vec(sizes);
        let (c, dim) = (feat_shape[0], feat_shape[1]);
        if ids_shape[0] != meta.scene.gaussians {
            return Err(malformed(
                &path,
                format!(
                    "cluster_ids has {} entries but meta.json says {} Gaussians",
                    ids_shape[0], meta.scene.gaussians
                ),
            ));
        }
        if sizes_shape[0] != c || dim != meta.feature_dim {
            return Err(malformed(
                &path,
                format!("cluster table {c}×{dim} disagrees with cluster_sizes [{}] or meta feature_dim {}", sizes_shape[0], meta.feature_dim),
            ));
        }
        if let Some(bad) = cluster_ids
            .iter()
            .find(|&&id| id != NO_CLUSTER && id as usize >= c)
        {
            return Err(malformed(
                &path,
                format!("cluster id {bad} out of range for {c} clusters"),
            ));
        }
        if cluster_features.iter().any(|v| !v.is_finite()) {
            return Err(malformed(&path, "cluster_features contains NaN or Inf"));
        }
        let mut masks = MaskProvenance::default();
        let mut m_len = None;
        for (name, dtype) in [
            ("mask_view", Dtype::U32),
            ("mask_row", Dtype::U32),
            ("mask_size", Dtype::U32),
            ("mask_cluster", Dtype::I32),
        ] {
            let (shape, data) = get(name, dtype, 1)?;
            if *m_len.get_or_insert(shape[0]) != shape[0] {
                return Err(malformed(
                    &path,
                    format!("mask tensors disagree in length ({name})"),
                ));
            }
            match name {
                "mask_view" => masks.view = bytemuck::pod_collect_to_vec(data),
                "mask_row" => masks.row = bytemuck::pod_collect_to_vec(data),
                "mask_size" => masks.size = bytemuck::pod_collect_to_vec(data),
                _ => masks.cluster = bytemuck::pod_collect_to_vec(data),
            }
        }
        Ok((
            Field {
                cluster_ids,
                cluster_features,
                dim,
                cluster_sizes,
                masks,
            },
            meta,
        ))
    }
}
