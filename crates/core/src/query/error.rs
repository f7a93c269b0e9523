//! The query core's one error type.

use crate::render::RenderError;

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error(
        "query embedding has dimension {found}, the scene's features have dimension {expected}"
    )]
    Dimension { expected: usize, found: usize },
    #[error("query embedding {0}")]
    BadEmbedding(String),
    #[error("class {index} has dimension {found}, the scene's features have dimension {expected}")]
    ClassDimension {
        index: usize,
        expected: usize,
        found: usize,
    },
    #[error("the query text is empty (or only whitespace)")]
    EmptyText,
    #[error("the field has no clusters (nothing was distilled)")]
    EmptyField,
    #[error("multi-mode delta must be a finite number ≥ 0, got {0}")]
    BadDelta(f32),
    #[error("negative {index}: {message}")]
    BadNegative { index: usize, message: String },
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error(
        "the scene's features {}, and the query's encoder is the bundled test encoder, whose \
         random weights speak only the synthetic scenes' space: every answer would be noise. \
         Install the real CLIP (scripts/setup/fetch-clip.sh) and query with it (--encoder FILE, \
         or LIGHTSPLAT_MODEL), or allow the test encoder (--allow-test-encoder)",
        match scene { Some(name) => format!("were made with {name}"), None => "record no encoder".into() }
    )]
    TestEncoder { scene: Option<String> },
    #[error(transparent)]
    Render(#[from] RenderError),
}
