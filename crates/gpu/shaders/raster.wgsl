// Per-tile front-to-back blending of prepared splats, one workgroup per 16x16 tile and one
// invocation per pixel: the GPU half of src/render/cpu.rs::blend_tile, expression for
// expression (src/render/project.rs::Kernel::alpha_at). Three modes share the loop:
//   0 ALPHA  write 1 - T per pixel (mask images, plain render)
//   1 COUNT  count the (mask, Gaussian) pairs with w = alpha*T >= threshold per pixel
//   2 WRITE  write those pairs at the per-pixel offsets the COUNT pass produced (scanned on the
//            host), in the CPU visitor's order: tile by tile, pixels row-major, front to back.
// Only core WGSL: no f16, no float atomics, no subgroups. Dispatch is 2D (x * y >= tiles) so
// scenes with more than 65 535 tiles work.

struct Params {
    width: u32,
    height: u32,
    tiles_x: u32,
    // Tiles [tile_begin, tile_end) of this dispatch; slots are indexed from chunk_tile.
    tile_begin: u32,
    tile_end: u32,
    dispatch_x: u32,
    mode: u32,
    threshold: f32,
    // Index of entries[0] in the view's full tile_entries list.
    entry_base: u32,
    // Index of pairs[0] in the view's full pair list (WRITE).
    pair_base: u32,
    // First tile of the chunk the slots buffer covers.
    chunk_tile: u32,
    _pad: u32,
}

// Kernel: mean (pixel-index coordinates), conic (a, b, c), opacity, power cut-off, index.
struct Kernel {
    mx: f32,
    my: f32,
    ca: f32,
    cb: f32,
    cc: f32,
    opacity: f32,
    cutoff: f32,
    index: u32,
}


@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> kernels: array<Kernel>;
// Global tile offsets into the view's entry list (tiles + 1 values).
@group(0) @binding(2) var<storage, read> tile_offsets: array<u32>;
// This chunk's slice of the entry list: indices into `kernels`.
@group(0) @binding(3) var<storage, read> entries: array<u32>;
// Local mask index per pixel, -1 background (COUNT/WRITE).
@group(0) @binding(4) var<storage, read> mask_ids: array<i32>;
// 1 - T per pixel (ALPHA).
@group(0) @binding(5) var<storage, read_write> alpha_out: array<f32>;
// Per (tile, pixel-in-tile) slot: COUNT writes counts; WRITE reads scanned global offsets.
@group(0) @binding(6) var<storage, read_write> slots: array<u32>;
// (mask, gaussian, bits of w) triples (WRITE).
@group(0) @binding(7) var<storage, read_write> pairs: array<u32>;

var<workgroup> batch: array<Kernel, PIXELS_PER_TILE>;
var<workgroup> done_count: atomic<u32>;
var<workgroup> done_total: u32;

@compute @workgroup_size(TILE, TILE, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid3: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let tile = params.tile_begin + wid.x + wid.y * params.dispatch_x;
    // Uniform across the workgroup: the whole group leaves together.
    if (tile >= params.tile_end) {
        return;
    }
    let tx = tile % params.tiles_x;
    let ty = tile / params.tiles_x;
    let px = tx * TILE + lid3.x;
    let py = ty * TILE + lid3.y;
    let inside = px < params.width && py < params.height;
    let pixel = py * params.width + px;
    let slot = (tile - params.chunk_tile) * PIXELS_PER_TILE + lid;

    var mask = -1;
    if (inside && params.mode != 0u) {
        mask = mask_ids[pixel];
    }
    // Pixels outside the image, and background pixels when injecting, blend nothing.
    var done = !inside || (params.mode != 0u && mask < 0);

    let start = tile_offsets[tile];
    let end = tile_offsets[tile + 1u];
    let n = end - start;
    let rounds = (n + PIXELS_PER_TILE - 1u) / PIXELS_PER_TILE;
    let fx = f32(px);
    let fy = f32(py);
    var t = 1.0;
    var count = 0u;
    var out_pos = 0u;
    if (params.mode == MODE_WRITE && !done) {
        out_pos = slots[slot] - params.pair_base;
    }

    for (var r = 0u; r < rounds; r = r + 1u) {
        // Stop once every pixel of the tile is done (INRIA's __syncthreads_count).
        if (lid == 0u) {
            atomicStore(&done_count, 0u);
        }
        workgroupBarrier();
        if (done) {
            atomicAdd(&done_count, 1u);
        }
        workgroupBarrier();
        if (lid == 0u) {
            done_total = atomicLoad(&done_count);
        }
        if (workgroupUniformLoad(&done_total) == PIXELS_PER_TILE) {
            break;
        }
        let e = start + r * PIXELS_PER_TILE + lid;
        if (e < end) {
            batch[lid] = kernels[entries[e - params.entry_base]];
        }
        workgroupBarrier();
        let batch_len = min(PIXELS_PER_TILE, n - r * PIXELS_PER_TILE);
        for (var j = 0u; j < batch_len; j = j + 1u) {
            if (done) {
                break;
            }
            let k = batch[j];
            let dx = k.mx - fx;
            let dy = k.my - fy;
            let power = -0.5 * (k.ca * dx * dx + k.cc * dy * dy) - k.cb * dx * dy;
            if (power > 0.0 || power < k.cutoff) {
                continue;
            }
            let alpha = min(ALPHA_MAX, k.opacity * exp(power));
            if (alpha < ALPHA_MIN) {
                continue;
            }
            let next = t * (1.0 - alpha);
            if (next < T_MIN) {
                done = true;
                break;
            }
            let w = alpha * t;
            if (w >= params.threshold) {
                if (params.mode == MODE_COUNT) {
                    count = count + 1u;
                } else if (params.mode == MODE_WRITE) {
                    // Records past the buffer's capacity are dropped: the host, reading the
                    // total back with the results, renders the view again with room for all.
                    let o = out_pos * 3u;
                    if (o + 2u < arrayLength(&pairs)) {
                        pairs[o] = u32(mask);
                        pairs[o + 1u] = k.index;
                        pairs[o + 2u] = bitcast<u32>(w);
                    }
                    out_pos = out_pos + 1u;
                }
            }
            t = next;
        }
        // The next round overwrites the batch.
        workgroupBarrier();
    }

    if (params.mode == MODE_ALPHA) {
        if (inside) {
            alpha_out[pixel] = 1.0 - t;
        }
    } else if (params.mode == MODE_COUNT) {
        slots[slot] = count;
    }
}
