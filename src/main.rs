//! `lightsplat` command line: distill | select | segment | render.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use lightsplat::distill::{self, Ablation, DistillParams, Preset, Progress, Stage};
use lightsplat::eval::{self, EvalReport, Frames};
use lightsplat::field::{Field, FieldMeta};
use lightsplat::query::{self, SelectMode, DEFAULT_MULTI_DELTA};
use lightsplat::render::{Backend, CpuBackend};
use lightsplat::scene::{cameras, Camera, SceneSource};
use lightsplat::synth::{self, SynthPreset, SynthSpec};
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
    /// Write a synthetic benchmark scene with ground truth (upstream formats + gt/).
    Synth(SynthArgs),
    /// Score a field against a scene's ground truth (LERF-OVS 2D protocol, 3D IoU, semseg).
    Eval(EvalArgs),
    /// Distill with the full method and the paper's three ablations, evaluate each, compare.
    Ablate(AblateArgs),
    /// Measure distillation per stage, plain rendering, memory and select latency.
    Bench(BenchArgs),
    /// Encode text with the ONNX CLIP text encoder (prints JSON, or writes float32 .npy).
    Embed(EmbedArgs),
    /// Run the HTTP query server (scene upload, distillation job queue, text queries).
    Serve(ServeArgs),
}

#[derive(Args)]
struct ServeArgs {
    /// Address to listen on (port 0: any free port; the bound address is printed).
    #[arg(long, env = "LIGHTSPLAT_ADDR", default_value = "127.0.0.1:7878")]
    addr: String,
    /// Data directory: uploaded scenes, fields, job state.
    #[arg(long, env = "LIGHTSPLAT_DATA", default_value = "lightsplat-data")]
    data: PathBuf,
    /// ONNX text tower (default: LIGHTSPLAT_MODEL or the bundled test encoder).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Distillation worker threads.
    #[arg(long, env = "LIGHTSPLAT_WORKERS", default_value_t = 1)]
    workers: usize,
    /// Most jobs waiting for a worker; a full queue answers 429.
    #[arg(long, env = "LIGHTSPLAT_QUEUE", default_value_t = 16)]
    queue: usize,
    /// Largest upload in bytes.
    #[arg(long, env = "LIGHTSPLAT_MAX_UPLOAD", default_value_t = 8 << 30)]
    max_upload: u64,
    /// Most bytes an archive may unpack to.
    #[arg(long, env = "LIGHTSPLAT_MAX_UNPACKED", default_value_t = 32 << 30)]
    max_unpacked: u64,
    /// Most entries an archive may hold.
    #[arg(long, env = "LIGHTSPLAT_MAX_ENTRIES", default_value_t = 200_000)]
    max_entries: usize,
    /// File holding the bearer token required on every route but /healthz and /readyz.
    #[arg(long, env = "LIGHTSPLAT_API_KEY_FILE")]
    api_key_file: Option<PathBuf>,
    /// Allowed CORS origins, comma-separated (`*` for any); none by default.
    #[arg(long, env = "LIGHTSPLAT_CORS", value_delimiter = ',')]
    cors: Vec<String>,
    /// Per-request timeout in seconds (uploads included).
    #[arg(long, env = "LIGHTSPLAT_REQUEST_TIMEOUT", default_value_t = 3600)]
    request_timeout: u64,
    /// Preload the synthetic demo scene (id `demo`).
    #[arg(long)]
    demo: bool,
    /// Rasterizer: auto (a hardware GPU if there is one, else the CPU), gpu (any adapter,
    /// lavapipe included), cpu (the reference).
    #[arg(long, env = "LIGHTSPLAT_BACKEND", default_value = "auto", value_parser = |s: &str| s.parse::<lightsplat::render::BackendChoice>())]
    backend: lightsplat::render::BackendChoice,

    /// Testing knob: milliseconds each job waits before it starts.
    #[arg(
        long,
        env = "LIGHTSPLAT_JOB_DELAY_MS",
        default_value_t = 0,
        hide = true
    )]
    job_delay_ms: u64,
}

#[derive(Args)]
struct EmbedArgs {
    text: String,
    /// ONNX text tower (default: LIGHTSPLAT_MODEL or the bundled test encoder).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Write a float32 .npy of shape (D,) instead of printing JSON.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Where a query comes from: an embedding file or text through the encoder.
#[derive(Args)]
struct QuerySource {
    /// Query embedding: .npy float32 (D,) or .json list of numbers.
    #[arg(long, required_unless_present = "text", conflicts_with = "text")]
    embedding: Option<PathBuf>,
    /// Query text, encoded with the ONNX text encoder (--model).
    #[arg(long)]
    text: Option<String>,
    /// ONNX text tower for --text (default: LIGHTSPLAT_MODEL or the bundled test encoder).
    #[arg(long)]
    model: Option<PathBuf>,
}

fn open_encoder(model: Option<&Path>) -> Result<lightsplat::text::TextEncoder> {
    Ok(match model {
        Some(p) => lightsplat::text::TextEncoder::open(p)?,
        None => lightsplat::text::TextEncoder::open_default()?,
    })
}

impl QuerySource {
    /// The query embedding, checked against the scene's feature dimension.
    fn embedding(&self, scene_dim: usize) -> Result<Vec<f32>> {
        match (&self.embedding, &self.text) {
            (Some(path), _) => load_query(path),
            (None, Some(text)) => {
                let encoder = open_encoder(self.model.as_deref())?;
                encoder.check_dim(scene_dim)?;
                Ok(encoder.encode(text)?)
            }
            (None, None) => bail!("give --embedding FILE or --text TEXT"),
        }
    }
}

#[derive(Args)]
struct EvalArgs {
    scene: PathBuf,
    /// Field directory written by `distill`.
    #[arg(long)]
    field: PathBuf,
    /// Queries: JSON list of {text, embedding[, gt_objects]} (default: SCENE/gt/queries.json).
    #[arg(long)]
    queries: Option<PathBuf>,
    /// LERF-OVS labelme directory (label/<scene>/); frames are matched to the scene's cameras
    /// by name (or to --cameras), categories to query texts.
    #[arg(long)]
    labels: Option<PathBuf>,
    /// cameras.json holding the labelled frames' cameras (default: the scene's cameras).
    #[arg(long)]
    cameras: Option<PathBuf>,
    #[command(flatten)]
    query: QueryArgs,
    /// Write the full report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `--backend` of the commands that distill.
#[derive(Args)]
struct BackendArg {
    /// Rasterizer: auto (a hardware GPU if there is one, else the CPU), gpu (any adapter,
    /// lavapipe included), cpu (the reference).
    #[arg(long = "backend", value_name = "BACKEND", default_value = "auto", value_parser = |s: &str| s.parse::<lightsplat::render::BackendChoice>())]
    choice: lightsplat::render::BackendChoice,
}

#[derive(Args)]
struct AblateArgs {
    scene: PathBuf,
    /// Directory for the four fields (full, no-filter, no-semantic, no-geometric).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    params: ParamArgs,
    #[command(flatten)]
    backend: BackendArg,

    /// δ of the multi-mode evaluation (top1 is always evaluated too).
    #[arg(long, default_value_t = DEFAULT_MULTI_DELTA)]
    delta: f32,
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    /// Scene to measure (default: a synthetic `tiny` scene written to a temp dir).
    scene: Option<PathBuf>,
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// ONNX text tower for the text-query latency lines (default: LIGHTSPLAT_MODEL or the
    /// bundled test encoder).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The short query whose encoding latency is measured.
    #[arg(long, default_value = "a red coffee mug")]
    query: String,
    /// Encodings per latency figure.
    #[arg(long, default_value_t = 200)]
    text_runs: usize,
    /// Only measure text-query latency (no scene, no distillation).
    #[arg(long)]
    text_only: bool,
    /// Backends to measure side by side, comma-separated: cpu, gpu, auto.
    #[arg(long, value_delimiter = ',', default_value = "cpu", value_parser = |s: &str| s.parse::<lightsplat::render::BackendChoice>())]
    backend: Vec<lightsplat::render::BackendChoice>,
    #[command(flatten)]
    params: ParamArgs,
}

#[derive(Args)]
struct SynthArgs {
    /// Output scene directory.
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// tiny (seconds), lerf (~1M Gaussians, 150 views at 986x730), scannet, large (5M).
    #[arg(long, default_value = "tiny", value_parser = |s: &str| s.parse::<SynthPreset>())]
    preset: SynthPreset,
    /// Override the preset's Gaussian count.
    #[arg(long)]
    gaussians: Option<usize>,
    /// Override the preset's number of training views.
    #[arg(long)]
    views: Option<usize>,
    /// Override the image size, WIDTHxHEIGHT.
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// Skip rendering images/ (faster; nothing else needs them).
    #[arg(long)]
    no_images: bool,
    /// ONNX text tower whose embedding space the features speak (default: LIGHTSPLAT_MODEL or
    /// the bundled test encoder); query the scene with the same one.
    #[arg(long)]
    model: Option<PathBuf>,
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
struct DemoArgs {
    /// Where to write the scene and its field (default: a fresh temporary directory).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// ONNX text tower for the scene's features and the queries (default: LIGHTSPLAT_MODEL or
    /// the bundled test encoder).
    #[arg(long)]
    model: Option<PathBuf>,
}

#[derive(Args)]
struct DistillArgs {
    /// Scene directory (point_cloud.ply, cameras.json or sparse/0, language_features/).
    scene: PathBuf,
    /// Output directory for field.safetensors and meta.json.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    params: ParamArgs,
    #[command(flatten)]
    backend: BackendArg,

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

/// Distillation parameters: a preset and per-value overrides (distill, ablate, bench).
#[derive(Args)]
struct ParamArgs {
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
}

impl ParamArgs {
    fn params(&self) -> Result<DistillParams> {
        let mut p = DistillParams::preset(self.preset);
        p.contrib = self.contrib.unwrap_or(p.contrib);
        p.noise = self.noise.unwrap_or(p.noise);
        p.iou = self.iou.unwrap_or(p.iou);
        p.feat = self.feat.unwrap_or(p.feat);
        p.level = self.level;
        p.validate().map_err(anyhow::Error::msg)?;
        Ok(p)
    }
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
    #[command(flatten)]
    source: QuerySource,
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
    #[arg(long, required_unless_present = "classes", conflicts_with = "classes")]
    embeddings: Option<PathBuf>,
    /// Class names, comma-separated, encoded with the ONNX text encoder (--model).
    #[arg(long, value_delimiter = ',')]
    classes: Option<Vec<String>>,
    #[arg(long)]
    model: Option<PathBuf>,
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
    #[command(flatten)]
    source: QuerySource,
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
    let logs = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| filter.into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    // A server's log wants timestamps; a command's output does not.
    if matches!(cli.command, Command::Serve(_)) {
        logs.init();
    } else {
        logs.without_time().init();
    }
    let result = match cli.command {
        Command::Distill(a) => run_distill(a, cli.quiet),
        Command::Select(a) => run_select(a),
        Command::Segment(a) => run_segment(a, cli.quiet),
        Command::Render(a) => run_render(a, cli.quiet),
        Command::Demo(a) => run_demo(a),
        Command::Synth(a) => run_synth(a, cli.quiet),
        Command::Eval(a) => run_eval(a, cli.quiet),
        Command::Ablate(a) => run_ablate(a, cli.quiet),
        Command::Bench(a) => run_bench(a, cli.quiet),
        Command::Embed(a) => run_embed(a),
        Command::Serve(a) => lightsplat::server::run(lightsplat::server::ServeConfig {
            addr: a.addr,
            data: a.data,
            model: a.model,
            workers: a.workers,
            queue: a.queue,
            max_upload: a.max_upload,
            max_unpacked: a.max_unpacked,
            max_entries: a.max_entries,
            api_key_file: a.api_key_file,
            cors_origins: a.cors,
            request_timeout: std::time::Duration::from_secs(a.request_timeout.max(1)),
            demo: a.demo,
            backend: a.backend,
            job_delay: std::time::Duration::from_millis(a.job_delay_ms),
        }),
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
    let mut params = a.params.params()?;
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
    let backend = lightsplat::render::open_backend(a.backend.choice)?;
    if !quiet {
        eprintln!("rendering on {}", backend.name());
    }
    let progress = BarProgress::new(source.views.len(), quiet);
    let (field, report) =
        distill::distill(&source, &gaussians, backend.as_ref(), &params, &progress)?;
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
    let embedding = a.source.embedding(field.dim)?;
    let selection = query::select(&field, &embedding, a.query.mode())?;
    match a.format {
        SelectFormat::Json => {
            let out = serde_json::json!({
                "clusters": selection.clusters,
                "count": selection.indices.len(),
                "indices": selection.indices,
            });
            emit(&out.to_string())?;
        }
        SelectFormat::Indices => {
            let text: Vec<String> = selection.indices.iter().map(|i| i.to_string()).collect();
            emit(&text.join(" "))?;
        }
    }
    Ok(())
}

fn run_segment(a: SegmentArgs, quiet: bool) -> Result<()> {
    let (field, _) = Field::load(&a.field)?;
    let (classes, k) = match (&a.embeddings, &a.classes) {
        (Some(p), _) => query::read_embeddings(p)?,
        (None, Some(names)) => {
            let encoder = open_encoder(a.model.as_deref())?;
            encoder.check_dim(field.dim)?;
            let mut rows = Vec::new();
            for n in names {
                rows.extend(encoder.encode(n.trim())?);
            }
            (rows, names.len())
        }
        (None, None) => bail!("give --embeddings FILE or --classes a,b,c"),
    };
    let labels = query::segment(&field, &classes, k)?;
    util::write_npy(&a.out, &[labels.len() as u64], &labels)
        .with_context(|| format!("writing {}", a.out.display()))?;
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
    let embedding = a.source.embedding(field.dim)?;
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
    let encoder = open_encoder(a.model.as_deref())?;
    let spec = SynthSpec {
        images: false,
        dim: encoder.dim(),
        ..SynthSpec::preset(SynthPreset::Tiny, a.seed)
    };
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
    let params = DistillParams {
        noise: DEMO_NOISE,
        ..DistillParams::preset(Preset::Lerf)
    };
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
const DEMO_NOISE: u32 = 50;

fn run_synth(a: SynthArgs, quiet: bool) -> Result<()> {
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
    let encoder = open_encoder(a.model.as_deref())?;
    spec.dim = encoder.dim();
    let bar = BarProgress::new(spec.views, quiet);
    let progress = |stage: &str, done: usize, total: usize| {
        bar.bar.set_prefix(stage.to_string());
        bar.bar.set_length(total as u64);
        bar.bar.set_position(done as u64);
    };
    let summary = synth::generate(&a.out, &spec, &encoder, &progress)?;
    bar.bar.finish_and_clear();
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

fn eval_queries(scene: &Path, explicit: Option<&Path>) -> Result<Vec<eval::EvalQuery>> {
    let path = explicit
        .map(Path::to_path_buf)
        .unwrap_or_else(|| scene.join("gt/queries.json"));
    if !path.is_file() {
        bail!(
            "no queries: {} does not exist (pass --queries FILE)",
            path.display()
        );
    }
    Ok(eval::read_queries(&path)?)
}

fn print_eval(name: &str, r: &EvalReport) {
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
    println!(
        "{name:<14} mIoU2D {:>5.1}  mAcc@.25 {:>5.1}  ({} pairs)  mIoU3D {:>5}  semseg mIoU {:>5} mAcc {:>5}  select median {:.3} ms p99 {:.3} ms",
        r.selection_2d.miou,
        r.selection_2d.macc_25,
        r.selection_2d.pairs,
        opt(r.miou_3d),
        opt(r.semseg.as_ref().map(|s| s.miou)),
        opt(r.semseg.as_ref().map(|s| s.macc)),
        r.select_median_ms,
        r.select_p99_ms
    );
}

fn run_eval(a: EvalArgs, quiet: bool) -> Result<()> {
    let (field, meta) = Field::load(&a.field)?;
    let (source, gaussians) = eval::open_scene(&a.scene)?;
    meta.check_scene(&source.ply_path, gaussians.len())?;
    let queries = eval_queries(&a.scene, a.queries.as_deref())?;
    let frames = match &a.labels {
        Some(dir) => Frames::Labelme {
            dir: dir.clone(),
            cameras: match &a.cameras {
                Some(p) => cameras::read_cameras_json(p)?,
                None => source.views.iter().map(|v| v.camera.clone()).collect(),
            },
        },
        None => Frames::SceneTest,
    };
    let report = eval::evaluate(
        &a.scene,
        &field,
        &gaussians,
        &queries,
        &frames,
        a.query.mode(),
    )?;
    if !quiet {
        println!(
            "{:<16} {:>7} {:>9} {:>7} {:>7}",
            "query", "IoU2D", "selected", "IoU3D", "clusters"
        );
        for q in &report.queries {
            let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
            println!(
                "{:<16} {:>7} {:>9} {:>7} {:>7}",
                q.text,
                f(q.iou_2d),
                q.selected,
                f(q.iou_3d),
                q.clusters
            );
        }
        if let Some(s) = &report.semseg {
            println!(
                "semantic segmentation ({} classes present): mIoU {:.1}, mAcc {:.1}",
                s.per_class.len(),
                s.miou,
                s.macc
            );
        }
    }
    print_eval("total", &report);
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_vec_pretty(&report)?)?;
    }
    Ok(())
}

fn run_ablate(a: AblateArgs, quiet: bool) -> Result<()> {
    let (source, gaussians) = eval::open_scene(&a.scene)?;
    let queries = eval_queries(&a.scene, None)?;
    let base = a.params.params()?;
    let variants = [
        ("full", Ablation::None),
        ("no-filter", Ablation::NoFilter),
        ("no-semantic", Ablation::NoSemantic),
        ("no-geometric", Ablation::NoGeometric),
    ];
    let mut rows = Vec::new();
    let backend = lightsplat::render::open_backend(a.backend.choice)?;
    for (name, ablation) in variants {
        let params = DistillParams { ablation, ..base };
        let progress = BarProgress::new(source.views.len(), quiet);
        let (field, report) =
            distill::distill(&source, &gaussians, backend.as_ref(), &params, &progress)?;
        progress.bar.finish_and_clear();
        let meta = FieldMeta::describe(&source, gaussians.len(), &field, report.clone())?;
        field.save(&a.out.join(name), &meta)?;
        // Both selection rules: top1 (OpenGaussian protocol) and multi (within δ of the best).
        let scene_eval = |mode| {
            eval::evaluate(
                &a.scene,
                &field,
                &gaussians,
                &queries,
                &Frames::SceneTest,
                mode,
            )
        };
        let top1 = scene_eval(SelectMode::Top1)?;
        let multi = scene_eval(SelectMode::Multi { delta: a.delta })?;
        if !quiet {
            eprintln!(
                "{name}: {} clusters, distilled in {:.2}s",
                report.counts.clusters, report.timings.total
            );
        }
        rows.push((name, report, top1, multi));
    }
    println!(
        "{:<13} {:>8} {:>9} | {:>6} {:>6} {:>6} | {:>6} {:>6} {:>6} | {:>6} {:>6}",
        "variant",
        "clusters",
        "distill s",
        "top1",
        "mAcc",
        "3D",
        "multi",
        "mAcc",
        "3D",
        "semseg",
        "semAcc"
    );
    for (name, report, t, m) in &rows {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        println!(
            "{:<13} {:>8} {:>9.2} | {:>6.1} {:>6.1} {:>6} | {:>6.1} {:>6.1} {:>6} | {:>6} {:>6}",
            name,
            report.counts.clusters,
            report.timings.total,
            t.selection_2d.miou,
            t.selection_2d.macc_25,
            f(t.miou_3d),
            m.selection_2d.miou,
            m.selection_2d.macc_25,
            f(m.miou_3d),
            f(t.semseg.as_ref().map(|s| s.miou)),
            f(t.semseg.as_ref().map(|s| s.macc)),
        );
    }
    println!(
        "(2D: LERF-OVS protocol, mIoU and mAcc@0.25 over (frame, query) pairs at the held-out views; 3D: mean IoU over Gaussians; multi δ = {})",
        a.delta
    );
    if let Some(p) = &a.json {
        let out: Vec<_> = rows
            .iter()
            .map(|(n, r, t, m)| serde_json::json!({"variant": n, "distill": r, "eval_top1": t, "eval_multi": m}))
            .collect();
        std::fs::write(p, serde_json::to_vec_pretty(&out)?)?;
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return 0.0;
    }
    v[v.len() / 2]
}

/// Median and p99 (nearest rank) of `runs` timings of `f`, in ms.
fn latency_ms(runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let t = std::time::Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let p99 = lightsplat::eval::metrics::percentile(&times, 99.0).unwrap_or(0.0);
    Ok((median(times), p99))
}

/// Latency of one short text query through the encoder: uncached (the tokenizer and the ONNX
/// session every time), uncached fed padded to 77 tokens (what a fixed-length export costs),
/// and cached (a repeated query).
fn bench_text(model: Option<&Path>, query: &str, runs: usize) -> Result<()> {
    use lightsplat::text::{TextEncoder, TextEncoderOptions};
    let path = match model {
        Some(p) => p.to_path_buf(),
        None => lightsplat::text::default_model_path(),
    };
    let encoder = TextEncoder::open(&path)?;
    let padded = TextEncoder::with_options(
        &path,
        &TextEncoderOptions {
            pad_to_context: true,
            ..TextEncoderOptions::default()
        },
    )?;
    let tokens = encoder.tokenize(query).len();
    // Warm-up: the first runs allocate ONNX Runtime's arenas.
    for _ in 0..5 {
        encoder.encode_uncached(query)?;
        padded.encode_uncached(query)?;
    }
    let (um, up) = latency_ms(runs, || {
        std::hint::black_box(encoder.encode_uncached(query)?);
        Ok(())
    })?;
    let (pm, pp) = latency_ms(runs, || {
        std::hint::black_box(padded.encode_uncached(query)?);
        Ok(())
    })?;
    encoder.encode(query)?;
    let (cm, cp) = latency_ms(runs.max(1000), || {
        std::hint::black_box(encoder.encode(query)?);
        Ok(())
    })?;
    println!(
        "text query {query:?} ({tokens} tokens), {} (dim {}, {}), {} intra-op threads, {runs} runs:",
        path.display(),
        encoder.dim(),
        match encoder.sequence_length() {
            lightsplat::text::SequenceLength::Variable => "variable length".to_string(),
            lightsplat::text::SequenceLength::Fixed(n) => format!("fixed length {n}"),
        },
        TextEncoderOptions::default().intra_threads
    );
    println!("  uncached, ids up to EOT    median {um:>8.4} ms, p99 {up:>8.4} ms");
    println!(
        "  uncached, padded to 77     median {pm:>8.4} ms, p99 {pp:>8.4} ms  ({:.1}x the EOT feed)",
        pm / um.max(1e-9)
    );
    println!("  cached                     median {cm:>8.4} ms, p99 {cp:>8.4} ms");
    Ok(())
}

fn run_bench(a: BenchArgs, quiet: bool) -> Result<()> {
    if a.text_only {
        return bench_text(a.model.as_deref(), &a.query, a.text_runs);
    }
    let scene = match a.scene {
        Some(s) => s,
        None => {
            let dir = std::env::temp_dir().join(format!("lightsplat-bench-{}", std::process::id()));
            let encoder = open_encoder(None)?;
            let spec = SynthSpec {
                images: false,
                dim: encoder.dim(),
                ..SynthSpec::preset(SynthPreset::Tiny, 0)
            };
            synth::generate(&dir, &spec, &encoder, &|_, _, _| {})?;
            eprintln!(
                "no scene given: measuring a synthetic tiny scene at {}",
                dir.display()
            );
            dir
        }
    };
    let source = SceneSource::open(&scene)?;
    let plain_g = source.load_gaussians(true)?;
    let gaussians = source.load_gaussians(false)?;
    let params = a.params.params()?;
    // The plain render needs only the cameras, not the mask maps.
    let cameras: Vec<Camera> = source.views.iter().map(|v| v.mask_camera()).collect();
    struct Row {
        name: String,
        total: f64,
        render_inject: f64,
        filter: f64,
        cluster: f64,
        plain_alpha: f64,
        plain_rgb: Option<f64>,
        peak_rss: f64,
        clusters: usize,
    }
    let mut rows: Vec<Row> = Vec::new();
    let mut last = None;
    for &choice in &a.backend {
        let backend = lightsplat::render::open_backend(choice)?;
        let (mut total, mut render_inject, mut filter, mut cluster, mut plain_a, mut plain_rgb) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for run in 0..a.runs.max(1) {
            let progress = BarProgress::new(source.views.len(), quiet);
            let (field, report) =
                distill::distill(&source, &gaussians, backend.as_ref(), &params, &progress)?;
            progress.bar.finish_and_clear();
            // Plain renders of every view: the alpha of all Gaussians on this backend, and (CPU
            // only; the GPU backend renders colour on the CPU) the RGB image.
            let t = std::time::Instant::now();
            for camera in &cameras {
                std::hint::black_box(backend.alpha(&gaussians, camera, None)?);
            }
            plain_a.push(t.elapsed().as_secs_f64());
            if choice == lightsplat::render::BackendChoice::Cpu {
                let t = std::time::Instant::now();
                for camera in &cameras {
                    std::hint::black_box(CpuBackend.rgb(&plain_g, camera, [0.0; 3])?);
                }
                plain_rgb.push(t.elapsed().as_secs_f64());
            }
            total.push(report.timings.total);
            render_inject.push(report.timings.render_inject);
            filter.push(report.timings.filter);
            cluster.push(report.timings.cluster);
            if !quiet {
                eprintln!(
                    "{} run {}: distill {:.3}s, plain alpha render {:.3}s",
                    backend.name(),
                    run + 1,
                    report.timings.total,
                    plain_a[run]
                );
            }
            last = Some((field, report));
        }
        let clusters = last.as_ref().map(|(f, _)| f.n_clusters()).unwrap_or(0);
        rows.push(Row {
            name: backend.name(),
            total: median(total),
            render_inject: median(render_inject),
            filter: median(filter),
            cluster: median(cluster),
            plain_alpha: median(plain_a),
            plain_rgb: (!plain_rgb.is_empty()).then(|| median(plain_rgb)),
            peak_rss: util::peak_rss_bytes().unwrap_or(0) as f64 / 1048576.0,
            clusters,
        });
    }
    let Some((field, report)) = last else {
        bail!("no run")
    };
    // Select latency over random unit queries of the scene's dimension.
    let mut rng_state = 0x9E3779B97F4A7C15u64;
    let mut next = || {
        rng_state ^= rng_state << 13;
        rng_state ^= rng_state >> 7;
        rng_state ^= rng_state << 17;
        (rng_state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    let mut times = Vec::new();
    if field.cluster_sizes.iter().any(|&s| s > 0) {
        for _ in 0..2000 {
            let q: Vec<f32> = (0..field.dim).map(|_| next()).collect();
            let t = std::time::Instant::now();
            std::hint::black_box(query::select(&field, &q, SelectMode::Top1)?);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    let p99 = times.get(times.len() * 99 / 100).copied().unwrap_or(0.0);
    let c = &report.counts;
    println!(
        "scene: {} ({} Gaussians, {} views at {}x{}); medians over {} runs",
        scene.display(),
        c.gaussians,
        c.views,
        cameras[0].width,
        cameras[0].height,
        a.runs.max(1)
    );
    type Cell = fn(&Row) -> String;
    let table: [(&str, Cell); 11] = [
        ("backend", |r| r.name.chars().take(29).collect()),
        ("distill total, s", |r| format!("{:.3}", r.total)),
        ("  render+inject, s", |r| format!("{:.3}", r.render_inject)),
        ("  filter+assign, s", |r| format!("{:.3}", r.filter)),
        ("  cluster, s", |r| format!("{:.3}", r.cluster)),
        ("plain alpha render, all views, s", |r| {
            format!("{:.3}", r.plain_alpha)
        }),
        ("ratio distill / plain alpha", |r| {
            format!("{:.2}", r.total / r.plain_alpha.max(1e-9))
        }),
        ("plain RGB render, all views, s", |r| {
            r.plain_rgb.map(|v| format!("{v:.3}")).unwrap_or("-".into())
        }),
        ("ratio distill / plain RGB", |r| {
            r.plain_rgb
                .map(|v| format!("{:.2}", r.total / v.max(1e-9)))
                .unwrap_or("-".into())
        }),
        ("clusters", |r| r.clusters.to_string()),
        ("peak RSS so far, MiB", |r| format!("{:.1}", r.peak_rss)),
    ];
    for (label, cell) in table {
        let cells: String = rows.iter().map(|r| format!("{:>30}", cell(r))).collect();
        println!("  {label:<32}{cells}");
    }
    println!(
        "  resident field         {:>9.3} bytes per Gaussian ({} bytes, {} clusters)",
        field.resident_bytes() as f64 / c.gaussians.max(1) as f64,
        field.resident_bytes(),
        field.n_clusters()
    );
    println!(
        "  select latency         median {:.4} ms, p99 {:.4} ms over {} queries",
        median(times.clone()),
        p99,
        times.len()
    );
    bench_text(a.model.as_deref(), &a.query, a.text_runs)
}

fn run_embed(a: EmbedArgs) -> Result<()> {
    let encoder = open_encoder(a.model.as_deref())?;
    let v = encoder.encode(&a.text)?;
    match &a.out {
        Some(path) => util::write_npy(path, &[v.len() as u64], &v)?,
        None => emit(&serde_json::to_string(&v)?)?,
    }
    Ok(())
}

/// Prints a result line on stdout; a closed pipe (`| head`) is not an error.
fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|_| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}
