//! How a running distillation reports its progress and learns it is canceled ([`Progress`],
//! [`Stage`]). A leaf of the pipeline's modules, as `error.rs` is.

use serde::{Deserialize, Serialize};

/// Pipeline stages reported to [`Progress`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Probing a few views for `thresholds=auto`.
    Calibrate,
    Inject,
    Cluster,
}

/// Observer of a running distillation; also the cancellation point (checked between views).
pub trait Progress: Sync {
    fn stage(&self, _stage: Stage) {}
    fn view_done(&self, _done: usize, _total: usize, _name: &str) {}
    fn canceled(&self) -> bool {
        false
    }
}

/// A progress observer that does nothing.
pub struct Silent;
impl Progress for Silent {}
