//! Measures selection rules on a scene with ground truth in the scene_tiny layout
//! (`gt/queries.json`, `gt/gaussian_object.npy`, `gt/test_cameras.json`, `gt/test_masks/`):
//! top1 and multi with several δ, LERF-OVS 2D protocol (alpha > 0.7 at held-out cameras) and
//! 3D precision/recall over Gaussians.
//!
//! cargo run --release --example tiny_select -- SCENE_DIR FIELD_DIR

use std::path::PathBuf;

use lightsplat_core::field::Field;
use lightsplat_core::query::{self, SelectMode};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{cameras, SceneSource};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let scene = PathBuf::from(
        args.get(1)
            .map(String::as_str)
            .unwrap_or("../shared/testdata/scene_tiny"),
    );
    let field_dir = PathBuf::from(args.get(2).map(String::as_str).unwrap_or("/tmp/tiny_field"));
    let (field, _) = Field::load(&field_dir)?;
    let source = SceneSource::open(&scene)?;
    let g = source.load_gaussians(false)?;
    let (_, objects) = lightsplat_core::npy::read_i32(&scene.join("gt/gaussian_object.npy"))?;
    let queries: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scene.join("gt/queries.json"))?)?;
    let cams = cameras::read_cameras_json(&scene.join("gt/test_cameras.json"))?;
    let modes = [
        ("top1", SelectMode::Top1),
        ("multi δ=0.02", SelectMode::Multi { delta: 0.02 }),
        ("multi δ=0.05", SelectMode::Multi { delta: 0.05 }),
        ("multi δ=0.10", SelectMode::Multi { delta: 0.10 }),
    ];
    println!(
        "{:<14} {:>8} {:>9} {:>8} {:>8}",
        "mode", "mIoU2D", "mAcc@.25", "prec3D", "rec3D"
    );
    for (name, mode) in modes {
        let (mut ious, mut prec, mut rec) = (vec![], vec![], vec![]);
        for (qi, q) in queries.as_array().unwrap().iter().enumerate() {
            let emb: Vec<f32> = q["embedding"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            let gt: Vec<i32> = q["gt_objects"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap() as i32)
                .collect();
            let sel = query::select(&field, &emb, mode)?;
            let hit = sel
                .indices
                .iter()
                .filter(|&&i| gt.contains(&objects[i as usize]))
                .count();
            let total = objects.iter().filter(|o| gt.contains(o)).count();
            prec.push(hit as f64 / sel.indices.len().max(1) as f64);
            rec.push(hit as f64 / total.max(1) as f64);
            let subset = sel.mask(g.len());
            for cam in &cams {
                let alpha = CpuBackend.alpha(&g, cam, Some(&subset))?;
                let path = scene.join(format!("gt/test_masks/{}/{:03}.png", cam.name, qi));
                let (_, _, gt_mask) =
                    lightsplat_core::image::read_binary_png(&path).map_err(anyhow::Error::msg)?;
                let (mut i, mut u) = (0usize, 0usize);
                for (a, m) in alpha.iter().zip(&gt_mask) {
                    let p = *a > 0.7;
                    i += (p && *m) as usize;
                    u += (p || *m) as usize;
                }
                ious.push(if u == 0 { 1.0 } else { i as f64 / u as f64 });
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let acc = ious.iter().filter(|&&x| x > 0.25).count() as f64 / ious.len() as f64;
        println!(
            "{:<14} {:>8.1} {:>9.1} {:>8.3} {:>8.3}",
            name,
            100.0 * mean(&ious),
            100.0 * acc,
            mean(&prec),
            mean(&rec)
        );
    }
    Ok(())
}
