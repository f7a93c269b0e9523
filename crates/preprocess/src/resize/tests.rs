//! The filters against the reference libraries' outputs (tests/fixtures/unit, made by make.py
//! with Pillow 13.0.0, opencv-python-headless 4.10.0.84 and torch 2.5.1 on CPU).

use std::path::PathBuf;

use super::*;

fn unit_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/unit")
}

fn png(name: &str) -> RgbImage {
    let decoded = image::open(unit_dir().join(name)).expect(name).into_rgb8();
    let (w, h) = decoded.dimensions();
    RgbImage::new(w as usize, h as usize, decoded.into_raw()).expect(name)
}

fn f32_file(name: &str) -> Vec<f32> {
    let bytes = std::fs::read(unit_dir().join(name)).expect(name);
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn manifest() -> serde_json::Value {
    let text = std::fs::read_to_string(unit_dir().join("resize.json")).expect("resize.json");
    serde_json::from_str(&text).expect("resize.json parses")
}

/// Counts differing bytes and the largest difference.
fn diff(a: &RgbImage, b: &RgbImage) -> (usize, u8) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let mut count = 0;
    let mut worst = 0;
    for (x, y) in a.data.iter().zip(&b.data) {
        if x != y {
            count += 1;
            worst = worst.max(x.abs_diff(*y));
        }
    }
    (count, worst)
}

fn check_images(key: &str, filter: fn(&RgbImage, usize, usize) -> RgbImage) {
    let mut checked = 0;
    for case in manifest()["images"].as_array().expect("images") {
        let Some(expected) = case[key].as_str() else {
            continue;
        };
        let src = png(case["src"].as_str().expect("src"));
        let (w, h) = (
            case["width"].as_u64().expect("w") as usize,
            case["height"].as_u64().expect("h") as usize,
        );
        let got = filter(&src, w, h);
        let (count, worst) = diff(&got, &png(expected));
        assert_eq!(
            count, 0,
            "{expected}: {count} bytes differ (worst by {worst})"
        );
        checked += 1;
    }
    assert!(checked >= 10, "only {checked} {key} cases");
}

#[test]
fn pil_bilinear_equals_pillow_bytes() {
    check_images("pil", pil_bilinear);
}

#[test]
fn cv2_linear_equals_opencv_bytes() {
    check_images("cv", cv2_linear);
}

#[test]
fn torch_bilinear_matches_pytorch_float32() {
    let manifest = manifest();
    let src_info = &manifest["torch_src"];
    let src = f32_file(src_info["file"].as_str().expect("file"));
    let (sh, sw) = (
        src_info["height"].as_u64().expect("h") as usize,
        src_info["width"].as_u64().expect("w") as usize,
    );
    for case in manifest["torch"].as_array().expect("torch") {
        let (h, w) = (
            case["height"].as_u64().expect("h") as usize,
            case["width"].as_u64().expect("w") as usize,
        );
        let expected = f32_file(case["file"].as_str().expect("file"));
        let got = torch_bilinear(&src, sh, sw, h, w);
        let differing = got
            .iter()
            .zip(&expected)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        let worst = got
            .iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-5, "{h}x{w}: worst difference {worst}");
        // Bit-identical where PyTorch's kernel rounds as ours does (see torch_bilinear_at).
        let width_shrinks_and_height_changes = w < sw && h != sh;
        if width_shrinks_and_height_changes {
            continue;
        }
        assert_eq!(
            differing,
            0,
            "{h}x{w}: {differing} of {} values differ in their bits (worst {worst})",
            got.len()
        );
    }
}

#[test]
fn sam_input_size_is_get_preprocess_shape() {
    assert_eq!(sam_input_size(1080, 1440, 1024), (768, 1024));
    assert_eq!(sam_input_size(300, 451, 1024), (681, 1024));
    assert_eq!(sam_input_size(1024, 1024, 1024), (1024, 1024));
    assert_eq!(sam_input_size(7, 3, 1024), (1024, 439));
}
