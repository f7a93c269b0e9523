//! What a distillation can fail with ([`DistillError`]): its own checks and what the scene
//! reader, the renderer and the injection report. A leaf of the pipeline's modules, so that the
//! stages that fail (`calibrate.rs`, `diagnose.rs`) need not import the pipeline that runs them.

use super::inject::MaskOutOfRange;
use crate::render::RenderError;
use crate::scene::SceneError;

#[derive(Debug, thiserror::Error)]
pub enum DistillError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("rendering view {view}: {source}")]
    Render {
        view: String,
        #[source]
        source: RenderError,
    },
    #[error("preparing the scene for rendering: {0}")]
    Bind(#[source] RenderError),
    #[error("invalid parameters: {0}")]
    Params(String),
    #[error("{clusters} clusters exceed the u16 field's limit of 65534; raise --noise or lower --iou/--feat")]
    TooManyClusters { clusters: usize },
    #[error("the scene has {0} Gaussians; cluster ids are indexed by u32 (at most 4294967295)")]
    TooManyGaussians(usize),
    #[error("view {view} has feature dimension {found}, the scene's is {expected}")]
    FeatureDim {
        view: String,
        expected: usize,
        found: usize,
    },
    #[error("view {view}: {source}")]
    MaskTable {
        view: String,
        #[source]
        source: MaskOutOfRange,
    },
    #[error("the distillation produced no clusters, so no query could be answered: {0}")]
    NoClusters(String),
    #[error("canceled")]
    Canceled,
}
