//! Text queries through the CLI: `embed`, and `select --text` refusing a scene whose feature
//! dimension differs from the encoder's, naming both.

use std::process::Command;

use lightsplat_bench::toy::{write_toy_scene, ToySpec};
use lightsplat_core::distill::{self, DistillParams, Silent};
use lightsplat_core::field::FieldMeta;
use lightsplat_core::render::CpuBackend;
use lightsplat_core::scene::SceneSource;

fn lightsplat(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(args)
        .output()
        .expect("run lightsplat")
}

fn runtime_missing(stderr: &str) -> bool {
    let missing = stderr.contains("ONNX Runtime") || stderr.contains("ORT_DYLIB_PATH");
    if missing && std::env::var_os("REQUIRE_ORT").is_none() {
        eprintln!("SKIP: ONNX Runtime library not available ({stderr})");
        return true;
    }
    false
}

#[test]
fn embed_prints_a_unit_vector_and_select_checks_dimensions() {
    let o = lightsplat(&["embed", "a red chair"]);
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    if !o.status.success() && runtime_missing(&stderr) {
        return;
    }
    assert!(o.status.success(), "{stderr}");
    let v: Vec<f32> = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v.len(), 512);
    let norm: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);

    // A 64-dimensional scene: the 512-d encoder is refused with both dimensions named.
    let dir = tempfile::tempdir().unwrap();
    let spec = ToySpec {
        gaussians_per_object: 500,
        views: 8,
        ..ToySpec::default()
    };
    write_toy_scene(&dir.path().join("scene"), &spec).unwrap();
    let source = SceneSource::open(&dir.path().join("scene")).unwrap();
    let g = source.load_gaussians(false).unwrap();
    let params = DistillParams {
        noise: 20,
        ..DistillParams::default()
    };
    let (field, report) = distill::distill(&source, &g, &CpuBackend, &params, &Silent).unwrap();
    let out = dir.path().join("field");
    field
        .save(
            &out,
            &FieldMeta::describe(&source, g.len(), &field, report).unwrap(),
        )
        .unwrap();
    let o = lightsplat(&["select", out.to_str().unwrap(), "--text", "chair"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("512") && err.contains("64"), "{err}");
}

/// The whole text path as a user runs it: `synth` writes a scene whose features speak the
/// default encoder's space, `distill` makes a field, and `select --text CLASS` (a fresh process
/// per query, so the encoder and tokenizer run for real each time) picks that class's objects.
#[test]
fn synth_distill_select_text_picks_the_right_objects() {
    let dir = tempfile::tempdir().unwrap();
    let (scene, field) = (dir.path().join("scene"), dir.path().join("field"));
    let (scene_s, field_s) = (scene.to_str().unwrap(), field.to_str().unwrap());
    let o = lightsplat(&["synth", scene_s, "--seed", "4", "--no-images", "--quiet"]);
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    if !o.status.success() && runtime_missing(&stderr) {
        return;
    }
    assert!(o.status.success(), "synth: {stderr}");
    let o = lightsplat(&[
        "distill", scene_s, "--out", field_s, "--noise", "50", "--quiet",
    ]);
    assert!(
        o.status.success(),
        "distill: {}",
        String::from_utf8_lossy(&o.stderr)
    );

    let truth = lightsplat_bench::eval::read_truth(&scene).unwrap().unwrap();
    let queries = lightsplat_bench::eval::read_queries(&scene.join("gt/queries.json")).unwrap();
    assert!(queries.len() >= 10, "{} classes", queries.len());
    let (mut good, mut lines) = (0, vec![]);
    for q in &queries {
        let o = lightsplat(&[
            "select", field_s, "--text", &q.text, "--mode", "multi", "--format", "indices",
        ]);
        assert!(
            o.status.success(),
            "select {:?}: {}",
            q.text,
            String::from_utf8_lossy(&o.stderr)
        );
        let indices: Vec<usize> = String::from_utf8_lossy(&o.stdout)
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        let on_target = indices
            .iter()
            .filter(|&&i| {
                let o = truth.gaussian_object[i];
                o >= 0 && q.gt_objects.contains(&(o as u32))
            })
            .count();
        let precision = on_target as f64 / indices.len().max(1) as f64;
        // The object most of the selection lies on.
        let mut per_object = std::collections::HashMap::<i32, usize>::new();
        for &i in &indices {
            *per_object.entry(truth.gaussian_object[i]).or_default() += 1;
        }
        let dominant = per_object
            .into_iter()
            .max_by_key(|&(o, n)| (n, o))
            .map(|(o, _)| o);
        let hit = dominant.is_some_and(|o| o >= 0 && q.gt_objects.contains(&(o as u32)));
        lines.push(format!(
            "{:>14}: {:>5} selected, precision {precision:.2}, mostly on {dominant:?} (gt {:?}){}",
            q.text,
            indices.len(),
            q.gt_objects,
            if hit { "" } else { "  MISS" }
        ));
        if hit {
            good += 1;
        }
    }
    let report = lines.join("\n");
    eprintln!("{report}");
    // Measured: 14 of 15 classes at seed 4; the miss is "chair" landing on the sofa (the
    // tiny room's one chair is seen little, and the two share seat and back parts). A text
    // space unrelated to the features would hit about one class in fifteen.
    assert!(
        good * 10 >= queries.len() * 8,
        "only {good} of {} text queries land mostly on their objects:\n{report}",
        queries.len()
    );
}
