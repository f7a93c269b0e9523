//! One photo → its language features: LangSplat's `sam_encoder` + `_embed_clip_sam_tiles` for
//! one image (resolution, masks, mask NMS, seg maps, one CLIP feature per mask).

use std::time::Instant;

use crate::crops::clip_input;
use crate::levels::{masks_update, seg_maps, MaskNmsParams};
use crate::masks::{generate, GeneratorParams, GeneratorProgress, Levels};
use crate::models::ClipImageTower;
use crate::{PreprocessError, PromptSegmenter, RgbImage};

/// The side of CLIP's input crops.
pub const CLIP_SIDE: usize = 224;

/// One photo's result, ready to write as `<name>_s.npy` and `<name>_f.npy`.
#[derive(Debug, Clone)]
pub struct ImageFeatures {
    pub width: usize,
    pub height: usize,
    /// `4 × height × width` global mask ids (default, s, m, l), -1 background.
    pub seg: Vec<i32>,
    /// `masks × dim`, L2-normalised and rounded to float16 as LangSplat stores them.
    pub features: Vec<f32>,
    pub dim: usize,
    /// Masks per level (default, s, m, l) after LangSplat's mask NMS.
    pub masks_per_level: [usize; 4],
    pub timings: ImageTimings,
}

/// Where one photo's time went, in seconds.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ImageTimings {
    /// SAM: embedding, prompts and the automatic mask generator's post-processing.
    pub masks: f64,
    /// LangSplat's mask NMS and the seg maps.
    pub update: f64,
    /// The crops and the CLIP image tower.
    pub clip: f64,
}

/// Which levels to keep; a level not kept is written empty (all -1, no feature rows).
pub type LevelMask = [bool; 4];

/// Segments `image` (already at its target resolution) and embeds every mask.
pub fn preprocess_image(
    image: &RgbImage,
    sam: &mut dyn PromptSegmenter,
    clip: &mut ClipImageTower,
    generator: &GeneratorParams,
    levels: LevelMask,
    on_progress: &mut dyn FnMut(GeneratorProgress),
) -> Result<ImageFeatures, PreprocessError> {
    let t0 = Instant::now();
    let generated = generate(image, sam, generator, on_progress)?;
    let t1 = Instant::now();
    let mut updated = masks_update(&generated, &MaskNmsParams::default());
    for (level, keep) in updated.levels.iter_mut().zip(levels) {
        if !keep {
            level.clear();
        }
    }
    let seg = seg_maps(&updated, image.height, image.width);
    let t2 = Instant::now();
    let (features, dim) = embed_masks(image, &updated, clip)?;
    let t3 = Instant::now();
    Ok(ImageFeatures {
        width: image.width,
        height: image.height,
        seg,
        features,
        dim,
        masks_per_level: updated.levels.each_ref().map(Vec::len),
        timings: ImageTimings {
            masks: (t1 - t0).as_secs_f64(),
            update: (t2 - t1).as_secs_f64(),
            clip: (t3 - t2).as_secs_f64(),
        },
    })
}

/// How many crops go through the image tower at once: bounds the input batch (`32 × 3 × 224²`
/// float32 = 19 MB).
const CLIP_BATCH: usize = 32;

/// One feature per mask, levels in order (default, s, m, l), as LangSplat concatenates them:
/// L2-normalised, then rounded to float16 (LangSplat keeps `clip_embed.half()`; its `_f.npy`
/// holds those values as float32).
pub fn embed_masks(
    image: &RgbImage,
    levels: &Levels,
    clip: &mut ClipImageTower,
) -> Result<(Vec<f32>, usize), PreprocessError> {
    let records: Vec<_> = levels.levels.iter().flatten().collect();
    let dim = clip.dim();
    let mut features = Vec::with_capacity(records.len() * dim);
    for chunk in records.chunks(CLIP_BATCH) {
        // The crops are independent: build them in parallel, then one batched run.
        let pixels: Vec<f32> = {
            use rayon::prelude::*;
            let crops: Vec<Vec<f32>> = chunk
                .par_iter()
                .map(|r| clip_input(image, r, CLIP_SIDE))
                .collect();
            crops.concat()
        };
        let embedded = clip.embed(&pixels, chunk.len())?;
        features.extend(embedded.into_iter().map(round_to_f16));
    }
    Ok((features, dim))
}

/// `torch.Tensor.half()` then back to float32: round to nearest even at float16's precision.
fn round_to_f16(v: f32) -> f32 {
    half::f16::from_f32(v).to_f32()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_are_rounded_as_pytorch_half_rounds() {
        // 1/3 in float16 is 0.333251953125; the nearest-even tie at 1 + 2^-11 rounds down.
        assert_eq!(round_to_f16(1.0 / 3.0), 0.333_251_95);
        assert_eq!(round_to_f16(1.0 + f32::powi(2.0, -11)), 1.0);
        assert_eq!(round_to_f16(-0.5), -0.5);
    }
}
