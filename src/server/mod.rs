//! `lightsplat serve`: the query server. A thin axum transport ([`api`]) over a core that knows
//! no HTTP ([`service`]): scenes are uploaded as archives, distilled by a bounded job queue
//! ([`jobs`]) on worker threads, persisted under the data directory ([`store`]) and answered
//! from memory.

pub mod api;
pub mod archive;
pub mod error;
pub mod jobs;
pub mod metrics;
pub mod service;
pub mod store;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};

use crate::distill::{DistillParams, Preset};
use crate::text::TextEncoder;

pub use error::ApiError;
pub use service::{Service, ServiceConfig};

#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub addr: String,
    pub data: PathBuf,
    pub model: Option<PathBuf>,
    pub workers: usize,
    pub queue: usize,
    pub max_upload: u64,
    pub max_unpacked: u64,
    pub max_entries: usize,
    pub api_key_file: Option<PathBuf>,
    pub cors_origins: Vec<String>,
    pub request_timeout: Duration,
    pub demo: bool,
    pub backend: crate::render::BackendChoice,
    pub job_delay: Duration,
}

/// The id of the scene `--demo` preloads.
pub const DEMO_ID: &str = "demo";

fn read_api_key(path: &std::path::Path) -> Result<Vec<u8>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the API key file {}", path.display()))?;
    let key = text.trim();
    if key.len() < 16 {
        bail!(
            "the API key in {} is {} characters; use at least 16",
            path.display(),
            key.len()
        );
    }
    Ok(key.as_bytes().to_vec())
}

/// Writes the demo scene (a synthetic `tiny` room in the encoder's space) and queues it.
fn queue_demo(service: &Service) -> Result<()> {
    if service.contains(DEMO_ID) {
        tracing::info!("demo scene already in the data directory");
        return Ok(());
    }
    let encoder = service
        .encoder()
        .map_err(|e| anyhow::anyhow!("--demo needs the text encoder: {e}"))?
        .clone();
    let dir = service.store.staging_dir().join("demo-scene");
    let spec = crate::synth::SynthSpec {
        images: false,
        dim: encoder.dim(),
        ..crate::synth::SynthSpec::preset(crate::synth::SynthPreset::Tiny, 1)
    };
    let summary = crate::synth::generate(&dir, &spec, encoder.as_ref(), &|_, _, _| {})?;
    let params = DistillParams {
        // The tiny room is ~15x sparser than a trained scene (as in `lightsplat demo`).
        noise: 50,
        ..DistillParams::preset(Preset::Lerf)
    };
    service
        .submit_directory(DEMO_ID, &dir, "demo (synthetic tiny room)".into(), params)
        .map_err(|e| anyhow::anyhow!("queueing the demo scene: {e}"))?;
    tracing::info!(
        "demo scene queued: {} Gaussians, {} objects of {} classes",
        summary.gaussians,
        summary.objects,
        summary.classes
    );
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

/// Runs the server until SIGINT/SIGTERM. Prints `listening on http://ADDR` on stdout once the
/// socket is bound (tests read it to find an ephemeral port).
pub fn run(config: ServeConfig) -> Result<()> {
    if config.workers == 0 {
        bail!("--workers must be at least 1");
    }
    if config.queue == 0 {
        bail!("--queue must be at least 1");
    }
    let api_key = match &config.api_key_file {
        Some(p) => Some(read_api_key(p)?),
        None => None,
    };
    let encoder = match &config.model {
        Some(p) => TextEncoder::open(p),
        None => TextEncoder::open_default(),
    }
    .map(Arc::new)
    .map_err(|e| e.to_string());
    match &encoder {
        Ok(e) => tracing::info!(
            "text encoder {} (dim {})",
            e.model_path().display(),
            e.dim()
        ),
        Err(e) => tracing::warn!("text queries disabled: {e}"),
    }
    let backend =
        crate::render::open_backend(config.backend).context("opening the render backend")?;
    let service = Service::open(
        ServiceConfig {
            data: config.data.clone(),
            queue_capacity: config.queue,
            archive_limits: archive::ArchiveLimits {
                max_entries: config.max_entries,
                max_unpacked_bytes: config.max_unpacked,
            },
            job_delay: config.job_delay,
        },
        encoder,
        backend,
    )
    .with_context(|| format!("opening the data directory {}", config.data.display()))?;
    if config.demo {
        queue_demo(&service)?;
    }
    let workers: Vec<_> = (0..config.workers)
        .map(|i| {
            let s = service.clone();
            std::thread::Builder::new()
                .name(format!("lightsplat-worker-{i}"))
                .spawn(move || jobs::worker_loop(s, i))
        })
        .collect::<std::io::Result<_>>()
        .context("starting worker threads")?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let state = Arc::new(api::AppState {
        service: service.clone(),
        api_key,
        max_upload: config.max_upload,
    });
    let served = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(&config.addr)
            .await
            .with_context(|| format!("binding {}", config.addr))?;
        let addr: SocketAddr = listener.local_addr()?;
        let mut app = api::router(state)
            .layer(tower_http::trace::TraceLayer::new_for_http())
            .layer(tower_http::timeout::TimeoutLayer::with_status_code(
                axum::http::StatusCode::REQUEST_TIMEOUT,
                config.request_timeout,
            ));
        if !config.cors_origins.is_empty() {
            app = app.layer(cors_layer(&config.cors_origins)?);
        }
        {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "listening on http://{addr}");
            let _ = out.flush();
        }
        tracing::info!(
            "serving on http://{addr}: data {}, {} worker(s), queue {}, backend {}",
            config.data.display(),
            config.workers,
            config.queue,
            service.backend_name()
        );
        let shutdown_service = service.clone();
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                shutdown_signal().await;
                tracing::info!(
                    "shutting down: running jobs stop at their next view and stay queued"
                );
                shutdown_service.shutdown.store(true, Ordering::SeqCst);
                shutdown_service.queue.close();
            })
            .await
            .context("serving")
    });
    service.shutdown.store(true, Ordering::SeqCst);
    service.queue.close();
    for w in workers {
        let _ = w.join();
    }
    tracing::info!("stopped");
    served
}

fn cors_layer(origins: &[String]) -> Result<tower_http::cors::CorsLayer> {
    use tower_http::cors::{AllowOrigin, Any, CorsLayer};
    let layer = CorsLayer::new()
        .allow_methods([
            axum::http::Method::GET,
            axum::http::Method::POST,
            axum::http::Method::DELETE,
        ])
        .allow_headers(Any);
    if origins.iter().any(|o| o == "*") {
        return Ok(layer.allow_origin(Any));
    }
    let list = origins
        .iter()
        .map(|o| {
            o.parse::<axum::http::HeaderValue>()
                .with_context(|| format!("bad CORS origin {o:?}"))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(layer.allow_origin(AllowOrigin::list(list)))
}
