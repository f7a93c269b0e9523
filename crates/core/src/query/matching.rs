//! "No match": whether a query names anything in the scene at all. Every query has a best
//! cluster, so ranking alone selects noise for "a purple elephant"; the test asks whether that
//! cluster stands out from the scene's other clusters for this query.
//!
//! The statistic is the standard score of the best cluster's cosine among the cosines of every
//! cluster that owns a Gaussian: z = (best − mean) / std. It is scale-free (a CLIP's text–image
//! cosines sit in a narrow band whose position differs from one model to another, and the
//! synthetic scenes' from CLIP's), and needs no negative phrases: LERF's relevancy against the
//! canonical negatives was measured first and did not separate class queries from nonsense
//! (docs/cli.md "No match").

use serde::Serialize;

use crate::field::Field;

/// A query matches when its best cluster's standard score ([`MatchTest::z`]) is at least this.
/// Chosen on the tuning seed only (seed 100 of both synthetic presets, 40 views, the refined
/// method's fields; the scene's own class names against 21 nonsense phrases) as the grid value
/// (steps of 0.05) with the best balanced accuracy, ties to the lower value (fewer refused
/// real queries); the held-out seeds' rates are in docs/cli.md "No match".
pub const NO_MATCH_Z: f32 = 3.2;

/// Fewer clusters than this cannot be judged: with n clusters no cosine's standard score can
/// exceed √(n − 1), so a small field would refuse every query. Such a field answers every query
/// as matched, with `z` unset.
pub const MIN_CLUSTERS_JUDGED: usize = 16;

/// The verdict on one query (or one class of a segmentation) for a field.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MatchTest {
    /// `false` only when the field could be judged and the best cluster's z is below
    /// [`NO_MATCH_Z`].
    #[serde(rename = "match")]
    pub matched: bool,
    /// The best cluster's cosine.
    pub best_score: f32,
    /// The best cluster's standard score among the clusters that own a Gaussian; `None` when
    /// there are fewer than [`MIN_CLUSTERS_JUDGED`] of them, or they all score the same.
    pub z: Option<f32>,
}

/// Mean and standard deviation of the cosines of the clusters that own a Gaussian, and their
/// best; `None` when no cluster owns one.
fn owned_stats(field: &Field, cosines: &[f32]) -> Option<(usize, f64, f64, f32)> {
    let mut n = 0usize;
    let (mut sum, mut sum_sq) = (0f64, 0f64);
    let mut best = f32::NEG_INFINITY;
    for (c, &s) in cosines.iter().enumerate() {
        if field.cluster_sizes.get(c).is_some_and(|&size| size > 0) {
            n += 1;
            sum += s as f64;
            sum_sq += (s as f64) * (s as f64);
            best = best.max(s);
        }
    }
    if n == 0 {
        return None;
    }
    let mean = sum / n as f64;
    let var = (sum_sq / n as f64 - mean * mean).max(0.0);
    Some((n, mean, var.sqrt(), best))
}

/// A standard-score function for one query's cosines: `None` when the field cannot be judged
/// (too few clusters, or a zero spread).
fn z_of(field: &Field, cosines: &[f32]) -> Option<impl Fn(f32) -> f32> {
    let (n, mean, std, _) = owned_stats(field, cosines)?;
    (n >= MIN_CLUSTERS_JUDGED && std > 1e-12)
        .then(move || move |s: f32| ((s as f64 - mean) / std) as f32)
}

/// The verdict on a query from its cosine against every cluster; `None` when no cluster owns a
/// Gaussian.
pub fn match_test(field: &Field, cosines: &[f32]) -> Option<MatchTest> {
    let (_, _, _, best) = owned_stats(field, cosines)?;
    let z = z_of(field, cosines).map(|z| z(best));
    Some(MatchTest {
        matched: z.is_none_or(|z| z >= NO_MATCH_Z),
        best_score: best,
        z,
    })
}

/// For a segmentation: whether each cluster's score for one class clears the test, i.e. the
/// cluster stands out for that class as a matching query's best cluster does. Every cluster
/// clears on a field too small to judge.
pub(crate) fn clears(field: &Field, cosines: &[f32]) -> Vec<bool> {
    match z_of(field, cosines) {
        Some(z) => cosines.iter().map(|&s| z(s) >= NO_MATCH_Z).collect(),
        None => vec![true; cosines.len()],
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

    #[test]
    fn a_best_cluster_that_stands_out_matches_and_one_among_equals_does_not() {
        // 20 clusters scoring 0.1 ± 0.01 and one scoring 0.9: z ≈ 4.4.
        let mut cos: Vec<f32> = (0..20).map(|i| 0.1 + 0.001 * (i % 3) as f32).collect();
        let field = field_of(21, 0);
        cos.push(0.9);
        let t = match_test(&field, &cos).unwrap();
        assert!(t.matched && t.z.unwrap() > 4.0, "{t:?}");
        assert_eq!(t.best_score, 0.9);
        // A spread with no outlier: uniform on [0, 1], the best at z ≈ 1.7.
        let flat: Vec<f32> = (0..21).map(|i| i as f32 / 20.0).collect();
        let t = match_test(&field, &flat).unwrap();
        assert!(!t.matched && t.z.unwrap() < NO_MATCH_Z, "{t:?}");
    }

    #[test]
    fn a_small_or_flat_field_is_not_judged_and_matches() {
        let small = field_of(MIN_CLUSTERS_JUDGED - 1, 0);
        let cos: Vec<f32> = (0..MIN_CLUSTERS_JUDGED - 1).map(|i| i as f32).collect();
        let t = match_test(&small, &cos).unwrap();
        assert!(t.matched && t.z.is_none(), "{t:?}");
        assert!(clears(&small, &cos).iter().all(|&c| c));
        let big = field_of(30, 0);
        let t = match_test(&big, &[0.3; 30]).unwrap();
        assert!(t.matched && t.z.is_none(), "all equal: {t:?}");
    }

    #[test]
    fn clusters_owning_no_gaussian_are_left_out() {
        // 20 owned clusters at 0 and 1, one at 10; 10 empty ones at 10 would hide the outlier.
        let field = field_of(21, 10);
        let mut cos: Vec<f32> = (0..20).map(|i| (i % 2) as f32).collect();
        cos.push(10.0);
        cos.extend([10.0; 10]);
        let t = match_test(&field, &cos).unwrap();
        assert!(t.matched && t.z.unwrap() > 4.0, "{t:?}");
        let cleared = clears(&field, &cos);
        assert!(cleared[20] && !cleared[0] && !cleared[1]);
    }
}
