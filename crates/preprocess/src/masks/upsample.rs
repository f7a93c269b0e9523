//! SAM's `postprocess_masks` followed by the generator's thresholds, per mask, without holding
//! the upsampled logits: 256x256 logits -> bilinear to 1024x1024 -> the resized input's
//! `[:new_h, :new_w]` -> bilinear to the crop's size (PyTorch's float32 kernel, see
//! [`crate::resize::torch_bilinear_at`]), then the counts of logits > +offset and > -offset
//! (`calculate_stability_score`) and the mask of logits > threshold.
//!
//! Bilinear interpolation is a convex combination, so an output tile whose source cells all lie
//! clearly on one side of every threshold is decided without interpolating; only tiles near a
//! boundary are computed, exactly as PyTorch would compute them.

use super::bitmask::{words_per_row, BitMask, BitMaskBuilder};
use crate::resize::{lerp_fused, sam_input_size, torch_bilinear_at, torch_linear_taps, LinearTap};
use crate::segmenter::{LOW_RES_SIDE, SAM_INPUT_SIDE};

/// The first tiles' side, and the side below which an undecided region is computed.
const TILE: usize = 32;
const LEAF: usize = 4;

/// The interpolation tables of one crop, shared by all its masks.
pub struct CropUpsampler {
    crop_w: usize,
    crop_h: usize,
    /// 256 -> 1024 taps (only the first new_h / new_w are used).
    stage1_y: Vec<LinearTap>,
    stage1_x: Vec<LinearTap>,
    /// new_h -> crop_h and new_w -> crop_w taps.
    stage2_y: Vec<LinearTap>,
    stage2_x: Vec<LinearTap>,
}

/// One mask after upsampling: its thresholded pixels (in the full image frame) and its
/// stability counts.
pub struct Upsampled {
    pub mask: BitMask,
    /// Pixels with logit > threshold + offset (`intersections`).
    pub above_high: u64,
    /// Pixels with logit > threshold - offset (`unions`).
    pub above_low: u64,
}

impl CropUpsampler {
    pub fn new(crop_w: usize, crop_h: usize) -> Self {
        let (new_h, new_w) = sam_input_size(crop_h, crop_w, SAM_INPUT_SIDE);
        let stage1 = torch_linear_taps(LOW_RES_SIDE, SAM_INPUT_SIDE);
        Self {
            crop_w,
            crop_h,
            stage1_y: stage1[..new_h.min(SAM_INPUT_SIDE)].to_vec(),
            stage1_x: stage1[..new_w.min(SAM_INPUT_SIDE)].to_vec(),
            stage2_y: torch_linear_taps(new_h.max(1), crop_h),
            stage2_x: torch_linear_taps(new_w.max(1), crop_w),
        }
    }

    /// Upsamples `logits` (256x256) into the crop at (`x0`, `y0`) of an image `width x height`.
    pub fn upsample(
        &self,
        logits: &[f32],
        thresholds: Thresholds,
        x0: usize,
        y0: usize,
        width: usize,
        height: usize,
    ) -> Upsampled {
        let wpr = words_per_row(width);
        let mut work = Work {
            logits,
            thresholds,
            x0,
            wpr,
            rows: vec![0u64; self.crop_h * wpr],
            above_high: 0,
            above_low: 0,
            patch: Vec::new(),
        };
        for ya in (0..self.crop_h).step_by(TILE) {
            for xa in (0..self.crop_w).step_by(TILE) {
                self.region(
                    &mut work,
                    ya,
                    (ya + TILE).min(self.crop_h),
                    xa,
                    (xa + TILE).min(self.crop_w),
                );
            }
        }
        let mut builder = BitMaskBuilder::new(width, height);
        for y in 0..self.crop_h {
            builder.push_row(y0 + y, &work.rows[y * wpr..(y + 1) * wpr]);
        }
        Upsampled {
            mask: builder.finish(),
            above_high: work.above_high,
            above_low: work.above_low,
        }
    }

    /// Output rows `ya..yb` x columns `xa..xb`: decided from the low-res cells they read when
    /// those are all clearly on one side of each threshold, else split in four, down to leaves
    /// computed exactly.
    fn region(&self, work: &mut Work, ya: usize, yb: usize, xa: usize, xb: usize) {
        let (f1r_lo, f1r_hi) = (self.stage2_y[ya].i0, self.stage2_y[yb - 1].i1);
        let (f1c_lo, f1c_hi) = (self.stage2_x[xa].i0, self.stage2_x[xb - 1].i1);
        let rows = self.stage1_y[f1r_lo].i0..=self.stage1_y[f1r_hi].i1;
        let cols = self.stage1_x[f1c_lo].i0..=self.stage1_x[f1c_hi].i1;
        if let Some(decided) = decide(work.logits, rows, cols, work.thresholds) {
            let pixels = ((yb - ya) * (xb - xa)) as u64;
            work.above_high += pixels * u64::from(decided.high);
            work.above_low += pixels * u64::from(decided.low);
            if decided.mask {
                for y in ya..yb {
                    set_range(
                        &mut work.rows[y * work.wpr..(y + 1) * work.wpr],
                        work.x0 + xa,
                        work.x0 + xb,
                    );
                }
            }
            return;
        }
        let (h, w) = (yb - ya, xb - xa);
        if h > LEAF || w > LEAF {
            let ym = if h > LEAF { ya + h / 2 } else { yb };
            let xm = if w > LEAF { xa + w / 2 } else { xb };
            for (r0, r1) in [(ya, ym), (ym, yb)] {
                for (c0, c1) in [(xa, xm), (xm, xb)] {
                    if r0 < r1 && c0 < c1 {
                        self.region(work, r0, r1, c0, c1);
                    }
                }
            }
            return;
        }
        // A leaf: the first-stage values it reads, computed once each, then PyTorch's formula.
        let pc = f1c_hi - f1c_lo + 1;
        work.patch.clear();
        for r in f1r_lo..=f1r_hi {
            for c in f1c_lo..=f1c_hi {
                let v = torch_bilinear_at(
                    work.logits,
                    LOW_RES_SIDE,
                    &self.stage1_y[r],
                    &self.stage1_x[c],
                );
                work.patch.push(v);
            }
        }
        let t = work.thresholds;
        for y in ya..yb {
            let ty = &self.stage2_y[y];
            let (r0, r1) = ((ty.i0 - f1r_lo) * pc, (ty.i1 - f1r_lo) * pc);
            for x in xa..xb {
                let tx = &self.stage2_x[x];
                let (c0, c1) = (tx.i0 - f1c_lo, tx.i1 - f1c_lo);
                let p = &work.patch;
                let t0 = lerp_fused(p[r0 + c0], tx.w0, p[r0 + c1], tx.w1);
                let t1 = lerp_fused(p[r1 + c0], tx.w0, p[r1 + c1], tx.w1);
                let value = lerp_fused(t0, ty.w0, t1, ty.w1);
                work.above_high += u64::from(value > t.high);
                work.above_low += u64::from(value > t.low);
                if value > t.mask {
                    let gx = work.x0 + x;
                    work.rows[y * work.wpr + gx / 64] |= 1 << (gx % 64);
                }
            }
        }
    }
}

/// One mask's state while it is upsampled.
struct Work<'a> {
    logits: &'a [f32],
    thresholds: Thresholds,
    x0: usize,
    wpr: usize,
    /// The crop's rows, each the full image row's words.
    rows: Vec<u64>,
    above_high: u64,
    above_low: u64,
    patch: Vec<f32>,
}

/// The three cut-offs: the mask threshold and it plus and minus the stability offset, as
/// float32 (PyTorch compares a float32 tensor with a Python float in float32).
#[derive(Debug, Clone, Copy)]
pub struct Thresholds {
    pub mask: f32,
    pub high: f32,
    pub low: f32,
}

impl Thresholds {
    pub fn new(mask_threshold: f64, offset: f64) -> Self {
        Self {
            mask: mask_threshold as f32,
            high: (mask_threshold + offset) as f32,
            low: (mask_threshold - offset) as f32,
        }
    }
}

struct Decided {
    mask: bool,
    high: bool,
    low: bool,
}

/// Whether every value interpolated from the cells `rows x cols` is on a known side of each
/// threshold (with a margin far above float32 rounding of a convex combination).
fn decide(
    logits: &[f32],
    rows: std::ops::RangeInclusive<usize>,
    cols: std::ops::RangeInclusive<usize>,
    t: Thresholds,
) -> Option<Decided> {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for r in rows {
        for &v in &logits[r * LOW_RES_SIDE + cols.start()..=r * LOW_RES_SIDE + cols.end()] {
            if v.is_nan() {
                return None;
            }
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let margin = 1e-4 * (1.0 + lo.abs().max(hi.abs()));
    let side = |threshold: f32| -> Option<bool> {
        if lo > threshold + margin {
            Some(true)
        } else if hi < threshold - margin {
            Some(false)
        } else {
            None
        }
    };
    Some(Decided {
        mask: side(t.mask)?,
        high: side(t.high)?,
        low: side(t.low)?,
    })
}

/// Sets bits `from..to` of a row of words.
fn set_range(row: &mut [u64], from: usize, to: usize) {
    let mut x = from;
    while x < to {
        let (word, bit) = (x / 64, x % 64);
        let span = (64 - bit).min(to - x);
        let bits = if span == 64 {
            u64::MAX
        } else {
            ((1u64 << span) - 1) << bit
        };
        row[word] |= bits;
        x += span;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::resize::torch_bilinear;

    /// The tiled path against the plain one (two full `torch_bilinear` passes).
    #[test]
    fn tiles_equal_the_full_computation() {
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as f32 / (1u64 << 31) as f32) * 2.0 - 1.0
        };
        // Smooth blobs with sharp and flat regions, like SAM logits.
        let mut logits = vec![0f32; 256 * 256];
        let centres: Vec<(f32, f32, f32)> = (0..6)
            .map(|_| {
                (
                    next() * 128.0 + 128.0,
                    next() * 128.0 + 128.0,
                    next() * 60.0 + 70.0,
                )
            })
            .collect();
        for i in 0..256 {
            for j in 0..256 {
                let mut v = -12.0f32;
                for &(cx, cy, r) in &centres {
                    let d = ((i as f32 - cy).powi(2) + (j as f32 - cx).powi(2)).sqrt();
                    v = v.max((r - d) * 0.3);
                }
                logits[i * 256 + j] = v + next() * 0.01;
            }
        }
        let t = Thresholds::new(0.0, 1.0);
        for &(w, h) in &[(300usize, 200usize), (97, 151), (1440, 1080), (760, 580)] {
            let (x0, y0, width, height) = (5, 3, w + 11, h + 4);
            let up = CropUpsampler::new(w, h);
            let got = up.upsample(&logits, t, x0, y0, width, height);
            let (nh, nw) = sam_input_size(h, w, 1024);
            let full = torch_bilinear(&logits, 256, 256, 1024, 1024);
            let cropped: Vec<f32> = (0..nh)
                .flat_map(|y| full[y * 1024..y * 1024 + nw].to_vec())
                .collect();
            let out = torch_bilinear(&cropped, nh, nw, h, w);
            let high = out.iter().filter(|&&v| v > 1.0).count() as u64;
            let low = out.iter().filter(|&&v| v > -1.0).count() as u64;
            assert_eq!((got.above_high, got.above_low), (high, low), "{w}x{h}");
            let mut expected = vec![false; width * height];
            for y in 0..h {
                for x in 0..w {
                    expected[(y + y0) * width + x + x0] = out[y * w + x] > 0.0;
                }
            }
            assert_eq!(
                got.mask,
                BitMask::from_bools(width, height, &expected),
                "{w}x{h}"
            );
            assert!(got.mask.area() > 0);
        }
    }
}
