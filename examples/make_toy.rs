//! Writes a constructed toy scene (see `lightsplat_bench::toy`) of any size, e.g. for scaling runs:
//!
//! cargo run --release --example make_toy -- OUT_DIR [gaussians_per_object] [views] [width] [height] [objects] [dim]

use lightsplat_bench::toy::{write_toy_scene, ToySpec};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let out = a.get(1).ok_or_else(|| anyhow::anyhow!("usage: make_toy OUT_DIR [gaussians_per_object] [views] [width] [height] [objects] [dim]"))?;
    let num = |i: usize, d: usize| -> anyhow::Result<usize> {
        Ok(a.get(i).map(|s| s.parse()).transpose()?.unwrap_or(d))
    };
    let spec = ToySpec {
        gaussians_per_object: num(2, 3000)?,
        views: num(3, 32)?,
        width: num(4, 160)? as u32,
        height: num(5, 120)? as u32,
        objects: num(6, 6)?,
        dim: num(7, 64)?,
        ..ToySpec::default()
    };
    let t = std::time::Instant::now();
    let truth = write_toy_scene(std::path::Path::new(out), &spec)?;
    println!(
        "wrote {} Gaussians, {} views at {}x{} to {out} in {:.1}s",
        truth.object_of_gaussian.len(),
        spec.views,
        spec.width,
        spec.height,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
