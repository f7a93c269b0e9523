//! Selections: the rule (top1 or multi), the per-cluster index, and the selected Gaussians.

use serde::{Deserialize, Serialize};

use super::error::QueryError;
use super::relevancy::{relevancy_scores, Negatives};
use super::score::cluster_scores;
use crate::field::{Field, NO_CLUSTER};

/// Default δ of the multi-instance mode: every cluster whose cosine is within δ of the best one
/// is selected too. Chosen on a synthetic `lerf` scene kept out of the reported results (seed 3):
/// LERF-OVS mIoU 53.2 / 71.0 / 81.7 / 73.2 at δ = 0.01 / 0.02 / 0.05 / 0.10 (top1: 23.4) with
/// the first generator; the current one (class directions from the test encoder) prefers 0.10
/// (83.3 vs 76.2), kept at 0.05 for the reasons in docs/cli.md "Selection modes".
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

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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

/// Each cluster's Gaussians, ascending, in one array (compressed rows): a selection copies its
/// clusters' rows instead of scanning every Gaussian's id. 4 bytes per assigned Gaussian plus 4
/// per cluster; built once per resident scene, on its first selection.
#[derive(Debug, Clone, Default)]
pub struct ClusterIndex {
    /// `offsets[c]..offsets[c + 1]` is cluster c's range of `members`.
    offsets: Vec<u32>,
    pub(super) members: Vec<u32>,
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
    select_with(field, None, query, mode, None)
}

/// [`select`] or [`select_indexed`] ranked by relevancy against `negatives`
/// ([`relevancy_scores`]) instead of the cosine: top1 takes the most relevant cluster, multi
/// every cluster within `delta` of its relevancy (relevancy units, (0, 1)). The clusters'
/// `score` is their relevancy.
pub fn select_relevant(
    field: &Field,
    index: Option<&ClusterIndex>,
    query: &[f32],
    mode: SelectMode,
    negatives: &Negatives,
) -> Result<Selection, QueryError> {
    select_with(field, index, query, mode, Some(negatives))
}

/// [`select`] answered from `index` (built from the same field): the same selection, in time
/// proportional to the clusters' sizes instead of the scene's.
pub fn select_indexed(
    field: &Field,
    index: &ClusterIndex,
    query: &[f32],
    mode: SelectMode,
) -> Result<Selection, QueryError> {
    select_with(field, Some(index), query, mode, None)
}

fn select_with(
    field: &Field,
    index: Option<&ClusterIndex>,
    query: &[f32],
    mode: SelectMode,
    negatives: Option<&Negatives>,
) -> Result<Selection, QueryError> {
    check_mode(mode)?;
    let scores = match negatives {
        Some(n) => relevancy_scores(field, query, n)?,
        None => cluster_scores(field, query)?,
    };
    select_scored(field, index, &scores, mode)
}

/// Refuses a multi mode whose δ is not a finite number ≥ 0.
pub(crate) fn check_mode(mode: SelectMode) -> Result<(), QueryError> {
    match mode {
        SelectMode::Multi { delta } if !(delta.is_finite() && delta >= 0.0) => {
            Err(QueryError::BadDelta(delta))
        }
        _ => Ok(()),
    }
}

/// The selection `mode` makes from every cluster's score (a cosine or a relevancy); `mode`
/// is checked by the caller ([`check_mode`]), before anything is scored.
pub(crate) fn select_scored(
    field: &Field,
    index: Option<&ClusterIndex>,
    scores: &[f32],
    mode: SelectMode,
) -> Result<Selection, QueryError> {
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
