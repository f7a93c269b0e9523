//! torchvision's `batched_nms` with a single category, as SAM calls it: boxes as float32 xyxy,
//! areas without the +1, suppression of IoU > threshold, in the order torchvision's CPU kernel
//! visits them (a stable descending sort of the scores); above 4000 box coordinates (1000
//! boxes) `batched_nms` takes its per-category path, whose result is re-sorted by
//! `torch.sort(descending=True)` (unstable, reproduced by [`super::sort`]).

use super::sort::{introsort_descending, stable_descending};

/// torchvision's CPU threshold (`boxes.numel() > 4000`) for the per-category path.
const VANILLA_ABOVE_NUMEL: usize = 4000;

/// The indices kept, in the order `batched_nms` returns them.
pub fn batched_nms(boxes: &[[f32; 4]], scores: &[f32], iou_threshold: f64) -> Vec<usize> {
    if boxes.is_empty() {
        return Vec::new();
    }
    let wide: Vec<f64> = scores.iter().map(|&s| f64::from(s)).collect();
    let order = stable_descending(&wide);
    let areas: Vec<f32> = boxes
        .iter()
        .map(|b| (b[2] - b[0]) * (b[3] - b[1]))
        .collect();
    let mut suppressed = vec![false; boxes.len()];
    let mut keep = Vec::new();
    for (position, &i) in order.iter().enumerate() {
        if suppressed[i] {
            continue;
        }
        keep.push(i);
        let a = boxes[i];
        for &j in &order[position + 1..] {
            if suppressed[j] {
                continue;
            }
            let b = boxes[j];
            let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
            let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
            let inter = w * h;
            let overlap = inter / (areas[i] + areas[j] - inter);
            if f64::from(overlap) > iou_threshold {
                suppressed[j] = true;
            }
        }
    }
    if boxes.len() * 4 > VANILLA_ABOVE_NUMEL {
        // _batched_nms_vanilla: keep_mask -> indices ascending -> sorted by score (unstable).
        keep.sort_unstable();
        let kept_scores: Vec<f64> = keep.iter().map(|&i| f64::from(scores[i])).collect();
        return introsort_descending(&kept_scores)
            .into_iter()
            .map(|k| keep[k])
            .collect();
    }
    keep
}
