//! The CPU tile rasterizer: projection, depth ordering, tile binning and per-tile front-to-back
//! blending, parallel over tiles with rayon. Each blended (pixel, Gaussian, w = α·T) is handed to
//! a per-tile visitor, so no per-pixel list is ever stored for a whole image.
//!
//! One file per stage: `view.rs` prepares a view ([`PreparedView`]: the visible splats sorted
//! by depth and binned into tiles), `blend.rs` blends each tile's splats front to back
//! ([`rasterize`], [`alpha_image`], [`rgb_image`]) on the rows of `rows.rs`, eight pixels a
//! vector where [`crate::render::simd`] allows; a splat's [`reach`] is shared with the chunks and
//! the projection lanes. The items are named from here, as they were when this was one file.

mod blend;
mod rows;
mod view;

pub use blend::{alpha_image, rasterize, rgb_image, TileId, TileVisitor};
pub(crate) use blend::{blend_tile_local, for_each_tile, tile_bounds};
pub(super) use rows::{TileLive, TILE_PIXELS, W};
// The vector rows' tests compare against the scalar ones.
#[cfg(test)]
pub(super) use rows::blend_entries_scalar;
pub use view::{PreparedView, ViewScratch};

pub use super::reach::{reach, PixelRect, VisibleSplat};

#[cfg(test)]
mod tests;
