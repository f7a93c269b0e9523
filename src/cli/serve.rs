//! `lightsplat serve`: the HTTP query server, optionally with the demo scene preloaded.

use anyhow::{anyhow, Result};
use clap::Args;

use lightsplat_bench::synth;
use lightsplat_server::{ServeConfig, Server, DEMO_ID};

#[derive(Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub config: ServeConfig,
    /// Preload the synthetic demo scene (id `demo`).
    #[arg(long)]
    pub demo: bool,
}

pub fn run(a: ServeArgs, allow_test_encoder: bool) -> Result<()> {
    let server = Server::open(ServeConfig {
        allow_test_encoder,
        ..a.config
    })?;
    if a.demo {
        queue_demo(&server)?;
    }
    server.run()
}

/// Writes the demo scene (the synthetic `tiny` room of `lightsplat demo`, in the encoder's
/// space) into the server's staging area and queues it, unless it is already there.
fn queue_demo(server: &Server) -> Result<()> {
    let service = server.service();
    if service.contains(DEMO_ID) {
        tracing::info!("demo scene already in the data directory");
        return Ok(());
    }
    let encoder = service
        .encoder()
        .map_err(|e| anyhow!("--demo needs the text encoder: {e}"))?
        .clone();
    let dir = service.store().staging_dir().join("demo-scene");
    let spec = super::synth::demo_spec(encoder.dim(), super::synth::DEMO_SEED);
    let summary = synth::generate(&dir, &spec, encoder.as_ref(), &|_, _, _| {})?;
    match service.submit_directory(
        DEMO_ID,
        &dir,
        "demo (synthetic tiny room)".into(),
        super::synth::demo_params(),
    ) {
        Ok(_) => {}
        // A replica beside this one (distributed mode) queued it first.
        Err(lightsplat_server::ServiceError::Conflict(_)) => {
            tracing::info!("demo scene queued by another replica");
            return Ok(());
        }
        Err(e) => return Err(anyhow!("queueing the demo scene: {e}")),
    }
    tracing::info!(
        "demo scene queued: {} Gaussians, {} objects of {} classes",
        summary.gaussians,
        summary.objects,
        summary.classes
    );
    Ok(())
}
