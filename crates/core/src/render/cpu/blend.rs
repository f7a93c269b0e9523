//! Blending: each tile's splats front to back over its pixels, in parallel over tiles, handed
//! to a per-tile visitor ([`rasterize`]) or reduced on the way (the alpha and colour images here,
//! the per-mask contributions in `contrib.rs`).

use rayon::prelude::*;

use super::rows::{blend_entries_scalar, TileLive, TILE_PIXELS, W};
use super::view::PreparedView;
use crate::render::project::{TileGrid, TILE};
use crate::render::reach::PixelRect;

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

/// Front-to-back blending of one tile, splat by splat: each splat visits only the pixels of its
/// [`reach`](crate::render::reach::reach) in this tile, row by row, skipping pixels that are done. Per pixel this makes the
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
/// ([`crate::render::simd`]), the rows run eight pixels a vector, with the same results bit for bit.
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
    if let Some(rows) = crate::render::simd::Rows::detect() {
        rows.blend(
            &prepared.kernels,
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
        &prepared.kernels,
        entries,
        rects,
        &xs,
        b.y0,
        &mut state,
        &mut on_blend,
    );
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
