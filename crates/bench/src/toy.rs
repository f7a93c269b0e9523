//! A constructed scene whose right answer is known: spheres standing on a floor, Gaussians on
//! their surfaces, a continuous circular camera path, and masks that are exactly the objects.
//!
//! Used by the pipeline tests, the scaling measurements and the README's first command. Masks
//! come from rendering each object's Gaussians with the reference rasterizer (a pixel belongs to
//! the object with the largest Σ α·T there, background where the scene's alpha is below 0.5), and
//! each mask's feature is its object's unit prototype plus Gaussian noise. It is deliberately
//! clean: the realistic, SAM-like benchmark is a separate generator.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use lightsplat_core::render::cpu::{rasterize, PreparedView, TileVisitor};
use lightsplat_core::scene::ply::RawGaussians;
use lightsplat_core::scene::{cameras, language, ply, Camera, Gaussians, SceneError};

#[derive(Debug, Clone)]
pub struct ToySpec {
    pub seed: u64,
    pub objects: usize,
    /// Gaussians on each object (the floor gets twice as many).
    pub gaussians_per_object: usize,
    pub views: usize,
    pub width: u32,
    pub height: u32,
    pub dim: usize,
    /// Standard deviation of the per-component noise added to a mask's feature.
    pub feature_noise: f32,
}

impl Default for ToySpec {
    fn default() -> Self {
        ToySpec {
            seed: 1,
            objects: 6,
            gaussians_per_object: 3000,
            views: 32,
            width: 160,
            height: 120,
            dim: 64,
            feature_noise: 0.01,
        }
    }
}

/// What the toy scene is made of.
#[derive(Debug, Clone)]
pub struct ToyTruth {
    /// Object per Gaussian (0 = floor, 1.. spheres).
    pub object_of_gaussian: Vec<u32>,
    /// Unit prototype feature of every object, objects × dim.
    pub prototypes: Vec<f32>,
    pub dim: usize,
    pub cameras: Vec<Camera>,
}

fn unit(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f32> {
    let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.into_iter().map(|x| x / n).collect()
}

/// A camera on a circle of radius `r` at height `h`, looking at the origin; OpenCV axes.
pub fn orbit_camera(
    name: &str,
    angle: f64,
    r: f64,
    h: f64,
    width: u32,
    height: u32,
    f: f64,
) -> Camera {
    Camera::look_at(
        name,
        [r * angle.cos(), r * angle.sin(), h],
        [0.0; 3],
        width,
        height,
        f,
    )
}

/// Builds the Gaussians (pre-activation) and their objects.
fn build_gaussians(spec: &ToySpec, rng: &mut ChaCha8Rng) -> (RawGaussians, Vec<u32>) {
    let mut raw = RawGaussians::default();
    let mut object = Vec::new();
    let floor_n = spec.gaussians_per_object * 2;
    let half = 2.2f32;
    let floor_scale = (half * 2.0) / (floor_n as f32).sqrt() * 0.7;
    let mut push = |raw: &mut RawGaussians, p: [f32; 3], s: [f32; 3], q: [f32; 4], o: u32| {
        raw.positions.push(p);
        raw.log_scales.push(s.map(f32::ln));
        raw.rotations_wxyz.push(q);
        raw.opacity_logits.push(3.0);
        raw.sh.extend_from_slice(&[0.3, 0.3, 0.3]);
        object.push(o);
    };
    for _ in 0..floor_n {
        let p = [
            rng.random_range(-half..half),
            rng.random_range(-half..half),
            0.0,
        ];
        push(
            &mut raw,
            p,
            [floor_scale, floor_scale, floor_scale * 0.1],
            [1.0, 0.0, 0.0, 0.0],
            0,
        );
    }
    // Spheres on a ring, radius varying, resting on the floor.
    for k in 0..spec.objects {
        let a = k as f32 / spec.objects as f32 * std::f32::consts::TAU;
        let radius = rng.random_range(0.25f32..0.4);
        let centre = [1.2 * a.cos(), 1.2 * a.sin(), radius];
        let area = 4.0 * std::f32::consts::PI * radius * radius;
        let s = (area / spec.gaussians_per_object as f32).sqrt() * 0.7;
        for _ in 0..spec.gaussians_per_object {
            let n = loop {
                let v = [
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0f32..1.0),
                ];
                let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if l > 0.1 && l <= 1.0 {
                    break v.map(|x| x / l);
                }
            };
            let p = [
                centre[0] + radius * n[0],
                centre[1] + radius * n[1],
                centre[2] + radius * n[2],
            ];
            push(&mut raw, p, [s, s, s], [1.0, 0.0, 0.0, 0.0], k as u32 + 1);
        }
    }
    raw.sh_degree = 0;
    (raw, object)
}

/// Per pixel: the object with the largest Σ w, or −1 where the scene's alpha is below 0.5.
fn object_map(g: &Gaussians, objects: &[u32], n_objects: usize, cam: &Camera) -> Vec<i32> {
    struct Dominant<'a> {
        objects: &'a [u32],
        acc: Vec<f32>,
        out: Vec<(usize, i32)>,
    }
    impl TileVisitor for Dominant<'_> {
        fn blend(&mut self, _: usize, g: u32, _: f32, w: f32) {
            if let Some(&o) = self.objects.get(g as usize) {
                self.acc[o as usize] += w;
            }
        }
        fn end_pixel(&mut self, pixel: usize, t: f32) {
            let mut best = (-1i32, 0.0f32);
            for (o, &w) in self.acc.iter().enumerate() {
                if w > best.1 {
                    best = (o as i32, w);
                }
            }
            self.out
                .push((pixel, if 1.0 - t >= 0.5 { best.0 } else { -1 }));
            self.acc.iter_mut().for_each(|v| *v = 0.0);
        }
    }
    let prepared = PreparedView::new(g, cam, None);
    let mut map = vec![-1i32; (cam.width * cam.height) as usize];
    for tile in rasterize(&prepared, |_| Dominant {
        objects,
        acc: vec![0.0; n_objects],
        out: Vec::new(),
    }) {
        for (p, o) in tile.out {
            map[p] = o;
        }
    }
    map
}

/// Writes the toy scene into `dir` in the upstream formats and returns its truth.
pub fn write_toy_scene(dir: &Path, spec: &ToySpec) -> Result<ToyTruth, SceneError> {
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let (raw, object_of_gaussian) = build_gaussians(spec, &mut rng);
    let n_objects = spec.objects + 1;
    let prototypes: Vec<f32> = (0..n_objects)
        .flat_map(|_| unit(&mut rng, spec.dim))
        .collect();
    std::fs::create_dir_all(dir.join("language_features")).map_err(|e| SceneError::io(dir, e))?;
    ply::write_ply(&dir.join("point_cloud.ply"), &raw)?;
    let gaussians = ply::read_gaussians(&dir.join("point_cloud.ply"), false)?;

    let f = spec.width as f64 * 0.9;
    let cams: Vec<Camera> = (0..spec.views)
        .map(|i| {
            // A continuous arc, like a video walk: neighbouring views overlap strongly.
            let angle = i as f64 / spec.views as f64 * std::f64::consts::TAU * 0.5;
            orbit_camera(
                &format!("frame_{:05}", i + 1),
                angle,
                3.6,
                2.0,
                spec.width,
                spec.height,
                f,
            )
        })
        .collect();
    cameras::write_cameras_json(&dir.join("cameras.json"), &cams)?;

    let seeds: Vec<u64> = (0..cams.len()).map(|_| rng.random()).collect();
    cams.par_iter()
        .zip(seeds)
        .try_for_each(|(cam, seed)| -> Result<(), SceneError> {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let map = object_map(&gaussians, &object_of_gaussian, n_objects, cam);
            // Local mask per visible object, in object order.
            let mut local = vec![-1i32; n_objects];
            let mut visible = Vec::new();
            for &o in &map {
                if o >= 0 && local[o as usize] < 0 {
                    local[o as usize] = 0;
                }
            }
            for (o, l) in local.iter_mut().enumerate() {
                if *l == 0 {
                    *l = visible.len() as i32;
                    visible.push(o);
                }
            }
            let k = visible.len() as i32;
            // Four levels with identical object maps; level j's ids follow all of level < j.
            let pixels = map.len();
            let mut seg = vec![-1i32; 4 * pixels];
            for level in 0..4 {
                for (p, &o) in map.iter().enumerate() {
                    if o >= 0 {
                        seg[level * pixels + p] = level as i32 * k + local[o as usize];
                    }
                }
            }
            let mut features = Vec::with_capacity(4 * visible.len() * spec.dim);
            for _ in 0..4 {
                for &o in &visible {
                    let proto = &prototypes[o * spec.dim..(o + 1) * spec.dim];
                    let noisy: Vec<f32> = proto
                        .iter()
                        .map(|v| v + spec.feature_noise * gaussian(&mut rng))
                        .collect();
                    let n = noisy.iter().map(|x| x * x).sum::<f32>().sqrt();
                    features.extend(noisy.iter().map(|x| x / n));
                }
            }
            language::write_language_features(
                &dir.join("language_features"),
                &cam.name,
                &seg,
                cam.height as usize,
                cam.width as usize,
                &features,
                spec.dim,
            )
        })?;
    Ok(ToyTruth {
        object_of_gaussian,
        prototypes,
        dim: spec.dim,
        cameras: cams,
    })
}

/// Standard normal sample (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}
