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
//! `scripts/fetch-onnxruntime.sh` put under [`runtime_cache_dir`]. The library is loaded once
//! per process; later encoders share it.

use std::collections::{BTreeMap, HashMap};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::Mutex;

use ort::session::Session;
use ort::value::{Tensor, TensorElementType, ValueType};

use crate::tokenizer::{clean_text, padded, ClipTokenizer, CONTEXT_LENGTH};

/// Minimum ONNX Runtime minor version (the crate's `api-N` feature).
pub const REQUIRED_ORT_MINOR: u32 = ort::MINOR_VERSION;

/// What the fetch script installs (`scripts/fetch-onnxruntime.sh`).
pub const PINNED_ORT_VERSION: &str = "1.32.0";

#[derive(Debug, thiserror::Error)]
pub enum TextError {
    #[error(
        "ONNX Runtime library not found ({searched}); run scripts/fetch-onnxruntime.sh \
         or set ORT_DYLIB_PATH to a libonnxruntime shared library (>= 1.{required})",
        required = REQUIRED_ORT_MINOR
    )]
    RuntimeMissing { searched: String },
    #[error(
        "could not load ONNX Runtime from {}: {reason}; run scripts/fetch-onnxruntime.sh \
         or set ORT_DYLIB_PATH to a working libonnxruntime",
        path.display()
    )]
    RuntimeLoad { path: PathBuf, reason: String },
    #[error(
        "ONNX Runtime at {} is version {found}, lightsplat needs >= 1.{required}; \
         run scripts/fetch-onnxruntime.sh (installs {pinned}) or point ORT_DYLIB_PATH at a newer one",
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

/// How the model's sequence axis is declared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceLength {
    /// Dynamic: fed the ids up to EOT.
    Variable,
    /// Fixed: fed ids truncated/zero-padded to this length.
    Fixed(usize),
}

#[derive(Debug, Clone)]
pub struct TextEncoderOptions {
    /// ONNX Runtime intra-op threads for this encoder's session.
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin (ONNX Runtime's default). Spinning shaves a little
    /// latency but keeps cores busy after each query, which competes with rendering.
    pub intra_op_spinning: bool,
    /// Cached embeddings (keyed by cleaned text); 0 disables the cache.
    pub cache_capacity: usize,
    /// Explicit ONNX Runtime library; `None` uses [`find_runtime_library`].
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

/// The bundled test encoder (`models/test-encoder/model.onnx` of the source tree): random
/// weights, no semantics; for tests, the demo and the synthetic benchmark.
pub const BUNDLED_TEST_ENCODER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/test-encoder/model.onnx"
);

/// The CLIP that LangSplat's features speak, under the name `scripts/fetch-clip.sh` installs it.
pub const DEFAULT_CLIP: &str = "ViT-B-16-laion2b_s34b_b88k";

/// `${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}`.
pub fn cache_root() -> PathBuf {
    match std::env::var_os("LIGHTSPLAT_CACHE") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => match std::env::var_os("HOME") {
            Some(h) if !h.is_empty() => PathBuf::from(h).join(".cache").join("lightsplat"),
            _ => PathBuf::from(".cache").join("lightsplat"),
        },
    }
}

/// Where `scripts/fetch-clip.sh` installs text towers: `<cache>/models/<name>/model.onnx`.
pub fn installed_models_dir() -> PathBuf {
    cache_root().join("models")
}

/// Which model a command uses when none is named, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DefaultModel {
    /// `LIGHTSPLAT_MODEL` names it.
    Environment,
    /// The real CLIP `scripts/fetch-clip.sh` installed.
    InstalledClip,
    /// The bundled test encoder: nothing better is installed.
    TestEncoder,
}

/// The default model and why: `LIGHTSPLAT_MODEL`, else the installed [`DEFAULT_CLIP`], else
/// the bundled test encoder.
pub fn default_model() -> (PathBuf, DefaultModel) {
    if let Some(p) = std::env::var_os("LIGHTSPLAT_MODEL").filter(|p| !p.is_empty()) {
        return (PathBuf::from(p), DefaultModel::Environment);
    }
    let installed = installed_models_dir().join(DEFAULT_CLIP).join("model.onnx");
    if installed.is_file() {
        return (installed, DefaultModel::InstalledClip);
    }
    (
        PathBuf::from(BUNDLED_TEST_ENCODER),
        DefaultModel::TestEncoder,
    )
}

/// The path of [`default_model`].
pub fn default_model_path() -> PathBuf {
    default_model().0
}

/// `<cache>/onnxruntime`, where the fetch script puts `<version>/libonnxruntime.so.<version>`.
pub fn runtime_cache_dir() -> PathBuf {
    cache_root().join("onnxruntime")
}

/// The ONNX Runtime library that would be loaded: `ORT_DYLIB_PATH` if set, else the newest
/// version directory under [`runtime_cache_dir`].
pub fn find_runtime_library() -> Result<PathBuf, TextError> {
    locate_runtime(std::env::var_os("ORT_DYLIB_PATH"), &runtime_cache_dir())
}

fn library_names(version: &str) -> Vec<String> {
    if cfg!(target_os = "macos") {
        vec![
            format!("libonnxruntime.{version}.dylib"),
            "libonnxruntime.dylib".into(),
        ]
    } else if cfg!(windows) {
        vec!["onnxruntime.dll".into()]
    } else {
        vec![
            format!("libonnxruntime.so.{version}"),
            "libonnxruntime.so".into(),
        ]
    }
}

fn parse_version(name: &str) -> Option<Vec<u64>> {
    let parts: Option<Vec<u64>> = name.split('.').map(|p| p.parse().ok()).collect();
    parts.filter(|p| !p.is_empty())
}

fn locate_runtime(env: Option<OsString>, cache_dir: &Path) -> Result<PathBuf, TextError> {
    if let Some(p) = env.filter(|p| !p.is_empty()) {
        let path = PathBuf::from(p);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(TextError::RuntimeMissing {
                searched: format!("ORT_DYLIB_PATH={} does not exist", path.display()),
            })
        };
    }
    let mut versions: Vec<(Vec<u64>, String)> = std::fs::read_dir(cache_dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_dir())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            parse_version(&name).map(|v| (v, name))
        })
        .collect();
    versions.sort();
    for (_, name) in versions.iter().rev() {
        for lib in library_names(name) {
            let candidate = cache_dir.join(name).join(lib);
            if candidate.is_file() {
                return Ok(candidate);
            }
        }
    }
    Err(TextError::RuntimeMissing {
        searched: format!(
            "ORT_DYLIB_PATH is not set and {} holds no version",
            cache_dir.display()
        ),
    })
}

/// The process-wide ONNX Runtime: `ort` allows one library and one environment per process.
struct Runtime {
    env: ort::environment::Environment,
    library: PathBuf,
}

static RUNTIME: Mutex<Option<Arc<Runtime>>> = Mutex::new(None);

fn load_error(e: ort::LoadDynamicError, path: &Path) -> TextError {
    match e {
        ort::LoadDynamicError::BadVersion { version_str, path } => TextError::RuntimeVersion {
            path,
            found: version_str,
            required: REQUIRED_ORT_MINOR,
        },
        other => TextError::RuntimeLoad {
            path: path.to_path_buf(),
            reason: other.to_string(),
        },
    }
}

fn runtime(explicit: Option<&Path>) -> Result<Arc<Runtime>, TextError> {
    let mut slot = RUNTIME.lock();
    if let Some(rt) = slot.as_ref() {
        if let Some(p) = explicit {
            if p != rt.library {
                tracing::warn!(
                    "ONNX Runtime already loaded from {}; ignoring {}",
                    rt.library.display(),
                    p.display()
                );
            }
        }
        return Ok(rt.clone());
    }
    let library = match explicit {
        Some(p) if p.is_file() => p.to_path_buf(),
        Some(p) => {
            return Err(TextError::RuntimeMissing {
                searched: format!("{} does not exist", p.display()),
            })
        }
        None => find_runtime_library()?,
    };
    let library = std::path::absolute(&library).unwrap_or(library);
    let env = ort::init_from(&library)
        .map_err(|e| load_error(e, &library))?
        .with_name("lightsplat")
        .with_telemetry(false)
        .build()?;
    tracing::debug!("ONNX Runtime loaded from {}", library.display());
    let rt = Arc::new(Runtime { env, library });
    *slot = Some(rt.clone());
    Ok(rt)
}

/// The ONNX Runtime library this process loaded, if any encoder was opened.
pub fn loaded_runtime_library() -> Option<PathBuf> {
    RUNTIME.lock().as_ref().map(|rt| rt.library.clone())
}

/// A bounded least-recently-used map from cleaned text to embedding.
struct LruCache {
    capacity: usize,
    tick: u64,
    map: HashMap<Arc<str>, (Arc<[f32]>, u64)>,
    order: BTreeMap<u64, Arc<str>>,
}

impl LruCache {
    fn new(capacity: usize) -> Self {
        Self {
            capacity,
            tick: 0,
            map: HashMap::new(),
            order: BTreeMap::new(),
        }
    }

    fn get(&mut self, key: &str) -> Option<Arc<[f32]>> {
        let (k, entry) = self.map.get_key_value(key)?;
        let k = k.clone();
        let old = entry.1;
        self.tick += 1;
        let tick = self.tick;
        self.order.remove(&old);
        self.order.insert(tick, k.clone());
        let entry = self.map.get_mut(&*k)?;
        entry.1 = tick;
        Some(entry.0.clone())
    }

    fn put(&mut self, key: &str, value: Arc<[f32]>) {
        if self.capacity == 0 {
            return;
        }
        self.tick += 1;
        let tick = self.tick;
        let key: Arc<str> = Arc::from(key);
        if let Some((_, old)) = self.map.insert(key.clone(), (value, tick)) {
            self.order.remove(&old);
        }
        self.order.insert(tick, key);
        while self.map.len() > self.capacity {
            let Some((_, oldest)) = self.order.pop_first() else {
                break;
            };
            self.map.remove(&*oldest);
        }
    }

    fn len(&self) -> usize {
        self.map.len()
    }

    fn clear(&mut self) {
        self.map.clear();
        self.order.clear();
    }
}

/// A CLIP text tower. Open once; `encode` takes `&self` and may be called from many threads
/// (`ort` sessions need `&mut` to run, so runs are serialised on a mutex; tokenizing and the
/// cache are outside it).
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

/// `encoder.json` beside a model: `{"name": "ViT-B-16/laion2b_s34b_b88k", ...}`.
fn sidecar_name(model: &Path) -> Option<String> {
    let text = std::fs::read_to_string(model.with_file_name("encoder.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v.get("name")?.as_str().map(str::to_string)
}

fn model_name(model: &Path) -> String {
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

fn file_xxh3(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path)?;
    let mut hasher = xxhash_rust::xxh3::Xxh3::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(format!("{:016x}", hasher.digest()))
}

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

fn describe_outlets(outlets: &[ort::value::Outlet]) -> String {
    if outlets.is_empty() {
        return "none".into();
    }
    outlets
        .iter()
        .map(|o| format!("{}: {}", o.name(), o.dtype()))
        .collect::<Vec<_>>()
        .join(", ")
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
                "text encoder {} (installed by scripts/fetch-clip.sh at {})",
                encoder.identity.name,
                path.display()
            ),
            DefaultModel::TestEncoder => tracing::info!(
                "text encoder: the bundled test encoder (random weights: it speaks only the \
                 synthetic scenes' space; for real scenes run scripts/fetch-clip.sh or pass --model)"
            ),
        }
        Ok(encoder)
    }

    /// Opens `model` with default options (2 intra-op threads, 4096 cached texts).
    pub fn open(model: impl AsRef<Path>) -> Result<Self, TextError> {
        Self::with_options(model, &TextEncoderOptions::default())
    }

    pub fn with_options(
        model: impl AsRef<Path>,
        options: &TextEncoderOptions,
    ) -> Result<Self, TextError> {
        let model_path = model.as_ref().to_path_buf();
        if !model_path.is_file() {
            return Err(TextError::ModelMissing { path: model_path });
        }
        let runtime = runtime(options.runtime_library.as_deref())?;
        let mut builder = Session::builder(&runtime.env)?
            .with_intra_threads(options.intra_threads.max(1))
            .map_err(ort::Error::from)?
            .with_intra_op_spinning(options.intra_op_spinning)
            .map_err(ort::Error::from)?;
        let session = builder.commit_from_file(&model_path)?;

        let inputs = session.inputs();
        let input = match inputs {
            [only] => only,
            _ => {
                return Err(TextError::UnexpectedInputs {
                    path: model_path,
                    found: describe_outlets(inputs),
                })
            }
        };
        let (batch_dim, seq_dim) = match input.dtype() {
            ValueType::Tensor {
                ty: TensorElementType::Int64,
                shape,
                ..
            } if shape.len() == 2 => (shape[0], shape[1]),
            _ => {
                return Err(TextError::UnexpectedInputs {
                    path: model_path,
                    found: describe_outlets(inputs),
                })
            }
        };
        if batch_dim > 1 {
            return Err(TextError::UnexpectedInputs {
                path: model_path,
                found: format!(
                    "{} (a fixed batch of {batch_dim}; use a dynamic or 1 batch axis)",
                    describe_outlets(inputs)
                ),
            });
        }
        let sequence = if seq_dim > 0 {
            SequenceLength::Fixed(seq_dim as usize)
        } else {
            SequenceLength::Variable
        };
        let outputs = session.outputs();
        let chosen = outputs.iter().find_map(|o| match o.dtype() {
            ValueType::Tensor {
                ty: TensorElementType::Float32,
                shape,
                ..
            } if shape.len() == 2 => Some((o.name().to_string(), shape[1])),
            _ => None,
        });
        let Some((output_name, meta_dim)) = chosen else {
            return Err(TextError::UnexpectedOutputs {
                path: model_path,
                found: describe_outlets(outputs),
            });
        };
        let input_name = input.name().to_string();
        let context = match sequence {
            SequenceLength::Fixed(l) => l.clamp(2, CONTEXT_LENGTH),
            SequenceLength::Variable => CONTEXT_LENGTH,
        };
        let identity = EncoderIdentity {
            name: model_name(&model_path),
            dim: 0,
            xxh3: file_xxh3(&model_path).map_err(|e| TextError::ModelRead {
                path: model_path.clone(),
                message: e.to_string(),
            })?,
        };
        let mut encoder = Self {
            identity,
            session: Mutex::new(session),
            input_name,
            output_name,
            dim: meta_dim.max(0) as usize,
            sequence,
            single_batch: batch_dim == 1,
            pad_to_context: options.pad_to_context,
            tokenizer: ClipTokenizer::with_context_length(context),
            cache: Mutex::new(LruCache::new(options.cache_capacity)),
            model_path,
            runtime,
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

    /// Embedding dimension (the model's output feature axis).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether the model takes any sequence length or a fixed one.
    pub fn sequence_length(&self) -> SequenceLength {
        self.sequence
    }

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
        &self.runtime.library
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

    /// Pads tokenized rows to what the model takes and runs them.
    fn run_rows(&self, rows: &[Vec<i64>]) -> Result<Vec<Vec<f32>>, TextError> {
        let len = match self.sequence {
            SequenceLength::Fixed(l) => l,
            SequenceLength::Variable if self.pad_to_context => CONTEXT_LENGTH,
            SequenceLength::Variable => rows.iter().map(Vec::len).max().unwrap_or(0),
        };
        if self.single_batch && rows.len() > 1 {
            let mut out = Vec::with_capacity(rows.len());
            for row in rows {
                out.extend(self.run_batch(padded(row, len), 1, len)?);
            }
            return Ok(out);
        }
        let mut data = Vec::with_capacity(rows.len() * len);
        for row in rows {
            data.extend(padded(row, len));
        }
        self.run_batch(data, rows.len(), len)
    }

    fn run_batch(
        &self,
        data: Vec<i64>,
        batch: usize,
        len: usize,
    ) -> Result<Vec<Vec<f32>>, TextError> {
        let input = Tensor::from_array(([batch, len], data))?;
        let flat = {
            let mut session = self.session.lock();
            let outputs = session.run(ort::inputs![self.input_name.as_str() => input])?;
            let (shape, values) = outputs[self.output_name.as_str()].try_extract_tensor::<f32>()?;
            let dim = if shape.len() == 2 && shape[0] == batch as i64 && shape[1] > 0 {
                shape[1] as usize
            } else {
                return Err(TextError::UnexpectedOutputs {
                    path: self.model_path.clone(),
                    found: format!(
                        "{} of shape {shape} for a batch of {batch}",
                        self.output_name
                    ),
                });
            };
            if self.dim != 0 && dim != self.dim {
                return Err(TextError::UnexpectedOutputs {
                    path: self.model_path.clone(),
                    found: format!(
                        "{} of shape {shape}, metadata says dim {}",
                        self.output_name, self.dim
                    ),
                });
            }
            (values.to_vec(), dim)
        };
        let (values, dim) = flat;
        Ok(values
            .chunks_exact(dim)
            .map(|row| {
                let norm = row
                    .iter()
                    .map(|&x| f64::from(x) * f64::from(x))
                    .sum::<f64>()
                    .sqrt();
                let inv = if norm > 0.0 { (1.0 / norm) as f32 } else { 0.0 };
                row.iter().map(|&x| x * inv).collect()
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEST_MODEL_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/test-encoder");

    /// `Some(())` when ONNX Runtime is available; otherwise prints SKIP (or panics under
    /// REQUIRE_ORT=1).
    fn ort_available(test: &str) -> bool {
        match find_runtime_library() {
            Ok(_) => true,
            Err(e) => lightsplat_testkit::skip_or_fail::<()>("REQUIRE_ORT", test, e).is_some(),
        }
    }

    struct Case {
        text: String,
        ids: Vec<i64>,
        embedding: Vec<f32>,
    }

    struct Reference {
        dim: usize,
        seq: Option<usize>,
        cases: Vec<Case>,
    }

    fn reference(model_file: &str) -> Reference {
        let data = std::fs::read_to_string(format!("{TEST_MODEL_DIR}/reference.json"))
            .expect("models/test-encoder/reference.json (run models/make_test_encoder.py)");
        let json: serde_json::Value = serde_json::from_str(&data).unwrap();
        let m = &json["models"][model_file];
        let cases = m["cases"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| Case {
                text: c["text"].as_str().unwrap().to_string(),
                ids: c["ids"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_i64().unwrap())
                    .collect(),
                embedding: c["embedding"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as f32)
                    .collect(),
            })
            .collect();
        Reference {
            dim: m["dim"].as_u64().unwrap() as usize,
            seq: m["seq"].as_u64().map(|s| s as usize),
            cases,
        }
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn encoder_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<TextEncoder>();
    }

    #[test]
    fn variable_length_model_matches_numpy_reference() {
        if !ort_available("variable_length_model_matches_numpy_reference") {
            return;
        }
        let r = reference("model.onnx");
        let enc = TextEncoder::open(format!("{TEST_MODEL_DIR}/model.onnx")).unwrap();
        assert_eq!(enc.sequence_length(), SequenceLength::Variable);
        assert_eq!(r.seq, None);
        assert_eq!(enc.dim(), r.dim);
        assert_eq!(enc.dim(), 512);
        let mut worst = (0.0f32, 0.0f32);
        for case in &r.cases {
            assert_eq!(enc.tokenize(&case.text), case.ids, "{:?}", case.text);
            let var = enc.encode(&case.text).unwrap();
            let pad = enc.encode_ids(&padded(&case.ids, CONTEXT_LENGTH)).unwrap();
            let dv = max_abs_diff(&var, &case.embedding);
            let dp = max_abs_diff(&pad, &case.embedding);
            assert!(
                dv <= 1e-5,
                "{:?}: variable-length feed differs by {dv}",
                case.text
            );
            assert!(
                dp <= 1e-5,
                "{:?}: padded-77 feed differs by {dp}",
                case.text
            );
            worst = (worst.0.max(dv), worst.1.max(dp));
        }
        println!(
            "{} cases; max |ort - numpy|: variable {:.2e}, padded-77 {:.2e}",
            r.cases.len(),
            worst.0,
            worst.1
        );
        // pad_to_context feeds 77 tokens and must agree as well.
        let opts = TextEncoderOptions {
            pad_to_context: true,
            ..Default::default()
        };
        let enc77 =
            TextEncoder::with_options(format!("{TEST_MODEL_DIR}/model.onnx"), &opts).unwrap();
        for case in &r.cases {
            let e = enc77.encode(&case.text).unwrap();
            assert!(max_abs_diff(&e, &case.embedding) <= 1e-5);
        }
    }

    #[test]
    fn fixed_length_model_is_fed_padded_ids() {
        if !ort_available("fixed_length_model_is_fed_padded_ids") {
            return;
        }
        let r = reference("model-fixed77.onnx");
        let enc = TextEncoder::open(format!("{TEST_MODEL_DIR}/model-fixed77.onnx")).unwrap();
        assert_eq!(enc.sequence_length(), SequenceLength::Fixed(77));
        assert_eq!(r.seq, Some(77));
        assert_eq!(enc.dim(), r.dim);
        for case in &r.cases {
            let e = enc.encode(&case.text).unwrap();
            let d = max_abs_diff(&e, &case.embedding);
            assert!(d <= 1e-5, "{:?}: differs by {d}", case.text);
        }
        // A fixed-77 model refuses an unpadded row.
        assert!(enc.encode_ids(&r.cases[0].ids).is_err());
        // Its dimension is not the scene's 512.
        match enc.check_dim(512) {
            Err(TextError::Dimension { model, scene }) => {
                assert_eq!((model, scene), (r.dim, 512));
                let msg = enc.check_dim(512).unwrap_err().to_string();
                assert!(
                    msg.contains(&r.dim.to_string()) && msg.contains("512"),
                    "{msg}"
                );
            }
            other => panic!("expected a Dimension error, got {other:?}"),
        }
        assert!(enc.check_dim(r.dim).is_ok());
    }

    #[test]
    fn batch_and_cache_agree_with_single_queries() {
        if !ort_available("batch_and_cache_agree_with_single_queries") {
            return;
        }
        let r = reference("model.onnx");
        let opts = TextEncoderOptions {
            cache_capacity: 3,
            ..Default::default()
        };
        let enc = TextEncoder::with_options(format!("{TEST_MODEL_DIR}/model.onnx"), &opts).unwrap();
        let texts: Vec<&str> = r.cases.iter().map(|c| c.text.as_str()).collect();
        let batch = enc.encode_batch(&texts).unwrap();
        for (case, e) in r.cases.iter().zip(&batch) {
            assert!(max_abs_diff(e, &case.embedding) <= 1e-5, "{:?}", case.text);
        }
        assert_eq!(enc.cache_len(), 3.min(texts.len()));
        enc.clear_cache();
        let a = enc.encode("a photo of a cat").unwrap();
        assert_eq!(enc.cache_len(), 1);
        // Same cleaned text, same entry.
        let b = enc.encode("  A  Photo of a CAT ").unwrap();
        assert_eq!(enc.cache_len(), 1);
        assert_eq!(a, b);
        assert_eq!(a, enc.encode_uncached("a photo of a cat").unwrap());
        let norm: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
        // Eviction keeps the most recent entries.
        enc.encode("one").unwrap();
        enc.encode("two").unwrap();
        enc.encode("a photo of a cat").unwrap();
        enc.encode("three").unwrap();
        assert_eq!(enc.cache_len(), 3);
        let cache = enc.cache.lock();
        assert!(cache.map.contains_key("a photo of a cat"));
        assert!(!cache.map.contains_key("one"));
    }

    #[test]
    fn concurrent_encodes_match_sequential() {
        if !ort_available("concurrent_encodes_match_sequential") {
            return;
        }
        let enc = Arc::new(TextEncoder::open(format!("{TEST_MODEL_DIR}/model.onnx")).unwrap());
        let texts: Vec<String> = (0..32)
            .map(|i| format!("object number {i} on the table"))
            .collect();
        let sequential: Vec<Vec<f32>> = texts
            .iter()
            .map(|t| enc.encode_uncached(t).unwrap())
            .collect();
        let handles: Vec<_> = (0..8)
            .map(|w| {
                let enc = enc.clone();
                let texts = texts.clone();
                std::thread::spawn(move || {
                    (0..texts.len())
                        .filter(|i| i % 8 == w)
                        .map(|i| (i, enc.encode(&texts[i]).unwrap()))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            for (i, e) in h.join().unwrap() {
                assert_eq!(e, sequential[i], "{}", texts[i]);
            }
        }
        assert_eq!(enc.cache_len(), texts.len());
    }

    #[test]
    fn rejects_models_with_unexpected_inputs_or_outputs() {
        if !ort_available("rejects_models_with_unexpected_inputs_or_outputs") {
            return;
        }
        let bad = format!("{TEST_MODEL_DIR}/bad");
        match TextEncoder::open(format!("{bad}/float-input.onnx")) {
            Err(e @ TextError::UnexpectedInputs { .. }) => {
                assert!(e.to_string().contains("int64"), "{e}")
            }
            other => panic!("float input: {other:?}"),
        }
        match TextEncoder::open(format!("{bad}/two-inputs.onnx")) {
            Err(TextError::UnexpectedInputs { found, .. }) => {
                assert!(found.contains("attention_mask"), "{found}")
            }
            other => panic!("two inputs: {other:?}"),
        }
        match TextEncoder::open(format!("{bad}/rank3-output.onnx")) {
            Err(e @ TextError::UnexpectedOutputs { .. }) => {
                assert!(e.to_string().contains("rank 2"), "{e}")
            }
            other => panic!("rank-3 output: {other:?}"),
        }
    }

    #[test]
    fn missing_model_is_reported_before_loading_the_runtime() {
        let path = format!("{TEST_MODEL_DIR}/does-not-exist.onnx");
        match TextEncoder::open(&path) {
            Err(e @ TextError::ModelMissing { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("does-not-exist.onnx") && msg.contains("LIGHTSPLAT_MODEL"),
                    "{msg}"
                );
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn runtime_discovery_order() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path().join("onnxruntime");
        // Nothing there: a clear error that names the fix.
        let err = locate_runtime(None, &cache).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, TextError::RuntimeMissing { .. }));
        assert!(
            msg.contains("scripts/fetch-onnxruntime.sh") && msg.contains("ORT_DYLIB_PATH"),
            "{msg}"
        );
        // Newest version directory wins (numeric, not lexicographic, order).
        for v in ["1.9.0", "1.32.0", "1.24.4"] {
            std::fs::create_dir_all(cache.join(v)).unwrap();
            std::fs::write(cache.join(v).join(&library_names(v)[0]), b"").unwrap();
        }
        std::fs::create_dir_all(cache.join("not-a-version")).unwrap();
        let found = locate_runtime(None, &cache).unwrap();
        assert_eq!(
            found,
            cache.join("1.32.0").join(&library_names("1.32.0")[0])
        );
        // ORT_DYLIB_PATH overrides, and a wrong one is an error rather than a silent fallback.
        let custom = dir.path().join("custom.so");
        std::fs::write(&custom, b"").unwrap();
        assert_eq!(
            locate_runtime(Some(custom.clone().into()), &cache).unwrap(),
            custom
        );
        let missing = dir.path().join("missing.so");
        let err = locate_runtime(Some(missing.into()), &cache).unwrap_err();
        assert!(err.to_string().contains("missing.so"), "{err}");
        // Empty ORT_DYLIB_PATH counts as unset.
        assert!(locate_runtime(Some(OsString::new()), &cache).is_ok());
    }

    #[test]
    fn version_and_load_errors_say_what_to_do() {
        let e = load_error(
            ort::LoadDynamicError::BadVersion {
                version_str: "1.16.3".into(),
                path: "/opt/ort/libonnxruntime.so".into(),
            },
            Path::new("/opt/ort/libonnxruntime.so"),
        );
        let msg = e.to_string();
        assert!(matches!(e, TextError::RuntimeVersion { .. }));
        assert!(
            msg.contains("1.16.3") && msg.contains(&format!(">= 1.{REQUIRED_ORT_MINOR}")),
            "{msg}"
        );
        assert!(msg.contains("fetch-onnxruntime.sh"), "{msg}");
        let e = load_error(
            ort::LoadDynamicError::MissingApi {
                path: "/tmp/x.so".into(),
            },
            Path::new("/tmp/x.so"),
        );
        assert!(matches!(e, TextError::RuntimeLoad { .. }));
        assert!(e.to_string().contains("/tmp/x.so"));
    }

    /// Loading a file that is not ONNX Runtime fails with RuntimeLoad. The library is loaded
    /// once per process, so this runs the check in a child process of this test binary.
    #[test]
    fn bad_runtime_library_is_reported() {
        if std::env::var_os("LIGHTSPLAT_TEXT_CHILD").is_some() {
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let fake = dir.path().join("libonnxruntime.so.1.99.0");
        std::fs::write(&fake, b"not a shared library").unwrap();
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "encoder::tests::child_open_with_bad_runtime",
                "--ignored",
                "--nocapture",
            ])
            .env("LIGHTSPLAT_TEXT_CHILD", "1")
            .env("ORT_DYLIB_PATH", &fake)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "child failed:\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("CHILD-OK"), "{stdout}");
    }

    #[test]
    #[ignore = "run by bad_runtime_library_is_reported in a child process"]
    fn child_open_with_bad_runtime() {
        if std::env::var_os("LIGHTSPLAT_TEXT_CHILD").is_none() {
            return;
        }
        match TextEncoder::open(format!("{TEST_MODEL_DIR}/model.onnx")) {
            Err(e @ TextError::RuntimeLoad { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains("libonnxruntime.so.1.99.0"), "{msg}");
                assert!(msg.contains("ORT_DYLIB_PATH"), "{msg}");
                println!("CHILD-OK {msg}");
            }
            other => panic!("expected RuntimeLoad, got {other:?}"),
        }
    }
}
