//! `lightsplat distill`: a scene directory → `field.safetensors` + `meta.json`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use lightsplat_core::distill::{self, Ablation, DistillOverrides};
use lightsplat_core::field::FieldMeta;
use lightsplat_core::render::BackendOption;
use lightsplat_core::stats::peak_rss_text;

use super::{Meter, SceneArgs};

#[derive(Args)]
pub struct DistillArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Output directory for field.safetensors and meta.json.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub params: DistillOverrides,
    #[command(flatten)]
    pub backend: BackendOption,

    /// Ablation: keep every mask (no 3D-aware filtering).
    #[arg(long, conflicts_with_all = ["no_semantic", "no_geometric"])]
    pub no_filter: bool,
    /// Ablation: edges by 3D IoU only.
    #[arg(long, conflicts_with = "no_geometric")]
    pub no_semantic: bool,
    /// Ablation: edges by CLIP cosine only.
    #[arg(long)]
    pub no_geometric: bool,
    /// Print the distillation report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: DistillArgs, quiet: bool) -> Result<()> {
    let mut params = a.params.resolve().map_err(anyhow::Error::msg)?;
    params.ablation = if a.no_filter {
        Ablation::NoFilter
    } else if a.no_semantic {
        Ablation::NoSemantic
    } else if a.no_geometric {
        Ablation::NoGeometric
    } else {
        Ablation::None
    };
    params.validate().map_err(anyhow::Error::msg)?;

    let source = a.scene.open(quiet)?;
    let gaussians = source.load_gaussians(false)?;
    let backend = lightsplat_gpu::open_backend(a.backend.choice)?;
    if !quiet {
        eprintln!("rendering on {}", backend.name());
    }
    let progress = Meter::new(source.views.len(), "views", quiet);
    let (field, report) =
        distill::distill(&source, &gaussians, backend.as_ref(), &params, &progress)?;
    progress.finish();
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    // A field without clusters would answer no query: an error, and nothing written.
    distill::diagnose::require_clusters(&report)?;

    let meta = FieldMeta::describe(&source, gaussians.len(), &field, report.clone())?;
    field.save(&a.out, &meta)?;
    if a.json {
        super::emit(&serde_json::to_string_pretty(&report)?)?;
    }
    if !quiet {
        let c = &report.counts;
        let t = &report.timings;
        eprintln!(
            "{} Gaussians, {} views: {} masks in tables, {} visible, {} reached Gaussians, {} kept ({} memberships), {} clusters ({} non-empty), {} Gaussians assigned",
            c.gaussians,
            c.views,
            c.masks_in_tables,
            c.masks_visible,
            c.masks_with_gaussians,
            c.masks_kept,
            c.kept_memberships,
            c.clusters,
            c.clusters_nonempty,
            c.gaussians_assigned
        );
        eprintln!(
            "time: render+inject {:.3}s, filter {:.3}s, cluster {:.3}s, waiting for input {:.3}s, total {:.3}s; peak RSS {}",
            t.render_inject,
            t.filter,
            t.cluster,
            t.load_wait,
            t.total,
            peak_rss_text()
        );
        eprintln!("field written to {}", a.out.display());
    }
    Ok(())
}
