//! The CPU rasterizer against an independent implementation's conformance vectors, a brute-force
//! reference, and invariances.

use crate::common::*;
use lightsplat_core::render::cpu::{rasterize, PreparedView, TileVisitor};
use lightsplat_core::render::project::{project, ViewTransform, TILE, T_MIN};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{Camera, Gaussians};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Every pixel's blended (Gaussian, w) list and final T, gathered through the visitor API.
fn per_pixel(g: &Gaussians, cam: &Camera) -> (Vec<Vec<(u32, f32)>>, Vec<f32>) {
    struct Collect {
        lists: Vec<(usize, Vec<(u32, f32)>, f32)>,
        current: Vec<(u32, f32)>,
    }
    impl TileVisitor for Collect {
        fn blend(&mut self, _p: usize, gaussian: u32, _a: f32, w: f32) {
            self.current.push((gaussian, w));
        }
        fn end_pixel(&mut self, p: usize, t: f32) {
            let list = std::mem::take(&mut self.current);
            self.lists.push((p, list, t));
        }
    }
    let prepared = PreparedView::new(g, cam, None);
    let n = (cam.width * cam.height) as usize;
    let mut lists = vec![Vec::new(); n];
    let mut ts = vec![1.0; n];
    for tile in rasterize(&prepared, |_| Collect {
        lists: vec![],
        current: vec![],
    }) {
        for (p, l, t) in tile.lists {
            lists[p] = l;
            ts[p] = t;
        }
    }
    (lists, ts)
}

#[test]
fn matches_independent_conformance_vectors() {
    let Some(dir) = shared_testdata() else { return };
    let text =
        std::fs::read_to_string(dir.join("raster_conformance.json")).expect("read conformance");
    let doc: serde_json::Value = serde_json::from_str(&text).expect("json");
    let f = |v: &serde_json::Value| v.as_f64().expect("number");
    let arr3 = |v: &serde_json::Value| -> [f64; 3] { [f(&v[0]), f(&v[1]), f(&v[2])] };
    for case in doc["cases"].as_array().expect("cases") {
        let name = case["name"].as_str().unwrap_or("?");
        let c = &case["camera"];
        let rot = [
            arr3(&c["rotation"][0]),
            arr3(&c["rotation"][1]),
            arr3(&c["rotation"][2]),
        ];
        let cam = camera_c2w(
            "view",
            c["width"].as_u64().unwrap() as u32,
            c["height"].as_u64().unwrap() as u32,
            f(&c["fx"]),
            f(&c["fy"]),
            rot,
            arr3(&c["position"]),
        );
        let items: Vec<_> = case["gaussians"]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| {
                let p = arr3(&g["position"]).map(|v| v as f32);
                let s = arr3(&g["log_scale"]).map(|v| v as f32);
                let q = &g["rotation_wxyz"];
                let q = [
                    f(&q[0]) as f32,
                    f(&q[1]) as f32,
                    f(&q[2]) as f32,
                    f(&q[3]) as f32,
                ];
                (p, s, q, f(&g["opacity_logit"]) as f32)
            })
            .collect();
        let gs = gaussians_raw(&items);
        let exp = &case["expected"];

        // Per-Gaussian projection: radius (0 = culled) and 2D mean.
        let view = ViewTransform::new(&cam);
        for i in 0..gs.len() {
            let want_r = f(&exp["radius"][i]) as u32;
            let got = project(&gs, i, &view);
            let got_r = got.map(|s| s.radius).unwrap_or(0);
            assert_eq!(got_r, want_r, "{name}: radius of Gaussian {i}");
            if let Some(s) = got {
                let m = &exp["mean2d"][i];
                assert!(
                    (s.kernel.mean[0] as f64 - f(&m[0])).abs() < 1e-4,
                    "{name}: mean2d x of {i}"
                );
                assert!(
                    (s.kernel.mean[1] as f64 - f(&m[1])).abs() < 1e-4,
                    "{name}: mean2d y of {i}"
                );
            }
        }

        let (lists, ts) = per_pixel(&gs, &cam);
        let pixels = exp["pixels"].as_array().unwrap();
        assert_eq!(pixels.len(), lists.len(), "{name}: pixel count");
        let mut max_err = 0.0f64;
        for (p, want) in pixels.iter().enumerate() {
            let want_list: Vec<(u32, f64)> = want["contrib"]
                .as_array()
                .unwrap()
                .iter()
                .map(|e| (f(&e[0]) as u32, f(&e[1])))
                .collect();
            let got = &lists[p];
            let ids_got: Vec<u32> = got.iter().map(|e| e.0).collect();
            let ids_want: Vec<u32> = want_list.iter().map(|e| e.0).collect();
            assert_eq!(ids_got, ids_want, "{name}: pixel {p} blended list");
            for (g, w) in got.iter().zip(&want_list) {
                max_err = max_err.max((g.1 as f64 - w.1).abs());
            }
            max_err = max_err.max((ts[p] as f64 - f(&want["T"])).abs());
        }
        assert!(max_err < 1e-5, "{name}: max |w - w_ref| = {max_err}");
    }
}

/// Brute force: every pixel walks every Gaussian whose tile rect covers it, depth-sorted.
fn brute_force(g: &Gaussians, cam: &Camera) -> (Vec<Vec<(u32, f32)>>, Vec<f32>) {
    let view = ViewTransform::new(cam);
    let mut splats: Vec<_> = (0..g.len())
        .filter_map(|i| project(g, i, &view))
        .filter(|s| s.tile_count() > 0)
        .collect();
    splats.sort_by(|a, b| a.depth.total_cmp(&b.depth).then(a.index().cmp(&b.index())));
    let n = (cam.width * cam.height) as usize;
    let mut lists = vec![Vec::new(); n];
    let mut ts = vec![1.0; n];
    for y in 0..cam.height {
        for x in 0..cam.width {
            let (tx, ty) = (x / TILE, y / TILE);
            let mut t = 1.0f32;
            for s in &splats {
                if !(tx >= s.tile_min[0]
                    && tx < s.tile_max[0]
                    && ty >= s.tile_min[1]
                    && ty < s.tile_max[1])
                {
                    continue;
                }
                let Some(a) = s.kernel.alpha_at(x as f32, y as f32) else {
                    continue;
                };
                if t * (1.0 - a) < T_MIN {
                    break;
                }
                lists[(y * cam.width + x) as usize].push((s.index(), a * t));
                t *= 1.0 - a;
            }
            ts[(y * cam.width + x) as usize] = t;
        }
    }
    (lists, ts)
}

#[test]
fn equals_brute_force_on_random_scenes() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..6 {
        let g = random_scene(&mut rng, 400);
        let cam = random_camera(&mut rng);
        let (got, got_t) = per_pixel(&g, &cam);
        let (want, want_t) = brute_force(&g, &cam);
        let mut blended = 0;
        for p in 0..got.len() {
            assert_eq!(got[p].len(), want[p].len(), "pixel {p}");
            for (a, b) in got[p].iter().zip(&want[p]) {
                assert_eq!(a.0, b.0);
                assert!((a.1 - b.1).abs() <= 1e-6, "pixel {p}: {} vs {}", a.1, b.1);
            }
            assert!((got_t[p] - want_t[p]).abs() <= 1e-6);
            blended += got[p].len();
        }
        assert!(
            blended > 1000,
            "the random scene should actually cover the image ({blended})"
        );
    }
}

#[test]
fn empty_scene_renders_nothing() {
    let cam = identity_camera(40, 30, 30.0);
    let alpha = CpuBackend.alpha(&Gaussians::default(), &cam, None).unwrap();
    assert_eq!(alpha.len(), 1200);
    assert!(alpha.iter().all(|&a| a == 0.0));
}

fn one(p: [f32; 3], log_s: f32, logit: f32) -> ([f32; 3], [f32; 3], [f32; 4], f32) {
    (p, [log_s; 3], [1.0, 0.0, 0.0, 0.0], logit)
}

#[test]
fn culled_gaussians_change_nothing() {
    let cam = identity_camera(64, 48, 50.0);
    let base = vec![
        one([0.0, 0.0, 3.0], -1.5, 2.0),
        one([0.3, 0.1, 4.0], -1.2, 1.0),
    ];
    let reference = CpuBackend.alpha(&gaussians_raw(&base), &cam, None).unwrap();
    for extra in [
        one([0.0, 0.0, -2.0], -1.0, 5.0), // behind the camera
        one([0.0, 0.0, 0.1], -1.0, 5.0),  // in front of the near plane 0.2
        one([50.0, 0.0, 3.0], -3.0, 5.0), // far off-screen
    ] {
        let mut items = base.clone();
        items.push(extra);
        let got = CpuBackend
            .alpha(&gaussians_raw(&items), &cam, None)
            .unwrap();
        assert_eq!(got, reference, "adding {extra:?} changed the image");
    }
}

#[test]
fn huge_gaussian_covers_the_whole_image_and_stays_finite() {
    let cam = identity_camera(64, 48, 50.0);
    let g = gaussians_raw(&[one([0.0, 0.0, 2.0], 3.0, 3.0)]);
    let alpha = CpuBackend.alpha(&g, &cam, None).unwrap();
    assert!(alpha
        .iter()
        .all(|a| a.is_finite() && *a > 0.9 && *a <= 0.99 + 1e-6));
}

#[test]
fn hidden_gaussians_do_not_change_visible_pixels() {
    // A wall of opaque Gaussians saturates T; Gaussians behind it change no contribution list.
    let cam = identity_camera(48, 32, 40.0);
    let mut wall = Vec::new();
    for i in -6..=6 {
        for j in -4..=4 {
            wall.push(one([i as f32 * 0.12, j as f32 * 0.12, 2.0], -2.0, 8.0));
        }
    }
    let mut with_hidden = wall.clone();
    for k in 0..20 {
        with_hidden.push(one([(k as f32 - 10.0) * 0.05, 0.0, 3.5], -2.0, 3.0));
    }
    let (a, ta) = per_pixel(&gaussians_raw(&wall), &cam);
    let (b, tb) = per_pixel(&gaussians_raw(&with_hidden), &cam);
    let mut checked = 0;
    for p in 0..a.len() {
        if ta[p] < 0.02 {
            // Saturated pixel: the hidden Gaussians must not appear.
            assert_eq!(a[p], b[p], "pixel {p}");
            checked += 1;
        }
    }
    assert!(
        checked > 500,
        "the wall should saturate most pixels ({checked})"
    );
    let _ = tb;
}

#[test]
fn pixel_centre_convention() {
    // A Gaussian on the optical axis projects to ((W-1)/2, (H-1)/2); with an even-sized image it
    // falls between pixels, so the four centre pixels get equal weight.
    let cam = identity_camera(48, 32, 40.0);
    let g = gaussians_raw(&[one([0.0, 0.0, 3.0], -2.3, 2.0)]);
    let view = ViewTransform::new(&cam);
    let s = project(&g, 0, &view).unwrap();
    assert!((s.kernel.mean[0] - 23.5).abs() < 1e-6 && (s.kernel.mean[1] - 15.5).abs() < 1e-6);
    let alpha = CpuBackend.alpha(&g, &cam, None).unwrap();
    let at = |x: usize, y: usize| alpha[y * 48 + x];
    let c = at(23, 15);
    for (x, y) in [(24, 15), (23, 16), (24, 16)] {
        assert!((at(x, y) - c).abs() < 1e-6);
    }
    assert!(c > at(22, 15) && c > at(23, 14));
    // Shifted by one pixel in x: x = z / fx moves the centre to 24.5 exactly.
    let g = gaussians_raw(&[one([3.0 / 40.0, 0.0, 3.0], -2.3, 2.0)]);
    let s = project(&g, 0, &view).unwrap();
    assert!((s.kernel.mean[0] - 24.5).abs() < 1e-5);
}

#[test]
fn subset_alpha_equals_scene_without_the_others() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let g = random_scene(&mut rng, 300);
    let cam = random_camera(&mut rng);
    let subset: Vec<bool> = (0..g.len()).map(|i| i % 3 == 0).collect();
    let got = CpuBackend.alpha(&g, &cam, Some(&subset)).unwrap();
    let mut only = Gaussians::default();
    for i in (0..g.len()).filter(|i| i % 3 == 0) {
        only.positions.push(g.positions[i]);
        only.scales.push(g.scales[i]);
        only.rotations.push(g.rotations[i]);
        only.opacities.push(g.opacities[i]);
    }
    let want = CpuBackend.alpha(&only, &cam, None).unwrap();
    assert_eq!(got, want);
}

#[test]
fn rgb_of_degree_zero_is_constant_colour_times_alpha() {
    let cam = identity_camera(32, 32, 30.0);
    let mut g = gaussians_raw(&[one([0.0, 0.0, 2.0], -1.5, 2.0)]);
    g.sh_degree = 0;
    // f_dc such that 0.5 + C0·f_dc = (1, 0.5, 0).
    let c0 = 0.282_094_79f32;
    g.sh = vec![0.5 / c0, 0.0, -0.5 / c0];
    let rgb = CpuBackend.rgb(&g, &cam, [0.0; 3]).unwrap();
    let alpha = CpuBackend.alpha(&g, &cam, None).unwrap();
    for (c, a) in rgb.iter().zip(&alpha) {
        assert!((c[0] - a).abs() < 1e-5 && (c[1] - 0.5 * a).abs() < 1e-5 && c[2].abs() < 1e-5);
    }
}

#[test]
fn sh_degree_one_follows_the_view_direction() {
    use lightsplat_core::render::sh;
    // Only the degree-1 coefficient along +z is set: colour = 0.5 + C1·z·k (INRIA's sign: +C1·z).
    let c1 = 0.488_602_51f32;
    let mut coeffs = vec![0.0f32; 4 * 3];
    coeffs[2 * 3] = 0.4; // coefficient 2 (z), channel 0
    let toward = sh::eval(&coeffs, 1, [0.0, 0.0, 1.0]);
    let away = sh::eval(&coeffs, 1, [0.0, 0.0, -1.0]);
    assert!((toward[0] - (0.5 + c1 * 0.4)).abs() < 1e-6);
    assert!((away[0] - (0.5 - c1 * 0.4)).abs() < 1e-6);
    assert_eq!(toward[1], 0.5);
    // Degree 3 terms vanish along an axis where their polynomials are zero (x = y = 0 for the
    // y(3x²−y²) term, coefficient 9).
    let mut coeffs = vec![0.0f32; 16 * 3];
    coeffs[9 * 3] = 1.0;
    assert!((sh::eval(&coeffs, 3, [0.0, 0.0, 1.0])[0] - 0.5).abs() < 1e-6);
    // Along +y: C3₀·y·(3x² − y²) = −0.5900436·(−1).
    assert!((sh::eval(&coeffs, 3, [0.0, 1.0, 0.0])[0] - (0.5 + 0.590_043_6)).abs() < 1e-6);
}
