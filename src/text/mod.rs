//! Text queries: CLIP tokenization (OpenCLIP-compatible) and ONNX text towers.
//!
//! ```no_run
//! use lightsplat::text::TextEncoder;
//! let encoder = TextEncoder::open_default()?; // LIGHTSPLAT_MODEL or the bundled test encoder
//! encoder.check_dim(512)?;                     // the scene's feature dimension
//! let query: Vec<f32> = encoder.encode("a red mug")?; // L2-normalised, [dim]
//! # Ok::<(), lightsplat::text::TextError>(())
//! ```
//!
//! See `models/README.md` for which CLIP to use with which features and how to export one.

pub mod encoder;
mod html_entities;
pub mod tokenizer;

pub use encoder::{
    default_model_path, find_runtime_library, loaded_runtime_library, runtime_cache_dir,
    SequenceLength, TextEncoder, TextEncoderOptions, TextError, PINNED_ORT_VERSION,
    REQUIRED_ORT_MINOR,
};
pub use tokenizer::{
    clean_text, fix_text, html_unescape, padded, ClipTokenizer, CONTEXT_LENGTH, EOT, SOT,
    VOCAB_SIZE,
};
