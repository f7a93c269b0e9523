//! LERF's relevancy ranking against negative phrases: the phrases, their embeddings, and the
//! relevancy of every cluster from the query's cosines.

use super::error::QueryError;
use super::score::{cluster_scores, normalize_query};
use crate::field::Field;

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
