//! A scene split once into small spatial chunks, so that a view skips whole chunks that cannot
//! reach its image instead of testing every Gaussian.
//!
//! The Gaussians are copied in Morton order of their centres and cut into runs of [`CHUNK`];
//! each chunk keeps a bounding sphere of its centres and the largest [`radius_factor`] of its
//! members. A view culls a chunk only when every member would be culled by [`project`]'s own
//! tests (behind the near plane, or its bounded 3σ square off the image), so the splats a view
//! gets from here are exactly those [`project`] keeps, bit for bit: the members of the other
//! chunks go through the same projection.

use rayon::prelude::*;

use super::lanes::{self, LANES};
use super::project::{
    power_cutoff, radius_factor, GaussianRef, ViewTransform, DILATION, NEAR_PLANE,
};
use super::reach::VisibleSplat;
use crate::scene::Gaussians;

/// Gaussians per chunk: small enough to follow a surface, large enough that the per-chunk test
/// costs little next to its members'.
pub const CHUNK: usize = 64;
const _: () = assert!(CHUNK <= 64, "a chunk's candidates are one u64 mask");

/// The scene in Morton order, cut into chunks (see the module docs).
pub struct ChunkedScene {
    /// The scene's Gaussians, permuted.
    gaussians: Vec<GaussianRef>,
    /// Scene index of each permuted Gaussian.
    index: Vec<u32>,
    /// Per permuted Gaussian: its [`radius_factor`] and [`power_cutoff`], which no view changes.
    rho: Vec<f64>,
    cutoff: Vec<f32>,
    chunks: Vec<Chunk>,
    len: usize,
}

/// Bounds of one chunk's members: every centre within `radius` of `centre`, every
/// [`radius_factor`] at most `rho`. An infinite radius (a member with a non-finite centre or
/// factor) is never culled.
#[derive(Debug, Clone, Copy)]
struct Chunk {
    centre: [f64; 3],
    radius: f64,
    rho: f64,
}

/// Interleaves the low 10 bits of x, y, z.
fn morton(x: u32, y: u32, z: u32) -> u32 {
    fn spread(v: u32) -> u32 {
        let mut v = v & 0x3ff;
        v = (v | (v << 16)) & 0x0300_00ff;
        v = (v | (v << 8)) & 0x0300_f00f;
        v = (v | (v << 4)) & 0x030c_30c3;
        (v | (v << 2)) & 0x0924_9249
    }
    spread(x) | (spread(y) << 1) | (spread(z) << 2)
}

impl ChunkedScene {
    pub fn new(g: &Gaussians) -> Self {
        let n = g.len();
        let finite = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
        let (lo, hi) = g
            .positions
            .par_iter()
            .filter(|p| finite(p))
            .fold(
                || ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
                |(lo, hi), p| {
                    (
                        std::array::from_fn(|k| lo[k].min(p[k])),
                        std::array::from_fn(|k| hi[k].max(p[k])),
                    )
                },
            )
            .reduce(
                || ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
                |a, b| {
                    (
                        std::array::from_fn(|k| a.0[k].min(b.0[k])),
                        std::array::from_fn(|k| a.1[k].max(b.1[k])),
                    )
                },
            );
        let cell: [f64; 3] = std::array::from_fn(|k| {
            let extent = hi[k] as f64 - lo[k] as f64;
            if extent > 0.0 {
                1023.0 / extent
            } else {
                0.0
            }
        });
        // (Morton code, index): unique keys, so an unstable sort is deterministic. Non-finite
        // centres sort last, into chunks that are never culled.
        let mut keys: Vec<u64> = g
            .positions
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let code = if finite(p) {
                    let q = |k: usize| ((p[k] as f64 - lo[k] as f64) * cell[k]) as u32;
                    morton(q(0), q(1), q(2))
                } else {
                    u32::MAX
                };
                (u64::from(code) << 32) | i as u64
            })
            .collect();
        keys.par_sort_unstable();
        let index: Vec<u32> = keys.par_iter().map(|&k| k as u32).collect();
        drop(keys);
        let gaussians: Vec<GaussianRef> = index
            .par_iter()
            .map(|&i| {
                let i = i as usize;
                GaussianRef {
                    position: g.positions[i],
                    scale: g.scales[i],
                    rotation: g.rotations[i],
                    opacity: g.opacities[i],
                }
            })
            .collect();
        let chunks = gaussians.par_chunks(CHUNK).map(Chunk::of).collect();
        let rho = gaussians
            .par_iter()
            .map(|g| radius_factor(g.scale, g.rotation))
            .collect();
        let cutoff = gaussians
            .par_iter()
            .map(|g| power_cutoff(g.opacity))
            .collect();
        ChunkedScene {
            gaussians,
            index,
            rho,
            cutoff,
            chunks,
            len: n,
        }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes this structure holds on top of the scene.
    pub fn heap_bytes(&self) -> usize {
        self.gaussians.len() * std::mem::size_of::<GaussianRef>()
            + self.index.len() * 4
            + self.rho.len() * 8
            + self.cutoff.len() * 4
            + self.chunks.len() * std::mem::size_of::<Chunk>()
    }

    /// Every splat [`project`](super::project::project) keeps in this view among the Gaussians
    /// `keep` accepts (all when `None`), each with its [`reach`](super::cpu::reach), into
    /// `parts` (each cleared, its capacity kept): the chunks are split into as many runs as
    /// there are parts, each run's splats in its part in chunk order (not index order), in
    /// parallel. The projection runs four Gaussians at a time ([`super::lanes`]), compiled for
    /// AVX2 where the CPU has it and `LIGHTSPLAT_CPU_SIMD=0` does not forbid it.
    pub fn visible_into(
        &self,
        view: &ViewTransform,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
        parts: &mut [Vec<VisibleSplat>],
    ) {
        let cull = ViewCull {
            view,
            planes: Planes::new(view),
            bound: Bound::new(view),
            keep,
        };
        let per_part = self.chunks.len().div_ceil(parts.len().max(1)).max(1);
        #[cfg(target_arch = "x86_64")]
        let wide = super::simd::WideLanes::detect();
        parts.par_iter_mut().enumerate().for_each(|(part, out)| {
            out.clear();
            let first = (part * per_part).min(self.chunks.len());
            let last = ((part + 1) * per_part).min(self.chunks.len());
            #[cfg(target_arch = "x86_64")]
            if let Some(wide) = wide {
                wide.run(VisiblePart {
                    scene: self,
                    cull: &cull,
                    chunks: first..last,
                    out,
                });
                return;
            }
            self.visible_part(&cull, first..last, out);
        });
    }

    /// [`ChunkedScene::visible_into`] for the chunks `chunks`, into `out`.
    #[inline(always)]
    fn visible_part(
        &self,
        cull: &ViewCull<'_>,
        chunks: std::ops::Range<usize>,
        out: &mut Vec<VisibleSplat>,
    ) {
        // Room for every member (untouched pages cost nothing; no growth by copying).
        out.reserve(chunks.len() * CHUNK);
        let mut pending = [0usize; LANES];
        let mut waiting = 0;
        for k in chunks {
            let chunk = &self.chunks[k];
            if cull.planes.culls(chunk) {
                continue;
            }
            let begin = k * CHUNK;
            let end = (begin + CHUNK).min(self.gaussians.len());
            // Members whose centre is not finite are left to the projection's own tests.
            let mut candidates = if chunk.radius.is_finite() {
                cull.bound
                    .may_reach(&self.gaussians[begin..end], &self.rho[begin..end])
            } else {
                u64::MAX >> (64 - (end - begin))
            };
            while candidates != 0 {
                let slot = begin + candidates.trailing_zeros() as usize;
                candidates &= candidates - 1;
                if cull
                    .keep
                    .is_some_and(|keep| !keep(self.index[slot] as usize))
                {
                    continue;
                }
                pending[waiting] = slot;
                waiting += 1;
                if waiting == LANES {
                    self.project_lanes(&pending, LANES, cull.view, out);
                    waiting = 0;
                }
            }
        }
        if waiting > 0 {
            // The idle lanes repeat a waiting Gaussian; their splats are not kept.
            for k in waiting..LANES {
                pending[k] = pending[0];
            }
            self.project_lanes(&pending, waiting, cull.view, out);
        }
    }

    /// Projects the Gaussians in `slots` and keeps the splats of the first `live`.
    #[inline(always)]
    fn project_lanes(
        &self,
        slots: &[usize; LANES],
        live: usize,
        view: &ViewTransform,
        out: &mut Vec<VisibleSplat>,
    ) {
        let mut projected = [None; LANES];
        lanes::project_and_reach(
            &slots.map(|s| self.gaussians[s]),
            slots.map(|s| self.index[s]),
            slots.map(|s| self.cutoff[s]),
            view,
            &mut projected,
        );
        out.extend(
            projected[..live]
                .iter()
                .flatten()
                .map(|(s, reach)| VisibleSplat::new(s, *reach)),
        );
    }

    /// How many chunks this view culls, of how many (for benchmarks and tests).
    pub fn culled_chunks(&self, view: &ViewTransform) -> (usize, usize) {
        let planes = Planes::new(view);
        let culled = self.chunks.par_iter().filter(|c| planes.culls(c)).count();
        (culled, self.chunks.len())
    }
}

/// [`ChunkedScene::visible_part`]'s call, for [`super::simd::WideLanes::run`] to compile for
/// AVX2.
#[cfg(target_arch = "x86_64")]
struct VisiblePart<'a> {
    scene: &'a ChunkedScene,
    cull: &'a ViewCull<'a>,
    chunks: std::ops::Range<usize>,
    out: &'a mut Vec<VisibleSplat>,
}

#[cfg(target_arch = "x86_64")]
impl super::simd::Avx2Code for VisiblePart<'_> {
    #[inline(always)]
    fn run(self) {
        self.scene.visible_part(self.cull, self.chunks, self.out);
    }
}

impl Chunk {
    fn of(members: &[GaussianRef]) -> Chunk {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let mut rho = 0.0f64;
        let mut finite = true;
        for g in members {
            let p = g.position.map(f64::from);
            let r = radius_factor(g.scale, g.rotation);
            finite &= p.iter().all(|v| v.is_finite()) && r.is_finite();
            rho = rho.max(r);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if !finite || members.is_empty() {
            return Chunk {
                centre: [0.0; 3],
                radius: f64::INFINITY,
                rho: f64::INFINITY,
            };
        }
        let centre: [f64; 3] = std::array::from_fn(|k| 0.5 * (lo[k] + hi[k]));
        let radius = members
            .iter()
            .map(|g| {
                let d: [f64; 3] = std::array::from_fn(|k| g.position[k] as f64 - centre[k]);
                d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
            })
            .fold(0.0f64, f64::max)
            .sqrt();
        // Rounding slack: relative to the sphere and to the coordinates' own size.
        let size = centre.iter().map(|v| v.abs()).fold(0.0f64, f64::max);
        Chunk {
            centre,
            radius: radius * (1.0 + 1e-9) + 1e-9 * (1.0 + size),
            rho,
        }
    }
}

/// A linear function of the world position, `a·p + b`.
#[derive(Debug, Clone, Copy)]
struct Linear {
    a: [f64; 3],
    b: f64,
    /// ‖a‖: the most the function changes per unit of distance.
    norm: f64,
    /// Σ|a_k|: with |b|, the size of the terms (for the rounding margin).
    abs_sum: f64,
}

impl Linear {
    fn new(a: [f64; 3], b: f64) -> Self {
        Linear {
            a,
            b,
            norm: (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt() * (1.0 + 1e-9),
            abs_sum: a[0].abs() + a[1].abs() + a[2].abs(),
        }
    }
    /// An upper bound of the largest value over a ball whose centre's coordinates are at most
    /// `size` in magnitude: the exact maximum, plus 10⁻⁹ of the terms' size for rounding.
    #[inline]
    fn max_over(&self, centre: &[f64; 3], radius: f64, size: f64) -> f64 {
        let at = self.a[0] * centre[0] + self.a[1] * centre[1] + self.a[2] * centre[2] + self.b;
        let terms = self.abs_sum * size + self.b.abs() + radius * self.norm;
        at + radius * self.norm + 1e-9 * terms
    }
}

/// What a view culls by: its chunk tests, its per-Gaussian bound and the caller's filter.
struct ViewCull<'a> {
    view: &'a ViewTransform,
    planes: Planes,
    bound: Bound,
    keep: Option<&'a (dyn Fn(usize) -> bool + Sync)>,
}

/// The view's culling tests for a chunk.
///
/// With t = W p + T the camera-space centre (z > 0; the others are behind the near plane) and
/// r ≤ A·ρ/z + B the bound of [`radius_bound`](super::project::radius_bound) (A = 3√jw_bound,
/// B = 3√(2·DILATION + √0.1) + 1, both padded), `mean_u + r ≤ 0` follows from
/// fx·x + (px + B)·z + A·ρ < 0, and `mean_u − r ≥ W` from
/// −fx·x − (px − B − W)·z + A·ρ < 0 (likewise for v): each a linear function of the world
/// position plus A·ρ, whose largest value over the chunk's sphere is bounded from its centre.
/// The padding (10⁻⁴ relative on A, 0.01 pixel on B) dwarfs the rounding of either side.
struct Planes {
    near: Linear,
    sides: [Linear; 4],
    a: f64,
}

impl Planes {
    fn new(view: &ViewTransform) -> Self {
        let w = &view.rotation;
        let t = &view.translation;
        let a = 3.0 * view.jw_bound.sqrt() * (1.0 + 1e-4);
        let b = 3.0 * (2.0 * DILATION + 0.1f64.sqrt() + 1e-6).sqrt() * (1.0 + 1e-4) + 1.01;
        let (width, height) = (view.grid.width as f64, view.grid.height as f64);
        // s·(f·row + c·z row): the combination for one side.
        let side = |s: f64, f: f64, row: usize, c: f64| {
            Linear::new(
                std::array::from_fn(|k| s * (f * w[row][k] + c * w[2][k])),
                s * (f * t[row] + c * t[2]),
            )
        };
        Planes {
            near: Linear::new(w[2], t[2]),
            sides: [
                side(1.0, view.fx, 0, view.px + b),
                side(-1.0, view.fx, 0, view.px - b - width),
                side(1.0, view.fy, 1, view.py + b),
                side(-1.0, view.fy, 1, view.py - b - height),
            ],
            a,
        }
    }

    /// Whether every Gaussian of the chunk is certainly culled by [`project`]. NaN compares
    /// false: such chunks are kept.
    #[inline]
    fn culls(&self, c: &Chunk) -> bool {
        if !(c.radius.is_finite() && c.rho.is_finite()) {
            return false;
        }
        let size = c.centre.iter().map(|v| v.abs()).fold(0.0f64, f64::max) + c.radius;
        if self.near.max_over(&c.centre, c.radius, size) < NEAR_PLANE {
            return true;
        }
        let spread = self.a * c.rho * (1.0 + 1e-9);
        self.sides
            .iter()
            .any(|s| s.max_over(&c.centre, c.radius, size) + spread < 0.0)
    }
}

/// [`certainly_off_screen`](super::project)'s test for many Gaussians at once, branch-free (which
/// Gaussians pass is unpredictable), in the form `d ≥ r` with d the centre's distance outside
/// the image: `(d − 1)² ≥ 9λ` instead of the square root. Like the test it stands for, it only
/// rejects Gaussians [`project`](super::project::project) culls: the near plane and opacity
/// tests are its own, and the bound is padded by 10⁻⁹ of the centre's coordinates on top of
/// its own slack, for the reciprocal of z taken here.
struct Bound {
    view: ViewTransform,
    width: f64,
    height: f64,
}

impl Bound {
    fn new(view: &ViewTransform) -> Self {
        Bound {
            view: *view,
            width: view.grid.width as f64,
            height: view.grid.height as f64,
        }
    }

    /// Bit k set: member k may be visible (≤ 64 members, all with finite centres).
    #[inline]
    fn may_reach(&self, members: &[GaussianRef], rho: &[f64]) -> u64 {
        let v = &self.view;
        let c0 = 2.0 * DILATION + 0.1f64.sqrt() + 1e-6;
        let mut mask = 0u64;
        for (k, (g, &rho)) in members.iter().zip(rho).enumerate() {
            let t = v.world_to_camera(g.position.map(f64::from));
            let z = t[2];
            let inv = 1.0 / z;
            let mean_u = v.fx * t[0] * inv + v.px;
            let mean_v = v.fy * t[1] * inv + v.py;
            let lambda = v.jw_bound * inv * inv * (rho * rho) * (1.0 + 1e-6) + c0;
            let outside = (-mean_u)
                .max(mean_u - self.width)
                .max(-mean_v)
                .max(mean_v - self.height);
            let d = outside - 1.0 - 1e-9 * (mean_u.abs() + mean_v.abs());
            let off = (d >= 0.0) & (d * d >= 9.0 * lambda * (1.0 + 1e-5));
            let pass = (z > NEAR_PLANE) & (g.opacity > 0.0) & !off;
            mask |= (pass as u64) << k;
        }
        mask
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::render::cpu::PreparedView;
    use crate::scene::Camera;

    /// Gaussians in a box around the origin, many large, elongated or faint; a few with a
    /// non-finite centre, scale or opacity, and clusters so that chunks are compact.
    fn scene(rng: &mut ChaCha8Rng, n: usize) -> Gaussians {
        let mut g = Gaussians::default();
        let centres: Vec<[f32; 3]> = (0..n / 200 + 1)
            .map(|_| std::array::from_fn(|_| rng.random_range(-6.0..6.0)))
            .collect();
        for i in 0..n {
            let c = centres[rng.random_range(0..centres.len())];
            let mut p: [f32; 3] = std::array::from_fn(|k| c[k] + rng.random_range(-0.4..0.4));
            let base: f32 = rng.random_range(-7.0..-2.0);
            let stretch: f32 = if rng.random_bool(0.1) {
                rng.random_range(0.0..2.5)
            } else {
                0.0
            };
            let mut scale = [base + stretch, base, base - stretch].map(f32::exp);
            let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-6);
            let mut opacity = 1.0 / (1.0 + (-rng.random_range(-7.0f32..7.0)).exp());
            match i % 4999 {
                1 => p[0] = f32::NAN,
                2 => p[2] = f32::INFINITY,
                3 => scale[1] = f32::INFINITY,
                4 => opacity = f32::NAN,
                5 => opacity = 0.0,
                _ => {}
            }
            g.positions.push(p);
            g.scales.push(scale);
            g.rotations.push(q.map(|v| v / norm));
            g.opacities.push(opacity);
        }
        g
    }

    #[test]
    fn chunked_views_equal_the_per_gaussian_views_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (mut culled, mut tested) = (0usize, 0usize);
        for round in 0..4 {
            let g = scene(&mut rng, 30_000);
            let chunked = ChunkedScene::new(&g);
            assert_eq!(chunked.len(), g.len());
            for shot in 0..12 {
                // Inside the cloud looking anywhere, and outside looking in or away.
                let eye: [f64; 3] = if shot % 3 == 0 {
                    std::array::from_fn(|_| rng.random_range(-14.0..14.0))
                } else {
                    std::array::from_fn(|_| rng.random_range(-5.0..5.0))
                };
                let target: [f64; 3] = std::array::from_fn(|_| rng.random_range(-8.0..8.0));
                let (w, h) = [(64, 48), (203, 117), (320, 240)][shot % 3];
                let focal = w as f64 * rng.random_range(0.6..2.0);
                let cam = Camera::look_at("c", eye, target, w, h, focal);
                let want = PreparedView::new(&g, &cam, None);
                let got = PreparedView::from_scene(&chunked, &cam, None);
                let same = |a: &PreparedView, b: &PreparedView| {
                    a.kernels == b.kernels
                        && a.tile_offsets == b.tile_offsets
                        && a.tile_entries == b.tile_entries
                        && a.entry_rects == b.entry_rects
                };
                assert!(same(&want, &got), "round {round} shot {shot}: views differ");
                // A subset, as the alpha render of a selection asks.
                let keep = |i: usize| i % 3 != 1;
                let want = PreparedView::new(&g, &cam, Some(&keep));
                let got = PreparedView::from_scene(&chunked, &cam, Some(&keep));
                assert!(
                    same(&want, &got),
                    "round {round} shot {shot}: subsets differ"
                );
                let (c, t) = chunked.culled_chunks(&ViewTransform::new(&cam));
                culled += c;
                tested += t;
            }
        }
        // The point of the chunks: most of them are skipped in these views, and some are not.
        assert!(
            culled * 3 > tested && culled < tested,
            "culled {culled} of {tested}"
        );
    }

    #[test]
    fn ties_in_depth_keep_index_order_whatever_the_chunk_order() {
        // Every Gaussian at the same depth: the order must be by index alone.
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let mut g = scene(&mut rng, 5000);
        for p in &mut g.positions {
            p[1] = 3.0;
        }
        let cam = Camera::look_at("c", [0.0, -12.0, 0.0], [0.0, 3.0, 0.0], 96, 64, 60.0);
        let chunked = ChunkedScene::new(&g);
        let want = PreparedView::new(&g, &cam, None);
        let got = PreparedView::from_scene(&chunked, &cam, None);
        assert!(want.kernels.len() > 100, "{} splats", want.kernels.len());
        assert!(want.kernels == got.kernels);
    }
}
