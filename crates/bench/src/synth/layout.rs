//! The indoor scene of a synthetic benchmark: a room, furniture built from parts, small objects
//! on the tables (some repeated, some confusable), thin structures, and the camera walk.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::geometry::{Primitive, Shape, V3};
use lightsplat_core::scene::Camera;

/// An object of the scene (what ground truth refers to).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthObject {
    pub id: u32,
    pub class: String,
    /// The object it stands on (SAM often merges the two), if any.
    pub support: Option<u32>,
    /// Names of its parts (index = part id); SAM sometimes splits an object into them.
    pub parts: Vec<String>,
    /// Small objects get denser Gaussians, as a trained 3DGS gives textured small things.
    #[serde(skip)]
    pub small: bool,
}

#[derive(Debug, Clone)]
pub struct Layout {
    pub objects: Vec<SynthObject>,
    pub primitives: Vec<Primitive>,
    /// Room half extents (x, y) and height.
    pub half: [f64; 2],
    pub height: f64,
}

/// How many of each thing a preset asks for.
#[derive(Debug, Clone, Copy)]
pub struct Furnishing {
    pub tables: usize,
    pub chairs: usize,
    pub small_objects: usize,
    pub room: [f64; 2],
}

struct Builder {
    objects: Vec<SynthObject>,
    primitives: Vec<Primitive>,
}

impl Builder {
    fn object(&mut self, class: &str, support: Option<u32>, parts: &[&str], small: bool) -> u32 {
        let id = self.objects.len() as u32;
        self.objects.push(SynthObject {
            id,
            class: class.into(),
            support,
            parts: parts.iter().map(|p| p.to_string()).collect(),
            small,
        });
        id
    }
    fn prim(&mut self, object: u32, part: u32, shape: Shape, bottom: bool) {
        self.primitives.push(Primitive {
            shape,
            object,
            part,
            sample_bottom: bottom,
        });
    }
}

fn bx(centre: V3, half: V3, yaw: f64) -> Shape {
    Shape::Box { centre, half, yaw }
}

/// Small-object classes: (class, parts). "green apple" is confusable with "apple" on purpose.
const SMALL: &[(&str, &[&str])] = &[
    ("apple", &["apple"]),
    ("green apple", &["green apple"]),
    ("cup", &["cup", "handle"]),
    ("book", &["book"]),
    ("bottle", &["bottle", "cap"]),
    ("bowl", &["bowl"]),
    ("keyboard", &["keyboard"]),
    ("monitor", &["screen", "stand"]),
    ("teddy bear", &["body", "head"]),
    ("camera", &["body", "lens"]),
];

/// Furniture and room classes with their parts, as `build` names them.
const FURNITURE: &[(&str, &[&str])] = &[
    ("floor", &["floor"]),
    ("wall", &["wall"]),
    ("door", &["panel", "handle"]),
    ("table", &["top", "leg"]),
    ("chair", &["seat", "back", "leg"]),
    ("sofa", &["seat", "back", "arm"]),
    ("cabinet", &["body", "door"]),
    ("lamp", &["shade", "pole", "base"]),
    ("potted plant", &["pot", "leaves"]),
];

/// Every class and part name a synthetic room can contain (the feature space embeds them all,
/// so its mean text direction does not depend on which objects one seed draws).
pub fn vocabulary() -> Vec<String> {
    let mut names: Vec<String> = FURNITURE
        .iter()
        .chain(SMALL)
        .flat_map(|(class, parts)| std::iter::once(*class).chain(parts.iter().copied()))
        .map(String::from)
        .collect();
    names.sort();
    names.dedup();
    names
}

impl Furnishing {
    /// Refuses what cannot be built: chairs and small objects stand at (or on) tables, and the
    /// room must have an area.
    pub fn check(&self) -> Result<(), String> {
        if self.tables == 0 && (self.chairs > 0 || self.small_objects > 0) {
            return Err(format!(
                "{} chairs and {} small objects need at least one table to stand at (tables: 0)",
                self.chairs, self.small_objects
            ));
        }
        if !self.room.iter().all(|v| v.is_finite() && *v >= 2.0) {
            return Err(format!(
                "the room must be at least 2 m on each side, got {:?}",
                self.room
            ));
        }
        Ok(())
    }
}

/// Builds the room for `f`, deterministically from `rng`.
pub fn build(f: &Furnishing, rng: &mut ChaCha8Rng) -> Result<Layout, String> {
    f.check()?;
    let mut b = Builder {
        objects: vec![],
        primitives: vec![],
    };
    let [hx, hy] = [f.room[0] / 2.0, f.room[1] / 2.0];
    let h = 2.6;
    let floor = b.object("floor", None, &["floor"], false);
    b.prim(floor, 0, bx([0.0, 0.0, -0.05], [hx, hy, 0.05], 0.0), false);
    for (c, half) in [
        ([hx + 0.05, 0.0, h / 2.0], [0.05, hy, h / 2.0]),
        ([-hx - 0.05, 0.0, h / 2.0], [0.05, hy, h / 2.0]),
        ([0.0, hy + 0.05, h / 2.0], [hx, 0.05, h / 2.0]),
        ([0.0, -hy - 0.05, h / 2.0], [hx, 0.05, h / 2.0]),
    ] {
        let w = b.object("wall", None, &["wall"], false);
        b.prim(w, 0, bx(c, half, 0.0), false);
    }
    let door = b.object("door", None, &["panel", "handle"], false);
    b.prim(
        door,
        0,
        bx([hx * 0.4, hy - 0.02, 1.0], [0.45, 0.03, 1.0], 0.0),
        false,
    );
    b.prim(
        door,
        1,
        Shape::Ellipsoid {
            centre: [hx * 0.4 + 0.33, hy - 0.07, 1.0],
            radii: [0.03; 3],
        },
        true,
    );

    // Tables spread over the room; small objects go on their tops.
    let mut tops = Vec::new();
    for t in 0..f.tables {
        let a = t as f64 / f.tables as f64 * std::f64::consts::TAU + 0.4;
        let c = [0.45 * hx * a.cos(), 0.45 * hy * a.sin()];
        let (tw, td, th) = (
            rng.random_range(0.45..0.6),
            rng.random_range(0.35..0.45),
            0.72,
        );
        let yaw = rng.random_range(-0.3..0.3);
        let id = b.object("table", None, &["top", "leg"], false);
        b.prim(
            id,
            0,
            bx([c[0], c[1], th - 0.02], [tw, td, 0.02], yaw),
            true,
        );
        let (s, co) = yaw.sin_cos();
        for (lx, ly) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let (ox, oy) = (lx * (tw - 0.05), ly * (td - 0.05));
            let base = [c[0] + co * ox - s * oy, c[1] + s * ox + co * oy, 0.0];
            b.prim(
                id,
                1,
                Shape::Cylinder {
                    base,
                    radius: 0.025,
                    height: th - 0.04,
                },
                false,
            );
        }
        tops.push((id, c, tw, td, yaw, th));
    }
    // Chairs beside the tables.
    for k in 0..f.chairs {
        let (_, c, tw, _, yaw, _) = tops[k % tops.len().max(1)];
        let side = if k % 2 == 0 { 1.0 } else { -1.0 };
        let (s, co) = yaw.sin_cos();
        let off = side * (tw + 0.35);
        let cc = [c[0] + co * off, c[1] + s * off];
        let id = b.object("chair", None, &["seat", "back", "leg"], false);
        b.prim(
            id,
            0,
            bx([cc[0], cc[1], 0.45], [0.22, 0.22, 0.03], yaw),
            true,
        );
        let back = [cc[0] + co * side * 0.2, cc[1] + s * side * 0.2, 0.72];
        b.prim(id, 1, bx(back, [0.02, 0.22, 0.25], yaw), true);
        for (lx, ly) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let (ox, oy) = (lx * 0.18, ly * 0.18);
            let base = [cc[0] + co * ox - s * oy, cc[1] + s * ox + co * oy, 0.0];
            b.prim(
                id,
                2,
                Shape::Cylinder {
                    base,
                    radius: 0.018,
                    height: 0.42,
                },
                false,
            );
        }
    }
    // Along the walls: sofa, cabinet, lamp (thin pole), potted plant.
    let sofa = b.object("sofa", None, &["seat", "back", "arm"], false);
    let sy = -hy + 0.45;
    b.prim(sofa, 0, bx([0.0, sy, 0.22], [0.9, 0.4, 0.22], 0.0), false);
    b.prim(
        sofa,
        1,
        bx([0.0, sy - 0.32, 0.6], [0.9, 0.08, 0.35], 0.0),
        false,
    );
    for x in [-0.95, 0.95] {
        b.prim(sofa, 2, bx([x, sy, 0.35], [0.08, 0.4, 0.35], 0.0), false);
    }
    let cab = b.object("cabinet", None, &["body", "door"], false);
    b.prim(
        cab,
        0,
        bx([-hx + 0.3, hy * 0.3, 0.5], [0.25, 0.45, 0.5], 0.0),
        false,
    );
    b.prim(
        cab,
        1,
        bx([-hx + 0.56, hy * 0.3 - 0.22, 0.5], [0.01, 0.21, 0.45], 0.0),
        false,
    );
    b.prim(
        cab,
        1,
        bx([-hx + 0.56, hy * 0.3 + 0.22, 0.5], [0.01, 0.21, 0.45], 0.0),
        false,
    );
    let lamp = b.object("lamp", None, &["shade", "pole", "base"], false);
    let lc = [hx - 0.35, -hy + 0.35];
    b.prim(
        lamp,
        0,
        Shape::Cylinder {
            base: [lc[0], lc[1], 1.35],
            radius: 0.18,
            height: 0.25,
        },
        true,
    );
    b.prim(
        lamp,
        1,
        Shape::Cylinder {
            base: [lc[0], lc[1], 0.03],
            radius: 0.012,
            height: 1.32,
        },
        false,
    );
    b.prim(
        lamp,
        2,
        Shape::Cylinder {
            base: [lc[0], lc[1], 0.0],
            radius: 0.14,
            height: 0.03,
        },
        false,
    );
    let plant = b.object("potted plant", None, &["pot", "leaves"], false);
    let pc = [-hx + 0.35, -hy + 0.35];
    b.prim(
        plant,
        0,
        Shape::Cylinder {
            base: [pc[0], pc[1], 0.0],
            radius: 0.14,
            height: 0.3,
        },
        false,
    );
    b.prim(
        plant,
        1,
        Shape::Ellipsoid {
            centre: [pc[0], pc[1], 0.55],
            radii: [0.25, 0.25, 0.3],
        },
        true,
    );

    // Small objects on the table tops, without overlapping; the first few classes repeat.
    let mut placed: Vec<(usize, [f64; 2], f64)> = Vec::new();
    for k in 0..f.small_objects {
        let (class, parts) = SMALL[if k < SMALL.len() { k } else { k % 3 }];
        let radius = match class {
            "keyboard" => 0.2,
            "monitor" => 0.22,
            "book" => 0.12,
            "bowl" => 0.09,
            _ => 0.06,
        };
        let mut spot = None;
        for _ in 0..200 {
            let t = rng.random_range(0..tops.len().max(1));
            let (_, c, tw, td, yaw, _) = tops[t];
            let (u, v) = (
                rng.random_range(-tw + radius..tw - radius),
                rng.random_range(-td + radius..td - radius),
            );
            let (s, co) = yaw.sin_cos();
            let p = [c[0] + co * u - s * v, c[1] + s * u + co * v];
            if placed.iter().all(|(tt, q, r)| {
                *tt != t
                    || ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() > r + radius + 0.01
            }) {
                spot = Some((t, p, yaw));
                break;
            }
        }
        let Some((t, p, yaw)) = spot else { continue };
        placed.push((t, p, radius));
        let (table, _, _, _, _, th) = tops[t];
        let z = th;
        let id = b.object(class, Some(table), parts, true);
        match class {
            "apple" | "green apple" => {
                let r = rng.random_range(0.035..0.045);
                b.prim(
                    id,
                    0,
                    Shape::Ellipsoid {
                        centre: [p[0], p[1], z + r],
                        radii: [r, r, r * 0.92],
                    },
                    true,
                )
            }
            "cup" => {
                b.prim(
                    id,
                    0,
                    Shape::Cylinder {
                        base: [p[0], p[1], z],
                        radius: 0.04,
                        height: 0.09,
                    },
                    false,
                );
                b.prim(
                    id,
                    1,
                    Shape::Ellipsoid {
                        centre: [p[0] + 0.05, p[1], z + 0.05],
                        radii: [0.012, 0.008, 0.025],
                    },
                    true,
                );
            }
            "book" => b.prim(
                id,
                0,
                bx([p[0], p[1], z + 0.02], [0.1, 0.07, 0.02], yaw + 0.3),
                false,
            ),
            "bottle" => {
                b.prim(
                    id,
                    0,
                    Shape::Cylinder {
                        base: [p[0], p[1], z],
                        radius: 0.035,
                        height: 0.18,
                    },
                    false,
                );
                b.prim(
                    id,
                    1,
                    Shape::Cylinder {
                        base: [p[0], p[1], z + 0.18],
                        radius: 0.013,
                        height: 0.06,
                    },
                    false,
                );
            }
            "bowl" => b.prim(
                id,
                0,
                Shape::Ellipsoid {
                    centre: [p[0], p[1], z + 0.03],
                    radii: [0.08, 0.08, 0.03],
                },
                false,
            ),
            "keyboard" => b.prim(
                id,
                0,
                bx([p[0], p[1], z + 0.012], [0.19, 0.07, 0.012], yaw),
                false,
            ),
            "monitor" => {
                b.prim(
                    id,
                    0,
                    bx([p[0], p[1], z + 0.28], [0.22, 0.02, 0.14], yaw),
                    true,
                );
                b.prim(
                    id,
                    1,
                    Shape::Cylinder {
                        base: [p[0], p[1], z],
                        radius: 0.02,
                        height: 0.14,
                    },
                    false,
                );
            }
            "teddy bear" => {
                b.prim(
                    id,
                    0,
                    Shape::Ellipsoid {
                        centre: [p[0], p[1], z + 0.06],
                        radii: [0.05, 0.045, 0.06],
                    },
                    false,
                );
                b.prim(
                    id,
                    1,
                    Shape::Ellipsoid {
                        centre: [p[0], p[1], z + 0.15],
                        radii: [0.035; 3],
                    },
                    true,
                );
            }
            _ => {
                b.prim(
                    id,
                    0,
                    bx([p[0], p[1], z + 0.035], [0.05, 0.03, 0.035], yaw),
                    false,
                );
                b.prim(
                    id,
                    1,
                    Shape::Cylinder {
                        base: [p[0], p[1] - 0.055, z + 0.015],
                        radius: 0.022,
                        height: 0.04,
                    },
                    true,
                );
            }
        }
    }
    Ok(Layout {
        objects: b.objects,
        primitives: b.primitives,
        half: [hx, hy],
        height: h,
    })
}

/// The capture: a continuous walk around the room at eye height, looking toward the tables like
/// a hand-held video, so neighbouring views overlap strongly. Test cameras sit between training
/// views (held out, as LERF-OVS evaluation frames are).
pub fn cameras(
    layout: &Layout,
    views: usize,
    tests: usize,
    width: u32,
    height: u32,
    rng: &mut ChaCha8Rng,
) -> (Vec<Camera>, Vec<Camera>) {
    let f = width as f64 * 0.72;
    let phase: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let wobble: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let [hx, hy] = layout.half;
    let at = |s: f64| -> ([f64; 3], [f64; 3]) {
        // s in [0, 1) along the walk.
        let a = phase + s * std::f64::consts::TAU * 0.92;
        let eye = [
            0.62 * hx * a.cos(),
            0.62 * hy * a.sin(),
            1.45 + 0.12 * (3.0 * a + wobble).sin(),
        ];
        let la = a + std::f64::consts::PI + 0.5 * (2.0 * a + wobble).sin();
        let target = [
            0.35 * hx * la.cos(),
            0.35 * hy * la.sin(),
            0.55 + 0.1 * (5.0 * a).cos(),
        ];
        (eye, target)
    };
    let train = (0..views)
        .map(|i| {
            let (eye, target) = at(i as f64 / views as f64);
            Camera::look_at(
                &format!("frame_{:05}", i + 1),
                eye,
                target,
                width,
                height,
                f,
            )
        })
        .collect();
    let test = (0..tests)
        .map(|i| {
            let s = (i as f64 + 0.5) / tests as f64 + 0.5 / views as f64;
            let (eye, target) = at(s.fract());
            Camera::look_at(&format!("test_{:03}", i + 1), eye, target, width, height, f)
        })
        .collect();
    (train, test)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_built_name_is_in_the_vocabulary() {
        let vocabulary = vocabulary();
        for seed in 0..20 {
            let f = Furnishing {
                tables: 2,
                chairs: 4,
                small_objects: 16,
                room: [6.0, 5.0],
            };
            let layout = build(&f, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            for o in &layout.objects {
                for name in std::iter::once(&o.class).chain(&o.parts) {
                    assert!(
                        vocabulary.contains(name),
                        "{name:?} missing from vocabulary()"
                    );
                }
            }
        }
    }

    #[test]
    fn chairs_without_tables_are_refused_not_a_panic() {
        let mut f = Furnishing {
            tables: 0,
            chairs: 3,
            small_objects: 0,
            room: [6.0, 5.0],
        };
        let e = build(&f, &mut ChaCha8Rng::seed_from_u64(0)).unwrap_err();
        assert!(e.contains("3 chairs") && e.contains("table"), "{e}");
        f.chairs = 0;
        f.small_objects = 2;
        assert!(build(&f, &mut ChaCha8Rng::seed_from_u64(0)).is_err());
        f.small_objects = 0;
        let empty = build(&f, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        assert!(empty.objects.iter().all(|o| o.class != "chair"));
    }
}
