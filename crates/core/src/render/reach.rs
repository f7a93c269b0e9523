//! A splat's reach: the pixels of its tiles where it can blend at all ([`reach`], in a
//! [`PixelRect`]), and the [`VisibleSplat`] that carries a projected splat with its reach from the
//! projection to the depth sort and the tile binning. Shared by the scalar projection of
//! `cpu/view.rs`, the four-lane one of `lanes.rs` and the chunked scene of `chunks.rs`, none of
//! which this depends on.

use super::project::{Kernel, Splat, TileGrid, TILE};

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
