//! Scoring fields: `eval` (one field against a scene's ground truth) and `ablate` (the full
//! method and the paper's three ablations, each distilled and scored).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::Args;

use lightsplat_bench::eval::{self, EvalReport, Frames};
use lightsplat_core::distill::{self, Ablation, DistillOverrides, DistillParams};
use lightsplat_core::field::{Field, FieldMeta};
use lightsplat_core::params::{Method, Refinements};
use lightsplat_core::query::{SelectMode, DEFAULT_MULTI_DELTA};
use lightsplat_core::render::BackendOption;
use lightsplat_core::scene::cameras;

use super::{Meter, NegativesArgs, QueryArgs, SceneArgs};

#[derive(Args)]
pub struct EvalArgs {
    /// Field directory written by `distill`.
    pub field: PathBuf,
    /// The scene the field was distilled from, with its ground truth (gt/).
    #[command(flatten)]
    pub scene: SceneArgs,
    /// The older spelling `eval SCENE --field FIELD`, refused: the field comes first.
    #[arg(
        long = "field",
        value_name = "FIELD",
        hide = true,
        value_parser = field_comes_first
    )]
    pub old_field: Option<PathBuf>,
    /// Queries: JSON list of {text, embedding[, gt_objects]} (default: gt/queries.json of the
    /// scene or data folder).
    #[arg(long)]
    pub queries: Option<PathBuf>,
    /// LERF-OVS labelme directory (label/<scene>/); frames are matched to the scene's cameras
    /// by name (or to --label-cameras), categories to query texts.
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// cameras.json holding the labelled frames' cameras (default: the scene's cameras).
    #[arg(long, value_name = "FILE")]
    pub label_cameras: Option<PathBuf>,
    #[command(flatten)]
    pub query: QueryArgs,
    #[command(flatten)]
    pub negatives: NegativesArgs,
    /// ONNX text tower for --negatives (default: LIGHTSPLAT_MODEL, an installed CLIP, or the
    /// bundled test encoder: the one `synth` uses by default).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// Print the full report as JSON on stdout (the tables go to stderr).
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct AblateArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Directory for the variants' fields, one folder each (table4: full, no-filter,
    /// no-semantic, no-geometric; refinements: paper, refined, no-<name>, with-<name>).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub params: DistillOverrides,
    #[command(flatten)]
    pub backend: BackendOption,

    /// Which variants: table4 (the full method and the paper's three ablations, on top of
    /// --method), refinements (paper, refined, and refined without each refinement) or
    /// methods (paper, refined, and refined-coverage: refined before whole-object completion).
    #[arg(long, value_enum, default_value_t = AblationSet::Table4)]
    pub set: AblationSet,
    /// δ of the multi-mode evaluation (top1 is always evaluated too).
    #[arg(long, default_value_t = DEFAULT_MULTI_DELTA)]
    pub delta: f32,
    /// Evaluate every variant's selections by relevancy against these negatives.
    #[command(flatten)]
    pub negatives: NegativesArgs,
    /// ONNX text tower for --negatives (default: LIGHTSPLAT_MODEL, an installed CLIP, or the
    /// bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// Print every variant's distillation report and evaluations as JSON on stdout (the table
    /// goes to stderr).
    #[arg(long)]
    pub json: bool,
}

/// `eval SCENE --field FIELD` (the older order) cannot be read as the new one, so it is refused
/// with the new form rather than taking the scene for the field.
fn field_comes_first(_: &str) -> Result<PathBuf, String> {
    Err("eval takes the field first: lightsplat eval FIELD SCENE".into())
}

/// The variants `ablate` distills.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AblationSet {
    /// full, no-filter, no-semantic, no-geometric (the paper's Table 4).
    Table4,
    /// paper, refined, and refined without each refinement (docs/refined-method.md).
    Refinements,
    /// paper, refined, and refined-coverage (`--with coverage --without whole`).
    Methods,
}

/// Where human-readable tables go: stdout, or stderr when stdout carries JSON.
fn table_out(json: bool) -> Box<dyn std::io::Write> {
    if json {
        Box::new(std::io::stderr())
    } else {
        Box::new(std::io::stdout())
    }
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

fn print_eval(out: &mut dyn std::io::Write, name: &str, r: &EvalReport) -> Result<()> {
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
    writeln!(
        out,
        "{name:<14} mIoU2D {:>5.1}  mAcc@.25 {:>5.1}  ({} pairs)  mIoU3D {:>5}  recall3D {:>5}  precision3D {:>5}  semseg mIoU {:>5} mAcc {:>5}  select median {:.3} ms p99 {:.3} ms",
        r.selection_2d.miou,
        r.selection_2d.macc_25,
        r.selection_2d.pairs,
        opt(r.miou_3d),
        opt(r.recall_3d),
        opt(r.precision_3d),
        opt(r.semseg.as_ref().map(|s| s.miou)),
        opt(r.semseg.as_ref().map(|s| s.macc)),
        r.select_median_ms,
        r.select_p99_ms
    )?;
    if let Some(c) = &r.coverage {
        writeln!(
            out,
            "coverage: {:.1} % of the objects' Gaussians in a cluster, {:.1} % of each object in its main cluster (mean), {:.1} % of the floaters in a cluster",
            c.objects, c.whole, c.floaters
        )?;
    }
    Ok(())
}

pub fn run(a: EvalArgs, quiet: bool) -> Result<()> {
    let (field, meta) = Field::load(&a.field)?;
    let source = a.scene.open(quiet)?;
    let gaussians = source.load_gaussians(false)?;
    meta.check_scene(&source.ply_path, gaussians.len())?;
    let truth = a.scene.truth_root()?;
    let queries = eval_queries(&truth, a.queries.as_deref())?;
    let frames = match &a.labels {
        Some(dir) => Frames::Labelme {
            dir: dir.clone(),
            cameras: match &a.label_cameras {
                Some(p) => cameras::read_cameras_json(p)?,
                None => source.views.iter().map(|v| v.camera.clone()).collect(),
            },
        },
        None => Frames::SceneTest,
    };
    let negatives = a.negatives.encode(a.encoder.as_deref(), field.dim)?;
    let meter = Meter::new(0, "frames", quiet);
    meter.stage("evaluate");
    let report = eval::evaluate_with_progress(
        &truth,
        &field,
        &gaussians,
        &queries,
        &frames,
        eval::Selector {
            mode: a.query.mode(),
            negatives: negatives.as_ref(),
        },
        &|done, total| meter.set(done, total),
    )?;
    meter.finish();
    let mut out = table_out(a.json);
    if !quiet {
        writeln!(
            out,
            "{:<16} {:>7} {:>9} {:>7} {:>7} {:>7} {:>7}",
            "query", "IoU2D", "selected", "IoU3D", "recall", "precis", "clusters"
        )?;
        for q in &report.queries {
            let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
            writeln!(
                out,
                "{:<16} {:>7} {:>9} {:>7} {:>7} {:>7} {:>7}",
                q.text,
                f(q.iou_2d),
                q.selected,
                f(q.iou_3d),
                f(q.recall_3d),
                f(q.precision_3d),
                q.clusters
            )?;
        }
        if let Some(s) = &report.semseg {
            writeln!(
                out,
                "semantic segmentation ({} classes present): mIoU {:.1}, mAcc {:.1}",
                s.per_class.len(),
                s.miou,
                s.macc
            )?;
        }
    }
    print_eval(&mut out, "total", &report)?;
    if a.json {
        super::emit(&serde_json::to_string_pretty(&report)?)?;
    }
    Ok(())
}

pub fn ablate(a: AblateArgs, quiet: bool) -> Result<()> {
    let source = a.scene.open(quiet)?;
    let gaussians = source.load_gaussians(false)?;
    let truth = a.scene.truth_root()?;
    let queries = eval_queries(&truth, None)?;
    let base = a.params.resolve().map_err(anyhow::Error::msg)?;
    let variants: Vec<(String, DistillParams)> = match a.set {
        AblationSet::Table4 => [
            ("full", Ablation::None),
            ("no-filter", Ablation::NoFilter),
            ("no-semantic", Ablation::NoSemantic),
            ("no-geometric", Ablation::NoGeometric),
        ]
        .into_iter()
        .map(|(name, ablation)| (name.to_string(), DistillParams { ablation, ..base }))
        .collect(),
        AblationSet::Refinements | AblationSet::Methods => {
            let mut v = vec![
                (
                    "paper".to_string(),
                    DistillParams {
                        refine: Refinements::default(),
                        ..base
                    },
                ),
                (
                    "refined".to_string(),
                    DistillParams {
                        refine: Refinements::REFINED,
                        ..base
                    },
                ),
            ];
            if a.set == AblationSet::Methods {
                // The refined method before whole-object completion (docs/whole-objects.md).
                let refine = Refinements::resolve(Method::Refined, Some("coverage"), Some("whole"))
                    .map_err(anyhow::Error::msg)?;
                v.push((
                    "refined-coverage".to_string(),
                    DistillParams { refine, ..base },
                ));
            }
            // Each refinement of `refined` switched off, each one it leaves out switched on.
            let ablated: &[&str] = match a.set {
                AblationSet::Refinements => &Refinements::NAMES,
                _ => &[],
            };
            for &name in ablated {
                let on = Refinements::REFINED.get(name) == Some(true);
                let (with, without, label) = if on {
                    (None, Some(name), format!("no-{name}"))
                } else {
                    (Some(name), None, format!("with-{name}"))
                };
                let refine = Refinements::resolve(Method::Refined, with, without)
                    .map_err(anyhow::Error::msg)?;
                v.push((label, DistillParams { refine, ..base }));
            }
            v
        }
    };
    let negatives = a
        .negatives
        .encode(a.encoder.as_deref(), source.feature_dim)?;
    let mut rows = Vec::new();
    let backend = lightsplat_gpu::open_backend(a.backend.choice)?;
    for (name, params) in &variants {
        let name = name.as_str();
        let progress = Meter::new(source.views.len(), "views", quiet);
        let (field, report) =
            distill::distill(&source, &gaussians, backend.as_ref(), params, &progress)?;
        progress.finish();
        let meta = FieldMeta::describe(&source, gaussians.len(), &field, report.clone())?;
        field.save(&a.out.join(name), &meta)?;
        // Both selection rules: top1 (OpenGaussian protocol) and multi (within δ of the best).
        let scene_eval = |mode: SelectMode| {
            let meter = Meter::new(0, "frames", quiet);
            meter.stage(&format!("eval {name}"));
            let r = eval::evaluate_with_progress(
                &truth,
                &field,
                &gaussians,
                &queries,
                &Frames::SceneTest,
                eval::Selector {
                    mode,
                    negatives: negatives.as_ref(),
                },
                &|done, total| meter.set(done, total),
            );
            meter.finish();
            r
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
    let mut out = table_out(a.json);
    writeln!(
        out,
        "{:<16} {:>8} {:>6} {:>6} {:>6} {:>9} | {:>6} {:>6} {:>6} | {:>6} {:>6} {:>6} {:>6} {:>6} | {:>6} {:>6}",
        "variant",
        "clusters",
        "cover%",
        "whole",
        "float",
        "distill s",
        "top1",
        "mAcc",
        "3D",
        "multi",
        "mAcc",
        "3D",
        "recall",
        "precis",
        "semseg",
        "semAcc"
    )?;
    for (name, report, t, m) in &rows {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        writeln!(
            out,
            "{:<16} {:>8} {:>6.1} {:>6} {:>6} {:>9.2} | {:>6.1} {:>6.1} {:>6} | {:>6.1} {:>6.1} {:>6} {:>6} {:>6} | {:>6} {:>6}",
            name,
            report.counts.clusters,
            100.0 * report.counts.gaussians_assigned as f64
                / report.counts.gaussians.max(1) as f64,
            f(m.coverage.map(|c| c.whole)),
            f(m.coverage.map(|c| c.floaters)),
            report.timings.total,
            t.selection_2d.miou,
            t.selection_2d.macc_25,
            f(t.miou_3d),
            m.selection_2d.miou,
            m.selection_2d.macc_25,
            f(m.miou_3d),
            f(m.recall_3d),
            f(m.precision_3d),
            f(t.semseg.as_ref().map(|s| s.miou)),
            f(t.semseg.as_ref().map(|s| s.macc)),
        )?;
    }
    writeln!(
        out,
        "(2D: LERF-OVS protocol, mIoU and mAcc@0.25 over (frame, query) pairs at the held-out views; 3D: mean IoU over Gaussians, recall and precision over the queries' objects' Gaussians; whole: mean share of an object in its main cluster; float: share of the floaters in a cluster; multi δ = {}{})",
        a.delta,
        negatives
            .as_ref()
            .map(|n| format!("; ranked by relevancy against {}", n.names.join(", ")))
            .unwrap_or_default()
    )?;
    if a.json {
        let report: Vec<_> = rows
            .iter()
            .map(|(n, r, t, m)| serde_json::json!({"variant": n, "distill": r, "eval_top1": t, "eval_multi": m}))
            .collect();
        super::emit(&serde_json::to_string_pretty(&report)?)?;
    }
    Ok(())
}
