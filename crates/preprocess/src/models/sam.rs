//! SAM's image encoder and prompt decoder in ONNX Runtime, as a [`PromptSegmenter`]: what
//! `SamPredictor.set_image` and `predict_torch(..., multimask_output=True)` compute, up to the
//! low-resolution logits (the mask generator upsamples them itself).

use std::borrow::Cow;
use std::path::Path;
use std::sync::Arc;

use ort::session::SessionInputValue;
use ort::value::{Tensor, TensorRef};
use parking_lot::Mutex;

use super::backend::{Backend, CPU_PROVIDER};
use super::sam_sessions::{open_decoder, open_encoder, Decoder, Encoder};
use super::sam_spec::{SamInterface, SamSpec};
use super::signature::mismatch;
use crate::resize::{pil_bilinear, sam_input_size};
use crate::segmenter::{LowResMasks, PromptSegmenter, LOW_RES_SIDE};
use crate::{PreprocessError, RgbImage};

/// The current image's embedding, `[1, C, H, W]`.
struct Embedding {
    dims: [usize; 4],
    values: Vec<f32>,
}

/// A SAM encoder/decoder pair ([`SamSpec`]) on ONNX Runtime. Runs of each session are
/// serialised; [`share`](Self::share) gives another handle on the same sessions with its own
/// image, so one image's encoder run can overlap another's decoder runs.
pub struct SamOnnx {
    spec: Arc<SamSpec>,
    encoder: Arc<Mutex<Encoder>>,
    /// One session, or for a one-prompt decoder on the CPU a pool of one-thread sessions
    /// (one per core) that decode a batch's prompts in parallel.
    decoders: Arc<Vec<Mutex<Decoder>>>,
    encoder_provider: &'static str,
    decoder_provider: &'static str,
    embedding: Option<Embedding>,
}

impl std::fmt::Debug for SamOnnx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SamOnnx")
            .field("spec", &self.spec)
            .field("encoder_provider", &self.encoder_provider)
            .field("decoder_provider", &self.decoder_provider)
            .finish_non_exhaustive()
    }
}

impl SamOnnx {
    /// Opens both models on `backend`, refusing (naming the tensor) a model whose inputs or
    /// outputs are not what `spec.interface` needs.
    pub fn open(spec: &SamSpec, backend: Backend) -> Result<Self, PreprocessError> {
        for (file, role) in [
            (&spec.encoder, "SAM encoder"),
            (&spec.decoder, "SAM decoder"),
        ] {
            if !file.is_file() {
                return Err(mismatch(file, format!("{role} not found")));
            }
        }
        let encoder = open_encoder(&spec.encoder, spec.input_side, backend)?;
        let (decoder, embed_dims) = open_decoder(spec, backend, None)?;
        let encoder_dims = encoder
            .session
            .outputs()
            .iter()
            .find(|o| o.name() == encoder.output)
            .and_then(super::signature::tensor_dims)
            .map(|(_, d)| d)
            .unwrap_or_default();
        for (axis, (&e, &d)) in encoder_dims.iter().zip(&embed_dims).enumerate().skip(1) {
            if e > 0 && d > 0 && e != d {
                return Err(mismatch(
                    &spec.decoder,
                    format!(
                        "its image_embeddings axis {axis} is {d} but the encoder {} gives {e}",
                        spec.encoder.display()
                    ),
                ));
            }
        }
        let decoder_provider = decoder.provider;
        let decoders = if decoder.batch == 1 && decoder_provider == CPU_PROVIDER {
            decoder_pool(spec, backend)?
        } else {
            vec![Mutex::new(decoder)]
        };
        Ok(Self {
            spec: Arc::new(spec.clone()),
            encoder_provider: encoder.provider,
            decoder_provider,
            encoder: Arc::new(Mutex::new(encoder)),
            decoders: Arc::new(decoders),
            embedding: None,
        })
    }

    /// Another handle on the same sessions, with no image set.
    pub fn share(&self) -> Self {
        Self {
            spec: self.spec.clone(),
            encoder: self.encoder.clone(),
            decoders: self.decoders.clone(),
            encoder_provider: self.encoder_provider,
            decoder_provider: self.decoder_provider,
            embedding: None,
        }
    }

    pub fn spec(&self) -> &SamSpec {
        &self.spec
    }

    /// The provider the encoder runs on (`CPUExecutionProvider` or `CUDAExecutionProvider`).
    pub fn execution_provider(&self) -> &'static str {
        self.encoder_provider
    }

    /// The provider the decoder runs on (the same as the encoder's unless `Auto` found CUDA
    /// for one and not the other).
    pub fn decoder_execution_provider(&self) -> &'static str {
        self.decoder_provider
    }

    /// SAM's encoder input for `image`, `[1, 3, side, side]`: the longest side resized to
    /// `side` with PIL's bilinear filter (`ResizeLongestSide.apply_image`), `(x - mean) / std`
    /// per channel in float32 (`Sam.preprocess`), zero-padded bottom and right.
    pub fn encoder_input(&self, image: &RgbImage) -> Result<Vec<f32>, PreprocessError> {
        if image.width == 0 || image.height == 0 {
            return Err(PreprocessError::Invalid(format!(
                "SAM cannot embed an empty {}x{} image",
                image.width, image.height
            )));
        }
        let side = self.spec.input_side;
        let (new_h, new_w) = sam_input_size(image.height, image.width, side);
        let resized = pil_bilinear(image, new_w, new_h);
        let (mean, std) = (self.spec.pixel_mean, self.spec.pixel_std);
        let mut input = vec![0f32; 3 * side * side];
        for (c, plane) in input.chunks_exact_mut(side * side).enumerate() {
            for y in 0..resized.height.min(side) {
                let row = &resized.data[y * resized.width * 3..(y + 1) * resized.width * 3];
                for (x, px) in row.chunks_exact(3).take(side).enumerate() {
                    plane[y * side + x] = (f32::from(px[c]) - mean[c]) / std[c];
                }
            }
        }
        Ok(input)
    }

    /// Runs the encoder on an input made by [`encoder_input`](Self::encoder_input) and keeps
    /// the embedding for [`decode`](PromptSegmenter::decode).
    pub fn set_encoder_input(&mut self, input: Vec<f32>) -> Result<(), PreprocessError> {
        let side = self.spec.input_side;
        if input.len() != 3 * side * side {
            return Err(PreprocessError::Invalid(format!(
                "a SAM encoder input is 3x{side}x{side} floats, got {}",
                input.len()
            )));
        }
        self.embedding = None;
        let spec = self.spec.clone();
        let run_err = |e: ort::Error| inference_err(&spec.encoder, e.to_string());
        let tensor = Tensor::from_array(([1usize, 3, side, side], input)).map_err(run_err)?;
        let embedding = {
            let mut encoder = self.encoder.lock();
            let Encoder {
                session,
                input: input_name,
                output,
                ..
            } = &mut *encoder;
            let outputs = session
                .run(ort::inputs![input_name.as_str() => tensor])
                .map_err(run_err)?;
            let (shape, values) = outputs[output.as_str()]
                .try_extract_tensor::<f32>()
                .map_err(run_err)?;
            let dims: Vec<usize> = shape.iter().map(|&d| d.max(0) as usize).collect();
            match dims.as_slice() {
                &[1, c, h, w] if c > 0 && c * h * w == values.len() => Embedding {
                    dims: [1, c, h, w],
                    values: values.to_vec(),
                },
                _ => {
                    return Err(inference_err(
                        &spec.encoder,
                        format!("{output} has shape {shape}, expected [1, C, H, W]"),
                    ))
                }
            }
        };
        self.embedding = Some(embedding);
        Ok(())
    }

    /// Sets the current image's embedding directly (one computed earlier, or a reference's),
    /// `[1, C, H, W]` row-major.
    pub fn set_embedding(
        &mut self,
        dims: [usize; 4],
        values: Vec<f32>,
    ) -> Result<(), PreprocessError> {
        let [one, c, h, w] = dims;
        if one != 1 || c * h * w == 0 || c * h * w != values.len() {
            return Err(PreprocessError::Invalid(format!(
                "an embedding of shape {dims:?} cannot hold {} values",
                values.len()
            )));
        }
        self.embedding = Some(Embedding { dims, values });
        Ok(())
    }

    /// The current image's embedding `[1, C, H, W]` and its values, if an image is set.
    pub fn embedding(&self) -> Option<([usize; 4], &[f32])> {
        self.embedding
            .as_ref()
            .map(|e| (e.dims, e.values.as_slice()))
    }

    /// Decodes `points` (one prompt each) into `out`.
    fn decode_chunk(
        &self,
        decoder: &Mutex<Decoder>,
        embedding: &Embedding,
        points: &[[f32; 2]],
        out: &mut LowResMasks,
    ) -> Result<(), PreprocessError> {
        let spec = &self.spec;
        let run_err = |e: ort::Error| inference_err(&spec.decoder, e.to_string());
        let b = points.len();
        // Each prompt is its point plus SAM's padding point (0, 0) labelled -1, which
        // `SamPredictor._embed_points` adds when no box is given.
        let coords: Vec<f32> = points.iter().flat_map(|p| [p[0], p[1], 0.0, 0.0]).collect();
        let labels: Vec<f32> = points.iter().flat_map(|_| [1.0, -1.0]).collect();
        let mut decoder = decoder.lock();
        let Decoder {
            session, zero_mask, ..
        } = &mut *decoder;
        let mut inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = vec![
            (
                "image_embeddings".into(),
                TensorRef::from_array_view((embedding.dims, embedding.values.as_slice()))
                    .map_err(run_err)?
                    .into(),
            ),
            (
                "point_coords".into(),
                Tensor::from_array(([b, 2, 2], coords))
                    .map_err(run_err)?
                    .into(),
            ),
            (
                "point_labels".into(),
                Tensor::from_array(([b, 2], labels))
                    .map_err(run_err)?
                    .into(),
            ),
        ];
        if spec.interface == SamInterface::SamOnnx {
            let side = LOW_RES_SIDE;
            inputs.push((
                "mask_input".into(),
                TensorRef::from_array_view(([1usize, 1, side, side], zero_mask.as_slice()))
                    .map_err(run_err)?
                    .into(),
            ));
            inputs.push((
                "has_mask_input".into(),
                Tensor::from_array(([1usize], vec![0f32]))
                    .map_err(run_err)?
                    .into(),
            ));
            // Only the full-size `masks` output depends on this: the smallest image keeps that
            // output (which is not used) cheap; `low_res_masks` and `iou_predictions` are the
            // same for any size.
            inputs.push((
                "orig_im_size".into(),
                Tensor::from_array(([2usize], vec![1f32, 1.0]))
                    .map_err(run_err)?
                    .into(),
            ));
        }
        let outputs = session.run(inputs).map_err(run_err)?;
        let (iou_shape, iou) = outputs["iou_predictions"]
            .try_extract_tensor::<f32>()
            .map_err(run_err)?;
        let (mask_shape, logits) = outputs["low_res_masks"]
            .try_extract_tensor::<f32>()
            .map_err(run_err)?;
        let plane = LOW_RES_SIDE * LOW_RES_SIDE;
        let m = match (&iou_shape[..], &mask_shape[..]) {
            (&[ib, im], &[lb, lm, h, w])
                if ib == b as i64
                    && lb == b as i64
                    && im == lm
                    && im > 0
                    && h == LOW_RES_SIDE as i64
                    && w == LOW_RES_SIDE as i64 =>
            {
                im as usize
            }
            _ => {
                return Err(inference_err(
                    &spec.decoder,
                    format!(
                        "for {b} prompts it gave iou_predictions {iou_shape} and low_res_masks \
                         {mask_shape}; expected [{b}, M] and [{b}, M, {LOW_RES_SIDE}, {LOW_RES_SIDE}]"
                    ),
                ))
            }
        };
        let per = spec.masks_per_prompt;
        // An official export with return_single_mask=False gives SAM's single-mask output
        // first; SAM's multimask output is masks 1..4 (`Sam.mask_decoder`'s slice).
        let first = match (spec.interface, m) {
            (_, m) if m == per => 0,
            (SamInterface::SamOnnx, 4) if per == 3 => 1,
            _ => {
                return Err(inference_err(
                    &spec.decoder,
                    format!("it gave {m} masks per prompt; sam.json says {per}"),
                ))
            }
        };
        for prompt in 0..b {
            let base = prompt * m;
            out.iou
                .extend_from_slice(&iou[base + first..base + first + per]);
            out.logits
                .extend_from_slice(&logits[(base + first) * plane..(base + first + per) * plane]);
        }
        out.prompts += b;
        Ok(())
    }
}

impl PromptSegmenter for SamOnnx {
    fn set_image(&mut self, image: &RgbImage) -> Result<(), PreprocessError> {
        let input = self.encoder_input(image)?;
        self.set_encoder_input(input)
    }

    fn decode(&mut self, points: &[[f32; 2]]) -> Result<LowResMasks, PreprocessError> {
        let Some(embedding) = self.embedding.as_ref() else {
            return Err(PreprocessError::Invalid(
                "SAM decode before set_image".into(),
            ));
        };
        let per = self.spec.masks_per_prompt;
        let plane = LOW_RES_SIDE * LOW_RES_SIDE;
        let mut out = LowResMasks {
            prompts: 0,
            per_prompt: per,
            logits: Vec::with_capacity(points.len() * per * plane),
            iou: Vec::with_capacity(points.len() * per),
        };
        let batch = self.decoders[0].lock().batch;
        if self.decoders.len() == 1 || points.len() < 2 {
            for chunk in points.chunks(batch) {
                self.decode_chunk(&self.decoders[0], embedding, chunk, &mut out)?;
            }
            return Ok(out);
        }
        // The pool: contiguous runs of prompts, one per session, put back in order.
        let this: &SamOnnx = self;
        let per_session = points.len().div_ceil(this.decoders.len());
        let parts: Vec<Result<LowResMasks, PreprocessError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = points
                .chunks(per_session)
                .zip(this.decoders.iter())
                .map(|(run, decoder)| {
                    scope.spawn(move || {
                        let mut part = LowResMasks {
                            prompts: 0,
                            per_prompt: per,
                            logits: Vec::with_capacity(run.len() * per * plane),
                            iou: Vec::with_capacity(run.len() * per),
                        };
                        for chunk in run.chunks(batch) {
                            this.decode_chunk(decoder, embedding, chunk, &mut part)?;
                        }
                        Ok(part)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(PreprocessError::Invalid("a decoder thread panicked".into()))
                    })
                })
                .collect()
        });
        for part in parts {
            let part = part?;
            out.prompts += part.prompts;
            out.logits.extend_from_slice(&part.logits);
            out.iou.extend_from_slice(&part.iou);
        }
        Ok(out)
    }

    fn masks_per_prompt(&self) -> usize {
        self.spec.masks_per_prompt
    }
}

/// One-thread sessions of a one-prompt decoder, one per core (`LIGHTSPLAT_DECODER_SESSIONS`
/// overrides the count).
fn decoder_pool(spec: &SamSpec, backend: Backend) -> Result<Vec<Mutex<Decoder>>, PreprocessError> {
    let n = std::env::var("LIGHTSPLAT_DECODER_SESSIONS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, 64);
    (0..n)
        .map(|_| open_decoder(spec, backend, Some(1)).map(|(d, _)| Mutex::new(d)))
        .collect()
}

fn inference_err(model: &Path, reason: String) -> PreprocessError {
    PreprocessError::Inference {
        model: model.display().to_string(),
        reason,
    }
}
