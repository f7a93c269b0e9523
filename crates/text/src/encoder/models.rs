//! Which text tower a command uses when none is named: `LIGHTSPLAT_MODEL`, else the CLIP that
//! `scripts/setup/fetch-clip.sh` installed under the cache, else the bundled test encoder, whose
//! bytes are compiled into the binary so that a copied or installed `lightsplat` still has a
//! default model after its source tree is gone. Also where an opened model's bytes come from:
//! its file, or that compiled-in copy.

use std::path::{Path, PathBuf};

use super::TextError;

/// The bundled test encoder (`models/test-encoder/model.onnx` of the source tree): random
/// weights, no semantics; for tests, the demo and the synthetic benchmark.
///
/// This names the model rather than locates it: [`TextEncoder::open`](super::TextEncoder::open)
/// given exactly this path loads the copy compiled into the binary, whether or not the file
/// is still there. It stays the source-tree path so that what is printed and logged for the
/// default model, and the name derived from it (`test-encoder`), are what they always were.
pub const BUNDLED_TEST_ENCODER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/test-encoder/model.onnx"
);

/// The bytes of [`BUNDLED_TEST_ENCODER`], compiled in (6.5 MB). It is a self-contained ONNX
/// file (no external data), so ONNX Runtime can build a session from memory alone.
static BUNDLED_TEST_ENCODER_ONNX: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/test-encoder/model.onnx"
));

/// The name [`EncoderIdentity`](super::EncoderIdentity) gives the bundled test encoder: what a
/// model file at [`BUNDLED_TEST_ENCODER`] is named after (its folder; the folder holds no
/// `encoder.json`, and the compiled-in copy must not look for one in the source tree).
pub(super) const BUNDLED_TEST_ENCODER_NAME: &str = "test-encoder";

/// The xxh3 of the bundled test encoder's bytes, as [`EncoderIdentity`](super::EncoderIdentity)
/// writes it (computed once).
pub(super) fn bundled_test_encoder_xxh3() -> &'static str {
    static HASH: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    HASH.get_or_init(|| lightsplat_hash::bytes_xxh3(BUNDLED_TEST_ENCODER_ONNX))
}

/// The compiled-in model when `path` names the bundled test encoder, `None` for any other path
/// (even another spelling of the same file, which is read from disk like any model).
pub(super) fn bundled_model_bytes(path: &Path) -> Option<&'static [u8]> {
    (path == Path::new(BUNDLED_TEST_ENCODER)).then_some(BUNDLED_TEST_ENCODER_ONNX)
}

/// Where a model's bytes come from.
pub(super) enum ModelSource<'a> {
    /// An ONNX file on disk.
    File(&'a Path),
    /// The bundled test encoder's copy compiled into the binary.
    Bundled(&'static [u8]),
}

impl<'a> ModelSource<'a> {
    /// The source for the model opened as `path`. Checked before ONNX Runtime is loaded, so a
    /// mistyped path is reported as such even where the runtime is missing too.
    pub(super) fn locate(path: &'a Path) -> Result<Self, TextError> {
        if let Some(bytes) = bundled_model_bytes(path) {
            Ok(Self::Bundled(bytes))
        } else if path.is_file() {
            Ok(Self::File(path))
        } else {
            Err(TextError::ModelMissing {
                path: path.to_path_buf(),
            })
        }
    }
}

/// The CLIP that LangSplat's features speak, under the name `scripts/setup/fetch-clip.sh` installs it.
pub const DEFAULT_CLIP: &str = "ViT-B-16-laion2b_s34b_b88k";

/// `${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}` (lightsplat-onnx's, where the runtime lives too).
pub use lightsplat_onnx::cache_root;

/// Where `scripts/setup/fetch-clip.sh` installs text towers: `<cache>/models/<name>/model.onnx`.
pub fn installed_models_dir() -> PathBuf {
    cache_root().join("models")
}

/// Which model a command uses when none is named, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DefaultModel {
    /// `LIGHTSPLAT_MODEL` names it.
    Environment,
    /// The real CLIP `scripts/setup/fetch-clip.sh` installed.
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
