//! Preparing a view: every splat the camera sees (projected per Gaussian, or through the
//! chunks of a [`ChunkedScene`]), sorted front to back by a radix sort on depth, and binned into
//! the tile lists the blending stage walks.

use rayon::prelude::*;

use crate::render::chunks::ChunkedScene;
use crate::render::project::{project, Kernel, TileGrid, ViewTransform, TILE};
use crate::render::reach::{reach, PixelRect, VisibleSplat};
use crate::scene::{Camera, Gaussians};

/// A view ready to rasterize: the kernels of the visible splats sorted front to back and their
/// tile lists.
pub struct PreparedView {
    pub grid: TileGrid,
    /// Kernels of the visible splats, sorted by (depth, Gaussian index).
    pub kernels: Vec<Kernel>,
    /// `tile_offsets[t]..tile_offsets[t+1]` indexes `tile_entries` for tile t.
    pub tile_offsets: Vec<u32>,
    /// Indices into `kernels`, each tile's run in front-to-back order.
    pub tile_entries: Vec<u32>,
    /// Per entry of `tile_entries`: the pixels of the tile the splat can blend at (its
    /// [`reach`] in tile-local coordinates, half-open: x0, y0, x1, y1).
    pub entry_rects: Vec<[u8; 4]>,
}

/// Parts a view's visible splats are gathered in, in parallel (a multiple of any thread count
/// worth having, so that the threads share the work evenly).
const PARTS: usize = 64;

/// Buffers that preparing a view reuses from one view to the next: per part, the visible
/// splats; the depth keys and the radix sort's second buffer; the reach in depth order; per
/// run of the gather, its tiles' entry counts. Reusing them spares each view its page faults.
#[derive(Default)]
pub struct ViewScratch {
    parts: Vec<Vec<VisibleSplat>>,
    keys: Vec<u64>,
    keys_tmp: Vec<u64>,
    sorted_reach: Vec<PixelRect>,
    run_counts: Vec<Vec<u32>>,
}

impl PreparedView {
    /// A view with nothing in it, whose buffers [`PreparedView::prepare`] and
    /// [`PreparedView::prepare_from_scene`] fill.
    pub fn empty() -> Self {
        PreparedView {
            grid: TileGrid::new(0, 0),
            kernels: Vec::new(),
            tile_offsets: vec![0],
            tile_entries: Vec::new(),
            entry_rects: Vec::new(),
        }
    }

    /// Projects every Gaussian (or those `keep` accepts) and bins them into tiles.
    pub fn new(
        gaussians: &Gaussians,
        camera: &Camera,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
    ) -> Self {
        let mut view = Self::empty();
        view.prepare(gaussians, camera, keep, &mut ViewScratch::default());
        view
    }

    /// [`PreparedView::new`] into this view's buffers, reusing them and `scratch`'s.
    pub fn prepare(
        &mut self,
        gaussians: &Gaussians,
        camera: &Camera,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
        scratch: &mut ViewScratch,
    ) {
        let view = ViewTransform::new(camera);
        let n = gaussians.len();
        let per_part = n.div_ceil(PARTS).max(1);
        scratch.parts.resize_with(PARTS, Vec::new);
        scratch
            .parts
            .par_iter_mut()
            .enumerate()
            .for_each(|(part, out)| {
                out.clear();
                let range = (part * per_part).min(n)..((part + 1) * per_part).min(n);
                // Room for every Gaussian of the range: untouched pages cost nothing, and the
                // part never grows by copying itself.
                out.reserve(range.len());
                for i in range {
                    if keep.is_some_and(|k| !k(i)) {
                        continue;
                    }
                    if let Some(s) = project(gaussians, i, &view).filter(|s| s.tile_count() > 0) {
                        out.push(VisibleSplat::new(&s, reach(&s, &view.grid)));
                    }
                }
            });
        self.sort_and_bin(view.grid, scratch);
    }

    /// [`PreparedView::new`] of the scene `scene` was built from: the same view, bit for bit,
    /// with the chunks this camera cannot see skipped.
    pub fn from_scene(
        scene: &ChunkedScene,
        camera: &Camera,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
    ) -> Self {
        let mut view = Self::empty();
        view.prepare_from_scene(scene, camera, keep, &mut ViewScratch::default());
        view
    }

    /// [`PreparedView::from_scene`] into this view's buffers, reusing them and `scratch`'s.
    pub fn prepare_from_scene(
        &mut self,
        scene: &ChunkedScene,
        camera: &Camera,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
        scratch: &mut ViewScratch,
    ) {
        let view = ViewTransform::new(camera);
        let grid = view.grid;
        scratch.parts.resize_with(PARTS, Vec::new);
        scene.visible_into(&view, keep, &mut scratch.parts);
        self.sort_and_bin(grid, scratch);
    }

    /// Sorts the visible splats of `scratch.parts` (in any order) by depth and bins them into
    /// tiles.
    fn sort_and_bin(&mut self, grid: TileGrid, scratch: &mut ViewScratch) {
        let ViewScratch {
            parts,
            keys,
            keys_tmp,
            sorted_reach,
            run_counts,
        } = scratch;
        // A key's low half locates its splat: part (6 bits) and place in the part (26 bits).
        // Parts that large only come with scenes near 2³² Gaussians: then the splats are
        // gathered into the first part and located by place alone.
        let packed = parts.len() <= 64 && parts.iter().all(|p| p.len() < 1 << 26);
        let shift: u32 = if packed {
            26
        } else {
            let mut all = std::mem::take(&mut parts[0]);
            for p in parts.iter_mut().skip(1) {
                all.extend_from_slice(p);
                p.clear();
            }
            parts[0] = all;
            32
        };
        let parts = &*parts;
        let place_mask = (1u64 << shift) - 1;
        let at = |k: u64| -> &VisibleSplat {
            let low = k & 0xffff_ffff;
            &parts[(low >> shift) as usize][(low & place_mask) as usize]
        };
        keys.clear();
        for (p, part) in parts.iter().enumerate() {
            keys.extend(part.iter().enumerate().map(|(j, v)| {
                (u64::from(v.depth.to_bits()) << 32) | ((p as u64) << shift) | j as u64
            }));
        }
        depth_sort(keys, keys_tmp);
        // Ties in depth: by Gaussian index, as a stable sort of index-ordered input gives.
        let mut start = 0;
        while start < keys.len() {
            let depth = keys[start] >> 32;
            let mut end = start + 1;
            while end < keys.len() && keys[end] >> 32 == depth {
                end += 1;
            }
            if end - start > 1 {
                keys[start..end].sort_unstable_by_key(|&k| at(k).kernel.index);
            }
            start = end;
        }
        self.grid = grid;
        // One gather for both (each key's splat is one random read, not two), in as many runs
        // as threads, each run counting the entries its splats give each tile on the way.
        let n = keys.len();
        self.kernels.clear();
        self.kernels.resize(n, Kernel::EMPTY);
        sorted_reach.clear();
        sorted_reach.resize(n, PixelRect::EMPTY);
        let runs = rayon::current_num_threads().clamp(1, n.div_ceil(4096).max(1));
        let per_run = n.div_ceil(runs).max(1);
        let tiles = grid.tile_count();
        run_counts.resize_with(runs, Vec::new);
        for counts in run_counts.iter_mut() {
            counts.clear();
            counts.resize(tiles, 0);
        }
        let tiles_x = grid.tiles_x as usize;
        self.kernels
            .par_chunks_mut(per_run)
            .zip(sorted_reach.par_chunks_mut(per_run))
            .zip(keys.par_chunks(per_run))
            .zip(run_counts.par_iter_mut())
            .for_each(|(((kernels, reach), keys), counts)| {
                for (i, ((kernel, r), &k)) in kernels
                    .iter_mut()
                    .zip(reach.iter_mut())
                    .zip(keys)
                    .enumerate()
                {
                    // The keys are in depth order, their splats anywhere: ask for a later
                    // one's now, or each read stalls on its cache miss.
                    if let Some(&ahead) = keys.get(i + GATHER_AHEAD) {
                        let v = at(ahead);
                        prefetch(&v.kernel.mean);
                        prefetch(&v.reach.y1);
                    }
                    let v = at(k);
                    *kernel = v.kernel;
                    *r = v.reach;
                    for ty in tile_rows(&v.reach) {
                        let row = ty as usize * tiles_x;
                        let xs = tile_cols(&v.reach);
                        for c in &mut counts[row + xs.start as usize..row + xs.end as usize] {
                            *c += 1;
                        }
                    }
                }
            });
        let offsets = &mut self.tile_offsets;
        offsets.clear();
        offsets.resize(tiles + 1, 0);
        let mut total = 0u32;
        for t in 0..tiles {
            offsets[t] = total;
            for counts in &run_counts[..runs] {
                total += counts[t];
            }
        }
        offsets[tiles] = total;
        self.bin(grid, sorted_reach);
    }

    /// Fills the tile lists, whose offsets are set, from the sorted splats' reach `reach[k]`:
    /// in parallel over bands of tile rows (each band's entries are one run of the entry
    /// list), each band walking the splats in depth order.
    fn bin(&mut self, grid: TileGrid, reach: &[PixelRect]) {
        // Binned by reach, not by the 3σ tile rectangle: a tile the reach misses would only
        // ever reject the splat. Each entry carries the reach clipped to its tile, so the
        // blending loop reads it in sequence instead of looking it up per splat.
        let bands = rayon::current_num_threads().clamp(1, grid.tiles_y.max(1) as usize);
        let band_rows = grid.tiles_y.div_ceil(bands as u32).max(1);
        let tiles_x = grid.tiles_x as usize;
        let total = self.tile_offsets.last().copied().unwrap_or(0) as usize;
        self.tile_entries.clear();
        self.tile_entries.resize(total, 0);
        self.entry_rects.clear();
        self.entry_rects.resize(total, [0; 4]);
        // Each band's entries: from its first tile's offset to the next band's.
        let offsets = &self.tile_offsets;
        let mut band_slices = Vec::with_capacity(bands);
        let (mut entries, mut rects) = (&mut self.tile_entries[..], &mut self.entry_rects[..]);
        let mut done = 0usize;
        for band in 0..bands as u32 {
            let last_tile = (((band + 1) * band_rows).min(grid.tiles_y) as usize) * tiles_x;
            let end = offsets[last_tile] as usize;
            let (e, e_rest) = std::mem::take(&mut entries).split_at_mut(end - done);
            let (r, r_rest) = std::mem::take(&mut rects).split_at_mut(end - done);
            band_slices.push((band, e, r));
            (entries, rects) = (e_rest, r_rest);
            done = end;
        }
        band_slices
            .into_par_iter()
            .for_each(|(band, entries, rects)| {
                let first_row = band * band_rows;
                let last_row = (first_row + band_rows).min(grid.tiles_y);
                let first_tile = first_row as usize * tiles_x;
                let base = offsets[first_tile];
                // Cursors of the band's tiles, relative to the band's first entry.
                let mut cursor: Vec<u32> = offsets
                    [first_tile..(last_row as usize * tiles_x).max(first_tile)]
                    .iter()
                    .map(|&o| o - base)
                    .collect();
                for (k, r) in reach.iter().enumerate() {
                    let ys = tile_rows(r);
                    let (y_from, y_to) = (ys.start.max(first_row), ys.end.min(last_row));
                    if y_from >= y_to {
                        continue;
                    }
                    for ty in y_from..y_to {
                        let (ty0, ty1) = (ty * TILE, ty * TILE + TILE);
                        let local_y = [r.y0.max(ty0) - ty0, r.y1.min(ty1) - ty0];
                        for tx in tile_cols(r) {
                            let (tx0, tx1) = (tx * TILE, tx * TILE + TILE);
                            let t = (ty - first_row) as usize * tiles_x + tx as usize;
                            let c = cursor[t] as usize;
                            entries[c] = k as u32;
                            // Tile-local, within 0..=16: fits a byte.
                            rects[c] = [
                                (r.x0.max(tx0) - tx0) as u8,
                                local_y[0] as u8,
                                (r.x1.min(tx1) - tx0) as u8,
                                local_y[1] as u8,
                            ];
                            cursor[t] += 1;
                        }
                    }
                }
            });
    }

    /// Number of (tile, splat) pairs: the work the blending stage does at most.
    pub fn pair_count(&self) -> usize {
        self.tile_entries.len()
    }
}

/// How many keys ahead the gather asks for its splat.
const GATHER_AHEAD: usize = 12;

/// Asks for the cache line of `value` (a hint that cannot fault; nothing off x86-64).
#[inline(always)]
fn prefetch<T>(value: &T) {
    #[cfg(target_arch = "x86_64")]
    crate::render::simd::prefetch_hint(value);
    #[cfg(not(target_arch = "x86_64"))]
    let _ = value;
}

/// The tile rows a reach covers (none where it is empty).
#[inline(always)]
fn tile_rows(r: &PixelRect) -> std::ops::Range<u32> {
    if r.x0 >= r.x1 || r.y0 >= r.y1 {
        return 0..0;
    }
    r.y0 / TILE..r.y1.div_ceil(TILE)
}

/// The tile columns a non-empty reach covers.
#[inline(always)]
fn tile_cols(r: &PixelRect) -> std::ops::Range<u32> {
    r.x0 / TILE..r.x1.div_ceil(TILE)
}

/// Sorts `keys` (depth bits above, anything below) by their upper 32 bits, stably: an LSD radix
/// sort in three 11-bit passes, their histograms taken in one read. The depths are positive
/// (beyond the near plane), so their bit patterns order like their values (`total_cmp`, +inf
/// last). `tmp` is the second buffer.
pub(super) fn depth_sort(keys: &mut Vec<u64>, tmp: &mut Vec<u64>) {
    const SHIFTS: [u32; 3] = [32, 43, 54];
    let mut counts = vec![[0usize; 2048]; 3];
    for &k in keys.iter() {
        for (c, shift) in counts.iter_mut().zip(SHIFTS) {
            c[((k >> shift) & 0x7ff) as usize] += 1;
        }
    }
    tmp.clear();
    tmp.resize(keys.len(), 0);
    for (c, shift) in counts.iter_mut().zip(SHIFTS) {
        // One digit value for all: this pass would not move anything.
        if c.contains(&keys.len()) {
            continue;
        }
        let mut offset = 0usize;
        for v in c.iter_mut() {
            let n = *v;
            *v = offset;
            offset += n;
        }
        for &k in keys.iter() {
            let d = ((k >> shift) & 0x7ff) as usize;
            tmp[c[d]] = k;
            c[d] += 1;
        }
        std::mem::swap(keys, tmp);
    }
}
