//! Opening SAM's two sessions and checking each model's inputs and outputs against what its
//! role and the spec's interface need.

use std::path::Path;

use ort::session::Session;

use super::backend::{build_session, build_session_threads, Backend, ModelSource};
use super::sam_spec::{SamInterface, SamSpec};
use super::signature::{admits, mismatch, require, single_float, Needed, Side};
use crate::segmenter::LOW_RES_SIDE;
use crate::PreprocessError;

/// Prompts per decoder run when its batch axis is dynamic: SAM's `points_per_batch` default,
/// which bounds the run's memory (a prompt's 3 masks of 256x256 logits are 768 KiB).
const DECODER_BATCH: usize = 64;

pub(super) struct Encoder {
    pub(super) session: Session,
    pub(super) input: String,
    pub(super) output: String,
    pub(super) provider: &'static str,
}

pub(super) struct Decoder {
    pub(super) session: Session,
    /// 1 when the prompt axis is fixed at 1 (and always for SAM's official interface).
    pub(super) batch: usize,
    /// `mask_input` for the official interface: zeros, as `predict_torch` with no mask gives.
    pub(super) zero_mask: Vec<f32>,
    pub(super) provider: &'static str,
}

/// The encoder, its one input and output named.
pub(super) fn open_encoder(
    path: &Path,
    side: usize,
    backend: Backend,
) -> Result<Encoder, PreprocessError> {
    let built = build_session(ModelSource::File(path), path, backend)?;
    let role = "a SAM image encoder";
    let (input, dims) = single_float(
        built.session.inputs(),
        Side::Input,
        4,
        "the normalised, padded image [1, 3, side, side]",
        path,
        role,
    )?;
    if !(admits(dims[0], 1) && admits(dims[1], 3) && admits(dims[2], side) && admits(dims[3], side))
    {
        return Err(mismatch(
            path,
            format!(
                "as {role} its input `{input}` must admit [1, 3, {side}, {side}]; it is {dims:?}"
            ),
        ));
    }
    let (output, _) = single_float(
        built.session.outputs(),
        Side::Output,
        4,
        "the image embedding [1, C, H, W]",
        path,
        role,
    )?;
    Ok(Encoder {
        session: built.session,
        input,
        output,
        provider: built.provider,
    })
}

/// The decoder and its declared `image_embeddings` dims.
pub(super) fn open_decoder(
    spec: &SamSpec,
    backend: Backend,
    threads: Option<usize>,
) -> Result<(Decoder, Vec<i64>), PreprocessError> {
    let path = spec.decoder.as_path();
    let built = build_session_threads(ModelSource::File(path), path, backend, threads)?;
    let role = format!("a SAM decoder (interface {})", spec.interface);
    let mut inputs = vec![
        Needed {
            name: "image_embeddings",
            rank: 4,
            what: "[1, C, H, W]",
        },
        Needed {
            name: "point_coords",
            rank: 3,
            what: "[B, N, 2] in the 1024 frame",
        },
        Needed {
            name: "point_labels",
            rank: 2,
            what: "[B, N]",
        },
    ];
    if spec.interface == SamInterface::SamOnnx {
        inputs.extend([
            Needed {
                name: "mask_input",
                rank: 4,
                what: "[1, 1, 256, 256]",
            },
            Needed {
                name: "has_mask_input",
                rank: 1,
                what: "[1]",
            },
            Needed {
                name: "orig_im_size",
                rank: 1,
                what: "[2]",
            },
        ]);
    }
    let dims = require(built.session.inputs(), Side::Input, &inputs, path, &role)?;
    let outputs = [
        Needed {
            name: "iou_predictions",
            rank: 2,
            what: "[B, M]",
        },
        Needed {
            name: "low_res_masks",
            rank: 4,
            what: "[B, M, 256, 256]",
        },
    ];
    let out_dims = require(built.session.outputs(), Side::Output, &outputs, path, &role)?;
    let declared_masks = out_dims[0][1];
    let per = spec.masks_per_prompt;
    let usable = declared_masks < 0
        || declared_masks as usize == per
        || (spec.interface == SamInterface::SamOnnx && declared_masks == 4 && per == 3);
    if !usable {
        return Err(mismatch(
            path,
            format!("it gives {declared_masks} masks per prompt; the spec says {per}"),
        ));
    }
    let prompt_axis = dims[1][0];
    let batch = match (spec.interface, prompt_axis) {
        // SAM's official interface is one prompt per run (its export fixes the axis at 1).
        (SamInterface::SamOnnx, _) | (_, 1) => 1,
        (_, d) if d < 0 => DECODER_BATCH,
        (_, d) => {
            return Err(mismatch(
                path,
                format!("its point_coords batch axis is fixed at {d}; expected dynamic or 1"),
            ))
        }
    };
    Ok((
        Decoder {
            session: built.session,
            batch,
            zero_mask: vec![0.0; LOW_RES_SIDE * LOW_RES_SIDE],
            provider: built.provider,
        },
        dims[0].clone(),
    ))
}
