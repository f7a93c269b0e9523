//! LangSplat's post-processing of the generator's levels (`masks_update`: `mask_nms` per level
//! with iou_thr 0.8, score_thr 0.7, inner_thr 0.5) and its segmentation maps (`mask2segmap` plus
//! the per-level id offsets of `create`).

use rayon::prelude::*;

use crate::masks::{introsort_descending, Levels, MaskRecord};

/// `masks_update(.., iou_thr=0.8, score_thr=0.7, inner_thr=0.5)` as LangSplat calls it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskNmsParams {
    pub iou_thr: f64,
    pub score_thr: f64,
    pub inner_thr: f64,
}

impl Default for MaskNmsParams {
    fn default() -> Self {
        Self {
            iou_thr: 0.8,
            score_thr: 0.7,
            inner_thr: 0.5,
        }
    }
}

/// `masks_update`: each level filtered by [`mask_nms`], keeping the masks' order.
pub fn masks_update(levels: &Levels, params: &MaskNmsParams) -> Levels {
    let mut out = Levels::default();
    for (dst, src) in out.levels.iter_mut().zip(&levels.levels) {
        let keep = mask_nms(src, params);
        *dst = src
            .iter()
            .zip(keep)
            .filter(|(_, k)| *k)
            .map(|(m, _)| m.clone())
            .collect();
    }
    out
}

/// The maximum of `values` as `torch.max` takes it: NaN wins.
fn nan_max(a: f32, b: f32) -> f32 {
    if a.is_nan() || b.is_nan() {
        f32::NAN
    } else {
        a.max(b)
    }
}

/// One (i, j >= i) pair of `mask_nms`'s loop: j, the IoU, and the inner-overlap value with
/// whether it goes to [i, j] (true) or [j, i] (false).
type PairEntry = (usize, f32, Option<(bool, f32)>);

/// LangSplat's `mask_nms` on one level: which masks it keeps (by position in `masks`).
///
/// Scores are `stability * predicted_iou` in float64 (numpy stacks the records' Python floats),
/// sorted with PyTorch's unstable descending sort; the pairwise IoU and inner-overlap ratios are
/// float32 as in the reference. Its quirks are kept: the inner matrix's lower part is taken with
/// `tril(diagonal=1)` (the first superdiagonal too). Where no mask passes one of the three
/// tests, LangSplat's `keep_x[index, 0] = True` would raise on the 1-D tensor; here the three
/// best-scored masks (fewer if the level has fewer) pass that test instead, the evident intent.
pub fn mask_nms(masks: &[MaskRecord], params: &MaskNmsParams) -> Vec<bool> {
    let n = masks.len();
    if n == 0 {
        return Vec::new();
    }
    let scores: Vec<f64> = masks
        .iter()
        .map(|m| f64::from(m.stability_score) * f64::from(m.predicted_iou))
        .collect();
    let order = introsort_descending(&scores);
    let sorted: Vec<&MaskRecord> = order.iter().map(|&i| &masks[i]).collect();
    let areas: Vec<f32> = sorted.iter().map(|m| m.mask.area() as f32).collect();
    // Row i of the pairwise loop (j >= i): the IoU entries [i, j] and the inner entries it writes.
    let rows: Vec<Vec<PairEntry>> = (0..n)
        .into_par_iter()
        .map(|i| {
            (i..n)
                .filter_map(|j| {
                    let inter_px = sorted[i].mask.intersection(&sorted[j].mask);
                    let union_px = sorted[i].mask.area() + sorted[j].mask.area() - inter_px;
                    if inter_px == 0 && union_px != 0 {
                        return None; // all-zero entries change no maximum
                    }
                    let inter = inter_px as f32;
                    let iou = inter / union_px as f32;
                    let (ri, rj) = (inter / areas[i], inter / areas[j]);
                    let inner = 1.0 - rj * ri;
                    let entry = if ri < 0.5 && rj >= 0.85 {
                        Some((true, inner)) // [i, j]
                    } else if ri >= 0.85 && rj < 0.5 {
                        Some((false, inner)) // [j, i]
                    } else {
                        None
                    };
                    Some((j, iou, entry))
                })
                .collect()
        })
        .collect();
    let mut iou_max = vec![0f32; n];
    let mut inner_upper_max = vec![0f32; n];
    let mut inner_lower_max = vec![0f32; n];
    for (i, row) in rows.iter().enumerate() {
        for &(j, iou, entry) in row {
            if j > i {
                // triu_(diagonal=1): [i, j] with i < j, column max over i.
                iou_max[j] = nan_max(iou_max[j], iou);
            }
            match entry {
                Some((true, v)) => {
                    // [i, j]: upper when i < j; tril(diagonal=1) keeps it when i >= j - 1.
                    if i < j {
                        inner_upper_max[j] = nan_max(inner_upper_max[j], v);
                    }
                    if i + 1 >= j {
                        inner_lower_max[j] = nan_max(inner_lower_max[j], v);
                    }
                }
                Some((false, v)) => {
                    // [j, i]: column i, row j >= i.
                    if j < i {
                        inner_upper_max[i] = nan_max(inner_upper_max[i], v);
                    }
                    if j + 1 >= i {
                        inner_lower_max[i] = nan_max(inner_lower_max[i], v);
                    }
                }
                None => {}
            }
        }
    }
    let iou_thr = params.iou_thr as f32;
    let inner_limit = (1.0 - params.inner_thr) as f32;
    let mut keep: Vec<bool> = iou_max.iter().map(|&v| v <= iou_thr).collect();
    let mut keep_conf: Vec<bool> = order
        .iter()
        .map(|&i| scores[i] > params.score_thr)
        .collect();
    let mut keep_upper: Vec<bool> = inner_upper_max.iter().map(|&v| v <= inner_limit).collect();
    let mut keep_lower: Vec<bool> = inner_lower_max.iter().map(|&v| v <= inner_limit).collect();
    for test in [&mut keep_conf, &mut keep_upper, &mut keep_lower] {
        if !test.iter().any(|&k| k) {
            // The sorted order's first three are the top-3 scores.
            for k in test.iter_mut().take(3) {
                *k = true;
            }
        }
    }
    for j in 0..n {
        keep[j] = keep[j] && keep_conf[j] && keep_upper[j] && keep_lower[j];
    }
    let mut kept = vec![false; n];
    for (j, &i) in order.iter().enumerate() {
        kept[i] = keep[j];
    }
    kept
}

/// LangSplat's segmentation maps, `[4, height, width]` row-major in the order the features are
/// written (default, s, m, l): -1 where no mask of the level covers the pixel, else the id of the
/// level's last mask covering it (later masks overwrite earlier ones) plus the number of masks
/// in the levels before it. An empty level is all -1 (LangSplat fails on one).
pub fn seg_maps(levels: &Levels, height: usize, width: usize) -> Vec<i32> {
    let plane = height * width;
    let mut out = vec![-1i32; 4 * plane];
    let mut offset = 0i32;
    for (level, masks) in levels.levels.iter().enumerate() {
        let map = &mut out[level * plane..(level + 1) * plane];
        for (i, m) in masks.iter().enumerate() {
            for (x, y) in m.mask.iter_set() {
                if x < width && y < height {
                    map[y * width + x] = offset + i as i32;
                }
            }
        }
        offset += masks.len() as i32;
    }
    out
}

#[cfg(test)]
pub(crate) mod tests;
