//! Per-tile blending on the device (`raster.wgsl`): the accumulated alpha of a view (ALPHA),
//! and the fused injection — COUNT the (mask, Gaussian) records with w ≥ τ per pixel, scan the
//! counts on the device, WRITE the records at their offsets, then reduce them on the device (or,
//! where the "GPU" is the CPU itself, read them back and compact each tile on the host).
//! A device-prepared, device-reduced view does all of it in one submission with one read-back
//! (`contributions_counted`); the other paths read back the totals that size their buffers.

use lightsplat_core::render::contrib::{compact_tile, ViewContributions};
use lightsplat_core::render::RenderError;

use crate::constants::{MODE_ALPHA, MODE_COUNT, MODE_WRITE, PIXELS_PER_TILE};
use crate::layouts::{RasterParams, PAIR_BYTES};
use crate::pipelines::Gpu;
use crate::primitives::scan;
use crate::reduce::{compact_pairs, record_reduction, reduce_pairs};
use crate::view::{ChunkBuffers, ViewBuffers};

/// Where the injection's records are reduced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reduction {
    /// On the device; only the compact list is read back.
    Device,
    /// Raw records read back and compacted per tile on the host.
    Host,
}

/// What a blending stage gives: its result, or, for a device-prepared view whose pairs did not
/// fit the capacity they were given, the pair total to make room for (the view is then rendered
/// again; nothing of the first try is used).
pub enum Blended<T> {
    Done(T),
    NeedsPairs(u32),
    /// The fused injection's records outgrew their capacity: the total to make room for.
    NeedsRecords(u32),
    /// Its reduced (mask, Gaussian) list outgrew its capacity: the count to make room for.
    NeedsCompact(u32),
}

fn u32_of(bytes: Option<&Vec<u8>>) -> Option<u32> {
    let b: [u8; 4] = bytes?.get(..4)?.try_into().ok()?;
    Some(u32::from_le_bytes(b))
}

/// The view's pair total, read back with the stage's first read-back, when it is past the
/// capacity its buffers had.
fn overflow(view: &ViewBuffers, count: Option<&Vec<u8>>) -> Option<u32> {
    let check = view.pair_check.as_ref()?;
    let bytes: [u8; 4] = count?.get(..4)?.try_into().ok()?;
    let total = u32::from_le_bytes(bytes);
    (total > check.capacity).then_some(total)
}

/// The read-back range of the view's pair total, if it has one.
fn pair_count_range(view: &ViewBuffers) -> Option<(&wgpu::Buffer, u64, u64)> {
    view.pair_check.as_ref().map(|c| (&c.count, 0, 4))
}

/// The buffers of one blending dispatch.
struct Bindings<'a> {
    kernels: &'a wgpu::Buffer,
    offsets: &'a wgpu::Buffer,
    entries: &'a wgpu::Buffer,
    masks: &'a wgpu::Buffer,
    alpha: &'a wgpu::Buffer,
    slots: &'a wgpu::Buffer,
    pairs: &'a wgpu::Buffer,
}

fn dispatch(gpu: Gpu, params: RasterParams, b: &Bindings) {
    let tiles = params.tile_end - params.tile_begin;
    if tiles == 0 {
        return;
    }
    let ctx = gpu.ctx;
    let uniform = ctx.uniform(&params);
    ctx.run(
        &gpu.pipes.raster,
        Some(&gpu.pipes.raster_layout),
        &[
            (0, &uniform),
            (1, b.kernels),
            (2, b.offsets),
            (3, b.entries),
            (4, b.masks),
            (5, b.alpha),
            (6, b.slots),
            (7, b.pairs),
        ],
        (params.dispatch_x, tiles.div_ceil(params.dispatch_x)),
    );
}

/// The parameters of a dispatch over chunk `c` in `mode`.
fn chunk_params(
    gpu: Gpu,
    view: &ViewBuffers,
    c: &ChunkBuffers,
    mode: u32,
    threshold: f32,
) -> RasterParams {
    let grid = view.grid;
    RasterParams {
        width: grid.width,
        height: grid.height,
        tiles_x: grid.tiles_x,
        tile_begin: c.begin as u32,
        tile_end: c.end as u32,
        dispatch_x: gpu.ctx.dispatch_x(c.end - c.begin),
        mode,
        threshold,
        entry_base: c.entry_base,
        pair_base: 0,
        chunk_tile: c.begin as u32,
        _pad: 0,
    }
}

fn kernels_of<'a>(
    view: &'a ViewBuffers,
    c: &'a ChunkBuffers,
) -> Result<&'a wgpu::Buffer, RenderError> {
    c.kernels
        .as_ref()
        .or(view.kernels.as_ref())
        .ok_or_else(|| RenderError::Device("no kernel buffer".into()))
}

/// 1 − T per pixel, row-major.
pub fn alpha(gpu: Gpu, view: &ViewBuffers) -> Result<Blended<Vec<f32>>, RenderError> {
    let ctx = gpu.ctx;
    let grid = view.grid;
    let pixels = grid.width as usize * grid.height as usize;
    if pixels as u64 * 4 > ctx.max_binding() {
        return Err(RenderError::Device(format!(
            "a {}x{} image does not fit one storage binding",
            grid.width, grid.height
        )));
    }
    let alpha = ctx.zeroed("alpha", pixels as u64 * 4);
    // Unused bindings: one buffer each (a read-write binding may not alias another).
    let (no_masks, no_slots, no_pairs) = (
        ctx.zeroed("no masks", 16),
        ctx.zeroed("no slots", 16),
        ctx.zeroed("no pairs", 16),
    );
    for c in &view.chunks {
        let params = chunk_params(gpu, view, c, MODE_ALPHA, 0.0);
        dispatch(
            gpu,
            params,
            &Bindings {
                kernels: kernels_of(view, c)?,
                offsets: &view.offsets,
                entries: &c.entries,
                masks: &no_masks,
                alpha: &alpha,
                slots: &no_slots,
                pairs: &no_pairs,
            },
        );
    }
    let mut ranges = vec![(&alpha, 0, pixels as u64 * 4)];
    ranges.extend(pair_count_range(view));
    let reads = ctx.read_back_many(&ranges)?;
    if let Some(total) = overflow(view, reads.get(1)) {
        return Ok(Blended::NeedsPairs(total));
    }
    Ok(Blended::Done(bytemuck::pod_collect_to_vec::<u8, f32>(
        &reads[0],
    )))
}

/// The fused injection of one view: per mask of `mask_ids` (local index per pixel, −1
/// background), the Gaussians blended there with w ≥ `threshold` and their summed weights.
pub fn contributions(
    gpu: Gpu,
    view: &ViewBuffers,
    mask_ids: &[i32],
    threshold: f32,
    reduction: Reduction,
    record_capacity: u32,
    compact_capacity: u32,
) -> Result<Blended<ViewContributions>, RenderError> {
    let ctx = gpu.ctx;
    let max_binding = ctx.max_binding();
    if mask_ids.len() as u64 * 4 > max_binding {
        return Err(RenderError::Device(
            "the mask map does not fit one storage binding".into(),
        ));
    }
    let max_mask = mask_ids.iter().copied().max().unwrap_or(-1).max(0) as u32;
    let mask_bits = 32 - max_mask.leading_zeros();
    let masks = ctx.storage("mask ids", bytemuck::cast_slice(mask_ids));
    let (no_alpha, no_pairs) = (ctx.zeroed("no alpha", 16), ctx.zeroed("no pairs", 16));
    let per_tile = PIXELS_PER_TILE as usize;
    let per_pixel = if threshold > 0.0 {
        (1.0 / threshold) as u64 + 1
    } else {
        u64::MAX
    };
    // A view prepared and reduced on the device, whose records fit one binding at the
    // capacity given: everything in one submission (see `contributions_counted`).
    if let ([c], Some(check), Reduction::Device) =
        (view.chunks.as_slice(), view.pair_check.as_ref(), reduction)
    {
        let capacity = record_capacity.max(1);
        if capacity as u64 * PAIR_BYTES <= max_binding {
            let n_slots = (c.end - c.begin) * per_tile;
            return contributions_counted(
                gpu,
                view,
                c,
                check,
                Counted {
                    masks: &masks,
                    no_alpha: &no_alpha,
                    n_slots,
                    per_pixel,
                    threshold,
                    mask_bits,
                    capacity,
                    compact_capacity: compact_capacity.clamp(1, capacity),
                },
            );
        }
    }
    let mut per_tile_pairs: Vec<Vec<(u64, f32)>> = Vec::new();
    for c in &view.chunks {
        let (begin, end) = (c.begin, c.end);
        let kernels = kernels_of(view, c)?;
        let n_slots = (end - begin) * per_tile;
        // The u32 scan must not wrap: a pixel records at most 1/τ + 1 weights w ≥ τ (they sum
        // to at most 1), and never more than the chunk's splats.
        let may_wrap = |entries: u64| {
            (n_slots as u64).saturating_mul(per_pixel.min(entries + 1)) >= u32::MAX as u64
        };
        let too_many = || {
            RenderError::Device(format!(
                "this view could record more than 2^32 contributions at τ = {threshold}; use the CPU backend"
            ))
        };
        // A device-prepared view's entry count is known at the first read-back only (below).
        if view.pair_check.is_none() && may_wrap(c.entry_count as u64) {
            return Err(too_many());
        }
        // One slot per pixel of the chunk, plus one that the scan turns into the total.
        let slots = ctx.zeroed("slots", (n_slots as u64 + 1) * 4);
        let count = chunk_params(gpu, view, c, MODE_COUNT, threshold);
        let counting = Bindings {
            kernels,
            offsets: &view.offsets,
            entries: &c.entries,
            masks: &masks,
            alpha: &no_alpha,
            slots: &slots,
            pairs: &no_pairs,
        };
        dispatch(gpu, count, &counting);
        // Exclusive scan on the device → each slot's pair offset; only the total comes back
        // unless the host needs the per-tile split (host reduction, or more pairs than one
        // binding holds).
        scan(gpu, &slots, n_slots as u32 + 1);
        // The first read-back brings the view's pair total along (device-prepared views).
        let mut ranges = vec![(&slots, n_slots as u64 * 4, 4)];
        ranges.extend(pair_count_range(view));
        let reads = ctx.read_back_many(&ranges)?;
        if let Some(total) = overflow(view, reads.get(1)) {
            return Ok(Blended::NeedsPairs(total));
        }
        // The check above, now that the device-prepared view's entry count is known (a scan
        // that could have wrapped is not used).
        if let Some(entries) = reads
            .get(1)
            .and_then(|b| <[u8; 4]>::try_from(b.get(..4)?).ok())
            .map(u32::from_le_bytes)
        {
            if may_wrap(entries as u64) {
                return Err(too_many());
            }
        }
        let total = reads[0]
            .get(..4)
            .and_then(|b| <[u8; 4]>::try_from(b).ok())
            .map(u32::from_le_bytes)
            .ok_or_else(|| RenderError::Device("reading back the record total".into()))?
            as u64;
        let max_pairs = max_binding / PAIR_BYTES;
        let scanned: Vec<u32> = if reduction == Reduction::Host || total > max_pairs {
            bytemuck::pod_collect_to_vec(&ctx.read_back(&slots, n_slots as u64 * 4)?)
        } else {
            Vec::new()
        };
        let tile_start = |t: usize| -> u64 {
            if t >= end {
                total
            } else {
                scanned
                    .get((t - begin) * per_tile)
                    .map(|&v| v as u64)
                    .unwrap_or(0)
            }
        };
        let tile_pairs = |t: usize| -> u64 { tile_start(t + 1) - tile_start(t) };
        let mut sub = begin;
        while sub < end {
            let (mut sub_end, mut n_pairs) = (sub, 0u64);
            if scanned.is_empty() {
                // Everything fits: one WRITE over the chunk.
                sub_end = end;
                n_pairs = total;
            } else {
                while sub_end < end
                    && (sub_end == sub || n_pairs + tile_pairs(sub_end) <= max_pairs)
                {
                    n_pairs += tile_pairs(sub_end);
                    sub_end += 1;
                }
            }
            if n_pairs > max_pairs {
                return Err(RenderError::Device(format!(
                    "one tile produces {n_pairs} pairs, more than a storage binding holds"
                )));
            }
            if n_pairs == 0 {
                sub = sub_end;
                continue;
            }
            let pairs = ctx.zeroed("pairs", n_pairs * PAIR_BYTES);
            let write = RasterParams {
                mode: MODE_WRITE,
                tile_begin: sub as u32,
                tile_end: sub_end as u32,
                pair_base: tile_start(sub) as u32,
                dispatch_x: ctx.dispatch_x(sub_end - sub),
                ..count
            };
            dispatch(
                gpu,
                write,
                &Bindings {
                    pairs: &pairs,
                    ..counting
                },
            );
            match reduction {
                // Only the compact (mask, Gaussian, influence) list comes back. Sub-ranges that
                // share a key are merged by from_pairs below.
                Reduction::Device => {
                    per_tile_pairs.push(reduce_pairs(gpu, &pairs, n_pairs as u32, mask_bits)?)
                }
                // The raw records come back and each tile is compacted as the CPU visitor does.
                Reduction::Host => {
                    let raw: Vec<u32> =
                        bytemuck::pod_collect_to_vec(&ctx.read_back(&pairs, n_pairs * PAIR_BYTES)?);
                    let mut at = 0usize;
                    for t in sub..sub_end {
                        let n = tile_pairs(t) as usize;
                        let tile: Vec<(u64, f32)> = raw[at * 3..(at + n) * 3]
                            .chunks_exact(3)
                            .map(|p| (((p[0] as u64) << 32) | p[1] as u64, f32::from_bits(p[2])))
                            .collect();
                        per_tile_pairs.push(compact_tile(tile));
                        at += n;
                    }
                }
            }
            sub = sub_end;
        }
    }
    Ok(Blended::Done(ViewContributions::from_pairs(
        per_tile_pairs.concat(),
    )))
}

/// What [`contributions_counted`] needs besides the view.
struct Counted<'a> {
    masks: &'a wgpu::Buffer,
    no_alpha: &'a wgpu::Buffer,
    n_slots: usize,
    per_pixel: u64,
    threshold: f32,
    mask_bits: u32,
    capacity: u32,
    compact_capacity: u32,
}

/// The fused injection of a device-prepared view in one submission: COUNT, the scan, WRITE into
/// a record buffer of `capacity` (records past it dropped), the reduction on the device count,
/// and one read-back of the record total, the pair total, the compact count and the compact
/// list (all of its capacity: its length is only known on the device, so that capacity follows
/// the counts seen). A total past its capacity asks for the view again with room
/// ([`Blended::NeedsPairs`], [`Blended::NeedsRecords`], [`Blended::NeedsCompact`]).
fn contributions_counted(
    gpu: Gpu,
    view: &ViewBuffers,
    c: &ChunkBuffers,
    check: &crate::view::PairCheck,
    k: Counted,
) -> Result<Blended<ViewContributions>, RenderError> {
    let ctx = gpu.ctx;
    let kernels = kernels_of(view, c)?;
    let slots = ctx.zeroed("slots", (k.n_slots as u64 + 1) * 4);
    let count = chunk_params(gpu, view, c, MODE_COUNT, k.threshold);
    let records = ctx.zeroed("records", k.capacity as u64 * PAIR_BYTES);
    let counting = Bindings {
        kernels,
        offsets: &view.offsets,
        entries: &c.entries,
        masks: k.masks,
        alpha: k.no_alpha,
        slots: &slots,
        pairs: &records,
    };
    dispatch(gpu, count, &counting);
    scan(gpu, &slots, k.n_slots as u32 + 1);
    let record_count = ctx.zeroed("record count", 4);
    ctx.copy_u32(&slots, k.n_slots as u64, &record_count);
    let write = RasterParams {
        mode: MODE_WRITE,
        pair_base: 0,
        ..count
    };
    dispatch(gpu, write, &counting);
    let reduced = record_reduction(
        gpu,
        &records,
        k.capacity,
        &record_count,
        k.compact_capacity,
        k.mask_bits,
    );
    let reads = ctx.read_back_many(&[
        (&record_count, 0, 4),
        (&check.count, 0, 4),
        (&reduced.heads, k.capacity as u64 * 4, 4),
        (&reduced.compact, 0, k.compact_capacity as u64 * PAIR_BYTES),
    ])?;
    let value = |i: usize, what: &str| {
        u32_of(reads.get(i)).ok_or_else(|| RenderError::Device(format!("reading back {what}")))
    };
    let (record_total, pair_total) = (value(0, "the record total")?, value(1, "the pair total")?);
    if pair_total > check.capacity {
        return Ok(Blended::NeedsPairs(pair_total));
    }
    // A scan that could have wrapped is not used (see `contributions`).
    if (k.n_slots as u64).saturating_mul(k.per_pixel.min(pair_total as u64 + 1)) >= u32::MAX as u64
    {
        return Err(RenderError::Device(format!(
            "this view could record more than 2^32 contributions at τ = {}; use the CPU backend",
            k.threshold
        )));
    }
    if record_total > k.capacity {
        return Ok(Blended::NeedsRecords(record_total));
    }
    let compact = value(2, "the compact count")?;
    if compact > k.compact_capacity {
        return Ok(Blended::NeedsCompact(compact));
    }
    let compact = compact as usize;
    let bytes = reads
        .get(3)
        .and_then(|b| b.get(..compact * PAIR_BYTES as usize))
        .ok_or_else(|| RenderError::Device("reading back the compact list".into()))?;
    Ok(Blended::Done(ViewContributions::from_pairs(compact_pairs(
        bytes,
    ))))
}
