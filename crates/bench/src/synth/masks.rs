//! SAM-like masks from ray-cast ground truth. The corruption model, per view and object:
//! - **miss**: the object gets no mask (more often when it covers few pixels);
//! - **merge**: a small object and what it stands on come out as one mask;
//! - **split**: an object with parts comes out as one mask per part (always at level 1);
//! - **jitter**: boundary pixels take a neighbour's label;
//! - **blobs**: small spurious masks with unrelated features.
//!
//! Level 3 (large) is object-centric; level 1 (small) is part-level; levels 0 and 2 are
//! independent draws of the object-level process. Probabilities are in [`Corruption`].

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::geometry::{cast, Primitive};
use super::layout::SynthObject;
use lightsplat_core::scene::Camera;

/// One pixel's truth: object and part, or none where the ray escapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Truth {
    pub object: u32,
    pub part: u32,
}

pub const NO_TRUTH: u32 = u32::MAX;

/// Ray-casts every pixel centre of `cam`.
pub fn truth_map(prims: &[Primitive], cam: &Camera) -> Vec<Truth> {
    use rayon::prelude::*;
    let eye = cam.centre();
    let r = cam.rotation;
    (0..cam.height)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..cam.width).map(move |x| {
                // Camera ray through pixel centre (x, y): ((x + 0.5 − cx)/fx, (y + 0.5 − cy)/fy, 1).
                let d = [
                    (x as f64 + 0.5 - cam.cx) / cam.fx,
                    (y as f64 + 0.5 - cam.cy) / cam.fy,
                    1.0,
                ];
                // World direction = Rᵀ d.
                let w = [
                    r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
                    r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
                    r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
                ];
                let n = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
                match cast(prims, eye, [w[0] / n, w[1] / n, w[2] / n]) {
                    Some(h) => Truth {
                        object: h.object,
                        part: h.part,
                    },
                    None => Truth {
                        object: NO_TRUTH,
                        part: 0,
                    },
                }
            })
        })
        .collect()
}

#[derive(Debug, Clone, Copy)]
pub struct Corruption {
    pub miss: f64,
    /// Miss probability for objects under `small_pixels` pixels in the view.
    pub miss_small: f64,
    pub small_pixels: usize,
    pub merge: f64,
    pub split: f64,
    pub jitter: f64,
    pub max_blobs: usize,
}

impl Default for Corruption {
    fn default() -> Self {
        Corruption {
            miss: 0.05,
            miss_small: 0.5,
            small_pixels: 60,
            merge: 0.15,
            split: 0.15,
            jitter: 0.3,
            max_blobs: 4,
        }
    }
}

/// A mask of one level and what it covers: (object, part) → pixels, or junk.
#[derive(Debug, Clone, Default)]
pub struct MaskSpec {
    pub covers: Vec<(u32, u32, usize)>,
    pub junk: bool,
}

/// One level: per pixel a local mask index (−1 none) and the masks.
pub struct LevelMasks {
    pub map: Vec<i32>,
    pub masks: Vec<MaskSpec>,
}

/// Builds one level's masks from the truth map.
pub fn level_masks(
    truth: &[Truth],
    cam: &Camera,
    objects: &[SynthObject],
    always_split: bool,
    c: &Corruption,
    rng: &mut ChaCha8Rng,
) -> LevelMasks {
    let n_obj = objects.len();
    let mut pixels = vec![0usize; n_obj];
    for t in truth {
        if t.object != NO_TRUTH {
            pixels[t.object as usize] += 1;
        }
    }
    // Decide each visible object's fate: key (object, part) -> label id.
    #[derive(Clone, Copy, PartialEq)]
    enum Fate {
        Missed,
        Whole,
        Split,
        MergedInto(u32),
    }
    let mut fate = vec![Fate::Missed; n_obj];
    for (o, obj) in objects.iter().enumerate() {
        if pixels[o] == 0 {
            continue;
        }
        let p_miss = if pixels[o] < c.small_pixels {
            c.miss_small
        } else {
            c.miss
        };
        let r: f64 = rng.random_range(0.0..1.0);
        fate[o] = if r < p_miss {
            Fate::Missed
        } else if obj.parts.len() > 1 && (always_split || r < p_miss + c.split) {
            Fate::Split
        } else if !always_split && obj.support.is_some() && r < p_miss + c.split + c.merge {
            Fate::MergedInto(obj.support.unwrap_or(0))
        } else {
            Fate::Whole
        };
    }
    // A merge into a support that was itself missed or split becomes a whole-object mask.
    for o in 0..n_obj {
        if let Fate::MergedInto(s) = fate[o] {
            if !matches!(fate[s as usize], Fate::Whole) {
                fate[o] = Fate::Whole;
            }
        }
    }
    // Label per (object, part).
    let max_parts = objects
        .iter()
        .map(|o| o.parts.len().max(1))
        .max()
        .unwrap_or(1);
    let key = |o: u32, p: u32| o as usize * max_parts + p as usize;
    let mut label = vec![-1i32; n_obj * max_parts];
    let mut masks: Vec<MaskSpec> = Vec::new();
    for (o, obj) in objects.iter().enumerate() {
        match fate[o] {
            Fate::Whole => {
                let id = masks.len() as i32;
                masks.push(MaskSpec::default());
                for p in 0..obj.parts.len().max(1) {
                    label[key(o as u32, p as u32)] = id;
                }
            }
            Fate::Split => {
                for p in 0..obj.parts.len().max(1) {
                    label[key(o as u32, p as u32)] = masks.len() as i32;
                    masks.push(MaskSpec::default());
                }
            }
            _ => {}
        }
    }
    for (o, obj) in objects.iter().enumerate() {
        if let Fate::MergedInto(s) = fate[o] {
            let target = label[key(s, 0)];
            for p in 0..obj.parts.len().max(1) {
                label[key(o as u32, p as u32)] = target;
            }
        }
    }
    let mut map: Vec<i32> = truth
        .iter()
        .map(|t| {
            if t.object == NO_TRUTH {
                -1
            } else {
                label[key(t.object, t.part)]
            }
        })
        .collect();

    // Boundary jitter: a pixel next to a different label takes it with probability `jitter`.
    let (w, h) = (cam.width as usize, cam.height as usize);
    let original = map.clone();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let neighbours = [
                (x > 0).then(|| i - 1),
                (x + 1 < w).then(|| i + 1),
                (y > 0).then(|| i - w),
                (y + 1 < h).then(|| i + w),
            ];
            for n in neighbours.into_iter().flatten() {
                if original[n] != original[i] && original[n] >= 0 {
                    if rng.random_range(0.0..1.0) < c.jitter {
                        map[i] = original[n];
                    }
                    break;
                }
            }
        }
    }
    // Spurious blobs.
    let blobs = rng.random_range(0..=c.max_blobs);
    for _ in 0..blobs {
        let r = rng.random_range(2.0..(w.min(h) as f64 / 40.0).max(3.0));
        let (bx, by) = (
            rng.random_range(0.0..w as f64),
            rng.random_range(0.0..h as f64),
        );
        let id = masks.len() as i32;
        masks.push(MaskSpec {
            covers: vec![],
            junk: true,
        });
        let (x0, x1) = ((bx - r).max(0.0) as usize, ((bx + r) as usize + 1).min(w));
        let (y0, y1) = ((by - r).max(0.0) as usize, ((by + r) as usize + 1).min(h));
        for y in y0..y1 {
            for x in x0..x1 {
                if (x as f64 - bx).powi(2) + (y as f64 - by).powi(2) <= r * r {
                    map[y * w + x] = id;
                }
            }
        }
    }
    // What each mask finally covers (for its feature), and drop masks left with no pixel.
    let mut cover: std::collections::BTreeMap<(i32, u32, u32), usize> = Default::default();
    for (m, t) in map.iter().zip(truth) {
        if *m >= 0 && t.object != NO_TRUTH {
            *cover.entry((*m, t.object, t.part)).or_default() += 1;
        }
    }
    let mut present = vec![false; masks.len()];
    for &m in &map {
        if m >= 0 {
            present[m as usize] = true;
        }
    }
    for ((m, o, p), n) in cover {
        masks[m as usize].covers.push((o, p, n));
    }
    // Renumber densely so every listed mask is visible.
    let mut remap = vec![-1i32; masks.len()];
    let mut kept = Vec::new();
    for (i, m) in masks.into_iter().enumerate() {
        if present[i] {
            remap[i] = kept.len() as i32;
            kept.push(m);
        }
    }
    for m in map.iter_mut() {
        if *m >= 0 {
            *m = remap[*m as usize];
        }
    }
    LevelMasks { map, masks: kept }
}
