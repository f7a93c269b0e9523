//! Where a session runs: ONNX Runtime's CPU provider, its CUDA provider, or CUDA when the
//! loaded library and the machine have it. With `load-dynamic` nothing about CUDA is known at
//! build time: the loaded library lists the providers it was built with
//! (`GetAvailableProviders`), and registering CUDA fails when its provider library, the CUDA
//! and cuDNN libraries or a device are missing.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use ort::ep::ExecutionProvider;
use ort::session::Session;

use crate::PreprocessError;

/// ONNX Runtime's name of its CPU provider (what [`execution_provider`] reports on CPU).
///
/// [`execution_provider`]: super::SamOnnx::execution_provider
pub const CPU_PROVIDER: &str = "CPUExecutionProvider";

/// ONNX Runtime's name of its CUDA provider.
pub const CUDA_PROVIDER: &str = ort::ep::CUDA::NAME;

/// Which execution provider the preprocessing sessions ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// ONNX Runtime's CPU provider.
    Cpu,
    /// ONNX Runtime's CUDA provider; an error (saying why) when it cannot be had.
    Gpu,
    /// CUDA when it can be had, else the CPU (with a log line saying why).
    #[default]
    Auto,
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Cpu => "cpu",
            Self::Gpu => "gpu",
            Self::Auto => "auto",
        })
    }
}

impl FromStr for Backend {
    type Err = PreprocessError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "gpu" | "cuda" => Ok(Self::Gpu),
            "auto" => Ok(Self::Auto),
            other => Err(PreprocessError::Invalid(format!(
                "backend {other:?}: expected cpu, gpu or auto"
            ))),
        }
    }
}

/// Where a session's bytes come from.
#[derive(Clone, Copy)]
pub(crate) enum ModelSource<'a> {
    File(&'a Path),
    /// A model compiled into the binary (the bundled test image tower).
    Bundled(&'static [u8]),
}

/// A committed session and the provider it runs on.
pub(crate) struct BuiltSession {
    pub(crate) session: Session,
    pub(crate) provider: &'static str,
}

/// A session for `source` (opened as `path`, which errors name) on `backend`, with ONNX
/// Runtime's own intra-op thread count.
pub(crate) fn build_session(
    source: ModelSource<'_>,
    path: &Path,
    backend: Backend,
) -> Result<BuiltSession, PreprocessError> {
    build_session_threads(source, path, backend, None)
}

/// [`build_session`] with `threads` intra-op threads when given (a pool of one-thread
/// sessions runs small models in parallel far better than one session's threads do).
pub(crate) fn build_session_threads(
    source: ModelSource<'_>,
    path: &Path,
    backend: Backend,
    threads: Option<usize>,
) -> Result<BuiltSession, PreprocessError> {
    let runtime =
        lightsplat_onnx::runtime(None).map_err(|e| PreprocessError::Runtime(e.to_string()))?;
    match backend {
        Backend::Cpu => commit(runtime.env(), source, path, false, threads),
        Backend::Gpu => {
            cuda_unavailable_reason(runtime.library()).map_or(Ok(()), |why| {
                Err(PreprocessError::Runtime(format!(
                    "backend gpu for {}: {why}",
                    path.display()
                )))
            })?;
            commit(runtime.env(), source, path, true, threads)
        }
        Backend::Auto => {
            let cuda = match cuda_unavailable_reason(runtime.library()) {
                None => commit(runtime.env(), source, path, true, threads),
                Some(why) => Err(PreprocessError::Runtime(why)),
            };
            match cuda {
                Ok(built) => Ok(built),
                Err(why) => {
                    // A failed registration can leave a builder half configured: start over.
                    tracing::info!(
                        "{}: running on the CPU (backend auto; CUDA: {why})",
                        path.display()
                    );
                    commit(runtime.env(), source, path, false, threads)
                }
            }
        }
    }
}

/// Why the loaded library cannot give CUDA sessions, or `None` when it lists the provider
/// (registering it may still fail: no device, no CUDA or cuDNN libraries).
fn cuda_unavailable_reason(library: &Path) -> Option<String> {
    match ort::ep::CUDA::is_available() {
        Ok(true) => None,
        Ok(false) => Some(format!(
            "the ONNX Runtime at {} was built without the CUDA execution provider (a CPU-only \
             build, such as PyPI's onnxruntime, which scripts/setup/fetch-onnxruntime.sh \
             installs); point ORT_DYLIB_PATH at the libonnxruntime of a CUDA build \
             (onnxruntime-gpu: libonnxruntime_providers_shared and _cuda beside it, the CUDA \
             and cuDNN libraries it was built for on the loader's path) or use the cpu backend",
            library.display()
        )),
        Err(e) => Some(format!(
            "could not ask the ONNX Runtime at {} for its providers: {e}",
            library.display()
        )),
    }
}

fn commit(
    env: &ort::environment::Environment,
    source: ModelSource<'_>,
    path: &Path,
    cuda: bool,
    threads: Option<usize>,
) -> Result<BuiltSession, PreprocessError> {
    let model_err = |reason: String| PreprocessError::Model {
        path: path.to_path_buf(),
        reason,
    };
    let mut builder = Session::builder(env).map_err(|e| model_err(e.to_string()))?;
    if let Some(n) = threads {
        builder = builder
            .with_intra_threads(n)
            .map_err(|e| model_err(e.to_string()))?;
    }
    if cuda {
        builder = builder
            .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
            .map_err(|e| {
                PreprocessError::Runtime(format!(
                    "registering the CUDA execution provider for {}: {e}",
                    path.display()
                ))
            })?;
    }
    let session = match source {
        ModelSource::File(file) => builder.commit_from_file(file),
        // ONNX Runtime copies the graph out of the buffer while it builds the session.
        ModelSource::Bundled(bytes) => builder.commit_from_memory(bytes),
    }
    .map_err(|e| model_err(format!("ONNX Runtime cannot load it: {e}")))?;
    Ok(BuiltSession {
        session,
        provider: if cuda { CUDA_PROVIDER } else { CPU_PROVIDER },
    })
}
