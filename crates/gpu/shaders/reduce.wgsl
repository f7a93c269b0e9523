// Reducing a view's raw (mask, Gaussian, w) blend records to the compact per-(mask, Gaussian)
// influences on the device, so only the compact list is read back:
//   split     raw triples -> sort keys (Gaussian) and the identity permutation
//   gather    mask of the record at each sorted position (second sort key)
//   (two stable radix sorts by Gaussian then mask: records ordered by (mask, Gaussian), equal
//    keys in their raw order, i.e. tile by tile, pixels row-major, front to back)
//   heads     1 where a new (mask, Gaussian) run starts (scanned into output slots)
//   sums      each run's influence, summed in order, written at its slot
// Sort-based rather than float atomics: deterministic, and core WGSL has no float atomics.

struct Reduce {
    n: u32,
    dispatch_x: u32,
    _a: u32,
    _b: u32,
}

@group(0) @binding(0) var<uniform> red: Reduce;
@group(0) @binding(1) var<storage, read> raw: array<u32>;
@group(0) @binding(2) var<storage, read_write> keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> perm: array<u32>;
@group(0) @binding(4) var<storage, read_write> heads: array<u32>;
@group(0) @binding(5) var<storage, read_write> compact: array<u32>;
// How many of the first red.n records there are: record_count[0], a count the device computed
// (red.n is then the buffers' capacity; no read-back is needed to reduce them).
@group(0) @binding(6) var<storage, read> record_count: array<u32>;

fn records() -> u32 {
    return min(red.n, record_count[0]);
}

fn index(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * red.dispatch_x * WORKGROUP;
}

@compute @workgroup_size(WORKGROUP)
fn split(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= records()) {
        return;
    }
    keys[i] = raw[3u * i + 1u];
    perm[i] = i;
}

@compute @workgroup_size(WORKGROUP)
fn gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = index(gid);
    if (j >= records()) {
        return;
    }
    keys[j] = raw[3u * perm[j]];
}

fn same_key(a: u32, b: u32) -> bool {
    return raw[3u * a] == raw[3u * b] && raw[3u * a + 1u] == raw[3u * b + 1u];
}

@compute @workgroup_size(WORKGROUP)
fn mark_heads(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = index(gid);
    if (j >= records()) {
        return;
    }
    heads[j] = select(1u, 0u, j > 0u && same_key(perm[j], perm[j - 1u]));
}

// `heads` holds the scanned slots here (n + 1 values, the last = the compact count).
@compute @workgroup_size(WORKGROUP)
fn sums(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = index(gid);
    let n = records();
    if (j >= n) {
        return;
    }
    let first = perm[j];
    if (j > 0u && same_key(first, perm[j - 1u])) {
        return;
    }
    var total = 0.0;
    var k = j;
    loop {
        if (k >= n || !same_key(perm[k], first)) {
            break;
        }
        total = total + bitcast<f32>(raw[3u * perm[k] + 2u]);
        k = k + 1u;
    }
    let o = heads[j];
    // The compact list has a capacity of its own (the host reads all of it back, so it is kept
    // near the count): runs past it are dropped, and the host asks for the view again.
    if (3u * o + 2u < arrayLength(&compact)) {
        compact[3u * o] = raw[3u * first];
        compact[3u * o + 1u] = raw[3u * first + 1u];
        compact[3u * o + 2u] = bitcast<u32>(total);
    }
}
