//! A view's blending inputs on the device — kernels, per-tile offsets and the tile-sorted entry
//! list — and their upload from a host-prepared view ([`PreparedView`]), in tile-range chunks
//! whose buffers fit one storage binding each.

use lightsplat_core::render::cpu::PreparedView;
use lightsplat_core::render::project::TileGrid;

use crate::constants::PIXELS_PER_TILE;
use crate::context::GpuContext;
use crate::layouts::{Kernel, KERNEL_BYTES};

/// A view's blending inputs on the device.
pub struct ViewBuffers {
    pub grid: TileGrid,
    /// Global tile offsets into the view's entry list (tiles + 1).
    pub offsets: wgpu::Buffer,
    /// Kernels of the whole view, indexed as the entries index them (absent when each chunk
    /// carries its own).
    pub kernels: Option<wgpu::Buffer>,
    pub chunks: Vec<ChunkBuffers>,
    /// A view prepared on the device: its pair total (on the device) and the capacity its pair
    /// buffers were made with. The total must be checked at the first read-back.
    pub pair_check: Option<PairCheck>,
}

/// The pair total of a device-prepared view and the capacity it had to fit.
pub struct PairCheck {
    pub count: wgpu::Buffer,
    pub capacity: u32,
}

/// Tiles `[begin, end)` of a view and the entries they blend.
pub struct ChunkBuffers {
    pub begin: usize,
    pub end: usize,
    /// Index of `entries[0]` in the view's entry list.
    pub entry_base: u32,
    pub kernels: Option<wgpu::Buffer>,
    pub entries: wgpu::Buffer,
    /// Number of entries in `entries`.
    pub entry_count: u32,
}

fn kernels_of(prepared: &PreparedView) -> Vec<Kernel> {
    prepared
        .kernels
        .iter()
        .map(|&k| Kernel {
            mx: k.mean[0],
            my: k.mean[1],
            ca: k.conic[0],
            cb: k.conic[1],
            cc: k.conic[2],
            opacity: k.opacity,
            cutoff: k.power_cutoff,
            index: k.index,
        })
        .collect()
}

/// Tile-range chunks whose entry slice fits one binding — and, when the view's kernels do not
/// fit one binding, whose own kernels (at most one per entry) do.
fn chunks(ctx: &GpuContext, prepared: &PreparedView, kernels_fit: bool) -> Vec<(usize, usize)> {
    let max_binding = ctx.max_binding();
    let per_entry = if kernels_fit { 4 } else { KERNEL_BYTES };
    let max_entries = (max_binding / per_entry) as usize;
    // Slots: one u32 per pixel of the chunk's tiles, plus the total.
    let max_tiles = (((max_binding / 4) as usize - 1) / PIXELS_PER_TILE as usize).max(1);
    let tiles = prepared.grid.tile_count();
    let off = &prepared.tile_offsets;
    let mut out = Vec::new();
    let mut begin = 0;
    while begin < tiles {
        let mut end = begin + 1;
        while end < tiles
            && end - begin < max_tiles
            && (off[end + 1] - off[begin]) as usize <= max_entries
        {
            end += 1;
        }
        out.push((begin, end));
        begin = end;
    }
    out
}

/// The kernel and entry buffers of chunk `[begin, end)`: the view's own when its kernels fit
/// one binding, else the chunk's kernels alone with its entries renumbered to them.
fn chunk_buffers(
    ctx: &GpuContext,
    prepared: &PreparedView,
    all: &[Kernel],
    shared: Option<&wgpu::Buffer>,
    begin: usize,
    end: usize,
) -> (Option<wgpu::Buffer>, wgpu::Buffer) {
    let (e0, e1) = (
        prepared.tile_offsets[begin] as usize,
        prepared.tile_offsets[end] as usize,
    );
    let slice = &prepared.tile_entries[e0..e1];
    if shared.is_some() {
        return (None, ctx.storage("entries", bytemuck::cast_slice(slice)));
    }
    let mut local_of = rustc_hash::FxHashMap::default();
    let mut kernels = Vec::new();
    let entries: Vec<u32> = slice
        .iter()
        .map(|&k| {
            *local_of.entry(k).or_insert_with(|| {
                kernels.push(all[k as usize]);
                kernels.len() as u32 - 1
            })
        })
        .collect();
    (
        Some(ctx.storage("chunk kernels", bytemuck::cast_slice(&kernels))),
        ctx.storage("entries", bytemuck::cast_slice(&entries)),
    )
}

/// Uploads a host-prepared view, in tile-range chunks that fit the bindings.
pub fn upload(ctx: &GpuContext, prepared: &PreparedView) -> ViewBuffers {
    let all = kernels_of(prepared);
    let fit = prepared.kernels.len() as u64 * KERNEL_BYTES <= ctx.max_binding();
    let shared = fit.then(|| ctx.storage("kernels", bytemuck::cast_slice(&all)));
    let offsets = ctx.storage("tile offsets", bytemuck::cast_slice(&prepared.tile_offsets));
    let chunks = chunks(ctx, prepared, fit)
        .into_iter()
        .map(|(begin, end)| {
            let (kernels, entries) =
                chunk_buffers(ctx, prepared, &all, shared.as_ref(), begin, end);
            ChunkBuffers {
                begin,
                end,
                entry_base: prepared.tile_offsets[begin],
                kernels,
                entries,
                entry_count: prepared.tile_offsets[end] - prepared.tile_offsets[begin],
            }
        })
        .collect();
    ViewBuffers {
        grid: prepared.grid,
        offsets,
        kernels: shared,
        chunks,
        pair_check: None,
    }
}
