//! What the render benchmarks among the examples load: a scene's Gaussians and `n_views` of its
//! views, evenly spaced, with their masks at SAM level 3.

use lightsplat_core::scene::{Gaussians, LoadedView, SceneSource};

pub fn load(scene: &str, n_views: usize) -> anyhow::Result<(Gaussians, Vec<LoadedView>)> {
    let source = SceneSource::open(std::path::Path::new(scene))?;
    let gaussians = source.load_gaussians(true)?;
    let step = (source.views.len() / n_views.max(1)).max(1);
    let views: Vec<LoadedView> = source
        .views
        .iter()
        .step_by(step)
        .take(n_views)
        .map(|v| v.load(3))
        .collect::<Result<_, _>>()?;
    if views.is_empty() {
        anyhow::bail!("{scene}: the scene has no views");
    }
    Ok((gaussians, views))
}
