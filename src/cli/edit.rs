//! `edit` (operations on a selection → an edited PLY and its field) and `export` (the scene
//! with labels, in segmentation colours, or the selection alone).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};

use lightsplat_core::cancel::Cancel;
use lightsplat_core::edit::{self, Op, Plan, QueryLeaf, SelectionExpr, SelectorInputs};
use lightsplat_core::field::{Field, FieldMeta};
use lightsplat_core::query::{self, labels_u16};
use lightsplat_core::scene::ply::PlyStream;
use lightsplat_core::scene::SceneInputs;
use lightsplat_core::stats::peak_rss_text;

use super::{segment_text, text_embedding, NoMatch, QueryArgs};

/// Where the scene's PLY is: a folder, LangSplat's two, or the file. The scene arguments of
/// [`super::SceneArgs`], spelled the same, less the cameras and features an edit does not read.
#[derive(Args, Clone, Debug)]
pub struct PlyArgs {
    /// The scene folder the field was distilled from (its point cloud is what is written).
    #[arg(value_name = "SCENE", conflicts_with_all = ["scene_flag", "source", "model_path", "ply"])]
    pub scene: Option<PathBuf>,
    /// The scene folder, the older spelling of the positional SCENE.
    #[arg(
        long = "scene",
        value_name = "DIR",
        hide = true,
        conflicts_with_all = ["source", "model_path", "ply"]
    )]
    pub scene_flag: Option<PathBuf>,
    /// The scene's data folder (LangSplat -s), with --model-path.
    #[arg(
        short = 's',
        long = "source",
        value_name = "DATA",
        requires = "model_path"
    )]
    pub source: Option<PathBuf>,
    /// The scene's 3DGS model folder (LangSplat -m).
    #[arg(short = 'm', long = "model-path", value_name = "MODEL")]
    pub model_path: Option<PathBuf>,
    /// The PLY itself (e.g. an earlier edit's output, with that edit's field).
    #[arg(long, value_name = "FILE")]
    pub ply: Option<PathBuf>,
}

impl PlyArgs {
    fn ply(&self) -> Result<PathBuf> {
        if let Some(p) = &self.ply {
            return Ok(p.clone());
        }
        let inputs = match (
            self.scene.as_ref().or(self.scene_flag.as_ref()),
            &self.model_path,
        ) {
            (Some(dir), _) => SceneInputs::folder(dir),
            (None, Some(_)) => SceneInputs {
                source: self.source.clone(),
                model: self.model_path.clone(),
                ..Default::default()
            },
            (None, None) => {
                bail!("give the scene: SCENE (after FIELD), -s DATA -m MODEL, or --ply FILE")
            }
        };
        // Only the PLY is needed: find it the way distill does, without joining the views.
        let folders: Vec<&PathBuf> = [&inputs.model, &inputs.source]
            .into_iter()
            .flatten()
            .collect();
        for d in folders {
            if let Ok(p) = lightsplat_core::scene::ply::find_point_cloud(d) {
                return Ok(p);
            }
        }
        Ok(inputs.resolve()?.ply)
    }
}

/// What to select: a text or an embedding (through the field's clusters), cluster ids, or
/// Gaussian indices; optionally dilated, cut to a box or sphere, less other texts, shrunk; or
/// any selection expression (--select).
#[derive(Args, Clone, Debug)]
pub struct SelectionArgs {
    /// Select by text (encoded with --encoder).
    #[arg(long, conflicts_with_all = ["embedding", "clusters", "indices", "select"])]
    pub text: Option<String>,
    /// Select by an embedding: .npy (D,) / (1, D) or .json list.
    #[arg(long, conflicts_with_all = ["clusters", "indices", "select"])]
    pub embedding: Option<PathBuf>,
    /// Select these cluster ids (comma-separated).
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["indices", "select"])]
    pub clusters: Option<Vec<u16>>,
    /// Select the Gaussian indices in this file: whitespace-separated text (`lightsplat select
    /// --format indices`) or little-endian u32 (.u32).
    #[arg(long, value_name = "FILE", conflicts_with = "select")]
    pub indices: Option<PathBuf>,
    /// A selection expression in JSON (the HTTP edit body's `selection`), or @FILE holding
    /// one: leaves {"text": T, "mode", "delta"}, {"embedding": [..]}, {"clusters": [..]},
    /// {"indices": [..]}, {"box": {"min": [x,y,z], "max": [x,y,z]}}, {"sphere": {"centre":
    /// [x,y,z], "radius": r}}, combined by {"union": [..]}, {"intersection": [..]},
    /// {"difference": [a, b]}, {"grow": {"radius": r, "of": ..}}, {"shrink": {"radius": r,
    /// "of": ..}}. A text leaf without a mode takes --mode/--delta.
    #[arg(
        long,
        value_name = "JSON|@FILE",
        conflicts_with_all = ["dilate", "within_box", "within_sphere", "minus_text", "shrink"]
    )]
    pub select: Option<String>,
    /// ONNX text tower for --text (and, on export, for the class names; default:
    /// LIGHTSPLAT_MODEL, an installed CLIP, or the bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    #[command(flatten)]
    pub query: QueryArgs,
    /// Add every Gaussian within this distance (world units) of a selected one.
    #[arg(long, value_name = "RADIUS")]
    pub dilate: Option<f32>,
    /// Keep only the selected Gaussians whose centre is in this box (bounds included), or
    /// select the box alone.
    #[arg(
        long = "box",
        value_name = "MINX,MINY,MINZ,MAXX,MAXY,MAXZ",
        allow_hyphen_values = true
    )]
    pub within_box: Option<String>,
    /// Keep only the selected Gaussians whose centre is within R of X,Y,Z, or select the
    /// sphere alone.
    #[arg(long = "sphere", value_name = "X,Y,Z,R", allow_hyphen_values = true)]
    pub within_sphere: Option<String>,
    /// Take away what this text selects (repeat for more; each with --mode/--delta), after
    /// --dilate, --box and --sphere.
    #[arg(long, value_name = "TEXT")]
    pub minus_text: Vec<String>,
    /// Last, drop every selected Gaussian with an unselected one within RADIUS (an erosion:
    /// trims a selection's fringe).
    #[arg(long, value_name = "RADIUS")]
    pub shrink: Option<f32>,
    /// Refuse instead of warning when a text query's encoder is not the scene's.
    #[arg(long)]
    pub strict: bool,
    /// Select a text's best clusters even when it matches nothing in the scene. By default
    /// such a text selects nothing (it adds nothing to a union, takes nothing from a
    /// difference), and a selection left empty by it exits with status 3.
    #[arg(long)]
    pub always_select: bool,
}

/// `N` comma-separated numbers (whether they mean anything is the selection's check).
fn numbers<const N: usize>(flag: &str, s: &str) -> Result<[f32; N]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        bail!("{flag}: expected {N} comma-separated numbers, got {s:?}");
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p
            .parse()
            .with_context(|| format!("{flag}: {p:?} is not a number"))?;
    }
    Ok(out)
}

fn read_indices(path: &Path) -> Result<Vec<u32>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if path.extension().and_then(|e| e.to_str()) == Some("u32") {
        if bytes.len() % 4 != 0 {
            bail!(
                "{}: {} bytes is not a whole number of u32",
                path.display(),
                bytes.len()
            );
        }
        return Ok(bytes
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect());
    }
    String::from_utf8_lossy(&bytes)
        .split_whitespace()
        .map(|t| {
            t.parse::<u32>()
                .with_context(|| format!("{}: {t:?} is not an index", path.display()))
        })
        .collect()
}

impl SelectionArgs {
    fn given(&self) -> bool {
        self.text.is_some()
            || self.embedding.is_some()
            || self.clusters.is_some()
            || self.indices.is_some()
            || self.select.is_some()
            || self.within_box.is_some()
            || self.within_sphere.is_some()
    }

    /// The selection as one expression: `--select`'s, or the flags'
    /// `((LEAF grown by --dilate) ∩ BOX ∩ SPHERE) − (MINUS-TEXT ∪ …)`, shrunk by --shrink.
    fn expr(&self) -> Result<SelectionExpr> {
        if let Some(s) = &self.select {
            let json = match s.strip_prefix('@') {
                Some(path) => std::fs::read_to_string(path)
                    .with_context(|| format!("--select: reading {path}"))?,
                None => s.clone(),
            };
            let expr: SelectionExpr =
                serde_json::from_str(&json).map_err(|e| anyhow::anyhow!("--select: {e}"))?;
            let expr = expr.with_default_mode(self.query.edit_mode());
            expr.check()?;
            return Ok(expr);
        }
        let mode = Some(self.query.edit_mode());
        let leaf = match (&self.text, &self.embedding, &self.clusters, &self.indices) {
            (Some(text), _, _, _) => Some(SelectionExpr::Query {
                query: QueryLeaf::Text(text.clone()),
                mode,
            }),
            (None, Some(path), _, _) => {
                let (rows, k) = query::read_embeddings(path)?;
                if k != 1 {
                    bail!("{}: expected one embedding, found {k}", path.display());
                }
                Some(SelectionExpr::Query {
                    query: QueryLeaf::Embedding(rows),
                    mode,
                })
            }
            (None, None, Some(ids), _) => Some(SelectionExpr::Clusters(ids.clone())),
            (None, None, None, Some(path)) => Some(SelectionExpr::Indices(read_indices(path)?)),
            _ => None,
        };
        let leaf = match (leaf, self.dilate) {
            (Some(l), Some(radius)) => Some(SelectionExpr::Grow {
                radius,
                of: Box::new(l),
            }),
            (None, Some(_)) => bail!(
                "--dilate grows a selection: give --text, --embedding, --clusters or --indices"
            ),
            (l, None) => l,
        };
        let mut all: Vec<SelectionExpr> = leaf.into_iter().collect();
        if let Some(b) = &self.within_box {
            let b = numbers::<6>("--box", b)?;
            all.push(SelectionExpr::Box {
                min: [b[0], b[1], b[2]],
                max: [b[3], b[4], b[5]],
            });
        }
        if let Some(s) = &self.within_sphere {
            let s = numbers::<4>("--sphere", s)?;
            all.push(SelectionExpr::Sphere {
                centre: [s[0], s[1], s[2]],
                radius: s[3],
            });
        }
        let mut expr = match all.len() {
            0 => bail!(
                "give a selection: --text, --embedding, --clusters, --indices, --box, --sphere \
                 or --select"
            ),
            1 => all.remove(0),
            _ => SelectionExpr::Intersection(all),
        };
        if !self.minus_text.is_empty() {
            let minus: Vec<SelectionExpr> = self
                .minus_text
                .iter()
                .map(|t| SelectionExpr::Query {
                    query: QueryLeaf::Text(t.clone()),
                    mode,
                })
                .collect();
            let minus = match <[SelectionExpr; 1]>::try_from(minus) {
                Ok([one]) => one,
                Err(many) => SelectionExpr::Union(many),
            };
            expr = SelectionExpr::Difference(Box::new(expr), Box::new(minus));
        }
        if let Some(radius) = self.shrink {
            expr = SelectionExpr::Shrink {
                radius,
                of: Box::new(expr),
            };
        }
        // Meaningless numbers refused before the field and the scene are read.
        expr.check()?;
        Ok(expr)
    }

    /// The selection `expr` as a flag per Gaussian: every text leaf embedded through the one
    /// text path ([`text_embedding`], which says each one's warning).
    fn mask(
        &self,
        expr: &SelectionExpr,
        field: &Field,
        meta: &FieldMeta,
        positions: Option<&[[f32; 3]]>,
        quiet: bool,
    ) -> Result<Vec<bool>> {
        // Each text leaf's embedding, and whether it names anything in the scene.
        let mut embeddings = Vec::new();
        let mut matched = Vec::new();
        let mut unmatched: Option<NoMatch> = None;
        for leaf in expr.query_leaves() {
            match leaf {
                QueryLeaf::Text(text) => {
                    let (embedding, verdict) = text_embedding(
                        field,
                        meta.feature_encoder.as_ref(),
                        text,
                        self.encoder.as_deref(),
                        self.strict,
                        quiet,
                    )?;
                    let refusal = NoMatch::of(verdict.as_ref(), &format!("{text:?}"))
                        .filter(|_| !self.always_select);
                    matched.push(refusal.is_none());
                    if let Some(r) = refusal {
                        if !quiet {
                            eprintln!("{r}: it selects nothing here");
                        }
                        unmatched.get_or_insert(r);
                    } else {
                        embeddings.push(embedding);
                    }
                }
                QueryLeaf::Embedding(e) => {
                    matched.push(true);
                    embeddings.push(e.clone());
                }
            }
        }
        let expr = expr.without_unmatched(&matched);
        let inputs = SelectorInputs {
            embeddings: &embeddings,
            positions,
            default_mode: self.query.edit_mode(),
        };
        let mask = edit::evaluate(field, &expr, &inputs, &Cancel::never())?;
        match unmatched {
            // Nothing left to edit because a text named nothing: say that, not "empty".
            Some(r) if !mask.contains(&true) => Err(r.into()),
            _ => Ok(mask),
        }
    }
}

#[derive(Args)]
pub struct EditArgs {
    /// Field directory written by `distill` (or an earlier `edit`'s --field-out).
    pub field: PathBuf,
    #[command(flatten)]
    pub scene: PlyArgs,
    #[command(flatten)]
    pub selection: SelectionArgs,
    /// An operation, in order (repeat): remove, extract, opacity=F, recolor=#rrggbb[,BANDS],
    /// tint=#rrggbb,AMOUNT, translate=X,Y,Z, rotate=X,Y,Z,DEGREES or rotate=q:W,X,Y,Z,
    /// scale=F (enlarge=F).
    #[arg(long = "op", value_name = "OP", required = true)]
    pub ops: Vec<String>,
    /// The edited PLY (the input's properties and order, untouched Gaussians bit for bit).
    #[arg(long)]
    pub out: PathBuf,
    /// Where the edited scene's field goes (ids follow the surviving Gaussians), for render
    /// (`lightsplat render FIELD_OUT SCENE --ply OUT`), select and edit on the edit (default:
    /// OUT with .field instead of .ply).
    #[arg(long, value_name = "DIR")]
    pub field_out: Option<PathBuf>,
}

fn field_dir_for(out: &Path) -> PathBuf {
    out.with_extension("field")
}

pub fn edit_scene(a: EditArgs, quiet: bool) -> Result<()> {
    let started = Instant::now();
    let ops: Vec<Op> = a
        .ops
        .iter()
        .map(|s| s.parse::<Op>())
        .collect::<Result<_, _>>()?;
    let expr = a.selection.expr()?;
    let (field, meta) = Field::load(&a.field)?;
    let ply = a.scene.ply()?;
    let stream = PlyStream::open(&ply)?;
    meta.check_scene(&ply, stream.count())?;
    // Positions only where needed (a centroid, a box, a grow); the PLY is streamed when written.
    let positions = if Plan::needs_positions(&ops) || expr.needs_positions() {
        Some(stream.positions(&Cancel::never())?)
    } else {
        None
    };
    let mask = a
        .selection
        .mask(&expr, &field, &meta, positions.as_deref(), quiet)?;
    let selected = mask.iter().filter(|&&m| m).count();
    let plan = Plan::new(&mask, &ops, positions.as_deref())?;
    drop(positions);
    let summary = edit::write_edited(&ply, &plan, &a.out, &Cancel::never())?;
    let field_out = a.field_out.clone().unwrap_or_else(|| field_dir_for(&a.out));
    let edited_field = field.subset(&plan.keep);
    let edited_meta = meta.for_edited_ply(&a.out, edited_field.n_gaussians())?;
    edited_field.save(&field_out, &edited_meta)?;
    if !quiet {
        eprintln!(
            "{selected} of {} Gaussians selected; {} written ({} edited), {:.1} MB to {} in {:.2}s (peak RSS {}); its field: {}",
            summary.input,
            summary.written,
            summary.edited,
            summary.bytes as f64 / 1e6,
            a.out.display(),
            started.elapsed().as_secs_f64(),
            peak_rss_text(),
            field_out.display()
        );
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum ExportKind {
    /// The scene with `cluster_id` and `label` vertex properties (ushort, 65535 = none).
    Labels,
    /// The scene painted one colour per class (with --classes/--class-embeddings) or per
    /// cluster.
    #[value(alias = "colours")]
    Colors,
    /// The selected Gaussians alone.
    Selection,
}

#[derive(Args)]
pub struct ExportArgs {
    /// Field directory written by `distill`.
    pub field: PathBuf,
    #[command(flatten)]
    pub scene: PlyArgs,
    /// What to write.
    #[arg(long = "as", value_enum)]
    pub kind: ExportKind,
    /// Class names for labels/colors (comma-separated; encoded with --encoder).
    #[arg(long, value_delimiter = ',', conflicts_with = "class_embeddings")]
    pub classes: Option<Vec<String>>,
    /// Class embeddings for labels/colors: .npy (K, D) or .json list of lists.
    #[arg(long, value_name = "FILE")]
    pub class_embeddings: Option<PathBuf>,
    #[command(flatten)]
    pub selection: SelectionArgs,
    /// The PLY to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Where the exported PLY's field goes, so `lightsplat render FIELD_OUT SCENE --ply OUT`
    /// and `lightsplat select FIELD_OUT` work on it (default: OUT with .field instead of .ply).
    #[arg(long, value_name = "DIR")]
    pub field_out: Option<PathBuf>,
}

pub fn export(a: ExportArgs, quiet: bool) -> Result<()> {
    let started = Instant::now();
    let (field, meta) = Field::load(&a.field)?;
    let ply = a.scene.ply()?;
    // The labels, and what each is called (the class names, or the embeddings' rows).
    let mut class_names: Vec<String> = Vec::new();
    let labels: Option<Vec<u16>> = match (&a.classes, &a.class_embeddings) {
        (Some(names), _) => {
            class_names = names.iter().map(|n| n.trim().to_string()).collect();
            let labels = segment_text(
                &field,
                meta.feature_encoder.as_ref(),
                names,
                a.selection.encoder.as_deref(),
                a.selection.strict,
                quiet,
            )?;
            Some(labels_u16(&labels))
        }
        (None, Some(p)) => {
            let (rows, k) = query::read_embeddings(p)?;
            class_names = (0..k).map(|i| format!("embedding {i}")).collect();
            Some(labels_u16(&query::segment(&field, &rows, k)?))
        }
        (None, None) => None,
    };
    // The exported PLY's field: the same clusters (labels, colours), or those of the selection.
    let mut kept: Option<Vec<bool>> = None;
    let summary = match a.kind {
        ExportKind::Labels => {
            let n = field.n_gaussians();
            meta.check_scene(&ply, n)?;
            let labels = labels.unwrap_or_else(|| vec![u16::MAX; n]);
            edit::write_labelled(
                &ply,
                &field.cluster_ids,
                &labels,
                &class_names,
                &a.out,
                &Cancel::never(),
            )?
        }
        ExportKind::Colors => {
            meta.check_scene(&ply, field.n_gaussians())?;
            let groups = labels.unwrap_or_else(|| field.cluster_ids.clone());
            edit::write_segmentation_colours(&ply, &groups, &a.out, &Cancel::never())?
        }
        ExportKind::Selection => {
            if !a.selection.given() {
                bail!(
                    "--as selection needs a selection: --text, --embedding, --clusters, \
                     --indices, --box, --sphere or --select"
                );
            }
            let expr = a.selection.expr()?;
            let stream = PlyStream::open(&ply)?;
            meta.check_scene(&ply, stream.count())?;
            let positions = match expr.needs_positions() {
                true => Some(stream.positions(&Cancel::never())?),
                false => None,
            };
            let mask = a
                .selection
                .mask(&expr, &field, &meta, positions.as_deref(), quiet)?;
            let plan = Plan::new(&mask, &[Op::Extract {}], None)?;
            let summary = edit::write_edited(&ply, &plan, &a.out, &Cancel::never())?;
            kept = Some(plan.keep);
            summary
        }
    };
    let field_out = a.field_out.clone().unwrap_or_else(|| field_dir_for(&a.out));
    let out_field = match &kept {
        Some(keep) => field.subset(keep),
        None => field,
    };
    let mut out_meta = meta.for_edited_ply(&a.out, out_field.n_gaussians())?;
    if a.kind == ExportKind::Labels && !class_names.is_empty() {
        out_meta.label_classes = Some(class_names);
    }
    out_field.save(&field_out, &out_meta)?;
    if !quiet {
        eprintln!(
            "{} of {} Gaussians, {:.1} MB written to {} in {:.2}s (peak RSS {}); its field: {}",
            summary.written,
            summary.input,
            summary.bytes as f64 / 1e6,
            a.out.display(),
            started.elapsed().as_secs_f64(),
            peak_rss_text(),
            field_out.display()
        );
    }
    Ok(())
}
