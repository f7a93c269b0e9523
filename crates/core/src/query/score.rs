//! Scoring a query against a field: the normalised query, its cosine against every cluster,
//! how a query scored (best and median cluster) and the warning an implausible text query or
//! another encoder's deserves.

use super::error::QueryError;
use crate::field::Field;
use crate::scene::FeatureEncoder;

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
    if let Some(w) = scene_encoder_warning(scene, query) {
        return Some(w);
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

/// The part of [`encoder_warning`] that needs no scores: the scene records another encoder
/// than the query's. (A query that matched nothing is told so instead of "implausible".)
pub(crate) fn scene_encoder_warning(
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
    None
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
