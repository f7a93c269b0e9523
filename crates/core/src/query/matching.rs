//! "No match": whether a query names anything in the scene at all. Every query has a best
//! cluster, so ranking alone selects noise for "a purple elephant"; the test asks whether that
//! cluster stands out for this query more than it would for a phrase that names nothing.
//!
//! The statistic is a query's **margin** (its best cluster's cosine above the median cluster's,
//! over the clusters that own a Gaussian) divided by the mean margin of LERF's canonical
//! negatives ("object", "things", "stuff", "texture") in the same scene with the same encoder.
//! The negatives calibrate it: how far a phrase that names no object stands out by chance
//! depends on the encoder's cosine scale and on the scene, and both cancel in the ratio.
//! Measured against the alternatives on the tuning seed and two small rooms (docs/cli.md "No
//! match"): a standard score of the best cosine depends on the number of clusters (a room of
//! 22 clusters cannot reach what one of 500 reaches by chance), and a raw margin in cosine
//! units would carry the test encoder's scale to a real CLIP.

use serde::Serialize;

use crate::field::Field;

/// A query matches when its margin is at least this many times the canonical negatives' mean
/// margin ([`MatchTest::score`]). Chosen on the tuning seed only (seed 100 of both synthetic
/// presets at 40 views, fields of both methods; each scene's own class names against 21
/// nonsense phrases) as the grid value (steps of 0.05) with the best balanced accuracy, ties
/// to the lower (`scripts/bench/no-match.sh --tune`); the held-out rates are in docs/cli.md
/// "No match".
pub const NO_MATCH_RATIO: f32 = 1.85;

/// Fields with fewer clusters than this are not judged: a median of a handful of clusters says
/// nothing about the scene. Such a field answers every query as matched, `score` unset.
pub const MIN_CLUSTERS_JUDGED: usize = 8;

/// The verdict on one query for a field.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MatchTest {
    /// `false` only when the query could be judged and its margin ratio is below
    /// [`NO_MATCH_RATIO`].
    #[serde(rename = "match")]
    pub matched: bool,
    /// The best cluster's cosine.
    pub best_score: f32,
    /// The query's margin over the negatives' mean margin; `None` when it could not be judged
    /// (no negatives' margins: an embedding asked without a text encoder; fewer than
    /// [`MIN_CLUSTERS_JUDGED`] clusters; negatives that do not stand out at all).
    pub score: Option<f32>,
}

/// The median of the cosines of the clusters that own a Gaussian, their best and their number;
/// `None` when none owns one.
fn owned_median(field: &Field, cosines: &[f32]) -> Option<(f32, f32, usize)> {
    let mut owned: Vec<f32> = cosines
        .iter()
        .enumerate()
        .filter(|&(c, _)| field.cluster_sizes.get(c).is_some_and(|&n| n > 0))
        .map(|(_, &s)| s)
        .collect();
    if owned.is_empty() {
        return None;
    }
    owned.sort_by(f32::total_cmp);
    let n = owned.len();
    let median = if n % 2 == 1 {
        owned[n / 2]
    } else {
        0.5 * (owned[n / 2 - 1] + owned[n / 2])
    };
    Some((median, owned[n - 1], n))
}

/// The scale the test divides by: the mean margin (best − median) of the negatives' cosine rows
/// on `field`. `None` when the field is too small to judge or the margins are not positive.
pub fn negatives_margin(field: &Field, negatives: &[Vec<f32>]) -> Option<f32> {
    let mut sum = 0f32;
    for row in negatives {
        let (median, best, n) = owned_median(field, row)?;
        if n < MIN_CLUSTERS_JUDGED {
            return None;
        }
        sum += best - median;
    }
    let mean = sum / negatives.len().max(1) as f32;
    (!negatives.is_empty() && mean > 1e-6 && mean.is_finite()).then_some(mean)
}

/// The verdict on a query from its cosine against every cluster and the negatives' margin
/// ([`negatives_margin`]; `None`: not judged, matched); `None` when no cluster owns a Gaussian.
pub fn match_test(field: &Field, cosines: &[f32], scale: Option<f32>) -> Option<MatchTest> {
    let (median, best, n) = owned_median(field, cosines)?;
    let score = scale
        .filter(|_| n >= MIN_CLUSTERS_JUDGED)
        .map(|s| (best - median) / s);
    Some(MatchTest {
        matched: score.is_none_or(|r| r >= NO_MATCH_RATIO),
        best_score: best,
        score,
    })
}

/// For a segmentation: whether each cluster's cosine for one class clears the test, i.e. the
/// cluster stands out above the median cluster for that class as a matching query's best
/// cluster does. Every cluster clears when the field cannot be judged (`scale` `None`).
pub(crate) fn clears(field: &Field, cosines: &[f32], scale: Option<f32>) -> Vec<bool> {
    match (owned_median(field, cosines), scale) {
        (Some((median, _, n)), Some(s)) if n >= MIN_CLUSTERS_JUDGED => cosines
            .iter()
            .map(|&c| (c - median) / s >= NO_MATCH_RATIO)
            .collect(),
        _ => vec![true; cosines.len()],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::NO_CLUSTER;

    /// A field of `k` clusters owning one Gaussian each, then `empty` clusters owning none
    /// (the tests give the cosines directly; the features are not read).
    fn field_of(k: usize, empty: usize) -> Field {
        let mut cluster_ids: Vec<u16> = (0..k as u16).collect();
        cluster_ids.push(NO_CLUSTER);
        let mut cluster_sizes = vec![1u32; k];
        cluster_sizes.resize(k + empty, 0);
        Field {
            cluster_ids,
            cluster_features: vec![0.0; 2 * (k + empty)],
            dim: 2,
            cluster_sizes,
            masks: Default::default(),
        }
    }

    /// `k` cosines around `base` (± 0.01), then `top` as the best.
    fn row(k: usize, base: f32, top: f32) -> Vec<f32> {
        let mut r: Vec<f32> = (0..k - 1).map(|i| base + 0.01 * (i % 3) as f32).collect();
        r.push(top);
        r
    }

    #[test]
    fn a_query_that_stands_out_more_than_the_negatives_matches() {
        let field = field_of(30, 0);
        // The negatives stand out by 0.05 above their median, the query by 0.3: ratio ≈ 6.
        let negatives = vec![row(30, 0.2, 0.26), row(30, 0.1, 0.15)];
        let scale = negatives_margin(&field, &negatives).unwrap();
        assert!((scale - 0.05).abs() < 0.011, "{scale}");
        let t = match_test(&field, &row(30, 0.2, 0.5), Some(scale)).unwrap();
        assert!(t.matched && t.score.unwrap() > 5.0, "{t:?}");
        assert_eq!(t.best_score, 0.5);
        // As much as a negative: no match.
        let t = match_test(&field, &row(30, 0.3, 0.36), Some(scale)).unwrap();
        assert!(!t.matched && t.score.unwrap() < NO_MATCH_RATIO, "{t:?}");
        // The verdict is the same at any cosine scale (another encoder's).
        let scaled: Vec<Vec<f32>> = negatives
            .iter()
            .map(|r| r.iter().map(|v| v * 0.3).collect())
            .collect();
        let s3 = negatives_margin(&field, &scaled).unwrap();
        let q: Vec<f32> = row(30, 0.2, 0.5).iter().map(|v| v * 0.3).collect();
        let t3 = match_test(&field, &q, Some(s3)).unwrap();
        let t1 = match_test(&field, &row(30, 0.2, 0.5), Some(scale)).unwrap();
        assert!(
            (t3.score.unwrap() - t1.score.unwrap()).abs() < 1e-3,
            "{t3:?} {t1:?}"
        );
    }

    #[test]
    fn without_a_scale_or_with_few_clusters_nothing_is_judged() {
        let field = field_of(30, 0);
        let t = match_test(&field, &row(30, 0.2, 0.21), None).unwrap();
        assert!(t.matched && t.score.is_none(), "{t:?}");
        assert!(clears(&field, &row(30, 0.2, 0.21), None).iter().all(|&c| c));
        let small = field_of(MIN_CLUSTERS_JUDGED - 1, 0);
        let k = MIN_CLUSTERS_JUDGED - 1;
        assert_eq!(negatives_margin(&small, &[row(k, 0.2, 0.3)]), None);
        let t = match_test(&small, &row(k, 0.2, 0.21), Some(0.05)).unwrap();
        assert!(t.matched && t.score.is_none(), "{t:?}");
        // Negatives that do not stand out at all give no scale.
        assert_eq!(negatives_margin(&field, &[vec![0.2; 30]]), None);
        assert_eq!(negatives_margin(&field, &[]), None);
    }

    #[test]
    fn clusters_owning_no_gaussian_are_left_out() {
        // 20 owned clusters at 0.1 and 0.11, one at 0.5; 10 empty ones at 0.5 would move the
        // median up to the outlier.
        let field = field_of(21, 10);
        let mut cos: Vec<f32> = (0..20).map(|i| 0.1 + 0.01 * (i % 2) as f32).collect();
        cos.push(0.5);
        cos.extend([0.5; 10]);
        let t = match_test(&field, &cos, Some(0.05)).unwrap();
        assert!(t.matched && t.score.unwrap() > 7.0, "{t:?}");
        let cleared = clears(&field, &cos, Some(0.05));
        assert!(cleared[20] && !cleared[0] && !cleared[1]);
    }
}
