//! Which text tower a command uses when none is named: `LIGHTSPLAT_MODEL`, else the CLIP that
//! `scripts/fetch-clip.sh` installed under the cache, else the bundled test encoder.

use std::path::PathBuf;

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
