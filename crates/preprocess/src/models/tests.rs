//! Unit tests of what needs no model: the backend names and `sam.json`'s checks.

use std::path::Path;

use super::*;
use crate::PreprocessError;

#[test]
fn backends_parse_and_print_as_the_cli_spells_them() {
    for (text, backend) in [
        ("cpu", Backend::Cpu),
        ("gpu", Backend::Gpu),
        ("auto", Backend::Auto),
    ] {
        assert_eq!(text.parse::<Backend>().unwrap(), backend);
        assert_eq!(backend.to_string(), text);
    }
    assert_eq!("CUDA".parse::<Backend>().unwrap(), Backend::Gpu);
    let err = "tpu".parse::<Backend>().unwrap_err();
    assert!(err.to_string().contains("cpu, gpu or auto"), "{err}");
}

/// A SAM folder with empty model files (enough for every check before a model is opened).
fn sam_folder(json: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("encoder.onnx"), b"").unwrap();
    std::fs::write(dir.path().join("decoder.onnx"), b"").unwrap();
    std::fs::write(dir.path().join("sam.json"), json).unwrap();
    dir
}

fn spec_error(json: &str) -> String {
    let dir = sam_folder(json);
    match SamSpec::from_dir(dir.path()) {
        Err(e @ PreprocessError::Model { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("sam.json"), "names the file: {msg}");
            msg
        }
        other => panic!("{other:?}"),
    }
}

const FULL: &str = r#"{"name": "t", "encoder": "encoder.onnx", "decoder": "decoder.onnx",
    "masks_per_prompt": 3, "interface": "lightsplat", "input_side": 1024,
    "pixel_mean": [1, 2, 3], "pixel_std": [4, 5, 6], "source": "ignored"}"#;

#[test]
fn a_complete_sam_json_is_read_without_opening_the_models() {
    let dir = sam_folder(FULL);
    let spec = SamSpec::from_dir(dir.path()).unwrap();
    assert_eq!(spec.name, "t");
    assert_eq!(spec.encoder, dir.path().join("encoder.onnx"));
    assert_eq!(spec.decoder, dir.path().join("decoder.onnx"));
    assert_eq!(spec.masks_per_prompt, 3);
    assert_eq!(spec.interface, SamInterface::Lightsplat);
    assert_eq!(spec.input_side, 1024);
    assert_eq!(spec.pixel_mean, [1.0, 2.0, 3.0]);
    assert_eq!(spec.pixel_std, [4.0, 5.0, 6.0]);
    let defaults = sam_folder(
        r#"{"name": "t", "encoder": "encoder.onnx", "decoder": "decoder.onnx",
            "masks_per_prompt": 1, "interface": "sam-onnx"}"#,
    );
    let spec = SamSpec::from_dir(defaults.path()).unwrap();
    assert_eq!(spec.interface, SamInterface::SamOnnx);
    assert_eq!(
        (spec.pixel_mean, spec.pixel_std),
        (SAM_PIXEL_MEAN, SAM_PIXEL_STD)
    );
}

#[test]
fn sam_json_errors_name_the_file_and_the_field() {
    let cases = [
        (FULL.replace(r#""name": "t","#, ""), "field `name`: missing"),
        (
            FULL.replace("decoder.onnx\"", "nope.onnx\""),
            "field `decoder`",
        ),
        (
            FULL.replace("\"lightsplat\"", "\"sam2\""),
            "field `interface`",
        ),
        (
            FULL.replace("\"masks_per_prompt\": 3", "\"masks_per_prompt\": 2"),
            "field `masks_per_prompt`",
        ),
        (
            FULL.replace("\"masks_per_prompt\": 3", "\"masks_per_prompt\": -1"),
            "field `masks_per_prompt`",
        ),
        (FULL.replace("1024", "512"), "field `input_side`"),
        (FULL.replace("[1, 2, 3]", "[1, 2]"), "field `pixel_mean`"),
        (FULL.replace("[4, 5, 6]", "[4, 0, 6]"), "field `pixel_std`"),
        ("[1, 2]".to_string(), "not a JSON object"),
        ("{".to_string(), "not JSON"),
    ];
    for (json, expected) in cases {
        let msg = spec_error(&json);
        assert!(msg.contains(expected), "{expected:?} in {msg}");
    }
    let missing = spec_error(&FULL.replace("decoder.onnx\"", "nope.onnx\""));
    assert!(
        missing.contains("nope.onnx"),
        "names the missing file: {missing}"
    );
}

#[test]
fn an_oversized_or_absent_sam_json_is_refused() {
    let big = format!("{{\"name\": \"{}\"}}", "x".repeat(70 * 1024));
    assert!(spec_error(&big).contains("over"));
    let err = SamSpec::from_dir(Path::new("/nonexistent-sam")).unwrap_err();
    assert!(
        err.to_string().contains("/nonexistent-sam/sam.json"),
        "{err}"
    );
}

#[test]
fn the_bundled_image_tower_is_named_as_its_file() {
    let file = Path::new(BUNDLED_TEST_IMAGE_ENCODER);
    assert!(
        file.is_file(),
        "models/test-image-encoder/model.onnx is committed"
    );
    assert_eq!(
        clip::model_name(file),
        clip::BUNDLED_TEST_IMAGE_ENCODER_NAME
    );
}

#[test]
fn an_image_tower_is_named_by_encoder_json_else_its_folder() {
    let dir = tempfile::tempdir().unwrap();
    let clip_dir = dir.path().join("ViT-B-16-laion2b_s34b_b88k");
    std::fs::create_dir_all(&clip_dir).unwrap();
    let image = clip_dir.join("image.onnx");
    assert_eq!(clip::model_name(&image), "ViT-B-16-laion2b_s34b_b88k");
    std::fs::write(
        clip_dir.join("encoder.json"),
        r#"{"name": "ViT-B-16/laion2b_s34b_b88k"}"#,
    )
    .unwrap();
    assert_eq!(clip::model_name(&image), "ViT-B-16/laion2b_s34b_b88k");
    std::fs::write(
        clip_dir.join("encoder.json"),
        r#"{"name": "text", "image_tower": {"name": "image"}}"#,
    )
    .unwrap();
    assert_eq!(clip::model_name(&image), "image");
    assert_eq!(clip::model_name(&dir.path().join("tower.onnx")), "tower");
}

#[test]
fn sessions_can_move_to_worker_threads() {
    fn send<T: Send>() {}
    send::<SamOnnx>();
    send::<ClipImageTower>();
}
