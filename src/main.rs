//! `lightsplat` command line: distill | select | segment | render.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use lightsplat::distill::{self, Ablation, DistillParams, Preset, Progress, Stage};
use lightsplat::field::{Field, FieldMeta};
use lightsplat::query::{self, SelectMode, DEFAULT_MULTI_DELTA};
use lightsplat::render::{Backend, CpuBackend};
use lightsplat::scene::{cameras, Camera, SceneSource};
use lightsplat::toy::{self, ToySpec};
use lightsplat::util;

#[derive(Parser)]
#[command(
    name = "lightsplat",
    version,
    about = "Training-free open-vocabulary 3D Gaussian Splatting (LightSplat)"
)]
struct Cli {
    /// Only errors on stderr (no progress, no summaries).
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Distill a scene directory into a cluster-id field (field.safetensors + meta.json).
    Distill(DistillArgs),
    /// Select the Gaussians matching a query embedding.
    Select(SelectArgs),
    /// Label every Gaussian with the most similar of K class embeddings; writes an int32 .npy.
    Segment(SegmentArgs),
    /// Render a selection's mask (accumulated alpha) from a camera to PNG.
    Render(RenderArgs),
    /// Build a small constructed scene, distill it, and answer a query per object.
    Demo(DemoArgs),
}

#[derive(Args)]
struct DemoArgs {
    /// Where to write the scene and its field (default: a fresh temporary directory).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Args)]
struct DistillArgs {
    /// Scene directory (point_cloud.ply, cameras.json or sparse/0, language_features/).
    scene: PathBuf,
    /// Output directory for field.safetensors and meta.json.
    #[arg(long)]
    out: PathBuf,
    /// Dataset preset for (contrib, noise, iou, feat).
    #[arg(long, default_value = "lerf", value_parser = parse_preset)]
    preset: Preset,
    /// τ_contrib: minimum α·T for a Gaussian to join a mask.
    #[arg(long)]
    contrib: Option<f32>,
    /// τ_noise: minimum Gaussians for a mask to be kept.
    #[arg(long)]
    noise: Option<u32>,
    /// τ_IoU: minimum 3D IoU for an edge between two masks.
    #[arg(long)]
    iou: Option<f32>,
    /// τ_feat: minimum CLIP cosine for an edge between two masks.
    #[arg(long)]
    feat: Option<f32>,
    /// LangSplat mask level (0 default, 1 small, 2 medium, 3 large).
    #[arg(long, default_value_t = 3)]
    level: usize,
    /// Ablation: keep every mask (no 3D-aware filtering).
    #[arg(long, conflicts_with_all = ["no_semantic", "no_geometric"])]
    no_filter: bool,
    /// Ablation: edges by 3D IoU only.
    #[arg(long, conflicts_with = "no_geometric")]
    no_semantic: bool,
    /// Ablation: edges by CLIP cosine only.
    #[arg(long)]
    no_geometric: bool,
    /// Print the distillation report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum ModeArg {
    Top1,
    Multi,
}

#[derive(Args)]
struct QueryArgs {
    /// Selection rule: the best cluster (top1) or every cluster within --delta of it (multi).
    #[arg(long, value_enum, default_value = "top1")]
    mode: ModeArg,
    /// δ of the multi mode (cosine below the best cluster's).
    #[arg(long, default_value_t = DEFAULT_MULTI_DELTA)]
    delta: f32,
}

impl QueryArgs {
    fn mode(&self) -> SelectMode {
        match self.mode {
            ModeArg::Top1 => SelectMode::Top1,
            ModeArg::Multi => SelectMode::Multi { delta: self.delta },
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum SelectFormat {
    Json,
    Indices,
}

#[derive(Args)]
struct SelectArgs {
    /// Field directory written by `distill`.
    field: PathBuf,
    /// Query embedding: .npy float32 (D,) or .json list of numbers.
    #[arg(long)]
    embedding: PathBuf,
    #[command(flatten)]
    query: QueryArgs,
    /// json: {clusters, count, indices}; indices: whitespace-separated Gaussian indices.
    #[arg(long, value_enum, default_value = "json")]
    format: SelectFormat,
}

#[derive(Args)]
struct SegmentArgs {
    field: PathBuf,
    /// Class embeddings: .npy float32 (K, D) or .json list of lists.
    #[arg(long)]
    embeddings: PathBuf,
    /// Output .npy (int32 per Gaussian, class index or -1).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct RenderArgs {
    field: PathBuf,
    /// The scene the field was distilled from (its PLY and cameras).
    #[arg(long)]
    scene: PathBuf,
    #[arg(long)]
    embedding: PathBuf,
    /// Camera name (image name without extension).
    #[arg(long)]
    camera: String,
    /// Take the camera from this cameras.json instead of the scene's (e.g. held-out test views).
    #[arg(long)]
    cameras: Option<PathBuf>,
    #[command(flatten)]
    query: QueryArgs,
    /// Write a binary mask (alpha > threshold) instead of the alpha itself.
    #[arg(long)]
    threshold: Option<f32>,
    #[arg(long)]
    out: PathBuf,
}

fn parse_preset(s: &str) -> Result<Preset, String> {
    s.parse()
}

fn main() {
    let cli = Cli::parse();
    let filter = if cli.quiet {
        "error"
    } else {
        "warn,lightsplat=info"
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| filter.into()),
        )
        .with_writer(std::io::stderr)
        .without_time()
        .init();
    let result = match cli.command {
        Command::Distill(a) => run_distill(a, cli.quiet),
        Command::Select(a) => run_select(a),
        Command::Segment(a) => run_segment(a, cli.quiet),
        Command::Render(a) => run_render(a, cli.quiet),
        Command::Demo(a) => run_demo(a),
    };
    if let Err(e) = result {
        // Typed errors already print their source in their message; add only causes not yet said.
        let mut message = e.to_string();
        for cause in e.chain().skip(1) {
            let text = cause.to_string();
            if !message.contains(&text) {
                message = format!("{message}: {text}");
            }
        }
        eprintln!("error: {message}");
        std::process::exit(1);
    }
}

/// A progress bar on a terminal, nothing otherwise.
struct BarProgress {
    bar: ProgressBar,
}

impl BarProgress {
    fn new(total: usize, quiet: bool) -> Self {
        let bar = ProgressBar::new(total as u64);
        if quiet || !std::io::stderr().is_terminal() {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>8} [{bar:30}] {pos}/{len} views {msg} ({elapsed})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        BarProgress { bar }
    }
}

impl Progress for BarProgress {
    fn stage(&self, stage: Stage) {
        self.bar.set_prefix(match stage {
            Stage::Inject => "inject",
            Stage::Cluster => "cluster",
        });
    }
    fn view_done(&self, done: usize, _total: usize, name: &str) {
        self.bar.set_position(done as u64);
        self.bar.set_message(name.to_string());
    }
}

fn run_distill(a: DistillArgs, quiet: bool) -> Result<()> {
    let mut params = DistillParams::preset(a.preset);
    if let Some(v) = a.contrib {
        params.contrib = v;
    }
    if let Some(v) = a.noise {
        params.noise = v;
    }
    if let Some(v) = a.iou {
        params.iou = v;
    }
    if let Some(v) = a.feat {
        params.feat = v;
    }
    params.level = a.level;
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

    let source = SceneSource::open(&a.scene)?;
    if !quiet {
        eprintln!("{}", source.report.summary());
    }
    let gaussians = source.load_gaussians(false)?;
    let backend = CpuBackend;
    let progress = BarProgress::new(source.views.len(), quiet);
    let (field, report) = distill::distill(&source, &gaussians, &backend, &params, &progress)?;
    progress.bar.finish_and_clear();

    let meta = FieldMeta::describe(&source, gaussians.len(), &field, report.clone())?;
    field.save(&a.out, &meta)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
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
            util::peak_rss_bytes().map(|b| format!("{:.1} MiB", b as f64 / 1048576.0)).unwrap_or_else(|| "n/a".into())
        );
        eprintln!("field written to {}", a.out.display());
    }
    Ok(())
}

fn load_query(path: &Path) -> Result<Vec<f32>> {
    let (rows, k) = query::read_embeddings(path)?;
    if k != 1 {
        bail!("{}: expected one embedding, found {k}", path.display());
    }
    Ok(rows)
}

fn run_select(a: SelectArgs) -> Result<()> {
    let (field, _) = Field::load(&a.field)?;
    let embedding = load_query(&a.embedding)?;
    let selection = query::select(&field, &embedding, a.query.mode())?;
    match a.format {
        SelectFormat::Json => {
            let out = serde_json::json!({
                "clusters": selection.clusters,
                "count": selection.indices.len(),
                "indices": selection.indices,
            });
            println!("{out}");
        }
        SelectFormat::Indices => {
            let text: Vec<String> = selection.indices.iter().map(|i| i.to_string()).collect();
            println!("{}", text.join(" "));
        }
    }
    Ok(())
}

fn run_segment(a: SegmentArgs, quiet: bool) -> Result<()> {
    let (field, _) = Field::load(&a.field)?;
    let (classes, k) = query::read_embeddings(&a.embeddings)?;
    let labels = query::segment(&field, &classes, k)?;
    write_npy_i32(&a.out, &labels).with_context(|| format!("writing {}", a.out.display()))?;
    if !quiet {
        let mut counts = vec![0usize; k];
        for &l in &labels {
            if l >= 0 {
                counts[l as usize] += 1;
            }
        }
        eprintln!(
            "labels for {} Gaussians written to {}; per class: {counts:?}",
            labels.len(),
            a.out.display()
        );
    }
    Ok(())
}

fn write_npy_i32(path: &Path, values: &[i32]) -> Result<()> {
    use npyz::WriterBuilder;
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&[values.len() as u64])
        .writer(file)
        .begin_nd()?;
    w.extend(values.iter().copied())?;
    w.finish()?;
    Ok(())
}

fn find_camera(a: &RenderArgs, source: &SceneSource) -> Result<Camera> {
    let list: Vec<Camera> = match &a.cameras {
        Some(p) => cameras::read_cameras_json(p)?,
        None => source.views.iter().map(|v| v.camera.clone()).collect(),
    };
    match list.iter().find(|c| c.name == a.camera) {
        Some(c) => Ok(c.clone()),
        None => {
            let names: Vec<&str> = list.iter().map(|c| c.name.as_str()).take(10).collect();
            bail!(
                "no camera named {:?}; known cameras include: {}",
                a.camera,
                names.join(", ")
            )
        }
    }
}

fn run_render(a: RenderArgs, quiet: bool) -> Result<()> {
    let (field, meta) = Field::load(&a.field)?;
    let source = SceneSource::open(&a.scene)?;
    let gaussians = source.load_gaussians(false)?;
    meta.check_scene(&source.ply_path, gaussians.len())?;
    let camera = find_camera(&a, &source)?;
    let embedding = load_query(&a.embedding)?;
    let selection = query::select(&field, &embedding, a.query.mode())?;
    let alpha = query::render_selection(&CpuBackend, &gaussians, &camera, &selection)?;
    let image: Vec<f32> = match a.threshold {
        Some(t) => alpha
            .iter()
            .map(|&v| if v > t { 1.0 } else { 0.0 })
            .collect(),
        None => alpha,
    };
    util::write_gray_png(&a.out, camera.width, camera.height, &image)?;
    if !quiet {
        eprintln!(
            "{} Gaussians in {} clusters rendered from {} ({}x{}) with {}; written to {}",
            selection.indices.len(),
            selection.clusters.len(),
            camera.name,
            camera.width,
            camera.height,
            CpuBackend.name(),
            a.out.display()
        );
    }
    Ok(())
}

fn run_demo(a: DemoArgs) -> Result<()> {
    let root = match a.out {
        Some(p) => p,
        None => std::env::temp_dir().join(format!("lightsplat-demo-{}", std::process::id())),
    };
    let scene_dir = root.join("scene");
    let field_dir = root.join("field");
    let spec = ToySpec {
        seed: a.seed,
        ..ToySpec::default()
    };
    println!(
        "1. writing a constructed scene ({} spheres on a floor, {} views at {}x{}) to {}",
        spec.objects,
        spec.views,
        spec.width,
        spec.height,
        scene_dir.display()
    );
    let truth = toy::write_toy_scene(&scene_dir, &spec)?;
    println!("2. distilling it (preset lerf, noise lowered to 50 for this small scene)");
    let source = SceneSource::open(&scene_dir)?;
    let gaussians = source.load_gaussians(false)?;
    let params = DistillParams {
        noise: 50,
        ..DistillParams::preset(Preset::Lerf)
    };
    let (field, report) =
        distill::distill(&source, &gaussians, &CpuBackend, &params, &distill::Silent)?;
    let meta = FieldMeta::describe(&source, gaussians.len(), &field, report.clone())?;
    field.save(&field_dir, &meta)?;
    let c = &report.counts;
    println!(
        "   {} Gaussians, {} masks kept of {}, {} clusters, {} Gaussians assigned, {:.3}s",
        c.gaussians,
        c.masks_kept,
        c.masks_with_gaussians,
        c.clusters,
        c.gaussians_assigned,
        report.timings.total
    );
    println!("3. querying each object by its feature prototype (top1):");
    let dim = truth.dim;
    for object in 0..=spec.objects {
        let q = &truth.prototypes[object * dim..(object + 1) * dim];
        let sel = query::select(&field, q, SelectMode::Top1)?;
        let hits = sel
            .indices
            .iter()
            .filter(|&&i| truth.object_of_gaussian[i as usize] == object as u32)
            .count();
        let total = truth
            .object_of_gaussian
            .iter()
            .filter(|&&o| o == object as u32)
            .count();
        let name = if object == 0 {
            "floor".to_string()
        } else {
            format!("sphere {object}")
        };
        println!(
            "   {name:<9} -> cluster {:>3} (cos {:.3}): {} Gaussians selected, precision {:.3}, recall {:.3}",
            sel.clusters[0].id,
            sel.clusters[0].score,
            sel.indices.len(),
            hits as f64 / sel.indices.len().max(1) as f64,
            hits as f64 / total.max(1) as f64
        );
    }
    println!(
        "field written to {} (field.safetensors + meta.json)",
        field_dir.display()
    );
    Ok(())
}
