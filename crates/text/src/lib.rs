//! # lightsplat-text
//!
//! Text queries for LightSplat: CLIP tokenization (OpenCLIP-exact, 77 tokens, SOT/EOT) and ONNX
//! text towers run through ONNX Runtime (`ort`, loaded dynamically, so nothing links at build
//! time), with an embedding cache for repeated queries. Knows nothing of scenes or fields: a
//! query is text in, an L2-normalised vector out.
//!
//! ```no_run
//! use lightsplat_text::TextEncoder;
//! let encoder = TextEncoder::open_default()?; // LIGHTSPLAT_MODEL or the bundled test encoder
//! encoder.check_dim(512)?;                     // the scene's feature dimension
//! let query: Vec<f32> = encoder.encode("a red mug")?; // L2-normalised, [dim]
//! # Ok::<(), lightsplat_text::TextError>(())
//! ```
//!
//! See `models/README.md` for which CLIP to use with which features and how to export one.

pub mod encoder;
mod html_entities;
#[cfg(feature = "query")]
mod query;
pub mod tokenizer;

pub use encoder::{
    cache_root, default_model, default_model_path, find_runtime_library, installed_models_dir,
    loaded_runtime_library, runtime_cache_dir, DefaultModel, EncoderIdentity, SequenceLength,
    TextEncoder, TextEncoderOptions, TextError, BUNDLED_TEST_ENCODER, DEFAULT_CLIP,
    PINNED_ORT_VERSION, REQUIRED_ORT_MINOR,
};
pub use tokenizer::{
    clean_text, fix_text, html_unescape, padded, ClipTokenizer, CONTEXT_LENGTH, EOT, SOT,
    VOCAB_SIZE,
};

/// For tests (ours and downstream, with the `test-support` feature): the bundled test encoder,
/// or `None` with a SKIP line when ONNX Runtime is missing — unless `REQUIRE_ORT` is set
/// (`lightsplat_testkit::required`), where a missing runtime fails the test.
#[cfg(feature = "test-support")]
#[doc(hidden)]
pub fn test_encoder_or_skip(test: &str) -> Option<TextEncoder> {
    if let Err(e) = find_runtime_library() {
        return lightsplat_testkit::skip_or_fail("REQUIRE_ORT", test, e);
    }
    let model = std::path::Path::new(BUNDLED_TEST_ENCODER);
    match TextEncoder::open(model) {
        Ok(e) => Some(e),
        Err(e) => panic!(
            "the bundled test encoder {} does not open: {e}",
            model.display()
        ),
    }
}
