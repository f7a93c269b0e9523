//! Finding and loading the ONNX Runtime shared library: `lightsplat-onnx`, the one loader of
//! the workspace (preprocessing shares the same runtime), with its errors as [`TextError`]'s.
//!
//! The library is looked up, in order, as
//! [`TextEncoderOptions::runtime_library`](super::TextEncoderOptions), `ORT_DYLIB_PATH`, or the
//! newest version that `scripts/setup/fetch-onnxruntime.sh` put under [`runtime_cache_dir`].

#[cfg(test)]
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[cfg(test)]
pub(super) use lightsplat_onnx::library_names;
pub(super) use lightsplat_onnx::Runtime;
pub use lightsplat_onnx::{loaded_runtime_library, runtime_cache_dir};

use super::error::TextError;

/// The ONNX Runtime library that would be loaded: `ORT_DYLIB_PATH` if set, else the newest
/// version directory under [`runtime_cache_dir`].
pub fn find_runtime_library() -> Result<PathBuf, TextError> {
    Ok(lightsplat_onnx::find_runtime_library()?)
}

/// [`find_runtime_library`] with its inputs passed in, so tests need not set the environment.
#[cfg(test)]
pub(super) fn locate_runtime(
    env: Option<OsString>,
    cache_dir: &Path,
) -> Result<PathBuf, TextError> {
    Ok(lightsplat_onnx::locate_runtime(env, cache_dir)?)
}

/// `ort`'s load error as ours, keeping the version `ort` found so the message can say it.
#[cfg(test)]
pub(super) fn load_error(e: ort::LoadDynamicError, path: &Path) -> TextError {
    lightsplat_onnx::load_error(e, path).into()
}

/// The loaded runtime, loading it on first use. A later request for another library cannot be
/// honoured (one per process), so it is logged and the loaded one is returned.
pub(super) fn runtime(explicit: Option<&Path>) -> Result<Arc<Runtime>, TextError> {
    Ok(lightsplat_onnx::runtime(explicit)?)
}
