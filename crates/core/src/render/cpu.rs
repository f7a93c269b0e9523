//! The CPU tile rasterizer: projection, depth ordering, tile binning and per-tile front-to-back
//! blending, parallel over tiles with rayon. Each blended (pixel, Gaussian, w = α·T) is handed to
//! a per-tile visitor, so no per-pixel list is ever stored for a whole image.

use rayon::prelude::*;

use super::chunks::ChunkedScene;
use super::project::{project, Kernel, Splat, TileGrid, ViewTransform, TILE, T_MIN};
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

/// A half-open pixel rectangle: x in [x0, x1), y in [y0, y1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl PixelRect {
    pub const EMPTY: PixelRect = PixelRect {
        x0: 0,
        y0: 0,
        x1: 0,
        y1: 0,
    };
}

/// What sorting and binning need of a visible splat (a [`Splat`] with a tile, which
/// [`reach`] has refined into pixels): 52 bytes where the splat and its reach were 72.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisibleSplat {
    pub kernel: Kernel,
    /// View-space z (the sort key).
    pub depth: f32,
    pub reach: PixelRect,
}

impl VisibleSplat {
    #[inline(always)]
    pub fn new(splat: &Splat, reach: PixelRect) -> Self {
        VisibleSplat {
            kernel: splat.kernel,
            depth: splat.depth,
            reach,
        }
    }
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
    super::simd::prefetch_hint(value);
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
fn depth_sort(keys: &mut Vec<u64>, tmp: &mut Vec<u64>) {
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

/// The pixels where `splat` can pass [`Kernel::alpha_at`](super::project::Kernel::alpha_at)'s power cut-off, within its tiles.
/// Everywhere outside, the exact f32 test rejects it, so skipping those pixels changes nothing.
///
/// The power is −q/2 with q = dᵀQd, Q = (a b; b c) the f32 conic taken as exact reals. Where
/// q > L the f32 evaluation (rounded offsets, products and sums: a few ulp of
/// S = ½(a·dx² + c·dy²) + |b·dx·dy| ≤ κ·q/2, κ = (1 + r)/(1 − r) ≤ 4ac/det, r = |b|/√(ac)) is still below
/// the cut-off −K once L = 2K·(1 + 64·ε·κ). The set q ≤ L lies within |dx| ≤ √(L·(Q⁻¹)ₓₓ),
/// |dy| ≤ √(L·(Q⁻¹)ᵧᵧ), padded here by 1e-6 relative and 1e-3 pixel. Where the bound would be
/// loose (κ > 10⁴: nearly degenerate conic) or meaningless (no negative cut-off, non-finite
/// values), the splat keeps all the pixels of its tiles, as the tile rectangle always gave.
pub fn reach(splat: &Splat, grid: &TileGrid) -> PixelRect {
    let full = PixelRect {
        x0: splat.tile_min[0] * TILE,
        y0: splat.tile_min[1] * TILE,
        x1: (splat.tile_max[0] * TILE).min(grid.width),
        y1: (splat.tile_max[1] * TILE).min(grid.height),
    };
    let k = &splat.kernel;
    let [a, b, c] = k.conic.map(f64::from);
    let cutoff = f64::from(k.power_cutoff);
    if !(cutoff < 0.0) || !(a > 0.0) || !(c > 0.0) {
        return full;
    }
    // Exact in f64: products of two f32 values.
    let det = a * c - b * b;
    if !(det > 0.0) {
        return full;
    }
    let inv_det = 1.0 / det;
    // κ = (1 + r)/(1 − r) = (1 + r)²/(1 − r²) ≤ 4ac/det (r < 1): the larger value serves as κ,
    // which only widens the bound, for one division instead of a square root and two.
    let kappa = 4.0 * a * c * inv_det;
    if !(kappa <= 1e4) {
        return full;
    }
    let level = -2.0 * cutoff * (1.0 + 64.0 * f64::from(f32::EPSILON) * kappa);
    let hx = (level * c * inv_det).sqrt() * (1.0 + 1e-6) + 1e-3;
    let hy = (level * a * inv_det).sqrt() * (1.0 + 1e-6) + 1e-3;
    let (mx, my) = (f64::from(k.mean[0]), f64::from(k.mean[1]));
    let span = |lo: f64, hi: f64, full_lo: u32, full_hi: u32| -> Option<(u32, u32)> {
        if !(lo.is_finite() && hi.is_finite()) {
            return None;
        }
        // Pixel centres p with lo ≤ p ≤ hi; clamped to the tiles' pixels.
        let first = crate::math::ceil(lo)
            .max(full_lo as f64)
            .min(full_hi as f64) as u32;
        let end = (crate::math::floor(hi) + 1.0)
            .max(full_lo as f64)
            .min(full_hi as f64) as u32;
        Some((first, end.max(first)))
    };
    match (
        span(mx - hx, mx + hx, full.x0, full.x1),
        span(my - hy, my + hy, full.y0, full.y1),
    ) {
        (Some((x0, x1)), Some((y0, y1))) => PixelRect { x0, y0, x1, y1 },
        _ => full,
    }
}

/// Receives the contributions of one tile's pixels. One visitor is made per tile.
pub trait TileVisitor: Send {
    /// Whether the rasterizer should blend this pixel at all (row-major pixel index).
    #[inline(always)]
    fn wants_pixel(&self, _pixel: usize) -> bool {
        true
    }
    /// Gaussian `gaussian` is blended at `pixel` with `alpha` and weight `w = alpha · T`,
    /// called front to back.
    fn blend(&mut self, pixel: usize, gaussian: u32, alpha: f32, weight: f32);
    /// The pixel is done; `transmittance` is its final T.
    #[inline(always)]
    fn end_pixel(&mut self, _pixel: usize, _transmittance: f32) {}
}

/// Tile coordinates handed to the visitor factory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileId {
    pub x: u32,
    pub y: u32,
    pub index: usize,
}

/// Per-tile working state of the blending loop, reused from tile to tile on a thread.
pub(crate) struct TileScratch {
    /// Whether the pixel is in the image and the visitor wanted it.
    wanted: [bool; TILE_PIXELS],
    /// Transmittance per tile pixel.
    transmittance: [f32; TILE_PIXELS],
    /// Blends of the tile in splat order: (tile pixel, Gaussian, alpha, w).
    records: Vec<(u32, u32, f32, f32)>,
    /// Blends regrouped per pixel.
    by_pixel: Vec<(u32, f32, f32)>,
}

pub(super) const TILE_PIXELS: usize = (TILE * TILE) as usize;

impl TileScratch {
    pub(crate) fn new() -> Self {
        TileScratch {
            wanted: [false; TILE_PIXELS],
            transmittance: [1.0; TILE_PIXELS],
            records: Vec::new(),
            by_pixel: Vec::new(),
        }
    }
}

/// Pixel bounds of a tile, half-open, clipped to the image.
#[inline]
pub(crate) fn tile_bounds(grid: &TileGrid, tile: TileId) -> PixelRect {
    let x0 = tile.x * TILE;
    let y0 = tile.y * TILE;
    PixelRect {
        x0,
        y0,
        x1: (x0 + TILE).min(grid.width),
        y1: (y0 + TILE).min(grid.height),
    }
}

/// The blending state of one tile: which pixels still blend (a bit per pixel, a `u16` per
/// row), how many, and each pixel's T; shared by the scalar rows and the vector ones.
pub(super) struct TileLive<'a> {
    pub(super) live: [u16; W],
    pub(super) live_count: u32,
    pub(super) transmittance: &'a mut [f32; TILE_PIXELS],
    /// A pixel stops once its T falls below this (0: never).
    pub(super) stop_below: f32,
    /// Only blends with w ≥ this are handed to the caller (−∞: all of them).
    pub(super) report_from: f32,
}

/// Tile width in pixels, as an index.
pub(super) const W: usize = TILE as usize;

impl TileLive<'_> {
    /// Splat `s` over row `ly` of the tile (pixel centres `xs`, `fy`), at the pixels of
    /// `candidates` (live, in its reach) between `x0` and `x1`. Branch-free over the row's span
    /// in chunks of four pixels: the same f32 expression per pixel as `Kernel::alpha_at`, so the
    /// same bits.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn row_scalar(
        &mut self,
        s: &Kernel,
        xs: &[f32; W],
        fy: f32,
        ly: usize,
        (x0, x1): (usize, usize),
        candidates: u16,
        on_blend: &mut impl FnMut(usize, u32, f32, f32),
    ) {
        let mut power = [0.0f32; W];
        let mut pass = 0u16;
        for c in (x0 / 4)..x1.div_ceil(4) {
            for lx in 4 * c..4 * c + 4 {
                power[lx] = s.power_at(xs[lx], fy);
                pass |= (s.may_blend(power[lx]) as u16) << lx;
            }
        }
        let mut bits = candidates & pass;
        while bits != 0 {
            let lx = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let Some(alpha) = s.alpha_of(power[lx]) else {
                continue;
            };
            let l = ly * W + lx;
            let transmittance = self.transmittance[l];
            let next = transmittance * (1.0 - alpha);
            if next < T_MIN {
                self.live[ly] &= !(1u16 << lx);
                self.live_count -= 1;
                continue;
            }
            let weight = alpha * transmittance;
            if weight >= self.report_from {
                on_blend(l, s.index, alpha, weight);
            }
            self.transmittance[l] = next;
            if next < self.stop_below {
                self.live[ly] &= !(1u16 << lx);
                self.live_count -= 1;
            }
        }
    }
}

/// Front-to-back blending of one tile, splat by splat: each splat visits only the pixels of its
/// [`reach`] in this tile, row by row, skipping pixels that are done. Per pixel this makes the
/// same decisions in the same order as walking the tile's list pixel by pixel (the skipped
/// pixels are those the exact test rejects), so `on_blend(tile pixel, Gaussian, alpha, w)` sees,
/// for every pixel, exactly the pixel-major sequence; only the interleaving across pixels
/// differs, and each splat's pixels come row-major. `scratch.wanted` must be set by the caller;
/// on return `scratch.transmittance` holds every wanted pixel's final T.
///
/// A pixel also stops once its T falls below `stop_below` (0: never): for a caller that only
/// wants blends with w = α·T ≥ `stop_below`, as every later blend there has w ≤ T (α < 1, and
/// the f32 product of T and α ≤ 0.99 rounds to at most T), so none of them would count. Its
/// final T is then not the full render's. Only blends with w ≥ `report_from` reach `on_blend`
/// (`f32::NEG_INFINITY`: all).
///
/// On x86-64 CPUs with AVX2 and FMA whose C library's `expf` this crate's vector port matches
/// ([`super::simd`]), the rows run eight pixels a vector, with the same results bit for bit.
#[inline(always)]
fn blend_tile_splats(
    prepared: &PreparedView,
    tile: TileId,
    scratch: &mut TileScratch,
    stop_below: f32,
    report_from: f32,
    mut on_blend: impl FnMut(usize, u32, f32, f32),
) {
    let b = tile_bounds(&prepared.grid, tile);
    // One bit per pixel still blending (wanted, T not exhausted), a u16 per tile row.
    let mut live = [0u16; W];
    for (ly, row) in live.iter_mut().enumerate() {
        for lx in 0..W {
            *row |= (scratch.wanted[ly * W + lx] as u16) << lx;
        }
    }
    let live_count: u32 = live.iter().map(|r| r.count_ones()).sum();
    scratch.transmittance = [1.0; TILE_PIXELS];
    let mut state = TileLive {
        live,
        live_count,
        transmittance: &mut scratch.transmittance,
        stop_below,
        report_from,
    };
    let xs: [f32; W] = std::array::from_fn(|i| (b.x0 + i as u32) as f32);
    let start = prepared.tile_offsets[tile.index] as usize;
    let end = prepared.tile_offsets[tile.index + 1] as usize;
    let entries = &prepared.tile_entries[start..end];
    let rects = &prepared.entry_rects[start..end];
    #[cfg(target_arch = "x86_64")]
    if let Some(rows) = super::simd::Rows::detect() {
        rows.blend(
            prepared,
            entries,
            rects,
            &xs,
            b.y0,
            &mut state,
            &mut on_blend,
        );
        return;
    }
    blend_entries_scalar(
        prepared,
        entries,
        rects,
        &xs,
        b.y0,
        &mut state,
        &mut on_blend,
    );
}

/// The splats of `entries` (with their tile-local reach `rects`) over a tile whose pixel centres
/// are `xs` across and start at `y0` down, one pixel at a time.
#[inline(always)]
pub(super) fn blend_entries_scalar(
    prepared: &PreparedView,
    entries: &[u32],
    rects: &[[u8; 4]],
    xs: &[f32; W],
    y0: u32,
    state: &mut TileLive,
    on_blend: &mut impl FnMut(usize, u32, f32, f32),
) {
    for (&k, rect) in entries.iter().zip(rects) {
        let s = &prepared.kernels[k as usize];
        // Every pixel of the tile is done: no later splat can blend.
        if state.live_count == 0 {
            break;
        }
        let [x0, ry0, x1, ry1] = (*rect).map(usize::from);
        let span = ((1u32 << x1) - (1u32 << x0)) as u16;
        for ly in ry0..ry1 {
            let candidates = state.live[ly] & span;
            if candidates == 0 {
                continue;
            }
            let fy = (y0 + ly as u32) as f32;
            state.row_scalar(s, xs, fy, ly, (x0, x1), candidates, on_blend);
        }
    }
}

/// Image pixel index of tile pixel `l`.
#[inline(always)]
fn image_pixel(grid: &TileGrid, b: &PixelRect, l: usize) -> usize {
    let (lx, ly) = ((l as u32) % TILE, (l as u32) / TILE);
    (b.y0 + ly) as usize * grid.width as usize + (b.x0 + lx) as usize
}

/// Marks the tile's pixels that are in the image and that `wants(tile pixel, image pixel)`
/// accepts.
#[inline(always)]
fn set_wanted(
    grid: &TileGrid,
    tile: TileId,
    scratch: &mut TileScratch,
    wants: impl Fn(usize, usize) -> bool,
) {
    let b = tile_bounds(grid, tile);
    scratch.wanted = [false; TILE_PIXELS];
    for py in b.y0..b.y1 {
        for px in b.x0..b.x1 {
            let l = ((py - b.y0) * TILE + (px - b.x0)) as usize;
            scratch.wanted[l] = wants(l, py as usize * grid.width as usize + px as usize);
        }
    }
}

/// Runs `per_tile` on every tile in parallel with a thread's reused [`TileScratch`], returning
/// the results in tile order.
pub(crate) fn for_each_tile<R: Send>(
    grid: TileGrid,
    per_tile: impl Fn(TileId, &mut TileScratch) -> R + Sync,
) -> Vec<R> {
    (0..grid.tile_count())
        .into_par_iter()
        .map_init(TileScratch::new, |scratch, t| {
            let tile = TileId {
                x: t as u32 % grid.tiles_x,
                y: t as u32 / grid.tiles_x,
                index: t,
            };
            per_tile(tile, scratch)
        })
        .collect()
}

/// Blends one tile and hands its pixels' blends to `on_blend(image pixel, Gaussian, alpha, w)`
/// in splat-major order (see [`blend_tile_splats`]); returns the tile's bounds. For visitors
/// whose result depends only on each pixel's front-to-back sequence and each Gaussian's
/// row-major pixel sequence.
#[inline(always)]
pub(crate) fn blend_tile_unordered(
    prepared: &PreparedView,
    tile: TileId,
    scratch: &mut TileScratch,
    stop_below: f32,
    report_from: f32,
    wants: impl Fn(usize) -> bool,
    mut on_blend: impl FnMut(usize, u32, f32, f32),
) -> PixelRect {
    let grid = prepared.grid;
    set_wanted(&grid, tile, scratch, |_, p| wants(p));
    let b = tile_bounds(&grid, tile);
    blend_tile_splats(
        prepared,
        tile,
        scratch,
        stop_below,
        report_from,
        |l, g, a, w| on_blend(image_pixel(&grid, &b, l), g, a, w),
    );
    b
}

/// [`blend_tile_unordered`] with tile pixels named by their tile-local index `l` (row-major,
/// [`TILE`] per row) for both `wants(l)` (asked only for pixels in the image) and `on_blend`.
#[inline(always)]
pub(crate) fn blend_tile_local(
    prepared: &PreparedView,
    tile: TileId,
    scratch: &mut TileScratch,
    stop_below: f32,
    report_from: f32,
    wants: impl Fn(usize) -> bool,
    on_blend: impl FnMut(usize, u32, f32, f32),
) {
    set_wanted(&prepared.grid, tile, scratch, |l, _| wants(l));
    blend_tile_splats(prepared, tile, scratch, stop_below, report_from, on_blend);
}

/// Rasterizes the prepared view, making one visitor per tile with `make`; returns the visitors
/// in tile order for the caller to reduce. Each visitor is called pixel by pixel (row-major
/// within its tile), each pixel's blends front to back, then its `end_pixel`.
pub fn rasterize<V, F>(prepared: &PreparedView, make: F) -> Vec<V>
where
    V: TileVisitor,
    F: Fn(TileId) -> V + Sync,
{
    let grid = prepared.grid;
    for_each_tile(grid, |tile, scratch| {
        let mut visitor = make(tile);
        blend_tile(prepared, tile, scratch, &mut visitor);
        visitor
    })
}

fn blend_tile<V: TileVisitor>(
    prepared: &PreparedView,
    tile: TileId,
    scratch: &mut TileScratch,
    visitor: &mut V,
) {
    let grid = prepared.grid;
    let b = tile_bounds(&grid, tile);
    set_wanted(&grid, tile, scratch, |_, p| visitor.wants_pixel(p));
    let mut records = std::mem::take(&mut scratch.records);
    records.clear();
    blend_tile_splats(
        prepared,
        tile,
        scratch,
        0.0,
        f32::NEG_INFINITY,
        |l, g, a, w| records.push((l as u32, g, a, w)),
    );
    // Regroup the splat-major blends per pixel (a stable counting sort keeps each pixel's
    // front-to-back order), then replay them pixel by pixel as the visitor expects.
    let mut starts = [0u32; TILE_PIXELS + 1];
    for r in &records {
        starts[r.0 as usize + 1] += 1;
    }
    for l in 0..TILE_PIXELS {
        starts[l + 1] += starts[l];
    }
    let mut by_pixel = std::mem::take(&mut scratch.by_pixel);
    by_pixel.clear();
    by_pixel.resize(records.len(), (0, 0.0, 0.0));
    let mut cursor = starts;
    for &(l, g, a, w) in &records {
        let c = &mut cursor[l as usize];
        by_pixel[*c as usize] = (g, a, w);
        *c += 1;
    }
    for l in 0..TILE_PIXELS {
        if !scratch.wanted[l] {
            continue;
        }
        let pixel = image_pixel(&grid, &b, l);
        for &(g, a, w) in &by_pixel[starts[l] as usize..starts[l + 1] as usize] {
            visitor.blend(pixel, g, a, w);
        }
        visitor.end_pixel(pixel, scratch.transmittance[l]);
    }
    scratch.records = records;
    scratch.by_pixel = by_pixel;
}

/// Accumulated alpha (1 − T) per pixel of a prepared view.
pub fn alpha_image(prepared: &PreparedView) -> Vec<f32> {
    let grid = prepared.grid;
    let n = grid.width as usize * grid.height as usize;
    let mut out = vec![0.0f32; n];
    let tiles = for_each_tile(grid, |tile, scratch| {
        let b = blend_tile_unordered(
            prepared,
            tile,
            scratch,
            0.0,
            // T is all this needs: no blend is handed out.
            f32::INFINITY,
            |_| true,
            |_, _, _, _| {},
        );
        let alpha: Vec<f32> = scratch.transmittance.iter().map(|t| 1.0 - t).collect();
        (b, alpha)
    });
    scatter_tiles(&grid, &mut out, tiles);
    out
}

/// Writes per-tile pixel values (row-major in the tile) into the image.
fn scatter_tiles<T: Copy>(grid: &TileGrid, out: &mut [T], tiles: Vec<(PixelRect, Vec<T>)>) {
    for (b, values) in tiles {
        for py in b.y0..b.y1 {
            let row = ((py - b.y0) * TILE) as usize;
            let dst = py as usize * grid.width as usize;
            let w = (b.x1 - b.x0) as usize;
            out[dst + b.x0 as usize..dst + b.x0 as usize + w]
                .copy_from_slice(&values[row..row + w]);
        }
    }
}

/// RGB image from per-Gaussian colours (already evaluated for this view), over `background`.
pub fn rgb_image(
    prepared: &PreparedView,
    colours: &[[f32; 3]],
    background: [f32; 3],
) -> Vec<[f32; 3]> {
    let grid = prepared.grid;
    let n = grid.width as usize * grid.height as usize;
    let mut out = vec![background; n];
    let tiles = for_each_tile(grid, |tile, scratch| {
        // Per pixel, Σ w·colour front to back: the same sums in the same order as pixel-major.
        let mut acc = vec![[0.0f32; 3]; TILE_PIXELS];
        let b = tile_bounds(&grid, tile);
        set_wanted(&grid, tile, scratch, |_, _| true);
        blend_tile_splats(
            prepared,
            tile,
            scratch,
            0.0,
            f32::NEG_INFINITY,
            |l, g, _, w| {
                if let Some(c) = colours.get(g as usize) {
                    for (a, v) in acc[l].iter_mut().zip(c) {
                        *a += w * v;
                    }
                }
            },
        );
        for (c, t) in acc.iter_mut().zip(&scratch.transmittance) {
            for (v, bg) in c.iter_mut().zip(background) {
                *v += t * bg;
            }
        }
        (b, acc)
    });
    scatter_tiles(&grid, &mut out, tiles);
    out
}

#[cfg(test)]
mod tests {
    //! The splat-major blending against the pixel-major loop it replaced, bit for bit.
    use super::*;
    use crate::render::contrib::{compact_tile, contributions, ViewContributions};
    use crate::render::project::Kernel;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Random Gaussians in front of `camera`, many of them elongated, large or faint.
    fn scene(rng: &mut ChaCha8Rng, n: usize) -> Gaussians {
        let mut g = Gaussians::default();
        for _ in 0..n {
            g.positions.push([
                rng.random_range(-2.5..2.5),
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.0..6.0),
            ]);
            let base: f32 = rng.random_range(-5.0..-0.5);
            let stretch: f32 = if rng.random_bool(0.4) {
                rng.random_range(0.0..5.0)
            } else {
                0.0
            };
            g.scales.push(
                [
                    base + stretch,
                    base + rng.random_range(-0.5..0.5),
                    base - stretch,
                ]
                .map(f32::exp),
            );
            let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let n = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-6);
            g.rotations.push(q.map(|v| v / n));
            let logit: f32 = rng.random_range(-7.0..7.0);
            g.opacities.push(1.0 / (1.0 + (-logit).exp()));
        }
        g
    }

    fn camera(rng: &mut ChaCha8Rng, w: u32, h: u32) -> Camera {
        let eye = [
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.3..0.3),
            rng.random_range(-1.5..-0.5),
        ];
        let target = [
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            3.0,
        ];
        Camera::look_at("r", eye, target, w, h, w as f64 * 0.8)
    }

    /// Per pixel: its index, its blends (Gaussian, α, w) in order, and its final transmittance.
    type PixelTrace = Vec<(usize, Vec<(u32, f32, f32)>, f32)>;

    /// The pixel-major loop of the previous rasterizer: every pixel walks its tile's whole list.
    fn reference(prepared: &PreparedView) -> PixelTrace {
        let grid = prepared.grid;
        let mut out = Vec::new();
        for t in 0..grid.tile_count() {
            let (tx, ty) = (t as u32 % grid.tiles_x, t as u32 / grid.tiles_x);
            let list = &prepared.tile_entries
                [prepared.tile_offsets[t] as usize..prepared.tile_offsets[t + 1] as usize];
            let local: Vec<Kernel> = list.iter().map(|&k| prepared.kernels[k as usize]).collect();
            for py in ty * TILE..((ty + 1) * TILE).min(grid.height) {
                for px in tx * TILE..((tx + 1) * TILE).min(grid.width) {
                    let pixel = py as usize * grid.width as usize + px as usize;
                    let mut blends = Vec::new();
                    let mut transmittance = 1.0f32;
                    for s in &local {
                        let Some(alpha) = s.alpha_at(px as f32, py as f32) else {
                            continue;
                        };
                        let next = transmittance * (1.0 - alpha);
                        if next < T_MIN {
                            break;
                        }
                        blends.push((s.index, alpha, alpha * transmittance));
                        transmittance = next;
                    }
                    out.push((pixel, blends, transmittance));
                }
            }
        }
        out
    }

    fn visited(prepared: &PreparedView) -> PixelTrace {
        struct Collect {
            out: PixelTrace,
            current: Vec<(u32, f32, f32)>,
        }
        impl TileVisitor for Collect {
            fn blend(&mut self, _: usize, g: u32, a: f32, w: f32) {
                self.current.push((g, a, w));
            }
            fn end_pixel(&mut self, pixel: usize, t: f32) {
                let blends = std::mem::take(&mut self.current);
                self.out.push((pixel, blends, t));
            }
        }
        rasterize(prepared, |_| Collect {
            out: Vec::new(),
            current: Vec::new(),
        })
        .into_iter()
        .flat_map(|c| c.out)
        .collect()
    }

    #[test]
    fn splat_major_blending_equals_the_pixel_major_loop_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for round in 0..6 {
            let (w, h) = [(77, 53), (160, 120), (33, 200)][round % 3];
            let g = scene(&mut rng, 4000);
            let cam = camera(&mut rng, w, h);
            let prepared = PreparedView::new(&g, &cam, None);
            assert!(
                prepared.kernels.len() > 500,
                "round {round}: a scene worth testing"
            );
            let want = reference(&prepared);
            let blends: usize = want.iter().map(|p| p.1.len()).sum();
            assert!(blends > 1000, "round {round}: {blends} blends");
            // The visitor API: the same calls in the same order, the same bits.
            let got = visited(&prepared);
            assert!(got == want, "round {round}: visitor sequence differs");
            // Alpha and colour images.
            let alpha = alpha_image(&prepared);
            let colours: Vec<[f32; 3]> = (0..g.len())
                .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
                .collect();
            let bg = [0.2, 0.5, 0.9];
            let rgb = rgb_image(&prepared, &colours, bg);
            for (pixel, list, t) in &want {
                assert_eq!(
                    alpha[*pixel].to_bits(),
                    (1.0 - t).to_bits(),
                    "alpha at {pixel}"
                );
                let mut c = [0.0f32; 3];
                for &(gi, _, wt) in list {
                    for (acc, v) in c.iter_mut().zip(&colours[gi as usize]) {
                        *acc += wt * v;
                    }
                }
                for (v, b) in c.iter_mut().zip(bg) {
                    *v += t * b;
                }
                assert_eq!(
                    rgb[*pixel].map(f32::to_bits),
                    c.map(f32::to_bits),
                    "rgb at {pixel}"
                );
            }
            // Fused injection, pixel-major as before: per tile, pixels row-major.
            let mask_ids: Vec<i32> = (0..(w * h) as usize)
                .map(|p| ((p % w as usize) / 13) as i32 - (p / w as usize).is_multiple_of(7) as i32)
                .collect();
            let tau = 0.01;
            let mut per_tile: Vec<Vec<(u64, f32)>> = vec![Vec::new(); prepared.grid.tile_count()];
            for (pixel, list, _) in &want {
                let (px, py) = (*pixel as u32 % w, *pixel as u32 / w);
                let t = ((py / TILE) * prepared.grid.tiles_x + px / TILE) as usize;
                let m = mask_ids[*pixel];
                if m < 0 {
                    continue;
                }
                for &(gi, _, wt) in list {
                    if wt >= tau {
                        per_tile[t].push(((m as u64) << 32 | gi as u64, wt));
                    }
                }
            }
            let pairs: Vec<(u64, f32)> = per_tile.into_iter().flat_map(compact_tile).collect();
            let want_c = ViewContributions::from_pairs(pairs);
            assert!(!want_c.masks.is_empty());
            assert!(
                contributions(&prepared, &mask_ids, tau) == want_c,
                "round {round}: contributions differ"
            );
        }
    }

    /// The splats behind a view's kernels, projected again (each must give its kernel).
    fn splats_of(prepared: &PreparedView, g: &Gaussians, cam: &Camera) -> Vec<Splat> {
        let view = ViewTransform::new(cam);
        prepared
            .kernels
            .iter()
            .map(|k| {
                let s = project(g, k.index as usize, &view).expect("a kept splat projects");
                assert_eq!(s.kernel, *k);
                s
            })
            .collect()
    }

    #[test]
    fn pixels_outside_the_reach_fail_the_exact_test() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (mut inside, mut skipped) = (0usize, 0usize);
        for _ in 0..4 {
            let g = scene(&mut rng, 3000);
            let cam = camera(&mut rng, 96, 80);
            let prepared = PreparedView::new(&g, &cam, None);
            for s in &splats_of(&prepared, &g, &cam) {
                let r = reach(s, &prepared.grid);
                for py in s.tile_min[1] * TILE..(s.tile_max[1] * TILE).min(cam.height) {
                    for px in s.tile_min[0] * TILE..(s.tile_max[0] * TILE).min(cam.width) {
                        let passes = s.kernel.alpha_at(px as f32, py as f32).is_some();
                        let within = (r.x0..r.x1).contains(&px) && (r.y0..r.y1).contains(&py);
                        assert!(
                            within || !passes,
                            "{s:?} passes at ({px}, {py}) outside {r:?}"
                        );
                        inside += within as usize;
                        skipped += !within as usize;
                    }
                }
            }
        }
        // The point of the reach: many of a splat's tile pixels are never evaluated (this scene
        // has many splats larger than its small image).
        assert!(
            skipped * 2 > inside,
            "skipped {skipped}, evaluated {inside}"
        );
    }

    #[test]
    fn each_tile_lists_the_splats_its_pixels_reach_in_depth_order() {
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        for (w, h) in [(96, 80), (70, 33), (17, 200)] {
            let g = scene(&mut rng, 4000);
            let cam = camera(&mut rng, w, h);
            let prepared = PreparedView::new(&g, &cam, None);
            let splats = splats_of(&prepared, &g, &cam);
            let grid = prepared.grid;
            let mut listed = 0;
            for ty in 0..grid.tiles_y {
                for tx in 0..grid.tiles_x {
                    let t = (ty * grid.tiles_x + tx) as usize;
                    let (x0, y0) = (tx * TILE, ty * TILE);
                    let want: Vec<(u32, [u8; 4])> = splats
                        .iter()
                        .enumerate()
                        .filter_map(|(k, s)| {
                            let r = reach(s, &grid);
                            let (cx0, cx1) = (r.x0.max(x0), r.x1.min(x0 + TILE));
                            let (cy0, cy1) = (r.y0.max(y0), r.y1.min(y0 + TILE));
                            (cx0 < cx1 && cy0 < cy1).then(|| {
                                let local = [cx0 - x0, cy0 - y0, cx1 - x0, cy1 - y0];
                                (k as u32, local.map(|v| v as u8))
                            })
                        })
                        .collect();
                    let range =
                        prepared.tile_offsets[t] as usize..prepared.tile_offsets[t + 1] as usize;
                    let got: Vec<(u32, [u8; 4])> = prepared.tile_entries[range.clone()]
                        .iter()
                        .copied()
                        .zip(prepared.entry_rects[range].iter().copied())
                        .collect();
                    assert_eq!(got, want, "tile ({tx}, {ty}) of {w}x{h}");
                    listed += got.len();
                }
            }
            assert_eq!(listed, prepared.pair_count());
            assert!(
                listed > splats.len(),
                "{listed} entries for {} splats",
                splats.len()
            );
        }
    }

    #[test]
    fn views_are_sorted_by_depth_then_index() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let mut g = scene(&mut rng, 5000);
        // Ties in depth: every seventh Gaussian on one plane of the camera.
        let cam = Camera::look_at("t", [0.0, -5.0, 0.0], [0.0, 5.0, 0.0], 64, 48, 50.0);
        for k in (0..g.len()).step_by(7) {
            g.positions[k][1] = 1.5;
        }
        let prepared = PreparedView::new(&g, &cam, None);
        let splats = splats_of(&prepared, &g, &cam);
        assert!(splats.len() > 500);
        let ties = splats
            .windows(2)
            .filter(|w| w[0].depth == w[1].depth)
            .count();
        assert!(ties > 50, "{ties} ties");
        for w in splats.windows(2) {
            let order = w[0]
                .depth
                .total_cmp(&w[1].depth)
                .then(w[0].index().cmp(&w[1].index()));
            assert_eq!(
                order,
                std::cmp::Ordering::Less,
                "{:?} then {:?}",
                w[0],
                w[1]
            );
        }
    }

    #[test]
    fn depth_sort_is_a_stable_sort_on_the_upper_half() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        for n in [0usize, 1, 2, 1000, 70_000] {
            let mut keys: Vec<u64> = (0..n)
                .map(|j| {
                    let depth: f32 = if rng.random_bool(0.2) {
                        2.0
                    } else {
                        rng.random_range(0.2..1e4)
                    };
                    (u64::from(depth.to_bits()) << 32) | j as u64
                })
                .collect();
            let mut want = keys.clone();
            want.sort_by_key(|k| k >> 32);
            depth_sort(&mut keys, &mut Vec::new());
            assert_eq!(keys, want, "n = {n}");
        }
    }
}
