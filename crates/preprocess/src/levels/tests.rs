//! `mask_nms` and the seg maps against LangSplat's own functions (tests/fixtures/unit/levels.json,
//! made by make.py from preprocess.py with its top-3 fallback indexed as `keep_x[index]`).

use std::path::PathBuf;

use super::*;
use crate::masks::{BitMask, MaskRecord};

pub(crate) fn fixture() -> serde_json::Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/unit/levels.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("levels.json"))
        .expect("levels.json parses")
}

pub(crate) fn record(mask: BitMask, iou: f32, stability: f32) -> MaskRecord {
    let b = mask.box_xyxy();
    MaskRecord {
        area: mask.area(),
        mask,
        bbox: [
            b[0] as f32,
            b[1] as f32,
            (b[2] - b[0]) as f32,
            (b[3] - b[1]) as f32,
        ],
        predicted_iou: iou,
        stability_score: stability,
        point: [0.0; 2],
        crop_box: [0; 4],
    }
}

#[test]
fn mask_nms_keeps_what_langsplat_keeps() {
    for (i, case) in fixture()["mask_nms"]
        .as_array()
        .expect("cases")
        .iter()
        .enumerate()
    {
        let (h, w) = (
            case["h"].as_u64().expect("h") as usize,
            case["w"].as_u64().expect("w") as usize,
        );
        let ious: Vec<f64> = case["iou"]
            .as_array()
            .expect("iou")
            .iter()
            .map(|v| v.as_f64().expect("f"))
            .collect();
        let stabs: Vec<f64> = case["stability"]
            .as_array()
            .expect("st")
            .iter()
            .map(|v| v.as_f64().expect("f"))
            .collect();
        let masks: Vec<MaskRecord> = case["masks"]
            .as_array()
            .expect("masks")
            .iter()
            .enumerate()
            .map(|(k, counts)| {
                let counts: Vec<u64> = counts
                    .as_array()
                    .expect("counts")
                    .iter()
                    .map(|c| c.as_u64().expect("c"))
                    .collect();
                record(
                    BitMask::from_rle_counts(w, h, &counts).expect("mask"),
                    ious[k] as f32,
                    stabs[k] as f32,
                )
            })
            .collect();
        let keep = mask_nms(&masks, &MaskNmsParams::default());
        let kept: Vec<usize> = keep
            .iter()
            .enumerate()
            .filter(|(_, k)| **k)
            .map(|(j, _)| j)
            .collect();
        let expected: Vec<usize> = case["keep"]
            .as_array()
            .expect("keep")
            .iter()
            .map(|v| v.as_u64().expect("k") as usize)
            .collect();
        assert_eq!(kept, expected, "case {i}");
        assert!(kept.len() < masks.len(), "case {i} suppresses something");
    }
}

#[test]
fn seg_maps_offset_ids_and_let_later_masks_win() {
    let (w, h) = (4, 2);
    let m = |px: &[usize]| {
        let mut b = vec![false; w * h];
        for &p in px {
            b[p] = true;
        }
        record(BitMask::from_bools(w, h, &b), 0.9, 0.9)
    };
    let levels = Levels {
        levels: [
            vec![m(&[0, 1]), m(&[1, 2])],
            vec![],
            vec![m(&[7])],
            vec![m(&[3]), m(&[3, 4])],
        ],
    };
    let maps = seg_maps(&levels, h, w);
    assert_eq!(&maps[0..8], &[0, 1, 1, -1, -1, -1, -1, -1]);
    assert_eq!(&maps[8..16], &[-1; 8], "an empty level is all background");
    assert_eq!(&maps[16..24], &[-1, -1, -1, -1, -1, -1, -1, 2]);
    assert_eq!(&maps[24..32], &[-1, -1, -1, 4, 4, -1, -1, -1]);
}
