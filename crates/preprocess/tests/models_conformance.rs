//! Conformance (a): ONNX Runtime through `SamOnnx` and `ClipImageTower` against PyTorch's
//! outputs on the committed test models (`models/test-sam/reference/`,
//! `models/test-image-encoder/reference/`, written by `models/make_test_vision.py`).
//!
//! Tolerances: the fixtures' README measured onnxruntime 1.32 against PyTorch at 3.7e-6
//! (embeddings, max |value| 4), 6e-8 (iou) and 8.8e-5 (logits, max |value| 117) and suggests
//! 10-100x that; the same are used here (1e-4, 1e-5, 1e-5 x max |logit|). SAM's encoder input
//! is compared bit for bit: it is integer pixels through one float32 subtract and divide.
//! Skips without ONNX Runtime (`REQUIRE_ORT=1` fails instead).

mod models_support;

use lightsplat_preprocess::models::{
    Backend, ClipImageTower, SamInterface, SamOnnx, SamSpec, BUNDLED_TEST_IMAGE_ENCODER,
    CPU_PROVIDER,
};
use lightsplat_preprocess::segmenter::LOW_RES_SIDE;
use lightsplat_preprocess::{PromptSegmenter, RgbImage};
use models_support::{max_abs, max_abs_diff, models_dir, ort_or_skip, read_npy};

fn sam_reference(name: &str) -> (Vec<usize>, Vec<f32>) {
    read_npy(&models_dir("test-sam/reference").join(name))
}

/// `Sam.preprocess` of an HWC uint8 image, written out independently of the crate: CHW,
/// `(x - mean) / std` in float32, zero-padded bottom/right to `side`.
fn sam_preprocess(hwc: &[f32], h: usize, w: usize, side: usize, spec: &SamSpec) -> Vec<f32> {
    let mut out = vec![0f32; 3 * side * side];
    for i in 0..h * w * 3 {
        let (y, x, c) = (i / (w * 3), (i / 3) % w, i % 3);
        out[c * side * side + y * side + x] = (hwc[i] - spec.pixel_mean[c]) / spec.pixel_std[c];
    }
    out
}

/// `low_res[:, :, ::4, ::4]` of `[P, M, 256, 256]` logits.
fn stride4(logits: &[f32]) -> Vec<f32> {
    let plane = LOW_RES_SIDE * LOW_RES_SIDE;
    logits
        .chunks_exact(plane)
        .flat_map(|m| {
            (0..LOW_RES_SIDE).step_by(4).flat_map(move |y| {
                (0..LOW_RES_SIDE)
                    .step_by(4)
                    .map(move |x| m[y * LOW_RES_SIDE + x])
            })
        })
        .collect()
}

#[test]
fn test_sam_matches_pytorch() {
    if !ort_or_skip("test_sam_matches_pytorch") {
        return;
    }
    let spec = SamSpec::from_dir(&models_dir("test-sam")).expect("models/test-sam/sam.json");
    assert_eq!(
        (spec.interface, spec.masks_per_prompt),
        (SamInterface::Lightsplat, 3)
    );
    let mut sam = SamOnnx::open(&spec, Backend::Cpu).expect("test-sam opens");
    assert_eq!(sam.execution_provider(), CPU_PROVIDER);

    // The encoder input: the reference's resized photo through set_image's preprocessing.
    let (shape, resized) = sam_reference("image_resized.npy");
    let (h, w) = (shape[0], shape[1]);
    let expected_input = sam_preprocess(&resized, h, w, spec.input_side, &spec);
    let bytes: Vec<u8> = resized.iter().map(|&v| v as u8).collect();
    let image = RgbImage::new(w, h, bytes).expect("an RGB image");
    let input = sam.encoder_input(&image).expect("preprocessing");
    assert!(
        input == expected_input,
        "Sam.preprocess reproduced bit for bit"
    );
    let photo = lightsplat_onnx::cache_root()
        .join("photos")
        .join("chelsea.png");
    if photo.is_file() {
        // From the photo itself: PIL's bilinear resize to 1024x681 as well.
        let chelsea = lightsplat_preprocess::image::load(&photo, 1 << 30).expect("chelsea.png");
        let from_photo = sam.encoder_input(&chelsea).expect("preprocessing");
        assert!(
            from_photo == expected_input,
            "the photo's resize + preprocess bit for bit"
        );
    } else {
        println!("(chelsea.png is absent: the photo's resize is not checked here)");
    }

    // The encoder.
    sam.set_encoder_input(input).expect("encoder runs");
    let (_, want_embedding) = sam_reference("image_embeddings.npy");
    let (dims, got) = sam.embedding().expect("an embedding");
    assert_eq!(dims, [1, 32, 64, 64]);
    let embedding_diff = max_abs_diff(got, &want_embedding);
    println!(
        "image_embeddings: max |diff| {embedding_diff:e} (max |value| {})",
        max_abs(&want_embedding)
    );
    assert!(embedding_diff <= 1e-4, "{embedding_diff}");
    let ours = got.to_vec();

    // The decoder, on PyTorch's embedding and then on ours.
    let (coord_shape, coords) = sam_reference("point_coords.npy");
    let (_, labels) = sam_reference("point_labels.npy");
    assert_eq!(coord_shape, [3, 2, 2]);
    assert!(
        labels.chunks(2).all(|l| l == [1.0, -1.0]),
        "one point + SAM's padding each"
    );
    assert!(
        coords.chunks(4).all(|c| c[2..] == [0.0, 0.0]),
        "padding at (0, 0)"
    );
    let points: Vec<[f32; 2]> = coords.chunks(4).map(|c| [c[0], c[1]]).collect();
    let (_, want_iou) = sam_reference("iou_predictions.npy");
    let (_, want_logits) = sam_reference("low_res_masks_stride4.npy");
    let logit_tolerance = 1e-5 * max_abs(&want_logits);
    for (what, embedding, iou_tol, logit_tol) in [
        ("PyTorch's embedding", want_embedding, 1e-5, logit_tolerance),
        (
            "ONNX Runtime's embedding",
            ours,
            1e-4,
            10.0 * logit_tolerance,
        ),
    ] {
        sam.set_embedding([1, 32, 64, 64], embedding)
            .expect("an embedding");
        let out = sam.decode(&points).expect("decoder runs");
        assert_eq!((out.prompts, out.per_prompt), (3, 3));
        let iou_diff = max_abs_diff(&out.iou, &want_iou);
        let logit_diff = max_abs_diff(&stride4(&out.logits), &want_logits);
        println!(
            "decoder on {what}: iou max |diff| {iou_diff:e}, low_res_masks max |diff| \
             {logit_diff:e} (max |value| {})",
            max_abs(&want_logits)
        );
        assert!(iou_diff <= iou_tol, "{what}: iou {iou_diff}");
        assert!(logit_diff <= logit_tol, "{what}: logits {logit_diff}");
        // One prompt at a time gives what the batch gave.
        let one = sam.decode(&points[1..2]).expect("decoder runs");
        let plane = 3 * LOW_RES_SIDE * LOW_RES_SIDE;
        assert!(max_abs_diff(&one.logits, &out.logits[plane..2 * plane]) <= 1e-4);
    }
}

#[test]
fn test_image_tower_matches_pytorch_and_the_bundled_copy_is_the_file() {
    if !ort_or_skip("test_image_tower_matches_pytorch") {
        return;
    }
    let file = models_dir("test-image-encoder/model.onnx")
        .canonicalize()
        .expect("models/test-image-encoder/model.onnx");
    let mut tower = ClipImageTower::open(&file, Backend::Cpu).expect("the test tower opens");
    assert_eq!((tower.dim(), tower.side()), (512, 224));
    assert_eq!(tower.execution_provider(), CPU_PROVIDER);
    let identity = tower.identity().clone();
    assert_eq!(identity.name, "lightsplat-test-image-encoder");
    assert_eq!(
        identity.xxh3,
        lightsplat_hash::file_xxh3(&file).expect("hash")
    );
    assert_eq!(identity.dim, 512);

    let refs = models_dir("test-image-encoder/reference");
    let (shape, pixels) = read_npy(&refs.join("pixel_values.npy"));
    assert_eq!(shape, [3, 3, 224, 224]);
    let (_, raw) = read_npy(&refs.join("image_embeds.npy"));
    let want: Vec<f32> = raw
        .chunks(512)
        .flat_map(|row| {
            let norm = row
                .iter()
                .map(|&x| f64::from(x).powi(2))
                .sum::<f64>()
                .sqrt();
            row.iter().map(move |&x| (f64::from(x) / norm) as f32)
        })
        .collect();
    let got = tower.embed(&pixels, 3).expect("the tower runs");
    let diff = max_abs_diff(&got, &want);
    println!("image_embeds (L2-normalised): max |diff| {diff:e}");
    assert!(diff <= 1e-5, "{diff}");
    for row in got.chunks(512) {
        let norm: f32 = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "unit rows: {norm}");
    }

    // 35 crops run as 32 + 3: each row as when run alone.
    let many: Vec<f32> = (0..35)
        .flat_map(|i| pixels.chunks(3 * 224 * 224).nth(i % 3).unwrap().to_vec())
        .collect();
    let rows = tower.embed(&many, 35).expect("a chunked batch");
    for (i, row) in rows.chunks(512).enumerate() {
        assert!(
            max_abs_diff(row, &got[(i % 3) * 512..(i % 3 + 1) * 512]) <= 1e-5,
            "row {i}"
        );
    }
    assert!(
        tower.embed(&pixels[1..], 3).is_err(),
        "a short buffer is refused"
    );

    let mut bundled = ClipImageTower::open(
        std::path::Path::new(BUNDLED_TEST_IMAGE_ENCODER),
        Backend::Cpu,
    )
    .expect("the compiled-in copy opens");
    assert_eq!(
        bundled.identity(),
        &identity,
        "the bundled copy is named and hashed as its file"
    );
    assert_eq!(bundled.embed(&pixels, 3).expect("runs"), got);
}
