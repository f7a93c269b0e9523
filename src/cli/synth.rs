//! Synthetic scenes: `synth` writes a benchmark scene with ground truth, `demo` writes a small
//! one, distills it and answers a query per object.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Args;

use lightsplat_bench::eval::{self, Frames};
use lightsplat_bench::synth::{self, SamFailures, SynthPreset, SynthSpec};
use lightsplat_core::distill::{self, DistillParams, Preset};
use lightsplat_core::field::FieldMeta;
use lightsplat_core::query::{self, SelectMode, DEFAULT_MULTI_DELTA};
use lightsplat_core::render::CpuBackend;
use lightsplat_core::scene::SceneSource;

use super::{open_encoder, Meter};

#[derive(Args)]
pub struct SynthArgs {
    /// The scene folder to write (what the other commands then take as SCENE).
    #[arg(value_name = "SCENE")]
    pub out: PathBuf,
    /// Seed of everything random (the same seed writes the same bytes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// tiny (seconds), lerf (~1M Gaussians, 150 views at 986x730), scannet, large (5M).
    #[arg(long, value_enum, default_value_t = SynthPreset::Tiny)]
    pub preset: SynthPreset,
    /// Override the preset's Gaussian count.
    #[arg(long)]
    pub gaussians: Option<usize>,
    /// Override the preset's number of training views.
    #[arg(long)]
    pub views: Option<usize>,
    /// Override the image size, WIDTHxHEIGHT.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    /// Skip rendering images/ (faster; nothing else needs them).
    #[arg(long)]
    pub no_images: bool,
    /// ONNX text tower whose embedding space the features speak (default: LIGHTSPLAT_MODEL, an
    /// installed CLIP, or the bundled test encoder); recorded in language_features/encoder.json.
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// SAM's failure modes beyond the base model: none (the default) or realistic (all of
    /// them at the strengths of docs/synthetic-benchmark.md); the --sam-* options set each.
    #[arg(long, value_enum, default_value_t = SamModel::None)]
    pub sam: SamModel,
    /// Large-level chance that a support and what stands on it are one mask.
    #[arg(long, value_parser = probability)]
    pub sam_merge_large: Option<f64>,
    /// Chance per object on a support of a mask on its shadow.
    #[arg(long, value_parser = probability)]
    pub sam_shadow: Option<f64>,
    /// Chance per object on a support of small reflection masks looking like it.
    #[arg(long, value_parser = probability)]
    pub sam_reflection: Option<f64>,
    /// Background-texture masks per view.
    #[arg(long)]
    pub sam_texture: Option<usize>,
    /// Spread of the per-view fate chances (0: every view alike).
    #[arg(long, value_parser = probability)]
    pub sam_inconsistency: Option<f64>,
    /// Weight of the neighbouring object's class in a partial crop's feature.
    #[arg(long, value_parser = probability)]
    pub sam_crop_drift: Option<f64>,
    /// Weight with which near-duplicate classes (cup/bowl, chair/sofa, cabinet/door) take
    /// each other's image direction (not part of realistic).
    #[arg(long, value_parser = probability)]
    pub sam_near_duplicate: Option<f64>,
    /// Large-level chance per pair of objects touching in the image that they are one mask
    /// side by side (not part of realistic).
    #[arg(long, value_parser = probability)]
    pub sam_merge_adjacent: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SamModel {
    None,
    Realistic,
}

fn probability(s: &str) -> Result<f64, String> {
    let p: f64 = s
        .parse()
        .map_err(|_| format!("expected a number in [0, 1], got {s:?}"))?;
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!("{p} is outside [0, 1]"))
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got {s:?}"))?;
    let w: u32 = w.parse().map_err(|_| format!("bad width in {s:?}"))?;
    let h: u32 = h.parse().map_err(|_| format!("bad height in {s:?}"))?;
    if w == 0 || h == 0 || w > 16384 || h > 16384 {
        return Err(format!("size {s} out of range (1..16384 per side)"));
    }
    Ok((w, h))
}

#[derive(Args)]
pub struct DemoArgs {
    /// Where to write the scene and its field (default: a fresh temporary directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of the synthetic room.
    #[arg(long, default_value_t = DEMO_SEED)]
    pub seed: u64,
    /// ONNX text tower for the scene's features and the queries (default: LIGHTSPLAT_MODEL, an
    /// installed CLIP, or the bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
}

pub fn run(a: SynthArgs, quiet: bool) -> Result<()> {
    let mut spec = SynthSpec::preset(a.preset, a.seed);
    if let Some(n) = a.gaussians {
        spec.gaussians = n;
    }
    if let Some(v) = a.views {
        if v == 0 {
            bail!("--views must be at least 1");
        }
        spec.views = v;
    }
    if let Some((w, h)) = a.size {
        spec.width = w;
        spec.height = h;
    }
    spec.images = !a.no_images;
    spec.sam = match a.sam {
        SamModel::None => SamFailures::none(),
        SamModel::Realistic => SamFailures::realistic(),
    };
    if let Some(p) = a.sam_merge_large {
        spec.sam.merge_large = p;
    }
    if let Some(p) = a.sam_shadow {
        spec.sam.shadow = p;
    }
    if let Some(p) = a.sam_reflection {
        spec.sam.reflection = p;
    }
    if let Some(n) = a.sam_texture {
        spec.sam.texture = n.min(64);
    }
    if let Some(p) = a.sam_inconsistency {
        spec.sam.inconsistency = p;
    }
    if let Some(p) = a.sam_crop_drift {
        spec.sam.crop_drift = p as f32;
    }
    if let Some(p) = a.sam_near_duplicate {
        spec.sam.near_duplicate = p as f32;
    }
    if let Some(p) = a.sam_merge_adjacent {
        spec.sam.merge_adjacent = p;
    }
    let encoder = open_encoder(a.encoder.as_deref())?;
    spec.dim = encoder.dim();
    // The long stages go view by view (masks, then images); the short ones count as one step.
    let bar = Meter::new(spec.views, "views", quiet);
    let progress = |stage: &str, done: usize, total: usize| {
        bar.stage(stage);
        bar.set(done, total);
    };
    let summary = synth::generate(&a.out, &spec, &encoder, &progress)?;
    bar.finish();
    if !quiet {
        eprintln!(
            "{} Gaussians, {} objects of {} classes, {} views at {}x{} ({} level-3 masks), {} test views; written to {} in {:.1}s",
            summary.gaussians,
            summary.objects,
            summary.classes,
            spec.views,
            spec.width,
            spec.height,
            summary.masks_level3,
            spec.test_views,
            a.out.display(),
            summary.seconds
        );
    }
    Ok(())
}

pub fn demo(a: DemoArgs) -> Result<()> {
    let root = match a.out {
        Some(p) => p,
        None => std::env::temp_dir().join(format!("lightsplat-demo-{}", std::process::id())),
    };
    let scene_dir = root.join("scene");
    let field_dir = root.join("field");
    let encoder = open_encoder(a.encoder.as_deref())?;
    let spec = demo_spec(encoder.dim(), a.seed);
    println!(
        "1. writing a synthetic room ({} Gaussians, {} views at {}x{}, SAM-like masks, CLIP-like features) to {}",
        spec.gaussians,
        spec.views,
        spec.width,
        spec.height,
        scene_dir.display()
    );
    let summary = synth::generate(&scene_dir, &spec, &encoder, &|_, _, _| {})?;
    let source = SceneSource::open(&scene_dir)?;
    let gaussians = source.load_gaussians(false)?;
    let params = demo_params();
    println!(
        "2. distilling it (preset lerf, τ_noise {} for this small scene's density)",
        params.noise
    );
    let (field, report) =
        distill::distill(&source, &gaussians, &CpuBackend, &params, &distill::Silent)?;
    let meta = FieldMeta::describe(&source, gaussians.len(), &field, report.clone())?;
    field.save(&field_dir, &meta)?;
    let c = &report.counts;
    println!(
        "   {} masks kept of {}, {} clusters, {} of {} Gaussians assigned, {:.2}s",
        c.masks_kept,
        c.masks_visible,
        c.clusters,
        c.gaussians_assigned,
        c.gaussians,
        report.timings.total
    );
    println!(
        "3. text queries, one per class, encoded by {} (multi mode, δ {DEFAULT_MULTI_DELTA}); precision = share of the selected Gaussians on the right objects:",
        encoder.model_path().display()
    );
    println!("   ({} classes)", summary.classes);
    let queries = eval::read_queries(&scene_dir.join("gt/queries.json"))?;
    let truth = eval::read_truth(&scene_dir)?
        .ok_or_else(|| anyhow::anyhow!("synthetic scene without gt/"))?;
    let mode = SelectMode::Multi {
        delta: DEFAULT_MULTI_DELTA,
    };
    encoder.check_dim(field.dim)?;
    for q in &queries {
        let t = std::time::Instant::now();
        let embedding = encoder.encode(&q.text)?;
        let sel = query::select(&field, &embedding, mode)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let on_target = sel
            .indices
            .iter()
            .filter(|&&i| {
                truth
                    .gaussian_object
                    .get(i as usize)
                    .is_some_and(|&o| o >= 0 && q.gt_objects.contains(&(o as u32)))
            })
            .count();
        println!(
            "   {:<13} {:>2} cluster(s), {:>6} Gaussians, precision {:.2}  ({ms:.2} ms to encode and select)",
            q.text,
            sel.clusters.len(),
            sel.indices.len(),
            on_target as f64 / sel.indices.len().max(1) as f64
        );
    }
    let ev = eval::evaluate(
        &scene_dir,
        &field,
        &gaussians,
        &queries,
        &Frames::SceneTest,
        mode,
    )?;
    println!(
        "4. LERF-OVS protocol at {} held-out views: mIoU {:.1}, mAcc@0.25 {:.1}; 3D mIoU {:.1}",
        spec.test_views,
        ev.selection_2d.miou,
        ev.selection_2d.macc_25,
        ev.miou_3d.unwrap_or(0.0)
    );
    println!(
        "field written to {} (field.safetensors + meta.json); scene in {}",
        field_dir.display(),
        scene_dir.display()
    );
    Ok(())
}

/// τ_noise for the demo's tiny scene (60k Gaussians: ~15× sparser than a trained LERF scene).
pub const DEMO_NOISE: u32 = 50;

/// Seed of the demo room (`demo` and `serve --demo`).
pub const DEMO_SEED: u64 = 1;

/// The demo room: the `tiny` preset without images, features of dimension `dim`.
pub fn demo_spec(dim: usize, seed: u64) -> SynthSpec {
    SynthSpec {
        images: false,
        dim,
        ..SynthSpec::preset(SynthPreset::Tiny, seed)
    }
}

/// The demo's distillation parameters: the lerf preset with τ_noise for its density.
pub fn demo_params() -> DistillParams {
    DistillParams {
        noise: DEMO_NOISE,
        ..DistillParams::preset(Preset::Lerf)
    }
}
