//! The CLIP inputs against LangSplat's get_seg_img + pad_img + cv2.resize + process
//! (tests/fixtures/unit/levels.json and clip_*.png, made by make.py).

use std::path::PathBuf;

use super::*;
use crate::masks::BitMask;

fn png(name: &str) -> RgbImage {
    let decoded = image::open(
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/unit")
            .join(name),
    )
    .expect(name)
    .into_rgb8();
    let (w, h) = decoded.dimensions();
    RgbImage::new(w as usize, h as usize, decoded.into_raw()).expect(name)
}

#[test]
fn clip_inputs_are_langsplats() {
    let fixture = crate::levels::tests::fixture();
    let image = png(fixture["clip_src"].as_str().expect("src"));
    for (i, case) in fixture["clip"].as_array().expect("clip").iter().enumerate() {
        let counts: Vec<u64> = case["mask"]
            .as_array()
            .expect("mask")
            .iter()
            .map(|c| c.as_u64().expect("c"))
            .collect();
        let mask = BitMask::from_rle_counts(image.width, image.height, &counts).expect("mask");
        let record = crate::levels::tests::record(mask, 0.9, 0.9);
        let bbox: Vec<f32> = case["bbox"]
            .as_array()
            .expect("bbox")
            .iter()
            .map(|v| v.as_f64().expect("b") as f32)
            .collect();
        assert_eq!(record.bbox.to_vec(), bbox, "case {i}: the generator's bbox");
        let padded = padded_segment(&image, &record);
        let resized = cv2_linear(&padded, 224, 224);
        assert_eq!(
            resized,
            png(case["resized"].as_str().expect("resized")),
            "case {i}: the 224 crop's bytes"
        );
        let input = clip_input(&image, &record, 224);
        for s in case["samples"].as_array().expect("samples") {
            let v: Vec<f64> = s
                .as_array()
                .expect("s")
                .iter()
                .map(|x| x.as_f64().expect("x"))
                .collect();
            let (c, y, x) = (v[0] as usize, v[1] as usize, v[2] as usize);
            let got = input[c * 224 * 224 + y * 224 + x];
            assert_eq!(got, v[3] as f32, "case {i} at ({c}, {y}, {x})");
        }
    }
}

#[test]
fn a_box_without_area_gives_the_black_crop() {
    let image = RgbImage::new(3, 3, vec![200; 27]).expect("image");
    let mut pixels = vec![false; 9];
    pixels[4] = true;
    let record = crate::levels::tests::record(BitMask::from_bools(3, 3, &pixels), 0.9, 0.9);
    assert_eq!(record.bbox, [1.0, 1.0, 0.0, 0.0]);
    let input = clip_input(&image, &record, 224);
    assert_eq!(input.len(), 3 * 224 * 224);
    for c in 0..3 {
        assert_eq!(input[c * 224 * 224], -CLIP_MEAN[c] / CLIP_STD[c]);
    }
}
