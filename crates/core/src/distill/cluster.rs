//! Context-aware single-step clustering (§3.4): a graph over the kept masks with an edge where
//! the 3D IoU of their Gaussian sets reaches τ_IoU and their CLIP cosine reaches τ_feat;
//! clusters are its connected components.

use rayon::prelude::*;

pub use super::graph::Clustering;
use super::graph::{dot, normalize_rows, CoVisibility, KeptMask, Overlaps, UnionFind};
use crate::params::{Ablation, DistillParams};

/// Builds the graph and returns its components.
pub fn cluster(kept: &[KeptMask], n_gaussians: usize, params: &DistillParams) -> Clustering {
    cluster_covisible(kept, n_gaussians, params, None)
}

/// [`cluster`] with the IoU of two masks measured over the Gaussians both their views see
/// (the refined method's `covis`) when `covis` is given.
pub fn cluster_covisible(
    kept: &[KeptMask],
    n_gaussians: usize,
    params: &DistillParams,
    covis: Option<&CoVisibility>,
) -> Clustering {
    let (edges, overlapping) = match params.ablation {
        Ablation::NoGeometric => (semantic_edges(kept, params.feat), 0),
        _ => geometric_edges(kept, n_gaussians, params, covis),
    };
    let mut uf = UnionFind::new(kept.len());
    for &(a, b) in &edges {
        uf.union(a as usize, b as usize);
    }
    let mut label = vec![u32::MAX; kept.len()];
    let mut mask_cluster = Vec::with_capacity(kept.len());
    let mut n_clusters = 0u32;
    for k in 0..kept.len() {
        let root = uf.find(k);
        if label[root] == u32::MAX {
            label[root] = n_clusters;
            n_clusters += 1;
        }
        mask_cluster.push(label[root]);
    }
    Clustering {
        mask_cluster,
        n_clusters: n_clusters as usize,
        n_edges: edges.len(),
        n_overlapping_pairs: overlapping,
    }
}

/// Edges from sparse intersections: each mask against every later mask it shares Gaussians
/// with.
fn geometric_edges(
    kept: &[KeptMask],
    n_gaussians: usize,
    params: &DistillParams,
    covis: Option<&CoVisibility>,
) -> (Vec<(u32, u32)>, usize) {
    let overlaps = Overlaps::new(
        kept.iter().map(|m| m.gaussians.as_slice()).collect(),
        n_gaussians,
    );
    let use_semantic = params.ablation != Ablation::NoSemantic;
    let per_mask: Vec<(Vec<(u32, u32)>, usize)> = overlaps.map(
        |k, other| other > k,
        |k, shared| {
            let size_k = kept[k].gaussians.len() as f64;
            let mut edges = Vec::new();
            for &(other, count) in shared {
                let inter = count as f64;
                let union = match covis {
                    None => size_k + kept[other as usize].gaussians.len() as f64 - inter,
                    Some(cv) => cv.union(k, other as usize, count) as f64,
                };
                // Compared in f32 like the threshold itself, so IoU = τ exactly is an edge.
                let iou = (inter / union) as f32;
                if iou >= params.iou
                    && (!use_semantic
                        || dot(&kept[k].feature, &kept[other as usize].feature) >= params.feat)
                {
                    edges.push((k as u32, other));
                }
            }
            (edges, shared.len())
        },
    );
    let overlapping = per_mask.iter().map(|p| p.1).sum();
    (
        per_mask.into_iter().flat_map(|p| p.0).collect(),
        overlapping,
    )
}

/// Edges by cosine alone (the no-geometric ablation): every pair of kept masks is compared.
fn semantic_edges(kept: &[KeptMask], feat: f32) -> Vec<(u32, u32)> {
    (0..kept.len())
        .into_par_iter()
        .flat_map_iter(|k| {
            (k + 1..kept.len())
                .filter(move |&o| dot(&kept[k].feature, &kept[o].feature) >= feat)
                .map(move |o| (k as u32, o as u32))
        })
        .collect()
}

/// Normalised mean feature of each cluster (C × dim, row-major).
pub fn cluster_features(kept: &[KeptMask], clustering: &Clustering, dim: usize) -> Vec<f32> {
    let mut sums = vec![0.0f64; clustering.n_clusters * dim];
    for (m, &c) in kept.iter().zip(&clustering.mask_cluster) {
        let row = &mut sums[c as usize * dim..(c as usize + 1) * dim];
        for (s, f) in row.iter_mut().zip(&m.feature) {
            *s += *f as f64;
        }
    }
    normalize_rows(&sums, dim)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(gaussians: std::ops::Range<u32>, feature: [f32; 2]) -> KeptMask {
        let n = (feature[0] * feature[0] + feature[1] * feature[1]).sqrt();
        KeptMask {
            mask: 0,
            gaussians: gaussians.collect(),
            feature: vec![feature[0] / n, feature[1] / n],
            influence: 1.0,
            member_influence: Vec::new(),
        }
    }

    fn params(ablation: Ablation) -> DistillParams {
        DistillParams {
            iou: 0.6,
            feat: 0.75,
            ablation,
            ..DistillParams::default()
        }
    }

    /// Masks 0,1: same object (IoU 0.8, cos 1). Mask 2: overlaps 1 strongly but different
    /// semantics (cos 0). Mask 3: far away, same semantics as 0. Mask 4: same semantics as 0,
    /// overlapping it weakly (IoU 0.25).
    fn scene() -> Vec<KeptMask> {
        vec![
            mask(0..100, [1.0, 0.0]),
            mask(10..110, [1.0, 0.02]),
            mask(15..110, [0.0, 1.0]),
            mask(500..600, [1.0, 0.0]),
            mask(75..175, [1.0, 0.01]),
        ]
    }

    #[test]
    fn full_method_needs_both_conditions() {
        let c = cluster(&scene(), 1000, &params(Ablation::None));
        assert_eq!(c.mask_cluster, vec![0, 0, 1, 2, 3]);
        assert_eq!(c.n_clusters, 4);
        assert_eq!(c.n_edges, 1);
    }

    #[test]
    fn no_semantic_merges_by_overlap_alone() {
        let c = cluster(&scene(), 1000, &params(Ablation::NoSemantic));
        // 0-1 (0.82), 1-2 (0.95), 0-2 (0.74) are all above 0.6: one object; 3 and 4 apart.
        assert_eq!(c.mask_cluster, vec![0, 0, 0, 1, 2]);
    }

    #[test]
    fn no_geometric_merges_by_cosine_alone() {
        let c = cluster(&scene(), 1000, &params(Ablation::NoGeometric));
        assert_eq!(c.mask_cluster, vec![0, 0, 1, 0, 0]);
        assert_eq!(c.n_clusters, 2);
    }

    #[test]
    fn iou_is_computed_exactly_at_the_threshold() {
        // |A ∩ B| = 60, |A ∪ B| = 100: IoU exactly 0.6 is an edge (≥).
        let masks = vec![mask(0..80, [1.0, 0.0]), mask(20..100, [1.0, 0.0])];
        let c = cluster(&masks, 100, &params(Ablation::None));
        assert_eq!(c.n_clusters, 1);
        let strict = DistillParams {
            iou: 0.61,
            ..params(Ablation::None)
        };
        assert_eq!(cluster(&masks, 100, &strict).n_clusters, 2);
    }

    #[test]
    fn features_are_normalised_means() {
        let masks = scene();
        let c = cluster(&masks, 1000, &params(Ablation::NoGeometric));
        let f = cluster_features(&masks, &c, 2);
        for row in f.chunks(2) {
            let n = (row[0] * row[0] + row[1] * row[1]).sqrt();
            assert!((n - 1.0).abs() < 1e-6);
        }
        assert_eq!(&f[2..4], &[0.0, 1.0]);
    }
}
