//! The blending rows eight pixels a vector, on x86-64 CPUs with AVX2 and FMA: the same
//! decisions and the same bits as the scalar rows ([`TileLive::row_scalar`]), tested against
//! them, only faster.
//!
//! Bit-for-bit equality rests on two things. The power, alpha, T and w are the same f32
//! operations in the same order, lane by lane (no contraction into fused multiply-adds: these
//! intrinsics round each step as the scalar code does). And `exp` is a vector port of the
//! C library's: glibc's `expf` (sysdeps/ieee754/flt-32/e_expf.c, the variant built with FMA that
//! x86-64 glibc picks on these CPUs), evaluated in f64 lanes with the same table, polynomial and
//! fused steps. It equals this machine's `f32::exp` on every float of [−88, −0] (checked
//! exhaustively: `cargo test --release -p lightsplat-core -- --ignored vector_exp_equals`); the
//! rows only ever take it on [−87, 0] (the power cut-off is far above), and any lane outside
//! (a NaN, a power below −87) sends its half-row to the scalar code. Because another C library
//! (another glibc build, musl) may round some `expf` differently, [`Rows::detect`] compares the
//! port with `f32::exp` on a sample of that range once per process, and uses the vector rows
//! only where every one agrees.
//!
//! This is the crate's one module with `unsafe`: the calls into `#[target_feature]` code after
//! the CPU was checked, unaligned loads and stores of eight f32 from references to `[f32; 8]`,
//! and one gather from a 32-entry table with indices masked to 0..32.
#![allow(unsafe_code)]

use std::arch::x86_64::*;
use std::sync::OnceLock;

use super::cpu::{TileLive, W};
use super::project::{Kernel, ALPHA_MAX, ALPHA_MIN, T_MIN};

/// glibc's `__exp2f_data.tab`: `tab[i]` is the bits of 2^(i/32) less `i << 47`, so that adding
/// the whole rounded `k << 47` gives the bits of 2^(k/32).
static EXP2_TABLE: [u64; 32] = [
    0x3ff0000000000000,
    0x3fefd9b0d3158574,
    0x3fefb5586cf9890f,
    0x3fef9301d0125b51,
    0x3fef72b83c7d517b,
    0x3fef54873168b9aa,
    0x3fef387a6e756238,
    0x3fef1e9df51fdee1,
    0x3fef06fe0a31b715,
    0x3feef1a7373aa9cb,
    0x3feedea64c123422,
    0x3feece086061892d,
    0x3feebfdad5362a27,
    0x3feeb42b569d4f82,
    0x3feeab07dd485429,
    0x3feea47eb03a5585,
    0x3feea09e667f3bcd,
    0x3fee9f75e8ec5f74,
    0x3feea11473eb0187,
    0x3feea589994cce13,
    0x3feeace5422aa0db,
    0x3feeb737b0cdc5e5,
    0x3feec49182a3f090,
    0x3feed503b23e255d,
    0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47,
    0x3fef199bdd85529c,
    0x3fef3720dcef9069,
    0x3fef5818dcfba487,
    0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da,
    0x3fefd0765b6e4540,
];
/// 32/ln 2, the shift 1.5·2⁵² that rounds to an integer, and the polynomial (scaled by 32).
const INV_LN2_N: u64 = 0x40471547652b82fe;
const SHIFT: u64 = 0x4338000000000000;
const C0: u64 = 0x3ebc6af84b912394;
const C1: u64 = 0x3f2ebfce50fac4f3;
const C2: u64 = 0x3f962e42ff0c52d6;

/// Powers at or above this take the port; glibc's own special cases start at |x| ≥ 88.
const EXP_FLOOR: f32 = -87.0;

/// Whether the vector code may run: not under `LIGHTSPLAT_CPU_SIMD=0` (then the scalar rows
/// and the projection lanes built for the baseline CPU run).
fn vectors_allowed() -> bool {
    std::env::var_os("LIGHTSPLAT_CPU_SIMD").is_none_or(|v| v != "0")
}

/// Proof that this CPU has AVX2 and FMA and that the port equals the C library's `expf`: the
/// only way to the vector rows.
#[derive(Debug, Clone, Copy)]
pub(super) struct Rows(());

impl Rows {
    /// The vector rows, where the CPU and the C library allow them and
    /// `LIGHTSPLAT_CPU_SIMD=0` does not turn them off (decided once per process).
    #[inline]
    pub(super) fn detect() -> Option<Rows> {
        static USABLE: OnceLock<bool> = OnceLock::new();
        USABLE
            .get_or_init(|| {
                vectors_allowed()
                    && Rows::supported().is_some_and(|rows| rows.exp_matches_library(4099))
            })
            .then_some(Rows(()))
    }

    /// The CPU's features alone (for tests, which compare both paths whatever the switch says).
    pub(super) fn supported() -> Option<Rows> {
        (is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")).then_some(Rows(()))
    }

    /// Whether the port equals `f32::exp` on every `stride`-th float of [−88, −0].
    pub(super) fn exp_matches_library(self, stride: u32) -> bool {
        let (first, last) = ((-0.0f32).to_bits(), (-88.0f32).to_bits());
        let mut bits = first;
        while bits <= last {
            let x: [f32; 8] = std::array::from_fn(|i| {
                f32::from_bits(bits.saturating_add(i as u32 * stride).min(last))
            });
            let ours = self.exp8(&x);
            if x.iter()
                .zip(&ours)
                .any(|(x, e)| x.exp().to_bits() != e.to_bits())
            {
                return false;
            }
            bits = match bits.checked_add(8 * stride) {
                Some(b) => b,
                None => break,
            };
        }
        true
    }

    /// The port on eight floats (tests and the check above).
    pub(super) fn exp8(self, x: &[f32; 8]) -> [f32; 8] {
        let mut out = [0.0f32; 8];
        // SAFETY: a `Rows` exists only where the CPU has AVX2 and FMA.
        unsafe { exp8_into(x, &mut out) };
        out
    }

    /// The scalar rows' `blend_entries_scalar` (in `cpu/rows.rs`), eight pixels a vector.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn blend(
        self,
        kernels: &[Kernel],
        entries: &[u32],
        rects: &[[u8; 4]],
        xs: &[f32; W],
        y0: u32,
        state: &mut TileLive,
        on_blend: &mut impl FnMut(usize, u32, f32, f32),
    ) {
        // SAFETY: a `Rows` exists only where the CPU has AVX2 and FMA.
        unsafe { blend_entries(kernels, entries, rects, xs, y0, state, on_blend) }
    }
}

/// Proof that this CPU has AVX2: the chunks' projection lanes ([`super::lanes`]) then run
/// compiled for it ([`WideLanes::run`]), four f64 a vector. Plain IEEE arithmetic either way, so
/// the splats are the same; `LIGHTSPLAT_CPU_SIMD=0` keeps the baseline code too.
#[derive(Debug, Clone, Copy)]
pub(super) struct WideLanes(());

impl WideLanes {
    #[inline]
    pub(super) fn detect() -> Option<WideLanes> {
        static USABLE: OnceLock<bool> = OnceLock::new();
        USABLE
            .get_or_init(|| vectors_allowed() && is_x86_feature_detected!("avx2"))
            .then_some(WideLanes(()))
    }

    /// Runs `code` compiled for AVX2.
    #[inline]
    pub(super) fn run(self, code: impl Avx2Code) {
        // SAFETY: a `WideLanes` exists only where the CPU has AVX2.
        unsafe { run_avx2(code) }
    }
}

/// Code that [`WideLanes::run`] runs compiled for AVX2: its `run` is `#[inline(always)]`, so it
/// is built into the AVX2 function below with everything it inlines in turn (the caller's own
/// code, safe, which this module need not know).
pub(super) trait Avx2Code {
    fn run(self);
}

#[target_feature(enable = "avx2")]
fn run_avx2(code: impl Avx2Code) {
    code.run();
}

#[target_feature(enable = "avx2,fma")]
fn exp8_into(x: &[f32; 8], out: &mut [f32; 8]) {
    store8(out, exp8(load8(x)));
}

#[inline]
#[target_feature(enable = "avx")]
fn load8(v: &[f32; 8]) -> __m256 {
    // SAFETY: reads the eight f32 of `v`; no alignment required.
    unsafe { _mm256_loadu_ps(v.as_ptr()) }
}

#[inline]
#[target_feature(enable = "avx")]
fn store8(v: &mut [f32; 8], x: __m256) {
    // SAFETY: writes the eight f32 of `v`; no alignment required.
    unsafe { _mm256_storeu_ps(v.as_mut_ptr(), x) }
}

/// glibc's `expf` on four lanes of f64 (the floats converted exactly), rounded to f32. Step by
/// step e_expf.c: z = x·32/ln2; k = round(z) by the shift; r = z − k fused; s = 2^(k/32) from
/// the table; y = (C0·r + C1)·r² + (C2·r + 1), each fused; y·s rounded to f32.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp4(xd: __m256d) -> __m128 {
    let inv_ln2_n = _mm256_set1_pd(f64::from_bits(INV_LN2_N));
    let shift = _mm256_set1_pd(f64::from_bits(SHIFT));
    let z = _mm256_mul_pd(inv_ln2_n, xd);
    let shifted = _mm256_add_pd(z, shift);
    let ki = _mm256_castpd_si256(shifted);
    let kd = _mm256_sub_pd(shifted, shift);
    let r = _mm256_fmsub_pd(inv_ln2_n, xd, kd);
    let index = _mm256_and_si256(ki, _mm256_set1_epi64x(31));
    // SAFETY: every index is below 32, the table's length.
    let t = unsafe { _mm256_i64gather_epi64::<8>(EXP2_TABLE.as_ptr().cast::<i64>(), index) };
    let s = _mm256_castsi256_pd(_mm256_add_epi64(t, _mm256_slli_epi64::<47>(ki)));
    let c0 = _mm256_set1_pd(f64::from_bits(C0));
    let c1 = _mm256_set1_pd(f64::from_bits(C1));
    let c2 = _mm256_set1_pd(f64::from_bits(C2));
    let z = _mm256_fmadd_pd(c0, r, c1);
    let r2 = _mm256_mul_pd(r, r);
    let y = _mm256_fmadd_pd(c2, r, _mm256_set1_pd(1.0));
    let y = _mm256_fmadd_pd(z, r2, y);
    _mm256_cvtpd_ps(_mm256_mul_pd(y, s))
}

/// [`exp4`] on eight f32 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp8(x: __m256) -> __m256 {
    let lo = exp4(_mm256_cvtps_pd(_mm256_castps256_ps128(x)));
    let hi = exp4(_mm256_cvtps_pd(_mm256_extractf128_ps::<1>(x)));
    _mm256_set_m128(hi, lo)
}

/// How many entries ahead the blending prefetches its splat.
const PREFETCH_AHEAD: usize = 8;

/// Asks for the cache line of `value` (a hint: it cannot fault).
#[inline]
#[target_feature(enable = "sse")]
fn prefetch<T>(value: &T) {
    _mm_prefetch::<_MM_HINT_T0>((value as *const T).cast::<i8>());
}

/// [`prefetch`] for the code outside this module.
#[inline(always)]
pub(super) fn prefetch_hint<T>(value: &T) {
    // SAFETY: every x86-64 CPU has SSE.
    unsafe { prefetch(value) }
}

/// All-ones lanes where `bits` has its lane's bit (lane i: bit i).
#[inline]
#[target_feature(enable = "avx2")]
fn lanes_of(bits: u8) -> __m256 {
    let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    let set = _mm256_and_si256(_mm256_set1_epi32(i32::from(bits)), lane_bits);
    _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lane_bits))
}

/// One bit per lane of an all-ones-or-zero lane mask.
#[inline]
#[target_feature(enable = "avx")]
fn bits_of(mask: __m256) -> u8 {
    _mm256_movemask_ps(mask) as u8
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn blend_entries(
    kernels: &[Kernel],
    entries: &[u32],
    rects: &[[u8; 4]],
    xs: &[f32; W],
    y0: u32,
    state: &mut TileLive,
    on_blend: &mut impl FnMut(usize, u32, f32, f32),
) {
    let (xs_halves, _) = xs.as_chunks::<8>();
    let xs_v = [load8(&xs_halves[0]), load8(&xs_halves[1])];
    let zero = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let minus_half = _mm256_set1_ps(-0.5);
    let exp_floor = _mm256_set1_ps(EXP_FLOOR);
    let alpha_max = _mm256_set1_ps(ALPHA_MAX);
    let alpha_min = _mm256_set1_ps(ALPHA_MIN);
    let t_min = _mm256_set1_ps(T_MIN);
    let stop_below = _mm256_set1_ps(state.stop_below);
    let report_from = _mm256_set1_ps(state.report_from);
    for (i, (&k, rect)) in entries.iter().zip(rects).enumerate() {
        // Every pixel of the tile is done: no later splat can blend.
        if state.live_count == 0 {
            break;
        }
        // The splats are in depth order and a tile takes a sparse few: ask for a later
        // entry's splat now, or each one stalls on its cache miss.
        if let Some(ahead) = entries.get(i + PREFETCH_AHEAD) {
            if let Some(kernel) = kernels.get(*ahead as usize) {
                // It may straddle two cache lines.
                prefetch(&kernel.mean);
                prefetch(&kernel.index);
            }
        }
        let s: &Kernel = &kernels[k as usize];
        let [x0, ry0, x1, ry1] = (*rect).map(usize::from);
        let span = ((1u32 << x1) - (1u32 << x0)) as u16;
        let mean_x = _mm256_set1_ps(s.mean[0]);
        let [a, b] = [_mm256_set1_ps(s.conic[0]), _mm256_set1_ps(s.conic[1])];
        let opacity = _mm256_set1_ps(s.opacity);
        let cutoff = _mm256_set1_ps(s.power_cutoff);
        let dxs = [
            _mm256_sub_ps(mean_x, xs_v[0]),
            _mm256_sub_ps(mean_x, xs_v[1]),
        ];
        // a·dx·dx per lane, the same for every row.
        let adx2 = dxs.map(|dx| _mm256_mul_ps(_mm256_mul_ps(a, dx), dx));
        let bdx = dxs.map(|dx| _mm256_mul_ps(b, dx));
        for ly in ry0..ry1 {
            let candidates = state.live[ly] & span;
            if candidates == 0 {
                continue;
            }
            let fy = (y0 + ly as u32) as f32;
            let dy_s = s.mean[1] - fy;
            let dy = _mm256_set1_ps(dy_s);
            // c·dy·dy in the scalar order, once per row.
            let cdy2 = _mm256_set1_ps(s.conic[2] * dy_s * dy_s);
            for half in 0..2 {
                let cand = (candidates >> (8 * half)) as u8;
                if cand == 0 {
                    continue;
                }
                // −½(a·dx² + c·dy²) − b·dx·dy, as `Kernel::power_at` rounds it.
                let power = _mm256_sub_ps(
                    _mm256_mul_ps(minus_half, _mm256_add_ps(adx2[half], cdy2)),
                    _mm256_mul_ps(bdx[half], dy),
                );
                // `Kernel::may_blend`: not positive, not below the cut-off (a NaN passes).
                let reject = _mm256_or_ps(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(power, zero),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(power, cutoff),
                );
                let pass = _mm256_andnot_ps(reject, lanes_of(cand));
                let pass_bits = bits_of(pass);
                if pass_bits == 0 {
                    continue;
                }
                let in_range = _mm256_cmp_ps::<_CMP_GE_OQ>(power, exp_floor);
                if bits_of(_mm256_andnot_ps(in_range, pass)) != 0 {
                    // A NaN or a power the port does not cover: this half-row the scalar way.
                    let x_span = (8 * half, 8 * half + 8);
                    state.row_scalar(
                        s,
                        xs,
                        fy,
                        ly,
                        x_span,
                        u16::from(pass_bits) << (8 * half),
                        on_blend,
                    );
                    continue;
                }
                // `Kernel::alpha_of`: min with ALPHA_MAX gives ALPHA_MAX for a NaN product,
                // as `f32::min` does; below ALPHA_MIN nothing happens.
                let alpha = _mm256_min_ps(_mm256_mul_ps(opacity, exp8(power)), alpha_max);
                let counted = _mm256_and_ps(pass, _mm256_cmp_ps::<_CMP_NLT_UQ>(alpha, alpha_min));
                let (t_rows, _) = state.transmittance.as_chunks_mut::<8>();
                let t_row = &mut t_rows[2 * ly + half];
                let transmittance = load8(t_row);
                let next = _mm256_mul_ps(transmittance, _mm256_sub_ps(one, alpha));
                let exhausted = _mm256_and_ps(counted, _mm256_cmp_ps::<_CMP_LT_OQ>(next, t_min));
                let blended = _mm256_andnot_ps(exhausted, counted);
                let weight = _mm256_mul_ps(alpha, transmittance);
                store8(t_row, _mm256_blendv_ps(transmittance, next, blended));
                let stopped = _mm256_and_ps(blended, _mm256_cmp_ps::<_CMP_LT_OQ>(next, stop_below));
                let done = bits_of(_mm256_or_ps(exhausted, stopped));
                if done != 0 {
                    state.live[ly] &= !(u16::from(done) << (8 * half));
                    state.live_count -= done.count_ones();
                }
                let mut report = bits_of(_mm256_and_ps(
                    blended,
                    _mm256_cmp_ps::<_CMP_GE_OQ>(weight, report_from),
                ));
                if report != 0 {
                    let (mut alphas, mut weights) = ([0.0f32; 8], [0.0f32; 8]);
                    store8(&mut alphas, alpha);
                    store8(&mut weights, weight);
                    while report != 0 {
                        let lane = report.trailing_zeros() as usize;
                        report &= report - 1;
                        on_blend(
                            ly * W + 8 * half + lane,
                            s.index,
                            alphas[lane],
                            weights[lane],
                        );
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::cpu::{blend_entries_scalar, PreparedView, TILE_PIXELS};
    use crate::render::project::{power_cutoff, TileGrid};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// One 16×16 tile at (`x0`, `y0`) of a larger image, with `n` random splats in its list
    /// (some hostile: NaN or huge values, no cut-off, opacity above 1) and random reaches.
    fn tile_view(rng: &mut ChaCha8Rng, n: usize) -> PreparedView {
        let mut kernels = Vec::new();
        let mut rects = Vec::new();
        for i in 0..n {
            let opacity: f32 = match rng.random_range(0..20) {
                0 => 1.3,
                1 => f32::NAN,
                _ => rng.random_range(0.001..1.0),
            };
            let mut mean = [rng.random_range(20.0..60.0), rng.random_range(20.0..60.0)];
            let scale: f32 = rng.random_range(0.3..12.0);
            let (a, c) = (
                1.0 / (scale * scale),
                1.0 / (scale * rng.random_range(0.2..2.0)).powi(2),
            );
            let mut conic = [a, rng.random_range(-0.9..0.9) * (a * c).sqrt(), c];
            let mut cutoff = power_cutoff(opacity);
            match rng.random_range(0..30) {
                0 => mean[0] = f32::NAN,
                1 => conic = [1e30, -1e30, 1e30],
                2 => cutoff = f32::NEG_INFINITY,
                3 => cutoff = f32::NAN,
                4 => conic = [1e-4, 0.0, 1e-4],
                _ => {}
            }
            kernels.push(Kernel {
                mean,
                conic,
                opacity,
                power_cutoff: cutoff,
                index: i as u32 * 7 + 3,
            });
            let (x0, y0) = (rng.random_range(0..16u8), rng.random_range(0..16u8));
            let full = rng.random_bool(0.3);
            rects.push(if full {
                [0, 0, 16, 16]
            } else {
                [x0, y0, rng.random_range(x0..=16), rng.random_range(y0..=16)]
            });
        }
        PreparedView {
            grid: TileGrid::new(80, 80),
            kernels,
            tile_offsets: vec![0, n as u32],
            tile_entries: (0..n as u32).collect(),
            entry_rects: rects,
        }
    }

    type Trace = (
        Vec<(usize, u32, u32, u32)>,
        [u32; TILE_PIXELS],
        [u16; W],
        u32,
    );

    fn run(
        view: &PreparedView,
        live: [u16; W],
        stop_below: f32,
        report_from: f32,
        vector: Option<Rows>,
    ) -> Trace {
        let mut transmittance = [1.0f32; TILE_PIXELS];
        let mut state = TileLive {
            live,
            live_count: live.iter().map(|r| r.count_ones()).sum(),
            transmittance: &mut transmittance,
            stop_below,
            report_from,
        };
        let xs: [f32; W] = std::array::from_fn(|i| (32 + i) as f32);
        let mut blends = Vec::new();
        let mut on_blend =
            |l: usize, g: u32, a: f32, w: f32| blends.push((l, g, a.to_bits(), w.to_bits()));
        let (entries, rects) = (&view.tile_entries[..], &view.entry_rects[..]);
        let kernels = &view.kernels;
        match vector {
            Some(rows) => rows.blend(kernels, entries, rects, &xs, 32, &mut state, &mut on_blend),
            None => {
                blend_entries_scalar(kernels, entries, rects, &xs, 32, &mut state, &mut on_blend)
            }
        }
        let (live, live_count) = (state.live, state.live_count);
        (blends, transmittance.map(f32::to_bits), live, live_count)
    }

    #[test]
    fn vector_rows_equal_the_scalar_rows_bit_for_bit() {
        let Some(rows) = Rows::supported() else {
            eprintln!("skipped: this CPU has no AVX2/FMA, the vector rows are never used");
            return;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let mut blends = 0;
        for case in 0..400 {
            let n = rng.random_range(1..120);
            let view = tile_view(&mut rng, n);
            let live: [u16; W] = std::array::from_fn(|_| {
                if rng.random_bool(0.8) {
                    u16::MAX
                } else {
                    rng.random()
                }
            });
            let stop_below = [0.0, 0.04, 0.3][case % 3];
            let report_from = [f32::NEG_INFINITY, 0.04, f32::INFINITY][(case / 3) % 3];
            let scalar = run(&view, live, stop_below, report_from, None);
            let vector = run(&view, live, stop_below, report_from, Some(rows));
            assert_eq!(scalar, vector, "case {case}");
            blends += scalar.0.len();
        }
        // Enough happened for the comparison to mean something.
        assert!(blends > 50_000, "{blends} blends");
    }

    #[test]
    fn vector_exp_equals_the_c_library_on_a_sample_of_the_rasterizer_range() {
        let Some(rows) = Rows::supported() else {
            eprintln!("skipped: this CPU has no AVX2/FMA, the vector rows are never used");
            return;
        };
        // Every 17th float of [−88, −0] (66 M of them).
        assert!(rows.exp_matches_library(17));
        // The port's own special lanes are never taken, but its ends are exact too.
        let ends = [
            -0.0,
            -1e-30,
            -f32::MIN_POSITIVE,
            -87.0,
            -87.99999,
            -5.55,
            -1.0,
            -0.5,
        ];
        assert_eq!(
            rows.exp8(&ends).map(f32::to_bits),
            ends.map(|x| x.exp().to_bits())
        );
    }

    #[test]
    #[ignore = "exhaustive, ~6 s in release: cargo test --release -p lightsplat-core -- --ignored vector_exp_equals"]
    fn vector_exp_equals_the_c_library_on_every_float_of_the_rasterizer_range() {
        let Some(rows) = Rows::supported() else {
            eprintln!("skipped: this CPU has no AVX2/FMA, the vector rows are never used");
            return;
        };
        assert!(rows.exp_matches_library(1));
    }
}
