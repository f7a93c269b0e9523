// Exclusive prefix sum of u32 in 1024-element blocks (scan_block writes each block's total;
// the host scans the totals the same way and scan_add adds them back).

// ---------------------------------------------------------------- exclusive scan
struct Scan {
    n: u32,
    blocks: u32,
    dispatch_x: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> scan: Scan;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> totals: array<u32>;

var<workgroup> partial: array<u32, WORKGROUP>;

@compute @workgroup_size(WORKGROUP)
fn scan_block(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = wid.x + wid.y * scan.dispatch_x;
    if (block >= scan.blocks) {
        return;
    }
    // Each invocation owns 4 consecutive elements of the 1024-element block.
    let base = block * SCAN_BLOCK + lid * 4u;
    var v: array<u32, 4>;
    var sum = 0u;
    for (var k = 0u; k < 4u; k = k + 1u) {
        let i = base + k;
        var x = 0u;
        if (i < scan.n) {
            x = data[i];
        }
        v[k] = sum;
        sum = sum + x;
    }
    partial[lid] = sum;
    workgroupBarrier();
    // Hillis-Steele inclusive scan of the 256 partial sums.
    for (var off = 1u; off < WORKGROUP; off = off * 2u) {
        var add = 0u;
        if (lid >= off) {
            add = partial[lid - off];
        }
        workgroupBarrier();
        partial[lid] = partial[lid] + add;
        workgroupBarrier();
    }
    let before = partial[lid] - sum;
    for (var k = 0u; k < 4u; k = k + 1u) {
        let i = base + k;
        if (i < scan.n) {
            data[i] = before + v[k];
        }
    }
    if (lid == WORKGROUP - 1u) {
        totals[block] = partial[WORKGROUP - 1u];
    }
}

@compute @workgroup_size(WORKGROUP)
fn scan_add(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = wid.x + wid.y * scan.dispatch_x;
    if (block >= scan.blocks) {
        return;
    }
    let add = totals[block];
    for (var k = 0u; k < 4u; k = k + 1u) {
        let i = block * SCAN_BLOCK + lid * 4u + k;
        if (i < scan.n) {
            data[i] = data[i] + add;
        }
    }
}

