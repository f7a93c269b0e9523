//! SAM's automatic mask generator as LangSplat's fork of segment-anything runs it
//! (`SamAutomaticMaskGenerator.generate`), returning its four levels: `default` (every
//! multimask output, flattened prompt-major) and `s`, `m`, `l` (multimask outputs 0, 1, 2), each
//! filtered, de-duplicated and cleaned on its own.
//!
//! The parts: `grid` (point grids, crop boxes), `upsample` (`postprocess_masks` and the
//! thresholds, per mask), `bitmask` (the compact mask), `nms` and `sort` (torchvision's NMS and
//! PyTorch's sort orders), `regions` (`remove_small_regions`), `generator` (the loop).

mod bitmask;
mod generator;
mod grid;
mod nms;
mod regions;
mod sort;
mod upsample;

pub use bitmask::BitMask;
pub use generator::generate;
pub use grid::{all_layer_point_grids, crop_boxes, point_grid, CropBox};
pub use nms::batched_nms;
pub use regions::remove_small_regions;
pub use sort::{introsort_descending, stable_descending};

/// The generator's settings; `Default` is LangSplat's `preprocess.py` (SAM's defaults where it
/// sets nothing).
#[derive(Debug, Clone, PartialEq)]
pub struct GeneratorParams {
    pub points_per_side: usize,
    pub points_per_batch: usize,
    pub pred_iou_thresh: f64,
    pub stability_score_thresh: f64,
    pub stability_score_offset: f64,
    pub box_nms_thresh: f64,
    pub crop_n_layers: usize,
    pub crop_nms_thresh: f64,
    pub crop_overlap_ratio: f64,
    pub crop_n_points_downscale_factor: usize,
    pub min_mask_region_area: u64,
    /// `Sam.mask_threshold`.
    pub mask_threshold: f64,
}

impl Default for GeneratorParams {
    fn default() -> Self {
        Self {
            points_per_side: 32,
            points_per_batch: 64,
            pred_iou_thresh: 0.7,
            stability_score_thresh: 0.85,
            stability_score_offset: 1.0,
            box_nms_thresh: 0.7,
            crop_n_layers: 1,
            crop_nms_thresh: 0.7,
            crop_overlap_ratio: 512.0 / 1500.0,
            crop_n_points_downscale_factor: 1,
            min_mask_region_area: 100,
            mask_threshold: 0.0,
        }
    }
}

/// One mask of a level, as the fork's `generate_curr_anns` records it.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskRecord {
    pub mask: BitMask,
    /// `box_xyxy_to_xywh` of the inclusive extent: `[x_min, y_min, x_max - x_min, y_max - y_min]`.
    pub bbox: [f32; 4],
    pub area: u64,
    pub predicted_iou: f32,
    pub stability_score: f32,
    /// The prompt point in image pixels.
    pub point: [f32; 2],
    /// The crop the mask came from, xywh.
    pub crop_box: [u32; 4],
}

impl MaskRecord {
    /// Whether pixel (x, y) is in the mask.
    pub fn contains(&self, x: usize, y: usize) -> bool {
        self.mask.contains(x, y)
    }

    /// The mask's pixels as (x, y), row by row.
    pub fn iter_pixels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.mask.iter_set()
    }

    /// SAM's uncompressed RLE counts of the mask (column-major, the first run zeros).
    pub fn rle_counts(&self) -> Vec<u64> {
        self.mask.to_rle_counts()
    }
}

/// The fork's four outputs: `levels[0]` default, then s, m, l.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Levels {
    pub levels: [Vec<MaskRecord>; 4],
}

/// Where the generator is: crop `crop` of `crops` (0-based), batch `batch` of `batches` done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GeneratorProgress {
    pub crop: usize,
    pub crops: usize,
    pub batch: usize,
    pub batches: usize,
}

#[cfg(test)]
mod tests;
