//! Checking a model's declared inputs and outputs against what its role needs, so that a wrong
//! file is refused on open with the name of the missing or odd tensor, not at its first run.

use std::path::Path;

use ort::value::{Outlet, TensorElementType, ValueType};

use crate::PreprocessError;

/// Inputs or outputs (for the messages).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Side {
    Input,
    Output,
}

impl Side {
    fn word(self) -> &'static str {
        match self {
            Self::Input => "input",
            Self::Output => "output",
        }
    }
}

/// A float32 tensor a role needs: its name, rank and what it holds (for the message).
pub(crate) struct Needed {
    pub(crate) name: &'static str,
    pub(crate) rank: usize,
    pub(crate) what: &'static str,
}

/// `name: Tensor<f32>(1, 3, dyn), ...`, or `none`.
pub(crate) fn describe(outlets: &[Outlet]) -> String {
    if outlets.is_empty() {
        return "none".into();
    }
    outlets
        .iter()
        .map(|o| format!("{}: {}", o.name(), o.dtype()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The element type and dims (-1 where dynamic) of a tensor outlet; `None` for maps etc.
pub(crate) fn tensor_dims(outlet: &Outlet) -> Option<(TensorElementType, Vec<i64>)> {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.iter().copied().collect())),
        _ => None,
    }
}

/// The dims of each needed tensor, in order, or a `Model` error naming the first that is
/// missing or not a float32 tensor of its rank, and listing what the model has.
pub(crate) fn require(
    outlets: &[Outlet],
    side: Side,
    needed: &[Needed],
    path: &Path,
    role: &str,
) -> Result<Vec<Vec<i64>>, PreprocessError> {
    let mut dims = Vec::with_capacity(needed.len());
    for need in needed {
        let problem = match outlets.iter().find(|o| o.name() == need.name) {
            None => "it has none of that name".to_string(),
            Some(o) => match tensor_dims(o) {
                Some((TensorElementType::Float32, d)) if d.len() == need.rank => {
                    dims.push(d);
                    continue;
                }
                _ => format!("it is {}", o.dtype()),
            },
        };
        return Err(mismatch(
            path,
            format!(
                "as {role} it needs the {side} `{name}`, float32 of rank {rank} ({what}), but \
                 {problem}; the model's {side}s: {all}",
                side = side.word(),
                name = need.name,
                rank = need.rank,
                what = need.what,
                all = describe(outlets)
            ),
        ));
    }
    Ok(dims)
}

/// The one float32 tensor of `rank` among `outlets` (the first, for outputs), or an error
/// saying what the role expected and listing what the model has.
pub(crate) fn single_float(
    outlets: &[Outlet],
    side: Side,
    rank: usize,
    what: &str,
    path: &Path,
    role: &str,
) -> Result<(String, Vec<i64>), PreprocessError> {
    let expected =
        || {
            mismatch(
                path,
                format!(
                "as {role} it needs {only} float32 {side} of rank {rank} ({what}); the model's \
                 {side}s: {all}",
                only = if matches!(side, Side::Input) { "exactly one" } else { "a" },
                side = side.word(),
                all = describe(outlets)
            ),
            )
        };
    if matches!(side, Side::Input) && outlets.len() != 1 {
        return Err(expected());
    }
    outlets
        .iter()
        .find_map(|o| match tensor_dims(o) {
            Some((TensorElementType::Float32, d)) if d.len() == rank => {
                Some((o.name().to_string(), d))
            }
            _ => None,
        })
        .ok_or_else(expected)
}

/// Whether a declared dim (-1 = dynamic) admits `size`.
pub(crate) fn admits(dim: i64, size: usize) -> bool {
    dim < 0 || dim as u64 == size as u64
}

pub(crate) fn mismatch(path: &Path, reason: String) -> PreprocessError {
    PreprocessError::Model {
        path: path.to_path_buf(),
        reason,
    }
}
