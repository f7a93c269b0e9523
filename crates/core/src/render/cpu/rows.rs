//! The scalar blending of one tile's rows: the reference the vector rows of
//! [`crate::render::simd`] equal bit for bit, and what they fall back on for the lanes they do
//! not cover. Below both, so that the blending stage can pick either.

use crate::render::project::{Kernel, TILE, T_MIN};

/// Pixels per tile.
pub(in crate::render) const TILE_PIXELS: usize = (TILE * TILE) as usize;

/// The blending state of one tile: which pixels still blend (a bit per pixel, a `u16` per
/// row), how many, and each pixel's T; shared by the scalar rows and the vector ones.
pub(in crate::render) struct TileLive<'a> {
    pub(in crate::render) live: [u16; W],
    pub(in crate::render) live_count: u32,
    pub(in crate::render) transmittance: &'a mut [f32; TILE_PIXELS],
    /// A pixel stops once its T falls below this (0: never).
    pub(in crate::render) stop_below: f32,
    /// Only blends with w ≥ this are handed to the caller (−∞: all of them).
    pub(in crate::render) report_from: f32,
}

/// Tile width in pixels, as an index.
pub(in crate::render) const W: usize = TILE as usize;

impl TileLive<'_> {
    /// Splat `s` over row `ly` of the tile (pixel centres `xs`, `fy`), at the pixels of
    /// `candidates` (live, in its reach) between `x0` and `x1`. Branch-free over the row's span
    /// in chunks of four pixels: the same f32 expression per pixel as `Kernel::alpha_at`, so the
    /// same bits.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(in crate::render) fn row_scalar(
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

/// The splats of `entries` (indices into `kernels`, with their tile-local reach `rects`) over a
/// tile whose pixel centres are `xs` across and start at `y0` down, one pixel at a time.
#[inline(always)]
pub(in crate::render) fn blend_entries_scalar(
    kernels: &[Kernel],
    entries: &[u32],
    rects: &[[u8; 4]],
    xs: &[f32; W],
    y0: u32,
    state: &mut TileLive,
    on_blend: &mut impl FnMut(usize, u32, f32, f32),
) {
    for (&k, rect) in entries.iter().zip(rects) {
        let s = &kernels[k as usize];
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
