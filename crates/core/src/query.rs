//! The query core: select Gaussians by a query embedding, segment by a list of class
//! embeddings, and render a selection's mask. Knows nothing of HTTP or text.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::field::{Field, NO_CLUSTER};
use crate::render::{Backend, RenderError};
use crate::scene::{Camera, FeatureEncoder, Gaussians};

/// Default δ of the multi-instance mode: every cluster whose cosine is within δ of the best one
/// is selected too. Chosen on a synthetic `lerf` scene kept out of the reported results (seed 3):
/// LERF-OVS mIoU 53.2 / 71.0 / 81.7 / 73.2 at δ = 0.01 / 0.02 / 0.05 / 0.10 (top1: 23.4) with
/// the first generator; the current one (class directions from the test encoder) prefers 0.10
/// (83.3 vs 76.2), kept at 0.05 for the reasons in README "Selection modes".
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
    #[error("the field has no clusters (nothing was distilled)")]
    EmptyField,
    #[error("multi-mode delta must be a finite number ≥ 0, got {0}")]
    BadDelta(f32),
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
    select_with(field, None, query, mode)
}

/// [`select`] answered from `index` (built from the same field): the same selection, in time
/// proportional to the clusters' sizes instead of the scene's.
pub fn select_indexed(
    field: &Field,
    index: &ClusterIndex,
    query: &[f32],
    mode: SelectMode,
) -> Result<Selection, QueryError> {
    select_with(field, Some(index), query, mode)
}

fn select_with(
    field: &Field,
    index: Option<&ClusterIndex>,
    query: &[f32],
    mode: SelectMode,
) -> Result<Selection, QueryError> {
    if let SelectMode::Multi { delta } = mode {
        if !(delta.is_finite() && delta >= 0.0) {
            return Err(QueryError::BadDelta(delta));
        }
    }
    let scores = cluster_scores(field, query)?;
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
/// [`IMPLAUSIBLE_MARGIN`]. Measured (README "Text encoders and their scenes"; 60 class queries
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

/// The [`ScoreSummary`] of the most confident of `queries` (K × dim).
pub fn score_summary(field: &Field, queries: &[f32]) -> Result<ScoreSummary, QueryError> {
    let mut out: Option<ScoreSummary> = None;
    for q in queries.chunks(field.dim.max(1)) {
        let mut scores: Vec<f32> = cluster_scores(field, q)?
            .into_iter()
            .enumerate()
            .filter(|&(c, _)| field.cluster_sizes[c] > 0)
            .map(|(_, s)| s)
            .collect();
        if scores.is_empty() {
            return Err(QueryError::EmptyField);
        }
        scores.sort_by(|a, b| b.total_cmp(a));
        let summary = ScoreSummary {
            best: scores[0],
            median: scores[scores.len() / 2],
        };
        if out.is_none_or(|o| summary.best > o.best) {
            out = Some(summary);
        }
    }
    out.ok_or(QueryError::BadEmbedding("list is empty".into()))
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
    if k == 0 {
        return Err(QueryError::BadEmbedding("list is empty".into()));
    }
    if classes.len() % k != 0 {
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
    let mut normalized = Vec::with_capacity(classes.len());
    for row in classes.chunks(field.dim) {
        normalized.extend(normalize_query(row, field.dim)?);
    }
    let cluster_label: Vec<i32> = (0..field.n_clusters())
        .map(|c| {
            let f = field.cluster_feature(c);
            let mut best = (NO_LABEL, f32::NEG_INFINITY);
            for (j, row) in normalized.chunks(field.dim).enumerate() {
                let s: f32 = f.iter().zip(row).map(|(a, b)| a * b).sum();
                if s > best.1 {
                    best = (j as i32, s);
                }
            }
            best.0
        })
        .collect();
    Ok(field
        .cluster_ids
        .iter()
        .map(|&id| {
            if id == NO_CLUSTER {
                NO_LABEL
            } else {
                cluster_label[id as usize]
            }
        })
        .collect())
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
    fn random_field(n: usize, clusters: usize, dim: usize, seed: u64) -> Field {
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
