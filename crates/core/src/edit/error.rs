//! What an edit can fail with ([`EditError`]): a leaf of the editing modules, so that the
//! dilation and the writer report errors without importing `edit/mod.rs`, which calls them.

use crate::cancel::Canceled;
use crate::query;

#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// An operation that cannot be done as asked: a bad value, or a result a PLY reader would
    /// refuse (a non-finite position, a scale whose exp() overflows).
    #[error("{0}")]
    BadOp(String),
    #[error("{0}")]
    BadSelection(String),
    #[error("the selection is empty: nothing to edit ({0})")]
    EmptySelection(String),
    #[error(transparent)]
    Query(#[from] query::QueryError),
    #[error(transparent)]
    Scene(crate::scene::SceneError),
    #[error(transparent)]
    Canceled(#[from] Canceled),
}

impl From<crate::scene::SceneError> for EditError {
    fn from(e: crate::scene::SceneError) -> Self {
        match e {
            // One way to say "called off", whichever loop noticed.
            crate::scene::SceneError::Canceled(c) => EditError::Canceled(c),
            e => EditError::Scene(e),
        }
    }
}
