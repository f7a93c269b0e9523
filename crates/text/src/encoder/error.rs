//! Everything that can go wrong opening or running a text encoder. Each message names the fix
//! (the script to run, the variable to set), because these reach users of the CLI and the
//! server's logs unchanged.

use std::path::PathBuf;

// The two versions live here, not in runtime.rs, because the messages below say them and
// runtime.rs already depends on this file.

/// Minimum ONNX Runtime minor version (the crate's `api-N` feature).
pub const REQUIRED_ORT_MINOR: u32 = ort::MINOR_VERSION;

/// What the fetch script installs (`scripts/setup/fetch-onnxruntime.sh`).
pub const PINNED_ORT_VERSION: &str = "1.32.0";

#[derive(Debug, thiserror::Error)]
pub enum TextError {
    #[error(
        "ONNX Runtime library not found ({searched}); run scripts/setup/fetch-onnxruntime.sh \
         or set ORT_DYLIB_PATH to a libonnxruntime shared library (>= 1.{required})",
        required = REQUIRED_ORT_MINOR
    )]
    RuntimeMissing { searched: String },
    #[error(
        "could not load ONNX Runtime from {}: {reason}; run scripts/setup/fetch-onnxruntime.sh \
         or set ORT_DYLIB_PATH to a working libonnxruntime",
        path.display()
    )]
    RuntimeLoad { path: PathBuf, reason: String },
    #[error(
        "ONNX Runtime at {} is version {found}, lightsplat needs >= 1.{required}; \
         run scripts/setup/fetch-onnxruntime.sh (installs {pinned}) or point ORT_DYLIB_PATH at a newer one",
        path.display(),
        pinned = PINNED_ORT_VERSION
    )]
    RuntimeVersion {
        path: PathBuf,
        found: String,
        required: u32,
    },
    #[error(
        "text encoder model not found: {} (export one with models/export_openclip.py, \
         or set LIGHTSPLAT_MODEL; see models/README.md)",
        path.display()
    )]
    ModelMissing { path: PathBuf },
    #[error("text encoder {}: {message}", path.display())]
    ModelRead { path: PathBuf, message: String },
    #[error(
        "text encoder {}: expected exactly one int64 input of rank 2 (token ids [batch, seq]), \
         found {found}",
        path.display()
    )]
    UnexpectedInputs { path: PathBuf, found: String },
    #[error(
        "text encoder {}: expected a float32 output of rank 2 ([batch, dim]), found {found}",
        path.display()
    )]
    UnexpectedOutputs { path: PathBuf, found: String },
    #[error(
        "text embedding dimension {model} does not match the scene's feature dimension {scene}; \
         use the text encoder of the CLIP model the scene's features came from"
    )]
    Dimension { model: usize, scene: usize },
    #[error("ONNX Runtime: {0}")]
    Ort(#[from] ort::Error),
}
