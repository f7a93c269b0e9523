//! The fork's `_generate_masks` / `_process_crop` / `_process_batch` / `postprocess_small_regions`
//! loop over a [`PromptSegmenter`].

use std::sync::Arc;

use rayon::prelude::*;

use super::bitmask::BitMask;
use super::grid::{all_layer_point_grids, crop_boxes, CropBox};
use super::nms::batched_nms;
use super::regions::remove_small_regions;
use super::upsample::{CropUpsampler, Thresholds, Upsampled};
use super::{GeneratorParams, GeneratorProgress, Levels, MaskRecord};
use crate::resize::sam_input_size;
use crate::segmenter::{LowResMasks, LOW_RES_SIDE, SAM_INPUT_SIDE};
use crate::{PreprocessError, PromptSegmenter, RgbImage};

/// `is_box_near_crop_edge`'s tolerance.
const EDGE_ATOL: f32 = 20.0;

/// A mask on its way through the filters.
#[derive(Clone)]
struct Candidate {
    /// Shared by the default level and the s/m/l level holding the same output.
    mask: Arc<BitMask>,
    box_xyxy: [i64; 4],
    iou: f32,
    stability: f32,
    point: [f64; 2],
    crop: CropBox,
}

/// Runs the fork's automatic mask generator on `image`.
pub fn generate(
    image: &RgbImage,
    sam: &mut dyn PromptSegmenter,
    params: &GeneratorParams,
    on_progress: &mut dyn FnMut(GeneratorProgress),
) -> Result<Levels, PreprocessError> {
    if image.width == 0 || image.height == 0 {
        return Err(PreprocessError::Invalid(
            "an image with no pixels has no masks".into(),
        ));
    }
    if params.points_per_batch == 0 || params.points_per_side == 0 {
        return Err(PreprocessError::Invalid(
            "points_per_side and points_per_batch must be positive".into(),
        ));
    }
    let grids = all_layer_point_grids(
        params.points_per_side,
        params.crop_n_layers,
        params.crop_n_points_downscale_factor.max(1),
    );
    let crops = crop_boxes(
        image.height,
        image.width,
        params.crop_n_layers,
        params.crop_overlap_ratio,
    );
    let mut levels: [Vec<Candidate>; 4] = Default::default();
    for (crop_index, crop) in crops.iter().enumerate() {
        let from_crop = process_crop(
            image,
            sam,
            params,
            crop,
            &grids[crop.layer],
            &mut |batch, batches| {
                on_progress(GeneratorProgress {
                    crop: crop_index,
                    crops: crops.len(),
                    batch,
                    batches,
                })
            },
        )?;
        for (level, found) in levels.iter_mut().zip(from_crop) {
            level.extend(found);
        }
    }
    let mut out = Levels::default();
    for (level, candidates) in levels.into_iter().enumerate() {
        let mut kept = candidates;
        if crops.len() > 1 {
            // Prefer masks from smaller crops: scores = 1 / box_area(crop_boxes), float32.
            let boxes: Vec<[f32; 4]> = kept.iter().map(|c| box_f32(c.box_xyxy)).collect();
            let scores: Vec<f32> = kept
                .iter()
                .map(|c| 1.0 / (c.crop.width() * c.crop.height()) as f32)
                .collect();
            let keep = batched_nms(&boxes, &scores, params.crop_nms_thresh);
            kept = keep.into_iter().map(|i| kept[i].clone()).collect();
        }
        if params.min_mask_region_area > 0 {
            kept = postprocess_small_regions(
                kept,
                params.min_mask_region_area,
                params.box_nms_thresh.max(params.crop_nms_thresh),
            );
        }
        out.levels[level] = kept.into_iter().map(record).collect();
    }
    Ok(out)
}

fn box_f32(b: [i64; 4]) -> [f32; 4] {
    [b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32]
}

fn record(c: Candidate) -> MaskRecord {
    let b = c.box_xyxy;
    MaskRecord {
        area: c.mask.area(),
        mask: Arc::try_unwrap(c.mask).unwrap_or_else(|shared| (*shared).clone()),
        bbox: [
            b[0] as f32,
            b[1] as f32,
            (b[2] - b[0]) as f32,
            (b[3] - b[1]) as f32,
        ],
        predicted_iou: c.iou,
        stability_score: c.stability,
        point: [c.point[0] as f32, c.point[1] as f32],
        crop_box: [
            c.crop.x0 as u32,
            c.crop.y0 as u32,
            c.crop.width() as u32,
            c.crop.height() as u32,
        ],
    }
}

/// `_process_crop`: the crop's candidates per level after the in-crop box NMS, in the image
/// frame.
fn process_crop(
    image: &RgbImage,
    sam: &mut dyn PromptSegmenter,
    params: &GeneratorParams,
    crop: &CropBox,
    grid: &[[f64; 2]],
    on_batch: &mut dyn FnMut(usize, usize),
) -> Result<[Vec<Candidate>; 4], PreprocessError> {
    let cropped = image.crop(crop.x0, crop.y0, crop.x1, crop.y1);
    let (w, h) = (cropped.width, cropped.height);
    sam.set_image(&cropped)?;
    let (new_h, new_w) = sam_input_size(h, w, SAM_INPUT_SIDE);
    let upsampler = CropUpsampler::new(w, h);
    let thresholds = Thresholds::new(params.mask_threshold, params.stability_score_offset);
    let points: Vec<[f64; 2]> = grid
        .iter()
        .map(|p| [p[0] * w as f64, p[1] * h as f64])
        .collect();
    let batches = points.len().div_ceil(params.points_per_batch);
    let mut levels: [Vec<Candidate>; 4] = Default::default();
    let post = BatchPost {
        upsampler: &upsampler,
        thresholds,
        params,
        crop,
        image,
    };
    // A batch's post-processing (upsampling, filters) runs beside the decoding of the next
    // batch: the decoder and the CPU work overlap, in batch order.
    std::thread::scope(|scope| -> Result<(), PreprocessError> {
        let mut pending: Option<std::thread::ScopedJoinHandle<'_, [Vec<Candidate>; 4]>> = None;
        let merge = |found: [Vec<Candidate>; 4], levels: &mut [Vec<Candidate>; 4]| {
            for (level, found) in levels.iter_mut().zip(found) {
                level.extend(found);
            }
        };
        for (batch_index, batch) in points.chunks(params.points_per_batch).enumerate() {
            // ResizeLongestSide.apply_coords, in double precision like numpy.
            let transformed: Vec<[f32; 2]> = batch
                .iter()
                .map(|p| {
                    [
                        (p[0] * (new_w as f64 / w as f64)) as f32,
                        (p[1] * (new_h as f64 / h as f64)) as f32,
                    ]
                })
                .collect();
            let decoded = sam.decode(&transformed)?;
            check_decoded(&decoded, batch.len())?;
            if let Some(done) = pending.take() {
                merge(join_post(done)?, &mut levels);
            }
            let post = &post;
            pending = Some(scope.spawn(move || post.run(decoded, batch)));
            on_batch(batch_index + 1, batches);
        }
        if let Some(done) = pending.take() {
            merge(join_post(done)?, &mut levels);
        }
        Ok(())
    })?;
    // Remove duplicates within this crop (boxes in the crop frame, scored by predicted IoU).
    for level in levels.iter_mut() {
        let boxes: Vec<[f32; 4]> = level
            .iter()
            .map(|c| {
                let (x, y) = (crop.x0 as i64, crop.y0 as i64);
                box_f32([
                    c.box_xyxy[0] - x,
                    c.box_xyxy[1] - y,
                    c.box_xyxy[2] - x,
                    c.box_xyxy[3] - y,
                ])
            })
            .collect();
        let scores: Vec<f32> = level.iter().map(|c| c.iou).collect();
        let keep = batched_nms(&boxes, &scores, params.box_nms_thresh);
        *level = keep.into_iter().map(|i| level[i].clone()).collect();
    }
    Ok(levels)
}

/// What a batch's post-processing reads (shared with its thread).
struct BatchPost<'a> {
    upsampler: &'a CropUpsampler,
    thresholds: Thresholds,
    params: &'a GeneratorParams,
    crop: &'a CropBox,
    image: &'a RgbImage,
}

impl BatchPost<'_> {
    /// `_process_batch` after the decoder: each mask that passes the predicted-IoU filter is
    /// upsampled, scored and filtered; the survivors go to their levels.
    fn run(&self, decoded: LowResMasks, batch: &[[f64; 2]]) -> [Vec<Candidate>; 4] {
        let (params, crop, image) = (self.params, self.crop, self.image);
        let per = decoded.per_prompt;
        let cell = LOW_RES_SIDE * LOW_RES_SIDE;
        // A single-mask decoder's one mask stands for all three sizes: output k reads source
        // mask 0, so default holds it three times and s, m, l once each.
        let source = |k: usize| if per == 1 { 0 } else { k };
        let iou_thresh = params.pred_iou_thresh as f32;
        let wanted: Vec<(usize, usize)> = (0..batch.len())
            .flat_map(|p| (0..per).map(move |s| (p, s)))
            .filter(|&(p, s)| {
                params.pred_iou_thresh <= 0.0 || decoded.iou[p * per + s] > iou_thresh
            })
            .collect();
        let computed: Vec<((usize, usize), Upsampled)> = wanted
            .par_iter()
            .map(|&(p, s)| {
                let logits = &decoded.logits[(p * per + s) * cell..(p * per + s + 1) * cell];
                (
                    (p, s),
                    self.upsampler.upsample(
                        logits,
                        self.thresholds,
                        crop.x0,
                        crop.y0,
                        image.width,
                        image.height,
                    ),
                )
            })
            .collect();
        let mut candidates: Vec<Option<Candidate>> = vec![None; batch.len() * per];
        for ((p, s), up) in computed {
            if let Some(c) =
                filter_mask(up, decoded.iou[p * per + s], params, crop, image, batch[p])
            {
                candidates[p * per + s] = Some(c);
            }
        }
        let mut levels: [Vec<Candidate>; 4] = Default::default();
        for p in 0..batch.len() {
            for k in 0..3 {
                if let Some(c) = &candidates[p * per + source(k)] {
                    levels[0].push(c.clone());
                    levels[k + 1].push(c.clone());
                }
            }
        }
        levels
    }
}

fn join_post(
    handle: std::thread::ScopedJoinHandle<'_, [Vec<Candidate>; 4]>,
) -> Result<[Vec<Candidate>; 4], PreprocessError> {
    handle
        .join()
        .map_err(|_| PreprocessError::Invalid("a mask post-processing thread panicked".into()))
}

/// The decoder's answer must be 1 or 3 masks of 256x256 (and an IoU each) per point asked.
fn check_decoded(decoded: &LowResMasks, points: usize) -> Result<(), PreprocessError> {
    let per = decoded.per_prompt;
    let cell = LOW_RES_SIDE * LOW_RES_SIDE;
    if decoded.prompts != points
        || !(per == 1 || per == 3)
        || decoded.logits.len() != points * per * cell
        || decoded.iou.len() != points * per
    {
        return Err(PreprocessError::Invalid(format!(
            "the decoder answered {} prompts x {} masks ({} logits, {} IoUs) for {points} points; it must give 1 or 3 masks of 256x256 per point",
            decoded.prompts,
            per,
            decoded.logits.len(),
            decoded.iou.len(),
        )));
    }
    Ok(())
}

/// `_process_batch_data` for one mask that passed the predicted-IoU filter: stability score,
/// box, the crop-edge filter; the point moved into the image frame.
fn filter_mask(
    up: Upsampled,
    iou: f32,
    params: &GeneratorParams,
    crop: &CropBox,
    image: &RgbImage,
    point: [f64; 2],
) -> Option<Candidate> {
    // intersections / unions on int32 counts, divided as float32 (0/0 is NaN and fails).
    let stability = up.above_high as f32 / up.above_low as f32;
    if params.stability_score_thresh > 0.0 && !(stability >= params.stability_score_thresh as f32) {
        return None;
    }
    let box_xyxy = up.mask.box_xyxy();
    // batched_mask_to_box gives [0, 0, 0, 0] in the crop frame for an empty mask.
    let box_full = if up.mask.area() == 0 {
        [
            crop.x0 as i64,
            crop.y0 as i64,
            crop.x0 as i64,
            crop.y0 as i64,
        ]
    } else {
        box_xyxy
    };
    let crop_xyxy = [crop.x0, crop.y0, crop.x1, crop.y1].map(|v| v as f32);
    let image_xyxy = [0.0, 0.0, image.width as f32, image.height as f32];
    let near_edge = (0..4).any(|i| {
        let b = box_full[i] as f32;
        (b - crop_xyxy[i]).abs() <= EDGE_ATOL && (b - image_xyxy[i]).abs() > EDGE_ATOL
    });
    if near_edge {
        return None;
    }
    Some(Candidate {
        mask: Arc::new(up.mask),
        box_xyxy: box_full,
        iou,
        stability,
        point: [point[0] + crop.x0 as f64, point[1] + crop.y0 as f64],
        crop: *crop,
    })
}

/// The fork's `postprocess_small_regions`: holes then islands per mask, score 1 for unchanged
/// masks and 0 for changed ones, NMS on the new boxes, new boxes kept only for changed masks.
fn postprocess_small_regions(
    candidates: Vec<Candidate>,
    min_area: u64,
    nms_thresh: f64,
) -> Vec<Candidate> {
    if candidates.is_empty() {
        return candidates;
    }
    let cleaned: Vec<_> = candidates
        .par_iter()
        .map(|c| remove_small_regions(&c.mask, min_area))
        .collect();
    let boxes: Vec<[f32; 4]> = cleaned.iter().map(|c| box_f32(c.mask.box_xyxy())).collect();
    let scores: Vec<f32> = cleaned
        .iter()
        .map(|c| if c.changed { 0.0 } else { 1.0 })
        .collect();
    let keep = batched_nms(&boxes, &scores, nms_thresh);
    let mut cleaned: Vec<Option<_>> = cleaned.into_iter().map(Some).collect();
    keep.into_iter()
        .filter_map(|i| {
            let mut c = candidates[i].clone();
            let new = cleaned[i].take()?;
            if new.changed {
                c.box_xyxy = new.mask.box_xyxy();
                c.mask = Arc::new(new.mask);
            }
            Some(c)
        })
        .collect()
}
