//! Preparing a view on the device (`project.wgsl`, `radix.wgsl`, `scan.wgsl`, `bin.wgsl`):
//! projection, a stable radix sort by depth, tile counts scanned in depth order, the
//! (tile, Gaussian) pairs, a stable radix sort by tile, and the per-tile ranges — the GPU
//! counterpart of [`PreparedView::new`](lightsplat_core::render::cpu::PreparedView::new).
//! Nothing is read back: the pair buffers have a capacity the backend chooses, the kernels after
//! the scan read the pair total on the device, and the blending stage checks the total against
//! the capacity at its first read-back ([`PairCheck`]). Views whose buffers would exceed one
//! binding give `None`, and the backend prepares them on the host in chunks instead.

use lightsplat_core::render::project::{TileGrid, ViewTransform};
use lightsplat_core::render::RenderError;
use lightsplat_core::scene::{Camera, Gaussians};

use crate::constants::WORKGROUP;
use crate::layouts::{self, BinParams, KERNEL_BYTES};
use crate::pipelines::Gpu;
use crate::primitives::{radix_sort, radix_sort_counted, scan};
use crate::view::{ChunkBuffers, PairCheck, ViewBuffers};

/// Bytes of one packed [`layouts::Gaussian`].
const GAUSSIAN_BYTES: u64 = std::mem::size_of::<layouts::Gaussian>() as u64;

fn camera_uniform(view: &ViewTransform, n: u32, subset: bool) -> layouts::Camera {
    let r = view.rotation;
    let grid = view.grid;
    layouts::Camera {
        r0: [r[0][0] as f32, r[0][1] as f32, r[0][2] as f32, 0.0],
        r1: [r[1][0] as f32, r[1][1] as f32, r[1][2] as f32, 0.0],
        r2: [r[2][0] as f32, r[2][1] as f32, r[2][2] as f32, 0.0],
        t: [
            view.translation[0] as f32,
            view.translation[1] as f32,
            view.translation[2] as f32,
            0.0,
        ],
        fx: view.fx as f32,
        fy: view.fy as f32,
        px: view.px as f32,
        py: view.py as f32,
        lim_x: view.lim_x as f32,
        lim_y: view.lim_y as f32,
        width: grid.width,
        height: grid.height,
        tiles_x: grid.tiles_x,
        tiles_y: grid.tiles_y,
        n,
        use_subset: subset as u32,
    }
}

/// The Gaussians as `project.wgsl` reads them.
fn packed(gaussians: &Gaussians) -> Vec<layouts::Gaussian> {
    (0..gaussians.len())
        .map(|i| {
            let [px, py, pz] = gaussians.positions[i];
            let [sx, sy, sz] = gaussians.scales[i];
            let [qw, qx, qy, qz] = gaussians.rotations[i];
            layouts::Gaussian {
                px,
                py,
                pz,
                sx,
                sy,
                sz,
                qw,
                qx,
                qy,
                qz,
                opacity: gaussians.opacities[i],
                _pad: 0.0,
            }
        })
        .collect()
}

/// One bit per Gaussian (bit i%32 of word i/32), or one zero word when there is no subset.
fn subset_bits(n: usize, subset: Option<&[bool]>) -> Vec<u32> {
    match subset {
        Some(s) => {
            let mut b = vec![0u32; n.div_ceil(32)];
            for (i, &keep) in s.iter().enumerate() {
                if keep {
                    b[i / 32] |= 1 << (i % 32);
                }
            }
            b
        }
        None => vec![0],
    }
}

/// Whether `n` Gaussians can be prepared on the device (they fit one binding).
pub fn fits_device(gpu: Gpu, n: usize) -> bool {
    n > 0 && n < u32::MAX as usize / 2 && n as u64 * GAUSSIAN_BYTES <= gpu.ctx.max_binding()
}

/// The Gaussians as `project.wgsl` reads them, on the device: uploaded once per scene.
pub fn upload_gaussians(gpu: Gpu, gaussians: &Gaussians) -> wgpu::Buffer {
    gpu.ctx
        .storage("gaussians", bytemuck::cast_slice(&packed(gaussians)))
}

/// Prepares the view on the device, or `None` when it does not fit (then the host does).
pub fn device_view(
    gpu: Gpu,
    gaussians: &Gaussians,
    camera: &Camera,
    subset: Option<&[bool]>,
    pair_capacity: u32,
) -> Result<Option<ViewBuffers>, RenderError> {
    if !fits_device(gpu, gaussians.len()) {
        return Ok(None);
    }
    let g_buf = upload_gaussians(gpu, gaussians);
    device_view_of(gpu, &g_buf, gaussians.len(), camera, subset, pair_capacity)
}

/// [`device_view`] of the `n` Gaussians already on the device in `g_buf`
/// ([`upload_gaussians`]).
pub fn device_view_of(
    gpu: Gpu,
    g_buf: &wgpu::Buffer,
    n: usize,
    camera: &Camera,
    subset: Option<&[bool]>,
    pair_capacity: u32,
) -> Result<Option<ViewBuffers>, RenderError> {
    let (ctx, p) = (gpu.ctx, gpu.pipes);
    let limit = ctx.max_binding();
    if n == 0 || n >= u32::MAX as usize / 2 || n as u64 * GAUSSIAN_BYTES > limit {
        return Ok(None);
    }
    let n32 = n as u32;
    let view = ViewTransform::new(camera);
    let grid: TileGrid = view.grid;
    let tiles = grid.tile_count() as u32;
    let cam_u = ctx.uniform(&camera_uniform(&view, n32, subset.is_some()));
    let subset_buf = ctx.storage("subset", bytemuck::cast_slice(&subset_bits(n, subset)));
    let kernels = ctx.zeroed("kernels", n as u64 * KERNEL_BYTES);
    let (d0, d1) = (
        ctx.zeroed("depth keys", n as u64 * 4),
        ctx.zeroed("depth keys 2", n as u64 * 4),
    );
    let (o0, o1) = (
        ctx.zeroed("order", n as u64 * 4),
        ctx.zeroed("order 2", n as u64 * 4),
    );
    let (depth, order) = ([&d0, &d1], [&o0, &o1]);
    let rects = ctx.zeroed("rects", n as u64 * 8);
    let counts = ctx.zeroed("tile counts", n as u64 * 4);
    let (gx, gy) = ctx.grid_2d(n32.div_ceil(WORKGROUP));
    ctx.run(
        &p.project,
        None,
        &[
            (0, &cam_u),
            (1, g_buf),
            (2, &subset_buf),
            (3, &kernels),
            (4, depth[0]),
            (5, &rects),
            (6, &counts),
            (7, order[0]),
        ],
        (gx, gy),
    );
    // Front to back; equal depths keep index order (the sort is stable).
    let (_, sorted) = radix_sort(gpu, depth, order, n32, 32);
    // Tile counts in depth order (+ one zero), scanned: each splat's first pair.
    let offsets = ctx.zeroed("pair offsets", (n as u64 + 1) * 4);
    let bin_u = ctx.uniform(&BinParams {
        n: n32,
        tiles_x: grid.tiles_x,
        tiles,
        dispatch_x: gx,
    });
    ctx.run(
        &p.gather_counts,
        None,
        &[(0, &bin_u), (1, sorted), (2, &counts), (4, &offsets)],
        (gx, gy),
    );
    scan(gpu, &offsets, n32 + 1);
    // The pair total stays on the device (no read-back): the kernels after this one read it
    // from `pair_count`, the buffers are sized by `pair_capacity`, and the blending stage's
    // first read-back brings the total along to check it fitted.
    let capacity = pair_capacity.max(1);
    if capacity as u64 * 4 > limit || tiles as u64 * 256 * 4 > limit {
        return Ok(None);
    }
    let pair_count = ctx.zeroed("pair count", 4);
    ctx.copy_u32(&offsets, n as u64, &pair_count);
    let (t0, t1) = (
        ctx.zeroed("pair tiles", capacity as u64 * 4),
        ctx.zeroed("pair tiles 2", capacity as u64 * 4),
    );
    let (g0, g1) = (
        ctx.zeroed("pair gaussians", capacity as u64 * 4),
        ctx.zeroed("pair gaussians 2", capacity as u64 * 4),
    );
    let (pair_tiles, pair_gauss) = ([&t0, &t1], [&g0, &g1]);
    ctx.run(
        &p.emit_pairs,
        None,
        &[
            (0, &bin_u),
            (1, sorted),
            (2, &counts),
            (3, &rects),
            (4, &offsets),
            (5, pair_tiles[0]),
            (6, pair_gauss[0]),
        ],
        (gx, gy),
    );
    let tile_bits = 32 - tiles.leading_zeros();
    let (sorted_tiles, entries) = radix_sort_counted(
        gpu,
        pair_tiles,
        pair_gauss,
        capacity,
        &pair_count,
        tile_bits,
    );
    let tile_offsets = ctx.zeroed("tile offsets", (tiles as u64 + 1) * 4);
    // One invocation per pair and one past the end (it closes the last tiles' ranges).
    let (rx, ry) = ctx.grid_2d((capacity + 1).div_ceil(WORKGROUP));
    let ranges_u = ctx.uniform(&BinParams {
        n: capacity,
        tiles_x: grid.tiles_x,
        tiles,
        dispatch_x: rx,
    });
    ctx.run(
        &p.tile_ranges,
        None,
        &[
            (0, &ranges_u),
            (5, sorted_tiles),
            (7, &tile_offsets),
            (8, &pair_count),
        ],
        (rx, ry),
    );
    // Keep only what blending needs; the entries buffer is whichever side the sort ended on.
    let entries = entries.clone();
    Ok(Some(ViewBuffers {
        grid,
        offsets: tile_offsets,
        kernels: Some(kernels),
        chunks: vec![ChunkBuffers {
            begin: 0,
            end: tiles as usize,
            entry_base: 0,
            kernels: None,
            entries,
            // At most: the entries past the total are never reached through the offsets.
            entry_count: capacity,
        }],
        pair_check: Some(PairCheck {
            count: pair_count,
            capacity,
        }),
    }))
}
