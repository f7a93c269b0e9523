use std::ffi::OsString;
use std::path::Path;
use std::sync::Arc;

use super::runtime::{library_names, load_error, locate_runtime};
use super::*;
use crate::tokenizer::{padded, CONTEXT_LENGTH};

const TEST_MODEL_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/test-encoder");

/// `Some(())` when ONNX Runtime is available; otherwise prints SKIP (or panics under
/// REQUIRE_ORT=1).
fn ort_available(test: &str) -> bool {
    match find_runtime_library() {
        Ok(_) => true,
        Err(e) => lightsplat_testkit::skip_or_fail::<()>("REQUIRE_ORT", test, e).is_some(),
    }
}

struct Case {
    text: String,
    ids: Vec<i64>,
    embedding: Vec<f32>,
}

struct Reference {
    dim: usize,
    seq: Option<usize>,
    cases: Vec<Case>,
}

fn reference(model_file: &str) -> Reference {
    let data = std::fs::read_to_string(format!("{TEST_MODEL_DIR}/reference.json"))
        .expect("models/test-encoder/reference.json (run models/make_test_encoder.py)");
    let json: serde_json::Value = serde_json::from_str(&data).unwrap();
    let m = &json["models"][model_file];
    let cases = m["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| Case {
            text: c["text"].as_str().unwrap().to_string(),
            ids: c["ids"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap())
                .collect(),
            embedding: c["embedding"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect(),
        })
        .collect();
    Reference {
        dim: m["dim"].as_u64().unwrap() as usize,
        seq: m["seq"].as_u64().map(|s| s as usize),
        cases,
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn encoder_is_send_and_sync() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<TextEncoder>();
}

#[test]
fn variable_length_model_matches_numpy_reference() {
    if !ort_available("variable_length_model_matches_numpy_reference") {
        return;
    }
    let r = reference("model.onnx");
    let enc = TextEncoder::open(format!("{TEST_MODEL_DIR}/model.onnx")).unwrap();
    assert_eq!(enc.sequence_length(), SequenceLength::Variable);
    assert_eq!(r.seq, None);
    assert_eq!(enc.dim(), r.dim);
    assert_eq!(enc.dim(), 512);
    let mut worst = (0.0f32, 0.0f32);
    for case in &r.cases {
        assert_eq!(enc.tokenize(&case.text), case.ids, "{:?}", case.text);
        let var = enc.encode(&case.text).unwrap();
        let pad = enc.encode_ids(&padded(&case.ids, CONTEXT_LENGTH)).unwrap();
        let dv = max_abs_diff(&var, &case.embedding);
        let dp = max_abs_diff(&pad, &case.embedding);
        assert!(
            dv <= 1e-5,
            "{:?}: variable-length feed differs by {dv}",
            case.text
        );
        assert!(
            dp <= 1e-5,
            "{:?}: padded-77 feed differs by {dp}",
            case.text
        );
        worst = (worst.0.max(dv), worst.1.max(dp));
    }
    println!(
        "{} cases; max |ort - numpy|: variable {:.2e}, padded-77 {:.2e}",
        r.cases.len(),
        worst.0,
        worst.1
    );
    // pad_to_context feeds 77 tokens and must agree as well.
    let opts = TextEncoderOptions {
        pad_to_context: true,
        ..Default::default()
    };
    let enc77 = TextEncoder::with_options(format!("{TEST_MODEL_DIR}/model.onnx"), &opts).unwrap();
    for case in &r.cases {
        let e = enc77.encode(&case.text).unwrap();
        assert!(max_abs_diff(&e, &case.embedding) <= 1e-5);
    }
}

#[test]
fn fixed_length_model_is_fed_padded_ids() {
    if !ort_available("fixed_length_model_is_fed_padded_ids") {
        return;
    }
    let r = reference("model-fixed77.onnx");
    let enc = TextEncoder::open(format!("{TEST_MODEL_DIR}/model-fixed77.onnx")).unwrap();
    assert_eq!(enc.sequence_length(), SequenceLength::Fixed(77));
    assert_eq!(r.seq, Some(77));
    assert_eq!(enc.dim(), r.dim);
    for case in &r.cases {
        let e = enc.encode(&case.text).unwrap();
        let d = max_abs_diff(&e, &case.embedding);
        assert!(d <= 1e-5, "{:?}: differs by {d}", case.text);
    }
    // A fixed-77 model refuses an unpadded row.
    assert!(enc.encode_ids(&r.cases[0].ids).is_err());
    // Its dimension is not the scene's 512.
    match enc.check_dim(512) {
        Err(TextError::Dimension { model, scene }) => {
            assert_eq!((model, scene), (r.dim, 512));
            let msg = enc.check_dim(512).unwrap_err().to_string();
            assert!(
                msg.contains(&r.dim.to_string()) && msg.contains("512"),
                "{msg}"
            );
        }
        other => panic!("expected a Dimension error, got {other:?}"),
    }
    assert!(enc.check_dim(r.dim).is_ok());
}

#[test]
fn batch_and_cache_agree_with_single_queries() {
    if !ort_available("batch_and_cache_agree_with_single_queries") {
        return;
    }
    let r = reference("model.onnx");
    let opts = TextEncoderOptions {
        cache_capacity: 3,
        ..Default::default()
    };
    let enc = TextEncoder::with_options(format!("{TEST_MODEL_DIR}/model.onnx"), &opts).unwrap();
    let texts: Vec<&str> = r.cases.iter().map(|c| c.text.as_str()).collect();
    let batch = enc.encode_batch(&texts).unwrap();
    for (case, e) in r.cases.iter().zip(&batch) {
        assert!(max_abs_diff(e, &case.embedding) <= 1e-5, "{:?}", case.text);
    }
    assert_eq!(enc.cache_len(), 3.min(texts.len()));
    enc.clear_cache();
    let a = enc.encode("a photo of a cat").unwrap();
    assert_eq!(enc.cache_len(), 1);
    // Same cleaned text, same entry.
    let b = enc.encode("  A  Photo of a CAT ").unwrap();
    assert_eq!(enc.cache_len(), 1);
    assert_eq!(a, b);
    assert_eq!(a, enc.encode_uncached("a photo of a cat").unwrap());
    let norm: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-5);
    // Eviction keeps the most recent entries.
    enc.encode("one").unwrap();
    enc.encode("two").unwrap();
    enc.encode("a photo of a cat").unwrap();
    enc.encode("three").unwrap();
    assert_eq!(enc.cache_len(), 3);
    let cache = enc.cache.lock();
    assert!(cache.contains("a photo of a cat"));
    assert!(!cache.contains("one"));
}

#[test]
fn concurrent_encodes_match_sequential() {
    if !ort_available("concurrent_encodes_match_sequential") {
        return;
    }
    let enc = Arc::new(TextEncoder::open(format!("{TEST_MODEL_DIR}/model.onnx")).unwrap());
    let texts: Vec<String> = (0..32)
        .map(|i| format!("object number {i} on the table"))
        .collect();
    let sequential: Vec<Vec<f32>> = texts
        .iter()
        .map(|t| enc.encode_uncached(t).unwrap())
        .collect();
    let handles: Vec<_> = (0..8)
        .map(|w| {
            let enc = enc.clone();
            let texts = texts.clone();
            std::thread::spawn(move || {
                (0..texts.len())
                    .filter(|i| i % 8 == w)
                    .map(|i| (i, enc.encode(&texts[i]).unwrap()))
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for h in handles {
        for (i, e) in h.join().unwrap() {
            assert_eq!(e, sequential[i], "{}", texts[i]);
        }
    }
    assert_eq!(enc.cache_len(), texts.len());
}

#[test]
fn rejects_models_with_unexpected_inputs_or_outputs() {
    if !ort_available("rejects_models_with_unexpected_inputs_or_outputs") {
        return;
    }
    let bad = format!("{TEST_MODEL_DIR}/bad");
    match TextEncoder::open(format!("{bad}/float-input.onnx")) {
        Err(e @ TextError::UnexpectedInputs { .. }) => {
            assert!(e.to_string().contains("int64"), "{e}")
        }
        other => panic!("float input: {other:?}"),
    }
    match TextEncoder::open(format!("{bad}/two-inputs.onnx")) {
        Err(TextError::UnexpectedInputs { found, .. }) => {
            assert!(found.contains("attention_mask"), "{found}")
        }
        other => panic!("two inputs: {other:?}"),
    }
    match TextEncoder::open(format!("{bad}/rank3-output.onnx")) {
        Err(e @ TextError::UnexpectedOutputs { .. }) => {
            assert!(e.to_string().contains("rank 2"), "{e}")
        }
        other => panic!("rank-3 output: {other:?}"),
    }
}

/// The compiled-in copy is the file it was built from, and gets the name and hash the file gets
/// (features made with one must match queries from the other).
#[test]
fn bundled_test_encoder_bytes_name_and_hash_match_its_file() {
    let bundled = Path::new(BUNDLED_TEST_ENCODER);
    let file = Path::new(TEST_MODEL_DIR).join("model.onnx");
    let bytes = models::bundled_model_bytes(bundled).expect("BUNDLED_TEST_ENCODER is bundled");
    assert!(bytes == std::fs::read(&file).unwrap().as_slice());
    assert_eq!(
        models::BUNDLED_TEST_ENCODER_NAME,
        identity::model_name(bundled)
    );
    assert_eq!(
        lightsplat_hash::bytes_xxh3(bytes),
        lightsplat_hash::file_xxh3(&file).unwrap()
    );
    // Another spelling of the same file is read from disk like any other model.
    let canonical = file.canonicalize().unwrap();
    assert!(models::bundled_model_bytes(&canonical).is_none());
}

#[test]
fn bundled_test_encoder_from_memory_encodes_like_its_file() {
    if !ort_available("bundled_test_encoder_from_memory_encodes_like_its_file") {
        return;
    }
    let memory = TextEncoder::open(BUNDLED_TEST_ENCODER).unwrap();
    let on_disk = Path::new(TEST_MODEL_DIR)
        .join("model.onnx")
        .canonicalize()
        .unwrap();
    let file = TextEncoder::open(&on_disk).unwrap();
    assert_eq!(memory.model_path(), Path::new(BUNDLED_TEST_ENCODER));
    assert_eq!(file.model_path(), on_disk);
    assert_eq!(memory.identity(), file.identity());
    assert_eq!(memory.identity().name, "test-encoder");
    assert_eq!(memory.sequence_length(), file.sequence_length());
    assert_eq!(
        (memory.input_name(), memory.output_name()),
        (file.input_name(), file.output_name())
    );
    for case in &reference("model.onnx").cases {
        assert_eq!(
            memory.encode_uncached(&case.text).unwrap(),
            file.encode_uncached(&case.text).unwrap(),
            "{:?}",
            case.text
        );
    }
}

#[test]
fn missing_model_is_reported_before_loading_the_runtime() {
    let path = format!("{TEST_MODEL_DIR}/does-not-exist.onnx");
    match TextEncoder::open(&path) {
        Err(e @ TextError::ModelMissing { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("does-not-exist.onnx") && msg.contains("LIGHTSPLAT_MODEL"),
                "{msg}"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn runtime_discovery_order() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("onnxruntime");
    // Nothing there: a clear error that names the fix.
    let err = locate_runtime(None, &cache).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, TextError::RuntimeMissing { .. }));
    assert!(
        msg.contains("scripts/setup/fetch-onnxruntime.sh") && msg.contains("ORT_DYLIB_PATH"),
        "{msg}"
    );
    // Newest version directory wins (numeric, not lexicographic, order).
    for v in ["1.9.0", "1.32.0", "1.24.4"] {
        std::fs::create_dir_all(cache.join(v)).unwrap();
        std::fs::write(cache.join(v).join(&library_names(v)[0]), b"").unwrap();
    }
    std::fs::create_dir_all(cache.join("not-a-version")).unwrap();
    let found = locate_runtime(None, &cache).unwrap();
    assert_eq!(
        found,
        cache.join("1.32.0").join(&library_names("1.32.0")[0])
    );
    // ORT_DYLIB_PATH overrides, and a wrong one is an error rather than a silent fallback.
    let custom = dir.path().join("custom.so");
    std::fs::write(&custom, b"").unwrap();
    assert_eq!(
        locate_runtime(Some(custom.clone().into()), &cache).unwrap(),
        custom
    );
    let missing = dir.path().join("missing.so");
    let err = locate_runtime(Some(missing.into()), &cache).unwrap_err();
    assert!(err.to_string().contains("missing.so"), "{err}");
    // Empty ORT_DYLIB_PATH counts as unset.
    assert!(locate_runtime(Some(OsString::new()), &cache).is_ok());
}

#[test]
fn version_and_load_errors_say_what_to_do() {
    let e = load_error(
        ort::LoadDynamicError::BadVersion {
            version_str: "1.16.3".into(),
            path: "/opt/ort/libonnxruntime.so".into(),
        },
        Path::new("/opt/ort/libonnxruntime.so"),
    );
    let msg = e.to_string();
    assert!(matches!(e, TextError::RuntimeVersion { .. }));
    assert!(
        msg.contains("1.16.3") && msg.contains(&format!(">= 1.{REQUIRED_ORT_MINOR}")),
        "{msg}"
    );
    assert!(msg.contains("fetch-onnxruntime.sh"), "{msg}");
    let e = load_error(
        ort::LoadDynamicError::MissingApi {
            path: "/tmp/x.so".into(),
        },
        Path::new("/tmp/x.so"),
    );
    assert!(matches!(e, TextError::RuntimeLoad { .. }));
    assert!(e.to_string().contains("/tmp/x.so"));
}

/// Loading a file that is not ONNX Runtime fails with RuntimeLoad. The library is loaded
/// once per process, so this runs the check in a child process of this test binary.
#[test]
fn bad_runtime_library_is_reported() {
    if std::env::var_os("LIGHTSPLAT_TEXT_CHILD").is_some() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libonnxruntime.so.1.99.0");
    std::fs::write(&fake, b"not a shared library").unwrap();
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "encoder::tests::child_open_with_bad_runtime",
            "--ignored",
            "--nocapture",
        ])
        .env("LIGHTSPLAT_TEXT_CHILD", "1")
        .env("ORT_DYLIB_PATH", &fake)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "child failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("CHILD-OK"), "{stdout}");
}

#[test]
#[ignore = "run by bad_runtime_library_is_reported in a child process"]
fn child_open_with_bad_runtime() {
    if std::env::var_os("LIGHTSPLAT_TEXT_CHILD").is_none() {
        return;
    }
    match TextEncoder::open(format!("{TEST_MODEL_DIR}/model.onnx")) {
        Err(e @ TextError::RuntimeLoad { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains("libonnxruntime.so.1.99.0"), "{msg}");
            assert!(msg.contains("ORT_DYLIB_PATH"), "{msg}");
            println!("CHILD-OK {msg}");
        }
        other => panic!("expected RuntimeLoad, got {other:?}"),
    }
}
