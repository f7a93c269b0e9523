//! [`project_prefiltered`](super::project::project_prefiltered) followed by
//! [`reach`](super::reach::reach), four Gaussians at once.
//!
//! Each lane performs the scalar code's f64 operations in the scalar code's order (Rust never
//! contracts a multiply and an add, and IEEE division, square root, `ceil` and `floor` are
//! exact whatever the register width), so each lane's splat and reach are the scalar ones bit
//! for bit: tested against them on hostile inputs. Only the branches differ: every lane runs
//! every step and a lane the scalar code would have left early is dropped at the end. Written
//! as plain array arithmetic so that the compiler can use 4-wide f64 vector instructions;
//! [`super::chunks`] runs it from code compiled for AVX2 where the CPU has it, and the same
//! code compiled for the baseline target elsewhere.

use std::ops::{Add, Div, Mul, Neg, Sub};

use super::project::{GaussianRef, Kernel, Splat, ViewTransform, DILATION, NEAR_PLANE, TILE};
use super::reach::PixelRect;

/// Gaussians per call.
pub const LANES: usize = 4;

/// Four f64, operated on lane by lane.
#[derive(Debug, Clone, Copy)]
struct V([f64; LANES]);

/// Four booleans, one per lane.
type Mask = [bool; LANES];

macro_rules! lanewise {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for V {
            type Output = V;
            #[inline(always)]
            fn $method(self, other: V) -> V {
                V(std::array::from_fn(|i| self.0[i] $op other.0[i]))
            }
        }
    };
}
lanewise!(Add, add, +);
lanewise!(Sub, sub, -);
lanewise!(Mul, mul, *);
lanewise!(Div, div, /);

impl Neg for V {
    type Output = V;
    #[inline(always)]
    fn neg(self) -> V {
        self.map(|x| -x)
    }
}

impl V {
    #[inline(always)]
    fn splat(x: f64) -> V {
        V([x; LANES])
    }
    #[inline(always)]
    fn of(f: impl Fn(usize) -> f64) -> V {
        V(std::array::from_fn(f))
    }
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> V {
        V(self.0.map(f))
    }
    #[inline(always)]
    fn zip(self, other: V, f: impl Fn(f64, f64) -> f64) -> V {
        V(std::array::from_fn(|i| f(self.0[i], other.0[i])))
    }
    #[inline(always)]
    fn test(self, f: impl Fn(f64) -> bool) -> Mask {
        self.0.map(f)
    }
    /// `f64::max` lane by lane (a NaN gives the other operand).
    #[inline(always)]
    fn max(self, other: V) -> V {
        self.zip(other, f64::max)
    }
}

#[inline(always)]
fn dot(a: &[V; 3], b: &[V; 3]) -> V {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
fn and(a: Mask, b: Mask) -> Mask {
    std::array::from_fn(|i| a[i] && b[i])
}

/// The splat and reach of each lane's Gaussian in `view`, where the scalar path keeps it (a
/// splat touching at least one tile), written into `out[lane]`; `None` where it is culled.
/// `cutoff[lane]` is the Gaussian's [`power_cutoff`](super::project::power_cutoff) and
/// `index[lane]` its index in the scene.
#[inline(always)]
pub fn project_and_reach(
    g: &[GaussianRef; LANES],
    index: [u32; LANES],
    cutoff: [f32; LANES],
    view: &ViewTransform,
    out: &mut [Option<(Splat, PixelRect)>; LANES],
) {
    let p: [V; 3] = std::array::from_fn(|k| V::of(|i| f64::from(g[i].position[k])));
    let r = &view.rotation;
    let tr = &view.translation;
    // ViewTransform::world_to_camera.
    let t: [V; 3] = std::array::from_fn(|row| {
        V::splat(r[row][0]) * p[0]
            + V::splat(r[row][1]) * p[1]
            + V::splat(r[row][2]) * p[2]
            + V::splat(tr[row])
    });
    let z = t[2];
    let opacity: [f32; LANES] = std::array::from_fn(|i| g[i].opacity);
    let mut keep: Mask = std::array::from_fn(|i| z.0[i] > NEAR_PLANE && opacity[i] > 0.0);
    let (fx, fy) = (V::splat(view.fx), V::splat(view.fy));
    let mean_u = fx * t[0] / z + V::splat(view.px);
    let mean_v = fy * t[1] / z + V::splat(view.py);

    let (lim_x, lim_y) = (view.lim_x, view.lim_y);
    let tx = (t[0] / z).map(|v| v.clamp(-lim_x, lim_x)) * z;
    let ty = (t[1] / z).map(|v| v.clamp(-lim_y, lim_y)) * z;
    let zero = V::splat(0.0);
    let j = [
        [fx / z, zero, -fx * tx / (z * z)],
        [zero, fy / z, -fy * ty / (z * z)],
    ];
    let w = &view.rotation;
    let jw: [[V; 3]; 2] = std::array::from_fn(|row| {
        std::array::from_fn(|c| {
            j[row][0] * V::splat(w[0][c])
                + j[row][1] * V::splat(w[1][c])
                + j[row][2] * V::splat(w[2][c])
        })
    });

    // covariance_3d.
    let q: [V; 4] = std::array::from_fn(|k| V::of(|i| f64::from(g[i].rotation[k])));
    let [qw, qx, qy, qz] = q;
    let one = V::splat(1.0);
    let two = V::splat(2.0);
    let rot = [
        [
            one - two * (qy * qy + qz * qz),
            two * (qx * qy - qw * qz),
            two * (qx * qz + qw * qy),
        ],
        [
            two * (qx * qy + qw * qz),
            one - two * (qx * qx + qz * qz),
            two * (qy * qz - qw * qx),
        ],
        [
            two * (qx * qz - qw * qy),
            two * (qy * qz + qw * qx),
            one - two * (qx * qx + qy * qy),
        ],
    ];
    let s: [V; 3] = std::array::from_fn(|k| V::of(|i| f64::from(g[i].scale[k])));
    let m: [[V; 3]; 3] = std::array::from_fn(|row| std::array::from_fn(|c| rot[row][c] * s[c]));
    let s00 = dot(&m[0], &m[0]);
    let s01 = dot(&m[0], &m[1]);
    let s02 = dot(&m[0], &m[2]);
    let s11 = dot(&m[1], &m[1]);
    let s12 = dot(&m[1], &m[2]);
    let s22 = dot(&m[2], &m[2]);
    let sigma = [[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]];

    let ts: [[V; 3]; 2] = std::array::from_fn(|row| {
        std::array::from_fn(|c| {
            jw[row][0] * sigma[0][c] + jw[row][1] * sigma[1][c] + jw[row][2] * sigma[2][c]
        })
    });
    let a = dot(&ts[0], &jw[0]) + V::splat(DILATION);
    let b = dot(&ts[0], &jw[1]);
    let c = dot(&ts[1], &jw[1]) + V::splat(DILATION);
    let det = a * c - b * b;
    keep = and(keep, det.test(|d| d > 0.0));
    let conic = [c / det, -b / det, a / det];
    let mid = V::splat(0.5) * (a + c);
    let root = (mid * mid - det).max(V::splat(0.1)).map(f64::sqrt);
    let lambda1 = mid + root;
    let lambda2 = mid - root;
    let radius = (V::splat(3.0) * lambda1.max(lambda2).map(f64::sqrt)).map(f64::ceil);
    keep = and(keep, radius.test(f64::is_finite));
    keep = and(keep, mean_u.test(f64::is_finite));
    keep = and(keep, mean_v.test(f64::is_finite));

    let grid = view.grid;
    let (width, height) = (grid.width as f64, grid.height as f64);
    for i in 0..LANES {
        let (u, v, rad) = (mean_u.0[i], mean_v.0[i], radius.0[i]);
        keep[i] &= !(u + rad <= 0.0 || u - rad >= width || v + rad <= 0.0 || v - rad >= height);
    }
    let tile = V::splat(TILE as f64);
    let lo_u = (mean_u - radius) / tile;
    let lo_v = (mean_v - radius) / tile;
    let hi_u = (mean_u + radius + tile - one) / tile;
    let hi_v = (mean_v + radius + tile - one) / tile;

    // The kernel as the scalar path stores it, then `reach` from those f32 values.
    let conic32: [[f32; 3]; LANES] = std::array::from_fn(|i| conic.map(|v| v.0[i] as f32));
    let mean32: [[f32; 2]; LANES] =
        std::array::from_fn(|i| [mean_u.0[i] as f32, mean_v.0[i] as f32]);
    let clamp = |v: f64, hi: u32| -> u32 { (v as i64).clamp(0, hi as i64) as u32 };
    let splats: [Splat; LANES] = std::array::from_fn(|i| Splat {
        kernel: Kernel {
            mean: mean32[i],
            conic: conic32[i],
            opacity: opacity[i],
            power_cutoff: cutoff[i],
            index: index[i],
        },
        depth: z.0[i] as f32,
        radius: radius.0[i] as u32,
        tile_min: [
            clamp(lo_u.0[i], grid.tiles_x),
            clamp(lo_v.0[i], grid.tiles_y),
        ],
        tile_max: [
            clamp(hi_u.0[i], grid.tiles_x),
            clamp(hi_v.0[i], grid.tiles_y),
        ],
    });
    for (i, s) in splats.iter().enumerate() {
        keep[i] &= s.tile_count() > 0;
    }

    // reach.
    let full: [PixelRect; LANES] = std::array::from_fn(|i| {
        let s = &splats[i];
        PixelRect {
            x0: s.tile_min[0] * TILE,
            y0: s.tile_min[1] * TILE,
            x1: (s.tile_max[0] * TILE).min(grid.width),
            y1: (s.tile_max[1] * TILE).min(grid.height),
        }
    });
    let ka = V::of(|i| f64::from(conic32[i][0]));
    let kb = V::of(|i| f64::from(conic32[i][1]));
    let kc = V::of(|i| f64::from(conic32[i][2]));
    let kcut = V::of(|i| f64::from(cutoff[i]));
    let mut bounded: Mask =
        std::array::from_fn(|i| kcut.0[i] < 0.0 && ka.0[i] > 0.0 && kc.0[i] > 0.0);
    let kdet = ka * kc - kb * kb;
    bounded = and(bounded, kdet.test(|d| d > 0.0));
    let inv_det = one / kdet;
    let kappa = V::splat(4.0) * ka * kc * inv_det;
    bounded = and(bounded, kappa.test(|k| k <= 1e4));
    let level = V::splat(-2.0) * kcut * (one + V::splat(64.0 * f64::from(f32::EPSILON)) * kappa);
    let pad = V::splat(1.0 + 1e-6);
    let hx = (level * kc * inv_det).map(f64::sqrt) * pad + V::splat(1e-3);
    let hy = (level * ka * inv_det).map(f64::sqrt) * pad + V::splat(1e-3);
    let mx = V::of(|i| f64::from(mean32[i][0]));
    let my = V::of(|i| f64::from(mean32[i][1]));
    let (x_lo, x_hi) = (mx - hx, mx + hx);
    let (y_lo, y_hi) = (my - hy, my + hy);
    let (x_first, x_end) = (x_lo.map(f64::ceil), x_hi.map(f64::floor) + one);
    let (y_first, y_end) = (y_lo.map(f64::ceil), y_hi.map(f64::floor) + one);
    let finite = |lo: V, hi: V| -> Mask {
        std::array::from_fn(|i| lo.0[i].is_finite() && hi.0[i].is_finite())
    };
    bounded = and(bounded, and(finite(x_lo, x_hi), finite(y_lo, y_hi)));
    // `reach`'s span: pixel centres in [first, end), clamped to the tiles' pixels.
    let span = |first: f64, end: f64, lo: u32, hi: u32| -> (u32, u32) {
        let first = first.max(lo as f64).min(hi as f64) as u32;
        let end = end.max(lo as f64).min(hi as f64) as u32;
        (first, end.max(first))
    };
    for (i, slot) in out.iter_mut().enumerate() {
        *slot = keep[i].then(|| {
            let f = full[i];
            let rect = if bounded[i] {
                let (x0, x1) = span(x_first.0[i], x_end.0[i], f.x0, f.x1);
                let (y0, y1) = span(y_first.0[i], y_end.0[i], f.y0, f.y1);
                PixelRect { x0, y0, x1, y1 }
            } else {
                f
            };
            (splats[i], rect)
        });
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::render::project::{power_cutoff, project_prefiltered};
    use crate::render::reach::reach;
    use crate::scene::Camera;

    /// `ordinary`, or now and then an extreme or non-finite value.
    fn pick(rng: &mut ChaCha8Rng, ordinary: f32) -> f32 {
        match rng.random_range(0..40) {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => f32::NEG_INFINITY,
            3 => 0.0,
            4 => -0.0,
            5 => 1e30,
            6 => 1e-30,
            7 => f32::MIN_POSITIVE / 4.0,
            _ => ordinary,
        }
    }

    /// A Gaussian from a mix of ordinary, extreme and non-finite values.
    fn hostile(rng: &mut ChaCha8Rng) -> GaussianRef {
        let value = |rng: &mut ChaCha8Rng, lo: f32, hi: f32| {
            let v = rng.random_range(lo..hi);
            pick(rng, v)
        };
        let position = [0; 3].map(|_| value(rng, -6.0, 6.0));
        let size = rng.random_range(-9.0f32..1.5).exp();
        let scale = [0.2, 0.2, 0.01].map(|lo| value(rng, lo, 1.0) * size);
        let rotation = [0; 4].map(|_| value(rng, -1.0, 1.0));
        let opacity = value(rng, -0.1, 1.0);
        GaussianRef {
            position,
            scale,
            rotation,
            opacity,
        }
    }

    fn camera(rng: &mut ChaCha8Rng) -> Camera {
        let (w, h) = (rng.random_range(1..700), rng.random_range(1..500));
        let f = rng.random_range(0.3..2.0) * w as f64;
        let angle: f64 = rng.random_range(-3.2..3.2);
        let (s, c) = angle.sin_cos();
        Camera {
            name: "v".into(),
            width: w,
            height: h,
            fx: f,
            fy: f * rng.random_range(0.8..1.25),
            cx: w as f64 * rng.random_range(0.3..0.7),
            cy: h as f64 * rng.random_range(0.3..0.7),
            rotation: [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]],
            translation: [
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(0.0..8.0),
            ],
        }
    }

    /// The bits of everything a kept splat and its reach hold.
    fn bits(v: &Option<(Splat, PixelRect)>) -> Option<Vec<u32>> {
        v.map(|(s, r)| {
            let k = &s.kernel;
            vec![
                k.mean[0].to_bits(),
                k.mean[1].to_bits(),
                k.conic[0].to_bits(),
                k.conic[1].to_bits(),
                k.conic[2].to_bits(),
                k.opacity.to_bits(),
                k.power_cutoff.to_bits(),
                k.index,
                s.depth.to_bits(),
                s.radius,
                s.tile_min[0],
                s.tile_min[1],
                s.tile_max[0],
                s.tile_max[1],
                r.x0,
                r.y0,
                r.x1,
                r.y1,
            ]
        })
    }

    #[test]
    fn lanes_equal_the_scalar_projection_and_reach_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let (mut kept, mut compared) = (0usize, 0usize);
        for _ in 0..300 {
            let cam = camera(&mut rng);
            let view = ViewTransform::new(&cam);
            for _ in 0..200 {
                let g: [GaussianRef; LANES] = std::array::from_fn(|_| hostile(&mut rng));
                let index: [u32; LANES] = std::array::from_fn(|_| rng.random());
                let cutoff: [f32; LANES] = std::array::from_fn(|i| power_cutoff(g[i].opacity));
                let mut out = [None; LANES];
                project_and_reach(&g, index, cutoff, &view, &mut out);
                for i in 0..LANES {
                    let want = project_prefiltered(g[i], index[i], &view, cutoff[i])
                        .filter(|s| s.tile_count() > 0)
                        .map(|s| (s, reach(&s, &view.grid)));
                    assert_eq!(bits(&out[i]), bits(&want), "lane {i} of {g:?} in {cam:?}");
                    kept += usize::from(want.is_some());
                    compared += 1;
                }
            }
        }
        // The inputs must exercise both outcomes.
        assert!(
            kept > compared / 20 && kept < compared / 2,
            "{kept} of {compared} kept"
        );
    }
}
