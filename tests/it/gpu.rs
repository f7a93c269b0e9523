//! The wgpu backend against the CPU reference: shader validation, per-pixel alpha and fused
//! injection parity on random scenes, the long-loop canary, chunked views (bindings smaller
//! than the view), an empty scene, and identical clustering on a synthetic scene.
//! Without an adapter these print SKIP, unless REQUIRE_GPU=1 (CI), where they fail.

use crate::common::*;
use lightsplat_core::render::cpu::PreparedView;
use lightsplat_core::render::{Backend, CpuBackend, ViewContributions};
use lightsplat_core::scene::Gaussians;
use lightsplat_gpu::GpuBackend;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn gpu_or_skip(test: &str) -> Option<GpuBackend> {
    let required = lightsplat_testkit::required("REQUIRE_GPU");
    match GpuBackend::new(true) {
        Ok(g) => {
            // The device-side preparation and reduction are what these tests are about, also
            // on lavapipe (where the backend would otherwise prepare on the host).
            g.set_device_side(true);
            eprintln!(
                "{test}: adapter {} ({}, {}, {})",
                g.adapter().name,
                g.adapter().backend,
                g.adapter().device_type,
                g.adapter().driver
            );
            if required
                && std::env::var("WGPU_BACKEND").is_ok_and(|b| b.eq_ignore_ascii_case("vulkan"))
            {
                assert_eq!(
                    g.adapter().backend,
                    "Vulkan",
                    "WGPU_BACKEND=vulkan but the adapter is {}",
                    g.adapter().backend
                );
            }
            Some(g)
        }
        Err(e) => lightsplat_testkit::skip_or_fail("REQUIRE_GPU", test, e),
    }
}

/// Alpha within 1e-4 on all but a handful of pixels (threshold flips from exp() rounding).
fn assert_alpha_close(cpu: &[f32], gpu: &[f32], what: &str) {
    assert_eq!(cpu.len(), gpu.len());
    let off: Vec<(usize, f32, f32)> = cpu
        .iter()
        .zip(gpu)
        .enumerate()
        .filter(|(_, (a, b))| (*a - *b).abs() > 1e-4)
        .map(|(i, (a, b))| (i, *a, *b))
        .collect();
    let allowed = (cpu.len() / 1000).max(2);
    assert!(
        off.len() <= allowed,
        "{what}: {} of {} pixels differ by > 1e-4: {:?}",
        off.len(),
        cpu.len(),
        &off[..off.len().min(5)]
    );
}

/// Same (mask, Gaussian) sets except a handful of threshold flips; influences within 1e-4.
fn assert_contributions_close(cpu: &ViewContributions, gpu: &ViewContributions, what: &str) {
    use std::collections::HashMap;
    let flat = |v: &ViewContributions| -> HashMap<(u32, u32), f32> {
        v.masks
            .iter()
            .flat_map(|m| {
                m.gaussians
                    .iter()
                    .zip(&m.influence)
                    .map(move |(&g, &w)| ((m.mask, g), w))
            })
            .collect()
    };
    let (a, b) = (flat(cpu), flat(gpu));
    let only_cpu = a.keys().filter(|k| !b.contains_key(k)).count();
    let only_gpu = b.keys().filter(|k| !a.contains_key(k)).count();
    let allowed = (a.len() / 1000).max(2);
    assert!(
        only_cpu + only_gpu <= allowed,
        "{what}: {only_cpu} pairs only on the CPU, {only_gpu} only on the GPU, of {}",
        a.len()
    );
    // Influences are sums of up to hundreds of weights: relative tolerance.
    let mut worst = 0.0f32;
    for (k, w) in &a {
        if let Some(v) = b.get(k) {
            worst = worst.max((w - v).abs() / w.abs().max(1.0));
        }
    }
    assert!(
        worst <= 1e-4,
        "{what}: influence differs by {worst} (relative)"
    );
    assert!(
        !a.is_empty(),
        "{what}: nothing injected (a test that cannot fail)"
    );
}

fn random_masks(rng: &mut ChaCha8Rng, w: u32, h: u32) -> Vec<i32> {
    use rand::Rng;
    // Blocky masks with background holes, like SAM maps.
    let (bw, bh) = (8u32, 6u32);
    let labels: Vec<i32> = (0..(w.div_ceil(bw) * h.div_ceil(bh)))
        .map(|_| rng.random_range(-1..6))
        .collect();
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| labels[((y / bh) * w.div_ceil(bw) + x / bw) as usize])
        .collect()
}

#[test]
fn alpha_and_injection_match_the_cpu_on_random_scenes() {
    let Some(gpu) = gpu_or_skip("parity") else {
        return;
    };
    let before = gpu.device_prepared_views();
    let retries = gpu.pair_retries();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for round in 0..6 {
        let g = random_scene(&mut rng, 300 + 400 * round);
        let cam = random_camera(&mut rng);
        let cpu_alpha = CpuBackend.alpha(&g, &cam, None).unwrap();
        let gpu_alpha = gpu.alpha(&g, &cam, None).unwrap();
        assert!(
            cpu_alpha.iter().any(|&a| a > 0.1),
            "round {round}: empty render"
        );
        assert_alpha_close(&cpu_alpha, &gpu_alpha, &format!("round {round} alpha"));
        let subset: Vec<bool> = (0..g.len()).map(|i| i % 3 != 0).collect();
        assert_alpha_close(
            &CpuBackend.alpha(&g, &cam, Some(&subset)).unwrap(),
            &gpu.alpha(&g, &cam, Some(&subset)).unwrap(),
            &format!("round {round} subset alpha"),
        );
        let masks = random_masks(&mut rng, cam.width, cam.height);
        for tau in [0.0f32, 0.04, 0.2] {
            let c = CpuBackend.contributions(&g, &cam, &masks, tau).unwrap();
            let d = gpu.contributions(&g, &cam, &masks, tau).unwrap();
            assert_contributions_close(&c, &d, &format!("round {round} tau {tau}"));
            // The host-prepared path (used for views larger than a binding) agrees too.
            let prepared = PreparedView::new(&g, &cam, None);
            let h = gpu.contributions_prepared(&prepared, &masks, tau).unwrap();
            assert_contributions_close(&c, &h, &format!("round {round} tau {tau}, host-prepared"));
            // The host-side mode (CPU adapters' default): host preparation and reduction.
            gpu.set_device_side(false);
            let h = gpu.contributions(&g, &cam, &masks, tau).unwrap();
            let ha = gpu.alpha(&g, &cam, None).unwrap();
            gpu.set_device_side(true);
            assert_contributions_close(&c, &h, &format!("round {round} tau {tau}, host side"));
            assert_alpha_close(&cpu_alpha, &ha, &format!("round {round} alpha, host side"));
        }
    }
    // Projection, sorting and binning really ran on the device (views rendered again for
    // pair or record room prepared twice).
    assert_eq!(
        gpu.device_prepared_views() - before,
        6 * 5 + (gpu.pair_retries() - retries)
    );
}

/// A bound scene's Gaussians go to the device once, at binding: its views upload only their
/// camera, mask map and uniforms, hand the device one submission per read-back, and answer
/// exactly as the per-call methods do. The host side (CPU adapters) agrees with the CPU too.
#[test]
fn a_bound_scene_uploads_its_gaussians_once() {
    let Some(gpu) = gpu_or_skip("bound scene") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let g = random_scene(&mut rng, 3000);
    let gaussian_bytes = g.len() as u64 * 48;
    let cams: Vec<_> = (0..4).map(|_| random_camera(&mut rng)).collect();
    let masks: Vec<Vec<i32>> = cams
        .iter()
        .map(|c| random_masks(&mut rng, c.width, c.height))
        .collect();
    let start = gpu.device_counters().unwrap();
    let bound = gpu.bind(&g).unwrap();
    let bound_at = gpu.device_counters().unwrap();
    let bind = bound_at.since(&start);
    assert!(
        bind.bytes_up >= gaussian_bytes,
        "binding uploaded {} bytes, the Gaussians are {gaussian_bytes}",
        bind.bytes_up
    );
    let mut last = bound_at;
    // The first view sizes the capacities (it may be rendered again); the same views after it
    // fit at once.
    let views: Vec<_> = cams
        .iter()
        .zip(&masks)
        .chain(cams.iter().zip(&masks))
        .collect();
    for (k, (cam, masks)) in views.into_iter().enumerate() {
        let got = bound.contributions(cam, masks, 0.04).unwrap();
        let view = gpu.device_counters().unwrap().since(&last);
        // The mask map (4 bytes a pixel) and uniforms go up; the Gaussians do not.
        let per_view_allowed = cam.width as u64 * cam.height as u64 * 4 + 64 * 1024;
        assert!(
            view.bytes_up < per_view_allowed.min(gaussian_bytes),
            "a view uploaded {} bytes",
            view.bytes_up
        );
        // All of it in one submission, read back once: the record, pair and reduced totals
        // with the reduced list (a second try when a total outgrew its capacity).
        if k < cams.len() {
            assert!(view.submissions <= 2, "{view:?}");
        } else {
            assert_eq!(view.submissions, 1, "{view:?}");
        }
        assert!(view.dispatches > view.submissions, "{view:?}");
        let want = gpu.contributions(&g, cam, masks, 0.04).unwrap();
        assert!(got == want, "bound and per-call contributions differ");
        let cpu = CpuBackend.contributions(&g, cam, masks, 0.04).unwrap();
        assert_contributions_close(&cpu, &got, "bound scene");
        last = gpu.device_counters().unwrap();
        let alpha = bound.alpha(cam, None).unwrap();
        let view = gpu.device_counters().unwrap().since(&last);
        // Projection, sorting, binning and blending in one submission, read back once.
        assert_eq!(view.submissions, 1, "{view:?}");
        assert!(alpha == gpu.alpha(&g, cam, None).unwrap());
        last = gpu.device_counters().unwrap();
    }
    drop(bound);
    // The host side: views prepared from the CPU's chunked scene.
    gpu.set_device_side(false);
    let bound = gpu.bind(&g).unwrap();
    for (cam, masks) in cams.iter().zip(&masks) {
        let cpu = CpuBackend.contributions(&g, cam, masks, 0.04).unwrap();
        assert_contributions_close(
            &cpu,
            &bound.contributions(cam, masks, 0.04).unwrap(),
            "host side",
        );
        let subset: Vec<bool> = (0..g.len()).map(|i| i % 4 != 0).collect();
        assert_alpha_close(
            &CpuBackend.alpha(&g, cam, Some(&subset)).unwrap(),
            &bound.alpha(cam, Some(&subset)).unwrap(),
            "host side subset",
        );
    }
    gpu.set_device_side(true);
}

/// A device-prepared view's pair, record and reduced-list buffers have capacities, not the exact
/// totals (which are never read back before the end): a view that needs more is rendered again
/// with room for all, and answers as if it had fit at once.
#[test]
fn views_past_the_pair_capacity_are_rendered_again_with_room() {
    let Some(gpu) = gpu_or_skip("pair capacity") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    let g = random_scene(&mut rng, 2500);
    let cam = random_camera(&mut rng);
    let masks = random_masks(&mut rng, cam.width, cam.height);
    let want_alpha = gpu.alpha(&g, &cam, None).unwrap();
    let want = gpu.contributions(&g, &cam, &masks, 0.04).unwrap();
    for (what, run) in [("alpha", 0), ("contributions", 1)] {
        gpu.set_pair_capacity(16);
        let retries = gpu.pair_retries();
        if run == 0 {
            assert!(gpu.alpha(&g, &cam, None).unwrap() == want_alpha, "{what}");
        } else {
            assert!(
                gpu.contributions(&g, &cam, &masks, 0.04).unwrap() == want,
                "{what}"
            );
        }
        assert_eq!(
            gpu.pair_retries() - retries,
            1,
            "{what}: rendered again once"
        );
        // The capacity grew to fit: the same view fits at once now.
        let retries = gpu.pair_retries();
        assert!(gpu.contributions(&g, &cam, &masks, 0.04).unwrap() == want);
        assert_eq!(gpu.pair_retries(), retries, "{what}: no second retry");
    }
    // The records of the fused injection, likewise.
    gpu.set_record_capacity(8);
    let retries = gpu.pair_retries();
    assert!(gpu.contributions(&g, &cam, &masks, 0.04).unwrap() == want);
    assert_eq!(
        gpu.pair_retries() - retries,
        1,
        "records: rendered again once"
    );
    // And the reduced list, which comes back whole.
    gpu.set_compact_capacity(4);
    let retries = gpu.pair_retries();
    assert!(gpu.contributions(&g, &cam, &masks, 0.04).unwrap() == want);
    assert_eq!(
        gpu.pair_retries() - retries,
        1,
        "compact: rendered again once"
    );
    assert_contributions_close(
        &CpuBackend.contributions(&g, &cam, &masks, 0.04).unwrap(),
        &want,
        "pair capacity",
    );
}

/// Where a view is prepared and its records reduced is decided once per call: another thread
/// switching the mode while views render never mixes the two paths (each answer equals the
/// CPU's).
#[test]
fn switching_the_device_side_mid_call_never_mixes_paths() {
    let Some(gpu) = gpu_or_skip("device-side switch") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let g = random_scene(&mut rng, 3000);
    let cam = random_camera(&mut rng);
    let masks = random_masks(&mut rng, cam.width, cam.height);
    let cpu = CpuBackend.contributions(&g, &cam, &masks, 0.04).unwrap();
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            let mut on = false;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                gpu.set_device_side(on);
                on = !on;
                std::thread::yield_now();
            }
        });
        for i in 0..12 {
            let d = gpu.contributions(&g, &cam, &masks, 0.04).unwrap();
            assert_contributions_close(&cpu, &d, &format!("call {i} while switching"));
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    gpu.set_device_side(true);
}

/// Every kernel with its grid folded into 2D (as past 65 535 workgroups): the same results.
#[test]
fn two_dimensional_dispatch_changes_nothing() {
    let Some(gpu) = gpu_or_skip("2D dispatch") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let g = random_scene(&mut rng, 5000);
    let cam = random_camera(&mut rng);
    let masks = random_masks(&mut rng, cam.width, cam.height);
    let (a1, c1) = (
        gpu.alpha(&g, &cam, None).unwrap(),
        gpu.contributions(&g, &cam, &masks, 0.04).unwrap(),
    );
    gpu.set_max_dispatch_x(3);
    let (a2, c2) = (
        gpu.alpha(&g, &cam, None).unwrap(),
        gpu.contributions(&g, &cam, &masks, 0.04).unwrap(),
    );
    gpu.set_max_dispatch_x(65_535);
    assert_eq!(a1, a2);
    assert_eq!(c1, c2);
}

#[test]
fn chunked_views_equal_unchunked() {
    use lightsplat_core::render::cpu::{rasterize, TileVisitor};
    let Some(mut gpu) = gpu_or_skip("chunks") else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let g = random_scene(&mut rng, 12_000);
    let cam = random_camera(&mut rng);
    let masks = random_masks(&mut rng, cam.width, cam.height);
    let tau = 0.01;
    let prepared = PreparedView::new(&g, &cam, None);
    let whole_alpha = gpu.alpha_prepared(&prepared).unwrap();
    let whole = gpu.contributions_prepared(&prepared, &masks, tau).unwrap();
    // Raw (per pixel) pairs per tile, as the WRITE pass emits them.
    struct Count<'a> {
        masks: &'a [i32],
        n: usize,
    }
    impl TileVisitor for Count<'_> {
        fn wants_pixel(&self, p: usize) -> bool {
            self.masks[p] >= 0
        }
        fn blend(&mut self, _: usize, _: u32, _: f32, w: f32) {
            if w >= 0.01 {
                self.n += 1;
            }
        }
    }
    let per_tile: Vec<usize> = rasterize(&prepared, |_| Count {
        masks: &masks,
        n: 0,
    })
    .into_iter()
    .map(|c| c.n)
    .collect();
    let max_tile = *per_tile.iter().max().unwrap();
    let total: usize = per_tile.iter().sum();
    // A cap that holds the largest tile's pairs but not the view's, nor the view's kernels or
    // tile lists: several chunks and several WRITE sub-ranges.
    let cap = ((max_tile * 12).max(8 * 1024) as u64).next_multiple_of(1024);
    gpu.set_max_binding(cap);
    assert!(total as u64 * 12 > 2 * cap, "pairs {total} vs cap {cap}");
    assert!(
        prepared.pair_count() as u64 * 32 > 2 * cap,
        "entries {} vs cap {cap}",
        prepared.pair_count()
    );
    let before = gpu.device_prepared_views();
    // Through the trait: the device path declines (too big for the cap), the host chunks.
    assert_eq!(gpu.alpha(&g, &cam, None).unwrap(), whole_alpha);
    // Sub-ranges are reduced separately and merged on the host: the same sets, influences
    // equal up to float summation order.
    let chunked = gpu.contributions(&g, &cam, &masks, tau).unwrap();
    let sets = |v: &ViewContributions| -> Vec<(u32, Vec<u32>)> {
        v.masks
            .iter()
            .map(|m| (m.mask, m.gaussians.clone()))
            .collect()
    };
    assert_eq!(sets(&chunked), sets(&whole));
    assert_contributions_close(&whole, &chunked, "chunked");
    assert_eq!(
        gpu.device_prepared_views(),
        before,
        "the capped view must take the host path"
    );
}

/// Mesa before 25 silently stops shader loops after 65 535 iterations per invocation: a tile
/// with 70 000 splats ahead of a visible one must still blend the visible one.
#[test]
fn long_loop_canary() {
    let Some(gpu) = gpu_or_skip("canary") else {
        return;
    };
    let cam = identity_camera(16, 16, 20.0);
    let mut items = Vec::new();
    // 70 000 faint, wide Gaussians in front (each alpha < 1/255: skipped, but iterated).
    for i in 0..70_000 {
        items.push((
            [0.0, 0.0, 1.0 + i as f32 * 1e-5],
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            -7.0,
        ));
    }
    // One opaque Gaussian behind them.
    items.push(([0.0, 0.0, 5.0], [0.5, 0.5, 0.5], [1.0, 0.0, 0.0, 0.0], 6.0));
    let g = gaussians_raw(&items);
    let prepared = PreparedView::new(&g, &cam, None);
    assert!(prepared.pair_count() > 70_000);
    let cpu = CpuBackend.alpha(&g, &cam, None).unwrap();
    let gpu_a = gpu.alpha(&g, &cam, None).unwrap();
    assert!(cpu[8 * 16 + 8] > 0.9, "reference: {}", cpu[8 * 16 + 8]);
    assert_alpha_close(&cpu, &gpu_a, "canary");
}

#[test]
fn empty_scene_and_bad_sizes() {
    let Some(gpu) = gpu_or_skip("empty") else {
        return;
    };
    let cam = identity_camera(40, 30, 30.0);
    let g = Gaussians::default();
    assert!(gpu.alpha(&g, &cam, None).unwrap().iter().all(|&a| a == 0.0));
    let masks = vec![0i32; 40 * 30];
    assert!(gpu
        .contributions(&g, &cam, &masks, 0.04)
        .unwrap()
        .masks
        .is_empty());
    assert!(gpu.contributions(&g, &cam, &masks[1..], 0.04).is_err());
    assert!(gpu.alpha(&g, &cam, Some(&[true])).is_err());
}

/// Distills with both backends: the same masks kept and clusters, and at least 99.9 % of the
/// Gaussians in the same cluster (the rest are threshold flips). Returns both reports.
fn assert_same_clustering(
    source: &lightsplat_core::scene::SceneSource,
    g: &Gaussians,
    gpu: &GpuBackend,
    params: &lightsplat_core::distill::DistillParams,
) -> (
    lightsplat_core::distill::DistillReport,
    lightsplat_core::distill::DistillReport,
) {
    let silent = &lightsplat_core::distill::Silent;
    let (a, ra) =
        lightsplat_core::distill::distill(source, g, &CpuBackend, params, silent).unwrap();
    let (b, rb) = lightsplat_core::distill::distill(source, g, gpu, params, silent).unwrap();
    assert_eq!(ra.counts.clusters, rb.counts.clusters);
    assert_eq!(ra.counts.masks_kept, rb.counts.masks_kept);
    let same = a
        .cluster_ids
        .iter()
        .zip(&b.cluster_ids)
        .filter(|(x, y)| x == y)
        .count();
    eprintln!(
        "{same} of {} Gaussians keep their cluster",
        a.cluster_ids.len()
    );
    assert!(
        same * 1000 >= a.cluster_ids.len() * 999,
        "{same} of {} Gaussians keep their cluster",
        a.cluster_ids.len()
    );
    (ra, rb)
}

#[test]
fn distillation_on_the_gpu_clusters_like_the_cpu() {
    let Some(gpu) = gpu_or_skip("distill") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let spec = lightsplat_bench::toy::ToySpec {
        gaussians_per_object: 1500,
        views: 12,
        ..Default::default()
    };
    lightsplat_bench::toy::write_toy_scene(dir.path(), &spec).unwrap();
    let source = lightsplat_core::scene::SceneSource::open(dir.path()).unwrap();
    let g = source.load_gaussians(false).unwrap();
    let params = lightsplat_core::distill::DistillParams {
        noise: 20,
        ..Default::default()
    };
    assert_same_clustering(&source, &g, &gpu, &params);
}

/// The synthetic benchmark's scene: the GPU backend yields the same clustering as the CPU.
#[test]
fn synthetic_scene_clusters_identically_on_the_gpu() {
    let Some(gpu) = gpu_or_skip("synthetic clustering") else {
        return;
    };
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("synthetic clustering") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let spec = lightsplat_bench::synth::SynthSpec {
        gaussians: 30_000,
        views: 12,
        width: 120,
        height: 90,
        images: false,
        ..lightsplat_bench::synth::SynthSpec::preset(lightsplat_bench::synth::SynthPreset::Tiny, 7)
    };
    lightsplat_bench::synth::generate(dir.path(), &spec, &encoder, &|_, _, _| {}).unwrap();
    let source = lightsplat_core::scene::SceneSource::open(dir.path()).unwrap();
    let g = source.load_gaussians(false).unwrap();
    let params = lightsplat_core::distill::DistillParams {
        noise: 50,
        ..Default::default()
    };
    let (ra, rb) = assert_same_clustering(&source, &g, &gpu, &params);
    assert!(ra.counts.clusters > 10, "{:?}", ra.counts);
    assert_eq!(ra.counts.graph_edges, rb.counts.graph_edges);
}

/// The CLI wiring: `distill --backend gpu` and `--backend cpu` agree.
#[test]
fn distill_cli_backend_flag() {
    if gpu_or_skip("distill --backend").is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("toy");
    let spec = lightsplat_bench::toy::ToySpec {
        gaussians_per_object: 800,
        views: 8,
        ..Default::default()
    };
    lightsplat_bench::toy::write_toy_scene(&scene, &spec).unwrap();
    let run = |backend: &str, out: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_lightsplat"))
            .args([
                "-q",
                "distill",
                scene.to_str().unwrap(),
                "--noise",
                "20",
                "--json",
                "--backend",
                backend,
                "--out",
            ])
            .arg(dir.path().join(out))
            .output()
            .unwrap()
    };
    let (cpu, gpu) = (run("cpu", "f-cpu"), run("gpu", "f-gpu"));
    assert!(
        cpu.status.success() && gpu.status.success(),
        "{}",
        String::from_utf8_lossy(&gpu.stderr)
    );
    let counts = |o: &std::process::Output| -> serde_json::Value {
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()["counts"].clone()
    };
    let (a, b) = (counts(&cpu), counts(&gpu));
    for k in ["masks_kept", "clusters", "graph_edges"] {
        assert_eq!(a[k], b[k], "{k}: {a} vs {b}");
    }
}

/// A bad backend name is refused with the list of names, whether or not there is a GPU.
#[test]
fn distill_cli_refuses_an_unknown_backend() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(["distill", "nowhere", "--backend", "quantum", "--out"])
        .arg(dir.path().join("f"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("quantum") && err.contains("auto, gpu, cpu"),
        "{err}"
    );
    assert!(!dir.path().join("f").exists());
}
