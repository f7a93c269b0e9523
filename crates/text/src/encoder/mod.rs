//! CLIP text tower in ONNX Runtime: text → L2-normalised embedding, comparable to a scene's
//! cluster features.
//!
//! Any ONNX model with one int64 input `[batch, seq]` (token ids) and a float32 `[batch, dim]`
//! output works; names and `dim` come from the model's metadata. A model whose `seq` axis is
//! dynamic is fed only the tokens up to EOT (CLIP's attention is causal and it pools at EOT,
//! so this is exact and several times faster for short queries); a fixed-length model gets the
//! zero-padded 77 tokens.
//!
//! ONNX Runtime is loaded at run time (`ort` with `load-dynamic`) from, in order:
//! [`TextEncoderOptions::runtime_library`], `ORT_DYLIB_PATH`, or the newest version that
//! `scripts/setup/fetch-onnxruntime.sh` put under [`runtime_cache_dir`]. The library is loaded once
//! per process; later encoders share it.
//!
//! The parts, each in its own file: `runtime` finds and loads ONNX Runtime, `models` picks the
//! default model (and holds the bundled test encoder's compiled-in bytes), `session` builds a
//! session and reads the model's signature, `identity` names and hashes the model, `inference`
//! runs token rows and normalises the output, `cache` keeps recent embeddings, `options` says
//! how to open one, `error` what went wrong. This file is the encoder itself: opening one and the public ways to encode.

mod cache;
mod error;
mod identity;
mod inference;
mod models;
mod options;
mod runtime;
mod session;
#[cfg(test)]
mod tests;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::Mutex;

use ort::session::Session;

use crate::tokenizer::{clean_text, ClipTokenizer, CONTEXT_LENGTH};
use cache::LruCache;
use models::ModelSource;
use runtime::Runtime;

pub use error::{TextError, PINNED_ORT_VERSION, REQUIRED_ORT_MINOR};
pub use identity::EncoderIdentity;
pub use models::{
    cache_root, default_model, default_model_path, installed_models_dir, DefaultModel,
    BUNDLED_TEST_ENCODER, DEFAULT_CLIP,
};
pub use options::TextEncoderOptions;
pub use runtime::{find_runtime_library, loaded_runtime_library, runtime_cache_dir};
pub use session::SequenceLength;

/// A CLIP text tower. Open once; `encode` takes `&self` and may be called from many threads
/// (`ort` sessions need `&mut` to run, so runs are serialised on a mutex; tokenizing and the
/// cache are outside it).
pub struct TextEncoder {
    identity: EncoderIdentity,
    session: Mutex<Session>,
    input_name: String,
    output_name: String,
    dim: usize,
    sequence: SequenceLength,
    single_batch: bool,
    pad_to_context: bool,
    tokenizer: ClipTokenizer,
    cache: Mutex<LruCache>,
    model_path: PathBuf,
    runtime: Arc<Runtime>,
    /// Answer scenes whose features do not record this encoder although it is the test
    /// encoder ([`TextEncoder::is_test_encoder`]); see [`TextEncoder::allow_any_scene`].
    allow_any_scene: bool,
}

impl std::fmt::Debug for TextEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TextEncoder")
            .field("model", &self.model_path)
            .field("input", &self.input_name)
            .field("output", &self.output_name)
            .field("dim", &self.dim)
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

impl TextEncoder {
    /// [`default_model`] with default options; says in the log which one and why.
    pub fn open_default() -> Result<Self, TextError> {
        let (path, why) = default_model();
        let encoder = Self::open(&path)?;
        match why {
            DefaultModel::Environment => {
                tracing::info!("text encoder {} (LIGHTSPLAT_MODEL)", encoder.identity.name)
            }
            DefaultModel::InstalledClip => tracing::info!(
                "text encoder {} (installed by scripts/setup/fetch-clip.sh at {})",
                encoder.identity.name,
                path.display()
            ),
            DefaultModel::TestEncoder => tracing::info!(
                "text encoder: the bundled test encoder (random weights: it speaks only the \
                 synthetic scenes' space; for real scenes run scripts/setup/fetch-clip.sh or pass --encoder)"
            ),
        }
        Ok(encoder)
    }

    /// Opens `model` with default options (2 intra-op threads, 4096 cached texts).
    /// [`BUNDLED_TEST_ENCODER`] opens the copy compiled into the binary.
    pub fn open(model: impl AsRef<Path>) -> Result<Self, TextError> {
        Self::with_options(model, &TextEncoderOptions::default())
    }

    pub fn with_options(
        model: impl AsRef<Path>,
        options: &TextEncoderOptions,
    ) -> Result<Self, TextError> {
        let model_path = model.as_ref().to_path_buf();
        let source = ModelSource::locate(&model_path)?;
        let runtime = runtime::runtime(options.runtime_library.as_deref())?;
        let session = session::build_session(&runtime, options, &source)?;
        let signature = session::read_signature(&session, &model_path)?;
        let context = match signature.sequence {
            SequenceLength::Fixed(l) => l.clamp(2, CONTEXT_LENGTH),
            SequenceLength::Variable => CONTEXT_LENGTH,
        };
        let identity = identity::identify(&model_path, &source)?;
        let mut encoder = Self {
            identity,
            session: Mutex::new(session),
            input_name: signature.input_name,
            output_name: signature.output_name,
            dim: signature.dim,
            sequence: signature.sequence,
            single_batch: signature.single_batch,
            pad_to_context: options.pad_to_context,
            tokenizer: ClipTokenizer::with_context_length(context),
            cache: Mutex::new(LruCache::new(options.cache_capacity)),
            model_path,
            runtime,
            allow_any_scene: false,
        };
        if encoder.dim == 0 {
            // The output's feature axis is symbolic: learn it from one run.
            let ids = encoder.tokenizer.tokenize("");
            let probe = encoder.run_rows(&[ids])?;
            encoder.dim = probe[0].len();
        }
        encoder.identity.dim = encoder.dim;
        Ok(encoder)
    }

    /// Which tower this is (name, dimension, content hash).
    pub fn identity(&self) -> &EncoderIdentity {
        &self.identity
    }

    /// Whether this is the random-weight test encoder (the bundled copy or its file: the same
    /// bytes), which speaks only the synthetic scenes' space.
    pub fn is_test_encoder(&self) -> bool {
        self.identity.xxh3 == models::bundled_test_encoder_xxh3()
    }

    /// Lets the test encoder answer scenes whose features do not record it (the user's
    /// `--allow-test-encoder`): otherwise the query pipeline refuses such a text, because every
    /// answer would be noise. Does nothing for any other encoder.
    pub fn allow_any_scene(&mut self, allow: bool) {
        self.allow_any_scene = allow;
    }

    /// Whether the query pipeline should refuse this encoder's texts on a scene that does not
    /// record it: the test encoder, unless allowed.
    pub fn only_its_own_scenes(&self) -> bool {
        self.is_test_encoder() && !self.allow_any_scene
    }

    /// Embedding dimension (the model's output feature axis).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether the model takes any sequence length or a fixed one.
    pub fn sequence_length(&self) -> SequenceLength {
        self.sequence
    }

    /// The path the model was opened as ([`BUNDLED_TEST_ENCODER`] for the compiled-in copy,
    /// which need not exist on disk).
    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    /// Name of the model's token-id input.
    pub fn input_name(&self) -> &str {
        &self.input_name
    }

    /// Name of the model output used as the embedding.
    pub fn output_name(&self) -> &str {
        &self.output_name
    }

    /// The ONNX Runtime library in use.
    pub fn runtime_library(&self) -> &Path {
        self.runtime.library()
    }

    pub fn tokenizer(&self) -> &ClipTokenizer {
        &self.tokenizer
    }

    /// `Err(TextError::Dimension)` unless the scene's features have this encoder's dimension.
    pub fn check_dim(&self, scene_dim: usize) -> Result<(), TextError> {
        if scene_dim == self.dim {
            Ok(())
        } else {
            Err(TextError::Dimension {
                model: self.dim,
                scene: scene_dim,
            })
        }
    }

    /// The token ids this encoder feeds for `text` (before padding).
    pub fn tokenize(&self, text: &str) -> Vec<i64> {
        self.tokenizer.tokenize(text)
    }

    /// L2-normalised embedding of `text`. Repeats (after OpenCLIP's cleaning, so `"A  Cat"`
    /// and `"a cat"` are one entry) come from the cache.
    pub fn encode(&self, text: &str) -> Result<Vec<f32>, TextError> {
        let key = clean_text(text);
        if let Some(hit) = self.cache.lock().get(&key) {
            return Ok(hit.to_vec());
        }
        let ids = self.tokenizer.tokenize_cleaned(&key);
        let emb = self
            .run_rows(&[ids])?
            .pop()
            .expect("one row in, one row out");
        self.cache.lock().put(&key, Arc::from(emb.as_slice()));
        Ok(emb)
    }

    /// Like [`encode`](Self::encode) but never reads or fills the cache.
    pub fn encode_uncached(&self, text: &str) -> Result<Vec<f32>, TextError> {
        let ids = self.tokenizer.tokenize(text);
        Ok(self.run_rows(&[ids])?.pop().expect("one row"))
    }

    /// Embeddings of several texts; cache misses run as one batch (rows zero-padded to the
    /// longest, which causal attention and EOT pooling make exact).
    pub fn encode_batch<S: AsRef<str>>(&self, texts: &[S]) -> Result<Vec<Vec<f32>>, TextError> {
        let keys: Vec<String> = texts.iter().map(|t| clean_text(t.as_ref())).collect();
        let mut out: Vec<Option<Vec<f32>>> = vec![None; keys.len()];
        let mut missing: Vec<&str> = Vec::new();
        {
            let mut cache = self.cache.lock();
            for (slot, key) in out.iter_mut().zip(&keys) {
                match cache.get(key) {
                    Some(hit) => *slot = Some(hit.to_vec()),
                    None if !missing.contains(&key.as_str()) => missing.push(key),
                    None => {}
                }
            }
        }
        let mut computed: HashMap<&str, Vec<f32>> = HashMap::new();
        for chunk in missing.chunks(64) {
            let rows: Vec<Vec<i64>> = chunk
                .iter()
                .map(|k| self.tokenizer.tokenize_cleaned(k))
                .collect();
            let embs = self.run_rows(&rows)?;
            let mut cache = self.cache.lock();
            for (key, emb) in chunk.iter().zip(embs) {
                cache.put(key, Arc::from(emb.as_slice()));
                computed.insert(*key, emb);
            }
        }
        Ok(out
            .into_iter()
            .zip(&keys)
            .map(|(slot, key)| slot.unwrap_or_else(|| computed[key.as_str()].clone()))
            .collect())
    }

    /// Runs exactly these ids as one `[1, ids.len()]` row (no cleaning, padding or cache) and
    /// returns the L2-normalised output. A fixed-length model rejects other lengths.
    pub fn encode_ids(&self, ids: &[i64]) -> Result<Vec<f32>, TextError> {
        let mut out = self.run_batch(ids.to_vec(), 1, ids.len())?;
        Ok(out.pop().expect("one row"))
    }

    /// Number of cached embeddings.
    pub fn cache_len(&self) -> usize {
        self.cache.lock().len()
    }

    pub fn clear_cache(&self) {
        self.cache.lock().clear();
    }
}
