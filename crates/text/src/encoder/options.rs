//! How to open a text encoder: its session's threads, its cache, and which ONNX Runtime.

use std::path::PathBuf;

#[derive(Debug, Clone)]
pub struct TextEncoderOptions {
    /// ONNX Runtime intra-op threads for this encoder's session.
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin (ONNX Runtime's default). Spinning shaves a little
    /// latency but keeps cores busy after each query, which competes with rendering.
    pub intra_op_spinning: bool,
    /// Cached embeddings (keyed by cleaned text); 0 disables the cache.
    pub cache_capacity: usize,
    /// Explicit ONNX Runtime library; `None` uses
    /// [`find_runtime_library`](super::find_runtime_library).
    pub runtime_library: Option<PathBuf>,
    /// Feed zero-padded 77-token rows even when the model accepts any length.
    pub pad_to_context: bool,
}

impl Default for TextEncoderOptions {
    fn default() -> Self {
        Self {
            intra_threads: 2,
            intra_op_spinning: false,
            cache_capacity: 4096,
            runtime_library: None,
            pad_to_context: false,
        }
    }
}
