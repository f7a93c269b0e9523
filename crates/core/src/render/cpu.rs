//! The CPU tile rasterizer: projection, depth ordering, tile binning and per-tile front-to-back
//! blending, parallel over tiles with rayon. Each blended (pixel, Gaussian, w = α·T) is handed to
//! a per-tile visitor, so no per-pixel list is ever stored for a whole image.

use rayon::prelude::*;

use super::project::{project, Kernel, Splat, TileGrid, ViewTransform, TILE, T_MIN};
use crate::scene::{Camera, Gaussians};

/// A view ready to rasterize: the visible splats sorted front to back and their tile lists.
pub struct PreparedView {
    pub grid: TileGrid,
    /// Visible splats, sorted by (depth, Gaussian index).
    pub splats: Vec<Splat>,
    /// `tile_offsets[t]..tile_offsets[t+1]` indexes `tile_entries` for tile t.
    pub tile_offsets: Vec<u32>,
    /// Indices into `splats`, each tile's run in front-to-back order.
    pub tile_entries: Vec<u32>,
}

impl PreparedView {
    /// Projects every Gaussian (or those `keep` accepts) and bins them into tiles.
    pub fn new(
        gaussians: &Gaussians,
        camera: &Camera,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
    ) -> Self {
        let view = ViewTransform::new(camera);
        let mut splats: Vec<Splat> = (0..gaussians.len())
            .into_par_iter()
            .filter(|&i| keep.is_none_or(|k| k(i)))
            .filter_map(|i| project(gaussians, i, &view).filter(|s| s.tile_count() > 0))
            .collect();
        // Ties in depth keep index order, as INRIA's stable radix sort does.
        splats.par_sort_unstable_by(|a, b| {
            a.depth.total_cmp(&b.depth).then(a.index().cmp(&b.index()))
        });

        let grid = view.grid;
        let mut counts = vec![0u32; grid.tile_count() + 1];
        for s in &splats {
            for ty in s.tile_min[1]..s.tile_max[1] {
                for tx in s.tile_min[0]..s.tile_max[0] {
                    counts[(ty * grid.tiles_x + tx) as usize + 1] += 1;
                }
            }
        }
        for t in 1..counts.len() {
            counts[t] += counts[t - 1];
        }
        let tile_offsets = counts;
        let total = tile_offsets.last().copied().unwrap_or(0) as usize;
        let mut cursor = tile_offsets.clone();
        let mut tile_entries = vec![0u32; total];
        for (k, s) in splats.iter().enumerate() {
            for ty in s.tile_min[1]..s.tile_max[1] {
                for tx in s.tile_min[0]..s.tile_max[0] {
                    let t = (ty * grid.tiles_x + tx) as usize;
                    tile_entries[cursor[t] as usize] = k as u32;
                    cursor[t] += 1;
                }
            }
        }
        PreparedView {
            grid,
            splats,
            tile_offsets,
            tile_entries,
        }
    }

    /// Number of (tile, splat) pairs: the work the blending stage does at most.
    pub fn pair_count(&self) -> usize {
        self.tile_entries.len()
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

/// Rasterizes the prepared view, making one visitor per tile with `make`; returns the visitors
/// in tile order for the caller to reduce.
pub fn rasterize<V, F>(prepared: &PreparedView, make: F) -> Vec<V>
where
    V: TileVisitor,
    F: Fn(TileId) -> V + Sync,
{
    let grid = prepared.grid;
    (0..grid.tile_count())
        .into_par_iter()
        .map(|t| {
            let tile = TileId {
                x: t as u32 % grid.tiles_x,
                y: t as u32 / grid.tiles_x,
                index: t,
            };
            let mut visitor = make(tile);
            blend_tile(prepared, tile, &mut visitor);
            visitor
        })
        .collect()
}

fn blend_tile<V: TileVisitor>(prepared: &PreparedView, tile: TileId, visitor: &mut V) {
    let grid = prepared.grid;
    let start = prepared.tile_offsets[tile.index] as usize;
    let end = prepared.tile_offsets[tile.index + 1] as usize;
    // Copy this tile's splats into a contiguous run: every pixel walks it.
    let local: Vec<Kernel> = prepared.tile_entries[start..end]
        .iter()
        .map(|&k| prepared.splats[k as usize].kernel)
        .collect();
    let x0 = tile.x * TILE;
    let y0 = tile.y * TILE;
    let x1 = (x0 + TILE).min(grid.width);
    let y1 = (y0 + TILE).min(grid.height);
    for py in y0..y1 {
        for px in x0..x1 {
            let pixel = py as usize * grid.width as usize + px as usize;
            if !visitor.wants_pixel(pixel) {
                continue;
            }
            let (fx, fy) = (px as f32, py as f32);
            let mut transmittance = 1.0f32;
            for s in &local {
                let Some(alpha) = s.alpha_at(fx, fy) else {
                    continue;
                };
                let next = transmittance * (1.0 - alpha);
                if next < T_MIN {
                    break;
                }
                visitor.blend(pixel, s.index, alpha, alpha * transmittance);
                transmittance = next;
            }
            visitor.end_pixel(pixel, transmittance);
        }
    }
}

/// Accumulated alpha (1 − T) per pixel of a prepared view.
pub fn alpha_image(prepared: &PreparedView) -> Vec<f32> {
    struct Alpha {
        pixels: Vec<(usize, f32)>,
    }
    impl TileVisitor for Alpha {
        fn blend(&mut self, _: usize, _: u32, _: f32, _: f32) {}
        fn end_pixel(&mut self, pixel: usize, t: f32) {
            self.pixels.push((pixel, 1.0 - t));
        }
    }
    let n = prepared.grid.width as usize * prepared.grid.height as usize;
    let mut out = vec![0.0f32; n];
    for tile in rasterize(prepared, |_| Alpha {
        pixels: Vec::with_capacity((TILE * TILE) as usize),
    }) {
        for (p, a) in tile.pixels {
            out[p] = a;
        }
    }
    out
}

/// RGB image from per-Gaussian colours (already evaluated for this view), over `background`.
pub fn rgb_image(
    prepared: &PreparedView,
    colours: &[[f32; 3]],
    background: [f32; 3],
) -> Vec<[f32; 3]> {
    struct Rgb<'a> {
        colours: &'a [[f32; 3]],
        current: [f32; 3],
        background: [f32; 3],
        pixels: Vec<(usize, [f32; 3])>,
    }
    impl TileVisitor for Rgb<'_> {
        fn blend(&mut self, _: usize, g: u32, _: f32, w: f32) {
            if let Some(c) = self.colours.get(g as usize) {
                for (acc, v) in self.current.iter_mut().zip(c) {
                    *acc += w * v;
                }
            }
        }
        fn end_pixel(&mut self, pixel: usize, t: f32) {
            let mut c = self.current;
            for (v, b) in c.iter_mut().zip(self.background) {
                *v += t * b;
            }
            self.pixels.push((pixel, c));
            self.current = [0.0; 3];
        }
    }
    let n = prepared.grid.width as usize * prepared.grid.height as usize;
    let mut out = vec![background; n];
    let tiles = rasterize(prepared, |_| Rgb {
        colours,
        current: [0.0; 3],
        background,
        pixels: Vec::with_capacity((TILE * TILE) as usize),
    });
    for tile in tiles {
        for (p, c) in tile.pixels {
            out[p] = c;
        }
    }
    out
}
