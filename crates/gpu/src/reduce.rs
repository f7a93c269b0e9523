//! Reducing a view's raw (mask, Gaussian, w) blend records to one influence per
//! (mask, Gaussian) on the device (`reduce.wgsl`): two stable radix sorts (by Gaussian, then by
//! mask), run heads, a scan, and sums in the records' own order — deterministic, no float
//! atomics. Only the compact list is read back.

use lightsplat_core::render::RenderError;

use crate::constants::WORKGROUP;
use crate::layouts::{ReduceParams, PAIR_BYTES};
use crate::pipelines::Gpu;
use crate::primitives::{radix_sort_counted, scan};

/// Reduces the `n` raw records in `raw` (u32 triples: mask, Gaussian, w bits) to
/// `((mask << 32) | gaussian, Σw)`, sorted by key, each sum taken in record order. `mask_bits`
/// bounds the mask indices.
pub fn reduce_pairs(
    gpu: Gpu,
    raw: &wgpu::Buffer,
    n: u32,
    mask_bits: u32,
) -> Result<Vec<(u64, f32)>, RenderError> {
    if n == 0 {
        return Ok(Vec::new());
    }
    let ctx = gpu.ctx;
    let count = ctx.storage("record count", &n.to_le_bytes());
    let reduced = record_reduction(gpu, raw, n, &count, n, mask_bits);
    let total = ctx.read_u32(&reduced.heads, n as u64)?;
    let out = ctx.read_back(&reduced.compact, total as u64 * PAIR_BYTES)?;
    Ok(compact_pairs(&out))
}

/// The buffers [`record_reduction`] leaves: the scanned run heads (`capacity + 1` slots, the
/// last one the compact count) and the compact triples.
pub struct Reduced {
    pub heads: wgpu::Buffer,
    pub compact: wgpu::Buffer,
}

/// Records the reduction of the first `min(capacity, count[0])` records of `raw` (`count` on
/// the device), reading nothing back: the compact count ends at element `capacity` of
/// `heads` (slots past the records are zero), the compact list at the start of `compact`,
/// which holds `compact_capacity` triples (runs past it are dropped: the count says so).
pub fn record_reduction(
    gpu: Gpu,
    raw: &wgpu::Buffer,
    capacity: u32,
    count: &wgpu::Buffer,
    compact_capacity: u32,
    mask_bits: u32,
) -> Reduced {
    let n = capacity.max(1);
    let (ctx, p) = (gpu.ctx, gpu.pipes);
    let (gx, gy) = ctx.grid_2d(n.div_ceil(WORKGROUP));
    let u = ctx.uniform(&ReduceParams {
        n,
        dispatch_x: gx,
        _a: 0,
        _b: 0,
    });
    let bytes = n as u64 * 4;
    let (k0, k1) = (
        ctx.zeroed("reduce keys", bytes),
        ctx.zeroed("reduce keys 2", bytes),
    );
    let (p0, p1) = (
        ctx.zeroed("reduce perm", bytes),
        ctx.zeroed("reduce perm 2", bytes),
    );
    let heads = ctx.zeroed("reduce heads", bytes + 4);
    ctx.run(
        &p.split,
        None,
        &[(0, &u), (1, raw), (2, &k0), (3, &p0), (6, count)],
        (gx, gy),
    );
    let (_, perm) = radix_sort_counted(gpu, [&k0, &k1], [&p0, &p1], n, count, 32);
    // The second sort's input keys go in the buffer the first sort did not end in.
    let (mk, mk2, perm_in, perm_out) = if std::ptr::eq(perm, &p0) {
        (&k0, &k1, &p0, &p1)
    } else {
        (&k1, &k0, &p1, &p0)
    };
    ctx.run(
        &p.gather,
        None,
        &[(0, &u), (1, raw), (2, mk), (3, perm_in), (6, count)],
        (gx, gy),
    );
    let (_, perm) = radix_sort_counted(
        gpu,
        [mk, mk2],
        [perm_in, perm_out],
        n,
        count,
        mask_bits.max(1),
    );
    ctx.run(
        &p.mark_heads,
        None,
        &[(0, &u), (1, raw), (3, perm), (4, &heads), (6, count)],
        (gx, gy),
    );
    scan(gpu, &heads, n + 1);
    let compact = ctx.zeroed("compact pairs", compact_capacity.max(1) as u64 * PAIR_BYTES);
    ctx.run(
        &p.sums,
        None,
        &[
            (0, &u),
            (1, raw),
            (3, perm),
            (4, &heads),
            (5, &compact),
            (6, count),
        ],
        (gx, gy),
    );
    Reduced { heads, compact }
}

/// `((mask << 32) | gaussian, Σw)` of compact triples read back.
pub fn compact_pairs(bytes: &[u8]) -> Vec<(u64, f32)> {
    let out: Vec<u32> = bytemuck::pod_collect_to_vec(bytes);
    out.chunks_exact(3)
        .map(|t| (((t[0] as u64) << 32) | t[1] as u64, f32::from_bits(t[2])))
        .collect()
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::test_support::gpu_or_skip;

    /// The CPU reference: records grouped by (mask, Gaussian), ascending, each group summed in
    /// the records' order.
    fn reference(records: &[(u32, u32, f32)]) -> Vec<(u64, f32)> {
        let mut keyed: Vec<(u64, f32)> = records
            .iter()
            .map(|&(m, g, w)| (((m as u64) << 32) | g as u64, w))
            .collect();
        keyed.sort_by_key(|p| p.0); // stable: equal keys keep record order
        let mut out: Vec<(u64, f32)> = Vec::new();
        for (k, w) in keyed {
            match out.last_mut() {
                Some(last) if last.0 == k => last.1 += w,
                _ => out.push((k, w)),
            }
        }
        out
    }

    #[test]
    fn reduction_equals_the_cpu_reference_bit_for_bit() {
        let Some(backend) = gpu_or_skip("reduce") else {
            return;
        };
        let gpu = backend.gpu();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (n, masks, gaussians) in [
            (1usize, 1u32, 1u32),
            (257, 3, 20),
            (5000, 40, 300),
            (60_000, 200, 100_000),
        ] {
            let records: Vec<(u32, u32, f32)> = (0..n)
                .map(|_| {
                    (
                        rng.random_range(0..masks),
                        rng.random_range(0..gaussians),
                        rng.random_range(0.04f32..1.0),
                    )
                })
                .collect();
            let raw: Vec<u32> = records
                .iter()
                .flat_map(|&(m, g, w)| [m, g, w.to_bits()])
                .collect();
            let buf = gpu.ctx.storage("raw", bytemuck::cast_slice(&raw));
            let mask_bits = 32 - (masks - 1).leading_zeros();
            let got = reduce_pairs(gpu, &buf, n as u32, mask_bits).unwrap();
            let want = reference(&records);
            assert_eq!(got.len(), want.len(), "n = {n}");
            for (g, w) in got.iter().zip(&want) {
                assert_eq!(g.0, w.0, "keys, n = {n}");
                assert_eq!(g.1.to_bits(), w.1.to_bits(), "sum of {:#x}, n = {n}", g.0);
            }
        }
    }
}
