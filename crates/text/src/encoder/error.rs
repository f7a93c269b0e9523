//! Everything that can go wrong opening or running a text encoder. Each message names the fix
//! (the script to run, the variable to set), because these reach users of the CLI and the
//! server's logs unchanged.

use std::path::PathBuf;

// The two versions live in lightsplat-onnx, the workspace's one ONNX Runtime loader.
pub use lightsplat_onnx::{PINNED_ORT_VERSION, REQUIRED_ORT_MINOR};

#[derive(Debug, thiserror::Error)]
pub enum TextError {
    #[error("{}", lightsplat_onnx::messages::missing(searched))]
    RuntimeMissing { searched: String },
    #[error("{}", lightsplat_onnx::messages::load(path, reason))]
    RuntimeLoad { path: PathBuf, reason: String },
    #[error("{}", lightsplat_onnx::messages::version(path, found, *required))]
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

/// The loader's errors as the variants (and messages) this crate has always had.
impl From<lightsplat_onnx::OnnxError> for TextError {
    fn from(e: lightsplat_onnx::OnnxError) -> Self {
        use lightsplat_onnx::OnnxError as O;
        match e {
            O::RuntimeMissing { searched } => Self::RuntimeMissing { searched },
            O::RuntimeLoad { path, reason } => Self::RuntimeLoad { path, reason },
            O::RuntimeVersion {
                path,
                found,
                required,
            } => Self::RuntimeVersion {
                path,
                found,
                required,
            },
            O::Ort(e) => Self::Ort(e),
        }
    }
}
