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

/// Whether `stderr` says ONNX Runtime is missing (after a SKIP line; a failure under
/// `REQUIRE_ORT`).
fn runtime_missing(stderr: &str) -> bool {
    let missing = stderr.contains("ONNX Runtime") || stderr.contains("ORT_DYLIB_PATH");
    missing
        && lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_ORT",
            "text query through the CLI",
            format_args!("ONNX Runtime library not available ({stderr})"),
        )
        .is_none()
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
        // The ranking is what is measured here, not the "no match" test (tests/it/no_match.rs).
        let o = lightsplat(&[
            "select",
            field_s,
            "--text",
            &q.text,
            "--mode",
            "multi",
            "--format",
            "indices",
            "--always-select",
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
    // --negatives: the answer is the core's relevancy ranking with the same encoder, and a bad
    // list is refused naming the phrase.
    let q = &queries[0];
    let o = lightsplat(&[
        "select",
        field_s,
        "--text",
        &q.text,
        "--mode",
        "multi",
        "--negatives",
        "canonical",
        "--always-select",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let answer: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let encoder = lightsplat_text::TextEncoder::open_default().unwrap();
    let (f, _) = lightsplat_core::field::Field::load(&field).unwrap();
    let expected = crate::common::canonical_relevant_selection(&f, &encoder, &q.text);
    assert_eq!(answer["indices"], serde_json::json!(expected.indices));
    let o = lightsplat(&[
        "select",
        field_s,
        "--text",
        &q.text,
        "--negatives",
        "wall,,floor",
    ]);
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("negative 1"), "{stderr}");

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

/// A toy scene whose features are random prototypes in 512 dimensions: the test encoder's
/// dimension, another space.
fn foreign_512_field(dir: &std::path::Path) -> std::path::PathBuf {
    let spec = ToySpec {
        gaussians_per_object: 500,
        views: 8,
        dim: 512,
        ..ToySpec::default()
    };
    write_toy_scene(&dir.join("foreign"), &spec).unwrap();
    let out = dir.join("foreign-field");
    let o = lightsplat(&[
        "-q",
        "distill",
        dir.join("foreign").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--noise",
        "20",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

/// The wrong encoder says so on stderr (and `--strict` refuses); the right one does not.
#[test]
fn a_text_query_in_the_wrong_space_warns_and_strict_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let probe = lightsplat(&["embed", "x"]);
    if !probe.status.success() && runtime_missing(&String::from_utf8_lossy(&probe.stderr)) {
        return;
    }
    let foreign = foreign_512_field(dir.path());
    let f = foreign.to_str().unwrap();
    // Its features record no encoder: the bundled test encoder refuses it, saying how to get
    // the real CLIP, unless allowed.
    let o = lightsplat(&["select", f, "--text", "chair"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("record no encoder") && err.contains("scripts/setup/fetch-clip.sh"),
        "{err}"
    );
    let o = lightsplat(&[
        "select",
        f,
        "--text",
        "chair",
        "--allow-test-encoder",
        "--always-select",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("query encoded by test-encoder"), "{err}");
    assert!(
        err.contains("warning:") && err.contains("probably not the CLIP"),
        "{err}"
    );
    let o = lightsplat(&[
        "select",
        f,
        "--text",
        "chair",
        "--strict",
        "--allow-test-encoder",
        "--always-select",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--strict"), "{err}");
    // An embedding carries no encoder: nothing to warn about.
    let e = dir.path().join("e.json");
    std::fs::write(&e, serde_json::to_string(&vec![0.1f32; 512]).unwrap()).unwrap();
    let o = lightsplat(&[
        "select",
        f,
        "--embedding",
        e.to_str().unwrap(),
        "--always-select",
    ]);
    assert!(!String::from_utf8_lossy(&o.stderr).contains("warning"));

    // The scene's own encoder: no warning, and the encoder is named.
    let scene = dir.path().join("room");
    let field = dir.path().join("room-field");
    let o = lightsplat(&[
        "-q",
        "synth",
        scene.to_str().unwrap(),
        "--seed",
        "2",
        "--no-images",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = lightsplat(&[
        "-q",
        "distill",
        scene.to_str().unwrap(),
        "--out",
        field.to_str().unwrap(),
        "--noise",
        "50",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(field.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["feature_encoder"]["name"], "test-encoder", "{meta}");
    for text in ["sofa", "lamp", "table"] {
        let o = lightsplat(&[
            "select",
            field.to_str().unwrap(),
            "--text",
            text,
            "--strict",
            "--always-select",
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success() && !err.contains("warning"),
            "{text}: {err}"
        );
    }
    // The scene records another encoder (its hash changed): the mismatch is named.
    let mut m = meta.clone();
    m["feature_encoder"]["xxh3"] = serde_json::json!("0000000000000000");
    m["feature_encoder"]["name"] = serde_json::json!("ViT-B-16/laion2b_s34b_b88k");
    std::fs::write(field.join("meta.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    let o = lightsplat(&["select", field.to_str().unwrap(), "--text", "sofa"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && err.contains("were made with ViT-B-16/laion2b_s34b_b88k"),
        "the test encoder refuses a scene in another space: {err}"
    );
    let o = lightsplat(&[
        "select",
        field.to_str().unwrap(),
        "--text",
        "sofa",
        "--allow-test-encoder",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("speak ViT-B-16/laion2b_s34b_b88k"), "{err}");
}

/// Embeddings as numpy writes them: float64, and (1, D) rows.
#[test]
fn embeddings_in_float64_and_one_row_matrices_are_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let field = foreign_512_field(dir.path());
    let v: Vec<f64> = (0..512)
        .map(|i| ((i * 37 % 11) as f64 - 5.0) / 7.0)
        .collect();
    let f64_path = dir.path().join("q64.npy");
    lightsplat_core::npy::write(&f64_path, &[512], &v).unwrap();
    let row = dir.path().join("row.npy");
    let v32: Vec<f32> = v.iter().map(|&x| x as f32).collect();
    lightsplat_core::npy::write(&row, &[1, 512], &v32).unwrap();
    let flat = dir.path().join("flat.npy");
    lightsplat_core::npy::write(&flat, &[512], &v32).unwrap();
    let answer = |p: &std::path::Path| {
        let o = lightsplat(&[
            "select",
            field.to_str().unwrap(),
            "--embedding",
            p.to_str().unwrap(),
            "--format",
            "indices",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o.stdout
    };
    let want = answer(&flat);
    assert!(!want.is_empty());
    assert_eq!(answer(&f64_path), want, "float64");
    assert_eq!(answer(&row), want, "(1, D)");
}

/// A write that fails names the path it could not write.
#[test]
fn write_errors_name_their_path() {
    let dir = tempfile::tempdir().unwrap();
    let field = foreign_512_field(dir.path());
    let blocker = dir.path().join("a-file");
    std::fs::write(&blocker, b"x").unwrap();
    let e = dir.path().join("e.json");
    std::fs::write(&e, serde_json::to_string(&vec![0.1f32; 512]).unwrap()).unwrap();
    let under_file = blocker.join("out");
    let cases: Vec<Vec<String>> = vec![
        vec![
            "distill".into(),
            dir.path().join("foreign").display().to_string(),
            "--noise".into(),
            "20".into(),
            "--out".into(),
            under_file.join("field").display().to_string(),
        ],
        vec![
            "segment".into(),
            field.display().to_string(),
            "--class-embeddings".into(),
            e.display().to_string(),
            "--out".into(),
            under_file.join("labels.npy").display().to_string(),
        ],
        vec![
            "select".into(),
            field.display().to_string(),
            "--embedding".into(),
            e.display().to_string(),
            "--format".into(),
            "u32".into(),
            "--out".into(),
            under_file.join("ids.u32").display().to_string(),
        ],
    ];
    for args in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = lightsplat(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{a:?} succeeded");
        assert!(
            err.contains(&under_file.display().to_string()),
            "{a:?}: {err}"
        );
    }
}

/// Swapped arguments get a hint: a scene where a field is expected, and the reverse.
#[test]
fn swapped_field_and_scene_arguments_get_a_hint() {
    let dir = tempfile::tempdir().unwrap();
    let field = foreign_512_field(dir.path());
    let scene = dir.path().join("foreign");
    let e = dir.path().join("e.json");
    std::fs::write(&e, serde_json::to_string(&vec![0.1f32; 512]).unwrap()).unwrap();
    let o = lightsplat(&[
        "select",
        scene.to_str().unwrap(),
        "--embedding",
        e.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("scene folder, not a field"), "{err}");
    let o = lightsplat(&[
        "distill",
        field.to_str().unwrap(),
        "--out",
        dir.path().join("x").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("is a field written by distill"), "{err}");
    let o = lightsplat(&["distill", "/nonexistent/room", "--out", "/tmp/x"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/nonexistent/room does not exist"), "{err}");
}
