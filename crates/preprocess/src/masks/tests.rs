//! The generator's pieces against the reference code's outputs (tests/fixtures/unit/masks.json,
//! made by make.py with the fork, torch 2.5.1 and torchvision 0.20.1 on CPU, OpenCV 4.10).

use std::path::PathBuf;

use super::*;

fn fixture() -> serde_json::Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/unit/masks.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("masks.json"))
        .expect("masks.json parses")
}

fn usizes(v: &serde_json::Value) -> Vec<usize> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("uint") as usize)
        .collect()
}

fn u64s(v: &serde_json::Value) -> Vec<u64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("uint"))
        .collect()
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

#[test]
fn point_grid_is_build_point_grid() {
    let expected = fixture()["grid8"].clone();
    let got = point_grid(8);
    let expected: Vec<[f64; 2]> = expected
        .as_array()
        .expect("grid")
        .iter()
        .map(|p| {
            let v = f64s(p);
            [v[0], v[1]]
        })
        .collect();
    assert_eq!(got, expected, "bit-identical to numpy's linspace grid");
}

#[test]
fn crop_boxes_are_generate_crop_boxes() {
    for case in fixture()["crop_boxes"].as_array().expect("cases") {
        let (h, w) = (
            case["h"].as_u64().expect("h") as usize,
            case["w"].as_u64().expect("w") as usize,
        );
        let got: Vec<Vec<usize>> = crop_boxes(h, w, 1, 512.0 / 1500.0)
            .iter()
            .map(|b| vec![b.x0, b.y0, b.x1, b.y1])
            .collect();
        let expected: Vec<Vec<usize>> = case["boxes"]
            .as_array()
            .expect("boxes")
            .iter()
            .map(usizes)
            .collect();
        assert_eq!(got, expected, "{w}x{h}");
    }
}

#[test]
fn sort_orders_are_torch_sort_ties_included() {
    for case in fixture()["sorts"].as_array().expect("sorts") {
        let values = f64s(&case["values"]);
        assert_eq!(
            introsort_descending(&values),
            usizes(&case["unstable"]),
            "unstable, n = {}",
            values.len()
        );
        assert_eq!(
            stable_descending(&values),
            usizes(&case["stable"]),
            "stable, n = {}",
            values.len()
        );
    }
}

#[test]
fn nms_is_torchvision_batched_nms() {
    for case in fixture()["nms"].as_array().expect("nms") {
        let boxes: Vec<[f32; 4]> = case["boxes"]
            .as_array()
            .expect("boxes")
            .iter()
            .map(|b| {
                let v = f64s(b);
                [v[0] as f32, v[1] as f32, v[2] as f32, v[3] as f32]
            })
            .collect();
        let scores: Vec<f32> = f64s(&case["scores"])
            .into_iter()
            .map(|s| s as f32)
            .collect();
        assert_eq!(
            batched_nms(&boxes, &scores, 0.7),
            usizes(&case["keep"]),
            "{} boxes",
            boxes.len()
        );
    }
}

#[test]
fn small_regions_are_remove_small_regions() {
    for (i, case) in fixture()["regions"]
        .as_array()
        .expect("regions")
        .iter()
        .enumerate()
    {
        let (h, w) = (
            case["h"].as_u64().expect("h") as usize,
            case["w"].as_u64().expect("w") as usize,
        );
        let mask = BitMask::from_rle_counts(w, h, &u64s(&case["mask"])).expect("mask");
        let expected = BitMask::from_rle_counts(w, h, &u64s(&case["out"])).expect("out");
        let got = remove_small_regions(&mask, 100);
        assert_eq!(
            got.changed,
            case["changed"].as_bool().expect("changed"),
            "case {i}: changed"
        );
        assert_eq!(got.mask, expected, "case {i}: pixels");
    }
}

#[test]
fn bitmask_round_trips_sam_rle_and_answers_pixels() {
    let (w, h) = (70, 5);
    let pixels: Vec<bool> = (0..w * h)
        .map(|i| (i * 7 + i / 13) % 5 == 0 || (i % w) > 64)
        .collect();
    let mask = BitMask::from_bools(w, h, &pixels);
    let counts = mask.to_rle_counts();
    assert_eq!(counts.iter().sum::<u64>(), (w * h) as u64);
    assert_eq!(BitMask::from_rle_counts(w, h, &counts), Some(mask.clone()));
    assert_eq!(mask.to_bools(), pixels);
    assert_eq!(mask.area(), pixels.iter().filter(|&&p| p).count() as u64);
    assert_eq!(mask.iter_set().count() as u64, mask.area());
    assert!(mask.contains(69, 4) && !mask.contains(70, 4) && !mask.contains(0, 99));
    assert_eq!(
        BitMask::from_rle_counts(w, h, &[1, 2]),
        None,
        "counts must cover the image"
    );
    let empty = BitMask::empty(w, h);
    assert_eq!(empty.to_rle_counts(), vec![(w * h) as u64]);
    assert_eq!(empty.box_xyxy(), [0; 4]);
    assert_eq!(mask.intersection(&empty), 0);
    assert_eq!(mask.intersection(&mask), mask.area());
}
