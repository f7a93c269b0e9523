//! # lightsplat-onnx
//!
//! The one ONNX Runtime of a LightSplat process, shared by the text towers (`lightsplat-text`)
//! and preprocessing's SAM and CLIP image sessions (`lightsplat-preprocess`): `ort` allows one
//! library and one environment per process, so whoever opens a model first loads it and the
//! rest share it.
//!
//! `ort` is built with `load-dynamic`, so nothing links at build time and a missing or too old
//! library is a clear run-time error rather than a build failure. The library is looked up, in
//! order, as an explicit path, `ORT_DYLIB_PATH`, or the newest version that
//! `scripts/setup/fetch-onnxruntime.sh` put under [`runtime_cache_dir`].

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::Mutex;

/// Minimum ONNX Runtime minor version (the `ort` crate's `api-N` feature).
pub const REQUIRED_ORT_MINOR: u32 = ort::MINOR_VERSION;

/// What the fetch script installs (`scripts/setup/fetch-onnxruntime.sh`).
pub const PINNED_ORT_VERSION: &str = "1.32.0";

/// The runtime errors' messages, one wording for every crate that reports them (text's
/// `TextError` keeps its own variants and says the same).
pub mod messages {
    use std::path::Path;

    use super::{PINNED_ORT_VERSION, REQUIRED_ORT_MINOR};

    pub fn missing(searched: &str) -> String {
        format!(
            "ONNX Runtime library not found ({searched}); run scripts/setup/fetch-onnxruntime.sh \
             or set ORT_DYLIB_PATH to a libonnxruntime shared library (>= 1.{REQUIRED_ORT_MINOR})"
        )
    }

    pub fn load(path: &Path, reason: &str) -> String {
        format!(
            "could not load ONNX Runtime from {}: {reason}; run scripts/setup/fetch-onnxruntime.sh \
             or set ORT_DYLIB_PATH to a working libonnxruntime",
            path.display()
        )
    }

    pub fn version(path: &Path, found: &str, required: u32) -> String {
        format!(
            "ONNX Runtime at {} is version {found}, lightsplat needs >= 1.{required}; \
             run scripts/setup/fetch-onnxruntime.sh (installs {PINNED_ORT_VERSION}) or point \
             ORT_DYLIB_PATH at a newer one",
            path.display()
        )
    }
}

/// Why ONNX Runtime could not be found or loaded. Each message names the fix, because these
/// reach users of the CLI and the server's logs unchanged.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error("{}", messages::missing(searched))]
    RuntimeMissing { searched: String },
    #[error("{}", messages::load(path, reason))]
    RuntimeLoad { path: PathBuf, reason: String },
    #[error("{}", messages::version(path, found, *required))]
    RuntimeVersion {
        path: PathBuf,
        found: String,
        required: u32,
    },
    /// Building the environment of a loaded library failed.
    #[error("ONNX Runtime: {0}")]
    Ort(#[from] ort::Error),
}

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

/// `<cache>/onnxruntime`, where the fetch script puts `<version>/libonnxruntime.so.<version>`.
pub fn runtime_cache_dir() -> PathBuf {
    cache_root().join("onnxruntime")
}

/// The ONNX Runtime library that would be loaded: `ORT_DYLIB_PATH` if set, else the newest
/// version directory under [`runtime_cache_dir`].
pub fn find_runtime_library() -> Result<PathBuf, OnnxError> {
    locate_runtime(std::env::var_os("ORT_DYLIB_PATH"), &runtime_cache_dir())
}

/// The file names a version directory may hold the library under, most specific first.
pub fn library_names(version: &str) -> Vec<String> {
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
pub fn locate_runtime(env: Option<OsString>, cache_dir: &Path) -> Result<PathBuf, OnnxError> {
    if let Some(p) = env.filter(|p| !p.is_empty()) {
        let path = PathBuf::from(p);
        return if path.is_file() {
            Ok(path)
        } else {
            Err(OnnxError::RuntimeMissing {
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
    Err(OnnxError::RuntimeMissing {
        searched: format!(
            "ORT_DYLIB_PATH is not set and {} holds no version",
            cache_dir.display()
        ),
    })
}

/// The process-wide ONNX Runtime: the loaded library and its one environment.
pub struct Runtime {
    env: ort::environment::Environment,
    library: PathBuf,
}

impl Runtime {
    /// The environment every session of this process is built in.
    pub fn env(&self) -> &ort::environment::Environment {
        &self.env
    }

    /// The library file loaded (absolute).
    pub fn library(&self) -> &Path {
        &self.library
    }
}

static RUNTIME: Mutex<Option<Arc<Runtime>>> = Mutex::new(None);

/// `ort`'s load error as ours, keeping the version `ort` found so the message can say it.
pub fn load_error(e: ort::LoadDynamicError, path: &Path) -> OnnxError {
    match e {
        ort::LoadDynamicError::BadVersion { version_str, path } => OnnxError::RuntimeVersion {
            path,
            found: version_str,
            required: REQUIRED_ORT_MINOR,
        },
        other => OnnxError::RuntimeLoad {
            path: path.to_path_buf(),
            reason: other.to_string(),
        },
    }
}

/// The loaded runtime, loading it on first use from `explicit` or [`find_runtime_library`].
/// A later request for another library cannot be honoured (one per process), so it is logged
/// and the loaded one is returned.
pub fn runtime(explicit: Option<&Path>) -> Result<Arc<Runtime>, OnnxError> {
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
            return Err(OnnxError::RuntimeMissing {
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

/// The ONNX Runtime library this process loaded, if any model was opened.
pub fn loaded_runtime_library() -> Option<PathBuf> {
    RUNTIME.lock().as_ref().map(|rt| rt.library.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_version_wins_and_a_wrong_env_path_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path().join("onnxruntime");
        let err = locate_runtime(None, &cache).unwrap_err();
        assert!(matches!(err, OnnxError::RuntimeMissing { .. }), "{err}");
        assert!(err.to_string().contains("fetch-onnxruntime.sh"), "{err}");
        for v in ["1.9.0", "1.32.0", "1.24.4"] {
            std::fs::create_dir_all(cache.join(v)).unwrap();
            std::fs::write(cache.join(v).join(&library_names(v)[0]), b"").unwrap();
        }
        assert_eq!(
            locate_runtime(None, &cache).unwrap(),
            cache.join("1.32.0").join(&library_names("1.32.0")[0])
        );
        let missing = dir.path().join("missing.so");
        let err = locate_runtime(Some(missing.into()), &cache).unwrap_err();
        assert!(err.to_string().contains("missing.so"), "{err}");
    }

    #[test]
    fn a_too_old_library_names_both_versions() {
        let e = load_error(
            ort::LoadDynamicError::BadVersion {
                version_str: "1.16.3".into(),
                path: "/opt/libonnxruntime.so".into(),
            },
            Path::new("/opt/libonnxruntime.so"),
        );
        let msg = e.to_string();
        assert!(matches!(e, OnnxError::RuntimeVersion { .. }));
        assert!(
            msg.contains("1.16.3") && msg.contains(&format!(">= 1.{REQUIRED_ORT_MINOR}")),
            "{msg}"
        );
    }
}
