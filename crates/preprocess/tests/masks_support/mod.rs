//! Shared by the masks_* tests: the synthetic decoder of tests/fixtures/README.md and the
//! fixtures' readers.

#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};

use lightsplat_preprocess::masks::{BitMask, Levels, MaskRecord};
use lightsplat_preprocess::{LowResMasks, PreprocessError, PromptSegmenter, RgbImage};

/// The synthetic decoder, exactly as tests/fixtures/README.md defines it.
pub struct SyntheticDecoder {
    pub single: bool,
    crop: Option<RgbImage>,
}

impl SyntheticDecoder {
    pub fn new(single: bool) -> Self {
        Self { single, crop: None }
    }
}

impl PromptSegmenter for SyntheticDecoder {
    fn set_image(&mut self, image: &RgbImage) -> Result<(), PreprocessError> {
        self.crop = Some(image.clone());
        Ok(())
    }

    fn decode(&mut self, points: &[[f32; 2]]) -> Result<LowResMasks, PreprocessError> {
        let crop = self
            .crop
            .as_ref()
            .ok_or_else(|| PreprocessError::Invalid("decode before set_image".into()))?;
        let (w, h) = (crop.width, crop.height);
        let scale = 1024.0 / w.max(h) as f64;
        let newh = (h as f64 * scale + 0.5) as usize;
        let neww = (w as f64 * scale + 0.5) as usize;
        // Each cell's colour, None outside the resized image.
        let cells: Vec<Option<[u8; 3]>> = (0..256 * 256)
            .map(|n| {
                let (i, j) = (n / 256, n % 256);
                let (u, v) = (4 * j + 2, 4 * i + 2);
                (u < neww && v < newh).then(|| {
                    let y = ((v as f64 / scale) as usize).min(h - 1);
                    let x = ((u as f64 / scale) as usize).min(w - 1);
                    crop.pixel(x, y)
                })
            })
            .collect();
        let kinds: &[usize] = if self.single { &[1] } else { &[0, 1, 2] };
        let mut logits = Vec::with_capacity(points.len() * kinds.len() * 65536);
        let mut iou = Vec::new();
        for p in points {
            let sx = ((f64::from(p[0]) / scale) as usize).min(w - 1);
            let sy = ((f64::from(p[1]) / scale) as usize).min(h - 1);
            let c = crop.pixel(sx, sy);
            for &k in kinds {
                for cell in &cells {
                    let on = c != [0, 0, 0]
                        && match (k, cell) {
                            (0, Some(cc)) => *cc == c,
                            (1, Some(cc)) => cc[0] == c[0],
                            (2, Some(cc)) => *cc != [0, 0, 0],
                            _ => false,
                        };
                    logits.push(if on { 4.25f32 } else { -3.75 });
                }
                iou.push((166 + u32::from(c[1]) / 4 + 13 * k as u32) as f32 / 256.0);
            }
        }
        Ok(LowResMasks {
            prompts: points.len(),
            per_prompt: kinds.len(),
            logits,
            iou,
        })
    }

    fn masks_per_prompt(&self) -> usize {
        if self.single {
            1
        } else {
            3
        }
    }
}

pub fn load_png(path: &Path) -> RgbImage {
    lightsplat_preprocess::image::load(path, u64::MAX)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn read_gz(path: &Path) -> Vec<u8> {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(file)
        .read_to_end(&mut out)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    out
}

/// A fixture mask: its pixels and the record's numbers.
pub struct FixtureMask {
    pub mask: BitMask,
    pub bbox: [f64; 4],
    pub area: u64,
    pub predicted_iou: f64,
    pub stability_score: f64,
    pub point: [f64; 2],
    pub crop_box: [f64; 4],
}

pub fn read_levels(path: &Path) -> (usize, usize, Vec<Vec<FixtureMask>>) {
    let json: serde_json::Value = serde_json::from_slice(&read_gz(path)).expect("fixture JSON");
    let (h, w) = (
        json["height"].as_u64().expect("height") as usize,
        json["width"].as_u64().expect("width") as usize,
    );
    let nums = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().unwrap_or(f64::NAN))
            .collect()
    };
    let levels = json["levels"]
        .as_array()
        .expect("levels")
        .iter()
        .map(|level| {
            level
                .as_array()
                .expect("level")
                .iter()
                .map(|m| {
                    let counts: Vec<u64> = m["counts"]
                        .as_array()
                        .expect("counts")
                        .iter()
                        .map(|c| c.as_u64().expect("count"))
                        .collect();
                    let (b, p, c) = (nums(&m["bbox"]), nums(&m["point"]), nums(&m["crop_box"]));
                    FixtureMask {
                        mask: BitMask::from_rle_counts(w, h, &counts)
                            .expect("counts cover the image"),
                        bbox: [b[0], b[1], b[2], b[3]],
                        area: m["area"].as_u64().expect("area"),
                        predicted_iou: m["predicted_iou"].as_f64().unwrap_or(f64::NAN),
                        stability_score: m["stability_score"].as_f64().unwrap_or(f64::NAN),
                        point: [p[0], p[1]],
                        crop_box: [c[0], c[1], c[2], c[3]],
                    }
                })
                .collect()
        })
        .collect();
    (h, w, levels)
}

/// `.npy` float32 (or float16-free) little-endian C-order data after its header.
pub fn npy_f32(bytes: &[u8]) -> Vec<f32> {
    assert_eq!(&bytes[..6], b"\x93NUMPY", "an .npy file");
    let (header_len, start) = if bytes[6] == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        )
    };
    let header = std::str::from_utf8(&bytes[start..start + header_len]).expect("header");
    assert!(
        header.contains("'<f4'") && header.contains("'fortran_order': False"),
        "{header}"
    );
    bytes[start + header_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn iou(a: &BitMask, b: &BitMask) -> f64 {
    let inter = a.intersection(b);
    let union = a.area() + b.area() - inter;
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Per level: (masks, bit-identical, worst IoU), asserting equal counts, IoU >= 0.99 mask for
/// mask in order, and the records' numbers.
pub fn compare_levels(
    name: &str,
    got: &Levels,
    expected: &[Vec<FixtureMask>],
) -> Vec<(usize, usize, f64)> {
    assert_eq!(expected.len(), 4, "{name}: four levels");
    let mut summary = Vec::new();
    for (level, (ours, theirs)) in got.levels.iter().zip(expected).enumerate() {
        assert_eq!(ours.len(), theirs.len(), "{name} level {level}: mask count");
        let mut identical = 0;
        let mut worst = 1.0f64;
        for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
            let overlap = iou(&a.mask, &b.mask);
            worst = worst.min(overlap);
            identical += usize::from(a.mask == b.mask);
            assert!(
                overlap >= 0.99,
                "{name} level {level} mask {i}: IoU {overlap}"
            );
            check_record(name, level, i, a, b);
        }
        summary.push((ours.len(), identical, worst));
    }
    summary
}

fn check_record(name: &str, level: usize, i: usize, a: &MaskRecord, b: &FixtureMask) {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-5 || (x.is_nan() && y.is_nan());
    let at = format!("{name} level {level} mask {i}");
    assert!(
        close(f64::from(a.predicted_iou), b.predicted_iou),
        "{at}: predicted_iou {} vs {}",
        a.predicted_iou,
        b.predicted_iou
    );
    assert!(
        close(f64::from(a.stability_score), b.stability_score),
        "{at}: stability {} vs {}",
        a.stability_score,
        b.stability_score
    );
    for k in 0..2 {
        assert!(
            (f64::from(a.point[k]) - b.point[k]).abs() <= 1e-3,
            "{at}: point {:?} vs {:?}",
            a.point,
            b.point
        );
    }
    for k in 0..4 {
        assert_eq!(
            f64::from(a.crop_box[k]),
            b.crop_box[k],
            "{at}: crop_box {:?} vs {:?}",
            a.crop_box,
            b.crop_box
        );
        assert!(
            (f64::from(a.bbox[k]) - b.bbox[k]).abs() <= 1.0,
            "{at}: bbox {:?} vs {:?}",
            a.bbox,
            b.bbox
        );
    }
    let area_diff = a.area.abs_diff(b.area) as f64;
    assert!(
        area_diff <= 0.01 * b.area.max(1) as f64,
        "{at}: area {} vs {}",
        a.area,
        b.area
    );
}

pub fn fixtures_dir() -> PathBuf {
    std::env::var_os("LIGHTSPLAT_MASK_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures"))
}
