//! What can go wrong between a photo and its language features, each naming the file.

use std::path::PathBuf;

use lightsplat_core::scene::SceneError;

#[derive(Debug, thiserror::Error)]
pub enum PreprocessError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A photo that does not decode, or is not what the scene's cameras say.
    #[error("image {path}: {reason}")]
    Image { path: PathBuf, reason: String },
    /// A photo over the pixel budget (checked from its header, before decoding).
    #[error("image {path} is {width}x{height} = {pixels} pixels, over the budget of {budget} (--max-pixels)")]
    TooLarge {
        path: PathBuf,
        width: u64,
        height: u64,
        pixels: u64,
        budget: u64,
    },
    /// A model whose inputs or outputs are not what its role needs (names which).
    #[error("model {path}: {reason}")]
    Model { path: PathBuf, reason: String },
    /// ONNX Runtime missing, too old, or failing to load.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    /// A run of a model that failed.
    #[error("running {model}: {reason}")]
    Inference { model: String, reason: String },
    /// Arguments or intermediate data that do not fit together.
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("cancelled")]
    Cancelled,
}

impl PreprocessError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
