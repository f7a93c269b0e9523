//! Helpers shared by the scene tests.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::colmap::rotation_from_quaternion;
use super::Camera;

/// Path of the independent reference scene, or `None` after a SKIP line (a failure under
/// `REQUIRE_TESTDATA`).
pub(crate) fn scene_tiny() -> Option<std::path::PathBuf> {
    lightsplat_testkit::scene_tiny("scene reader test")
}

/// `n` cameras with random poses and centred principal points, named `view_000`…
pub(crate) fn random_cameras(n: usize, seed: u64) -> Vec<Camera> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let q: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let width = rng.random_range(32..400u32);
            let height = rng.random_range(32..400u32);
            let f = rng.random_range(50.0..500.0);
            Camera {
                name: format!("view_{i:03}"),
                width,
                height,
                fx: f,
                fy: f * rng.random_range(0.9..1.1),
                cx: width as f64 / 2.0,
                cy: height as f64 / 2.0,
                rotation: rotation_from_quaternion(q).expect("non-zero"),
                translation: std::array::from_fn(|_| rng.random_range(-3.0..3.0)),
            }
        })
        .collect()
}

/// Max absolute difference of the world-to-camera parameters of two cameras.
pub(crate) fn pose_diff(a: &Camera, b: &Camera) -> f64 {
    let r = a.rotation.iter().flatten().zip(b.rotation.iter().flatten());
    let t = a.translation.iter().zip(&b.translation);
    r.chain(t).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}
