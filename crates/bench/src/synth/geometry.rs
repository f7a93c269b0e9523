//! Analytic primitives of the synthetic scenes: ray casting (for masks and GT, independent of
//! the Gaussians) and area-weighted surface sampling (for the Gaussians).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub type V3 = [f64; 3];

pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub fn normalize(a: V3) -> V3 {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        a
    }
}

/// A primitive's shape. Boxes are rotated about z by `yaw`; cylinders stand along z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Box {
        centre: V3,
        half: V3,
        yaw: f64,
    },
    /// An axis-aligned ellipsoid (a sphere when the radii are equal).
    Ellipsoid {
        centre: V3,
        radii: V3,
    },
    Cylinder {
        base: V3,
        radius: f64,
        height: f64,
    },
}

/// A primitive belongs to an object and one of its parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    pub shape: Shape,
    pub object: u32,
    pub part: u32,
    /// Whether the underside is sampled (false for things resting on a surface: a trained
    /// 3DGS has no Gaussians where no camera looks).
    pub sample_bottom: bool,
}

/// The nearest hit of a ray: distance, object and part.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub object: u32,
    pub part: u32,
}

fn yaw_rot(v: V3, yaw: f64) -> V3 {
    let (s, c) = yaw.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
}

impl Shape {
    /// Bounding sphere (centre, radius) for a quick rejection.
    pub fn bounds(&self) -> (V3, f64) {
        match *self {
            Shape::Box { centre, half, .. } => (centre, dot(half, half).sqrt()),
            Shape::Ellipsoid { centre, radii } => (centre, radii[0].max(radii[1]).max(radii[2])),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (
                add(base, [0.0, 0.0, height / 2.0]),
                (radius * radius + height * height / 4.0).sqrt(),
            ),
        }
    }

    /// Smallest t > 1e-6 where the ray o + t·d enters the shape.
    pub fn intersect(&self, o: V3, d: V3) -> Option<f64> {
        let (c, r) = self.bounds();
        let oc = sub(o, c);
        let b = dot(oc, d);
        if dot(oc, oc) - b * b > r * r * 1.0001 + 1e-9 {
            return None;
        }
        match *self {
            Shape::Box { centre, half, yaw } => {
                let lo = yaw_rot(sub(o, centre), -yaw);
                let ld = yaw_rot(d, -yaw);
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                for k in 0..3 {
                    if ld[k].abs() < 1e-12 {
                        if lo[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let a = (-half[k] - lo[k]) / ld[k];
                    let b = (half[k] - lo[k]) / ld[k];
                    t0 = t0.max(a.min(b));
                    t1 = t1.min(a.max(b));
                }
                first_positive(t0, t1)
            }
            Shape::Ellipsoid { centre, radii } => {
                let lo = [
                    (o[0] - centre[0]) / radii[0],
                    (o[1] - centre[1]) / radii[1],
                    (o[2] - centre[2]) / radii[2],
                ];
                let ld = [d[0] / radii[0], d[1] / radii[1], d[2] / radii[2]];
                let a = dot(ld, ld);
                let b = dot(lo, ld);
                let cc = dot(lo, lo) - 1.0;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                first_positive((-b - s) / a, (-b + s) / a)
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let lo = sub(o, base);
                // Slab in z, infinite cylinder in xy: intersect both intervals.
                let (mut t0, mut t1) = if d[2].abs() < 1e-12 {
                    if lo[2] < 0.0 || lo[2] > height {
                        return None;
                    }
                    (f64::NEG_INFINITY, f64::INFINITY)
                } else {
                    let a = -lo[2] / d[2];
                    let b = (height - lo[2]) / d[2];
                    (a.min(b), a.max(b))
                };
                let a = d[0] * d[0] + d[1] * d[1];
                let b = lo[0] * d[0] + lo[1] * d[1];
                let cc = lo[0] * lo[0] + lo[1] * lo[1] - radius * radius;
                if a < 1e-12 {
                    if cc > 0.0 {
                        return None;
                    }
                } else {
                    let disc = b * b - a * cc;
                    if disc < 0.0 {
                        return None;
                    }
                    let s = disc.sqrt();
                    t0 = t0.max((-b - s) / a);
                    t1 = t1.min((-b + s) / a);
                }
                first_positive(t0, t1)
            }
        }
    }

    /// Surface area of the sampled faces.
    pub fn area(&self, bottom: bool) -> f64 {
        match *self {
            Shape::Box { half, .. } => {
                let [x, y, z] = half.map(|h| 2.0 * h);
                2.0 * (x * z + y * z) + x * y * if bottom { 2.0 } else { 1.0 }
            }
            Shape::Ellipsoid { radii, .. } => {
                // Knud Thomsen's approximation.
                let p = 1.6075;
                let [a, b, c] = radii.map(|r| r.powf(p));
                4.0 * std::f64::consts::PI * ((a * b + a * c + b * c) / 3.0).powf(1.0 / p)
            }
            Shape::Cylinder { radius, height, .. } => {
                let cap = std::f64::consts::PI * radius * radius;
                std::f64::consts::TAU * radius * height + cap * if bottom { 2.0 } else { 1.0 }
            }
        }
    }

    /// A uniformly random point on the sampled surface and its outward normal.
    pub fn sample(&self, rng: &mut ChaCha8Rng, bottom: bool) -> (V3, V3) {
        match *self {
            Shape::Box { centre, half, yaw } => {
                let [hx, hy, hz] = half;
                // Faces: ±x (area hy·hz), ±y (hx·hz), +z, −z (hx·hy).
                let faces = [
                    ([1.0, 0.0, 0.0], hy * hz),
                    ([-1.0, 0.0, 0.0], hy * hz),
                    ([0.0, 1.0, 0.0], hx * hz),
                    ([0.0, -1.0, 0.0], hx * hz),
                    ([0.0, 0.0, 1.0], hx * hy),
                    ([0.0, 0.0, -1.0], if bottom { hx * hy } else { 0.0 }),
                ];
                let total: f64 = faces.iter().map(|f| f.1).sum();
                let mut pick = rng.random_range(0.0..total);
                let mut normal = faces[4].0;
                for (n, a) in faces {
                    if pick < a {
                        normal = n;
                        break;
                    }
                    pick -= a;
                }
                let mut p = [
                    rng.random_range(-hx..hx),
                    rng.random_range(-hy..hy),
                    rng.random_range(-hz..hz),
                ];
                for k in 0..3 {
                    if normal[k] != 0.0 {
                        p[k] = normal[k] * half[k];
                    }
                }
                (add(centre, yaw_rot(p, yaw)), yaw_rot(normal, yaw))
            }
            Shape::Ellipsoid { centre, radii } => {
                // Mapping the unit sphere onto the ellipsoid scales the area element by
                // abc·|n/r|; rejecting on it keeps the density uniform.
                let rmin = radii[0].min(radii[1]).min(radii[2]);
                loop {
                    let n = unit(rng);
                    let g = [n[0] / radii[0], n[1] / radii[1], n[2] / radii[2]];
                    if rng.random_range(0.0..1.0) <= dot(g, g).sqrt() * rmin {
                        let p = [n[0] * radii[0], n[1] * radii[1], n[2] * radii[2]];
                        return (add(centre, p), normalize(g));
                    }
                }
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let side = std::f64::consts::TAU * radius * height;
                let cap = std::f64::consts::PI * radius * radius;
                let total = side + cap * if bottom { 2.0 } else { 1.0 };
                let pick = rng.random_range(0.0..total);
                if pick < side {
                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                    let n = [a.cos(), a.sin(), 0.0];
                    (
                        add(
                            base,
                            [radius * n[0], radius * n[1], rng.random_range(0.0..height)],
                        ),
                        n,
                    )
                } else {
                    let top = pick < side + cap;
                    let r = radius * rng.random_range(0.0f64..1.0).sqrt();
                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                    let z = if top { height } else { 0.0 };
                    (
                        add(base, [r * a.cos(), r * a.sin(), z]),
                        [0.0, 0.0, if top { 1.0 } else { -1.0 }],
                    )
                }
            }
        }
    }
}

fn first_positive(t0: f64, t1: f64) -> Option<f64> {
    if t1 < t0 || t1 <= 1e-6 {
        None
    } else if t0 > 1e-6 {
        Some(t0)
    } else {
        Some(t1)
    }
}

/// A uniformly random unit vector.
pub fn unit(rng: &mut ChaCha8Rng) -> V3 {
    loop {
        let v = [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ];
        let n = dot(v, v);
        if n > 1e-4 && n <= 1.0 {
            return scale(v, 1.0 / n.sqrt());
        }
    }
}

/// Nearest hit among `prims` (None where the ray escapes).
pub fn cast(prims: &[Primitive], o: V3, d: V3) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    for p in prims {
        if let Some(t) = p.shape.intersect(o, d) {
            if best.is_none_or(|b| t < b.t) {
                best = Some(Hit {
                    t,
                    object: p.object,
                    part: p.part,
                });
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_the_expected_faces() {
        let b = Shape::Box {
            centre: [0.0, 0.0, 0.0],
            half: [1.0, 2.0, 3.0],
            yaw: 0.0,
        };
        assert!((b.intersect([-5.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap() - 4.0).abs() < 1e-9);
        assert!(b.intersect([-5.0, 2.5, 0.0], [1.0, 0.0, 0.0]).is_none());
        let s = Shape::Ellipsoid {
            centre: [0.0, 0.0, 1.0],
            radii: [0.5; 3],
        };
        assert!((s.intersect([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]).unwrap() - 3.5).abs() < 1e-9);
        let c = Shape::Cylinder {
            base: [0.0, 0.0, 0.0],
            radius: 1.0,
            height: 2.0,
        };
        assert!((c.intersect([0.0, 0.0, 5.0], [0.0, 0.0, -1.0]).unwrap() - 3.0).abs() < 1e-9);
        assert!((c.intersect([-3.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 2.0).abs() < 1e-9);
        assert!(c.intersect([-3.0, 0.0, 2.5], [1.0, 0.0, 0.0]).is_none());
        // Rotated box: 45° yaw puts a corner on the x axis at √2.
        let r = Shape::Box {
            centre: [0.0; 3],
            half: [1.0, 1.0, 1.0],
            yaw: std::f64::consts::FRAC_PI_4,
        };
        assert!(
            (r.intersect([-5.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap() - (5.0 - 2f64.sqrt())).abs()
                < 1e-9
        );
    }

    #[test]
    fn samples_lie_on_the_surface() {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let shapes = [
            Shape::Box {
                centre: [1.0, 2.0, 0.5],
                half: [0.3, 0.2, 0.5],
                yaw: 0.7,
            },
            Shape::Ellipsoid {
                centre: [0.0, 0.0, 1.0],
                radii: [0.4, 0.2, 0.3],
            },
            Shape::Cylinder {
                base: [0.0, 1.0, 0.0],
                radius: 0.1,
                height: 1.2,
            },
        ];
        for s in shapes {
            for _ in 0..200 {
                let (p, n) = s.sample(&mut rng, false);
                // Stepping outward along the normal and casting back lands on the point.
                let o = add(p, scale(n, 0.05));
                let t = s.intersect(o, scale(n, -1.0)).unwrap();
                assert!((t - 0.05).abs() < 1e-6, "{s:?}: {t}");
                if !matches!(s, Shape::Ellipsoid { .. }) {
                    assert!(n[2] > -0.999, "bottom faces are not sampled");
                }
            }
        }
    }
}
