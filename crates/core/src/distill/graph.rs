//! The mask graph's parts, shared by the injection that makes its nodes (`inject.rs`), the
//! clustering that joins them (`cluster.rs`, §3.4) and the refinements (`refine.rs`), and
//! depending on none of them: the kept masks ([`KeptMask`]), the views each Gaussian was seen
//! in and the co-visible IoU they give ([`Visibility`], [`CoVisibility`]), the sparse
//! intersections of the masks' Gaussian sets ([`Overlaps`]), the connected components
//! ([`UnionFind`], [`Clustering`]) and the feature arithmetic ([`dot`], [`normalize_rows`]).

use rayon::prelude::*;

/// A mask that survived the 3D-aware filter.
#[derive(Debug, Clone)]
pub struct KeptMask {
    /// Index into [`MaskTable`](super::inject::MaskTable).
    pub mask: u32,
    /// Sorted Gaussian indices (G_k).
    pub gaussians: Vec<u32>,
    /// Unit-norm CLIP feature.
    pub feature: Vec<f32>,
    /// Σ influence over G_k: how much of the view's blended weight the mask's set carries
    /// (weights the refined method's cluster features).
    pub influence: f32,
    /// Each member's influence, in the order of `gaussians`, when the injection keeps them
    /// ([`Injection::keeping_influences`](super::inject::Injection::keeping_influences); empty
    /// otherwise): what re-assigning the Gaussians
    /// after some kept masks are set aside needs.
    pub member_influence: Vec<f32>,
}

/// Which views each Gaussian reached a mask in: one bit per (Gaussian, view), N × ⌈V/64⌉
/// words (24 MB for 1M Gaussians and 150 views).
#[derive(Debug, Clone)]
pub struct Visibility {
    words: usize,
    bits: Vec<u64>,
}

impl Visibility {
    pub fn new(n_gaussians: usize, n_views: usize) -> Self {
        let words = n_views.div_ceil(64).max(1);
        Visibility {
            words,
            bits: vec![0; n_gaussians * words],
        }
    }

    #[inline]
    pub fn mark(&mut self, gaussian: u32, view: u32) {
        let at = gaussian as usize * self.words + view as usize / 64;
        if let Some(w) = self.bits.get_mut(at) {
            *w |= 1 << (view % 64);
        }
    }

    /// The views `gaussian` reached a mask in, as bit words.
    #[inline]
    fn views_of(&self, gaussian: u32) -> &[u64] {
        let at = gaussian as usize * self.words;
        self.bits.get(at..at + self.words).unwrap_or(&[])
    }
}

/// For every kept mask, how many of its Gaussians each view saw: what the IoU of two masks
/// from views i and j is measured over, |A ∩ B| / (|A ∩ V_j| + |B ∩ V_i| − |A ∩ B|), where V
/// is the set of Gaussians a view reached a mask with. A ⊂ V_i, so for two masks of one view
/// it is the plain IoU.
#[derive(Debug, Clone)]
pub struct CoVisibility {
    n_views: usize,
    /// View of each kept mask.
    mask_view: Vec<u32>,
    /// kept × n_views: |G_k ∩ V_v|.
    seen: Vec<u32>,
}

impl CoVisibility {
    pub fn new(
        kept: &[KeptMask],
        mask_view: Vec<u32>,
        visibility: &Visibility,
        n_views: usize,
    ) -> Self {
        let seen: Vec<u32> = kept
            .par_iter()
            .flat_map_iter(|m| {
                let mut row = vec![0u32; n_views];
                for &g in &m.gaussians {
                    for (w, &word) in visibility.views_of(g).iter().enumerate() {
                        let mut rest = word;
                        while rest != 0 {
                            let v = w * 64 + rest.trailing_zeros() as usize;
                            if let Some(c) = row.get_mut(v) {
                                *c += 1;
                            }
                            rest &= rest - 1;
                        }
                    }
                }
                row
            })
            .collect();
        CoVisibility {
            n_views,
            mask_view,
            seen,
        }
    }

    /// |A ∪ B| restricted to what both views see, for kept masks `a`, `b` sharing `inter`.
    #[inline]
    pub fn union(&self, a: usize, b: usize, inter: u32) -> u32 {
        let (va, vb) = (self.mask_view[a] as usize, self.mask_view[b] as usize);
        let a_in_b = self.seen[a * self.n_views + vb];
        let b_in_a = self.seen[b * self.n_views + va];
        (a_in_b + b_in_a).saturating_sub(inter).max(inter)
    }
}

/// Connected components of the mask graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// Cluster of each kept mask, numbered by first appearance.
    pub mask_cluster: Vec<u32>,
    pub n_clusters: usize,
    pub n_edges: usize,
    /// Mask pairs that share at least one Gaussian (the sparse intersections counted).
    pub n_overlapping_pairs: usize,
}

#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Which sorted Gaussian sets share Gaussians, found through a Gaussian → sets inverted index
/// (compressed rows) so that only pairs that overlap are ever touched. The mask graph, the
/// refined method's composite test and its cluster merge all count intersections this way.
pub(crate) struct Overlaps<'a> {
    sets: Vec<&'a [u32]>,
    /// `members[offsets[g]..offsets[g + 1]]`: the sets holding Gaussian g, ascending.
    offsets: Vec<u32>,
    members: Vec<u32>,
}

impl<'a> Overlaps<'a> {
    pub(crate) fn new(sets: Vec<&'a [u32]>, n_gaussians: usize) -> Self {
        let mut offsets = vec![0u32; n_gaussians + 1];
        for s in &sets {
            for &g in *s {
                if let Some(o) = offsets.get_mut(g as usize + 1) {
                    *o += 1;
                }
            }
        }
        for i in 1..offsets.len() {
            offsets[i] += offsets[i - 1];
        }
        let mut cursor = offsets.clone();
        let mut members = vec![0u32; offsets.last().copied().unwrap_or(0) as usize];
        for (k, s) in sets.iter().enumerate() {
            for &g in *s {
                if let Some(at) = cursor.get_mut(g as usize) {
                    members[*at as usize] = k as u32;
                    *at += 1;
                }
            }
        }
        Overlaps {
            sets,
            offsets,
            members,
        }
    }

    /// For every set a, in parallel: `visit(a, shared)` with `shared` the (b, |a ∩ b|) of every
    /// set b that `consider(a, b)` admits and that shares a Gaussian with a, in the order they
    /// were first met. Results in the order of a.
    pub(crate) fn map<T: Send>(
        &self,
        consider: impl Fn(usize, usize) -> bool + Sync,
        visit: impl Fn(usize, &[(u32, u32)]) -> T + Sync,
    ) -> Vec<T> {
        let n = self.sets.len();
        (0..n)
            .into_par_iter()
            .map_init(
                || (vec![0u32; n], Vec::<u32>::new(), Vec::<(u32, u32)>::new()),
                |(counts, touched, shared), a| {
                    for &g in self.sets[a] {
                        let (s, e) = (
                            self.offsets[g as usize] as usize,
                            self.offsets[g as usize + 1] as usize,
                        );
                        for &b in &self.members[s..e] {
                            if consider(a, b as usize) {
                                if counts[b as usize] == 0 {
                                    touched.push(b);
                                }
                                counts[b as usize] += 1;
                            }
                        }
                    }
                    shared.clear();
                    for &b in touched.iter() {
                        shared.push((b, counts[b as usize]));
                        counts[b as usize] = 0;
                    }
                    touched.clear();
                    visit(a, shared)
                },
            )
            .collect()
    }
}

/// Union-find with path halving and union by size.
pub(crate) struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }
    pub(crate) fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let grand = self.parent[self.parent[x] as usize];
            self.parent[x] = grand;
            x = grand as usize;
        }
        x
    }
    pub(crate) fn union(&mut self, a: usize, b: usize) {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        if self.size[ra] < self.size[rb] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb] = ra as u32;
        self.size[ra] += self.size[rb];
    }
}

/// Rows of `dim` summed features, each scaled to unit length (an all-zero row stays zero).
pub(crate) fn normalize_rows(sums: &[f64], dim: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; sums.len()];
    for (src, dst) in sums.chunks(dim.max(1)).zip(out.chunks_mut(dim.max(1))) {
        let n = src.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 0.0 {
            for (d, s) in dst.iter_mut().zip(src) {
                *d = (s / n) as f32;
            }
        }
    }
    out
}
