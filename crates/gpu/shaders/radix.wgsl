// One pass of a stable LSD radix sort of (key, value) pairs by the 8-bit digit at `shift`:
// per-block digit histograms (digit-major, so one exclusive scan gives every (digit, block) its
// start), then a stable scatter (rank among earlier same-digit elements of the block). Blocks
// of 4096 = 16 rounds of 256. Used for the depth order of splats and the tile order of pairs.

struct Sort {
    n: u32,
    shift: u32,
    blocks: u32,
    dispatch_x: u32,
}


// ---------------------------------------------------------------- radix sort
@group(0) @binding(0) var<uniform> sort: Sort;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> vals_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> vals_out: array<u32>;
// How many of the first sort.n elements are sorted: count[0] (a count the device computed, so the
// host needs no read-back to dispatch; sort.n is then the buffers' capacity).
@group(0) @binding(6) var<storage, read> count: array<u32>;

fn element_count() -> u32 {
    return min(sort.n, count[0]);
}

var<workgroup> counters: array<atomic<u32>, 256>;
var<workgroup> digits: array<u32, 256>;
var<workgroup> running: array<u32, 256>;

fn block_of(wid: vec3<u32>) -> u32 {
    return wid.x + wid.y * sort.dispatch_x;
}

@compute @workgroup_size(WORKGROUP)
fn radix_hist(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = block_of(wid);
    if (block >= sort.blocks) {
        return;
    }
    let n = element_count();
    atomicStore(&counters[lid], 0u);
    workgroupBarrier();
    for (var round = 0u; round < RADIX_BLOCK / WORKGROUP; round = round + 1u) {
        let i = block * RADIX_BLOCK + round * WORKGROUP + lid;
        if (i < n) {
            atomicAdd(&counters[(keys_in[i] >> sort.shift) & 255u], 1u);
        }
    }
    workgroupBarrier();
    // Digit-major, so one exclusive scan gives every (digit, block) its global start.
    hist[lid * sort.blocks + block] = atomicLoad(&counters[lid]);
}

@compute @workgroup_size(WORKGROUP)
fn radix_scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = block_of(wid);
    if (block >= sort.blocks) {
        return;
    }
    let n = element_count();
    running[lid] = hist[lid * sort.blocks + block];
    workgroupBarrier();
    for (var round = 0u; round < RADIX_BLOCK / WORKGROUP; round = round + 1u) {
        let i = block * RADIX_BLOCK + round * WORKGROUP + lid;
        let valid = i < n;
        var d = 256u; // no digit
        if (valid) {
            d = (keys_in[i] >> sort.shift) & 255u;
        }
        digits[lid] = d;
        atomicStore(&counters[lid], 0u);
        workgroupBarrier();
        if (valid) {
            // Stable: rank among the earlier elements of this round with the same digit.
            var rank = 0u;
            for (var j = 0u; j < lid; j = j + 1u) {
                rank = rank + select(0u, 1u, digits[j] == d);
            }
            let dst = running[d] + rank;
            keys_out[dst] = keys_in[i];
            vals_out[dst] = vals_in[i];
            atomicAdd(&counters[d], 1u);
        }
        workgroupBarrier();
        running[lid] = running[lid] + atomicLoad(&counters[lid]);
        workgroupBarrier();
    }
}

