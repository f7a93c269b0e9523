//! Text queries through the CLI: `embed`, and `select --text` refusing a scene whose feature
//! dimension differs from the encoder's, naming both.

use std::process::Command;

use lightsplat::distill::{self, DistillParams, Silent};
use lightsplat::field::FieldMeta;
use lightsplat::render::CpuBackend;
use lightsplat::scene::SceneSource;
use lightsplat::toy::{write_toy_scene, ToySpec};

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
