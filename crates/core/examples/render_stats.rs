//! Per-view work and stage times of the CPU rasterizer, for profiling:
//!
//!     cargo run --release -p lightsplat-core --example render_stats -- SCENE_DIR [TAU]
//!
//! For each view: visible splats, (tile, splat) pairs, chunks culled, the time to prepare the
//! view per Gaussian and from the chunked scene (reusing the previous view's buffers) (and whether both give the same view), the
//! alpha render and the fused injection at τ_contrib = TAU (default 0.04).
use std::time::Instant;

use lightsplat_core::render::chunks::ChunkedScene;
use lightsplat_core::render::contrib::contributions;
use lightsplat_core::render::cpu::{alpha_image, PreparedView, ViewScratch};
use lightsplat_core::render::project::ViewTransform;
use lightsplat_core::scene::SceneSource;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().ok_or("usage: render_stats SCENE_DIR [TAU]")?;
    let tau: f32 = args.next().map(|t| t.parse()).transpose()?.unwrap_or(0.04);
    let source = SceneSource::open(std::path::Path::new(&dir))?;
    let g = source.load_gaussians(false)?;
    let t = Instant::now();
    let scene = ChunkedScene::new(&g);
    println!(
        "{} Gaussians; chunked in {:.1} ms ({} MiB)",
        g.len(),
        t.elapsed().as_secs_f64() * 1e3,
        scene.heap_bytes() >> 20
    );
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let mut totals = [0.0f64; 4];
    let (mut p, mut scratch) = (PreparedView::empty(), ViewScratch::default());
    for v in &source.views {
        let loaded = v.load(0)?;
        let cam = &loaded.camera;
        let t = Instant::now();
        let per_gaussian = PreparedView::new(&g, cam, None);
        let t_per_gaussian = ms(t);
        let t = Instant::now();
        p.prepare_from_scene(&scene, cam, None, &mut scratch);
        let t_chunked = ms(t);
        let same = per_gaussian.kernels == p.kernels
            && per_gaussian.tile_offsets == p.tile_offsets
            && per_gaussian.tile_entries == p.tile_entries
            && per_gaussian.entry_rects == p.entry_rects;
        let t = Instant::now();
        std::hint::black_box(alpha_image(&p));
        let t_alpha = ms(t);
        let t = Instant::now();
        let c = contributions(&p, &loaded.mask_ids, tau);
        let t_contrib = ms(t);
        let (culled, chunks) = scene.culled_chunks(&ViewTransform::new(cam));
        println!(
            "{}: {} visible, {} pairs, {culled}/{chunks} chunks culled; prepare {t_per_gaussian:.1} ms per Gaussian, {t_chunked:.1} ms chunked (same: {same}); alpha {t_alpha:.1} ms; injection {t_contrib:.1} ms ({} masks)",
            cam.name,
            p.kernels.len(),
            p.pair_count(),
            c.masks.len()
        );
        for (total, t) in totals
            .iter_mut()
            .zip([t_per_gaussian, t_chunked, t_alpha, t_contrib])
        {
            *total += t;
        }
    }
    println!(
        "total ms: prepare per Gaussian {:.1}, chunked {:.1}; alpha {:.1}; injection {:.1}",
        totals[0], totals[1], totals[2], totals[3]
    );
    Ok(())
}
