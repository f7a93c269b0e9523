//! The query core: select Gaussians by a query embedding, segment by a list of class
//! embeddings, and render a selection's mask. Knows nothing of HTTP or text.

use std::path::Path;

mod answer;
pub use answer::{
    answer, answer_segment, embed, text_warning, Answer, AnswerError, Asked, Question, TextEmbedder,
};

use serde::{Deserialize, Serialize};

use crate::field::{Field, NO_CLUSTER};
use crate::render::{Backend, RenderError};
use crate::scene::{Camera, FeatureEncoder, Gaussians};

/// Default δ of the multi-instance mode: every cluster whose cosine is within δ of the best one
/// is selected too. Chosen on a synthetic `lerf` scene kept out of the reported results (seed 3):
/// LERF-OVS mIoU 53.2 / 71.0 / 81.7 / 73.2 at δ = 0.01 / 0.02 / 0.05 / 0.10 (top1: 23.4) with
/// the first generator; the current one (class directions from the test encoder) prefers 0.10
/// (83.3 vs 76.2), kept at 0.05 for the reasons in docs/cli.md "Selection modes".
pub const DEFAULT_MULTI_DELTA: f32 = 0.05;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "mode")]
pub enum SelectMode {
    /// The single best cluster (OpenGaussian protocol).
    Top1,
    /// The best cluster and every other one with cosine ≥ best − delta.
    Multi { delta: f32 },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredCluster {
    pub id: u16,
    pub score: f32,
    pub gaussians: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// Selected clusters, best first.
    pub clusters: Vec<ScoredCluster>,
    /// Selected Gaussian indices, ascending.
    pub indices: Vec<u32>,
}

/// The selection formats, the same on the command line (`select --format`) and over HTTP
/// (`format=`): `json` ({clusters, count, indices}), `indices` (whitespace-separated text),
/// `u32` (little-endian u32 per index), `bitmask` (bit i%8 of byte i/8 set for Gaussian i),
/// `png` (the selection's alpha rendered from a camera), `ply` (the selected Gaussians alone,
/// every property kept; over HTTP; the CLI's `export --as selection`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum SelectionFormat {
    #[default]
    Json,
    Indices,
    U32,
    Bitmask,
    Png,
    Ply,
}

impl Selection {
    /// The indices as whitespace-separated text.
    pub fn indices_text(&self) -> String {
        let mut out = String::with_capacity(self.indices.len() * 7);
        for (k, i) in self.indices.iter().enumerate() {
            if k > 0 {
                out.push(' ');
            }
            out.push_str(&i.to_string());
        }
        out
    }

    /// The indices as little-endian u32.
    pub fn u32_le(&self) -> Vec<u8> {
        self.indices.iter().flat_map(|i| i.to_le_bytes()).collect()
    }

    /// One bit per Gaussian: bit i%8 of byte i/8.
    pub fn bitmask(&self, n_gaussians: usize) -> Vec<u8> {
        let mut bits = vec![0u8; n_gaussians.div_ceil(8)];
        for &i in &self.indices {
            if let Some(b) = bits.get_mut(i as usize / 8) {
                *b |= 1 << (i % 8);
            }
        }
        bits
    }

    /// One flag per Gaussian.
    pub fn mask(&self, n_gaussians: usize) -> Vec<bool> {
        let mut m = vec![false; n_gaussians];
        for &i in &self.indices {
            if let Some(slot) = m.get_mut(i as usize) {
                *slot = true;
            }
        }
        m
    }
}

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error(
        "query embedding has dimension {found}, the scene's features have dimension {expected}"
    )]
    Dimension { expected: usize, found: usize },
    #[error("query embedding {0}")]
    BadEmbedding(String),
    #[error("class {index} has dimension {found}, the scene's features have dimension {expected}")]
    ClassDimension {
        index: usize,
        expected: usize,
        found: usize,
    },
    #[error("the field has no clusters (nothing was distilled)")]
    EmptyField,
    #[error("multi-mode delta must be a finite number ≥ 0, got {0}")]
    BadDelta(f32),
    #[error("negative {index}: {message}")]
    BadNegative { index: usize, message: String },
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error(transparent)]
    Render(#[from] RenderError),
}

/// Checks and L2-normalises a query embedding.
pub fn normalize_query(embedding: &[f32], dim: usize) -> Result<Vec<f32>, QueryError> {
    if embedding.len() != dim {
        return Err(QueryError::Dimension {
            expected: dim,
            found: embedding.len(),
        });
    }
    if let Some(i) = embedding.iter().position(|v| !v.is_finite()) {
        return Err(QueryError::BadEmbedding(format!(
            "has a non-finite value at index {i}"
        )));
    }
    let norm = embedding.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm == 0.0 {
        return Err(QueryError::BadEmbedding("is all zeros".into()));
    }
    // Values near f32's limit square past it: the norm is +inf and every cosine would be 0.
    if !norm.is_finite() {
        return Err(QueryError::BadEmbedding(format!(
            "has values too large to normalise (its norm overflows f32; the largest is {:e}): \
             send a unit-length or moderately scaled vector",
            embedding.iter().fold(0.0f32, |m, v| m.max(v.abs()))
        )));
    }
    Ok(embedding.iter().map(|v| v / norm).collect())
}

/// Cosine of the query against every cluster (features are unit-norm).
pub fn cluster_scores(field: &Field, query: &[f32]) -> Result<Vec<f32>, QueryError> {
    let q = normalize_query(query, field.dim)?;
    Ok((0..field.n_clusters())
        .map(|c| {
            field
                .cluster_feature(c)
                .iter()
                .zip(&q)
                .map(|(a, b)| a * b)
                .sum()
        })
        .collect())
}

/// LERF's canonical negatives (Kerr et al. 2023, "LERF: Language Embedded Radiance Fields",
/// §3.3): phrases every crop matches a little. A cluster that one of them explains as well as
/// the query (a floor patch, a texture, a fragment of nothing in particular) loses relevancy.
pub const CANONICAL_NEGATIVES: [&str; 4] = ["object", "things", "stuff", "texture"];

/// Softmax temperature of the relevancy score, as LangSplat's evaluation code
/// (`softmax(10 · [q·φ, n·φ])`) and LERF use it.
pub const RELEVANCY_TEMPERATURE: f32 = 10.0;

/// At most this many negative phrases per query, each at most [`MAX_NEGATIVE_BYTES`] long.
pub const MAX_NEGATIVES: usize = 16;
/// See [`MAX_NEGATIVES`].
pub const MAX_NEGATIVE_BYTES: usize = 256;

/// The phrases of a negatives list as the CLI (`--negatives`) and the API (`negatives=`) take
/// it: `canonical` for [`CANONICAL_NEGATIVES`], otherwise comma-separated phrases.
pub fn negative_phrases(list: &str) -> Result<Vec<String>, QueryError> {
    if list.trim() == "canonical" {
        return Ok(CANONICAL_NEGATIVES.map(String::from).to_vec());
    }
    let phrases: Vec<String> = list.split(',').map(|p| p.trim().to_string()).collect();
    check_negative_phrases(&phrases)?;
    Ok(phrases)
}

/// Refuses an empty list, empty phrases, and more or longer phrases than the limits.
pub fn check_negative_phrases(phrases: &[String]) -> Result<(), QueryError> {
    let bad = |index: usize, message: String| Err(QueryError::BadNegative { index, message });
    if phrases.is_empty() {
        return bad(0, "the list of negatives is empty".into());
    }
    if phrases.len() > MAX_NEGATIVES {
        return bad(
            MAX_NEGATIVES,
            format!(
                "{} phrases, at most {MAX_NEGATIVES} are taken",
                phrases.len()
            ),
        );
    }
    for (index, p) in phrases.iter().enumerate() {
        if p.trim().is_empty() {
            return bad(
                index,
                "is empty (comma-separated phrases, or canonical)".into(),
            );
        }
        if p.len() > MAX_NEGATIVE_BYTES {
            return bad(index, format!("is longer than {MAX_NEGATIVE_BYTES} bytes"));
        }
    }
    Ok(())
}

/// Negative phrases' embeddings, unit-norm, for relevancy scoring ([`relevancy_scores`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Negatives {
    /// What the embeddings are of (the phrases), for reports.
    pub names: Vec<String>,
    dim: usize,
    /// `len × dim`, row-major, each row unit-norm.
    rows: Vec<f32>,
}

impl Negatives {
    /// Checks and normalises each embedding (the field's dimension, finite, not all zeros);
    /// `names[i]` is what embedding i is of.
    pub fn new(
        names: Vec<String>,
        embeddings: &[Vec<f32>],
        dim: usize,
    ) -> Result<Self, QueryError> {
        if names.len() != embeddings.len() {
            return Err(QueryError::BadNegative {
                index: names.len().min(embeddings.len()),
                message: format!("{} names for {} embeddings", names.len(), embeddings.len()),
            });
        }
        if embeddings.is_empty() {
            return Err(QueryError::BadNegative {
                index: 0,
                message: "the list of negatives is empty".into(),
            });
        }
        let mut rows = Vec::with_capacity(embeddings.len() * dim);
        for (index, e) in embeddings.iter().enumerate() {
            let unit = normalize_query(e, dim).map_err(|e| QueryError::BadNegative {
                index,
                message: e.to_string(),
            })?;
            rows.extend(unit);
        }
        Ok(Negatives { names, dim, rows })
    }

    pub fn len(&self) -> usize {
        self.rows.len() / self.dim.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }
}

/// LERF's relevancy of every cluster for `query`: min over the negatives n of
/// exp(t·q·φ) / (exp(t·q·φ) + exp(t·n·φ)) = σ(t·(q·φ − n·φ)), with t =
/// [`RELEVANCY_TEMPERATURE`]. In (0, 1); 0.5 where a negative explains the cluster exactly as
/// well as the query. Unlike the cosine it is lowered for clusters that match everything.
pub fn relevancy_scores(
    field: &Field,
    query: &[f32],
    negatives: &Negatives,
) -> Result<Vec<f32>, QueryError> {
    relevancy_from_cosines(field, &cluster_scores(field, query)?, negatives)
}

/// [`relevancy_scores`] from the query's cosines ([`cluster_scores`]), already computed.
pub(crate) fn relevancy_from_cosines(
    field: &Field,
    positive: &[f32],
    negatives: &Negatives,
) -> Result<Vec<f32>, QueryError> {
    if negatives.dim != field.dim {
        return Err(QueryError::Dimension {
            expected: field.dim,
            found: negatives.dim,
        });
    }
    Ok(positive
        .iter()
        .enumerate()
        .map(|(c, &qp)| {
            let phi = field.cluster_feature(c);
            negatives
                .rows
                .chunks_exact(negatives.dim)
                .map(|n| {
                    let np: f32 = phi.iter().zip(n).map(|(a, b)| a * b).sum();
                    1.0 / (1.0 + (RELEVANCY_TEMPERATURE * (np - qp)).exp())
                })
                .fold(1.0f32, f32::min)
        })
        .collect())
}

/// Each cluster's Gaussians, ascending, in one array (compressed rows): a selection copies its
/// clusters' rows instead of scanning every Gaussian's id. 4 bytes per assigned Gaussian plus 4
/// per cluster; built once per resident scene, on its first selection.
#[derive(Debug, Clone, Default)]
pub struct ClusterIndex {
    /// `offsets[c]..offsets[c + 1]` is cluster c's range of `members`.
    offsets: Vec<u32>,
    members: Vec<u32>,
}

impl ClusterIndex {
    /// A counting sort of the Gaussians by cluster id: O(N), one pass to count, one to place.
    pub fn build(field: &Field) -> Self {
        let clusters = field.n_clusters();
        let mut offsets = vec![0u32; clusters + 1];
        for &id in &field.cluster_ids {
            if let Some(slot) = offsets
                .get_mut(id as usize + 1)
                .filter(|_| id != NO_CLUSTER)
            {
                *slot += 1;
            }
        }
        for c in 0..clusters {
            offsets[c + 1] += offsets[c];
        }
        let mut next = offsets.clone();
        let mut members = vec![0u32; offsets[clusters] as usize];
        for (i, &id) in field.cluster_ids.iter().enumerate() {
            if id == NO_CLUSTER {
                continue;
            }
            if let Some(at) = next.get_mut(id as usize) {
                members[*at as usize] = i as u32;
                *at += 1;
            }
        }
        ClusterIndex { offsets, members }
    }

    /// Cluster `c`'s Gaussians, ascending (empty for an unknown cluster).
    pub fn members(&self, c: usize) -> &[u32] {
        match (self.offsets.get(c), self.offsets.get(c + 1)) {
            (Some(&a), Some(&b)) => &self.members[a as usize..b as usize],
            _ => &[],
        }
    }

    pub fn bytes(&self) -> usize {
        (self.offsets.len() + self.members.len()) * 4
    }
}

/// Selects Gaussians for a query embedding (a scan of every Gaussian's cluster id; for one
/// query that is as cheap as building a [`ClusterIndex`]).
pub fn select(field: &Field, query: &[f32], mode: SelectMode) -> Result<Selection, QueryError> {
    select_with(field, None, query, mode, None)
}

/// [`select`] or [`select_indexed`] ranked by relevancy against `negatives`
/// ([`relevancy_scores`]) instead of the cosine: top1 takes the most relevant cluster, multi
/// every cluster within `delta` of its relevancy (relevancy units, (0, 1)). The clusters'
/// `score` is their relevancy.
pub fn select_relevant(
    field: &Field,
    index: Option<&ClusterIndex>,
    query: &[f32],
    mode: SelectMode,
    negatives: &Negatives,
) -> Result<Selection, QueryError> {
    select_with(field, index, query, mode, Some(negatives))
}

/// [`select`] answered from `index` (built from the same field): the same selection, in time
/// proportional to the clusters' sizes instead of the scene's.
pub fn select_indexed(
    field: &Field,
    index: &ClusterIndex,
    query: &[f32],
    mode: SelectMode,
) -> Result<Selection, QueryError> {
    select_with(field, Some(index), query, mode, None)
}

fn select_with(
    field: &Field,
    index: Option<&ClusterIndex>,
    query: &[f32],
    mode: SelectMode,
    negatives: Option<&Negatives>,
) -> Result<Selection, QueryError> {
    check_mode(mode)?;
    let scores = match negatives {
        Some(n) => relevancy_scores(field, query, n)?,
        None => cluster_scores(field, query)?,
    };
    select_scored(field, index, &scores, mode)
}

/// Refuses a multi mode whose δ is not a finite number ≥ 0.
pub(crate) fn check_mode(mode: SelectMode) -> Result<(), QueryError> {
    match mode {
        SelectMode::Multi { delta } if !(delta.is_finite() && delta >= 0.0) => {
            Err(QueryError::BadDelta(delta))
        }
        _ => Ok(()),
    }
}

/// The selection `mode` makes from every cluster's score (a cosine or a relevancy).
pub(crate) fn select_scored(
    field: &Field,
    index: Option<&ClusterIndex>,
    scores: &[f32],
    mode: SelectMode,
) -> Result<Selection, QueryError> {
    check_mode(mode)?;
    // Clusters that own no Gaussian cannot be selected: they would return nothing.
    let mut ranked: Vec<(usize, f32)> = scores
        .iter()
        .copied()
        .enumerate()
        .filter(|&(c, _)| field.cluster_sizes[c] > 0)
        .collect();
    if ranked.is_empty() {
        return Err(QueryError::EmptyField);
    }
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let best = ranked[0].1;
    let chosen: Vec<(usize, f32)> = match mode {
        SelectMode::Top1 => ranked[..1].to_vec(),
        SelectMode::Multi { delta } => ranked
            .into_iter()
            .take_while(|&(_, s)| s >= best - delta)
            .collect(),
    };
    let indices = match index {
        Some(index) => gather(index, &chosen, field.n_gaussians()),
        None => {
            let mut wanted = vec![false; field.n_clusters()];
            for &(c, _) in &chosen {
                wanted[c] = true;
            }
            field
                .cluster_ids
                .iter()
                .enumerate()
                .filter(|&(_, &id)| id != NO_CLUSTER && wanted[id as usize])
                .map(|(i, _)| i as u32)
                .collect()
        }
    };
    let clusters = chosen
        .into_iter()
        .map(|(c, score)| ScoredCluster {
            id: c as u16,
            score,
            gaussians: field.cluster_sizes[c],
        })
        .collect();
    Ok(Selection { clusters, indices })
}

/// The chosen clusters' Gaussians, ascending. One cluster is its row as it is; several are
/// disjoint rows, put in order through a bitmap of the scene (N/64 words and one pass over
/// them, rather than sorting).
fn gather(index: &ClusterIndex, chosen: &[(usize, f32)], n_gaussians: usize) -> Vec<u32> {
    if let [(c, _)] = chosen {
        return index.members(*c).to_vec();
    }
    let total: usize = chosen.iter().map(|&(c, _)| index.members(c).len()).sum();
    let mut words = vec![0u64; n_gaussians.div_ceil(64)];
    for &(c, _) in chosen {
        for &i in index.members(c) {
            if let Some(w) = words.get_mut(i as usize / 64) {
                *w |= 1 << (i % 64);
            }
        }
    }
    let mut out = Vec::with_capacity(total);
    for (w, &bits) in words.iter().enumerate() {
        let mut rest = bits;
        while rest != 0 {
            out.push((w * 64) as u32 + rest.trailing_zeros());
            rest &= rest - 1;
        }
    }
    out
}

/// A text query is implausible for the scene's feature space when its best cluster scores
/// below this **and** stands out from the scene's median cluster by less than
/// [`IMPLAUSIBLE_MARGIN`]. Measured (docs/cli.md "Text encoders and their scenes"; 60 class queries
/// of four synthetic scenes in the test encoder's space, 17 queries of `scene_tiny`, whose
/// features are in another space): same-space queries scored 0.085–0.31 best and 0.18–0.22
/// above the median cluster; other-space queries 0.04–0.15 best and at most 0.079 above the
/// median. CLIP's own text–image cosines for real matches sit around 0.2–0.35, above 0.15.
pub const IMPLAUSIBLE_BEST_COSINE: f32 = 0.15;
/// See [`IMPLAUSIBLE_BEST_COSINE`].
pub const IMPLAUSIBLE_MARGIN: f32 = 0.12;

/// How a query scores against a field: its best cluster and the median cluster (clusters that
/// own Gaussians only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreSummary {
    pub best: f32,
    pub median: f32,
}

impl ScoreSummary {
    pub fn margin(&self) -> f32 {
        self.best - self.median
    }
    /// Implausibly low for a query in the features' own space (see [`IMPLAUSIBLE_BEST_COSINE`]).
    pub fn implausible(&self) -> bool {
        self.best < IMPLAUSIBLE_BEST_COSINE && self.margin() < IMPLAUSIBLE_MARGIN
    }
}

impl ScoreSummary {
    /// The summary of one query's cosines ([`cluster_scores`]); `None` when no cluster owns a
    /// Gaussian.
    pub fn of(field: &Field, cosines: &[f32]) -> Option<ScoreSummary> {
        let mut scores: Vec<f32> = cosines
            .iter()
            .enumerate()
            .filter(|&(c, _)| field.cluster_sizes.get(c).is_some_and(|&n| n > 0))
            .map(|(_, &s)| s)
            .collect();
        if scores.is_empty() {
            return None;
        }
        scores.sort_by(|a, b| b.total_cmp(a));
        Some(ScoreSummary {
            best: scores[0],
            median: scores[scores.len() / 2],
        })
    }

    /// The summary of the most confident of several queries (one cosine row each; the first
    /// of equally confident ones).
    pub fn most_confident(field: &Field, cosines: &[Vec<f32>]) -> Option<ScoreSummary> {
        let mut out: Option<ScoreSummary> = None;
        for row in cosines {
            let summary = ScoreSummary::of(field, row)?;
            if out.is_none_or(|o| summary.best > o.best) {
                out = Some(summary);
            }
        }
        out
    }
}

/// Why a text query's answer deserves a warning: the scene records another encoder than the
/// query's, or the query scores implausibly for the features' own space. `None` when neither.
pub fn encoder_warning(
    scores: ScoreSummary,
    scene: Option<&FeatureEncoder>,
    query: &FeatureEncoder,
) -> Option<String> {
    if let Some(s) = scene {
        let differs = match (&s.xxh3, &query.xxh3) {
            (Some(a), Some(b)) => a != b,
            _ => s.name != query.name,
        };
        if differs {
            return Some(format!(
                "the scene's features speak {} but the query was encoded by {}: the two \
                 spaces are unrelated, so the answer is noise (query with the scene's encoder)",
                s.name, query.name
            ));
        }
    }
    if scores.implausible() {
        return Some(format!(
            "the best cluster scores only {:.3}, {:.3} above the median cluster (queries in the \
             features' own space score above {IMPLAUSIBLE_BEST_COSINE} or stand out by \
             {IMPLAUSIBLE_MARGIN}): {} is probably not the CLIP these features were made with",
            scores.best,
            scores.margin(),
            query.name
        ));
    }
    None
}

/// Label of a Gaussian that belongs to no cluster in [`segment`].
pub const NO_LABEL: i32 = -1;

/// The label type of every output (the CLI's `.npy` and the server's `format=u16`): one u16
/// per Gaussian, the class index, [`NO_LABEL_U16`] for none.
pub const NO_LABEL_U16: u16 = u16::MAX;

/// [`segment`]'s labels as the u16 label type.
pub fn labels_u16(labels: &[i32]) -> Vec<u16> {
    labels
        .iter()
        .map(|&l| u16::try_from(l).unwrap_or(NO_LABEL_U16))
        .collect()
}

/// 3D semantic segmentation: each cluster takes the class whose embedding is most similar to its
/// feature; each Gaussian takes its cluster's class ([`NO_LABEL`] for none).
/// `classes` is K × dim, row-major.
pub fn segment(field: &Field, classes: &[f32], k: usize) -> Result<Vec<i32>, QueryError> {
    Ok(labels_from_cosines(
        field,
        &class_cosines(field, classes, k)?,
    ))
}

/// Every class's cosine against every cluster (`classes` is K × dim, row-major): one row per
/// class.
pub(crate) fn class_cosines(
    field: &Field,
    classes: &[f32],
    k: usize,
) -> Result<Vec<Vec<f32>>, QueryError> {
    if k == 0 {
        return Err(QueryError::BadEmbedding("list is empty".into()));
    }
    if !classes.len().is_multiple_of(k) {
        return Err(QueryError::BadEmbedding(format!(
            "table of {k} classes has {} values, not a multiple of {k}",
            classes.len()
        )));
    }
    if classes.len() != k * field.dim {
        return Err(QueryError::Dimension {
            expected: field.dim,
            found: classes.len() / k,
        });
    }
    classes
        .chunks(field.dim)
        .map(|row| cluster_scores(field, row))
        .collect()
}

/// Each Gaussian's class from the classes' cosines ([`class_cosines`]): its cluster's most
/// similar class (the first of equals), [`NO_LABEL`] for none.
pub(crate) fn labels_from_cosines(field: &Field, cosines: &[Vec<f32>]) -> Vec<i32> {
    let cluster_label: Vec<i32> = (0..field.n_clusters())
        .map(|c| {
            let mut best = (NO_LABEL, f32::NEG_INFINITY);
            for (j, row) in cosines.iter().enumerate() {
                let s = row[c];
                if s > best.1 {
                    best = (j as i32, s);
                }
            }
            best.0
        })
        .collect();
    field
        .cluster_ids
        .iter()
        .map(|&id| {
            if id == NO_CLUSTER {
                NO_LABEL
            } else {
                cluster_label[id as usize]
            }
        })
        .collect()
}

/// An RGB render with a selection's alpha tinted red over it (60 % at full alpha): the
/// overlay picture of the CLI's `render --overlay` and the server's `overlay=true`.
pub fn overlay(rgb: &[[f32; 3]], alpha: &[f32]) -> Vec<[f32; 3]> {
    rgb.iter()
        .zip(alpha)
        .map(|(c, &a)| {
            let a = 0.6 * a.clamp(0.0, 1.0);
            [c[0] * (1.0 - a) + a, c[1] * (1.0 - a), c[2] * (1.0 - a)]
        })
        .collect()
}

/// Accumulated alpha of the selected Gaussians seen from `camera` (row-major, 0..1).
pub fn render_selection(
    backend: &dyn Backend,
    gaussians: &Gaussians,
    camera: &Camera,
    selection: &Selection,
) -> Result<Vec<f32>, QueryError> {
    let subset = selection.mask(gaussians.len());
    Ok(backend.alpha(gaussians, camera, Some(&subset))?)
}

fn file_err(path: &Path, message: impl Into<String>) -> QueryError {
    QueryError::File {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// The reader's message without the path it starts with (the caller names the path once).
fn strip_path(path: &Path, e: crate::scene::SceneError) -> String {
    let text = e.to_string();
    let prefix = format!("{}: ", path.display());
    text.strip_prefix(&prefix)
        .map(str::to_string)
        .unwrap_or(text)
}

/// Reads query embeddings: `.npy` float32 or float64 of shape (D,) or (K, D), or `.json` (a list of numbers
/// or a list of lists). Returns the flat rows and K.
pub fn read_embeddings(path: &Path) -> Result<(Vec<f32>, usize), QueryError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "npy" => {
            let (shape, data) =
                crate::npy::read_f32(path).map_err(|e| file_err(path, strip_path(path, e)))?;
            let k = match shape.as_slice() {
                [_] => 1,
                [k, _] => *k as usize,
                _ => {
                    return Err(file_err(
                        path,
                        format!("shape {shape:?}, expected (D,) or (K, D)"),
                    ))
                }
            };
            Ok((data, k))
        }
        "json" => {
            let bytes = std::fs::read(path).map_err(|e| file_err(path, e.to_string()))?;
            let v: serde_json::Value = serde_json::from_slice(&bytes)
                .map_err(|e| file_err(path, format!("not JSON: {e}")))?;
            let as_row = |v: &serde_json::Value| -> Option<Vec<f32>> {
                v.as_array()?
                    .iter()
                    .map(|x| x.as_f64().map(|f| f as f32))
                    .collect()
            };
            if let Some(row) = as_row(&v) {
                return Ok((row, 1));
            }
            let rows: Option<Vec<Vec<f32>>> =
                v.as_array().and_then(|a| a.iter().map(as_row).collect());
            let rows = rows.ok_or_else(|| {
                file_err(
                    path,
                    "expected a list of numbers or a list of lists of numbers",
                )
            })?;
            let d = rows.first().map(|r| r.len()).unwrap_or(0);
            if rows.iter().any(|r| r.len() != d) {
                return Err(file_err(path, "rows have different lengths"));
            }
            let k = rows.len();
            Ok((rows.concat(), k))
        }
        _ => Err(file_err(path, "expected a .npy or .json file")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn enc(name: &str, xxh3: Option<&str>) -> FeatureEncoder {
        FeatureEncoder {
            name: name.into(),
            dim: 8,
            xxh3: xxh3.map(str::to_string),
        }
    }

    fn scores(best: f32, median: f32) -> ScoreSummary {
        ScoreSummary { best, median }
    }

    /// A field of `n` Gaussians over `clusters` random unit features, about a fifth unassigned.
    pub(super) fn random_field(n: usize, clusters: usize, dim: usize, seed: u64) -> Field {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let cluster_ids: Vec<u16> = (0..n)
            .map(|_| {
                if rng.random_bool(0.2) {
                    NO_CLUSTER
                } else {
                    rng.random_range(0..clusters as u16)
                }
            })
            .collect();
        let mut cluster_sizes = vec![0u32; clusters];
        for &id in &cluster_ids {
            if id != NO_CLUSTER {
                cluster_sizes[id as usize] += 1;
            }
        }
        let mut cluster_features = Vec::with_capacity(clusters * dim);
        for _ in 0..clusters {
            let row: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            cluster_features.extend(row.iter().map(|v| v / norm));
        }
        Field {
            cluster_ids,
            cluster_features,
            dim,
            cluster_sizes,
            masks: Default::default(),
        }
    }

    #[test]
    fn indexed_selection_equals_the_scan_in_every_mode() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for (n, clusters) in [(1, 1), (1000, 3), (50_000, 40), (70_001, 300)] {
            let field = random_field(n, clusters, 16, n as u64);
            let index = ClusterIndex::build(&field);
            assert_eq!(
                index.members.len(),
                field
                    .cluster_ids
                    .iter()
                    .filter(|&&c| c != NO_CLUSTER)
                    .count()
            );
            for _ in 0..20 {
                let q: Vec<f32> = (0..16).map(|_| rng.random_range(-1.0..1.0)).collect();
                for mode in [
                    SelectMode::Top1,
                    SelectMode::Multi { delta: 0.05 },
                    SelectMode::Multi { delta: 0.3 },
                    SelectMode::Multi { delta: 2.0 },
                ] {
                    let scanned = select(&field, &q, mode).unwrap();
                    let indexed = select_indexed(&field, &index, &q, mode).unwrap();
                    assert_eq!(scanned, indexed, "n {n}, {clusters} clusters, {mode:?}");
                }
            }
        }
        // An unknown cluster has no members rather than a panic.
        let field = random_field(10, 2, 4, 1);
        assert!(ClusterIndex::build(&field).members(7).is_empty());
    }

    /// A background cluster that every phrase matches (its feature close to what "stuff"
    /// embeds to) outranks the object by cosine; against the negative it loses its relevancy,
    /// and the object is selected in both modes.
    #[test]
    fn negatives_lower_a_background_cluster_below_the_object() {
        let unit = |v: [f32; 4]| {
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.map(|x| x / n).to_vec()
        };
        let object = unit([0.8, 0.5, 0.33, 0.0]);
        let background = unit([0.3, 0.954, 0.0, 0.0]);
        // Gaussians 0..3 are the object's, 3..10 the background's.
        let field = Field {
            cluster_ids: [0u16, 0, 0, 1, 1, 1, 1, 1, 1, 1].to_vec(),
            cluster_features: [object.clone(), background.clone()].concat(),
            dim: 4,
            cluster_sizes: vec![3, 7],
            masks: Default::default(),
        };
        let query = [0.6, 0.8, 0.0, 0.0];
        let names = |k: usize| (0..k).map(|i| format!("negative {i}")).collect::<Vec<_>>();
        let stuff = vec![0.0, 1.0, 0.0, 0.0];
        let negatives =
            Negatives::new(vec!["stuff".into()], std::slice::from_ref(&stuff), 4).unwrap();

        let by_cosine = select(&field, &query, SelectMode::Top1).unwrap();
        assert_eq!(by_cosine.clusters[0].id, 1, "cosine prefers the background");
        let relevant = select_relevant(&field, None, &query, SelectMode::Top1, &negatives).unwrap();
        assert_eq!(relevant.clusters[0].id, 0, "relevancy prefers the object");
        assert_eq!(relevant.indices, vec![0, 1, 2]);

        // The scores are LERF's σ(t·(q·φ − n·φ)), lower for the background than 0.5.
        let rel = relevancy_scores(&field, &query, &negatives).unwrap();
        let cos = cluster_scores(&field, &query).unwrap();
        for (c, phi) in [&object, &background].into_iter().enumerate() {
            let expected = 1.0 / (1.0 + (RELEVANCY_TEMPERATURE * (phi[1] - cos[c])).exp());
            assert!(
                (rel[c] - expected).abs() < 1e-6,
                "{c}: {} vs {expected}",
                rel[c]
            );
        }
        assert!(rel[1] < 0.5 && rel[0] > 0.9, "{rel:?}");

        // Multi at δ = 0.1: cosine takes both clusters, relevancy only the object.
        let multi = SelectMode::Multi { delta: 0.1 };
        assert_eq!(select(&field, &query, multi).unwrap().clusters.len(), 2);
        let index = ClusterIndex::build(&field);
        let relevant = select_relevant(&field, Some(&index), &query, multi, &negatives).unwrap();
        assert_eq!(relevant.clusters.len(), 1);
        assert_eq!(relevant.indices, vec![0, 1, 2]);

        // The minimum over negatives: one that explains nothing changes nothing.
        let unrelated = vec![0.0, 0.0, 0.0, 1.0];
        let two = Negatives::new(names(2), &[stuff.clone(), unrelated], 4).unwrap();
        assert_eq!(two.len(), 2);
        let rel2 = relevancy_scores(&field, &query, &two).unwrap();
        assert!((rel2[1] - rel[1]).abs() < 1e-6);

        // Bad negatives are errors naming which one.
        assert!(Negatives::new(vec![], &[], 4).is_err());
        let e = Negatives::new(names(2), &[stuff.clone(), vec![0.0; 4]], 4).unwrap_err();
        assert!(e.to_string().contains("negative 1"), "{e}");
        assert!(Negatives::new(names(1), &[vec![1.0; 3]], 4).is_err());
        assert!(Negatives::new(names(1), &[vec![f32::NAN, 0.0, 0.0, 1.0]], 4).is_err());
        assert!(Negatives::new(names(2), std::slice::from_ref(&stuff), 4).is_err());
        let wrong_dim = Negatives::new(names(1), &[vec![1.0; 3]], 3).unwrap();
        assert_eq!(
            negative_phrases(" canonical ").unwrap(),
            CANONICAL_NEGATIVES
        );
        assert_eq!(negative_phrases("wall, floor").unwrap(), ["wall", "floor"]);
        assert!(negative_phrases("wall,,floor").is_err());
        assert!(negative_phrases("").is_err());
        assert!(negative_phrases(&vec!["x"; MAX_NEGATIVES + 1].join(",")).is_err());
        assert!(negative_phrases(&"x".repeat(MAX_NEGATIVE_BYTES + 1)).is_err());
        assert!(relevancy_scores(&field, &query, &wrong_dim).is_err());
    }

    #[test]
    fn warnings_for_another_encoder_or_an_implausible_score_only() {
        let a = enc("clip-a", Some("0001"));
        let good = scores(0.3, 0.1);
        // Same encoder, plausible score: nothing to say.
        assert_eq!(encoder_warning(good, Some(&a), &a), None);
        // The scene records another encoder (by hash, then by name when a hash is missing).
        let w = encoder_warning(good, Some(&a), &enc("clip-a", Some("0002"))).unwrap();
        assert!(w.contains("speak clip-a"), "{w}");
        assert!(
            encoder_warning(good, Some(&enc("clip-a", None)), &enc("clip-b", Some("1"))).is_some()
        );
        assert_eq!(encoder_warning(good, Some(&enc("clip-a", None)), &a), None);
        // Unknown scene encoder: only the scores speak.
        assert_eq!(encoder_warning(good, None, &a), None);
        let w = encoder_warning(scores(0.041, 0.01), None, &a).unwrap();
        assert!(w.contains("0.041") && w.contains("clip-a"), "{w}");
        // Low but standing out (a same-space query on a sparse scene): no warning.
        assert_eq!(encoder_warning(scores(0.085, -0.097), None, &a), None);
        // High enough on its own: no warning.
        assert_eq!(encoder_warning(scores(0.2, 0.15), None, &a), None);
    }
}
