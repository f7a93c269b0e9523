//! `lightsplat preprocess`: a scene's training photos → `language_features/` (SAM masks and
//! CLIP image features, as LangSplat's preprocess.py writes them), so `distill` can follow.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use lightsplat_preprocess::masks::GeneratorProgress;
use lightsplat_preprocess::models::Backend;
use lightsplat_preprocess::pipeline::{
    PhotoOutcome, PreprocessOptions, PreprocessProgress, Resolution, DEFAULT_MAX_PIXELS,
};
use lightsplat_preprocess::scene::{preprocess_scene, ModelChoice, Models, SamChoice};

use super::{Meter, SceneArgs};

#[derive(Args)]
pub struct PreprocessArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// The training photos (default: the data folder's images/).
    #[arg(long, value_name = "DIR")]
    pub images: Option<PathBuf>,
    /// Where to write <image>_s.npy and <image>_f.npy (default: the data folder's
    /// language_features/).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// A SAM folder: sam.json naming its encoder and decoder (scripts/setup/fetch-sam.sh
    /// installs them). Default: LIGHTSPLAT_SAM, else the best installed one.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["sam_encoder", "sam_decoder"])]
    pub sam: Option<PathBuf>,
    /// SAM's image encoder (.onnx), with --sam-decoder.
    #[arg(long, value_name = "FILE", requires = "sam_decoder")]
    pub sam_encoder: Option<PathBuf>,
    /// SAM's prompt decoder (.onnx), with --sam-encoder.
    #[arg(long, value_name = "FILE", requires = "sam_encoder")]
    pub sam_decoder: Option<PathBuf>,
    /// The CLIP image tower (.onnx). Default: LIGHTSPLAT_IMAGE_MODEL, an installed CLIP's
    /// image.onnx (scripts/setup/fetch-clip.sh), or the bundled test tower (random weights:
    /// its features mean nothing).
    #[arg(long, value_name = "FILE")]
    pub clip_image: Option<PathBuf>,
    /// Photo size: auto (LangSplat's rule: taller than 1080 is scaled to 1080 high), full, or
    /// a width in pixels.
    #[arg(long, default_value = "auto")]
    pub resolution: Resolution,
    /// The levels to write (default, s, m, l); a level left out is written empty.
    #[arg(long, value_delimiter = ',', default_value = "default,s,m,l")]
    pub levels: Vec<String>,
    /// Point prompts per side of SAM's grid (LangSplat: 32).
    #[arg(long, default_value_t = 32)]
    pub points_per_side: usize,
    /// Layers of crops SAM's generator runs again on (LangSplat: 1, the whole photo and its
    /// 4 quarters; 0 segments the whole photo only, 5x fewer encoder runs).
    #[arg(long, default_value_t = 1)]
    pub crop_layers: usize,
    /// Where the models run: cpu, gpu (ONNX Runtime's CUDA execution provider) or auto.
    #[arg(long, default_value = "auto")]
    pub backend: Backend,
    /// Redo photos whose features are already there (a run skips them otherwise).
    #[arg(long)]
    pub force: bool,
    /// Refuse photos larger than this many pixels (checked before decoding).
    #[arg(long, default_value_t = DEFAULT_MAX_PIXELS)]
    pub max_pixels: u64,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_levels(names: &[String]) -> Result<[bool; 4]> {
    let mut keep = [false; 4];
    for n in names {
        let i = match n.trim() {
            "default" | "0" => 0,
            "s" | "1" => 1,
            "m" | "2" => 2,
            "l" | "3" => 3,
            other => anyhow::bail!("--levels: {other:?} is not a level (default, s, m, l)"),
        };
        keep[i] = true;
    }
    Ok(keep)
}

struct CliProgress {
    meter: Meter,
}

impl PreprocessProgress for CliProgress {
    fn begin(&self, total: usize) {
        self.meter.set(0, total);
    }
    fn photo(&self, done: usize, total: usize, name: &str, outcome: PhotoOutcome) {
        let note = match outcome {
            PhotoOutcome::Done => name.to_string(),
            PhotoOutcome::Skipped => format!("{name} (already done)"),
        };
        self.meter.bar.set_message(note);
        self.meter.set(done, total);
    }
    fn generator(&self, name: &str, p: GeneratorProgress) {
        self.meter.bar.set_message(format!(
            "{name}: crop {}/{}, prompts {}/{}",
            p.crop + 1,
            p.crops,
            p.batch,
            p.batches
        ));
    }
}

pub fn run(a: PreprocessArgs, quiet: bool) -> Result<()> {
    let mut options = PreprocessOptions {
        resolution: a.resolution,
        levels: parse_levels(&a.levels)?,
        force: a.force,
        max_pixels: a.max_pixels,
        ..Default::default()
    };
    options.generator.points_per_side = a.points_per_side;
    options.generator.crop_n_layers = a.crop_layers;
    let sam = match (&a.sam, &a.sam_encoder, &a.sam_decoder) {
        (Some(dir), _, _) => SamChoice::Folder(dir.clone()),
        (None, Some(e), Some(d)) => SamChoice::Files {
            encoder: e.clone(),
            decoder: d.clone(),
        },
        _ => SamChoice::Default,
    };
    let mut models = Models::open(&ModelChoice {
        sam,
        clip_image: a.clip_image.clone(),
        backend: a.backend,
    })?;
    if !quiet {
        eprintln!("{}", models.summary());
    }
    let meter = Meter::new(0, "photos", quiet);
    meter.stage("preprocess");
    let progress = CliProgress { meter };
    let report = preprocess_scene(
        &a.scene.inputs(),
        a.images.as_deref(),
        a.out.as_deref(),
        &mut models,
        &options,
        &progress,
    )
    .context("preprocess")?;
    progress.meter.finish();
    if a.json {
        super::emit(&serde_json::to_string_pretty(&report)?)?;
    }
    if !quiet {
        for w in &report.warnings {
            eprintln!("warning: {w}");
        }
        let m = report.run.masks_per_level;
        eprintln!(
            "{} photos: {} preprocessed, {} already done; masks default {} / s {} / m {} / l {}; \
             {:.2} s per photo (masks {:.2}, NMS {:.2}, CLIP {:.2})",
            report.run.photos,
            report.run.processed,
            report.run.skipped.len(),
            m[0],
            m[1],
            m[2],
            m[3],
            report.run.seconds_per_photo(),
            report.run.timings.masks / report.run.processed.max(1) as f64,
            report.run.timings.update / report.run.processed.max(1) as f64,
            report.run.timings.clip / report.run.processed.max(1) as f64,
        );
        eprintln!("language features written to {}", report.run.out.display());
    }
    Ok(())
}
