//! The synthetic benchmark: deterministic per seed, in formats our own readers (and so the
//! upstream tools') accept, with ground truth the evaluation reads.

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;

use lightsplat_bench::eval::{self, Frames};
use lightsplat_bench::synth::{generate, SynthPreset, SynthSpec};
use lightsplat_core::distill::{self, DistillParams, Preset, Silent};
use lightsplat_core::field::Counts;
use lightsplat_core::query::SelectMode;
use lightsplat_core::render::CpuBackend;
use lightsplat_core::scene::{colmap, SceneSource};

fn hashes(dir: &Path) -> BTreeMap<String, u64> {
    common::files_under(dir)
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(dir).unwrap().display().to_string();
            (rel, xxhash_rust::xxh3::xxh3_64(&std::fs::read(&p).unwrap()))
        })
        .collect()
}

fn small(seed: u64) -> SynthSpec {
    SynthSpec {
        gaussians: 30_000,
        views: 10,
        width: 120,
        height: 90,
        ..SynthSpec::preset(SynthPreset::Tiny, seed)
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_scene() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("same_seed_same_bytes") else {
        return;
    };
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    generate(a.path(), &small(5), &encoder, &|_, _, _| {}).unwrap();
    generate(b.path(), &small(5), &encoder, &|_, _, _| {}).unwrap();
    generate(c.path(), &small(6), &encoder, &|_, _, _| {}).unwrap();
    let (ha, hb, hc) = (hashes(a.path()), hashes(b.path()), hashes(c.path()));
    assert!(ha.len() > 30, "{} files", ha.len());
    assert_eq!(ha, hb, "same seed must write the same bytes");
    assert_ne!(ha.get("point_cloud.ply"), hc.get("point_cloud.ply"));
    for required in [
        "cameras.json",
        "sparse/0/cameras.bin",
        "sparse/0/images.bin",
        "gt/queries.json",
        "gt/objects.json",
        "gt/gaussian_object.npy",
        "gt/test_cameras.json",
        "images/frame_00001.png",
        "language_features/frame_00001_s.npy",
    ] {
        assert!(ha.contains_key(required), "missing {required}");
    }
}

/// A synthetic scene reads through our readers (COLMAP and cameras.json agree), distills, and
/// evaluates to the figures measured for its seed.
#[test]
fn synthetic_scene_reads_distills_and_evaluates() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("synthetic_scene_reads") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let spec = SynthSpec {
        images: false,
        ..SynthSpec::preset(SynthPreset::Tiny, 2)
    };
    let summary = generate(dir.path(), &spec, &encoder, &|_, _, _| {}).unwrap();
    let source = SceneSource::open(dir.path()).unwrap();
    assert_eq!(source.views.len(), spec.views);
    assert_eq!(source.feature_dim, 512);
    // COLMAP and cameras.json describe the same cameras.
    let (cams, _) = colmap::read_colmap(&dir.path().join("sparse/0")).unwrap();
    for (c, v) in cams.iter().zip(&source.views) {
        assert_eq!(c.name, v.camera.name);
        for i in 0..3 {
            assert!((c.translation[i] - v.camera.translation[i]).abs() < 1e-9);
        }
    }
    let g = source.load_gaussians(false).unwrap();
    assert_eq!(g.len(), summary.gaussians);
    let params = DistillParams {
        noise: 50,
        ..DistillParams::preset(Preset::Lerf)
    };
    let (field, report) = distill::distill(&source, &g, &CpuBackend, &params, &Silent).unwrap();
    assert!(report.counts.clusters > 5);
    let queries = eval::read_queries(&dir.path().join("gt/queries.json")).unwrap();
    assert_eq!(queries.len(), summary.classes);
    let ev = eval::evaluate(
        dir.path(),
        &field,
        &g,
        &queries,
        &Frames::SceneTest,
        SelectMode::Multi { delta: 0.05 },
    )
    .unwrap();
    // The figures this seed gives, measured (the pipeline is deterministic: the same on
    // repeated runs and with RAYON_NUM_THREADS=1). Counts exactly; the percentages within
    // 1e-6 (room for a different summation order, none for a different answer).
    assert_eq!(
        report.counts,
        Counts {
            gaussians: 60_000,
            views: 24,
            masks_in_tables: 290,
            masks_visible: 290,
            masks_with_gaussians: 290,
            masks_kept: 239,
            kept_memberships: 204_338,
            graph_edges: 245,
            overlapping_mask_pairs: 12_535,
            clusters: 93,
            clusters_nonempty: 92,
            gaussians_assigned: 22_940,
            masks_composite: None,
            clusters_before_merge: None,
            gaussians_filled: None,
        }
    );
    let close = |what: &str, got: f64, want: f64| {
        assert!((got - want).abs() < 1e-6, "{what}: {got}, measured {want}");
    };
    assert_eq!(ev.selection_2d.pairs, 23);
    close("2D mIoU", ev.selection_2d.miou, 61.247_679_036_926_95);
    close("2D mAcc@0.25", ev.selection_2d.macc_25, 100.0 * 20.0 / 23.0);
    close("3D mIoU", ev.miou_3d.unwrap(), 32.079_212_898_908_01);
    // Per query: how many clusters and Gaussians its selection took.
    let picked: Vec<(&str, usize, usize)> = ev
        .queries
        .iter()
        .map(|q| (q.text.as_str(), q.clusters, q.selected))
        .collect();
    assert_eq!(
        picked,
        [
            ("apple", 5, 128),
            ("book", 6, 441),
            ("bottle", 3, 302),
            ("bowl", 1, 367),
            ("cabinet", 2, 77),
            ("chair", 2, 63),
            ("cup", 5, 367),
            ("door", 2, 2089),
            ("floor", 8, 2282),
            ("green apple", 7, 138),
            ("lamp", 6, 361),
            ("potted plant", 2, 323),
            ("sofa", 7, 5172),
            ("table", 5, 2314),
            ("wall", 27, 5183),
        ]
    );
    let sem = ev.semseg.expect("semseg from gt/objects.json");
    assert_eq!(sem.per_class.len(), summary.classes);
    assert_eq!(summary.classes, 15);
    close("semseg mIoU", sem.miou, 35.399_684_664_475_77);
    close("semseg mAcc", sem.macc, 37.015_151_467_269_38);
}

/// Each SAM failure mode does what docs/synthetic-benchmark.md says, alone, on one scene; and
/// the ones that change only features (crop drift, near-duplicate classes) leave every mask
/// map as it was.
#[test]
fn each_sam_failure_mode_changes_the_masks_as_it_says() {
    use lightsplat_bench::synth::SamFailures;
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("synth SAM failure modes") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, sam: SamFailures| {
        let dir = tmp.path().join(name);
        let spec = SynthSpec {
            images: false,
            sam,
            ..small(11)
        };
        let summary = generate(&dir, &spec, &encoder, &|_, _, _| {}).unwrap();
        (summary.masks_level3, hashes(&dir.join("language_features")))
    };
    let (clean, clean_files) = run("clean", SamFailures::none());
    let one = |f: fn(&mut SamFailures)| {
        let mut s = SamFailures::none();
        f(&mut s);
        s
    };
    let (merged, _) = run("merge", one(|s| s.merge_large = 1.0));
    assert!(
        merged < clean,
        "a support with what stands on it is one mask: {merged} vs {clean}"
    );
    let (shadowed, _) = run("shadow", one(|s| s.shadow = 1.0));
    assert!(
        shadowed > clean,
        "shadows are masks of their own: {shadowed} vs {clean}"
    );
    let (reflected, _) = run("reflection", one(|s| s.reflection = 1.0));
    assert!(
        reflected > clean,
        "reflections are masks: {reflected} vs {clean}"
    );
    let (textured, _) = run("texture", one(|s| s.texture = 3));
    assert!(
        textured > clean,
        "texture patches are masks: {textured} vs {clean}"
    );
    let (_, inconsistent) = run("inconsistent", one(|s| s.inconsistency = 0.9));
    assert_ne!(inconsistent, clean_files, "per-view fates differ");
    let (drifted, drifted_files) = run("drift", one(|s| s.crop_drift = 0.5));
    assert_eq!(drifted, clean);
    for (name, hash) in &clean_files {
        if name.ends_with("_s.npy") {
            assert_eq!(
                drifted_files.get(name),
                Some(hash),
                "{name}: masks unchanged"
            );
        }
    }
    assert_ne!(drifted_files, clean_files, "features drift");
    let (side_by_side, _) = run("adjacent", one(|s| s.merge_adjacent = 1.0));
    assert!(
        side_by_side < clean,
        "objects touching in the image are one mask: {side_by_side} vs {clean}"
    );
    // Near-duplicate classes change features only.
    let mut near = SamFailures::none();
    near.near_duplicate = 0.5;
    let (near_masks, near_files) = run("near", near);
    assert_eq!(near_masks, clean);
    for (name, hash) in &clean_files {
        if name.ends_with("_s.npy") {
            assert_eq!(near_files.get(name), Some(hash), "{name}: masks unchanged");
        }
    }
    assert_ne!(near_files, clean_files, "look-alike classes' features move");
}

/// `method=refined` end to end on a small realistic scene: every refinement does its part (the
/// composite masks are found and set aside, the merge pass joins clusters, the neighbour fill
/// assigns Gaussians no mask gave a cluster), the field is consistent, and `paper` is untouched
/// by the switches existing.
#[test]
fn refined_method_sets_aside_composites_merges_fragments_and_fills_coverage() {
    use lightsplat_bench::synth::SamFailures;
    use lightsplat_core::field::NO_CLUSTER;
    use lightsplat_core::params::Refinements;
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("refined method") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let spec = SynthSpec {
        images: false,
        sam: SamFailures::realistic(),
        ..SynthSpec::preset(SynthPreset::Tiny, 4)
    };
    generate(dir.path(), &spec, &encoder, &|_, _, _| {}).unwrap();
    let source = SceneSource::open(dir.path()).unwrap();
    let g = source.load_gaussians(false).unwrap();
    let paper = DistillParams {
        noise: 50,
        ..DistillParams::preset(Preset::Lerf)
    };
    let refined = DistillParams {
        refine: Refinements::REFINED,
        ..paper
    };
    let (pf, pr) = distill::distill(&source, &g, &CpuBackend, &paper, &Silent).unwrap();
    let (rf, rr) = distill::distill(&source, &g, &CpuBackend, &refined, &Silent).unwrap();
    assert_eq!(pr.counts.masks_composite, None, "paper runs no refinement");
    assert_eq!(pr.counts.gaussians_filled, None);
    let composite = rr.counts.masks_composite.unwrap();
    assert!(
        composite > 0,
        "realistic SAM merges supports with what stands on them"
    );
    let before = rr.counts.clusters_before_merge.unwrap();
    assert!(
        rr.counts.clusters < before,
        "{} !< {before}",
        rr.counts.clusters
    );
    let filled = rr.counts.gaussians_filled.unwrap();
    assert!(filled > 0);
    assert!(
        rr.counts.gaussians_assigned > pr.counts.gaussians_assigned,
        "coverage {} vs paper {}",
        rr.counts.gaussians_assigned,
        pr.counts.gaussians_assigned
    );
    for (field, report) in [(&pf, &pr), (&rf, &rr)] {
        let n = field.n_clusters();
        assert!(field
            .cluster_ids
            .iter()
            .all(|&c| c == NO_CLUSTER || (c as usize) < n));
        let sizes: u64 = field.cluster_sizes.iter().map(|&s| s as u64).sum();
        assert_eq!(sizes as usize, report.counts.gaussians_assigned);
        assert_eq!(field.cluster_features.len(), n * field.dim);
    }
    // The provenance names a cluster only for masks still kept (composites are not).
    let kept_masks = rf.masks.cluster.iter().filter(|&&c| c >= 0).count();
    assert_eq!(kept_masks, rr.counts.masks_kept - composite);
    assert_eq!(rr.params.refine, Refinements::REFINED);
}
