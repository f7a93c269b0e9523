// Tile binning in depth order: the tile count of the splat at each sorted position, the
// (tile, Gaussian) pairs of each splat written at its scanned offset (a stable sort by tile then
// keeps each tile's run front to back), and the per-tile ranges of the sorted pair list.

// ---------------------------------------------------------------- binning
struct Bin {
    n: u32,          // visible splats (sorted positions) or pairs
    tiles_x: u32,
    tiles: u32,
    dispatch_x: u32,
}

@group(0) @binding(0) var<uniform> bin: Bin;
@group(0) @binding(1) var<storage, read> sorted_index: array<u32>;
@group(0) @binding(2) var<storage, read> counts_by_index: array<u32>;
@group(0) @binding(3) var<storage, read> rects_by_index: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> counts_sorted: array<u32>;
@group(0) @binding(5) var<storage, read_write> pair_tiles: array<u32>;
@group(0) @binding(6) var<storage, read_write> pair_gaussians: array<u32>;

@compute @workgroup_size(WORKGROUP)
fn gather_counts(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x + gid.y * bin.dispatch_x * WORKGROUP;
    if (p >= bin.n) {
        return;
    }
    counts_sorted[p] = counts_by_index[sorted_index[p]];
}

// counts_sorted holds the scanned offsets here.
@compute @workgroup_size(WORKGROUP)
fn emit_pairs(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.x + gid.y * bin.dispatch_x * WORKGROUP;
    if (p >= bin.n) {
        return;
    }
    let i = sorted_index[p];
    let n = counts_by_index[i];
    if (n == 0u) {
        return;
    }
    let r = rects_by_index[i];
    let x0 = r.x & 0xffffu;
    let y0 = r.x >> 16u;
    let x1 = r.y & 0xffffu;
    let y1 = r.y >> 16u;
    var o = counts_sorted[p];
    // The pair buffers are sized by a capacity, not by the total (which the host does not read
    // back): pairs past it are dropped, and the host, seeing the total above the capacity at
    // its next read-back, renders the view again with room for all.
    let capacity = arrayLength(&pair_tiles);
    for (var y = y0; y < y1; y = y + 1u) {
        for (var x = x0; x < x1; x = x + 1u) {
            if (o < capacity) {
                pair_tiles[o] = y * bin.tiles_x + x;
                pair_gaussians[o] = i;
            }
            o = o + 1u;
        }
    }
}

// Per-tile ranges of the tile-sorted pair list: tile_offsets[t] = first pair of tile >= t.
@group(0) @binding(7) var<storage, read_write> tile_offsets: array<u32>;
// The pair count the device computed (bin.n is the pair buffers' capacity).
@group(0) @binding(8) var<storage, read> pair_count: array<u32>;

@compute @workgroup_size(WORKGROUP)
fn tile_ranges(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x + gid.y * bin.dispatch_x * WORKGROUP;
    let n = min(bin.n, pair_count[0]);
    if (j > n) {
        return;
    }
    var prev = 0u;
    if (j > 0u) {
        prev = pair_tiles[j - 1u] + 1u;
    }
    var cur = bin.tiles;
    if (j < n) {
        cur = pair_tiles[j];
    }
    // Tiles prev..=cur start at j (tiles with no pairs get empty ranges).
    for (var t = prev; t <= cur && t <= bin.tiles; t = t + 1u) {
        tile_offsets[t] = j;
    }
}
