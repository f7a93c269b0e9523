//! The refined method's `whole` (docs/whole-objects.md): every Gaussian of an object in its
//! object's cluster, the ones no kept mask reached included (back sides, occluded parts,
//! Gaussians under τ_contrib in every view).
//!
//! The mask assignment is the seed. Each cluster gets a spatial extent (a box on the principal
//! axes of its seeds, their 1st to 99th percentile, grown by its own size on each axis); a
//! seed outside its own cluster's extent is an outlier of that cluster (a wall mask's patch on
//! a chair's back) and is unassigned again. Labels then spread over the 3D neighbour graph of
//! `refine::neighbours_within_reach` until nothing changes: an unassigned Gaussian takes the
//! cluster with the most weight among its assigned neighbours (opacity × closeness), when at
//! least [`MIN_VOTES`] of them hold it, its share of the weight (the assignment's confidence)
//! is at least [`MIN_CONFIDENCE`], and the Gaussian lies inside that cluster's extent.
//! Floaters far from every surface have no neighbour in reach and stay unassigned.

use rayon::prelude::*;

use super::refine::{largest_scale, neighbours_within_reach, NEIGHBOUR_RADIUS};
use crate::field::NO_CLUSTER;
use crate::scene::Gaussians;

/// The share of a cluster's seeds below and above its extent on each axis. A wall's cluster
/// holds about 5 % floaters and a few % of the objects in front of it (masks' errors), spread
/// over the room: the 1st–99th percentile box took the chairs in (tuning seed 100, scannet),
/// the 10th–90th does not. Tried 0.01, 0.05, 0.1, 0.2 on seed 100; 0.1 was best on 3D IoU.
pub const EXTENT_TAIL: f64 = 0.1;
/// How far the extent grows past its seeds on each axis, in units of the seeds' range on that
/// axis: an object seen from the front has its back within one depth of its front, and the
/// 10 % tails cut off are taken back. Tried 0.5, 1, 1.5, 2 on seed 100 (lerf and scannet);
/// 1.5 was best on 3D IoU on both.
pub const EXTENT_GROW: f32 = 1.5;
/// Assigned neighbours that must hold a cluster for a Gaussian to take it.
pub const MIN_VOTES: u32 = 2;
/// The winning cluster's least share of the assigned neighbours' weight.
pub const MIN_CONFIDENCE: f32 = 0.5;
/// Rounds at most (the spreading stops earlier when a round changes nothing).
pub const MAX_ROUNDS: usize = 512;

/// What [`complete_objects`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Completion {
    /// Seeds outside their own cluster's extent, unassigned before spreading.
    pub outliers: usize,
    /// Gaussians unassigned before spreading that ended in a cluster.
    pub filled: usize,
    pub rounds: usize,
    /// Mean confidence of the spread assignments (0 when none).
    pub mean_confidence: f32,
}

/// A cluster's extent: a box on the principal axes of its seeds' centres.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Extent {
    centre: [f32; 3],
    axes: [[f32; 3]; 3],
    lo: [f32; 3],
    hi: [f32; 3],
}

impl Extent {
    fn contains(&self, p: &[f32; 3]) -> bool {
        let d = [
            p[0] - self.centre[0],
            p[1] - self.centre[1],
            p[2] - self.centre[2],
        ];
        (0..3).all(|a| {
            let t = dot3(&d, &self.axes[a]);
            t >= self.lo[a] && t <= self.hi[a]
        })
    }
}

fn dot3(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Eigenvectors of a symmetric 3 × 3 matrix (cyclic Jacobi rotations), as rows; orthonormal.
fn principal_axes(m: [[f64; 3]; 3]) -> [[f32; 3]; 3] {
    let mut a = m;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0f64]];
    for _ in 0..32 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-15 * (a[0][0].abs() + a[1][1].abs() + a[2][2].abs()).max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A ← Jᵀ A J with J the rotation in the (p, q) plane.
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    // Columns of v are the eigenvectors.
    let col = |j: usize| [v[0][j] as f32, v[1][j] as f32, v[2][j] as f32];
    [col(0), col(1), col(2)]
}

/// Each cluster's [`Extent`] over the Gaussians `ids` assign to it (finite centres only); none
/// for an empty cluster.
fn extents(gaussians: &Gaussians, ids: &[u16], n_clusters: usize) -> Vec<Option<Extent>> {
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); n_clusters];
    for (i, &c) in ids.iter().enumerate() {
        let finite = gaussians.positions[i].iter().all(|v| v.is_finite());
        if let Some(m) = members.get_mut(c as usize).filter(|_| finite) {
            m.push(i as u32);
        }
    }
    members
        .par_iter()
        .map(|m| {
            if m.is_empty() {
                return None;
            }
            let pos = |i: u32| gaussians.positions[i as usize];
            let n = m.len() as f64;
            let mut mean = [0.0f64; 3];
            for &i in m {
                for (s, v) in mean.iter_mut().zip(pos(i)) {
                    *s += v as f64 / n;
                }
            }
            let mut cov = [[0.0f64; 3]; 3];
            for &i in m {
                let p = pos(i);
                let d = [
                    p[0] as f64 - mean[0],
                    p[1] as f64 - mean[1],
                    p[2] as f64 - mean[2],
                ];
                for a in 0..3 {
                    for b in 0..3 {
                        cov[a][b] += d[a] * d[b] / n;
                    }
                }
            }
            let axes = principal_axes(cov);
            let centre = [mean[0] as f32, mean[1] as f32, mean[2] as f32];
            // The seeds' own reach: a cluster of one plane still extends a few Gaussians off it.
            let mut sizes: Vec<f32> = m
                .iter()
                .map(|&i| largest_scale(gaussians, i as usize))
                .filter(|s| s.is_finite())
                .collect();
            let margin = if sizes.is_empty() {
                0.0
            } else {
                let mid = sizes.len() / 2;
                *sizes.select_nth_unstable_by(mid, f32::total_cmp).1 * NEIGHBOUR_RADIUS
            };
            let (mut lo, mut hi) = ([0.0f32; 3], [0.0f32; 3]);
            let mut t: Vec<f32> = Vec::with_capacity(m.len());
            for a in 0..3 {
                t.clear();
                t.extend(m.iter().map(|&i| {
                    let p = pos(i);
                    dot3(
                        &[p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]],
                        &axes[a],
                    )
                }));
                t.sort_unstable_by(f32::total_cmp);
                let at = |q: f64| t[((t.len() - 1) as f64 * q).round() as usize];
                let (l, h) = (at(EXTENT_TAIL), at(1.0 - EXTENT_TAIL));
                let grow = EXTENT_GROW * (h - l) + margin;
                lo[a] = l - grow;
                hi[a] = h + grow;
            }
            Some(Extent {
                centre,
                axes,
                lo,
                hi,
            })
        })
        .collect()
}

/// Completes the clusters of `ids` (one per Gaussian, `n_clusters` of them, [`NO_CLUSTER`] for
/// none) over the Gaussians' 3D neighbourhoods; see the module's description. Synchronous
/// rounds (each reads the previous round's ids), ties to the lower cluster id: the result does
/// not depend on thread scheduling.
pub fn complete_objects(gaussians: &Gaussians, ids: &mut [u16], n_clusters: usize) -> Completion {
    let n = gaussians.len().min(ids.len());
    let ids = &mut ids[..n];
    let mut done = Completion::default();
    if n == 0 || n_clusters == 0 {
        return done;
    }
    let extent = extents(gaussians, ids, n_clusters);
    let inside = |c: u16, i: usize| {
        extent
            .get(c as usize)
            .and_then(Option::as_ref)
            .is_some_and(|e| e.contains(&gaussians.positions[i]))
    };
    for i in 0..n {
        if ids[i] != NO_CLUSTER && !inside(ids[i], i) {
            ids[i] = NO_CLUSTER;
            done.outliers += 1;
        }
    }
    let unassigned: Vec<u32> = (0..n as u32)
        .filter(|&i| ids[i as usize] == NO_CLUSTER)
        .collect();
    if unassigned.is_empty() || unassigned.len() == n {
        return done;
    }
    // Each neighbour's weight: its opacity (a faint Gaussian says little about what is there)
    // times its closeness within reach.
    let weighted: Vec<Vec<(u32, f32)>> = neighbours_within_reach(gaussians, n, &unassigned)
        .into_par_iter()
        .zip(&unassigned)
        .map(|(nbs, &i)| {
            let size_i = largest_scale(gaussians, i as usize);
            nbs.into_iter()
                .map(|(j, d2)| {
                    let reach = NEIGHBOUR_RADIUS * size_i.min(largest_scale(gaussians, j as usize));
                    let closeness = 1.0 - (d2.sqrt() / reach).min(1.0);
                    let opacity = gaussians.opacities[j as usize].clamp(0.0, 1.0);
                    (j, opacity * closeness + f32::EPSILON)
                })
                .collect()
        })
        .collect();
    let mut confidence_sum = 0.0f64;
    for round in 0..MAX_ROUNDS {
        let current: &[u16] = ids;
        let updates: Vec<(u32, u16, f32)> = unassigned
            .par_iter()
            .zip(&weighted)
            .filter(|(&i, _)| current[i as usize] == NO_CLUSTER)
            .filter_map(|(&i, nbs)| {
                // (cluster, votes, weight) over the assigned neighbours.
                let mut votes: Vec<(u16, u32, f32)> = Vec::new();
                let mut total = 0.0f32;
                for &(j, w) in nbs {
                    let c = current[j as usize];
                    if c == NO_CLUSTER {
                        continue;
                    }
                    total += w;
                    match votes.iter_mut().find(|v| v.0 == c) {
                        Some(v) => {
                            v.1 += 1;
                            v.2 += w;
                        }
                        None => votes.push((c, 1, w)),
                    }
                }
                let best = votes
                    .into_iter()
                    .max_by(|a, b| a.2.total_cmp(&b.2).then(b.0.cmp(&a.0)))?;
                let confidence = best.2 / total;
                (best.1 >= MIN_VOTES && confidence >= MIN_CONFIDENCE && inside(best.0, i as usize))
                    .then_some((i, best.0, confidence))
            })
            .collect();
        if updates.is_empty() {
            break;
        }
        done.rounds = round + 1;
        done.filled += updates.len();
        for (i, c, confidence) in updates {
            ids[i as usize] = c;
            confidence_sum += confidence as f64;
        }
    }
    if done.filled > 0 {
        done.mean_confidence = (confidence_sum / done.filled as f64) as f32;
    }
    done
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussians(positions: Vec<[f32; 3]>, scale: f32) -> Gaussians {
        let n = positions.len();
        Gaussians {
            positions,
            scales: vec![[scale; 3]; n],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; n],
            opacities: vec![0.9; n],
            sh_degree: 0,
            sh: Vec::new(),
        }
    }

    /// A grid of Gaussians 1 cm apart on a rectangle, at height z.
    fn sheet(nx: usize, ny: usize, x0: f32, z: f32) -> Vec<[f32; 3]> {
        (0..nx * ny)
            .map(|k| [x0 + (k % nx) as f32 * 0.01, (k / nx) as f32 * 0.01, z])
            .collect()
    }

    #[test]
    fn principal_axes_are_orthonormal_eigenvectors() {
        let m = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 1.0]];
        let axes = principal_axes(m);
        for a in 0..3 {
            for b in 0..3 {
                let d = dot3(&axes[a], &axes[b]);
                assert!(
                    (d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-5,
                    "{axes:?}"
                );
            }
            // M v = λ v: M v is parallel to v.
            let v = axes[a].map(|x| x as f64);
            let mv: Vec<f64> = (0..3)
                .map(|r| (0..3).map(|c| m[r][c] * v[c]).sum())
                .collect();
            let lambda: f64 = (0..3).map(|r| mv[r] * v[r]).sum();
            for r in 0..3 {
                assert!((mv[r] - lambda * v[r]).abs() < 1e-4, "{mv:?} {v:?}");
            }
        }
    }

    #[test]
    fn a_cluster_spreads_over_its_whole_object_however_far_and_a_floater_stays_out() {
        // A 30 × 10 sheet (the object), its first 5 columns seeded as cluster 0; a lone
        // Gaussian 1 m away.
        let mut pos = sheet(30, 10, 0.0, 0.0);
        pos.push([1.0, 1.0, 1.0]);
        let g = gaussians(pos, 0.01);
        let mut ids = vec![NO_CLUSTER; g.len()];
        for (k, id) in ids.iter_mut().enumerate().take(300) {
            if k % 30 < 5 {
                *id = 0;
            }
        }
        let done = complete_objects(&g, &mut ids, 1);
        // The extent of the seeds (5 columns, grown by their own width and a margin) is what
        // the cluster may take: columns up to about 10.
        let taken = ids[..300].iter().filter(|&&c| c == 0).count();
        assert!(taken > 50 && taken < 150, "{taken}");
        assert_eq!(ids[300], NO_CLUSTER);
        assert!(done.filled > 0 && done.mean_confidence > 0.99, "{done:?}");
    }

    #[test]
    fn an_object_behind_its_seen_front_is_taken_over_many_rounds() {
        // An 80 × 10 sheet seeded over 60 of its columns: the remaining 20 lie within the
        // seeds' extent and fill, deeper than the 8 rounds `coverage` stops at.
        let g = gaussians(sheet(80, 10, 0.0, 0.0), 0.01);
        let mut ids = vec![NO_CLUSTER; g.len()];
        for (k, id) in ids.iter_mut().enumerate() {
            if k % 80 < 60 {
                *id = 3;
            }
        }
        let mut before = ids.clone();
        let done = complete_objects(&g, &mut ids, 4);
        assert!(ids.iter().all(|&c| c == 3), "{done:?}");
        assert!(done.rounds > super::super::refine::ROUNDS, "{done:?}");
        super::super::refine::fill_from_neighbours(&g, &mut before);
        assert!(before.contains(&NO_CLUSTER), "coverage alone stops short");
    }

    #[test]
    fn a_seed_far_outside_its_cluster_is_an_outlier_and_takes_its_surroundings_cluster() {
        // Cluster 0: a wide sheet at z = 0 (1 m × 10 cm, 1 cm spacing). Cluster 1: a small
        // sheet at z = 0.5 whose 3 × 3 corner a wrong mask gave to cluster 0.
        let wall = sheet(100, 10, 0.0, 0.0);
        let chair = sheet(10, 10, 0.3, 0.5);
        let n_wall = wall.len();
        let g = gaussians([wall, chair].concat(), 0.01);
        let mut ids = vec![0u16; g.len()];
        for k in 0..100 {
            let id = &mut ids[n_wall + k];
            *id = if k % 10 < 3 && k / 10 < 3 { 0 } else { 1 };
        }
        let done = complete_objects(&g, &mut ids, 2);
        assert_eq!(done.outliers, 9, "{done:?}");
        assert!(
            ids[n_wall..].iter().all(|&c| c == 1),
            "{:?}",
            &ids[n_wall..]
        );
        assert!(ids[..n_wall].iter().all(|&c| c == 0));
    }

    #[test]
    fn a_gaussian_its_neighbours_disagree_on_stays_unassigned() {
        // The centre's six neighbours 1 cm away on ±x, ±y, ±z, two per cluster: no cluster
        // holds half the weight.
        let d = 0.01;
        let pos = vec![
            [0.0, 0.0, 0.0],
            [d, 0.0, 0.0],
            [-d, 0.0, 0.0],
            [0.0, d, 0.0],
            [0.0, -d, 0.0],
            [0.0, 0.0, d],
            [0.0, 0.0, -d],
        ];
        let g = gaussians(pos, 0.01);
        let mut ids = vec![NO_CLUSTER, 0, 0, 1, 1, 2, 2];
        let done = complete_objects(&g, &mut ids, 3);
        assert_eq!(ids[0], NO_CLUSTER, "{done:?}");
        // Four of the six for cluster 0: it wins with confidence 2/3.
        let mut ids = vec![NO_CLUSTER, 0, 0, 0, 0, 2, 2];
        let done = complete_objects(&g, &mut ids, 3);
        assert_eq!(ids[0], 0);
        assert!((done.mean_confidence - 2.0 / 3.0).abs() < 1e-3, "{done:?}");
    }
}
