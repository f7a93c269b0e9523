//! The GPU primitives the stages are built from, each tested against a CPU reference on random
//! inputs: an exclusive prefix sum of u32 (`scan.wgsl`) and a stable LSD radix sort of
//! (key, value) pairs (`radix.wgsl`).

use crate::constants::{RADIX_BLOCK, SCAN_BLOCK};
use crate::layouts::{ScanParams, SortParams};
use crate::pipelines::Gpu;

/// In-place exclusive scan of the first `n` u32 of `data`.
pub fn scan(gpu: Gpu, data: &wgpu::Buffer, n: u32) {
    if n == 0 {
        return;
    }
    let (ctx, p) = (gpu.ctx, gpu.pipes);
    let blocks = n.div_ceil(SCAN_BLOCK);
    let (gx, gy) = ctx.grid_2d(blocks);
    let totals = ctx.zeroed("scan totals", blocks as u64 * 4);
    let u = ctx.uniform(&ScanParams {
        n,
        blocks,
        dispatch_x: gx,
        _pad: 0,
    });
    ctx.run(
        &p.scan_block,
        None,
        &[(0, &u), (1, data), (2, &totals)],
        (gx, gy),
    );
    if blocks > 1 {
        scan(gpu, &totals, blocks);
        ctx.run(
            &p.scan_add,
            None,
            &[(0, &u), (1, data), (2, &totals)],
            (gx, gy),
        );
    }
}

/// Stable LSD radix sort of `n` (key, value) pairs on the low `bits` bits of the keys, 8 bits
/// per pass, ping-ponging between the two buffers of `keys` and `vals`. Returns the pair of
/// buffers holding the result.
pub fn radix_sort<'a>(
    gpu: Gpu,
    keys: [&'a wgpu::Buffer; 2],
    vals: [&'a wgpu::Buffer; 2],
    n: u32,
    bits: u32,
) -> (&'a wgpu::Buffer, &'a wgpu::Buffer) {
    let count = gpu.ctx.storage("sort count", &n.to_le_bytes());
    radix_sort_counted(gpu, keys, vals, n, &count, bits)
}

/// [`radix_sort`] of the first `min(capacity, count[0])` pairs, `count` a device buffer (a
/// count computed on the device: no read-back needed to sort it). Dispatched for `capacity`.
pub fn radix_sort_counted<'a>(
    gpu: Gpu,
    keys: [&'a wgpu::Buffer; 2],
    vals: [&'a wgpu::Buffer; 2],
    capacity: u32,
    count: &wgpu::Buffer,
    bits: u32,
) -> (&'a wgpu::Buffer, &'a wgpu::Buffer) {
    let n = capacity;
    let (ctx, p) = (gpu.ctx, gpu.pipes);
    let blocks = n.div_ceil(RADIX_BLOCK).max(1);
    let (gx, gy) = ctx.grid_2d(blocks);
    let hist = ctx.zeroed("radix histogram", 256 * blocks as u64 * 4);
    let mut cur = 0;
    for pass in 0..bits.div_ceil(8) {
        let u = ctx.uniform(&SortParams {
            n,
            shift: pass * 8,
            blocks,
            dispatch_x: gx,
        });
        let (ki, vi, ko, vo) = (keys[cur], vals[cur], keys[1 - cur], vals[1 - cur]);
        ctx.run(
            &p.radix_hist,
            None,
            &[(0, &u), (1, ki), (3, &hist), (6, count)],
            (gx, gy),
        );
        scan(gpu, &hist, 256 * blocks);
        ctx.run(
            &p.radix_scatter,
            None,
            &[
                (0, &u),
                (1, ki),
                (2, vi),
                (3, &hist),
                (4, ko),
                (5, vo),
                (6, count),
            ],
            (gx, gy),
        );
        cur = 1 - cur;
    }
    (keys[cur], vals[cur])
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::test_support::gpu_or_skip;

    fn read_u32s(gpu: Gpu, b: &wgpu::Buffer, n: usize) -> Vec<u32> {
        bytemuck::pod_collect_to_vec(&gpu.ctx.read_back(b, n as u64 * 4).unwrap())
    }

    #[test]
    fn scan_equals_the_cpu_exclusive_prefix_sum() {
        let Some(backend) = gpu_or_skip("scan") else {
            return;
        };
        let gpu = backend.gpu();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        // Block edges, one and several levels of totals (1024² elements need a third level).
        for n in [
            1usize,
            5,
            1023,
            1024,
            1025,
            4096 + 17,
            70_001,
            1024 * 1024 + 3,
        ] {
            let data: Vec<u32> = (0..n).map(|_| rng.random_range(0..1000)).collect();
            let buf = gpu.ctx.storage("data", bytemuck::cast_slice(&data));
            scan(gpu, &buf, n as u32);
            let got = read_u32s(gpu, &buf, n);
            let mut want = Vec::with_capacity(n);
            let mut sum = 0u32;
            for v in &data {
                want.push(sum);
                sum += v;
            }
            assert_eq!(got, want, "n = {n}");
        }
    }

    #[test]
    fn radix_sort_is_a_stable_sort_by_the_low_bits() {
        let Some(backend) = gpu_or_skip("radix sort") else {
            return;
        };
        let gpu = backend.gpu();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for (n, bits, key_range) in [
            (1usize, 32u32, u32::MAX),
            (300, 8, 40),        // many equal keys: stability shows
            (4097, 12, 1 << 12), // two blocks, two passes
            (50_000, 32, u32::MAX),
            (20_000, 20, 1 << 30), // only the passes' 24 bits count
        ] {
            let keys: Vec<u32> = (0..n).map(|_| rng.random_range(0..=key_range)).collect();
            let vals: Vec<u32> = (0..n as u32).collect();
            let (k0, k1) = (
                gpu.ctx.storage("k", bytemuck::cast_slice(&keys)),
                gpu.ctx.zeroed("k2", n as u64 * 4),
            );
            let (v0, v1) = (
                gpu.ctx.storage("v", bytemuck::cast_slice(&vals)),
                gpu.ctx.zeroed("v2", n as u64 * 4),
            );
            let (ks, vs) = radix_sort(gpu, [&k0, &k1], [&v0, &v1], n as u32, bits);
            let (got_k, got_v) = (read_u32s(gpu, ks, n), read_u32s(gpu, vs, n));
            // Whole 8-bit passes: `bits` rounded up to a multiple of 8.
            let sorted_bits = bits.div_ceil(8) * 8;
            let mask = if sorted_bits >= 32 {
                u32::MAX
            } else {
                (1 << sorted_bits) - 1
            };
            let mut want: Vec<(u32, u32)> = keys.iter().copied().zip(vals).collect();
            want.sort_by_key(|&(k, _)| k & mask); // std's sort is stable
            assert_eq!(
                got_v,
                want.iter().map(|p| p.1).collect::<Vec<_>>(),
                "values, n = {n}, bits = {bits}"
            );
            assert_eq!(
                got_k,
                want.iter().map(|p| p.0).collect::<Vec<_>>(),
                "keys, n = {n}, bits = {bits}"
            );
        }
    }
}
