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

fn index(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * red.dispatch_x * WORKGROUP;
}

@compute @workgroup_size(WORKGROUP)
fn split(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= red.n) {
        return;
    }
    keys[i] = raw[3u * i + 1u];
    perm[i] = i;
}

@compute @workgroup_size(WORKGROUP)
fn gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = index(gid);
    if (j >= red.n) {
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
    if (j >= red.n) {
        return;
    }
    heads[j] = select(1u, 0u, j > 0u && same_key(perm[j], perm[j - 1u]));
}

// `heads` holds the scanned slots here (n + 1 values, the last = the compact count).
@compute @workgroup_size(WORKGROUP)
fn sums(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = index(gid);
    if (j >= red.n) {
        return;
    }
    let first = perm[j];
    if (j > 0u && same_key(first, perm[j - 1u])) {
        return;
    }
    var total = 0.0;
    var k = j;
    loop {
        if (k >= red.n || !same_key(perm[k], first)) {
            break;
        }
        total = total + bitcast<f32>(raw[3u * perm[k] + 2u]);
        k = k + 1u;
    }
    let o = heads[j];
    compact[3u * o] = raw[3u * first];
    compact[3u * o + 1u] = raw[3u * first + 1u];
    compact[3u * o + 2u] = bitcast<u32>(total);
}
