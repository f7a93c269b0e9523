//! Finding and loading the ONNX Runtime shared library.
//!
//! `ort` is built with `load-dynamic`, so nothing links at build time and a missing or too old
//! library is a clear run-time error rather than a build failure. The library is looked up, in
//! order, as [`TextEncoderOptions::runtime_library`](super::TextEncoderOptions), `ORT_DYLIB_PATH`,
//! or the newest version that `scripts/setup/fetch-onnxruntime.sh` put under [`runtime_cache_dir`].

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::Mutex;

use super::error::{TextError, REQUIRED_ORT_MINOR};
use super::models::cache_root;

/// `<cache>/onnxruntime`, where the fetch script puts `<version>/libonnxruntime.so.<version>`.
pub fn runtime_cache_dir() -> PathBuf {
    cache_root().join("onnxruntime")
}

/// The ONNX Runtime library that would be loaded: `ORT_DYLIB_PATH` if set, else the newest
/// version directory under [`runtime_cache_dir`].
pub fn find_runtime_library() -> Result<PathBuf, TextError> {
    locate_runtime(std::env::var_os("ORT_DYLIB_PATH"), &runtime_cache_dir())
}

/// The file names a version directory may hold the library under, most specific first.
pub(super) fn library_names(version: &str) -> Vec<String> {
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

/// `"1.32.0"` → `[1, 32, 0]`, so versions sort numerically (`1.9` before `1.32`).
fn parse_version(name: &str) -> Option<Vec<u64>> {
    let parts: Option<Vec<u64>> = name.split('.').map(|p| p.parse().ok()).collect();
    parts.filter(|p| !p.is_empty())
}

/// [`find_runtime_library`] with its inputs passed in, so tests need not set the environment.
pub(super) fn locate_runtime(
    env: Option<OsString>,
    cache_dir: &Path,
) -> Result<PathBuf, TextError> {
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
pub(super) struct Runtime {
    pub(super) env: ort::environment::Environment,
    pub(super) library: PathBuf,
}

static RUNTIME: Mutex<Option<Arc<Runtime>>> = Mutex::new(None);

/// `ort`'s load error as ours, keeping the version `ort` found so the message can say it.
pub(super) fn load_error(e: ort::LoadDynamicError, path: &Path) -> TextError {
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

/// The loaded runtime, loading it on first use. A later request for another library cannot be
/// honoured (one per process), so it is logged and the loaded one is returned.
pub(super) fn runtime(explicit: Option<&Path>) -> Result<Arc<Runtime>, TextError> {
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
