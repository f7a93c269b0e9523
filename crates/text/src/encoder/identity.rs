//! Naming and fingerprinting a text tower, so that features made in its space record which one
//! made them and a query from another tower can be told apart.

use std::path::Path;

use lightsplat_hash::{bytes_xxh3, file_xxh3};

use super::models::{ModelSource, BUNDLED_TEST_ENCODER_NAME};
use super::TextError;

/// Which text tower an encoder is, to record with features made in its space and to check
/// queries against: a name (from `encoder.json` beside the model, else the model's folder or
/// file name), the output dimension, and the xxh3-64 of the ONNX file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncoderIdentity {
    pub name: String,
    pub dim: usize,
    /// xxh3-64 of the model file, 16 hex digits.
    pub xxh3: String,
}

/// The identity of the model `source` (opened as `path`), with `dim` left 0 for the caller to
/// fill in once the model has said it. The bundled test encoder gets the name and hash its file
/// would get, so features made with either copy match queries from the other.
pub(super) fn identify(path: &Path, source: &ModelSource) -> Result<EncoderIdentity, TextError> {
    let (name, xxh3) = match source {
        ModelSource::File(file) => (
            model_name(file),
            file_xxh3(file).map_err(|e| TextError::ModelRead {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?,
        ),
        ModelSource::Bundled(bytes) => (BUNDLED_TEST_ENCODER_NAME.to_string(), bytes_xxh3(bytes)),
    };
    Ok(EncoderIdentity { name, dim: 0, xxh3 })
}

/// `encoder.json` beside a model: `{"name": "ViT-B-16/laion2b_s34b_b88k", ...}`.
fn sidecar_name(model: &Path) -> Option<String> {
    let text = std::fs::read_to_string(model.with_file_name("encoder.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("name")?.as_str().map(str::to_string)
}

pub(super) fn model_name(model: &Path) -> String {
    if let Some(n) = sidecar_name(model) {
        return n;
    }
    // models/<name>/model.onnx names the folder; a lone file names itself.
    let stem = model
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("model");
    match model
        .parent()
        .and_then(|p| p.file_name())
        .and_then(|n| n.to_str())
    {
        Some(dir) if stem == "model" => dir.to_string(),
        _ => stem.to_string(),
    }
}
