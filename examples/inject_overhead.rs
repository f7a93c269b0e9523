//! Fused-injection overhead: per view, a plain RGB render vs the render with fused injection,
//! same Gaussians, same camera, same backend. Prints per-stage medians and their ratio.
//!
//! cargo run --release --example inject_overhead -- SCENE_DIR [views] [runs]

#[path = "common/sampled_views.rs"]
mod sampled_views;

use std::time::Instant;

use lightsplat_core::render::cpu::PreparedView;
use lightsplat_core::render::{Backend, CpuBackend};

fn median(v: Vec<f64>) -> f64 {
    lightsplat_core::stats::median(&v).unwrap_or(0.0)
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let scene = a
        .get(1)
        .ok_or_else(|| anyhow::anyhow!("usage: inject_overhead SCENE_DIR [views] [runs]"))?;
    let n_views: usize = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let runs: usize = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let (g, views) = sampled_views::load(scene, n_views)?;
    let (mut plain, mut fused, mut prep) = (vec![], vec![], vec![]);
    for _ in 0..runs {
        for v in &views {
            let t = Instant::now();
            let img = CpuBackend.rgb(&g, &v.camera, [0.0; 3])?;
            plain.push(t.elapsed().as_secs_f64());
            std::hint::black_box(img);
            let t = Instant::now();
            let c = CpuBackend.contributions(&g, &v.camera, &v.mask_ids, 0.04)?;
            fused.push(t.elapsed().as_secs_f64());
            std::hint::black_box(c);
            let t = Instant::now();
            let p = PreparedView::new(&g, &v.camera, None);
            prep.push(t.elapsed().as_secs_f64());
            std::hint::black_box(p);
        }
    }
    let (p, f, pr) = (median(plain), median(fused), median(prep));
    println!(
        "{} Gaussians, {} views x {runs} runs, {}x{}",
        g.len(),
        views.len(),
        views[0].camera.width,
        views[0].camera.height
    );
    println!("per view (median): project+sort+bin {pr:.3}s, plain RGB render {p:.3}s, render+fused injection {f:.3}s");
    println!("ratio fused / plain: {:.2}", f / p);
    Ok(())
}
