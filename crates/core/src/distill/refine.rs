//! The refinements past the paper (`method=refined`, docs/refined-method.md). Each is a switch
//! of [`Refinements`](crate::params::Refinements); with all of them off none of this runs and
//! the field is the paper's, bit for bit.
//!
//! - **covis**: the mask graph's IoU over the Gaussians both masks' views can see
//!   ([`CoVisibility`]).
//! - **merge**: a cluster-level pass joining a cluster to one that contains it when their
//!   features agree ([`merge_contained`]).
//! - **features**: influence-weighted cluster features without the masks that disagree with
//!   their cluster ([`weighted_cluster_features`]).
//! - **coverage**: unassigned Gaussians take the cluster their 3D neighbours agree on
//!   ([`fill_from_neighbours`]).

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use super::graph::{dot, normalize_rows, Clustering, KeptMask, Overlaps, UnionFind};
pub use super::graph::{CoVisibility, Visibility};
use crate::field::NO_CLUSTER;
use crate::scene::Gaussians;

/// A kept mask is composite when it holds at least this share of a mask of another
/// established cluster whose feature's cosine with the composite's is below τ_feat (the
/// graph's own test) ...
pub const COMPOSITE_CONTAINMENT: f64 = 0.5;
/// ... established meaning a cluster of at least this many masks (several views agree it is a
/// thing of its own).
pub const COMPOSITE_MIN_MASKS: usize = 3;

/// Kept masks that hold most of a mask of another, established cluster with a feature of its
/// own: SAM's large level answering "the table with what stands on it". Such a mask links its
/// support's cluster to every object on it and takes the objects' Gaussians (it is often
/// their most influential mask), so the refined method sets it aside and clusters again.
/// Only a mask larger than the one it holds counts, and only against a cluster of at least
/// [`COMPOSITE_MIN_MASKS`] masks (a view-dependent reflection or a one-view blob never
/// makes its support composite).
pub fn composite_masks(
    kept: &[KeptMask],
    clustering: &Clustering,
    n_gaussians: usize,
    feat: f32,
) -> Vec<bool> {
    let mut cluster_masks = vec![0usize; clustering.n_clusters];
    for &c in &clustering.mask_cluster {
        cluster_masks[c as usize] += 1;
    }
    let overlaps = Overlaps::new(
        kept.iter().map(|m| m.gaussians.as_slice()).collect(),
        n_gaussians,
    );
    let established =
        |m: usize| cluster_masks[clustering.mask_cluster[m] as usize] >= COMPOSITE_MIN_MASKS;
    let marked: Vec<u32> = overlaps
        .map(
            |m, k| {
                established(m)
                    && clustering.mask_cluster[k] != clustering.mask_cluster[m]
                    && kept[k].gaussians.len() > kept[m].gaussians.len()
            },
            |m, shared| {
                let size = kept[m].gaussians.len() as f64;
                shared
                    .iter()
                    .filter(|&&(k, inter)| {
                        inter as f64 / size >= COMPOSITE_CONTAINMENT
                            && dot(&kept[k as usize].feature, &kept[m].feature) < feat
                    })
                    .map(|&(k, _)| k)
                    .collect::<Vec<u32>>()
            },
        )
        .into_iter()
        .flatten()
        .collect();
    let mut composite = vec![false; kept.len()];
    for k in marked {
        composite[k as usize] = true;
    }
    composite
}

/// Each Gaussian's most influential mask among `kept` (by [`KeptMask::member_influence`];
/// ties to the earlier mask, as the injection breaks them), or `u32::MAX`.
pub fn most_influential(kept: &[KeptMask], n_gaussians: usize) -> Vec<u32> {
    let mut best = vec![0.0f32; n_gaussians];
    let mut mask = vec![u32::MAX; n_gaussians];
    for (k, m) in kept.iter().enumerate() {
        for (&g, &inf) in m.gaussians.iter().zip(&m.member_influence) {
            if let Some(b) = best.get_mut(g as usize) {
                if inf > *b {
                    *b = inf;
                    mask[g as usize] = k as u32;
                }
            }
        }
    }
    mask
}

/// A cluster joins another when at least this share of the smaller one's Gaussians (the union
/// of its masks' sets) lies in the larger one.
pub const MERGE_CONTAINMENT: f64 = 0.5;
/// ... and their cluster features have at least this cosine. Cluster features are means over
/// views, so they agree more than single masks do: one object's fragments score 0.95 and
/// above, two objects sharing the CLIP-mean direction about 0.6–0.8 (synthetic benchmark).
pub const MERGE_FEATURE: f32 = 0.9;

/// Joins clusters contained one in the other (|A ∩ B| / min(|A|, |B|) ≥ `containment`) whose
/// features (`features`, C × dim, unit rows) have cosine ≥ `feature`, over the union of each
/// cluster's masks' Gaussian sets. The pairs are taken most similar first, and a pair joins
/// its two groups only while their Gaussian-weighted mean features still agree (cosine ≥
/// `feature`), so agreeing neighbours do not chain two things that never agree; clusters
/// renumbered by first appearance of their masks, as [`super::cluster::cluster`] numbers them.
pub fn merge_contained(
    kept: &[KeptMask],
    clustering: &Clustering,
    features: &[f32],
    dim: usize,
    n_gaussians: usize,
    containment: f64,
    feature: f32,
) -> Clustering {
    let n = clustering.n_clusters;
    // Each cluster's Gaussian set: the sorted union of its masks' sets.
    let mut sets: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (m, &c) in kept.iter().zip(&clustering.mask_cluster) {
        sets[c as usize].extend_from_slice(&m.gaussians);
    }
    sets.par_iter_mut().for_each(|s| {
        s.sort_unstable();
        s.dedup();
    });
    let overlaps = Overlaps::new(sets.iter().map(Vec::as_slice).collect(), n_gaussians);
    let row = |c: usize| &features[c * dim..(c + 1) * dim];
    let mut candidates: Vec<(u32, u32, f32)> = overlaps
        .map(
            |a, b| b > a,
            |a, shared| {
                shared
                    .iter()
                    .filter_map(|&(b, inter)| {
                        let smaller = sets[a].len().min(sets[b as usize].len()) as f64;
                        let cosine = dot(row(a), row(b as usize));
                        (inter as f64 / smaller >= containment && cosine >= feature)
                            .then_some((a as u32, b, cosine))
                    })
                    .collect::<Vec<_>>()
            },
        )
        .into_iter()
        .flatten()
        .collect();
    // Most similar pairs first; a pair joins only while the two groups it would join still
    // agree (their Gaussian-weighted mean features at cosine ≥ `feature`). Plain components
    // chain: an object's cluster inside a close-up "object on the table" cluster inside the
    // table's would make the object part of the table although the two never agree.
    candidates.sort_by(|x, y| y.2.total_cmp(&x.2).then((x.0, x.1).cmp(&(y.0, y.1))));
    let mut sums: Vec<f64> = (0..n)
        .flat_map(|c| {
            let weight = sets[c].len() as f64;
            row(c).iter().map(move |&v| v as f64 * weight)
        })
        .collect();
    let agree = |sums: &[f64], a: usize, b: usize| {
        let (ra, rb) = (&sums[a * dim..(a + 1) * dim], &sums[b * dim..(b + 1) * dim]);
        let norm = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>().sqrt();
        let d: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
        d >= feature as f64 * norm(ra) * norm(rb)
    };
    let mut uf = UnionFind::new(n);
    let mut edges = 0usize;
    for &(a, b, _) in &candidates {
        let (ra, rb) = (uf.find(a as usize), uf.find(b as usize));
        if ra == rb || !agree(&sums, ra, rb) {
            continue;
        }
        uf.union(ra, rb);
        edges += 1;
        let (root, other) = if uf.find(ra) == ra {
            (ra, rb)
        } else {
            (rb, ra)
        };
        for j in 0..dim {
            sums[root * dim + j] += sums[other * dim + j];
        }
    }
    let mut label = vec![u32::MAX; n];
    let mut next = 0u32;
    let mask_cluster = clustering
        .mask_cluster
        .iter()
        .map(|&c| {
            let root = uf.find(c as usize);
            if label[root] == u32::MAX {
                label[root] = next;
                next += 1;
            }
            label[root]
        })
        .collect();
    Clustering {
        mask_cluster,
        n_clusters: next as usize,
        n_edges: clustering.n_edges + edges,
        n_overlapping_pairs: clustering.n_overlapping_pairs,
    }
}

/// Cluster features as influence-weighted means of their masks' features (a mask that carries
/// more of the blended weight says more about what the cluster looks like), each cluster's
/// masks whose feature has cosine below `outlier` with the first mean left out of the second
/// (a cluster keeps at least its best-agreeing mask). C × dim, unit rows.
pub fn weighted_cluster_features(
    kept: &[KeptMask],
    clustering: &Clustering,
    dim: usize,
    outlier: f32,
) -> Vec<f32> {
    let mean = |keep: &dyn Fn(usize) -> bool| {
        let mut sums = vec![0.0f64; clustering.n_clusters * dim];
        for (k, (m, &c)) in kept.iter().zip(&clustering.mask_cluster).enumerate() {
            if !keep(k) {
                continue;
            }
            let w = m.influence.max(f32::MIN_POSITIVE) as f64;
            for (s, f) in sums[c as usize * dim..(c as usize + 1) * dim]
                .iter_mut()
                .zip(&m.feature)
            {
                *s += w * *f as f64;
            }
        }
        normalize_rows(&sums, dim)
    };
    let first = mean(&|_| true);
    let agreement: Vec<f32> = kept
        .iter()
        .zip(&clustering.mask_cluster)
        .map(|(m, &c)| {
            let row = &first[c as usize * dim..(c as usize + 1) * dim];
            row.iter().zip(&m.feature).map(|(a, b)| a * b).sum()
        })
        .collect();
    // The best-agreeing mask of every cluster stays, whatever its cosine.
    let mut best = vec![(f32::NEG_INFINITY, usize::MAX); clustering.n_clusters];
    for (k, (&a, &c)) in agreement.iter().zip(&clustering.mask_cluster).enumerate() {
        if a > best[c as usize].0 {
            best[c as usize] = (a, k);
        }
    }
    mean(&|k| agreement[k] >= outlier || best[clustering.mask_cluster[k] as usize].1 == k)
}

/// How far a neighbour may be, in units of the smaller of the two Gaussians' largest scale
/// axes: a floater (large, isotropic) next to a surface of small Gaussians reaches none of
/// them.
pub const NEIGHBOUR_RADIUS: f32 = 3.0;
/// Neighbours looked at per Gaussian.
pub const NEIGHBOURS: usize = 12;
/// Assigned neighbours that must agree on a cluster for a Gaussian to take it.
pub const MIN_VOTES: u32 = 2;
/// Rounds of spreading: each round lets the newly assigned vote in the next, so a cluster
/// grows up to this many neighbour steps into the unassigned surface behind it.
pub const ROUNDS: usize = 8;

/// What [`fill_from_neighbours`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Fill {
    pub filled: usize,
    pub rounds: usize,
}

/// Each Gaussian's largest scale axis: what its reach to a neighbour is measured in.
pub(crate) fn largest_scale(gaussians: &Gaussians, i: usize) -> f32 {
    let s = gaussians.scales[i];
    s[0].max(s[1]).max(s[2])
}

/// The neighbours of each Gaussian of `of` among the first `n` Gaussians, with their squared
/// distances: up to [`NEIGHBOURS`] nearest centres within [`NEIGHBOUR_RADIUS`] × the smaller
/// of the two Gaussians' largest scales, nearest first. A Gaussian with a non-finite centre or
/// scale has none and is no one's.
pub(crate) fn neighbours_within_reach(
    gaussians: &Gaussians,
    n: usize,
    of: &[u32],
) -> Vec<Vec<(u32, f32)>> {
    let finite: Vec<[f32; 3]> = gaussians.positions[..n]
        .iter()
        .map(|p| {
            if p.iter().all(|v| v.is_finite()) {
                *p
            } else {
                [f32::MAX; 3]
            }
        })
        .collect();
    // The tree indexes by u32, which the distillation's Gaussian count already is.
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(&finite) else {
        return vec![Vec::new(); of.len()];
    };
    let k = NonZero::new(NEIGHBOURS + 1).unwrap_or(NonZero::<usize>::MIN);
    let size = |i: usize| largest_scale(gaussians, i);
    of.par_iter()
        .map(|&i| {
            let i = i as usize;
            let r = NEIGHBOUR_RADIUS * size(i);
            if !(r.is_finite() && r > 0.0) || finite[i][0] == f32::MAX {
                return Vec::new();
            }
            tree.query(&finite[i])
                .nearest_n::<SquaredEuclidean<f32>>(k)
                .within(r * r)
                .execute()
                .into_iter()
                .filter_map(|nb| {
                    let j = nb.item as usize;
                    let reach = NEIGHBOUR_RADIUS * size(i).min(size(j));
                    (j != i && nb.distance <= reach * reach).then_some((j as u32, nb.distance))
                })
                .collect()
        })
        .collect()
}

/// Gives each unassigned Gaussian (`ids[i] == NO_CLUSTER`) the cluster most of its assigned
/// neighbours have, when at least [`MIN_VOTES`] of them agree on it. A neighbour is one of the
/// [`NEIGHBOURS`] nearest centres within [`NEIGHBOUR_RADIUS`] × the smaller of the two
/// Gaussians' largest scales. Rounds are synchronous (each reads the previous round's ids), so
/// the result does not depend on thread scheduling. Ties go to the lower cluster id.
pub fn fill_from_neighbours(gaussians: &Gaussians, ids: &mut [u16]) -> Fill {
    let n = gaussians.len().min(ids.len());
    let unassigned: Vec<u32> = (0..n as u32)
        .filter(|&i| ids[i as usize] == NO_CLUSTER)
        .collect();
    if unassigned.is_empty() || unassigned.len() == n {
        return Fill::default();
    }
    // Neighbour lists of the unassigned, found once.
    let neighbours: Vec<Vec<u32>> = neighbours_within_reach(gaussians, n, &unassigned)
        .into_iter()
        .map(|nbs| nbs.into_iter().map(|(j, _)| j).collect())
        .collect();
    let mut fill = Fill::default();
    for round in 0..ROUNDS {
        let current: &[u16] = ids;
        let updates: Vec<(u32, u16)> = unassigned
            .par_iter()
            .zip(&neighbours)
            .filter(|(&i, _)| current[i as usize] == NO_CLUSTER)
            .filter_map(|(&i, nbs)| {
                let mut votes: Vec<(u16, u32)> = Vec::new();
                for &j in nbs {
                    let c = current[j as usize];
                    if c == NO_CLUSTER {
                        continue;
                    }
                    match votes.iter_mut().find(|v| v.0 == c) {
                        Some(v) => v.1 += 1,
                        None => votes.push((c, 1)),
                    }
                }
                votes
                    .into_iter()
                    .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
                    .filter(|v| v.1 >= MIN_VOTES)
                    .map(|v| (i, v.0))
            })
            .collect();
        if updates.is_empty() {
            break;
        }
        fill.rounds = round + 1;
        fill.filled += updates.len();
        for (i, c) in updates {
            ids[i as usize] = c;
        }
    }
    fill
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(
        gaussians: impl IntoIterator<Item = u32>,
        feature: [f32; 2],
        influence: f32,
    ) -> KeptMask {
        let n = (feature[0] * feature[0] + feature[1] * feature[1]).sqrt();
        KeptMask {
            mask: 0,
            gaussians: gaussians.into_iter().collect(),
            feature: vec![feature[0] / n, feature[1] / n],
            influence,
            member_influence: Vec::new(),
        }
    }

    fn singletons(n: usize) -> Clustering {
        Clustering {
            mask_cluster: (0..n as u32).collect(),
            n_clusters: n,
            n_edges: 0,
            n_overlapping_pairs: 0,
        }
    }

    #[test]
    fn a_part_mask_inside_its_object_merges_and_a_neighbour_object_does_not() {
        // Object 0..100; a part 10..30 of it with the same feature; a book standing on it
        // (90..140) contained by half, with another feature; a far mask of the same feature.
        let kept = vec![
            mask(0..100, [1.0, 0.1], 1.0),
            mask(10..30, [1.0, 0.12], 1.0),
            mask(90..140, [0.2, 1.0], 1.0),
            mask(500..520, [1.0, 0.1], 1.0),
        ];
        let c = singletons(4);
        let f: Vec<f32> = kept.iter().flat_map(|m| m.feature.clone()).collect();
        let merged = merge_contained(&kept, &c, &f, 2, 1000, MERGE_CONTAINMENT, MERGE_FEATURE);
        assert_eq!(merged.mask_cluster, vec![0, 0, 1, 2]);
        assert_eq!(merged.n_clusters, 3);
    }

    /// The chain that plain components make at many views: a bottle's cluster inside a
    /// close-up "bottle on the table" cluster (features 23° apart) inside the table's (25°
    /// further): each pair agrees, the bottle and the table do not. The bottle keeps its
    /// close-up; the table stays apart.
    #[test]
    fn a_merge_does_not_chain_an_object_into_its_support_through_a_close_up() {
        let at = |deg: f32| [deg.to_radians().cos(), deg.to_radians().sin()];
        let kept = vec![
            mask(100..120, at(0.0), 1.0),
            mask(90..130, at(23.0), 1.0),
            mask(0..200, at(48.0), 1.0),
        ];
        let c = singletons(3);
        let f: Vec<f32> = kept.iter().flat_map(|m| m.feature.clone()).collect();
        let merged = merge_contained(&kept, &c, &f, 2, 1000, MERGE_CONTAINMENT, MERGE_FEATURE);
        assert_eq!(merged.mask_cluster, vec![0, 0, 1]);
        // Without the bottle, the close-up does join the table (the pair agrees).
        let kept = kept[1..].to_vec();
        let f: Vec<f32> = kept.iter().flat_map(|m| m.feature.clone()).collect();
        let merged = merge_contained(
            &kept,
            &singletons(2),
            &f,
            2,
            1000,
            MERGE_CONTAINMENT,
            MERGE_FEATURE,
        );
        assert_eq!(merged.mask_cluster, vec![0, 0]);
    }

    #[test]
    fn a_mask_holding_an_established_object_of_another_feature_is_composite() {
        // A book seen in three views (masks 0..3, one cluster); a "table with the book" mask
        // (3) holding all of it; a plain table mask (4) beside it; a reflection of the book
        // on the table (5, one mask, the book's feature) inside the table mask.
        let kept = vec![
            mask(100..120, [0.0, 1.0], 1.0),
            mask(102..122, [0.0, 1.0], 1.0),
            mask(98..118, [0.05, 1.0], 1.0),
            mask(0..130, [1.0, 0.3], 1.0),
            mask(0..98, [1.0, 0.0], 1.0),
            mask(10..16, [0.02, 1.0], 1.0),
        ];
        let c = Clustering {
            mask_cluster: vec![0, 0, 0, 1, 1, 2],
            n_clusters: 3,
            n_edges: 0,
            n_overlapping_pairs: 0,
        };
        let composite = composite_masks(&kept, &c, 200, 0.75);
        assert_eq!(composite, vec![false, false, false, true, false, false]);
    }

    #[test]
    fn without_composites_each_gaussian_takes_its_next_most_influential_mask() {
        let mut a = mask(0..4, [1.0, 0.0], 1.0);
        a.member_influence = vec![0.9, 0.9, 0.1, 0.1];
        let mut b = mask(2..6, [0.0, 1.0], 1.0);
        b.member_influence = vec![0.5, 0.5, 0.5, 0.5];
        assert_eq!(
            most_influential(&[a.clone(), b.clone()], 7),
            vec![0, 0, 1, 1, 1, 1, u32::MAX]
        );
        assert_eq!(
            most_influential(&[b], 7),
            vec![u32::MAX, u32::MAX, 0, 0, 0, 0, u32::MAX]
        );
    }

    #[test]
    fn overlap_below_the_containment_share_stays_apart() {
        let kept = vec![
            mask(0..100, [1.0, 0.0], 1.0),
            mask(60..200, [1.0, 0.0], 1.0),
        ];
        let f: Vec<f32> = kept.iter().flat_map(|m| m.feature.clone()).collect();
        // 40 shared of the smaller 100: 0.4 < 0.5.
        let merged = merge_contained(&kept, &singletons(2), &f, 2, 1000, 0.5, 0.9);
        assert_eq!(merged.n_clusters, 2);
    }

    #[test]
    fn co_visible_iou_counts_only_what_both_views_see() {
        // View 0 sees Gaussians 0..60 (front and side), view 1 sees 40..100 (side and back).
        // Mask a (view 0) = 0..60, mask b (view 1) = 40..100: plain IoU 20/100, but over what
        // both views see (40..60) they agree exactly.
        let mut vis = Visibility::new(100, 2);
        for g in 0..60 {
            vis.mark(g, 0);
        }
        for g in 40..100 {
            vis.mark(g, 1);
        }
        let kept = vec![mask(0..60, [1.0, 0.0], 1.0), mask(40..100, [1.0, 0.0], 1.0)];
        let cv = CoVisibility::new(&kept, vec![0, 1], &vis, 2);
        assert_eq!(cv.union(0, 1, 20), 20);
        // Two masks of one view: the plain union.
        let same = CoVisibility::new(&kept, vec![0, 0], &vis, 2);
        assert_eq!(same.union(0, 1, 20), 60 + 20 - 20);
    }

    #[test]
    fn influence_weights_the_feature_and_an_outlier_mask_is_dropped() {
        let kept = vec![
            mask(0..10, [1.0, 0.0], 3.0),
            mask(0..10, [1.0, 0.2], 1.0),
            mask(0..10, [0.0, 1.0], 0.5),
        ];
        let c = Clustering {
            mask_cluster: vec![0, 0, 0],
            n_clusters: 1,
            n_edges: 0,
            n_overlapping_pairs: 0,
        };
        let f = weighted_cluster_features(&kept, &c, 2, 0.75);
        // The [0, 1] mask disagrees (cosine ≈ 0.16 with the first mean) and is left out; the
        // rest is (3·[1,0] + 1·[0.98,0.196]) normalised.
        let expect_y = 0.196 / ((3.98f32).powi(2) + 0.196f32.powi(2)).sqrt();
        assert!((f[1] - expect_y).abs() < 1e-3, "{f:?}");
        // A single disagreeing mask is still its cluster's feature.
        let lone = weighted_cluster_features(&kept[2..], &singletons(1), 2, 0.75);
        assert_eq!(lone, vec![0.0, 1.0]);
    }

    fn line_of_gaussians(positions: &[[f32; 3]], scale: f32) -> Gaussians {
        let n = positions.len();
        Gaussians {
            positions: positions.to_vec(),
            scales: vec![[scale; 3]; n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacities: vec![0.9; n],
            sh_degree: 0,
            sh: Vec::new(),
        }
    }

    #[test]
    fn an_unassigned_gaussian_takes_its_neighbours_cluster_and_a_lonely_one_stays_unassigned() {
        // A row of Gaussians 1 cm apart (scale 1 cm): 0..5 assigned to cluster 7, 5..10
        // unassigned behind them; one more 1 m away.
        let mut pos: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        pos.push([1.0, 1.0, 1.0]);
        let g = line_of_gaussians(&pos, 0.01);
        let mut ids = vec![NO_CLUSTER; 11];
        for id in ids.iter_mut().take(5) {
            *id = 7;
        }
        let fill = fill_from_neighbours(&g, &mut ids);
        assert_eq!(&ids[..10], &[7; 10], "the row fills round by round");
        assert_eq!(
            ids[10], NO_CLUSTER,
            "no neighbour within reach: stays unassigned"
        );
        assert_eq!(fill.filled, 5);
        assert!(fill.rounds >= 2);
    }

    #[test]
    fn a_large_floater_next_to_a_surface_stays_unassigned() {
        // Surface Gaussians of 1 cm at 1 cm spacing, a 10 cm floater 5 cm above them: its own
        // size would reach them, theirs does not reach it.
        let mut pos: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        pos.push([0.05, 0.05, 0.0]);
        let mut g = line_of_gaussians(&pos, 0.01);
        g.scales[10] = [0.1; 3];
        let mut ids = vec![3u16; 11];
        ids[10] = NO_CLUSTER;
        fill_from_neighbours(&g, &mut ids);
        assert_eq!(ids[10], NO_CLUSTER);
    }
}
