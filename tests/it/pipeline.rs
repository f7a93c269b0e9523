//! The distillation pipeline on constructed scenes where the right answer is known, the fused
//! injection against a brute-force gathering, and the field's on-disk form.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};

use lightsplat_bench::toy::{write_toy_scene, ToySpec, ToyTruth};
use lightsplat_core::distill::{self, Ablation, DistillParams, Preset, Silent};
use lightsplat_core::field::{Field, FieldError, FieldMeta, NO_CLUSTER};
use lightsplat_core::query::{self, SelectMode};
use lightsplat_core::render::cpu::{rasterize, PreparedView, TileVisitor};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::{Gaussians, SceneSource};
use rand::{Rng, SeedableRng};

fn toy(spec: &ToySpec) -> (tempfile::TempDir, SceneSource, Gaussians, ToyTruth) {
    let dir = tempfile::tempdir().unwrap();
    let truth = write_toy_scene(dir.path(), spec).unwrap();
    let source = SceneSource::open(dir.path()).unwrap();
    let g = source.load_gaussians(false).unwrap();
    (dir, source, g, truth)
}

fn small_spec() -> ToySpec {
    ToySpec {
        gaussians_per_object: 2000,
        views: 24,
        ..ToySpec::default()
    }
}

/// The smallest toy scene that still clusters: for on-disk format checks.
fn tiny_spec() -> ToySpec {
    ToySpec {
        gaussians_per_object: 800,
        views: 10,
        ..ToySpec::default()
    }
}

fn params() -> DistillParams {
    DistillParams {
        noise: 50,
        ..DistillParams::preset(Preset::Lerf)
    }
}

#[test]
fn toy_scene_clusters_into_its_objects() {
    let spec = small_spec();
    let (_d, source, g, truth) = toy(&spec);
    let (field, report) = distill::distill(&source, &g, &CpuBackend, &params(), &Silent).unwrap();
    let objects = spec.objects + 1;
    assert_eq!(report.counts.views, spec.views);
    // One cluster per object: the constructed masks are exactly the objects.
    assert_eq!(report.counts.clusters, objects, "{:?}", report.counts);
    // Every cluster is pure.
    let mut members: BTreeMap<u16, BTreeMap<u32, usize>> = BTreeMap::new();
    for (i, &c) in field.cluster_ids.iter().enumerate() {
        if c != NO_CLUSTER {
            *members
                .entry(c)
                .or_default()
                .entry(truth.object_of_gaussian[i])
                .or_default() += 1;
        }
    }
    for (c, by_object) in &members {
        let total: usize = by_object.values().sum();
        let top = by_object.values().max().copied().unwrap_or(0);
        assert!(
            top as f64 >= 0.99 * total as f64,
            "cluster {c} mixes objects: {by_object:?}"
        );
    }
    // A query by each object's prototype selects that object.
    for o in 0..objects {
        let q = &truth.prototypes[o * truth.dim..(o + 1) * truth.dim];
        let sel = query::select(&field, q, SelectMode::Top1).unwrap();
        let hits = sel
            .indices
            .iter()
            .filter(|&&i| truth.object_of_gaussian[i as usize] == o as u32)
            .count();
        let total = truth
            .object_of_gaussian
            .iter()
            .filter(|&&x| x == o as u32)
            .count();
        assert!(
            hits as f64 >= 0.99 * sel.indices.len() as f64,
            "object {o}: precision"
        );
        assert!(
            hits as f64 >= 0.6 * total as f64,
            "object {o}: recall {hits}/{total}"
        );
    }
    // Counts add up.
    assert_eq!(
        report.counts.gaussians_assigned,
        field
            .cluster_ids
            .iter()
            .filter(|&&c| c != NO_CLUSTER)
            .count()
    );
    assert_eq!(field.masks.view.len(), report.counts.masks_with_gaussians);
    assert_eq!(
        field.masks.cluster.iter().filter(|&&c| c >= 0).count(),
        report.counts.masks_kept
    );
}

#[test]
fn filtering_and_ablations_behave_as_the_paper_describes() {
    let spec = small_spec();
    let (_d, source, g, _truth) = toy(&spec);
    // τ_noise above every mask's support: nothing kept, nothing assigned.
    let strict = DistillParams {
        noise: 1_000_000,
        ..params()
    };
    let (field, report) = distill::distill(&source, &g, &CpuBackend, &strict, &Silent).unwrap();
    assert_eq!(report.counts.masks_kept, 0);
    assert_eq!(report.counts.clusters, 0);
    assert!(field.cluster_ids.iter().all(|&c| c == NO_CLUSTER));
    assert!(query::select(&field, &vec![1.0; field.dim], SelectMode::Top1).is_err());
    // The no-filter ablation ignores τ_noise.
    let nofilter = DistillParams {
        ablation: Ablation::NoFilter,
        ..strict
    };
    let (_, report) = distill::distill(&source, &g, &CpuBackend, &nofilter, &Silent).unwrap();
    assert_eq!(report.counts.masks_kept, report.counts.masks_with_gaussians);
    // Cosine-only edges with τ_feat = -1 connect every mask: one cluster.
    let cosine_only = DistillParams {
        ablation: Ablation::NoGeometric,
        feat: -1.0,
        ..params()
    };
    let (_, report) = distill::distill(&source, &g, &CpuBackend, &cosine_only, &Silent).unwrap();
    assert_eq!(report.counts.clusters, 1);
    // IoU-only edges with τ_IoU = 1 connect nothing but identical sets.
    let iou_only = DistillParams {
        ablation: Ablation::NoSemantic,
        iou: 1.0,
        ..params()
    };
    let (_, report) = distill::distill(&source, &g, &CpuBackend, &iou_only, &Silent).unwrap();
    assert!(report.counts.clusters > report.counts.masks_kept / 2);
}

#[test]
fn fused_injection_equals_brute_force_gathering() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let items: Vec<_> = (0..500)
        .map(|_| {
            let p = [
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.0..1.0),
                rng.random_range(1.0..5.0),
            ];
            let s = [rng.random_range(-3.5..-1.5); 3];
            (p, s, [1.0, 0.1, 0.0, 0.2], rng.random_range(-1.0..4.0))
        })
        .collect();
    let g = common::gaussians_raw(&items);
    let cam = common::identity_camera(70, 50, 50.0);
    let mask_ids: Vec<i32> = (0..70 * 50)
        .map(|p| ((p % 70) / 18) - (p / 70 < 10) as i32)
        .collect();
    let tau = 0.04;
    let got = CpuBackend.contributions(&g, &cam, &mask_ids, tau).unwrap();

    struct All(Vec<(usize, u32, f32)>);
    impl TileVisitor for All {
        fn blend(&mut self, p: usize, g: u32, _: f32, w: f32) {
            self.0.push((p, g, w));
        }
    }
    let prepared = PreparedView::new(&g, &cam, None);
    let mut want: BTreeMap<u32, BTreeMap<u32, f64>> = BTreeMap::new();
    for tile in rasterize(&prepared, |_| All(vec![])) {
        for (p, gi, w) in tile.0 {
            if mask_ids[p] >= 0 && w >= tau {
                *want
                    .entry(mask_ids[p] as u32)
                    .or_default()
                    .entry(gi)
                    .or_default() += w as f64;
            }
        }
    }
    assert_eq!(got.masks.len(), want.len());
    for m in &got.masks {
        let w = &want[&m.mask];
        let ids: BTreeSet<u32> = w.keys().copied().collect();
        assert_eq!(
            m.gaussians,
            ids.iter().copied().collect::<Vec<_>>(),
            "mask {} set",
            m.mask
        );
        for (gi, inf) in m.gaussians.iter().zip(&m.influence) {
            assert!(
                (*inf as f64 - w[gi]).abs() < 1e-4,
                "influence of {gi} on mask {}",
                m.mask
            );
        }
    }
    assert!(got.masks.iter().map(|m| m.gaussians.len()).sum::<usize>() > 200);
}

fn meta_for(
    source: &SceneSource,
    g: &Gaussians,
    field: &Field,
    report: distill::DistillReport,
) -> FieldMeta {
    FieldMeta::describe(source, g.len(), field, report).unwrap()
}

/// The same inputs give the same field.safetensors, byte for byte (no run-dependent order).
#[test]
fn the_same_inputs_give_the_same_field_bytes() {
    let (_d, source, g, _) = toy(&tiny_spec());
    let bytes = |_: u32| {
        let (field, report) =
            distill::distill(&source, &g, &CpuBackend, &params(), &Silent).unwrap();
        let out = tempfile::tempdir().unwrap();
        field
            .save(out.path(), &meta_for(&source, &g, &field, report))
            .unwrap();
        std::fs::read(out.path().join("field.safetensors")).unwrap()
    };
    let first = bytes(0);
    for run in 1..4 {
        assert!(bytes(run) == first, "run {run} wrote different bytes");
    }
}

/// The CPU backend's own way only: one view at a time, every Gaussian projected per view (the
/// default `Backend::bind`, no chunks, `views_at_once` 1).
struct OneViewAtATime;

impl Backend for OneViewAtATime {
    fn name(&self) -> String {
        "cpu, one view at a time".into()
    }
    fn contributions(
        &self,
        gaussians: &Gaussians,
        camera: &lightsplat_core::scene::Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<lightsplat_core::render::ViewContributions, lightsplat_core::render::RenderError>
    {
        CpuBackend.contributions(gaussians, camera, mask_ids, threshold)
    }
    fn alpha(
        &self,
        gaussians: &Gaussians,
        camera: &lightsplat_core::scene::Camera,
        subset: Option<&[bool]>,
    ) -> Result<Vec<f32>, lightsplat_core::render::RenderError> {
        CpuBackend.alpha(gaussians, camera, subset)
    }
    fn rgb(
        &self,
        gaussians: &Gaussians,
        camera: &lightsplat_core::scene::Camera,
        background: [f32; 3],
    ) -> Result<Vec<[f32; 3]>, lightsplat_core::render::RenderError> {
        CpuBackend.rgb(gaussians, camera, background)
    }
}

/// The bound CPU scene (chunks, two views rendered at once and injected in order) distills to
/// the same field as one view after another with every Gaussian projected.
#[test]
fn views_rendered_together_give_the_field_of_views_rendered_one_by_one() {
    let (_d, source, g, _) = toy(&tiny_spec());
    let pixels = source.views[0].load(0).unwrap().mask_ids.len();
    assert!(CpuBackend.bind(&g).unwrap().views_at_once(pixels) > 1);
    assert_eq!(OneViewAtATime.bind(&g).unwrap().views_at_once(pixels), 1);
    // Large views keep the cores busy one at a time.
    let large = lightsplat_core::render::TWO_VIEWS_UP_TO_PIXELS + 1;
    assert_eq!(CpuBackend.bind(&g).unwrap().views_at_once(large), 1);
    let (together, report) =
        distill::distill(&source, &g, &CpuBackend, &params(), &Silent).unwrap();
    let (one_by_one, report_one) =
        distill::distill(&source, &g, &OneViewAtATime, &params(), &Silent).unwrap();
    assert!(report.counts.clusters > 1, "{:?}", report.counts);
    assert_eq!(
        serde_json::to_string(&report.counts).unwrap(),
        serde_json::to_string(&report_one.counts).unwrap()
    );
    assert_eq!(together.cluster_ids, one_by_one.cluster_ids);
    assert_eq!(together.cluster_features, one_by_one.cluster_features);
    assert_eq!(together.masks.view, one_by_one.masks.view);
    assert_eq!(together.masks.cluster, one_by_one.masks.cluster);
}

#[test]
fn field_round_trips_and_refuses_mismatches() {
    let spec = tiny_spec();
    let (_d, source, g, _) = toy(&spec);
    let (field, report) = distill::distill(&source, &g, &CpuBackend, &params(), &Silent).unwrap();
    let out = tempfile::tempdir().unwrap();
    let meta = meta_for(&source, &g, &field, report);
    field.save(out.path(), &meta).unwrap();
    let (back, back_meta) = Field::load(out.path()).unwrap();
    assert_eq!(back, field);
    assert_eq!(back_meta, meta);
    back_meta.check_scene(&source.ply_path, g.len()).unwrap();

    // A different scene is refused.
    let other = ToySpec { seed: 99, ..spec };
    let (_d2, source2, g2, _) = toy(&other);
    assert!(matches!(
        back_meta.check_scene(&source2.ply_path, g2.len()),
        Err(FieldError::SceneMismatch(_))
    ));

    // A newer format version is refused with both versions named.
    let meta_path = out.path().join("meta.json");
    let text = std::fs::read_to_string(&meta_path)
        .unwrap()
        .replace("\"format_version\": 1", "\"format_version\": 7");
    std::fs::write(&meta_path, text).unwrap();
    let err = Field::load(out.path()).unwrap_err().to_string();
    assert!(err.contains('7') && err.contains('1'), "{err}");

    // A truncated tensor file is refused, not read as garbage.
    field.save(out.path(), &meta).unwrap();
    let st = out.path().join("field.safetensors");
    let bytes = std::fs::read(&st).unwrap();
    std::fs::write(&st, &bytes[..bytes.len() - 10]).unwrap();
    let err = Field::load(out.path()).unwrap_err().to_string();
    assert!(err.contains("field.safetensors"), "{err}");
}

#[test]
fn segment_labels_each_gaussian_with_its_cluster_class() {
    let spec = small_spec();
    let (_d, source, g, truth) = toy(&spec);
    let (field, _) = distill::distill(&source, &g, &CpuBackend, &params(), &Silent).unwrap();
    let k = spec.objects + 1;
    let labels = query::segment(&field, &truth.prototypes, k).unwrap();
    let mut correct = 0usize;
    let mut labelled = 0usize;
    for (l, o) in labels.iter().zip(&truth.object_of_gaussian) {
        if *l >= 0 {
            labelled += 1;
            correct += (*l as u32 == *o) as usize;
        }
    }
    assert!(
        correct as f64 >= 0.99 * labelled as f64,
        "{correct}/{labelled}"
    );
    assert_eq!(
        labelled,
        field
            .cluster_ids
            .iter()
            .filter(|&&c| c != NO_CLUSTER)
            .count()
    );
    // Wrong dimension is refused and names both dimensions.
    let err = query::segment(&field, &[0.5; 3 * 7], 3)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&field.dim.to_string()) && err.contains('7'),
        "{err}"
    );
    // The found size is the row length, exactly (here 7 of 3·7 + 1 values does not divide).
    let err = query::segment(&field, &[0.5; 3 * 7 + 1], 3)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("22 values") && err.contains("3 classes"),
        "{err}"
    );
    let err = query::segment(&field, &vec![0.5; 2 * (field.dim + 1)], 2)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&format!("dimension {}", field.dim + 1)),
        "{err}"
    );
}

/// The field opens in Python with `safetensors.numpy.load_file`, where Python has safetensors
/// (a SKIP line otherwise; a failure under `REQUIRE_SAFETENSORS`).
#[test]
fn field_loads_in_python_safetensors() {
    let probe = std::process::Command::new("python3")
        .args(["-c", "import safetensors.numpy, numpy"])
        .output();
    if !probe.map(|o| o.status.success()).unwrap_or(false) {
        lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_SAFETENSORS",
            "field_loads_in_python_safetensors",
            "python3 with safetensors and numpy is not available",
        );
        return;
    }
    let spec = tiny_spec();
    let (_d, source, g, _) = toy(&spec);
    let (field, report) = distill::distill(&source, &g, &CpuBackend, &params(), &Silent).unwrap();
    let out = tempfile::tempdir().unwrap();
    field
        .save(out.path(), &meta_for(&source, &g, &field, report))
        .unwrap();
    let script = format!(
        "from safetensors.numpy import load_file\nf = load_file({:?})\n\
         print(f['cluster_ids'].dtype, f['cluster_ids'].shape[0], f['cluster_features'].shape[0], f['cluster_features'].shape[1], int((f['cluster_ids'] != 65535).sum()))",
        out.path().join("field.safetensors").display().to_string()
    );
    let o = std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout).trim().to_string();
    let assigned = field
        .cluster_ids
        .iter()
        .filter(|&&c| c != NO_CLUSTER)
        .count();
    assert_eq!(
        text,
        format!(
            "uint16 {} {} {} {assigned}",
            g.len(),
            field.n_clusters(),
            field.dim
        )
    );
}
