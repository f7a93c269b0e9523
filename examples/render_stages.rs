//! Where one CPU view's time goes: culling and projection of the bound scene, then sorting and
//! binning, then blending with fused injection (and, beside it, the plain alpha blending), per view (medians over the views and runs), and
//! the work counts behind them. With a fourth argument, only the blending of the first view,
//! that many times (for profiling the blending loop under `perf record`).
//!
//! cargo run --release --example render_stages -- SCENE_DIR [views] [runs] [blend-only-repeats]

#[path = "common/sampled_views.rs"]
mod sampled_views;

use std::time::Instant;

use lightsplat_core::distill::{DistillParams, Preset};
use lightsplat_core::render::chunks::ChunkedScene;
use lightsplat_core::render::contrib::contributions;
use lightsplat_core::render::cpu::{alpha_image, PreparedView, ViewScratch};
use lightsplat_core::render::project::ViewTransform;

fn median(v: &[f64]) -> f64 {
    lightsplat_core::stats::median(v).unwrap_or(0.0)
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let scene = a.get(1).ok_or_else(|| {
        anyhow::anyhow!("usage: render_stages SCENE_DIR [views] [runs] [blend-only-repeats]")
    })?;
    let n_views: usize = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let runs: usize = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let (g, views) = sampled_views::load(scene, n_views)?;
    let first = &views[0]; // `sampled_views::load` returns at least one
    let t = Instant::now();
    let chunked = ChunkedScene::new(&g);
    let bind = t.elapsed().as_secs_f64();
    // τ_contrib of the scannet and lerf presets.
    let threshold = DistillParams::preset(Preset::Scannet).contrib;
    let mut view = PreparedView::empty();
    let mut scratch = ViewScratch::default();
    if let Some(reps) = a.get(4) {
        let reps: usize = reps.parse()?;
        view.prepare_from_scene(&chunked, &first.camera, None, &mut scratch);
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(contributions(&view, &first.mask_ids, threshold));
        }
        println!(
            "blend+inject only, first view: {:.4}s per run over {reps} runs",
            t.elapsed().as_secs_f64() / reps.max(1) as f64
        );
        return Ok(());
    }
    let (mut visible, mut prepare, mut blend, mut alpha) = (vec![], vec![], vec![], vec![]);
    let (mut splats, mut pairs, mut blends) = (0usize, 0usize, 0usize);
    let mut parts: Vec<Vec<_>> = (0..64).map(|_| Vec::new()).collect();
    for _ in 0..runs {
        for v in &views {
            let transform = ViewTransform::new(&v.camera);
            // Culling and projection alone; `prepare_from_scene` repeats them before sorting and
            // binning, whose time is the difference of the two.
            let t = Instant::now();
            chunked.visible_into(&transform, None, &mut parts);
            visible.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            view.prepare_from_scene(&chunked, &v.camera, None, &mut scratch);
            prepare.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            let c = contributions(&view, &v.mask_ids, threshold);
            blend.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            std::hint::black_box(alpha_image(&view));
            alpha.push(t.elapsed().as_secs_f64());
            splats += view.kernels.len();
            pairs += view.pair_count();
            blends += c.masks.iter().map(|m| m.gaussians.len()).sum::<usize>();
        }
    }
    let n = (runs * views.len()).max(1);
    println!(
        "{} Gaussians, {} views x {runs} runs at {}x{}; bind {bind:.3}s",
        g.len(),
        views.len(),
        first.camera.width,
        first.camera.height
    );
    println!(
        "per view (median): cull+project {:.4}s, prepare (cull+project+sort+bin) {:.4}s, blend+inject {:.4}s, plain alpha blend {:.4}s",
        median(&visible),
        median(&prepare),
        median(&blend),
        median(&alpha)
    );
    println!(
        "per view (mean): {} visible splats, {} (tile, splat) pairs, {} (mask, Gaussian) pairs",
        splats / n,
        pairs / n,
        blends / n
    );
    Ok(())
}
