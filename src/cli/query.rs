//! Answering from a field: `select`, `segment`, `render`, and `embed` (text → embedding).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};

use lightsplat_core::field::Field;
use lightsplat_core::query::{self, Asked};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{cameras, Camera, SceneSource};

use super::{
    emit, emit_bytes, open_encoder, segment_classes, NegativesArgs, QueryArgs, QuerySource,
    SceneArgs,
};

/// What `select` writes: the HTTP API's selection formats less the two that need the scene
/// (png is `render`, ply is `export --as selection`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SelectFormat {
    Json,
    Indices,
    U32,
    Bitmask,
}

#[derive(Args)]
pub struct SelectArgs {
    /// Field directory written by `distill`.
    pub field: PathBuf,
    #[command(flatten)]
    pub source: QuerySource,
    #[command(flatten)]
    pub query: QueryArgs,
    #[command(flatten)]
    pub negatives: NegativesArgs,
    /// json: {clusters, count, gaussians, indices, encoder}; indices: whitespace-separated
    /// Gaussian indices; u32: little-endian u32 per index; bitmask: one bit per Gaussian (bit
    /// i%8 of byte i/8). The HTTP API's formats; its other two need the scene: the rendered
    /// mask (png) is `lightsplat render`, the selection as PLY `lightsplat export --as
    /// selection`, with the same selection options.
    #[arg(long, value_enum, default_value_t = SelectFormat::Json)]
    pub format: SelectFormat,
    /// Write the answer here instead of stdout (binary formats need a file or a pipe).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

pub fn select(a: SelectArgs, quiet: bool) -> Result<()> {
    let (field, meta) = Field::load(&a.field)?;
    let answer = a.source.select(
        &field,
        meta.feature_encoder.as_ref(),
        a.query.mode(),
        &a.negatives,
        quiet,
    )?;
    let selection = &answer.value;
    let bytes = match a.format {
        SelectFormat::Json => {
            let mut text = serde_json::json!({
                "clusters": selection.clusters,
                "count": selection.indices.len(),
                "gaussians": field.n_gaussians(),
                "indices": selection.indices,
                "encoder": answer.encoder.as_ref().map(|e| serde_json::json!({"name": e.name, "dim": e.dim})),
                "match": answer.match_test.is_none_or(|m| m.matched),
                "best_score": answer.match_test.map(|m| m.best_score),
                "match_score": answer.match_test.and_then(|m| m.score),
            })
            .to_string();
            text.push('\n');
            text.into_bytes()
        }
        SelectFormat::Indices => {
            let mut text = selection.indices_text();
            text.push('\n');
            text.into_bytes()
        }
        SelectFormat::U32 => selection.u32_le(),
        SelectFormat::Bitmask => selection.bitmask(field.n_gaussians()),
    };
    match &a.out {
        Some(path) => {
            std::fs::write(path, &bytes).with_context(|| format!("writing {}", path.display()))?
        }
        None => {
            if matches!(a.format, SelectFormat::U32 | SelectFormat::Bitmask)
                && std::io::IsTerminal::is_terminal(&std::io::stdout())
            {
                bail!(
                    "--format {} is binary: give --out FILE or pipe stdout",
                    a.format
                        .to_possible_value()
                        .map(|v| v.get_name().to_string())
                        .unwrap_or_default()
                );
            }
            emit_bytes(&bytes)?
        }
    }
    a.source.refuse_unmatched(&answer)
}

#[derive(Args)]
pub struct SegmentArgs {
    /// Field directory written by `distill`.
    pub field: PathBuf,
    /// Class embeddings: .npy float32/float64 (K, D) or .json list of lists.
    #[arg(
        long,
        value_name = "FILE",
        alias = "embeddings",
        required_unless_present = "classes",
        conflicts_with = "classes"
    )]
    pub class_embeddings: Option<PathBuf>,
    /// Class names, comma-separated, encoded with the ONNX text encoder (--encoder).
    #[arg(long, value_delimiter = ',')]
    pub classes: Option<Vec<String>>,
    /// ONNX text tower for --classes (default: LIGHTSPLAT_MODEL, an installed CLIP, or the
    /// bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// Refuse instead of warning when the encoder is not the scene's or no class scores
    /// plausibly (see select --strict).
    #[arg(long)]
    pub strict: bool,
    /// Label every clustered Gaussian with its most similar class. By default a cluster keeps
    /// its class only when it stands out for it as a matching query's best cluster does (the
    /// "no match" test), and the others are none (65535): `--classes chair,table` does not
    /// call the floor a chair.
    #[arg(long)]
    pub label_all: bool,
    /// Output .npy: one uint16 label per Gaussian, the class index, 65535 for none (the
    /// server's format=u16 type).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn segment(a: SegmentArgs, quiet: bool) -> Result<()> {
    let (field, meta) = Field::load(&a.field)?;
    let scene = meta.feature_encoder.as_ref();
    let model = a.encoder.as_deref();
    let (labels, k) = match (&a.class_embeddings, &a.classes) {
        (Some(p), _) => {
            let (rows, k) = query::read_embeddings(p)?;
            if k == 0 || rows.len() % k != 0 {
                bail!("{}: no class embeddings", p.display());
            }
            let classes: Vec<Asked> = rows.chunks(rows.len() / k).map(Asked::Embedding).collect();
            let labels =
                segment_classes(&field, scene, &classes, model, a.label_all, a.strict, quiet)?;
            (labels, k)
        }
        (None, Some(names)) => {
            let classes: Vec<Asked> = names.iter().map(|n| Asked::Text(n.trim())).collect();
            let labels =
                segment_classes(&field, scene, &classes, model, a.label_all, a.strict, quiet)?;
            (labels, names.len())
        }
        (None, None) => bail!("give --class-embeddings FILE or --classes a,b,c"),
    };
    let labels = query::labels_u16(&labels);
    lightsplat_core::npy::write(&a.out, &[labels.len() as u64], &labels)?;
    if !quiet {
        let mut counts = vec![0usize; k];
        for &l in &labels {
            if let Some(c) = counts.get_mut(l as usize) {
                *c += 1;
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

#[derive(Args)]
#[command(mut_arg("cameras", |a| {
    a.value_name("FILE").help(
        "Take --camera from this cameras.json instead of the scene's cameras (e.g. the \
         held-out views of gt/test_cameras.json)",
    )
}))]
pub struct RenderArgs {
    /// Field directory written by `distill` (or by an `edit`, whose PLY is then --ply).
    pub field: PathBuf,
    /// The scene the field was distilled from (its PLY and cameras).
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Query embedding: .npy float32/float64 (D,) or (1, D), or .json list of numbers.
    #[arg(long, required_unless_present_any = ["text", "rgb"], conflicts_with_all = ["text", "rgb"])]
    pub embedding: Option<PathBuf>,
    /// Query text, encoded with the ONNX text encoder (--encoder).
    #[arg(long, conflicts_with = "rgb")]
    pub text: Option<String>,
    /// ONNX text tower for --text (default: LIGHTSPLAT_MODEL, an installed CLIP, or the
    /// bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// Refuse instead of warning when the query's encoder is not the scene's (see select).
    #[arg(long)]
    pub strict: bool,
    /// Render the best clusters even when the query matches nothing (see select).
    #[arg(long)]
    pub always_select: bool,
    /// Write the plain RGB render of the scene (no selection).
    #[arg(long, conflicts_with_all = ["overlay", "threshold"])]
    pub rgb: bool,
    /// Camera name (image name without extension).
    #[arg(long)]
    pub camera: String,
    /// Render at this fraction of the camera's resolution (e.g. 0.25 for a preview).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    #[command(flatten)]
    pub query: QueryArgs,
    #[command(flatten)]
    pub negatives: NegativesArgs,
    /// Write a binary mask (alpha > threshold) instead of the alpha itself.
    #[arg(long, conflicts_with = "overlay")]
    pub threshold: Option<f32>,
    /// Write the RGB render with the selection tinted red instead of the mask.
    #[arg(long)]
    pub overlay: bool,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

fn find_camera(a: &RenderArgs, source: &SceneSource) -> Result<Camera> {
    let list: Vec<Camera> = match &a.scene.cameras {
        Some(p) => cameras::read_cameras_json(p)?,
        None => source.views.iter().map(|v| v.camera.clone()).collect(),
    };
    if !(a.scale.is_finite() && a.scale > 0.0 && a.scale <= 4.0) {
        bail!("--scale must be in (0, 4], got {}", a.scale);
    }
    match list.iter().find(|c| c.name == a.camera) {
        Some(c) if a.scale == 1.0 => Ok(c.clone()),
        Some(c) => {
            let size = |v: u32| ((v as f64 * a.scale).round() as u32).max(1);
            Ok(c.resized(size(c.width), size(c.height)))
        }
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

pub fn render(a: RenderArgs, quiet: bool) -> Result<()> {
    let (field, meta) = Field::load(&a.field)?;
    if a.scene.folder().is_none() && a.scene.source.is_none() && a.scene.model_path.is_none() {
        bail!(
            "render needs the scene the field was distilled from: SCENE (after FIELD) or -s DATA \
             -m MODEL, with --ply FILE to render another PLY (an edit's)"
        );
    }
    // --cameras names where --camera is looked up, not the cameras the scene is joined with.
    let mut inputs = a.scene.inputs();
    inputs.cameras = None;
    let source = SceneSource::open_inputs(&inputs)?;
    let gaussians = source.load_gaussians(false)?;
    meta.check_scene(&source.ply_path, gaussians.len())?;
    let camera = find_camera(&a, &source)?;
    if a.rgb {
        let coloured = source.load_gaussians(true)?;
        let rgb = CpuBackend.rgb(&coloured, &camera, [0.0; 3])?;
        lightsplat_core::image::write_rgb_png(&a.out, camera.width, camera.height, &rgb)
            .with_context(|| format!("writing {}", a.out.display()))?;
        if !quiet {
            eprintln!(
                "{} Gaussians rendered from {} ({}x{}); written to {}",
                coloured.len(),
                camera.name,
                camera.width,
                camera.height,
                a.out.display()
            );
        }
        return Ok(());
    }
    let query_source = QuerySource {
        embedding: a.embedding.clone(),
        text: a.text.clone(),
        encoder: a.encoder.clone(),
        strict: a.strict,
        always_select: a.always_select,
    };
    let answer = query_source.select(
        &field,
        meta.feature_encoder.as_ref(),
        a.query.mode(),
        &a.negatives,
        quiet,
    )?;
    let selection = &answer.value;
    let alpha = query::render_selection(&CpuBackend, &gaussians, &camera, selection)?;
    if a.overlay {
        let coloured = source.load_gaussians(true)?;
        let rgb = CpuBackend.rgb(&coloured, &camera, [0.0; 3])?;
        lightsplat_core::image::write_rgb_png(
            &a.out,
            camera.width,
            camera.height,
            &query::overlay(&rgb, &alpha),
        )
        .with_context(|| format!("writing {}", a.out.display()))?;
    } else {
        let image: Vec<f32> = match a.threshold {
            Some(t) => alpha
                .iter()
                .map(|&v| if v > t { 1.0 } else { 0.0 })
                .collect(),
            None => alpha,
        };
        lightsplat_core::image::write_gray_png(&a.out, camera.width, camera.height, &image)
            .with_context(|| format!("writing {}", a.out.display()))?;
    }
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
    query_source.refuse_unmatched(&answer)
}

#[derive(Args)]
pub struct EmbedArgs {
    /// The text to encode.
    pub text: String,
    /// ONNX text tower (default: LIGHTSPLAT_MODEL, an installed CLIP, or the bundled test
    /// encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// Write a float32 .npy of shape (D,) instead of printing JSON.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn embed(a: EmbedArgs) -> Result<()> {
    let encoder = open_encoder(a.encoder.as_deref())?;
    let v = encoder.encode(&a.text)?;
    match &a.out {
        Some(path) => lightsplat_core::npy::write(path, &[v.len() as u64], &v)?,
        None => emit(&serde_json::to_string(&v)?)?,
    }
    Ok(())
}
