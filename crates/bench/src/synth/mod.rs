//! `lightsplat synth`: a synthetic benchmark scene with ground truth, in the upstream on-disk
//! formats, that looks like LERF-OVS / ScanNet captures. See `docs/synthetic-benchmark.md` for
//! the model and what it does not capture.

pub mod features;
pub mod geometry;
pub mod layout;
pub mod masks;

use std::path::Path;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use features::FeatureSpace;
pub use features::TextSpace;
use geometry::{add, cross, normalize, scale, Primitive};
use layout::{Furnishing, Layout, SynthObject};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::ply::RawGaussians;
use lightsplat_core::scene::{cameras, colmap, language, ply, Camera, SceneError};
pub use masks::SamFailures;
use masks::{level_masks, truth_map, Corruption, NO_TRUTH};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum SynthPreset {
    /// Seconds: for tests and the demo.
    Tiny,
    /// Like a LERF-OVS capture: ~1M Gaussians, 150 views at 986×730, tabletop clutter.
    Lerf,
    /// Like a ScanNet room: larger room, more furniture, 640×480.
    Scannet,
    /// Beyond the datasets: 5M Gaussians.
    Large,
}

impl std::str::FromStr for SynthPreset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "tiny" => Ok(SynthPreset::Tiny),
            "lerf" => Ok(SynthPreset::Lerf),
            "scannet" => Ok(SynthPreset::Scannet),
            "large" => Ok(SynthPreset::Large),
            o => Err(format!(
                "unknown synth preset {o:?} (tiny, lerf, scannet, large)"
            )),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthSpec {
    pub preset: SynthPreset,
    pub seed: u64,
    pub gaussians: usize,
    pub views: usize,
    pub test_views: usize,
    pub width: u32,
    pub height: u32,
    pub dim: usize,
    pub tables: usize,
    pub chairs: usize,
    pub small_objects: usize,
    pub room: [f64; 2],
    /// Share of Gaussians that are low-opacity floaters belonging to no object.
    pub floaters: f64,
    /// The Gaussian count at which floaters have their base size (0.01–0.06 m): the preset's
    /// own count. At another count (`--gaussians`) their size scales by
    /// √(floaters_sized_for / gaussians), as a re-densified capture's would, so that the haze
    /// they form is the same at every density. With a fixed size their number alone grew with
    /// the count and at 10M Gaussians they hid the whole room behind fog.
    #[serde(default)]
    pub floaters_sized_for: usize,
    /// Whether to render images/ (RGB of the Gaussians at every training view).
    pub images: bool,
    /// SAM's failure modes beyond the base corruption model (none by default; `synth --sam
    /// realistic` or each on its own, see docs/synthetic-benchmark.md).
    #[serde(default)]
    pub sam: SamFailures,
}

impl SynthSpec {
    pub fn preset(preset: SynthPreset, seed: u64) -> Self {
        let base = SynthSpec {
            preset,
            seed,
            gaussians: 60_000,
            views: 24,
            test_views: 2,
            width: 200,
            height: 150,
            dim: 512,
            tables: 1,
            chairs: 1,
            small_objects: 6,
            room: [3.2, 2.8],
            floaters: 0.02,
            floaters_sized_for: 60_000,
            images: true,
            sam: SamFailures::none(),
        };
        match preset {
            SynthPreset::Tiny => base,
            SynthPreset::Lerf => SynthSpec {
                gaussians: 1_000_000,
                floaters_sized_for: 1_000_000,
                views: 150,
                test_views: 5,
                width: 986,
                height: 730,
                tables: 2,
                chairs: 2,
                small_objects: 16,
                room: [4.0, 3.5],
                ..base
            },
            SynthPreset::Scannet => SynthSpec {
                gaussians: 800_000,
                floaters_sized_for: 800_000,
                views: 120,
                test_views: 5,
                width: 640,
                height: 480,
                tables: 2,
                chairs: 4,
                small_objects: 6,
                room: [6.0, 5.0],
                ..base
            },
            SynthPreset::Large => SynthSpec {
                gaussians: 5_000_000,
                floaters_sized_for: 5_000_000,
                views: 200,
                test_views: 5,
                width: 1280,
                height: 960,
                tables: 4,
                chairs: 8,
                small_objects: 30,
                room: [8.0, 6.0],
                ..base
            },
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SynthQuery {
    pub text: String,
    pub embedding: Vec<f32>,
    pub gt_objects: Vec<u32>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SynthSummary {
    pub spec: SynthSpec,
    pub objects: usize,
    pub classes: usize,
    pub gaussians: usize,
    pub masks_level3: usize,
    /// The text encoder whose embedding space the features speak.
    pub text_encoder: String,
    pub seconds: f64,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SceneError + '_ {
    move |e| SceneError::io(path, e)
}

/// Quaternion (w, x, y, z) rotating +z onto `n`, then spinning by `spin` about it.
fn quat_z_to(n: [f64; 3], spin: f64) -> [f32; 4] {
    let z = [0.0, 0.0, 1.0];
    let c = geometry::dot(z, n);
    let q1 = if c < -0.999_999 {
        [0.0, 1.0, 0.0, 0.0]
    } else {
        let a = cross(z, n);
        let w = 1.0 + c;
        let l = (w * w + geometry::dot(a, a)).sqrt();
        [w / l, a[0] / l, a[1] / l, a[2] / l]
    };
    // q = q1 · (rotation about z by spin).
    let (s, co) = (spin / 2.0).sin_cos();
    let q2 = [co, 0.0, 0.0, s];
    let q = [
        q1[0] * q2[0] - q1[1] * q2[1] - q1[2] * q2[2] - q1[3] * q2[3],
        q1[0] * q2[1] + q1[1] * q2[0] + q1[2] * q2[3] - q1[3] * q2[2],
        q1[0] * q2[2] - q1[1] * q2[3] + q1[2] * q2[0] + q1[3] * q2[1],
        q1[0] * q2[3] + q1[1] * q2[2] - q1[2] * q2[1] + q1[3] * q2[0],
    ];
    q.map(|v| v as f32)
}

/// Colour of a class (stable per name).
fn class_colour(class: &str) -> [f32; 3] {
    let h = xxhash_rust::xxh3::xxh3_64(class.as_bytes());
    [
        (h & 0xff) as f32 / 255.0,
        ((h >> 8) & 0xff) as f32 / 255.0,
        ((h >> 16) & 0xff) as f32 / 255.0,
    ]
}

/// Gaussians on the primitives' surfaces like a trained 3DGS: thin along the normal, denser on
/// small objects, some floaters, shuffled. Returns them with their object (−1 floater).
fn gaussians(layout: &Layout, spec: &SynthSpec, rng: &mut ChaCha8Rng) -> (RawGaussians, Vec<i32>) {
    let weights: Vec<f64> = layout
        .primitives
        .iter()
        .map(|p| {
            let obj = &layout.objects[p.object as usize];
            let a = p.shape.area(p.sample_bottom);
            // A trained 3DGS densifies where the image has texture: small textured things and
            // thin parts carry many more Gaussians per area, large plain walls and floors far fewer.
            let density = if obj.small {
                12.0
            } else if obj.class == "wall" || obj.class == "floor" {
                0.2
            } else if a < 0.08 {
                4.0
            } else {
                1.0
            };
            a * density
        })
        .collect();
    let total_w: f64 = weights.iter().sum();
    let surface_n = ((spec.gaussians as f64) * (1.0 - spec.floaters)) as usize;
    let counts: Vec<usize> = weights
        .iter()
        .map(|w| ((w / total_w) * surface_n as f64).round().max(30.0) as usize)
        .collect();
    let sh_rest = 15;
    let mut raw = RawGaussians {
        sh_degree: 3,
        ..Default::default()
    };
    let mut object = Vec::new();
    let c0 = 0.282_094_8f32;
    let push = |raw: &mut RawGaussians,
                p: [f64; 3],
                s: [f32; 3],
                q: [f32; 4],
                logit: f32,
                rgb: [f32; 3],
                rng: &mut ChaCha8Rng| {
        raw.positions.push(p.map(|v| v as f32));
        raw.log_scales.push(s.map(|v| v.max(1e-5).ln()));
        raw.rotations_wxyz.push(q);
        raw.opacity_logits.push(logit);
        for c in rgb {
            raw.sh.push((c - 0.5) / c0);
        }
        for _ in 0..sh_rest * 3 {
            raw.sh.push(0.02 * features::normal(rng));
        }
    };
    for (prim, &n) in layout.primitives.iter().zip(&counts) {
        let Primitive {
            shape,
            object: o,
            sample_bottom,
            ..
        } = *prim;
        let area = shape.area(sample_bottom);
        let s_t = ((area / n as f64).sqrt() * 0.9) as f32;
        let base = class_colour(&layout.objects[o as usize].class);
        for _ in 0..n {
            let (p, nrm) = shape.sample(rng, sample_bottom);
            let jitter = (0.25 * features::normal(rng)).exp();
            let st = s_t * jitter;
            let p = add(
                p,
                scale(nrm, (0.1 * st) as f64 * features::normal(rng) as f64),
            );
            let q = quat_z_to(normalize(nrm), rng.random_range(0.0..std::f64::consts::TAU));
            let aniso = rng.random_range(0.6f32..1.0);
            let logit = (3.0 + 1.0 * features::normal(rng)).clamp(-1.0, 7.0);
            let rgb = base.map(|c| (c + 0.06 * features::normal(rng)).clamp(0.0, 1.0));
            push(&mut raw, p, [st, st * aniso, st * 0.1], q, logit, rgb, rng);
            object.push(o as i32);
        }
    }
    let floaters = spec.gaussians.saturating_sub(object.len());
    // Exactly 1 at the preset's own count, so that scene is unchanged bit for bit.
    let floater_size = if spec.floaters_sized_for == 0 || spec.floaters_sized_for == spec.gaussians
    {
        1.0
    } else {
        (spec.floaters_sized_for as f64 / spec.gaussians.max(1) as f64).sqrt() as f32
    };
    let [hx, hy] = layout.half;
    for _ in 0..floaters {
        let p = [
            rng.random_range(-hx..hx),
            rng.random_range(-hy..hy),
            rng.random_range(0.1..layout.height),
        ];
        let s = rng.random_range(0.01f32..0.06) * floater_size;
        let q = quat_z_to(geometry::unit(rng), 0.0);
        let logit = (-2.5 + features::normal(rng)).clamp(-6.0, 0.5);
        push(&mut raw, p, [s, s, s], q, logit, [0.5; 3], rng);
        object.push(-1);
    }
    // Shuffle like a trained scene's order (densification scrambles it).
    let mut order: Vec<usize> = (0..object.len()).collect();
    order.shuffle(rng);
    let k = 3 * (sh_rest + 1);
    let shuffled = RawGaussians {
        positions: order.iter().map(|&i| raw.positions[i]).collect(),
        log_scales: order.iter().map(|&i| raw.log_scales[i]).collect(),
        rotations_wxyz: order.iter().map(|&i| raw.rotations_wxyz[i]).collect(),
        opacity_logits: order.iter().map(|&i| raw.opacity_logits[i]).collect(),
        sh_degree: 3,
        sh: order
            .iter()
            .flat_map(|&i| raw.sh[i * k..(i + 1) * k].iter().copied())
            .collect(),
    };
    (shuffled, order.iter().map(|&i| object[i]).collect())
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SceneError> {
    let text =
        serde_json::to_vec_pretty(value).map_err(|e| SceneError::malformed(path, e.to_string()))?;
    std::fs::write(path, text).map_err(io(path))
}

fn write_mask_png(path: &Path, w: u32, h: u32, mask: &[bool]) -> Result<(), SceneError> {
    let v: Vec<f32> = mask.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    lightsplat_core::image::write_gray_png(path, w, h, &v).map_err(io(path))
}

/// Writes a complete synthetic scene into `out` and returns what it made.
///
/// `text` is the encoder the scene will be queried with: class and part names are embedded
/// through it (see `features`), and the feature dimension is its output dimension (`spec.dim`
/// must match it).
pub fn generate(
    out: &Path,
    spec: &SynthSpec,
    text: &dyn TextSpace,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<SynthSummary, SceneError> {
    let started = std::time::Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let furnishing = Furnishing {
        tables: spec.tables,
        chairs: spec.chairs,
        small_objects: spec.small_objects,
        room: spec.room,
    };
    let layout = layout::build(&furnishing, &mut rng)
        .map_err(|e| SceneError::Inconsistent(format!("synthetic spec: {e}")))?;
    let (train, test) = layout::cameras(
        &layout,
        spec.views,
        spec.test_views,
        spec.width,
        spec.height,
        &mut rng,
    );
    let mut vocabulary = layout::vocabulary();
    for o in &layout.objects {
        vocabulary.push(o.class.clone());
        vocabulary.extend(o.parts.iter().cloned());
    }
    progress("embedding class names", 0, 1);
    let fs = FeatureSpace::new(text, &vocabulary, spec.seed ^ 0x5EED)
        .map_err(|e| {
            SceneError::Inconsistent(format!(
                "embedding the synthetic class names with {}: {e}",
                text.describe()
            ))
        })?
        .with_near_duplicates(spec.sam.near_duplicate);
    if fs.dim != spec.dim {
        return Err(SceneError::Inconsistent(format!(
            "the synthetic spec asks for {}-dimensional features but the text encoder {} gives {}",
            spec.dim,
            text.describe(),
            fs.dim
        )));
    }
    for d in ["language_features", "images", "sparse/0", "gt/test_masks"] {
        let p = out.join(d);
        std::fs::create_dir_all(&p).map_err(io(&p))?;
    }
    // Which text encoder's space the features speak, for the field and its queries.
    if let Some(identity) = text.identity() {
        language::write_feature_encoder(&out.join("language_features"), &identity)?;
    }

    progress("gaussians", 0, 1);
    let (raw, gaussian_object) = gaussians(&layout, spec, &mut rng);
    ply::write_ply(&out.join("point_cloud.ply"), &raw)?;
    drop(raw);
    cameras::write_cameras_json(&out.join("cameras.json"), &train)?;
    colmap::write_colmap_binary(&out.join("sparse/0"), &train)?;

    // Prototype per (object, part).
    let protos: Vec<Vec<Vec<f32>>> = layout
        .objects
        .iter()
        .map(|o| {
            (0..o.parts.len().max(1))
                .map(|p| {
                    fs.part_prototype(
                        &o.class,
                        o.id,
                        p as u32,
                        o.parts.get(p).map(String::as_str).unwrap_or(""),
                    )
                })
                .collect()
        })
        .collect();

    let corruption = Corruption {
        sam: spec.sam,
        ..Corruption::default()
    };
    let seeds: Vec<u64> = train.iter().map(|_| rng.random()).collect();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let level3_masks: Vec<usize> = train
        .par_iter()
        .zip(seeds)
        .map(|(cam, seed)| -> Result<usize, SceneError> {
            let mut vrng = ChaCha8Rng::seed_from_u64(seed);
            let truth = truth_map(&layout.primitives, cam);
            let levels: Vec<masks::LevelMasks> = (0..4)
                .map(|l| level_masks(&truth, cam, &layout.objects, l, &corruption, &mut vrng))
                .collect();
            let px = truth.len();
            let mut seg = vec![-1i32; 4 * px];
            let mut feats: Vec<f32> = Vec::new();
            let mut offset = 0i32;
            for (l, level) in levels.iter().enumerate() {
                for (i, &m) in level.map.iter().enumerate() {
                    if m >= 0 {
                        seg[l * px + i] = offset + m;
                    }
                }
                for spec_m in &level.masks {
                    let f = if spec_m.junk && spec_m.covers.is_empty() {
                        fs.junk(&mut vrng)
                    } else {
                        let mut mix: Vec<(Vec<f32>, f32)> = spec_m
                            .covers
                            .iter()
                            .map(|&(o, p, n)| (protos[o as usize][p as usize].clone(), n as f32))
                            .collect();
                        let covered: f32 = mix.iter().map(|m| m.1).sum();
                        // A partial crop drifts toward its neighbour's class: weight w of the
                        // whole mixture.
                        if let Some((o, w)) = spec_m.drift {
                            let w = w.clamp(0.0, 0.95);
                            mix.push((protos[o as usize][0].clone(), covered * w / (1.0 - w)));
                        }
                        if spec_m.texture {
                            // Background texture: mostly nothing in particular.
                            mix.push((fs.junk(&mut vrng), covered * 3.0));
                            fs.crop(&mix, &mut vrng)
                        } else if spec_m.junk {
                            // A blob over an object still looks mostly like junk.
                            let mut mix = mix;
                            mix.push((
                                fs.junk(&mut vrng),
                                mix.iter().map(|m| m.1).sum::<f32>() * 2.0,
                            ));
                            fs.crop(&mix, &mut vrng)
                        } else {
                            fs.crop(&mix, &mut vrng)
                        }
                    };
                    feats.extend(f);
                }
                offset += level.masks.len() as i32;
            }
            language::write_language_features(
                &out.join("language_features"),
                &cam.name,
                &seg,
                cam.height as usize,
                cam.width as usize,
                &feats,
                spec.dim,
            )?;
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress("masks", n, train.len());
            Ok(levels[3].masks.len())
        })
        .collect::<Result<_, _>>()?;

    // Ground truth.
    let gt = out.join("gt");
    let objects_npy = gt.join("gaussian_object.npy");
    lightsplat_core::npy::write(
        &objects_npy,
        &[gaussian_object.len() as u64],
        &gaussian_object,
    )?;
    let mut classes: Vec<String> = layout.objects.iter().map(|o| o.class.clone()).collect();
    classes.sort();
    classes.dedup();
    #[derive(Serialize)]
    struct ObjectsFile<'a> {
        objects: &'a [SynthObject],
        classes: &'a [String],
    }
    write_json(
        &gt.join("objects.json"),
        &ObjectsFile {
            objects: &layout.objects,
            classes: &classes,
        },
    )?;
    let queries: Vec<SynthQuery> = classes
        .iter()
        .map(|c| SynthQuery {
            text: c.clone(),
            embedding: fs.text_embedding(c),
            gt_objects: layout
                .objects
                .iter()
                .filter(|o| &o.class == c)
                .map(|o| o.id)
                .collect(),
        })
        .collect();
    write_json(&gt.join("queries.json"), &queries)?;
    cameras::write_cameras_json(&gt.join("test_cameras.json"), &test)?;
    for cam in &test {
        let truth = truth_map(&layout.primitives, cam);
        let dir = gt.join("test_masks").join(&cam.name);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        for (qi, q) in queries.iter().enumerate() {
            let mask: Vec<bool> = truth
                .iter()
                .map(|t| t.object != NO_TRUTH && q.gt_objects.contains(&t.object))
                .collect();
            write_mask_png(
                &dir.join(format!("{qi:03}.png")),
                cam.width,
                cam.height,
                &mask,
            )?;
        }
    }

    if spec.images {
        let g = ply::read_gaussians(&out.join("point_cloud.ply"), true)?;
        for (i, cam) in train.iter().enumerate() {
            let rgb = CpuBackend.rgb(&g, cam, [0.0; 3]).map_err(|e| {
                SceneError::Inconsistent(format!("rendering images/{}.png: {e}", cam.name))
            })?;
            let path = out.join("images").join(format!("{}.png", cam.name));
            lightsplat_core::image::write_rgb_png(&path, cam.width, cam.height, &rgb)
                .map_err(io(&path))?;
            progress("images", i + 1, train.len());
        }
    }
    let summary = SynthSummary {
        spec: spec.clone(),
        objects: layout.objects.len(),
        classes: classes.len(),
        gaussians: gaussian_object.len(),
        masks_level3: level3_masks.iter().sum(),
        text_encoder: text.describe(),
        seconds: started.elapsed().as_secs_f64(),
    };
    // Provenance without the timing, so a seed always writes the same bytes.
    write_json(
        &gt.join("synth.json"),
        &SynthSummary {
            seconds: 0.0,
            ..summary.clone()
        },
    )?;
    Ok(summary)
}

/// The test cameras of a synthetic scene.
pub fn test_cameras(scene: &Path) -> Result<Vec<Camera>, SceneError> {
    cameras::read_cameras_json(&scene.join("gt/test_cameras.json"))
}
