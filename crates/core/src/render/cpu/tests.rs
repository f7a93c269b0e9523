//! The splat-major blending against the pixel-major loop it replaced, bit for bit.
use super::view::depth_sort;
use super::*;
use crate::render::contrib::{compact_tile, contributions, ViewContributions};
use crate::render::project::{project, Kernel, Splat, ViewTransform, TILE, T_MIN};
use crate::scene::{Camera, Gaussians};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Random Gaussians in front of `camera`, many of them elongated, large or faint.
fn scene(rng: &mut ChaCha8Rng, n: usize) -> Gaussians {
    let mut g = Gaussians::default();
    for _ in 0..n {
        g.positions.push([
            rng.random_range(-2.5..2.5),
            rng.random_range(-2.0..2.0),
            rng.random_range(-1.0..6.0),
        ]);
        let base: f32 = rng.random_range(-5.0..-0.5);
        let stretch: f32 = if rng.random_bool(0.4) {
            rng.random_range(0.0..5.0)
        } else {
            0.0
        };
        g.scales.push(
            [
                base + stretch,
                base + rng.random_range(-0.5..0.5),
                base - stretch,
            ]
            .map(f32::exp),
        );
        let q: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let n = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-6);
        g.rotations.push(q.map(|v| v / n));
        let logit: f32 = rng.random_range(-7.0..7.0);
        g.opacities.push(1.0 / (1.0 + (-logit).exp()));
    }
    g
}

fn camera(rng: &mut ChaCha8Rng, w: u32, h: u32) -> Camera {
    let eye = [
        rng.random_range(-0.3..0.3),
        rng.random_range(-0.3..0.3),
        rng.random_range(-1.5..-0.5),
    ];
    let target = [
        rng.random_range(-0.5..0.5),
        rng.random_range(-0.5..0.5),
        3.0,
    ];
    Camera::look_at("r", eye, target, w, h, w as f64 * 0.8)
}

/// Per pixel: its index, its blends (Gaussian, α, w) in order, and its final transmittance.
type PixelTrace = Vec<(usize, Vec<(u32, f32, f32)>, f32)>;

/// The pixel-major loop of the previous rasterizer: every pixel walks its tile's whole list.
fn reference(prepared: &PreparedView) -> PixelTrace {
    let grid = prepared.grid;
    let mut out = Vec::new();
    for t in 0..grid.tile_count() {
        let (tx, ty) = (t as u32 % grid.tiles_x, t as u32 / grid.tiles_x);
        let list = &prepared.tile_entries
            [prepared.tile_offsets[t] as usize..prepared.tile_offsets[t + 1] as usize];
        let local: Vec<Kernel> = list.iter().map(|&k| prepared.kernels[k as usize]).collect();
        for py in ty * TILE..((ty + 1) * TILE).min(grid.height) {
            for px in tx * TILE..((tx + 1) * TILE).min(grid.width) {
                let pixel = py as usize * grid.width as usize + px as usize;
                let mut blends = Vec::new();
                let mut transmittance = 1.0f32;
                for s in &local {
                    let Some(alpha) = s.alpha_at(px as f32, py as f32) else {
                        continue;
                    };
                    let next = transmittance * (1.0 - alpha);
                    if next < T_MIN {
                        break;
                    }
                    blends.push((s.index, alpha, alpha * transmittance));
                    transmittance = next;
                }
                out.push((pixel, blends, transmittance));
            }
        }
    }
    out
}

fn visited(prepared: &PreparedView) -> PixelTrace {
    struct Collect {
        out: PixelTrace,
        current: Vec<(u32, f32, f32)>,
    }
    impl TileVisitor for Collect {
        fn blend(&mut self, _: usize, g: u32, a: f32, w: f32) {
            self.current.push((g, a, w));
        }
        fn end_pixel(&mut self, pixel: usize, t: f32) {
            let blends = std::mem::take(&mut self.current);
            self.out.push((pixel, blends, t));
        }
    }
    rasterize(prepared, |_| Collect {
        out: Vec::new(),
        current: Vec::new(),
    })
    .into_iter()
    .flat_map(|c| c.out)
    .collect()
}

#[test]
fn splat_major_blending_equals_the_pixel_major_loop_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for round in 0..6 {
        let (w, h) = [(77, 53), (160, 120), (33, 200)][round % 3];
        let g = scene(&mut rng, 4000);
        let cam = camera(&mut rng, w, h);
        let prepared = PreparedView::new(&g, &cam, None);
        assert!(
            prepared.kernels.len() > 500,
            "round {round}: a scene worth testing"
        );
        let want = reference(&prepared);
        let blends: usize = want.iter().map(|p| p.1.len()).sum();
        assert!(blends > 1000, "round {round}: {blends} blends");
        // The visitor API: the same calls in the same order, the same bits.
        let got = visited(&prepared);
        assert!(got == want, "round {round}: visitor sequence differs");
        // Alpha and colour images.
        let alpha = alpha_image(&prepared);
        let colours: Vec<[f32; 3]> = (0..g.len())
            .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
            .collect();
        let bg = [0.2, 0.5, 0.9];
        let rgb = rgb_image(&prepared, &colours, bg);
        for (pixel, list, t) in &want {
            assert_eq!(
                alpha[*pixel].to_bits(),
                (1.0 - t).to_bits(),
                "alpha at {pixel}"
            );
            let mut c = [0.0f32; 3];
            for &(gi, _, wt) in list {
                for (acc, v) in c.iter_mut().zip(&colours[gi as usize]) {
                    *acc += wt * v;
                }
            }
            for (v, b) in c.iter_mut().zip(bg) {
                *v += t * b;
            }
            assert_eq!(
                rgb[*pixel].map(f32::to_bits),
                c.map(f32::to_bits),
                "rgb at {pixel}"
            );
        }
        // Fused injection, pixel-major as before: per tile, pixels row-major.
        let mask_ids: Vec<i32> = (0..(w * h) as usize)
            .map(|p| ((p % w as usize) / 13) as i32 - (p / w as usize).is_multiple_of(7) as i32)
            .collect();
        let tau = 0.01;
        let mut per_tile: Vec<Vec<(u64, f32)>> = vec![Vec::new(); prepared.grid.tile_count()];
        for (pixel, list, _) in &want {
            let (px, py) = (*pixel as u32 % w, *pixel as u32 / w);
            let t = ((py / TILE) * prepared.grid.tiles_x + px / TILE) as usize;
            let m = mask_ids[*pixel];
            if m < 0 {
                continue;
            }
            for &(gi, _, wt) in list {
                if wt >= tau {
                    per_tile[t].push(((m as u64) << 32 | gi as u64, wt));
                }
            }
        }
        let pairs: Vec<(u64, f32)> = per_tile.into_iter().flat_map(compact_tile).collect();
        let want_c = ViewContributions::from_pairs(pairs);
        assert!(!want_c.masks.is_empty());
        assert!(
            contributions(&prepared, &mask_ids, tau) == want_c,
            "round {round}: contributions differ"
        );
    }
}

/// The splats behind a view's kernels, projected again (each must give its kernel).
fn splats_of(prepared: &PreparedView, g: &Gaussians, cam: &Camera) -> Vec<Splat> {
    let view = ViewTransform::new(cam);
    prepared
        .kernels
        .iter()
        .map(|k| {
            let s = project(g, k.index as usize, &view).expect("a kept splat projects");
            assert_eq!(s.kernel, *k);
            s
        })
        .collect()
}

#[test]
fn pixels_outside_the_reach_fail_the_exact_test() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let (mut inside, mut skipped) = (0usize, 0usize);
    for _ in 0..4 {
        let g = scene(&mut rng, 3000);
        let cam = camera(&mut rng, 96, 80);
        let prepared = PreparedView::new(&g, &cam, None);
        for s in &splats_of(&prepared, &g, &cam) {
            let r = reach(s, &prepared.grid);
            for py in s.tile_min[1] * TILE..(s.tile_max[1] * TILE).min(cam.height) {
                for px in s.tile_min[0] * TILE..(s.tile_max[0] * TILE).min(cam.width) {
                    let passes = s.kernel.alpha_at(px as f32, py as f32).is_some();
                    let within = (r.x0..r.x1).contains(&px) && (r.y0..r.y1).contains(&py);
                    assert!(
                        within || !passes,
                        "{s:?} passes at ({px}, {py}) outside {r:?}"
                    );
                    inside += within as usize;
                    skipped += !within as usize;
                }
            }
        }
    }
    // The point of the reach: many of a splat's tile pixels are never evaluated (this scene
    // has many splats larger than its small image).
    assert!(
        skipped * 2 > inside,
        "skipped {skipped}, evaluated {inside}"
    );
}

#[test]
fn each_tile_lists_the_splats_its_pixels_reach_in_depth_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    for (w, h) in [(96, 80), (70, 33), (17, 200)] {
        let g = scene(&mut rng, 4000);
        let cam = camera(&mut rng, w, h);
        let prepared = PreparedView::new(&g, &cam, None);
        let splats = splats_of(&prepared, &g, &cam);
        let grid = prepared.grid;
        let mut listed = 0;
        for ty in 0..grid.tiles_y {
            for tx in 0..grid.tiles_x {
                let t = (ty * grid.tiles_x + tx) as usize;
                let (x0, y0) = (tx * TILE, ty * TILE);
                let want: Vec<(u32, [u8; 4])> = splats
                    .iter()
                    .enumerate()
                    .filter_map(|(k, s)| {
                        let r = reach(s, &grid);
                        let (cx0, cx1) = (r.x0.max(x0), r.x1.min(x0 + TILE));
                        let (cy0, cy1) = (r.y0.max(y0), r.y1.min(y0 + TILE));
                        (cx0 < cx1 && cy0 < cy1).then(|| {
                            let local = [cx0 - x0, cy0 - y0, cx1 - x0, cy1 - y0];
                            (k as u32, local.map(|v| v as u8))
                        })
                    })
                    .collect();
                let range =
                    prepared.tile_offsets[t] as usize..prepared.tile_offsets[t + 1] as usize;
                let got: Vec<(u32, [u8; 4])> = prepared.tile_entries[range.clone()]
                    .iter()
                    .copied()
                    .zip(prepared.entry_rects[range].iter().copied())
                    .collect();
                assert_eq!(got, want, "tile ({tx}, {ty}) of {w}x{h}");
                listed += got.len();
            }
        }
        assert_eq!(listed, prepared.pair_count());
        assert!(
            listed > splats.len(),
            "{listed} entries for {} splats",
            splats.len()
        );
    }
}

#[test]
fn views_are_sorted_by_depth_then_index() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut g = scene(&mut rng, 5000);
    // Ties in depth: every seventh Gaussian on one plane of the camera.
    let cam = Camera::look_at("t", [0.0, -5.0, 0.0], [0.0, 5.0, 0.0], 64, 48, 50.0);
    for k in (0..g.len()).step_by(7) {
        g.positions[k][1] = 1.5;
    }
    let prepared = PreparedView::new(&g, &cam, None);
    let splats = splats_of(&prepared, &g, &cam);
    assert!(splats.len() > 500);
    let ties = splats
        .windows(2)
        .filter(|w| w[0].depth == w[1].depth)
        .count();
    assert!(ties > 50, "{ties} ties");
    for w in splats.windows(2) {
        let order = w[0]
            .depth
            .total_cmp(&w[1].depth)
            .then(w[0].index().cmp(&w[1].index()));
        assert_eq!(
            order,
            std::cmp::Ordering::Less,
            "{:?} then {:?}",
            w[0],
            w[1]
        );
    }
}

#[test]
fn depth_sort_is_a_stable_sort_on_the_upper_half() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    for n in [0usize, 1, 2, 1000, 70_000] {
        let mut keys: Vec<u64> = (0..n)
            .map(|j| {
                let depth: f32 = if rng.random_bool(0.2) {
                    2.0
                } else {
                    rng.random_range(0.2..1e4)
                };
                (u64::from(depth.to_bits()) << 32) | j as u64
            })
            .collect();
        let mut want = keys.clone();
        want.sort_by_key(|k| k >> 32);
        depth_sort(&mut keys, &mut Vec::new());
        assert_eq!(keys, want, "n = {n}");
    }
}
