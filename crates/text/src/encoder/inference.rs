//! Running token rows through the session: padding them to what the model takes, checking the
//! output's shape, and L2-normalising each row. The model pools (at EOT, as CLIP does); this
//! side only normalises, so embeddings compare by dot product with a scene's unit features.

use ort::value::Tensor;

use super::{SequenceLength, TextEncoder, TextError};
use crate::tokenizer::{padded, CONTEXT_LENGTH};

impl TextEncoder {
    /// Pads tokenized rows to what the model takes and runs them.
    pub(super) fn run_rows(&self, rows: &[Vec<i64>]) -> Result<Vec<Vec<f32>>, TextError> {
        let len = match self.sequence {
            SequenceLength::Fixed(l) => l,
            SequenceLength::Variable if self.pad_to_context => CONTEXT_LENGTH,
            SequenceLength::Variable => rows.iter().map(Vec::len).max().unwrap_or(0),
        };
        if self.single_batch && rows.len() > 1 {
            let mut out = Vec::with_capacity(rows.len());
            for row in rows {
                out.extend(self.run_batch(padded(row, len), 1, len)?);
            }
            return Ok(out);
        }
        let mut data = Vec::with_capacity(rows.len() * len);
        for row in rows {
            data.extend(padded(row, len));
        }
        self.run_batch(data, rows.len(), len)
    }

    /// Runs `batch` rows of `len` ids (row-major in `data`) and returns their embeddings.
    pub(super) fn run_batch(
        &self,
        data: Vec<i64>,
        batch: usize,
        len: usize,
    ) -> Result<Vec<Vec<f32>>, TextError> {
        let input = Tensor::from_array(([batch, len], data))?;
        // Copied out so the session's lock is held for the run alone, not the normalising.
        let flat = {
            let mut session = self.session.lock();
            let outputs = session.run(ort::inputs![self.input_name.as_str() => input])?;
            let (shape, values) = outputs[self.output_name.as_str()].try_extract_tensor::<f32>()?;
            let dim = if shape.len() == 2 && shape[0] == batch as i64 && shape[1] > 0 {
                shape[1] as usize
            } else {
                return Err(TextError::UnexpectedOutputs {
                    path: self.model_path.clone(),
                    found: format!(
                        "{} of shape {shape} for a batch of {batch}",
                        self.output_name
                    ),
                });
            };
            if self.dim != 0 && dim != self.dim {
                return Err(TextError::UnexpectedOutputs {
                    path: self.model_path.clone(),
                    found: format!(
                        "{} of shape {shape}, metadata says dim {}",
                        self.output_name, self.dim
                    ),
                });
            }
            (values.to_vec(), dim)
        };
        let (values, dim) = flat;
        Ok(values.chunks_exact(dim).map(l2_normalised).collect())
    }
}

/// `row / |row|`, the norm summed in f64 so long rows lose no precision; a zero row stays zero.
fn l2_normalised(row: &[f32]) -> Vec<f32> {
    let norm = row
        .iter()
        .map(|&x| f64::from(x) * f64::from(x))
        .sum::<f64>()
        .sqrt();
    let inv = if norm > 0.0 { (1.0 / norm) as f32 } else { 0.0 };
    row.iter().map(|&x| x * inv).collect()
}
