//! Scale-aware thresholds (`--thresholds auto`): τ_contrib and τ_noise derived from the scene.
//!
//! The paper's presets are absolute numbers tuned on scenes of one density and one image size.
//! Both thresholds silently assume that density:
//!
//! - τ_contrib compares a Gaussian's weight w = α·T at a pixel with a constant. When a capture
//!   is densified further, a pixel's weight is shared by more, smaller Gaussians, each w falls,
//!   and fewer of them pass. The probe measures the distribution of the weight itself: the
//!   share F(τ) of all blended weight (Σw over the masked pixels) carried by blends with w ≥ τ.
//!   On the reference scene the preset's τ_contrib leaves F_ref of the weight above it; `auto`
//!   picks the τ that leaves the same share above it on this scene, so the Gaussians that join
//!   masks are the same part of what the pixels show, however finely it is divided.
//! - τ_noise compares |G_k| with a constant, but |G_k| of one and the same mask grows with the
//!   number of Gaussians the capture spends on it. The probe measures M, the (mask, Gaussian)
//!   memberships one view gathers at the τ_contrib just chosen (Σ_k |G_k| over the view's
//!   masks), and τ_noise is scaled by M / M_ref: a mask is noise when it gathers a smaller share
//!   of its view's memberships than the preset's τ_noise is of the reference scene's (200 of
//!   76 776, 0.26 %). Per view and not per pixel, so the image size does not move it: SAM's
//!   fragments are small as a share of the image, whatever its resolution.
//!
//! The reference (F_ref, M_ref) is the synthetic LERF-like room the project's benchmark uses
//! (`lightsplat synth --preset lerf --seed 0`: 1M Gaussians, 986×730, the preset's own density
//! and image size), measured by this very probe; on that scene `auto` gives the preset's values.
//! Everything is measured on the CPU on a few views spread through the capture (the calibration
//! costs a few prepared views, not a distillation).

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::params::DistillParams;
use crate::render::check_mask_input;
use crate::render::cpu::{rasterize, PreparedView, TileVisitor};
use crate::render::project::TILE;
use crate::scene::{Gaussians, SceneSource};

use super::error::DistillError;
use super::progress::Progress;

/// F_ref: the share of the blended weight carried by blends with w ≥ the preset's τ_contrib
/// on the reference scene.
pub const REFERENCE_WEIGHT_SHARE: f64 = 0.5615;
/// M_ref: (mask, Gaussian) memberships per view on the reference scene at the preset's
/// τ_contrib.
pub const REFERENCE_MEMBERS: f64 = 76_776.0;

/// How many views the probe renders (spread evenly through the capture).
pub const PROBE_VIEWS: usize = 3;

/// τ_contrib never leaves [preset / 16, preset × 4]: a probe of a degenerate scene must not
/// turn the filter off or make it impossible.
const CONTRIB_RANGE: (f32, f32) = (1.0 / 16.0, 4.0);

/// The weight histogram: log-spaced bins over [10^LOG_MIN, 1].
const LOG_MIN: f32 = -5.0;
const BINS: usize = 500;

fn bin_of(w: f32) -> Option<usize> {
    if !(w > 0.0) {
        return None;
    }
    let x = (w.min(1.0).log10() - LOG_MIN) / -LOG_MIN;
    if x < 0.0 {
        return None;
    }
    Some(((x * BINS as f32) as usize).min(BINS - 1))
}

/// Lower edge of bin `b`.
fn bin_floor(b: usize) -> f32 {
    10f32.powf(LOG_MIN * (1.0 - b as f32 / BINS as f32))
}

/// What the probe measured and what it chose; recorded in `meta.json` (`distill.calibration`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The views probed.
    pub views: Vec<String>,
    /// Masked pixels probed.
    pub pixels: usize,
    /// Share of the blended weight at w ≥ the preset's τ_contrib on this scene.
    pub weight_share_at_preset: f64,
    /// The share the derived τ_contrib leaves above it (F_ref, to the histogram's resolution).
    pub weight_share: f64,
    /// (mask, Gaussian) memberships per probed view at the chosen τ_contrib (M).
    pub members_per_view: f64,
    /// The reference values the scene was compared with (F_ref, M_ref).
    pub reference_weight_share: f64,
    pub reference_members_per_view: f64,
    /// The preset's values and the derived ones.
    pub preset_contrib: f32,
    pub preset_noise: u32,
    pub contrib: f32,
    pub noise: u32,
    pub seconds: f64,
}

/// Raw measurements of one probe, before any reference is applied.
#[derive(Debug, Clone, Default)]
pub struct Probe {
    pub views: Vec<String>,
    pub pixels: usize,
    /// Σw of the blends per log-spaced bin of w (see [`bin_of`]).
    pub weight_histogram: Vec<f64>,
    /// For every (mask, Gaussian) pair of every probed view: its largest w over the mask's
    /// pixels (only pairs whose largest w reached the probe's floor).
    pub pair_max_weight: Vec<f32>,
}

impl Probe {
    /// F(τ): the share of all blended weight carried by blends with w ≥ τ (0 with no weight).
    pub fn weight_share(&self, contrib: f32) -> f64 {
        let total: f64 = self.weight_histogram.iter().sum();
        if total <= 0.0 {
            return 0.0;
        }
        let from = bin_of(contrib).unwrap_or(0);
        self.weight_histogram.iter().skip(from).sum::<f64>() / total
    }

    /// F⁻¹: the largest bin floor τ with F(τ) ≥ `share` (None with no weight).
    pub fn weight_at_share(&self, share: f64) -> Option<f32> {
        let total: f64 = self.weight_histogram.iter().sum();
        if total <= 0.0 {
            return None;
        }
        let mut above = 0.0;
        for b in (0..self.weight_histogram.len()).rev() {
            above += self.weight_histogram[b];
            if above >= share * total {
                return Some(bin_floor(b));
            }
        }
        Some(bin_floor(0))
    }

    /// M at τ_contrib = `contrib`: memberships per probed view.
    pub fn members_per_view(&self, contrib: f32) -> f64 {
        if self.views.is_empty() {
            return 0.0;
        }
        let members = self
            .pair_max_weight
            .iter()
            .filter(|&&w| w >= contrib)
            .count();
        members as f64 / self.views.len() as f64
    }
}

/// Per-tile accumulator of the probe.
struct ProbeTile<'a> {
    mask_ids: &'a [i32],
    floor: f32,
    pixels: usize,
    histogram: Vec<f64>,
    pairs: Vec<(u64, f32)>,
}

impl TileVisitor for ProbeTile<'_> {
    #[inline(always)]
    fn wants_pixel(&self, pixel: usize) -> bool {
        self.mask_ids.get(pixel).is_some_and(|&m| m >= 0)
    }
    #[inline(always)]
    fn blend(&mut self, pixel: usize, gaussian: u32, _alpha: f32, weight: f32) {
        if let Some(b) = bin_of(weight) {
            self.histogram[b] += weight as f64;
        }
        if weight >= self.floor {
            if let Some(&m) = self.mask_ids.get(pixel) {
                self.pairs
                    .push(((m as u64) << 32 | gaussian as u64, weight));
            }
        }
    }
    fn end_pixel(&mut self, _pixel: usize, _transmittance: f32) {
        self.pixels += 1;
    }
}

/// Largest w per (mask, Gaussian) key.
fn max_per_key(mut pairs: Vec<(u64, f32)>) -> Vec<(u64, f32)> {
    pairs.sort_unstable_by_key(|p| p.0);
    let mut out: Vec<(u64, f32)> = Vec::with_capacity(pairs.len() / 4 + 1);
    for (k, w) in pairs {
        match out.last_mut() {
            Some(last) if last.0 == k => last.1 = last.1.max(w),
            _ => out.push((k, w)),
        }
    }
    out
}

/// The views the probe renders: `count` spread evenly (all of them when there are fewer).
pub fn probe_views(total: usize, count: usize) -> Vec<usize> {
    if total <= count {
        return (0..total).collect();
    }
    (0..count)
        .map(|i| (2 * i + 1) * total / (2 * count))
        .collect()
}

/// Renders the probe views on the CPU and measures the weight histogram and the memberships'
/// largest weights (down to `floor`).
pub fn probe(
    source: &SceneSource,
    gaussians: &Gaussians,
    level: usize,
    floor: f32,
    progress: &dyn Progress,
) -> Result<Probe, DistillError> {
    let mut out = Probe {
        weight_histogram: vec![0.0; BINS],
        ..Default::default()
    };
    for index in probe_views(source.views.len(), PROBE_VIEWS) {
        if progress.canceled() {
            return Err(DistillError::Canceled);
        }
        let loaded = source.views[index].load(level)?;
        check_mask_input(&loaded.camera, &loaded.mask_ids).map_err(|e| DistillError::Render {
            view: loaded.name.clone(),
            source: e,
        })?;
        let prepared = PreparedView::new(gaussians, &loaded.camera, None);
        let tiles = rasterize(&prepared, |_| ProbeTile {
            mask_ids: &loaded.mask_ids,
            floor,
            pixels: 0,
            histogram: vec![0.0; BINS],
            pairs: Vec::with_capacity((TILE * TILE * 8) as usize),
        });
        let mut pairs = Vec::new();
        for tile in tiles {
            out.pixels += tile.pixels;
            for (acc, h) in out.weight_histogram.iter_mut().zip(&tile.histogram) {
                *acc += h;
            }
            pairs.extend(max_per_key(tile.pairs));
        }
        // Pairs are per view (a mask belongs to one view), so the view's maxima are final.
        out.pair_max_weight
            .extend(max_per_key(pairs).into_iter().map(|(_, w)| w));
        out.views.push(loaded.name);
    }
    Ok(out)
}

/// The thresholds `auto` derives from `probe` for `preset` (whose other values are kept).
pub fn derive(
    probe: &Probe,
    preset: &DistillParams,
    reference_share: f64,
    reference_members: f64,
) -> (f32, u32) {
    let contrib = match probe.weight_at_share(reference_share) {
        Some(w) if reference_share > 0.0 => w.clamp(
            preset.contrib * CONTRIB_RANGE.0,
            (preset.contrib * CONTRIB_RANGE.1).min(1.0),
        ),
        _ => preset.contrib,
    };
    let members = probe.members_per_view(contrib);
    let noise = if members > 0.0 && reference_members > 0.0 {
        ((preset.noise as f64 * members / reference_members).round() as u32).max(1)
    } else {
        preset.noise
    };
    (contrib, noise)
}

/// Probes the scene and returns the preset with τ_contrib and τ_noise replaced by the derived
/// values, and the record of how they were found.
pub fn calibrate(
    source: &SceneSource,
    gaussians: &Gaussians,
    preset: &DistillParams,
    progress: &dyn Progress,
) -> Result<(DistillParams, Calibration), DistillError> {
    let started = Instant::now();
    let floor = preset.contrib * CONTRIB_RANGE.0;
    let probe = probe(source, gaussians, preset.level, floor, progress)?;
    let (contrib, noise) = derive(&probe, preset, REFERENCE_WEIGHT_SHARE, REFERENCE_MEMBERS);
    let calibration = Calibration {
        views: probe.views.clone(),
        pixels: probe.pixels,
        weight_share_at_preset: probe.weight_share(preset.contrib),
        weight_share: probe.weight_share(contrib),
        members_per_view: probe.members_per_view(contrib),
        reference_weight_share: REFERENCE_WEIGHT_SHARE,
        reference_members_per_view: REFERENCE_MEMBERS,
        preset_contrib: preset.contrib,
        preset_noise: preset.noise,
        contrib,
        noise,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((
        DistillParams {
            contrib,
            noise,
            ..*preset
        },
        calibration,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A probe whose blends are `blends` (w, how many) and whose memberships have `members`.
    fn probe_with(blends: &[(f32, usize)], members: &[f32], pixels: usize) -> Probe {
        let mut weight_histogram = vec![0.0; BINS];
        for &(w, n) in blends {
            weight_histogram[bin_of(w).unwrap()] += w as f64 * n as f64;
        }
        Probe {
            views: vec!["v".into()],
            pixels,
            weight_histogram,
            pair_max_weight: members.to_vec(),
        }
    }

    /// Blends log-uniform over [lo, hi]: 200 weights, each `n` times.
    fn log_uniform(lo: f32, hi: f32, n: usize) -> Vec<(f32, usize)> {
        (0..200)
            .map(|i| (lo * (hi / lo).powf(i as f32 / 199.0), n))
            .collect()
    }

    #[test]
    fn the_reference_scene_gets_the_preset_and_a_finer_one_scales() {
        let preset = DistillParams::default();
        let reference = probe_with(&log_uniform(0.002, 0.8, 10), &[0.3; 100], 1000);
        let share = reference.weight_share(preset.contrib);
        let delta = reference.members_per_view(preset.contrib);
        let (c, n) = derive(&reference, &preset, share, delta);
        assert!((c / preset.contrib - 1.0).abs() < 0.03, "{c}");
        assert_eq!(n, preset.noise);
        // The same surfaces divided among four times as many Gaussians: every w a quarter, four
        // times the memberships. τ_contrib follows to a quarter, τ_noise to four times.
        let finer = probe_with(&log_uniform(0.0005, 0.2, 40), &[0.075; 400], 1000);
        let (c, n) = derive(&finer, &preset, share, delta);
        assert!((c / (preset.contrib / 4.0) - 1.0).abs() < 0.03, "{c}");
        assert_eq!(n, 4 * preset.noise);
        // The preset's τ_contrib on the finer scene would pass far less of the weight.
        assert!(finer.weight_share(preset.contrib) < share - 0.1);
        // A degenerate probe (no weight, no members) leaves the preset's values.
        let empty = probe_with(&[], &[], 0);
        assert_eq!(
            derive(&empty, &preset, share, delta),
            (preset.contrib, preset.noise)
        );
    }

    #[test]
    fn auto_never_leaves_the_allowed_range() {
        let preset = DistillParams::default();
        let haze = probe_with(&[(1e-4, 1_000_000)], &[], 10);
        let (c, n) = derive(&haze, &preset, 0.5, 0.1);
        assert_eq!(c, preset.contrib * CONTRIB_RANGE.0);
        assert_eq!(
            n, preset.noise,
            "no members measured: τ_noise left as the preset's"
        );
    }

    #[test]
    fn histogram_bins_are_monotone_and_cover_the_unit_interval() {
        assert_eq!(bin_of(0.0), None);
        assert_eq!(bin_of(f32::NAN), None);
        assert_eq!(bin_of(1e-6), None);
        assert_eq!(bin_of(1.0), Some(BINS - 1));
        let mut last = 0;
        for k in 1..=1000 {
            let b = bin_of(k as f32 / 1000.0).unwrap();
            assert!(b >= last);
            assert!(bin_floor(b) <= k as f32 / 1000.0 * 1.0001);
            last = b;
        }
    }

    #[test]
    fn probe_views_spread_through_the_capture() {
        assert_eq!(probe_views(2, 3), vec![0, 1]);
        assert_eq!(probe_views(12, 3), vec![2, 6, 10]);
        assert_eq!(probe_views(150, 3), vec![25, 75, 125]);
    }

    #[test]
    fn max_per_key_keeps_the_largest_weight() {
        let pairs = vec![(3, 0.1), (1, 0.5), (3, 0.4), (1, 0.2)];
        assert_eq!(max_per_key(pairs), vec![(1, 0.5), (3, 0.4)]);
    }
}
