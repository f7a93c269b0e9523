//! The resampling filters the references use, each reproduced to the byte (or, for PyTorch's
//! float kernel, to its float32 arithmetic):
//!
//! - [`pil_bilinear`]: Pillow's `Image.resize(.., BILINEAR)` (libImaging/Resample.c), what SAM's
//!   `ResizeLongestSide.apply_image` runs through torchvision's PIL path;
//! - [`cv2_linear`]: OpenCV's `cv2.resize(.., INTER_LINEAR)` on 8-bit images (imgproc/resize.cpp),
//!   what LangSplat's crops go through;
//! - [`torch_bilinear`]: `F.interpolate(mode="bilinear", align_corners=False)` on float32, what
//!   SAM's `postprocess_masks` runs twice on the mask logits.

use crate::RgbImage;

/// SAM's `ResizeLongestSide.get_preprocess_shape`: the `(new_h, new_w)` with the longest side
/// `long_side`, each rounded as `int(x * scale + 0.5)` in double precision.
pub fn sam_input_size(height: usize, width: usize, long_side: usize) -> (usize, usize) {
    let scale = long_side as f64 / height.max(width).max(1) as f64;
    let new_h = (height as f64 * scale + 0.5) as usize;
    let new_w = (width as f64 * scale + 0.5) as usize;
    (new_h, new_w)
}

// ---------------------------------------------------------------------------------------------
// Pillow

/// Pillow's fixed-point precision for 8-bit resampling (`PRECISION_BITS = 32 - 8 - 2`).
const PIL_PRECISION_BITS: u32 = 22;

/// One output pixel's taps along an axis: the first input index and its integer weights.
struct PilTaps {
    first: usize,
    weights: Vec<i32>,
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc` for the triangle filter (support 1,
/// widened by the downscale factor: Pillow always antialiases).
fn pil_coefficients(in_size: usize, out_size: usize) -> Vec<PilTaps> {
    let scale = in_size as f64 / out_size as f64;
    let filter_scale = scale.max(1.0);
    let support = filter_scale;
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let inverse = 1.0 / filter_scale;
            // Pillow rounds the window ends with `(int)(x + 0.5)` (truncation toward zero).
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64)
                .min(in_size as i64)
                .max(xmin as i64) as usize;
            let raw: Vec<f64> = (xmin..xmax)
                .map(|x| {
                    let t = ((x as f64 - center + 0.5) * inverse).abs();
                    if t < 1.0 {
                        1.0 - t
                    } else {
                        0.0
                    }
                })
                .collect();
            let total: f64 = raw.iter().sum();
            let weights = raw
                .iter()
                .map(|&w| {
                    let w = if total != 0.0 { w / total } else { w };
                    let fixed = w * f64::from(1u32 << PIL_PRECISION_BITS);
                    if w < 0.0 {
                        (-0.5 + fixed) as i32
                    } else {
                        (0.5 + fixed) as i32
                    }
                })
                .collect();
            PilTaps {
                first: xmin,
                weights,
            }
        })
        .collect()
}

/// Pillow's `clip8`: the accumulator (with its rounding half already added) back to a byte.
fn pil_clip8(acc: i64) -> u8 {
    if acc >= (1i64 << PIL_PRECISION_BITS << 8) {
        255
    } else if acc <= 0 {
        0
    } else {
        (acc >> PIL_PRECISION_BITS) as u8
    }
}

/// Pillow's horizontal pass over rows `first_row..first_row + rows` of `image`.
fn pil_horizontal(image: &RgbImage, width: usize, first_row: usize, rows: usize) -> RgbImage {
    let half = 1i64 << (PIL_PRECISION_BITS - 1);
    let taps = pil_coefficients(image.width, width);
    let mut out = vec![0u8; width * rows * 3];
    for y in 0..rows {
        let row =
            &image.data[(first_row + y) * image.width * 3..(first_row + y + 1) * image.width * 3];
        for (xx, tap) in taps.iter().enumerate() {
            for c in 0..3 {
                let mut acc = half;
                for (k, &w) in tap.weights.iter().enumerate() {
                    acc += i64::from(row[(tap.first + k) * 3 + c]) * i64::from(w);
                }
                out[(y * width + xx) * 3 + c] = pil_clip8(acc);
            }
        }
    }
    RgbImage {
        width,
        height: rows,
        data: out,
    }
}

/// Pillow's vertical pass with taps whose first rows are relative to `image`'s first row.
fn pil_vertical(image: &RgbImage, taps: &[PilTaps], row_shift: usize) -> RgbImage {
    let half = 1i64 << (PIL_PRECISION_BITS - 1);
    let stride = image.width * 3;
    let mut out = vec![0u8; stride * taps.len()];
    for (yy, tap) in taps.iter().enumerate() {
        for i in 0..stride {
            let mut acc = half;
            for (k, &w) in tap.weights.iter().enumerate() {
                acc +=
                    i64::from(image.data[(tap.first - row_shift + k) * stride + i]) * i64::from(w);
            }
            out[yy * stride + i] = pil_clip8(acc);
        }
    }
    RgbImage {
        width: image.width,
        height: taps.len(),
        data: out,
    }
}

/// Pillow's `Image.resize((width, height), Image.BILINEAR)` on RGB, as `ImagingResampleInner`
/// runs it: two separable passes, each rounded to bytes and skipped when its axis keeps its
/// size; horizontal first (over only the rows the vertical pass reads) unless the height shrinks
/// by more than twice what the width does.
pub fn pil_bilinear(image: &RgbImage, width: usize, height: usize) -> RgbImage {
    if width == image.width && height == image.height {
        return image.clone();
    }
    if width == 0 || height == 0 || image.width == 0 || image.height == 0 {
        return RgbImage {
            width,
            height,
            data: vec![0; width * height * 3],
        };
    }
    let need_horizontal = width != image.width;
    let need_vertical = height != image.height;
    let (in_w, in_h) = (image.width as i64, image.height as i64);
    let horizontal_first =
        !(in_h - height as i64 > 0 && in_h - height as i64 > (in_w - width as i64) * 2);
    let vertical_taps = pil_coefficients(image.height, height);
    if horizontal_first {
        let (first, last) = match (vertical_taps.first(), vertical_taps.last()) {
            (Some(a), Some(b)) => (a.first, b.first + b.weights.len()),
            _ => (0, image.height),
        };
        let temp = if need_horizontal {
            pil_horizontal(image, width, first, last - first)
        } else {
            return pil_vertical(image, &vertical_taps, 0);
        };
        if need_vertical {
            pil_vertical(&temp, &vertical_taps, first)
        } else {
            temp
        }
    } else {
        let temp = pil_vertical(image, &vertical_taps, 0);
        if need_horizontal {
            pil_horizontal(&temp, width, 0, temp.height)
        } else {
            temp
        }
    }
}

// ---------------------------------------------------------------------------------------------
// OpenCV

/// OpenCV's `INTER_RESIZE_COEF_BITS`: linear weights are shorts scaled by 2^11.
const CV_COEF_BITS: u32 = 11;
const CV_COEF_SCALE: f32 = (1 << CV_COEF_BITS) as f32;

/// One axis of OpenCV's linear table: the first source index and its two short weights.
fn cv_axis(src: usize, dst: usize, clamp_weights: bool) -> Vec<(usize, usize, [i32; 2])> {
    // cv::resize: inv_scale = dst / src, then hal::resize's scale = 1 / inv_scale.
    let scale = 1.0 / (dst as f64 / src as f64);
    (0..dst)
        .map(|d| {
            let mut f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut s = f.floor() as i64;
            f -= s as f32;
            let (s0, s1);
            if clamp_weights {
                // The horizontal table: out-of-range taps become one full-weight tap.
                if s < 0 {
                    f = 0.0;
                    s = 0;
                }
                if s + 1 >= src as i64 {
                    f = 0.0;
                    s = src as i64 - 1;
                }
                s0 = s as usize;
                s1 = (s as usize + 1).min(src - 1);
            } else {
                // The vertical table keeps its weights and clamps the rows it reads.
                s0 = s.clamp(0, src as i64 - 1) as usize;
                s1 = (s + 1).clamp(0, src as i64 - 1) as usize;
            }
            // saturate_cast<short>(x * 2048): round half to even (cvRound).
            let w0 = ((1.0 - f) * CV_COEF_SCALE).round_ties_even() as i32;
            let w1 = (f * CV_COEF_SCALE).round_ties_even() as i32;
            (s0, s1, [w0, w1])
        })
        .collect()
}

/// OpenCV's 2x2 box average (`INTER_AREA`'s fast path), which `cv2.resize` uses instead of
/// INTER_LINEAR when both axes shrink by exactly 2.
fn cv_area_half(image: &RgbImage, width: usize, height: usize) -> RgbImage {
    let mut out = vec![0u8; width * height * 3];
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                let at =
                    |yy: usize, xx: usize| u32::from(image.data[(yy * image.width + xx) * 3 + c]);
                let sum = at(2 * y, 2 * x)
                    + at(2 * y, 2 * x + 1)
                    + at(2 * y + 1, 2 * x)
                    + at(2 * y + 1, 2 * x + 1);
                out[(y * width + x) * 3 + c] = ((sum + 2) >> 2) as u8;
            }
        }
    }
    RgbImage {
        width,
        height,
        data: out,
    }
}

/// OpenCV's `cv2.resize(image, (width, height))` (INTER_LINEAR) on 8-bit RGB: half-pixel
/// centres, weights as shorts scaled by 2^11, the horizontal pass kept as ints, the vertical pass
/// as OpenCV's `VResizeLinear<uchar>` rounds it, borders clamped.
pub fn cv2_linear(image: &RgbImage, width: usize, height: usize) -> RgbImage {
    if width == image.width && height == image.height {
        return image.clone();
    }
    if width == 0 || height == 0 || image.width == 0 || image.height == 0 {
        return RgbImage {
            width,
            height,
            data: vec![0; width * height * 3],
        };
    }
    if image.width == 2 * width && image.height == 2 * height {
        return cv_area_half(image, width, height);
    }
    let xs = cv_axis(image.width, width, true);
    let ys = cv_axis(image.height, height, false);
    let horizontal_row = |y: usize| -> Vec<i32> {
        let row = &image.data[y * image.width * 3..(y + 1) * image.width * 3];
        let mut out = Vec::with_capacity(width * 3);
        for &(s0, s1, [w0, w1]) in &xs {
            for c in 0..3 {
                out.push(i32::from(row[s0 * 3 + c]) * w0 + i32::from(row[s1 * 3 + c]) * w1);
            }
        }
        out
    };
    let rows: Vec<Vec<i32>> = (0..image.height).map(horizontal_row).collect();
    let mut out = vec![0u8; width * height * 3];
    for (dy, &(r0, r1, [b0, b1])) in ys.iter().enumerate() {
        let (row0, row1) = (&rows[r0], &rows[r1]);
        for i in 0..width * 3 {
            // VResizeLinear<uchar, int, short, ..>: each product of (S >> 4) and the weight
            // shifted down 16, summed, then rounded down 2 more bits.
            let v = ((b0 * (row0[i] >> 4)) >> 16) + ((b1 * (row1[i] >> 4)) >> 16) + 2;
            out[dy * width * 3 + i] = (v >> 2).clamp(0, 255) as u8;
        }
    }
    RgbImage {
        width,
        height,
        data: out,
    }
}

// ---------------------------------------------------------------------------------------------
// PyTorch

/// One output index of PyTorch's linear interpolation (align_corners=False): the two source
/// indices and their float32 weights, as `compute_source_index_and_lambda` makes them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearTap {
    pub i0: usize,
    pub i1: usize,
    pub w0: f32,
    pub w1: f32,
}

/// PyTorch's per-axis table for `align_corners=False` with no explicit scale factor.
pub fn torch_linear_taps(src: usize, dst: usize) -> Vec<LinearTap> {
    // area_pixel_compute_scale: static_cast<float>(input_size) / output_size.
    let scale = src as f32 / dst as f32;
    (0..dst)
        .map(|d| {
            let real = scale * (d as f32 + 0.5) - 0.5;
            let real = if real < 0.0 { 0.0 } else { real };
            let i0 = (real.floor() as usize).min(src - 1);
            let w1 = (real - i0 as f32).clamp(0.0, 1.0);
            let i1 = if i0 < src - 1 { i0 + 1 } else { i0 };
            LinearTap {
                i0,
                i1,
                w0: 1.0 - w1,
                w1,
            }
        })
        .collect()
}

/// One output value of PyTorch's 2-D linear kernel: the row weights outside the column weights,
/// `h0 * (w0 * a + w1 * b) + h1 * (w0 * c + w1 * d)` in float32, each `x * w0 + y * w1` fused as
/// PyTorch's AVX2 build compiles it (`fma(x, w0, y * w1)`): bit-identical to torch 2.5.1 when
/// upscaling (SAM's 256 -> 1024 step) or shrinking only the height; when the width shrinks and
/// the height changes too, PyTorch's separable kernel rounds differently (within 1e-5 here).
#[inline]
pub fn torch_bilinear_at(src: &[f32], src_w: usize, ty: &LinearTap, tx: &LinearTap) -> f32 {
    let r0 = ty.i0 * src_w;
    let r1 = ty.i1 * src_w;
    let t0 = lerp_fused(src[r0 + tx.i0], tx.w0, src[r0 + tx.i1], tx.w1);
    let t1 = lerp_fused(src[r1 + tx.i0], tx.w0, src[r1 + tx.i1], tx.w1);
    lerp_fused(t0, ty.w0, t1, ty.w1)
}

/// `fma(a, wa, b * wb)` in float32, the fused multiply-add done in float64 (the product of two
/// floats is exact there; `f32::mul_add` is a slow libm call without a target feature, and
/// `unsafe` target-feature code is not allowed here). The double rounding differs from a true
/// fused operation only when the float64 sum lands on a float32 halfway point (about 1 in 2^29).
#[inline]
pub fn lerp_fused(a: f32, wa: f32, b: f32, wb: f32) -> f32 {
    (f64::from(a) * f64::from(wa) + f64::from(b * wb)) as f32
}

/// `F.interpolate(x[None, None], (dst_h, dst_w), mode="bilinear", align_corners=False)` on one
/// float32 channel, row-major.
pub fn torch_bilinear(
    src: &[f32],
    src_h: usize,
    src_w: usize,
    dst_h: usize,
    dst_w: usize,
) -> Vec<f32> {
    if src_h == 0 || src_w == 0 || src.len() < src_h * src_w {
        return vec![0.0; dst_h * dst_w];
    }
    let ys = torch_linear_taps(src_h, dst_h);
    let xs = torch_linear_taps(src_w, dst_w);
    let mut out = Vec::with_capacity(dst_h * dst_w);
    for ty in &ys {
        for tx in &xs {
            out.push(torch_bilinear_at(src, src_w, ty, tx));
        }
    }
    out
}

#[cfg(test)]
mod tests;
