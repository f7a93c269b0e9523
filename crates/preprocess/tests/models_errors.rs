//! A model in the wrong role, a missing file or an unavailable backend is refused on open with
//! a message naming the file and what is wrong. Skips without ONNX Runtime (`REQUIRE_ORT=1`
//! fails instead).

mod models_support;

use std::path::{Path, PathBuf};

use lightsplat_preprocess::models::{
    Backend, ClipImageTower, SamInterface, SamOnnx, SamSpec, CPU_PROVIDER, CUDA_PROVIDER,
};
use lightsplat_preprocess::PreprocessError;
use models_support::{models_dir, ort_or_skip};

fn text_encoder() -> PathBuf {
    models_dir("test-encoder/model.onnx")
}

fn test_sam() -> SamSpec {
    SamSpec::from_dir(&models_dir("test-sam")).expect("models/test-sam/sam.json")
}

/// The `Model` error's message, which must name `path`.
fn model_error(result: Result<impl std::fmt::Debug, PreprocessError>, path: &Path) -> String {
    match result {
        Err(e @ PreprocessError::Model { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains(&path.display().to_string()),
                "names {}: {msg}",
                path.display()
            );
            msg
        }
        other => panic!(
            "expected a Model error for {}, got {other:?}",
            path.display()
        ),
    }
}

#[test]
fn a_model_in_the_wrong_role_names_what_it_lacks() {
    if !ort_or_skip("a_model_in_the_wrong_role_names_what_it_lacks") {
        return;
    }
    // The text tower as a SAM decoder: no image_embeddings; its int64 input is listed.
    let spec = SamSpec {
        decoder: text_encoder(),
        ..test_sam()
    };
    let msg = model_error(SamOnnx::open(&spec, Backend::Cpu), &text_encoder());
    assert!(
        msg.contains("`image_embeddings`") && msg.contains("float32 of rank 4"),
        "{msg}"
    );
    assert!(
        msg.contains("input_ids: Tensor<i64>"),
        "lists what the model has: {msg}"
    );

    // SAM's official interface asked of the lightsplat decoder: no mask_input.
    let spec = SamSpec {
        interface: SamInterface::SamOnnx,
        ..test_sam()
    };
    let msg = model_error(SamOnnx::open(&spec, Backend::Cpu), &spec.decoder);
    assert!(
        msg.contains("`mask_input`") && msg.contains("sam-onnx"),
        "{msg}"
    );

    // The decoder as the encoder: several inputs, not one image.
    let spec = SamSpec {
        encoder: test_sam().decoder,
        ..test_sam()
    };
    let msg = model_error(SamOnnx::open(&spec, Backend::Cpu), &spec.encoder);
    assert!(
        msg.contains("SAM image encoder") && msg.contains("exactly one"),
        "{msg}"
    );

    // A spec that says 1 mask per prompt for a 3-mask decoder.
    let spec = SamSpec {
        masks_per_prompt: 1,
        ..test_sam()
    };
    let msg = model_error(SamOnnx::open(&spec, Backend::Cpu), &spec.decoder);
    assert!(msg.contains("3 masks per prompt"), "{msg}");

    // The text tower and the SAM decoder as image towers.
    let msg = model_error(
        ClipImageTower::open(&text_encoder(), Backend::Cpu),
        &text_encoder(),
    );
    assert!(
        msg.contains("CLIP image tower") && msg.contains("float32 input of rank 4"),
        "{msg}"
    );
    let decoder = test_sam().decoder;
    let msg = model_error(ClipImageTower::open(&decoder, Backend::Cpu), &decoder);
    assert!(msg.contains("exactly one"), "{msg}");

    // Not an ONNX file at all.
    let dir = tempfile::tempdir().expect("tempdir");
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").expect("write");
    let msg = model_error(ClipImageTower::open(&junk, Backend::Cpu), &junk);
    assert!(msg.contains("cannot load"), "{msg}");
}

#[test]
fn a_missing_model_names_the_file() {
    // Checked before ONNX Runtime is loaded: no skip.
    let missing = Path::new("/nonexistent/encoder.onnx");
    let spec = SamSpec {
        encoder: missing.to_path_buf(),
        ..test_sam()
    };
    let msg = model_error(SamOnnx::open(&spec, Backend::Cpu), missing);
    assert!(msg.contains("not found"), "{msg}");
    let msg = model_error(ClipImageTower::open(missing, Backend::Cpu), missing);
    assert!(msg.contains("not found"), "{msg}");
    let msg = model_error(SamSpec::from_files(&test_sam().encoder, missing), missing);
    assert!(msg.contains("not found"), "{msg}");
}

#[test]
fn sam_spec_from_files_reads_the_interface_from_the_decoder() {
    if !ort_or_skip("sam_spec_from_files_reads_the_interface_from_the_decoder") {
        return;
    }
    let sam = test_sam();
    let spec = SamSpec::from_files(&sam.encoder, &sam.decoder).expect("the test pair");
    assert_eq!(
        (spec.interface, spec.masks_per_prompt),
        (SamInterface::Lightsplat, 3)
    );
    assert_eq!(spec.name, "test-sam");
    assert_eq!(
        (spec.pixel_mean, spec.pixel_std, spec.input_side),
        (sam.pixel_mean, sam.pixel_std, 1024)
    );
}

#[test]
fn gpu_says_why_it_cannot_be_had_and_auto_falls_back_to_the_cpu() {
    if !ort_or_skip("gpu_says_why_it_cannot_be_had") {
        return;
    }
    let tower = models_dir("test-image-encoder/model.onnx");
    match ClipImageTower::open(&tower, Backend::Gpu) {
        // A CUDA build of ONNX Runtime on a machine with a GPU.
        Ok(t) => assert_eq!(t.execution_provider(), CUDA_PROVIDER),
        Err(PreprocessError::Runtime(why)) => {
            println!("Backend::Gpu: {why}");
            assert!(why.contains("CUDA"), "{why}");
            assert!(why.contains("model.onnx"), "names the model: {why}");
            let auto = ClipImageTower::open(&tower, Backend::Auto).expect("auto opens");
            assert_eq!(auto.execution_provider(), CPU_PROVIDER);
        }
        Err(other) => panic!("{other:?}"),
    }
    let cpu = ClipImageTower::open(&tower, Backend::Cpu).expect("cpu opens");
    assert_eq!(cpu.execution_provider(), CPU_PROVIDER);
}
