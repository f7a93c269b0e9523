//! The CPU rasterizer against an independent implementation's conformance vectors, a brute-force
//! reference, and invariances.

use crate::common::*;
use lightsplat_core::render::cpu::{rasterize, PreparedView, TileVisitor};
use lightsplat_core::render::project::{project, ViewTransform};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{Camera, Gaussians};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A pixel, its blended (Gaussian, w) list, its final T.
type PixelList = (usize, Vec<(u32, f32)>, f32);

/// Per pixel: the (Gaussian, w) list, the final T, and whether a decision was borderline.
type Reference = (Vec<Vec<(u32, f64)>>, Vec<f64>, Vec<bool>);

/// Every pixel's blended (Gaussian, w) list and final T, gathered through the visitor API.
fn per_pixel(g: &Gaussians, cam: &Camera) -> (Vec<Vec<(u32, f32)>>, Vec<f32>) {
    struct Collect {
        lists: Vec<PixelList>,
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

/// An independent reference, written from the conventions in docs/design.md ("Rasterization")
/// and nothing of the renderer: the INRIA / gsplat forward pass in plain f64, every pixel walking every Gaussian whose tile rectangle
/// covers it, front to back. Returns per pixel the blended (Gaussian, w) list and the final T,
/// and whether a decision at that pixel sat within a hair of a threshold (α at 1/255, or T
/// crossing 1e-4), where f32 and f64 arithmetic may legitimately decide differently.
fn reference_f64(g: &Gaussians, cam: &Camera) -> Reference {
    struct RefSplat {
        index: u32,
        depth: f64,
        u: f64,
        v: f64,
        conic: [f64; 3],
        opacity: f64,
        rect: [i64; 4],
    }
    let (w, h) = (cam.width as f64, cam.height as f64);
    let tiles = [
        cam.width.div_ceil(16) as i64,
        cam.height.div_ceil(16) as i64,
    ];
    let r = cam.rotation;
    let mut splats = Vec::new();
    for i in 0..g.len() {
        let p = g.positions[i].map(f64::from);
        let x = [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + cam.translation[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + cam.translation[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + cam.translation[2],
        ];
        let z = x[2];
        if !(z > 0.2) {
            continue;
        }
        // Σ = R S Sᵀ Rᵀ with R from the normalised (w, x, y, z) quaternion.
        let q = g.rotations[i].map(f64::from);
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let (qw, qx, qy, qz) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
        let rq = [
            [
                1.0 - 2.0 * (qy * qy + qz * qz),
                2.0 * (qx * qy - qw * qz),
                2.0 * (qx * qz + qw * qy),
            ],
            [
                2.0 * (qx * qy + qw * qz),
                1.0 - 2.0 * (qx * qx + qz * qz),
                2.0 * (qy * qz - qw * qx),
            ],
            [
                2.0 * (qx * qz - qw * qy),
                2.0 * (qy * qz + qw * qx),
                1.0 - 2.0 * (qx * qx + qy * qy),
            ],
        ];
        let sc = g.scales[i].map(f64::from);
        let mut sigma = [[0.0f64; 3]; 3];
        for a in 0..3 {
            for b in 0..3 {
                sigma[a][b] = (0..3).map(|k| rq[a][k] * sc[k] * sc[k] * rq[b][k]).sum();
            }
        }
        // J at x/z, y/z clamped to ±1.3·tan(fov/2); Σ2D = J W Σ Wᵀ Jᵀ + 0.3 I.
        let (lx, ly) = (1.3 * w / (2.0 * cam.fx), 1.3 * h / (2.0 * cam.fy));
        let tx = (x[0] / z).clamp(-lx, lx) * z;
        let ty = (x[1] / z).clamp(-ly, ly) * z;
        let j = [
            [cam.fx / z, 0.0, -cam.fx * tx / (z * z)],
            [0.0, cam.fy / z, -cam.fy * ty / (z * z)],
        ];
        let mut t = [[0.0f64; 3]; 2]; // J W
        for a in 0..2 {
            for b in 0..3 {
                t[a][b] = (0..3).map(|k| j[a][k] * r[k][b]).sum();
            }
        }
        let mut cov = [[0.0f64; 2]; 2];
        for a in 0..2 {
            for b in 0..2 {
                cov[a][b] = (0..3)
                    .map(|k| (0..3).map(|l| t[a][k] * sigma[k][l] * t[b][l]).sum::<f64>())
                    .sum();
            }
        }
        let (ca, cb, cc) = (cov[0][0] + 0.3, cov[0][1], cov[1][1] + 0.3);
        let det = ca * cc - cb * cb;
        if !(det > 0.0) {
            continue;
        }
        let mid = 0.5 * (ca + cc);
        let radius = (3.0 * (mid + (mid * mid - det).max(0.1).sqrt()).sqrt()).ceil();
        // Pixel centres at integer coordinates.
        let u = cam.fx * x[0] / z + cam.cx - 0.5;
        let v = cam.fy * x[1] / z + cam.cy - 0.5;
        // gsplat: the 3σ square entirely outside the image is culled.
        if u + radius <= 0.0 || u - radius >= w || v + radius <= 0.0 || v - radius >= h {
            continue;
        }
        // INRIA's rectangle: truncation toward zero, then clamping to the grid.
        let cl = |f: f64, hi: i64| (f as i64).clamp(0, hi);
        let rect = [
            cl((u - radius) / 16.0, tiles[0]),
            cl((v - radius) / 16.0, tiles[1]),
            cl((u + radius + 15.0) / 16.0, tiles[0]),
            cl((v + radius + 15.0) / 16.0, tiles[1]),
        ];
        let opacity = g.opacities[i] as f64;
        if !(opacity > 0.0) {
            continue;
        }
        splats.push(RefSplat {
            index: i as u32,
            depth: z,
            u,
            v,
            conic: [cc / det, -cb / det, ca / det],
            opacity,
            rect,
        });
    }
    splats.sort_by(|a, b| a.depth.total_cmp(&b.depth).then(a.index.cmp(&b.index)));
    let npx = (cam.width * cam.height) as usize;
    let (mut lists, mut ts, mut near) = (vec![Vec::new(); npx], vec![1.0; npx], vec![false; npx]);
    for py in 0..cam.height {
        for px in 0..cam.width {
            let (tx, ty) = ((px / 16) as i64, (py / 16) as i64);
            let p = (py * cam.width + px) as usize;
            let mut t = 1.0f64;
            for s in &splats {
                if !(tx >= s.rect[0] && tx < s.rect[2] && ty >= s.rect[1] && ty < s.rect[3]) {
                    continue;
                }
                let (dx, dy) = (s.u - px as f64, s.v - py as f64);
                let power =
                    -0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) - s.conic[1] * dx * dy;
                if power > 0.0 {
                    continue;
                }
                let alpha = (s.opacity * power.exp()).min(0.99);
                if (alpha - 1.0 / 255.0).abs() < 1e-5 {
                    near[p] = true;
                }
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                let next = t * (1.0 - alpha);
                if (next - 1e-4).abs() < 1e-6 {
                    near[p] = true;
                }
                if next < 1e-4 {
                    break;
                }
                lists[p].push((s.index, alpha * t));
                t = next;
            }
            ts[p] = t;
        }
    }
    (lists, ts, near)
}

#[test]
fn equals_an_independent_f64_reference_on_random_scenes() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut blended, mut pixels, mut borderline) = (0usize, 0usize, 0usize);
    for round in 0..6 {
        let g = random_scene(&mut rng, 400);
        let cam = random_camera(&mut rng);
        let (got, got_t) = per_pixel(&g, &cam);
        let (want, want_t, near) = reference_f64(&g, &cam);
        for p in 0..got.len() {
            pixels += 1;
            let ids = |l: &[(u32, f64)]| l.iter().map(|e| e.0).collect::<Vec<_>>();
            let got_ids: Vec<u32> = got[p].iter().map(|e| e.0).collect();
            if got_ids != ids(&want[p]) {
                // Only a decision within a hair of a threshold may differ (f32 vs f64).
                assert!(
                    near[p],
                    "round {round} pixel {p}: blended {got_ids:?}, reference {:?}",
                    ids(&want[p])
                );
                borderline += 1;
                continue;
            }
            for (a, b) in got[p].iter().zip(&want[p]) {
                assert!(
                    (a.1 as f64 - b.1).abs() <= 1e-5,
                    "round {round} pixel {p}: w {} vs {}",
                    a.1,
                    b.1
                );
            }
            assert!((got_t[p] as f64 - want_t[p]).abs() <= 1e-5, "pixel {p}: T");
            blended += got[p].len();
        }
    }
    assert!(
        blended > 6000,
        "the random scenes should actually cover the images ({blended})"
    );
    assert!(
        borderline * 1000 <= pixels,
        "{borderline} of {pixels} pixels differ at a threshold"
    );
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
