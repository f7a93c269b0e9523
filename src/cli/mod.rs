//! The `lightsplat` commands, one module each, and what they share: the query source
//! (`--embedding` or `--text`), the selection rule, the backend choice, progress bars, and
//! printing results on stdout.

pub mod bench;
pub mod distill;
pub mod edit;
pub mod eval;
pub mod preprocess;
pub mod query;
pub mod serve;
pub mod synth;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use lightsplat_core::distill::{Progress, Stage};
use lightsplat_core::field::Field;
use lightsplat_core::query::{
    self as core_query, read_embeddings, Answer, Asked, MatchTest, Question, SelectMode, Selection,
    DEFAULT_MULTI_DELTA, NO_MATCH_RATIO,
};
use lightsplat_core::scene::{FeatureEncoder, SceneInputs, SceneSource};
use lightsplat_text::TextEncoder;

/// Where a scene is: one folder, LangSplat's two (`-s DATA -m MODEL`), or explicit files.
#[derive(Args, Clone, Debug)]
pub struct SceneArgs {
    /// Scene folder with everything in it: point_cloud.ply (or point_cloud/iteration_N/),
    /// cameras.json or sparse/0, language_features/.
    #[arg(value_name = "SCENE", conflicts_with_all = ["scene_flag", "source", "model_path"])]
    pub scene: Option<PathBuf>,
    /// The scene folder, the older spelling of the positional SCENE.
    #[arg(
        long = "scene",
        value_name = "DIR",
        hide = true,
        conflicts_with_all = ["source", "model_path"]
    )]
    pub scene_flag: Option<PathBuf>,
    /// The data folder, as LangSplat's -s: images/, sparse/0/, language_features/.
    #[arg(short = 's', long = "source", value_name = "DATA")]
    pub source: Option<PathBuf>,
    /// The 3DGS model folder, as LangSplat's -m: point_cloud/iteration_N/point_cloud.ply
    /// (the highest N is taken), cameras.json.
    #[arg(short = 'm', long = "model-path", value_name = "MODEL")]
    pub model_path: Option<PathBuf>,
    /// Use this PLY instead of the one found in the folders (e.g. an `edit`'s output, whose
    /// field `edit` wrote beside it).
    #[arg(long, value_name = "FILE")]
    pub ply: Option<PathBuf>,
    /// Use these cameras: a cameras.json file, or a COLMAP sparse folder.
    #[arg(long, value_name = "FILE|DIR")]
    pub cameras: Option<PathBuf>,
    /// Use this language_features folder (<image>_s.npy + <image>_f.npy).
    #[arg(long, value_name = "DIR")]
    pub language_features: Option<PathBuf>,
}

impl SceneArgs {
    /// The scene folder, however it was spelled.
    pub fn folder(&self) -> Option<&PathBuf> {
        self.scene.as_ref().or(self.scene_flag.as_ref())
    }

    /// Whether any scene input was given.
    pub fn given(&self) -> bool {
        self.folder().is_some()
            || self.source.is_some()
            || self.model_path.is_some()
            || self.ply.is_some()
    }

    pub fn inputs(&self) -> SceneInputs {
        let mut inputs = match self.folder() {
            Some(dir) => SceneInputs::folder(dir),
            None => SceneInputs {
                source: self.source.clone(),
                model: self.model_path.clone(),
                ..Default::default()
            },
        };
        inputs.ply = self.ply.clone();
        inputs.cameras = self.cameras.clone();
        inputs.language_features = self.language_features.clone();
        inputs
    }

    /// Resolves and joins the scene; says on stderr which PLY, cameras and features it took and
    /// how many views were joined (unless quiet).
    pub fn open(&self, quiet: bool) -> Result<SceneSource> {
        let source = SceneSource::open_inputs(&self.inputs())?;
        if !quiet {
            eprintln!("{}", source.layout.summary());
            eprintln!("{}", source.report.summary());
        }
        Ok(source)
    }

    /// Where the ground truth (`gt/`) of a synthetic or `scene_tiny`-style scene is: the scene
    /// folder, else the data folder.
    pub fn truth_root(&self) -> Result<PathBuf> {
        self.folder()
            .cloned()
            .or_else(|| self.source.clone())
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "ground truth is read from the scene (or -s data) folder's gt/; give one"
                )
            })
    }
}

/// Opens the ONNX text tower at `model` (a command's `--encoder`), or the default one
/// (`LIGHTSPLAT_MODEL` or the bundled test encoder).
pub fn open_encoder(model: Option<&Path>) -> Result<TextEncoder> {
    let mut encoder = match model {
        Some(p) => TextEncoder::open(p)?,
        None => TextEncoder::open_default()?,
    };
    encoder.allow_any_scene(ALLOW_TEST_ENCODER.load(std::sync::atomic::Ordering::Relaxed));
    Ok(encoder)
}

/// The command line's `--allow-test-encoder` (a global flag, set once by `main` before any
/// command runs): let the random-weight test encoder answer scenes whose features do not
/// record it.
static ALLOW_TEST_ENCODER: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// Records the global `--allow-test-encoder` for every encoder opened after it.
pub fn allow_test_encoder(allow: bool) {
    ALLOW_TEST_ENCODER.store(allow, std::sync::atomic::Ordering::Relaxed);
}

/// A query that matched nothing in the scene (exit status 3, [`NO_MATCH_EXIT`]): the answer
/// was written (empty, with `match: false` in JSON) and the command says so.
#[derive(Debug, thiserror::Error)]
#[error(
    "no match: {what} names nothing in this scene (its best cluster scores {best:.3}, standing \
     out {ratio:.2}× as far as LERF's canonical negatives do; a match stands out ≥ \
     {NO_MATCH_RATIO}×); --always-select takes the best clusters anyway"
)]
pub struct NoMatch {
    pub what: String,
    pub best: f32,
    pub ratio: f32,
}

/// Exit status of a command whose query matched nothing ([`NoMatch`]); 1 is an error.
pub const NO_MATCH_EXIT: i32 = 3;

impl NoMatch {
    /// The refusal for `verdict` on the query `what`, `None` when it matched.
    pub fn of(verdict: Option<&MatchTest>, what: &str) -> Option<NoMatch> {
        let v = verdict?;
        (!v.matched).then(|| NoMatch {
            what: what.to_string(),
            best: v.best_score,
            ratio: v.score.unwrap_or(f32::NAN),
        })
    }
}

/// Where a query comes from: an embedding file or text through the encoder.
#[derive(Args)]
pub struct QuerySource {
    /// Query embedding: .npy float32/float64 (D,) or (1, D), or .json list of numbers.
    #[arg(long, required_unless_present = "text", conflicts_with = "text")]
    pub embedding: Option<PathBuf>,
    /// Query text, encoded with the ONNX text encoder (--encoder).
    #[arg(long)]
    pub text: Option<String>,
    /// ONNX text tower for --text (default: LIGHTSPLAT_MODEL, an installed CLIP, or the
    /// bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// Refuse (exit 1) instead of warning when the query's encoder is not the scene's, or the
    /// best cluster's score is implausibly low for a query in the features' own space.
    #[arg(long)]
    pub strict: bool,
    /// Select the best clusters even when the query matches nothing in the scene (by default
    /// such a query answers an empty selection with `match: false` and exits with status 3).
    #[arg(long)]
    pub always_select: bool,
}

impl QuerySource {
    /// Answers a selection on `field` through the one query pipeline
    /// ([`core_query::answer`]) and reports it ([`report`]). `scene` is the encoder the field
    /// records.
    pub fn select(
        &self,
        field: &Field,
        scene: Option<&FeatureEncoder>,
        mode: SelectMode,
        negatives: &NegativesArgs,
        quiet: bool,
    ) -> Result<Answer<Selection>> {
        let phrases = negatives.phrases()?;
        let file = self.embedding.as_deref().map(load_query).transpose()?;
        let asked = match (&file, &self.text) {
            (Some(e), _) => Asked::Embedding(e),
            (None, Some(t)) => Asked::Text(t),
            (None, None) => bail!("give --embedding FILE or --text TEXT"),
        };
        let question = Question {
            asked,
            mode,
            negatives: phrases.as_deref(),
            always_select: self.always_select,
        };
        let encoder = match question.needs_encoder() {
            true => Some(open_encoder(self.encoder.as_deref())?),
            false => None,
        };
        let answer = core_query::answer(field, None, scene, &question, encoder.as_ref())?;
        report(&answer, self.strict, quiet)?;
        Ok(answer)
    }

    /// The command's ending once its answer is written: [`NoMatch`] (exit 3) when the query
    /// matched nothing and `--always-select` was not given.
    pub fn refuse_unmatched<T>(&self, answer: &Answer<T>) -> Result<()> {
        let what = match &self.text {
            Some(t) => format!("{t:?}"),
            None => "the embedding".to_string(),
        };
        match NoMatch::of(answer.match_test.as_ref(), &what) {
            Some(refusal) if !self.always_select => Err(refusal.into()),
            _ => Ok(()),
        }
    }
}

/// Says on stderr which encoder made a text query, and warns (or with `strict`, fails) when
/// the answer deserves it (the query's encoder is not the scene's, or its best score is
/// implausible). Nothing for an embedding.
pub fn report<T>(answer: &Answer<T>, strict: bool, quiet: bool) -> Result<()> {
    let Some(encoder) = &answer.encoder else {
        return Ok(());
    };
    if !quiet {
        eprintln!("query encoded by {} (dim {})", encoder.name, encoder.dim);
    }
    if let Some(w) = &answer.warning {
        if strict {
            bail!("{w} (--strict)");
        }
        eprintln!("warning: {w}");
    }
    Ok(())
}

/// Labels per Gaussian for class names encoded with the encoder at `model`, through the query
/// pipeline ([`core_query::answer_segment`]), reported ([`report`]); a cluster no class
/// matches is "none" unless `label_all`.
pub fn segment_text(
    field: &Field,
    scene: Option<&FeatureEncoder>,
    names: &[String],
    model: Option<&Path>,
    strict: bool,
    quiet: bool,
) -> Result<Vec<i32>> {
    let classes: Vec<Asked> = names.iter().map(|n| Asked::Text(n.trim())).collect();
    segment_classes(field, scene, &classes, model, false, strict, quiet)
}

/// Labels per Gaussian for classes given as texts or embeddings (the text ones encoded with
/// the encoder at `model`), through the query pipeline ([`core_query::answer_segment`]).
pub fn segment_classes(
    field: &Field,
    scene: Option<&FeatureEncoder>,
    classes: &[Asked<'_>],
    model: Option<&Path>,
    label_all: bool,
    strict: bool,
    quiet: bool,
) -> Result<Vec<i32>> {
    let encoder = match classes.iter().any(|c| matches!(c, Asked::Text(_))) {
        true => Some(open_encoder(model)?),
        false => None,
    };
    let answer = core_query::answer_segment(field, scene, classes, encoder.as_ref(), label_all)?;
    report(&answer, strict, quiet)?;
    Ok(answer.value)
}

/// A text's embedding for `field`, reported with the warning it deserves (for a caller that
/// selects later, as an edit does).
pub fn text_embedding(
    field: &Field,
    scene: Option<&FeatureEncoder>,
    text: &str,
    model: Option<&Path>,
    strict: bool,
    quiet: bool,
) -> Result<(Vec<f32>, Option<MatchTest>)> {
    let encoder = open_encoder(model)?;
    let answer = core_query::answer_embedding(field, scene, Asked::Text(text), Some(&encoder))?;
    report(&answer, strict, quiet)?;
    Ok((answer.value, answer.match_test))
}

fn load_query(path: &Path) -> Result<Vec<f32>> {
    let (rows, k) = read_embeddings(path)?;
    if k != 1 {
        bail!("{}: expected one embedding, found {k}", path.display());
    }
    Ok(rows)
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ModeArg {
    Top1,
    Multi,
}

/// The selection rule.
#[derive(Args, Clone, Debug)]
pub struct QueryArgs {
    /// Selection rule: the best cluster (top1) or every cluster within --delta of it (multi).
    /// Default: top1 for select and render (the OpenGaussian protocol), multi for edit and
    /// export (an edit wants every instance and part of the object).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// δ of the multi mode: how far below the best cluster's score another cluster may score
    /// and still be selected.
    #[arg(long, default_value_t = DEFAULT_MULTI_DELTA)]
    pub delta: f32,
}

impl QueryArgs {
    /// The rule asked for, top1 by default (select, render, eval).
    pub fn mode(&self) -> SelectMode {
        self.mode_or(ModeArg::Top1)
    }

    /// The rule asked for, multi by default (edit, export).
    pub fn edit_mode(&self) -> SelectMode {
        self.mode_or(ModeArg::Multi)
    }

    fn mode_or(&self, default: ModeArg) -> SelectMode {
        match self.mode.unwrap_or(default) {
            ModeArg::Top1 => SelectMode::Top1,
            ModeArg::Multi => SelectMode::Multi { delta: self.delta },
        }
    }
}

/// Relevancy ranking against negative phrases (LERF's score) instead of the cosine.
#[derive(Args, Clone, Debug, Default)]
pub struct NegativesArgs {
    /// Rank clusters by relevancy against these phrases (comma-separated), or `canonical` for
    /// LERF's "object,things,stuff,texture": a cluster one of them explains as well as the
    /// query loses. With it, --delta is in relevancy units (0 to 1). Encoded with --encoder.
    #[arg(long, value_name = "canonical|PHRASES")]
    pub negatives: Option<String>,
}

impl NegativesArgs {
    /// The phrases asked for, `None` when none.
    pub fn phrases(&self) -> Result<Option<Vec<String>>> {
        self.negatives
            .as_deref()
            .map(|list| {
                lightsplat_core::query::negative_phrases(list)
                    .map_err(|e| anyhow::anyhow!("--negatives {list:?}: {e}"))
            })
            .transpose()
    }

    /// The negatives encoded with the encoder at `model` (the default one when `None`),
    /// checked against the scene's dimension.
    pub fn encode(
        &self,
        model: Option<&Path>,
        dim: usize,
    ) -> Result<Option<lightsplat_core::query::Negatives>> {
        let Some(phrases) = self.phrases()? else {
            return Ok(None);
        };
        let encoder = open_encoder(model)?;
        encoder.check_dim(dim)?;
        Ok(Some(encode_negatives(&encoder, phrases, dim)?))
    }
}

fn encode_negatives(
    encoder: &TextEncoder,
    phrases: Vec<String>,
    dim: usize,
) -> Result<lightsplat_core::query::Negatives> {
    let embeddings = encoder.encode_batch(&phrases)?;
    Ok(lightsplat_core::query::Negatives::new(
        phrases,
        &embeddings,
        dim,
    )?)
}

/// Progress of a long step: a bar with its unit, rate and ETA on a terminal; otherwise one
/// line on stderr every few seconds (and at the end), so logs of CI or `nohup` runs show it
/// too. Quiet shows nothing.
pub struct Meter {
    pub bar: ProgressBar,
    unit: &'static str,
    tty: bool,
    quiet: bool,
    started: std::time::Instant,
    last_line: parking_lot::Mutex<std::time::Instant>,
}

/// Seconds between progress lines when stderr is not a terminal.
const LOG_EVERY_S: f64 = 5.0;

impl Meter {
    pub fn new(total: usize, unit: &'static str, quiet: bool) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = ProgressBar::new(total as u64);
        if quiet || !tty {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{prefix:>10}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}} ({{elapsed}}, ETA {{eta}})"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        let now = std::time::Instant::now();
        Meter {
            bar,
            unit,
            tty,
            quiet,
            started: now,
            last_line: parking_lot::Mutex::new(now),
        }
    }

    pub fn stage(&self, stage: &str) {
        self.bar.set_prefix(stage.to_string());
    }

    /// `done` of `total` units.
    pub fn set(&self, done: usize, total: usize) {
        self.bar.set_length(total as u64);
        self.bar.set_position(done as u64);
        if self.quiet || self.tty {
            return;
        }
        let mut last = self.last_line.lock();
        let finished = done >= total;
        if !finished && last.elapsed().as_secs_f64() < LOG_EVERY_S {
            return;
        }
        *last = std::time::Instant::now();
        let elapsed = self.started.elapsed().as_secs_f64();
        let eta = if done > 0 && !finished {
            format!(
                ", ETA {:.0} s",
                elapsed / done as f64 * (total - done) as f64
            )
        } else {
            String::new()
        };
        eprintln!(
            "{}: {done}/{total} {} ({elapsed:.1} s{eta})",
            self.bar.prefix(),
            self.unit
        );
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Progress for Meter {
    fn stage(&self, stage: Stage) {
        Meter::stage(
            self,
            match stage {
                Stage::Calibrate => "calibrate",
                Stage::Inject => "inject",
                Stage::Cluster => "cluster",
            },
        );
    }
    fn view_done(&self, done: usize, total: usize, name: &str) {
        self.bar.set_message(name.to_string());
        self.set(done, total);
    }
}

/// Writes bytes on stdout; a closed pipe is not an error.
pub fn emit_bytes(bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(bytes).and_then(|_| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

/// Prints a result line on stdout; a closed pipe (`| head`) is not an error.
pub fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|_| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}

/// The message of an error and its causes, each cause said once. Typed errors of this project
/// often end their message with their source's (`"{path}: {source}"`), so a cause is left out
/// only when the text so far already ends with it — a cause that merely occurs somewhere inside
/// the message is a different fact and is kept.
pub fn error_message(e: &anyhow::Error) -> String {
    let mut message = e.to_string();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !text.is_empty() && !message.ends_with(&text) {
            message = format!("{message}: {text}");
        }
    }
    message
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("{0}")]
    struct Msg(&'static str, #[source] Option<Box<Msg>>);

    #[test]
    fn error_chain_keeps_every_cause_once() {
        // The source repeated at the end of the message: said once.
        let e = anyhow::Error::new(Msg(
            "/a/b.ply: unexpected end of file",
            Some(Box::new(Msg("unexpected end of file", None))),
        ));
        assert_eq!(error_message(&e), "/a/b.ply: unexpected end of file");
        // A cause whose text occurs inside the message but is not its source text: kept.
        let e = anyhow::Error::new(Msg(
            "reading the PLY failed",
            Some(Box::new(Msg("PLY", None))),
        ));
        assert_eq!(error_message(&e), "reading the PLY failed: PLY");
        // Context over a typed error.
        let e = anyhow::Error::new(Msg("disk full", None)).context("writing /x/field");
        assert_eq!(error_message(&e), "writing /x/field: disk full");
    }
}
