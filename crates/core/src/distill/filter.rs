//! 3D-aware mask filtering (§3.3): a mask is kept when it reached at least τ_noise Gaussians,
//! i.e. it has enough geometric support in 3D. Masks that reached none never enter the table.

/// Whether a mask with `size` = |G_k| survives τ_noise.
#[inline]
pub fn keep_mask(size: u32, noise: u32) -> bool {
    size > 0 && size >= noise
}
