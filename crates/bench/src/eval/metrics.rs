//! Scores the field's benchmarks report, as pure functions over masks and labels (no I/O).
//!
//! - LERF-OVS 3D object selection: per (frame, query) pair, the IoU between the binarised render of
//!   the selected Gaussians and the GT mask; [`summarize`] turns the pairs into mIoU and mAcc@0.25.
//! - ScanNet 3D semantic segmentation: per-class IoU and recall over points with GT ([`semseg`]).
//!
//! Percentages (0..100) are used wherever the papers report percentages, so tables can be compared
//! without rescaling; raw IoUs from [`mask_iou`] / [`iou_3d`] stay in [0, 1].

use serde::{Deserialize, Serialize};

/// What makes a metric input unusable. Every variant comes from caller data, so none panics.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MetricError {
    #[error("length mismatch: prediction has {pred} entries, ground truth has {gt}")]
    LengthMismatch { pred: usize, gt: usize },
    #[error(
        "predicted label {label} at index {index} is neither -1 nor a class in [0, {n_classes})"
    )]
    PredLabel {
        index: usize,
        label: i32,
        n_classes: usize,
    },
    #[error("ground-truth label {label} at index {index} is not below the {n_classes} classes")]
    GtLabel {
        index: usize,
        label: i32,
        n_classes: usize,
    },
}

/// IoU of two same-sized binary masks, in [0, 1].
///
/// Both masks empty gives 1.0: there was nothing to find and nothing was predicted, which is a
/// correct answer, and scoring it 0 would punish a selection for an object that is out of view.
pub fn mask_iou(pred: &[bool], gt: &[bool]) -> Result<f64, MetricError> {
    binary_iou(pred, gt)
}

/// IoU between a selected set of Gaussians and the GT set, same semantics as [`mask_iou`].
pub fn iou_3d(selected: &[bool], gt: &[bool]) -> Result<f64, MetricError> {
    binary_iou(selected, gt)
}

fn binary_iou(a: &[bool], b: &[bool]) -> Result<f64, MetricError> {
    if a.len() != b.len() {
        return Err(MetricError::LengthMismatch {
            pred: a.len(),
            gt: b.len(),
        });
    }
    let (mut inter, mut union) = (0usize, 0usize);
    for (&p, &g) in a.iter().zip(b) {
        inter += (p & g) as usize;
        union += (p | g) as usize;
    }
    if union == 0 {
        return Ok(1.0);
    }
    Ok(inter as f64 / union as f64)
}

/// Recall and precision of a selected set of Gaussians against the GT set, in [0, 1]: the
/// share of the object's Gaussians selected, and the share of the selection that is the object.
/// An empty GT gives recall 1 (nothing to find); an empty selection gives precision 1 when
/// the GT is empty too and 0 otherwise (nothing of the object was found).
pub fn recall_precision(selected: &[bool], gt: &[bool]) -> Result<(f64, f64), MetricError> {
    if selected.len() != gt.len() {
        return Err(MetricError::LengthMismatch {
            pred: selected.len(),
            gt: gt.len(),
        });
    }
    let (mut inter, mut sel, mut truth) = (0usize, 0usize, 0usize);
    for (&p, &g) in selected.iter().zip(gt) {
        inter += (p & g) as usize;
        sel += p as usize;
        truth += g as usize;
    }
    let recall = if truth == 0 {
        1.0
    } else {
        inter as f64 / truth as f64
    };
    let precision = match (sel, truth) {
        (0, 0) => 1.0,
        (0, _) => 0.0,
        _ => inter as f64 / sel as f64,
    };
    Ok((recall, precision))
}

/// How much of each ground-truth object the field's clusters hold (×100).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Share of all object Gaussians (GT object ≥ 0) that are in some cluster.
    pub objects: f64,
    /// Mean over objects of the share of the object's Gaussians in the one cluster that holds
    /// most of them: 100 when every object is one cluster, whatever else that cluster holds.
    pub whole: f64,
    /// Share of the floaters (GT object −1) that are in some cluster (lower is better).
    pub floaters: f64,
}

/// [`Coverage`] of the cluster id per Gaussian `ids` (`no_cluster` for none) against the GT
/// object per Gaussian (−1 for a floater).
pub fn coverage(ids: &[u16], no_cluster: u16, gt: &[i32]) -> Result<Coverage, MetricError> {
    if ids.len() != gt.len() {
        return Err(MetricError::LengthMismatch {
            pred: ids.len(),
            gt: gt.len(),
        });
    }
    let (mut obj, mut obj_in, mut fl, mut fl_in) = (0usize, 0usize, 0usize, 0usize);
    // (object, cluster) -> count, over the assigned object Gaussians.
    let mut pairs: std::collections::HashMap<(i32, u16), usize> = Default::default();
    let mut sizes: std::collections::HashMap<i32, usize> = Default::default();
    for (&c, &o) in ids.iter().zip(gt) {
        let assigned = c != no_cluster;
        if o < 0 {
            fl += 1;
            fl_in += assigned as usize;
            continue;
        }
        obj += 1;
        *sizes.entry(o).or_default() += 1;
        if assigned {
            obj_in += 1;
            *pairs.entry((o, c)).or_default() += 1;
        }
    }
    let mut best: std::collections::HashMap<i32, usize> = Default::default();
    for (&(o, _), &n) in &pairs {
        let b = best.entry(o).or_default();
        *b = (*b).max(n);
    }
    let pct = |a: usize, b: usize| {
        if b == 0 {
            0.0
        } else {
            100.0 * a as f64 / b as f64
        }
    };
    let whole = if sizes.is_empty() {
        0.0
    } else {
        sizes
            .iter()
            .map(|(o, &n)| pct(best.get(o).copied().unwrap_or(0), n))
            .sum::<f64>()
            / sizes.len() as f64
    };
    Ok(Coverage {
        objects: pct(obj_in, obj),
        whole,
        floaters: pct(fl_in, fl),
    })
}

/// Rendered alpha to a binary mask: `alpha > threshold` (the LERF-OVS protocol uses 0.7).
/// NaN alpha compares false, so it never counts as selected.
pub fn binarize(alpha: &[f32], threshold: f32) -> Vec<bool> {
    alpha.iter().map(|&a| a > threshold).collect()
}

/// The LERF-OVS selection table row: both scores in percent, over all (frame, query) pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectionSummary {
    /// Mean IoU × 100.
    pub miou: f64,
    /// Share of pairs with IoU > 0.25, × 100.
    pub macc_25: f64,
    pub pairs: usize,
}

/// Aggregates per-pair IoUs (in [0, 1]) into mIoU and mAcc@0.25.
///
/// The threshold is strict (`> 0.25`), as in OpenGaussian's evaluation: a pair at exactly 0.25
/// does not count. No pairs gives zeros rather than NaN so a summary always serialises to numbers.
pub fn summarize(ious: &[f64]) -> SelectionSummary {
    if ious.is_empty() {
        return SelectionSummary {
            miou: 0.0,
            macc_25: 0.0,
            pairs: 0,
        };
    }
    let n = ious.len() as f64;
    let mean = ious.iter().sum::<f64>() / n;
    let hits = ious.iter().filter(|&&v| v > 0.25).count() as f64;
    SelectionSummary {
        miou: mean * 100.0,
        macc_25: hits / n * 100.0,
        pairs: ious.len(),
    }
}

/// One class's row of a semantic segmentation table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassScore {
    pub class: String,
    /// TP / (TP + FP + FN) × 100.
    pub iou: f64,
    /// TP / (TP + FN) × 100, i.e. the ScanNet "accuracy" of this class.
    pub recall: f64,
    /// Points whose GT is this class.
    pub gt_points: usize,
    /// Points predicted as this class among those with GT (ignored points are not counted, so
    /// this is TP + FP).
    pub predicted_points: usize,
}

/// A semantic segmentation result: per-class rows and their means, in percent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SemsegSummary {
    /// Only the classes with at least one GT point, in class-index order.
    pub per_class: Vec<ClassScore>,
    /// Mean of `per_class[..].iou`; 0 when no class is present.
    pub miou: f64,
    /// Mean of `per_class[..].recall`; 0 when no class is present.
    pub macc: f64,
}

/// ScanNet-protocol semantic segmentation scores.
///
/// `pred[i]` is a class index or -1 (the point got no class: it can only be a miss); `gt[i]` is a
/// class index or negative (unlabelled: the point is ignored entirely, so predictions there are
/// neither right nor wrong). Classes absent from the GT are left out of the means, because their
/// IoU is either 0/0 or a pure false-positive count and the protocol averages over classes present.
pub fn semseg(
    pred: &[i32],
    gt: &[i32],
    class_names: &[String],
) -> Result<SemsegSummary, MetricError> {
    if pred.len() != gt.len() {
        return Err(MetricError::LengthMismatch {
            pred: pred.len(),
            gt: gt.len(),
        });
    }
    let n = class_names.len();
    let mut tp = vec![0usize; n];
    let mut gt_count = vec![0usize; n];
    let mut pred_count = vec![0usize; n];
    for (index, (&p, &g)) in pred.iter().zip(gt).enumerate() {
        // Validate every point, ignored ones included: a bad label anywhere means the caller's
        // class list and labels disagree, and the scores would be silently wrong.
        if p < -1 || (p >= 0 && p as usize >= n) {
            return Err(MetricError::PredLabel {
                index,
                label: p,
                n_classes: n,
            });
        }
        if g >= 0 && g as usize >= n {
            return Err(MetricError::GtLabel {
                index,
                label: g,
                n_classes: n,
            });
        }
        if g < 0 {
            continue;
        }
        let g = g as usize;
        gt_count[g] += 1;
        if p >= 0 {
            let p = p as usize;
            pred_count[p] += 1;
            if p == g {
                tp[g] += 1;
            }
        }
    }

    let mut per_class = Vec::new();
    for c in 0..n {
        if gt_count[c] == 0 {
            continue;
        }
        let fn_ = gt_count[c] - tp[c];
        let fp = pred_count[c] - tp[c];
        // gt_count[c] > 0 makes both denominators positive.
        per_class.push(ClassScore {
            class: class_names[c].clone(),
            iou: tp[c] as f64 / (tp[c] + fp + fn_) as f64 * 100.0,
            recall: tp[c] as f64 / (tp[c] + fn_) as f64 * 100.0,
            gt_points: gt_count[c],
            predicted_points: pred_count[c],
        });
    }
    let (miou, macc) = if per_class.is_empty() {
        (0.0, 0.0)
    } else {
        let k = per_class.len() as f64;
        (
            per_class.iter().map(|s| s.iou).sum::<f64>() / k,
            per_class.iter().map(|s| s.recall).sum::<f64>() / k,
        )
    };
    Ok(SemsegSummary {
        per_class,
        miou,
        macc,
    })
}

pub use lightsplat_core::stats::{median, percentile};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recall_and_precision_count_the_selection_against_the_object() {
        let gt = [true, true, true, true, false, false];
        let sel = [true, true, false, false, true, false];
        let (r, p) = recall_precision(&sel, &gt).unwrap();
        assert_eq!((r, p), (0.5, 2.0 / 3.0));
        assert_eq!(recall_precision(&[false; 6], &gt).unwrap(), (0.0, 0.0));
        assert_eq!(
            recall_precision(&[false; 2], &[false; 2]).unwrap(),
            (1.0, 1.0)
        );
        assert!(recall_precision(&[true], &gt).is_err());
    }

    #[test]
    fn coverage_counts_assigned_objects_whole_objects_and_floaters() {
        const NO: u16 = u16::MAX;
        // Object 0: four Gaussians, three in cluster 5, one in 6. Object 1: two, one
        // unassigned. Two floaters, one assigned.
        let gt = [0, 0, 0, 0, 1, 1, -1, -1];
        let ids = [5, 5, 5, 6, 7, NO, NO, 7];
        let c = coverage(&ids, NO, &gt).unwrap();
        assert!((c.objects - 500.0 / 6.0).abs() < 1e-9, "{c:?}");
        assert!((c.whole - (75.0 + 50.0) / 2.0).abs() < 1e-9, "{c:?}");
        assert_eq!(c.floaters, 50.0);
        assert!(coverage(&ids[..3], NO, &gt).is_err());
    }

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn iou_perfect_empty_partial() {
        let gt = [true, true, false, false];
        assert_eq!(mask_iou(&gt, &gt).unwrap(), 1.0);
        assert_eq!(mask_iou(&[false; 4], &gt).unwrap(), 0.0);
        // P = {0,1,2}, G = {1,2,3}: |P∩G| = 2, |P∪G| = 4 -> 0.5.
        let p = [true, true, true, false];
        let g = [false, true, true, true];
        assert_eq!(mask_iou(&p, &g).unwrap(), 0.5);
        // P = {0,1,2,3}, G = {2,3,4,5}: |P∩G| = 2, |P∪G| = 6 -> 1/3 exactly.
        let p = [true, true, true, true, false, false];
        let g = [false, false, true, true, true, true];
        assert_eq!(mask_iou(&p, &g).unwrap(), 1.0 / 3.0);
        assert_eq!(iou_3d(&p, &g).unwrap(), 1.0 / 3.0);
    }

    #[test]
    fn iou_both_empty_is_one() {
        assert_eq!(mask_iou(&[false; 3], &[false; 3]).unwrap(), 1.0);
        assert_eq!(mask_iou(&[], &[]).unwrap(), 1.0);
        assert_eq!(iou_3d(&[false; 2], &[false; 2]).unwrap(), 1.0);
    }

    #[test]
    fn iou_length_mismatch() {
        assert_eq!(
            mask_iou(&[true; 3], &[true; 4]),
            Err(MetricError::LengthMismatch { pred: 3, gt: 4 })
        );
        assert!(iou_3d(&[true], &[]).is_err());
    }

    #[test]
    fn binarize_is_strict() {
        let m = binarize(&[0.0, 0.7, 0.70001, 1.0, f32::NAN], 0.7);
        assert_eq!(m, vec![false, false, true, true, false]);
    }

    #[test]
    fn summary_values_and_strict_threshold() {
        let s = summarize(&[1.0, 0.0]);
        assert_eq!(s.miou, 50.0);
        assert_eq!(s.macc_25, 50.0);
        assert_eq!(s.pairs, 2);
        // Exactly 0.25 is not a hit; just above is.
        let s = summarize(&[0.25, 0.25000001, 0.5, 0.1]);
        assert_eq!(s.macc_25, 50.0);
        assert!((s.miou - (0.25 + 0.25000001 + 0.5 + 0.1) / 4.0 * 100.0).abs() < 1e-12);
        assert_eq!(summarize(&[1.0; 3]).miou, 100.0);
        assert_eq!(summarize(&[1.0; 3]).macc_25, 100.0);
    }

    #[test]
    fn summary_empty() {
        assert_eq!(
            summarize(&[]),
            SelectionSummary {
                miou: 0.0,
                macc_25: 0.0,
                pairs: 0
            }
        );
    }

    #[test]
    fn semseg_perfect() {
        let gt = [0, 1, 1, 0];
        let s = semseg(&gt, &gt, &names(&["a", "b"])).unwrap();
        assert_eq!(s.miou, 100.0);
        assert_eq!(s.macc, 100.0);
        assert_eq!(s.per_class.len(), 2);
    }

    #[test]
    fn semseg_two_classes_by_hand() {
        // idx:  0  1  2  3  4  5
        // gt:   0  0  0  1  1  1
        // pred: 0  0  1  1  1  0
        // class 0: TP = 2 (0,1), FP = 1 (5), FN = 1 (2) -> IoU 2/4 = 50, recall 2/3
        // class 1: TP = 2 (3,4), FP = 1 (2), FN = 1 (5) -> IoU 2/4 = 50, recall 2/3
        let gt = [0, 0, 0, 1, 1, 1];
        let pred = [0, 0, 1, 1, 1, 0];
        let s = semseg(&pred, &gt, &names(&["wall", "floor"])).unwrap();
        assert_eq!(s.per_class[0].class, "wall");
        assert_eq!(s.per_class[0].iou, 50.0);
        assert!((s.per_class[0].recall - 200.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.per_class[0].gt_points, 3);
        assert_eq!(s.per_class[0].predicted_points, 3);
        assert_eq!(s.per_class[1].iou, 50.0);
        assert_eq!(s.miou, 50.0);
        assert!((s.macc - 200.0 / 3.0).abs() < 1e-12);

        // Asymmetric case, pred -1 counted as a miss:
        // gt:   0  0  0  0  1
        // pred: 0 -1  1  1  1
        // class 0: TP 1, FP 0, FN 3 -> IoU 25, recall 25
        // class 1: TP 1, FP 2, FN 0 -> IoU 1/3, recall 100
        let gt = [0, 0, 0, 0, 1];
        let pred = [0, -1, 1, 1, 1];
        let s = semseg(&pred, &gt, &names(&["a", "b"])).unwrap();
        assert_eq!(s.per_class[0].iou, 25.0);
        assert_eq!(s.per_class[0].recall, 25.0);
        assert_eq!(s.per_class[0].predicted_points, 1);
        assert!((s.per_class[1].iou - 100.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.per_class[1].recall, 100.0);
        assert_eq!(s.per_class[1].predicted_points, 3);
        assert!((s.miou - (25.0 + 100.0 / 3.0) / 2.0).abs() < 1e-12);
        assert_eq!(s.macc, 62.5);
    }

    #[test]
    fn semseg_absent_classes_excluded_and_ignored_points() {
        // Class 2 never occurs in the GT: predicting it on a labelled point is a miss (FN) of that
        // point's GT class, but class 2 itself gets no row and does not enter the means.
        // gt:   0  0 -1 -1
        // pred: 0  2  2  1
        // class 0: TP 1, FP 0, FN 1 -> IoU 50, recall 50; classes 1 and 2 absent.
        let gt = [0, 0, -1, -1];
        let pred = [0, 2, 2, 1];
        let s = semseg(&pred, &gt, &names(&["a", "b", "c"])).unwrap();
        assert_eq!(s.per_class.len(), 1);
        assert_eq!(s.per_class[0].class, "a");
        assert_eq!(s.miou, 50.0);
        assert_eq!(s.macc, 50.0);

        // Predictions on ignored points change nothing.
        let s2 = semseg(&[0, 2, 0, 0], &gt, &names(&["a", "b", "c"])).unwrap();
        assert_eq!(s, s2);

        // Nothing labelled: no rows, zero means.
        let s = semseg(&[0, 1], &[-1, -1], &names(&["a", "b"])).unwrap();
        assert!(s.per_class.is_empty());
        assert_eq!((s.miou, s.macc), (0.0, 0.0));
    }

    #[test]
    fn semseg_errors() {
        let n = names(&["a", "b"]);
        assert_eq!(
            semseg(&[0, 1], &[0], &n),
            Err(MetricError::LengthMismatch { pred: 2, gt: 1 })
        );
        assert_eq!(
            semseg(&[0, 2], &[0, 1], &n),
            Err(MetricError::PredLabel {
                index: 1,
                label: 2,
                n_classes: 2
            })
        );
        assert!(matches!(
            semseg(&[-2], &[0], &n),
            Err(MetricError::PredLabel { label: -2, .. })
        ));
        // Bad prediction on an ignored point is still an error.
        assert!(semseg(&[5], &[-1], &n).is_err());
        assert_eq!(
            semseg(&[0], &[2], &n),
            Err(MetricError::GtLabel {
                index: 0,
                label: 2,
                n_classes: 2
            })
        );
    }
}
