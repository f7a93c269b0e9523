//! The CLIP input of one mask, as LangSplat's `mask2segmap` + `OpenCLIPNetwork.process` make
//! it: `get_seg_img` (pixels outside the mask zeroed, the crop `image[y:y+h, x:x+w]` of the
//! record's xywh box truncated to int32 — the box's width is max - min, so the last row and
//! column of the mask fall outside), `pad_img` (square, centred with `(h - w) // 2`),
//! `cv2.resize` to 224 (INTER_LINEAR), `/ 255` in float32, then torchvision's `Resize((224, 224))`
//! (a no-op on a 224x224 tensor in torchvision 0.20: `resize` returns the input when the size
//! already matches) and `Normalize` with CLIP's mean and std. The float16 cast LangSplat applies
//! next (`process(input).half()`) belongs to the CLIP runner.

use crate::masks::MaskRecord;
use crate::resize::cv2_linear;
use crate::RgbImage;

/// OpenCLIP's image mean and std (LangSplat's `Normalize`), written as LangSplat writes them
/// (torchvision makes float32 tensors of them).
#[allow(clippy::excessive_precision)]
pub const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
#[allow(clippy::excessive_precision)]
pub const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_58, 0.275_777_11];

/// The padded square crop of `record` before resizing (`pad_img(get_seg_img(..))`), RGB.
pub fn padded_segment(image: &RgbImage, record: &MaskRecord) -> RgbImage {
    // np.int32 truncates toward zero; boxes are non-negative integers here anyway.
    let [bx, by, bw, bh] = record.bbox.map(|v| v.max(0.0) as usize);
    let x1 = (bx + bw).min(image.width);
    let y1 = (by + bh).min(image.height);
    let (x0, y0) = (bx.min(x1), by.min(y1));
    let (w, h) = (x1 - x0, y1 - y0);
    let side = w.max(h);
    let mut pad = vec![0u8; side * side * 3];
    let (dx, dy) = if h > w {
        ((h - w) / 2, 0)
    } else {
        (0, (w - h) / 2)
    };
    for y in 0..h {
        for x in 0..w {
            let (ix, iy) = (x0 + x, y0 + y);
            if record.mask.contains(ix, iy) {
                let src = (iy * image.width + ix) * 3;
                let dst = ((y + dy) * side + x + dx) * 3;
                pad[dst..dst + 3].copy_from_slice(&image.data[src..src + 3]);
            }
        }
    }
    RgbImage {
        width: side,
        height: side,
        data: pad,
    }
}

/// `side x side` CHW float32, normalised: what LangSplat feeds CLIP's image tower for `record`.
///
/// A box with no area (a mask one pixel wide and tall: LangSplat's `cv2.resize` raises on the
/// empty crop) gives the all-black crop's input; a box one pixel wide or tall gives what
/// LangSplat gives, the black square of the other side (the mask's one row or column is cut off).
pub fn clip_input(image: &RgbImage, record: &MaskRecord, side: usize) -> Vec<f32> {
    let padded = padded_segment(image, record);
    let resized = if padded.width == 0 {
        RgbImage {
            width: side,
            height: side,
            data: vec![0; side * side * 3],
        }
    } else {
        cv2_linear(&padded, side, side)
    };
    let plane = side * side;
    let mut out = vec![0f32; 3 * plane];
    for (i, px) in resized.data.chunks_exact(3).enumerate() {
        for c in 0..3 {
            let v = f32::from(px[c]) / 255.0;
            out[c * plane + i] = (v - CLIP_MEAN[c]) / CLIP_STD[c];
        }
    }
    out
}

#[cfg(test)]
mod tests;
