//! The host side of every struct a shader reads: `#[repr(C)]` + `bytemuck` twins of the WGSL
//! structs, field for field and with the same names, so a test can check each host struct's
//! size and field offsets against naga's layout of the composed shader ([`host_layouts`]).

use bytemuck::{Pod, Zeroable};

/// `project.wgsl` `Camera` (uniform): the view transform and image geometry.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Camera {
    /// Rotation rows (world → camera), w unused.
    pub r0: [f32; 4],
    pub r1: [f32; 4],
    pub r2: [f32; 4],
    /// Translation, w unused.
    pub t: [f32; 4],
    pub fx: f32,
    pub fy: f32,
    /// Principal point in pixel-index coordinates (cx − 0.5).
    pub px: f32,
    pub py: f32,
    /// Frustum clamp of x/z and y/z.
    pub lim_x: f32,
    pub lim_y: f32,
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// Gaussians in the buffer.
    pub n: u32,
    /// 1 when only the Gaussians flagged in the subset bitmask are rendered.
    pub use_subset: u32,
}

/// `project.wgsl` `Gaussian` (storage): activated parameters of one Gaussian.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Gaussian {
    pub px: f32,
    pub py: f32,
    pub pz: f32,
    pub sx: f32,
    pub sy: f32,
    pub sz: f32,
    pub qw: f32,
    pub qx: f32,
    pub qy: f32,
    pub qz: f32,
    pub opacity: f32,
    pub _pad: f32,
}

/// `project.wgsl` / `raster.wgsl` `Kernel` (storage): what blending needs of a splat.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Kernel {
    /// Mean in pixel-index coordinates.
    pub mx: f32,
    pub my: f32,
    /// Conic (inverse 2D covariance) a, b, c.
    pub ca: f32,
    pub cb: f32,
    pub cc: f32,
    pub opacity: f32,
    /// Powers below this cannot reach alpha 1/255 (checked before `exp`).
    pub cutoff: f32,
    /// Index of the Gaussian.
    pub index: u32,
}

/// `raster.wgsl` `Params` (uniform): one blending dispatch over a tile range.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct RasterParams {
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    /// Tiles `[tile_begin, tile_end)` of this dispatch.
    pub tile_begin: u32,
    pub tile_end: u32,
    pub dispatch_x: u32,
    /// `MODE_ALPHA`, `MODE_COUNT` or `MODE_WRITE`.
    pub mode: u32,
    pub threshold: f32,
    /// Index of `entries[0]` in the view's full entry list.
    pub entry_base: u32,
    /// Index of `pairs[0]` in the view's full pair list (WRITE).
    pub pair_base: u32,
    /// First tile of the chunk the slots buffer covers.
    pub chunk_tile: u32,
    pub _pad: u32,
}

/// `scan.wgsl` `Scan` (uniform).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ScanParams {
    pub n: u32,
    pub blocks: u32,
    pub dispatch_x: u32,
    pub _pad: u32,
}

/// `radix.wgsl` `Sort` (uniform): one 8-bit pass.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct SortParams {
    pub n: u32,
    /// Bit position of this pass's digit.
    pub shift: u32,
    pub blocks: u32,
    pub dispatch_x: u32,
}

/// `bin.wgsl` `Bin` (uniform).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct BinParams {
    /// Visible splats (sorted positions) or pairs.
    pub n: u32,
    pub tiles_x: u32,
    pub tiles: u32,
    pub dispatch_x: u32,
}

/// `reduce.wgsl` `Reduce` (uniform).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ReduceParams {
    pub n: u32,
    pub dispatch_x: u32,
    pub _a: u32,
    pub _b: u32,
}

/// Bytes of one raw blend record written by `raster.wgsl` WRITE: (mask, Gaussian, w bits).
pub const PAIR_BYTES: u64 = 12;
/// Bytes of one [`Kernel`].
pub const KERNEL_BYTES: u64 = std::mem::size_of::<Kernel>() as u64;

/// A host struct's layout, to compare with the shader's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostLayout {
    /// The shader file declaring the struct.
    pub shader: &'static str,
    /// The struct's WGSL name.
    pub name: &'static str,
    pub size: usize,
    /// (field name, byte offset), in declaration order.
    pub fields: Vec<(&'static str, usize)>,
}

macro_rules! host_layout {
    ($shader:literal, $name:literal, $ty:ty, [$($field:ident),* $(,)?]) => {
        HostLayout {
            shader: $shader,
            name: $name,
            size: std::mem::size_of::<$ty>(),
            fields: vec![$((stringify!($field), std::mem::offset_of!($ty, $field))),*],
        }
    };
}

/// Every (shader, struct) the host writes, with the host's layout of it.
pub fn host_layouts() -> Vec<HostLayout> {
    vec![
        host_layout!(
            "project.wgsl",
            "Camera",
            Camera,
            [
                r0, r1, r2, t, fx, fy, px, py, lim_x, lim_y, width, height, tiles_x, tiles_y, n,
                use_subset
            ]
        ),
        host_layout!(
            "project.wgsl",
            "Gaussian",
            Gaussian,
            [px, py, pz, sx, sy, sz, qw, qx, qy, qz, opacity, _pad]
        ),
        host_layout!(
            "project.wgsl",
            "Kernel",
            Kernel,
            [mx, my, ca, cb, cc, opacity, cutoff, index]
        ),
        host_layout!(
            "raster.wgsl",
            "Kernel",
            Kernel,
            [mx, my, ca, cb, cc, opacity, cutoff, index]
        ),
        host_layout!(
            "raster.wgsl",
            "Params",
            RasterParams,
            [
                width, height, tiles_x, tile_begin, tile_end, dispatch_x, mode, threshold,
                entry_base, pair_base, chunk_tile, _pad
            ]
        ),
        host_layout!(
            "scan.wgsl",
            "Scan",
            ScanParams,
            [n, blocks, dispatch_x, _pad]
        ),
        host_layout!(
            "radix.wgsl",
            "Sort",
            SortParams,
            [n, shift, blocks, dispatch_x]
        ),
        host_layout!(
            "bin.wgsl",
            "Bin",
            BinParams,
            [n, tiles_x, tiles, dispatch_x]
        ),
        host_layout!(
            "reduce.wgsl",
            "Reduce",
            ReduceParams,
            [n, dispatch_x, _a, _b]
        ),
    ]
}
