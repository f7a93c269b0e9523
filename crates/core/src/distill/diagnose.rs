//! What a distillation's counts say about its thresholds: warnings that name the cause and a
//! value to try, and the one outcome that is an error (no clusters: every query would fail).
//!
//! The rules come from measurements (`synth --preset lerf --gaussians G --views 12 --size
//! 640x480`, default preset): the 60k demo keeps 80 % of the masks that reach Gaussians and 1M
//! keeps 76 %, both healthy. Before the generator's floaters shrank with density, its 4M room
//! (surfaces behind a haze, every w small) kept 17 % (37 clusters) and its 10M room none: the
//! scenes the rule must catch. Half is the line between them.

use super::error::DistillError;
use crate::field::meta::DistillReport;
use crate::params::{Ablation, Thresholds};

/// Below this fraction of the masks that reached Gaussians kept, τ_noise is too high for the
/// scene's density.
pub const MIN_KEPT_FRACTION: f64 = 0.5;
/// Below this fraction of the visible masks reaching any Gaussian, τ_contrib is too high.
pub const MIN_REACHED_FRACTION: f64 = 0.5;

/// The nearest-rank `q`-quantile of `v` (sorted in place); 0 for an empty slice.
fn quantile(v: &mut [u32], q: f64) -> u32 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[k]
}

/// Warnings for `report`, given every mask's |G_k| (`sizes`, the masks that reached at least
/// one Gaussian, kept or not).
pub fn warnings(report: &DistillReport, sizes: &[u32]) -> Vec<String> {
    let c = &report.counts;
    let p = &report.params;
    let mut out = Vec::new();
    // With the preset's absolute values, the scale-aware ones are the other thing to try.
    let or_auto = match p.thresholds {
        Thresholds::Preset => " or --thresholds auto",
        Thresholds::Auto => "",
    };
    if c.masks_visible > 0
        && (c.masks_with_gaussians as f64) < MIN_REACHED_FRACTION * c.masks_visible as f64
    {
        out.push(format!(
            "{} of {} visible masks reached no Gaussian with α·T ≥ τ_contrib = {}: try a lower --contrib (e.g. {}){or_auto}",
            c.masks_visible - c.masks_with_gaussians,
            c.masks_visible,
            p.contrib,
            p.contrib / 2.0
        ));
    }
    let noise = p.effective_noise();
    if p.ablation != Ablation::NoFilter
        && c.masks_with_gaussians > 0
        && (c.masks_kept as f64) < MIN_KEPT_FRACTION * c.masks_with_gaussians as f64
    {
        let mut s = sizes.to_vec();
        let below = s.iter().filter(|&&k| k < noise).count();
        let median = quantile(&mut s, 0.5);
        // A τ_noise that would keep three masks in four.
        let suggest = quantile(&mut s, 0.25).max(1);
        out.push(format!(
            "{below} of {} masks had fewer than τ_noise = {noise} contributing Gaussians (median {median}); {} kept, {} clusters — try --noise {suggest}{or_auto}",
            c.masks_with_gaussians, c.masks_kept, c.clusters_nonempty
        ));
    }
    out
}

/// A field without clusters cannot answer any query: an error carrying the warnings' cause.
pub fn require_clusters(report: &DistillReport) -> Result<(), DistillError> {
    if report.counts.clusters_nonempty > 0 {
        return Ok(());
    }
    let cause = if report.warnings.is_empty() {
        format!(
            "{} masks reached Gaussians, {} were kept",
            report.counts.masks_with_gaussians, report.counts.masks_kept
        )
    } else {
        report.warnings.join("; ")
    };
    Err(DistillError::NoClusters(cause))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::meta::{Counts, Timings};
    use crate::params::DistillParams;

    fn report(visible: usize, reached: usize, kept: usize, clusters: usize) -> DistillReport {
        DistillReport {
            params: DistillParams::default(),
            backend: "cpu".into(),
            counts: Counts {
                masks_visible: visible,
                masks_with_gaussians: reached,
                masks_kept: kept,
                clusters,
                clusters_nonempty: clusters,
                ..Counts::default()
            },
            timings: Timings::default(),
            calibration: None,
            warnings: Vec::new(),
        }
    }

    #[test]
    fn a_healthy_distillation_has_no_warning() {
        let sizes = vec![500; 10];
        assert!(warnings(&report(10, 10, 8, 6), &sizes).is_empty());
        assert!(require_clusters(&report(10, 10, 8, 6)).is_ok());
    }

    #[test]
    fn too_few_masks_kept_names_the_threshold_the_median_and_a_value_to_try() {
        let noise = DistillParams::default().noise;
        // 8 of 10 masks below τ_noise: sizes 10..80, and two large ones.
        let mut sizes: Vec<u32> = (1..=8).map(|k| k * 10).collect();
        sizes.extend([noise * 2, noise * 3]);
        let w = warnings(&report(10, 10, 2, 2), &sizes);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with(&format!("8 of 10 masks had fewer than τ_noise = {noise} contributing Gaussians (median 50); 2 kept, 2 clusters — try --noise 30")),
            "{}",
            w[0]
        );
    }

    #[test]
    fn masks_that_reach_no_gaussian_point_at_contrib() {
        let w = warnings(&report(10, 3, 3, 3), &[500, 500, 500]);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(
            w[0].starts_with("7 of 10 visible masks reached no Gaussian"),
            "{}",
            w[0]
        );
    }

    #[test]
    fn no_clusters_is_an_error_carrying_the_cause() {
        let mut r = report(10, 10, 0, 0);
        r.warnings = warnings(&r, &[5; 10]);
        let e = require_clusters(&r).unwrap_err().to_string();
        assert!(e.contains("produced no clusters"), "{e}");
        assert!(e.contains("10 of 10 masks had fewer than τ_noise"), "{e}");
    }
}
