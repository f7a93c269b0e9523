//! The query core: select Gaussians by a query embedding, segment by a list of class
//! embeddings, and render a selection's mask. Knows nothing of HTTP or text: a text reaches it
//! through the [`TextEmbedder`] trait of the one pipeline, [`answer`].

use std::path::Path;

mod answer;
mod error;
mod matching;
mod relevancy;
mod score;
mod segment;
mod select;

pub use answer::{
    answer, answer_embedding, answer_segment, embed, Answer, AnswerError, Asked, Embedded,
    Question, TextEmbedder,
};
pub use error::QueryError;
pub use matching::{match_test, negatives_margin, MatchTest, MIN_CLUSTERS_JUDGED, NO_MATCH_RATIO};
pub use relevancy::{
    check_negative_phrases, negative_phrases, relevancy_scores, Negatives, CANONICAL_NEGATIVES,
    MAX_NEGATIVES, MAX_NEGATIVE_BYTES, RELEVANCY_TEMPERATURE,
};
pub use score::{
    cluster_scores, encoder_warning, normalize_query, ScoreSummary, IMPLAUSIBLE_BEST_COSINE,
    IMPLAUSIBLE_MARGIN,
};
pub use segment::{labels_u16, segment, NO_LABEL, NO_LABEL_U16};
pub use select::{
    select, select_indexed, select_relevant, ClusterIndex, ScoredCluster, SelectMode, Selection,
    SelectionFormat, DEFAULT_MULTI_DELTA,
};

use crate::render::Backend;
use crate::scene::{Camera, Gaussians};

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
    use crate::field::{Field, NO_CLUSTER};
    use crate::scene::FeatureEncoder;

    fn enc(name: &str, xxh3: Option<&str>) -> FeatureEncoder {
        FeatureEncoder {
            name: name.into(),
            dim: 8,
            xxh3: xxh3.map(str::to_string),
            image: None,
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
