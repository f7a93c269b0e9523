//! Building the ONNX Runtime session for a model, from its file or from the bundled test
//! encoder's compiled-in bytes, and reading from the model's metadata how to feed it: which
//! input takes the token ids, which output is the embedding, and whether the sequence axis is
//! dynamic.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use super::models::ModelSource;
use super::options::TextEncoderOptions;
use super::runtime::Runtime;
use super::TextError;

/// How the model's sequence axis is declared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceLength {
    /// Dynamic: fed the ids up to EOT.
    Variable,
    /// Fixed: fed ids truncated/zero-padded to this length.
    Fixed(usize),
}

/// A session for `source` with this encoder's threading options.
pub(super) fn build_session(
    runtime: &Runtime,
    options: &TextEncoderOptions,
    source: &ModelSource,
) -> Result<Session, TextError> {
    let mut builder = Session::builder(runtime.env())?
        .with_intra_threads(options.intra_threads.max(1))
        .map_err(ort::Error::from)?
        .with_intra_op_spinning(options.intra_op_spinning)
        .map_err(ort::Error::from)?;
    Ok(match source {
        ModelSource::File(path) => builder.commit_from_file(path)?,
        // ONNX Runtime copies the graph out of the buffer while building the session (it is
        // an .onnx model, not the .ort format that `commit_from_memory_directly` borrows).
        ModelSource::Bundled(bytes) => builder.commit_from_memory(bytes)?,
    })
}

/// How to feed a model and read its embedding, from its declared inputs and outputs.
pub(super) struct Signature {
    /// The one int64 `[batch, seq]` input.
    pub(super) input_name: String,
    /// The first float32 `[batch, dim]` output.
    pub(super) output_name: String,
    /// The output's feature axis; 0 when the model declares it symbolically.
    pub(super) dim: usize,
    pub(super) sequence: SequenceLength,
    /// The batch axis is fixed at 1: several texts run one at a time.
    pub(super) single_batch: bool,
}

fn describe_outlets(outlets: &[ort::value::Outlet]) -> String {
    if outlets.is_empty() {
        return "none".into();
    }
    outlets
        .iter()
        .map(|o| format!("{}: {}", o.name(), o.dtype()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The signature of `session`'s model (opened as `path`, which the errors name), or why the
/// model is not a text tower this encoder can run.
pub(super) fn read_signature(session: &Session, path: &Path) -> Result<Signature, TextError> {
    let path = || -> PathBuf { path.to_path_buf() };
    let inputs = session.inputs();
    let input = match inputs {
        [only] => only,
        _ => {
            return Err(TextError::UnexpectedInputs {
                path: path(),
                found: describe_outlets(inputs),
            })
        }
    };
    let (batch_dim, seq_dim) = match input.dtype() {
        ValueType::Tensor {
            ty: TensorElementType::Int64,
            shape,
            ..
        } if shape.len() == 2 => (shape[0], shape[1]),
        _ => {
            return Err(TextError::UnexpectedInputs {
                path: path(),
                found: describe_outlets(inputs),
            })
        }
    };
    if batch_dim > 1 {
        return Err(TextError::UnexpectedInputs {
            path: path(),
            found: format!(
                "{} (a fixed batch of {batch_dim}; use a dynamic or 1 batch axis)",
                describe_outlets(inputs)
            ),
        });
    }
    let sequence = if seq_dim > 0 {
        SequenceLength::Fixed(seq_dim as usize)
    } else {
        SequenceLength::Variable
    };
    let outputs = session.outputs();
    let chosen = outputs.iter().find_map(|o| match o.dtype() {
        ValueType::Tensor {
            ty: TensorElementType::Float32,
            shape,
            ..
        } if shape.len() == 2 => Some((o.name().to_string(), shape[1])),
        _ => None,
    });
    let Some((output_name, meta_dim)) = chosen else {
        return Err(TextError::UnexpectedOutputs {
            path: path(),
            found: describe_outlets(outputs),
        });
    };
    Ok(Signature {
        input_name: input.name().to_string(),
        output_name,
        dim: meta_dim.max(0) as usize,
        sequence,
        single_batch: batch_dim == 1,
    })
}
