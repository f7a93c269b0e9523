//! Fused injection on the CPU: while blending, every (mask, Gaussian) pair whose weight
//! `w = α·T` reaches the contribution threshold is accumulated per tile; tiles are then merged
//! into one compact per-view result. Nothing per pixel outlives its tile.

use rayon::prelude::*;

use super::cpu::{blend_tile_local, for_each_tile, tile_bounds, PreparedView, TILE_PIXELS};
use super::project::TILE;

/// The Gaussians one mask of one view gathered: `G_k` and each member's influence `Σ w`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MaskContributions {
    /// Local mask index within the view.
    pub mask: u32,
    /// Sorted, unique Gaussian indices (the set G_k).
    pub gaussians: Vec<u32>,
    /// Influence of each Gaussian in `gaussians` on this mask: the sum of its w ≥ τ_contrib.
    pub influence: Vec<f32>,
}

/// Everything injection needs from one view, sorted by mask; masks no Gaussian reached are absent.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ViewContributions {
    pub masks: Vec<MaskContributions>,
}

impl ViewContributions {
    /// Builds the per-mask sets from `(mask << 32 | gaussian, w)` pairs in any order.
    pub fn from_pairs(mut pairs: Vec<(u64, f32)>) -> Self {
        // Stable: equal keys keep tile order, so influence sums are deterministic.
        pairs.par_sort_by_key(|p| p.0);
        Self::from_sorted_pairs(pairs)
    }

    /// [`ViewContributions::from_pairs`] of the concatenation of `runs`, for pairs that come in
    /// few masks: a stable counting sort by mask, then each mask's pairs sorted by Gaussian
    /// (stable too, and quick on the presorted runs of each tile). Equal keys keep their order
    /// in the runs, as the one stable sort keeps it, so the sums are the same bits.
    pub fn from_pair_runs(runs: Vec<Vec<(u64, f32)>>) -> Self {
        let masks = runs
            .iter()
            .flatten()
            .map(|p| (p.0 >> 32) as usize + 1)
            .max()
            .unwrap_or(0);
        let total: usize = runs.iter().map(Vec::len).sum();
        // Hundreds of masks at most in a view; past a table per pair, the general sort.
        if masks > total.max(1 << 16) {
            return Self::from_pairs(runs.concat());
        }
        let mut start = vec![0usize; masks + 1];
        for p in runs.iter().flatten() {
            start[(p.0 >> 32) as usize + 1] += 1;
        }
        for m in 0..masks {
            start[m + 1] += start[m];
        }
        let mut sorted = vec![(0u64, 0.0f32); total];
        let mut cursor = start.clone();
        for p in runs.into_iter().flatten() {
            let c = &mut cursor[(p.0 >> 32) as usize];
            sorted[*c] = p;
            *c += 1;
        }
        let mut buckets = Vec::with_capacity(masks);
        let mut rest = &mut sorted[..];
        for m in 0..masks {
            let (bucket, tail) = std::mem::take(&mut rest).split_at_mut(start[m + 1] - start[m]);
            buckets.push(bucket);
            rest = tail;
        }
        buckets
            .into_par_iter()
            .for_each(|bucket| bucket.sort_by_key(|p| p.0));
        Self::from_sorted_pairs(sorted)
    }

    /// The per-mask sets from pairs sorted by key, equal keys in the order their weights add.
    fn from_sorted_pairs(pairs: Vec<(u64, f32)>) -> Self {
        let mut masks: Vec<MaskContributions> = Vec::new();
        let mut last_key = u64::MAX;
        for (key, w) in pairs {
            let mask = (key >> 32) as u32;
            let gaussian = key as u32;
            if key == last_key {
                if let Some(m) = masks.last_mut() {
                    if let Some(i) = m.influence.last_mut() {
                        *i += w;
                    }
                }
                continue;
            }
            last_key = key;
            match masks.last_mut() {
                Some(m) if m.mask == mask => {
                    m.gaussians.push(gaussian);
                    m.influence.push(w);
                }
                _ => masks.push(MaskContributions {
                    mask,
                    gaussians: vec![gaussian],
                    influence: vec![w],
                }),
            }
        }
        ViewContributions { masks }
    }
}

/// Sums duplicate pairs within one tile (given in the visitor's order: pixels row-major, front
/// to back) so the merge handles each (mask, Gaussian) once per tile. Shared by the backends so
/// both sum in the same order.
pub fn compact_tile(mut pairs: Vec<(u64, f32)>) -> Vec<(u64, f32)> {
    pairs.sort_by_key(|p| p.0);
    let mut out: Vec<(u64, f32)> = Vec::with_capacity(pairs.len() / 4 + 1);
    for (k, w) in pairs {
        match out.last_mut() {
            Some(last) if last.0 == k => last.1 += w,
            _ => out.push((k, w)),
        }
    }
    out
}

/// Per-mask sums of the current splat's weights, in first-touch order.
struct SplatSums {
    gaussian: u32,
    /// Sum per mask id below the tile's largest plus one, whether it was touched since the
    /// last flush, and those ids in first-touch order.
    sum: Vec<(f32, bool)>,
    touched: Vec<u32>,
}

impl SplatSums {
    fn new(masks: usize) -> Self {
        SplatSums {
            gaussian: 0,
            sum: vec![(0.0, false); masks],
            touched: Vec::new(),
        }
    }

    #[inline(always)]
    fn add(&mut self, mask: u32, weight: f32) {
        let Some(slot) = self.sum.get_mut(mask as usize) else {
            return;
        };
        if !slot.1 {
            *slot = (0.0, true);
            self.touched.push(mask);
        }
        slot.0 += weight;
    }

    fn flush(&mut self, out: &mut Vec<(u64, f32)>) {
        for &m in &self.touched {
            let (w, _) = std::mem::replace(&mut self.sum[m as usize], (0.0, false));
            out.push(((m as u64) << 32 | self.gaussian as u64, w));
        }
        self.touched.clear();
    }
}

/// Rasterizes one view and returns its per-mask contributions. `mask_ids` is the view's mask map
/// at the prepared resolution (local mask index, −1 background).
pub fn contributions(
    prepared: &PreparedView,
    mask_ids: &[i32],
    threshold: f32,
) -> ViewContributions {
    let per_tile: Vec<Vec<(u64, f32)>> = for_each_tile(prepared.grid, |tile, scratch| {
        let mut pairs: Vec<(u64, f32)> = Vec::with_capacity((TILE * TILE) as usize);
        // Blends arrive splat by splat (one Gaussian is one splat of the tile), each splat's
        // pixels row-major: summing w per mask while a splat lasts adds each (mask, Gaussian)
        // key's weights in the order `compact_tile` would (its stable sort keeps the pixel-major
        // push order, which is row-major per key too), starting from 0 + first = first. So the
        // sums are the same bits, with one pair per key to sort instead of one per pixel.
        // The tile's mask ids by tile pixel (−1 outside the image), looked up once.
        let b = tile_bounds(&prepared.grid, tile);
        let width = prepared.grid.width as usize;
        let mut masks = [-1i32; TILE_PIXELS];
        for ly in 0..b.y1 - b.y0 {
            let row = (b.y0 + ly) as usize * width + b.x0 as usize;
            let width = (b.x1 - b.x0) as usize;
            let local = &mut masks[(ly * TILE) as usize..][..width];
            if let Some(ids) = mask_ids.get(row..row + width) {
                local.copy_from_slice(ids);
            }
        }
        let mut sums = SplatSums::new(masks.iter().map(|&m| m + 1).max().unwrap_or(0) as usize);
        // Background pixels inject nothing, so they are not blended at all; nor is a pixel
        // whose T fell below τ, where no later blend reaches w ≥ τ. Every blended pixel has a
        // mask, then.
        blend_tile_local(
            prepared,
            tile,
            scratch,
            threshold,
            threshold,
            |l| masks[l] >= 0,
            |l, gaussian, _alpha, weight| {
                if weight >= threshold {
                    if gaussian != sums.gaussian {
                        sums.flush(&mut pairs);
                        sums.gaussian = gaussian;
                    }
                    sums.add(masks[l] as u32, weight);
                }
            },
        );
        sums.flush(&mut pairs);
        // Keys are unique within the tile: any sort gives the order `compact_tile` gives.
        pairs.sort_unstable_by_key(|p| p.0);
        pairs
    });
    ViewContributions::from_pair_runs(per_tile)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn pair_runs_give_the_sets_and_sums_of_one_stable_sort_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..50 {
            // Tile runs, each sorted by key and unique within itself, keys shared across runs.
            let masks = [1u64, 3, 40, 300][case % 4];
            let runs: Vec<Vec<(u64, f32)>> = (0..rng.random_range(0..60))
                .map(|_| {
                    let mut run: Vec<(u64, f32)> = (0..rng.random_range(0..80))
                        .map(|_| {
                            let key = rng.random_range(0..masks) << 32 | rng.random_range(0..500);
                            (key, rng.random_range(0.04f32..3.0))
                        })
                        .collect();
                    run.sort_by_key(|p| p.0);
                    run.dedup_by_key(|p| p.0);
                    run
                })
                .collect();
            let want = ViewContributions::from_pairs(runs.concat());
            let got = ViewContributions::from_pair_runs(runs);
            assert_eq!(want.masks.len(), got.masks.len(), "case {case}");
            for (w, g) in want.masks.iter().zip(&got.masks) {
                assert_eq!(
                    (w.mask, &w.gaussians),
                    (g.mask, &g.gaussians),
                    "case {case}"
                );
                let bits = |m: &MaskContributions| {
                    m.influence.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                };
                assert_eq!(bits(w), bits(g), "case {case}");
            }
        }
    }
}
