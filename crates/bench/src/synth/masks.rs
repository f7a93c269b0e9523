//! SAM-like masks from ray-cast ground truth. The corruption model, per view and object:
//! - **miss**: the object gets no mask (more often when it covers few pixels);
//! - **merge**: a small object and what it stands on come out as one mask;
//! - **split**: an object with parts comes out as one mask per part (always at level 1);
//! - **jitter**: boundary pixels take a neighbour's label;
//! - **blobs**: small spurious masks with unrelated features.
//!
//! Level 3 (large) is object-centric; level 1 (small) is part-level; levels 0 and 2 are
//! independent draws of the object-level process. Probabilities are in [`Corruption`].
//!
//! [`SamFailures`] adds the failure modes real SAM output has and the model above lacks, each
//! off by default and switched on by a probability (docs/synthetic-benchmark.md gives their
//! sources): large-level masks of a support with everything on it, masks on shadows, masks on
//! background texture, view-inconsistent fates, and partial crops whose features drift toward
//! the neighbouring object. A failure that is off draws no random number, so a scene without
//! them is byte for byte what it was.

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

/// SAM's failure modes beyond miss/split/merge/jitter/blobs; all zero: none.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SamFailures {
    /// Large level (3; half of it at level 2): the chance that a support (a table, a cabinet)
    /// comes out as one mask with everything standing on it.
    pub merge_large: f64,
    /// Per object standing on a support: the chance of a mask on its shadow, the support's
    /// pixels within a few pixels of the object's silhouette.
    pub shadow: f64,
    /// Per object standing on a support: the chance of small masks (1 to 3) on its
    /// reflections in the support near it, few pixels and few Gaussians each, whose features
    /// look like the object (what τ_noise is there to filter).
    pub reflection: f64,
    /// Masks per view on background texture (patches of the floor and walls, few Gaussians
    /// of their own in a real capture), with features mostly of nothing in particular.
    pub texture: usize,
    /// Spread of the fates across views: each view scales the split, merge and miss chances
    /// by a factor drawn in [1 − v, 1 + v] (SAM is not view-consistent).
    pub inconsistency: f64,
    /// Weight of the neighbouring object's class in the feature of a partial crop (a split
    /// part drifts toward its support, a shadow toward the object casting it).
    pub crop_drift: f32,
    /// Weight with which each class of a near-duplicate pair (cup/bowl, chair/sofa,
    /// cabinet/door: `features::NEAR_DUPLICATES`) takes the other's image direction: CLIP
    /// confuses their crops beyond what their names share. Not in `realistic()` (its
    /// calibration was recorded before this existed); docs/synthetic-benchmark.md measures it.
    /// Left out of gt/synth.json at 0, so scenes without it keep their bytes.
    #[serde(skip_serializing_if = "is_zero")]
    pub near_duplicate: f32,
    /// Large level (3; half of it at level 2): the chance per pair of objects that touch in the
    /// image (within 2 px; neither the other's support, neither floor nor wall) that they come
    /// out as one mask side by side (two chairs, a cup beside a bowl). Not in `realistic()`
    /// either; left out of gt/synth.json at 0.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub merge_adjacent: f64,
}

fn is_zero_f64(p: &f64) -> bool {
    *p == 0.0
}

fn is_zero(w: &f32) -> bool {
    *w == 0.0
}

impl SamFailures {
    /// None of them: the model the benchmark had.
    pub fn none() -> Self {
        SamFailures::default()
    }

    /// All of them, at the strengths docs/synthetic-benchmark.md gives.
    pub fn realistic() -> Self {
        SamFailures {
            merge_large: 0.5,
            shadow: 0.3,
            reflection: 0.8,
            texture: 3,
            inconsistency: 0.5,
            crop_drift: 0.35,
            near_duplicate: 0.0,
            merge_adjacent: 0.0,
        }
    }

    pub fn any(&self) -> bool {
        *self != SamFailures::none()
    }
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
    pub sam: SamFailures,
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
            sam: SamFailures::none(),
        }
    }
}

/// A mask of one level and what it covers: (object, part) → pixels, or junk.
#[derive(Debug, Clone, Default)]
pub struct MaskSpec {
    pub covers: Vec<(u32, u32, usize)>,
    pub junk: bool,
    /// A partial crop's feature drifts toward this object's class with this weight.
    pub drift: Option<(u32, f32)>,
    /// Mostly nothing in particular (background texture): junk with a little of what it covers.
    pub texture: bool,
}

/// One level: per pixel a local mask index (−1 none) and the masks.
pub struct LevelMasks {
    pub map: Vec<i32>,
    pub masks: Vec<MaskSpec>,
}

/// Builds level `level`'s masks from the truth map (level 1 always splits into parts).
pub fn level_masks(
    truth: &[Truth],
    cam: &Camera,
    objects: &[SynthObject],
    level: usize,
    c: &Corruption,
    rng: &mut ChaCha8Rng,
) -> LevelMasks {
    let always_split = level == 1;
    let sam = c.sam;
    // View-inconsistent fates: this view's chances scaled by one factor.
    let mut c = *c;
    if sam.inconsistency > 0.0 {
        let k = 1.0 + sam.inconsistency * rng.random_range(-1.0..1.0);
        c.split = (c.split * k).clamp(0.0, 1.0);
        c.merge = (c.merge * k).clamp(0.0, 1.0);
        c.miss = (c.miss * k).clamp(0.0, 1.0);
    }
    let c = &c;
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
    // Large level: a support and everything on it, one mask.
    let merge_large = match level {
        3 => sam.merge_large,
        2 => sam.merge_large / 2.0,
        _ => 0.0,
    };
    if merge_large > 0.0 {
        for s in 0..n_obj {
            if fate[s] == Fate::Whole && rng.random_range(0.0..1.0) < merge_large {
                for o in 0..n_obj {
                    if objects[o].support == Some(s as u32) && fate[o] != Fate::Missed {
                        fate[o] = Fate::MergedInto(s as u32);
                    }
                }
            }
        }
    }
    // Large level: two objects that touch in the image, one mask side by side.
    let merge_adjacent = match level {
        3 => sam.merge_adjacent,
        2 => sam.merge_adjacent / 2.0,
        _ => 0.0,
    };
    if merge_adjacent > 0.0 {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let is_structure: Vec<bool> = objects
            .iter()
            .map(|o| matches!(o.class.as_str(), "floor" | "wall"))
            .collect();
        let structure = |o: u32| is_structure[o as usize];
        let related = |a: u32, b: u32| {
            objects[a as usize].support == Some(b) || objects[b as usize].support == Some(a)
        };
        let mut touching = std::collections::BTreeSet::new();
        for y in 0..h {
            for x in 0..w {
                let a = truth[y * w + x].object;
                if a == NO_TRUTH || structure(a) {
                    continue;
                }
                for (dx, dy) in [(1, 0), (2, 0), (0, 1), (0, 2), (1, 1)] {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= w || ny >= h {
                        continue;
                    }
                    let b = truth[ny * w + nx].object;
                    if b != NO_TRUTH && b != a && !structure(b) && !related(a, b) {
                        touching.insert((a.min(b), a.max(b)));
                    }
                }
            }
        }
        for (a, b) in touching {
            if fate[a as usize] == Fate::Whole
                && fate[b as usize] == Fate::Whole
                && rng.random_range(0.0..1.0) < merge_adjacent
            {
                fate[b as usize] = Fate::MergedInto(a);
            }
        }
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
                // A part's crop looks a little like what it touches (its support).
                let drift = obj
                    .support
                    .filter(|_| sam.crop_drift > 0.0)
                    .map(|s| (s, sam.crop_drift));
                for p in 0..obj.parts.len().max(1) {
                    label[key(o as u32, p as u32)] = masks.len() as i32;
                    masks.push(MaskSpec {
                        drift,
                        ..MaskSpec::default()
                    });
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

    let (w, h) = (cam.width as usize, cam.height as usize);
    // Shadows: the support's pixels around an object's silhouette, as a mask of their own.
    if sam.shadow > 0.0 {
        for (o, obj) in objects.iter().enumerate() {
            let Some(s) = obj.support else { continue };
            if pixels[o] == 0 || rng.random_range(0.0..1.0) >= sam.shadow {
                continue;
            }
            let r = rng.random_range(2.0..(w.min(h) as f64 / 30.0).max(3.0)) as usize;
            let near = dilated(truth, w, h, |t| t.object == o as u32, r);
            let id = masks.len() as i32;
            let mut any = false;
            for (i, t) in truth.iter().enumerate() {
                if near[i] && t.object == s && map[i] >= 0 {
                    map[i] = id;
                    any = true;
                }
            }
            if any {
                masks.push(MaskSpec {
                    drift: Some((o as u32, sam.crop_drift.max(0.3))),
                    ..MaskSpec::default()
                });
            }
        }
    }
    // Reflections: small discs on the support near the object, looking like the object.
    if sam.reflection > 0.0 {
        let reach = (w.min(h) / 10).max(2);
        let r_max = (w.min(h) as f64 / 80.0).max(2.5);
        for (o, obj) in objects.iter().enumerate() {
            let Some(s) = obj.support else { continue };
            if pixels[o] == 0 || rng.random_range(0.0..1.0) >= sam.reflection {
                continue;
            }
            let near = dilated(truth, w, h, |t| t.object == o as u32, reach);
            let candidates: Vec<usize> = (0..truth.len())
                .filter(|&i| near[i] && truth[i].object == s && map[i] >= 0)
                .collect();
            if candidates.is_empty() {
                continue;
            }
            for _ in 0..rng.random_range(2..=5) {
                let c0 = candidates[rng.random_range(0..candidates.len())];
                let (cx, cy) = ((c0 % w) as f64, (c0 / w) as f64);
                let r = rng.random_range(1.5..r_max);
                let id = masks.len() as i32;
                let region = Region {
                    object: s,
                    centre: (cx, cy),
                    r,
                    square: false,
                };
                if paint(&mut map, truth, w, h, region, id) {
                    masks.push(MaskSpec {
                        drift: Some((o as u32, 0.95)),
                        ..MaskSpec::default()
                    });
                }
            }
        }
    }
    // Background texture: patches of the floor and walls (objects on nothing, with one part,
    // covering much of the view) as masks of their own.
    if sam.texture > 0 {
        let background: Vec<u32> = (0..n_obj)
            .filter(|&o| {
                objects[o].support.is_none()
                    && objects[o].parts.len() <= 1
                    && pixels[o] * 20 > truth.len()
            })
            .map(|o| o as u32)
            .collect();
        for _ in 0..sam.texture {
            if background.is_empty() {
                break;
            }
            let bg = background[rng.random_range(0..background.len())];
            let r = rng
                .random_range((w.min(h) as f64 / 20.0).max(2.0)..(w.min(h) as f64 / 6.0).max(3.0));
            let (bx, by) = (
                rng.random_range(0.0..w as f64),
                rng.random_range(0.0..h as f64),
            );
            let id = masks.len() as i32;
            // Squarish patches: texture regions are not discs.
            let region = Region {
                object: bg,
                centre: (bx, by),
                r,
                square: true,
            };
            if paint(&mut map, truth, w, h, region, id) {
                masks.push(MaskSpec {
                    texture: true,
                    ..MaskSpec::default()
                });
            }
        }
    }
    // Boundary jitter: a pixel next to a different label takes it with probability `jitter`.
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
            junk: true,
            ..MaskSpec::default()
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

/// A disc (or a square) of radius `r` around `centre`, restricted to one object's pixels.
#[derive(Clone, Copy)]
struct Region {
    object: u32,
    centre: (f64, f64),
    r: f64,
    square: bool,
}

/// Gives mask `id` the pixels of `region`; whether there were any.
fn paint(map: &mut [i32], truth: &[Truth], w: usize, h: usize, region: Region, id: i32) -> bool {
    let Region {
        object,
        centre: (cx, cy),
        r,
        square,
    } = region;
    let (x0, x1) = ((cx - r).max(0.0) as usize, ((cx + r) as usize + 1).min(w));
    let (y0, y1) = ((cy - r).max(0.0) as usize, ((cy + r) as usize + 1).min(h));
    let mut any = false;
    for y in y0..y1 {
        for x in x0..x1 {
            let i = y * w + x;
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let inside = if square {
                dx.abs().max(dy.abs()) <= r
            } else {
                dx.powi(2) + dy.powi(2) <= r * r
            };
            if truth[i].object == object && inside {
                map[i] = id;
                any = true;
            }
        }
    }
    any
}

/// The pixels within `r` (Chebyshev distance) of a pixel where `inside` holds: two passes of
/// a running window, so the cost does not grow with `r`.
fn dilated(
    truth: &[Truth],
    w: usize,
    h: usize,
    inside: impl Fn(&Truth) -> bool,
    r: usize,
) -> Vec<bool> {
    let src: Vec<bool> = truth.iter().map(inside).collect();
    let mut rows = vec![false; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let mut count = 0usize;
        // count = set pixels in [x - r, x + r]
        for x in 0..(r.min(w)) {
            count += row[x] as usize;
        }
        for x in 0..w {
            if x + r < w {
                count += row[x + r] as usize;
            }
            if x > r {
                count -= row[x - r - 1] as usize;
            }
            rows[y * w + x] = count > 0;
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut count = 0usize;
        for y in 0..(r.min(h)) {
            count += rows[y * w + x] as usize;
        }
        for y in 0..h {
            if y + r < h {
                count += rows[(y + r) * w + x] as usize;
            }
            if y > r {
                count -= rows[(y - r - 1) * w + x] as usize;
            }
            out[y * w + x] = count > 0;
        }
    }
    out
}
