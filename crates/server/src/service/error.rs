//! The service's own error: what went wrong in domain terms (a missing scene, a refused
//! edit, an unreachable store), with no HTTP in it; `crate::error` maps each to a status.

use lightsplat_core::distill::DistillError;
use lightsplat_core::edit::EditError;

use crate::archive::ArchiveError;
use crate::store::{JobErrorCode, JobFailure};

/// Retry-After of a `staging_full` answer: uploads in flight finish in about this long.
pub const STAGING_RETRY_AFTER_S: u64 = 30;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The request's values are malformed (an embedding, a delta, a parameter).
    #[error("{0}")]
    InvalidInput(String),
    /// The uploaded archive or the scene inside it is unusable.
    #[error("{0}")]
    BadArchive(String),
    #[error("{0}")]
    NotFound(String),
    /// The scene exists but has no field yet (queued, running, failed or canceled).
    #[error("scene {id} is {status}, not ready")]
    NotReady { id: String, status: String },
    /// The request contradicts the scene's state (e.g. canceling a job that is over).
    #[error("{0}")]
    Conflict(String),
    /// The scene is ready but its field has no clusters: nothing can be selected.
    #[error("{0}")]
    EmptyField(String),
    #[error("{0}")]
    TooLarge(String),
    /// Query and scene disagree on the embedding dimension.
    #[error("{0}")]
    DimensionMismatch(String),
    /// `strict`: the text query's encoder is not the scene's, or its best score is implausible.
    #[error("{0}")]
    EncoderMismatch(String),
    /// An edit that cannot be done as asked (a bad colour or value, an empty selection, a
    /// result that is not finite, a dilation past its work bound).
    #[error("{0}")]
    InvalidEdit(String),
    /// The scene has as many kept edits as the server keeps (`--max-kept-edits`).
    #[error("{0}")]
    TooManyEdits(String),
    /// The uploads in flight together hold the whole staging budget.
    #[error("{message}")]
    StagingFull { message: String, retry_after_s: u64 },
    #[error("the job queue is full ({capacity} jobs waiting); retry in {retry_after_s} s")]
    QueueFull { capacity: usize, retry_after_s: u64 },
    /// An upload of photos without language features, on a server without SAM and CLIP.
    #[error("{0}")]
    PreprocessUnavailable(String),
    /// Text queries need the ONNX text encoder, which did not load.
    #[error("text queries are unavailable: {0}")]
    EncoderUnavailable(String),
    #[error("the server is shutting down")]
    ShuttingDown,
    /// The shared store (NATS, in the distributed mode) cannot be reached; nothing changed.
    #[error("{0}; retry later")]
    StoreUnavailable(String),
    /// A write reached the connection, which was lost before the store answered: it may
    /// or may not be applied.
    #[error("{0}")]
    StoreOutcomeUnknown(String),
    /// The work was called off before it finished (its requester went away, it ran past its
    /// deadline, or the server is stopping).
    #[error("{0}")]
    Canceled(String),
    /// A bug or an unexpected I/O failure on the server's side.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    /// The uploaded scene cannot be opened as a scene (its files are unusable); `message`
    /// names the files relative to the upload, never by server-side paths.
    pub fn unusable_scene_message(message: String) -> Self {
        ServiceError::BadArchive(format!("the archive's scene is not usable: {message}"))
    }
}

impl From<crate::backing::BackingError> for ServiceError {
    fn from(e: crate::backing::BackingError) -> Self {
        use crate::backing::BackingError;
        match e {
            BackingError::Unavailable(m) => {
                ServiceError::StoreUnavailable(format!("the shared store is unavailable: {m}"))
            }
            BackingError::OutcomeUnknown(m) => ServiceError::StoreOutcomeUnknown(format!(
                "the shared store did not answer a write: {m}"
            )),
            BackingError::Conflict => ServiceError::Conflict(
                "the scene changed meanwhile (another replica or worker wrote it); read it again"
                    .into(),
            ),
            BackingError::QueueFull => ServiceError::QueueFull {
                capacity: 0,
                retry_after_s: 5,
            },
            BackingError::Io(e) => ServiceError::Internal(format!("storage: {e}")),
        }
    }
}

impl From<ArchiveError> for ServiceError {
    fn from(e: ArchiveError) -> Self {
        match e {
            ArchiveError::TooLarge(_) => ServiceError::TooLarge(e.to_string()),
            ArchiveError::StagingFull(_) => ServiceError::StagingFull {
                message: e.to_string(),
                retry_after_s: STAGING_RETRY_AFTER_S,
            },
            ArchiveError::Io(_) => ServiceError::Internal(format!("unpacking: {e}")),
            ArchiveError::UnknownFormat(_)
            | ArchiveError::UnsafeEntry { .. }
            | ArchiveError::TooManyEntries(_)
            | ArchiveError::Corrupt(_) => ServiceError::BadArchive(e.to_string()),
        }
    }
}

impl From<&DistillError> for JobFailure {
    fn from(e: &DistillError) -> Self {
        let code = match e {
            DistillError::Scene(_)
            | DistillError::FeatureDim { .. }
            | DistillError::MaskTable { .. } => JobErrorCode::InvalidScene,
            DistillError::Params(_) | DistillError::NoClusters(_) => {
                JobErrorCode::InvalidParameters
            }
            DistillError::TooManyClusters { .. } | DistillError::TooManyGaussians(_) => {
                JobErrorCode::TooLarge
            }
            DistillError::Render { .. } | DistillError::Bind(_) => JobErrorCode::RenderFailed,
            // Cancellation is not a failure; it never reaches here (see service::JobError).
            DistillError::Canceled => JobErrorCode::Internal,
        };
        JobFailure::new(code, e.to_string())
    }
}

impl From<EditError> for ServiceError {
    fn from(e: EditError) -> Self {
        match e {
            EditError::BadOp(_) | EditError::BadSelection(_) | EditError::EmptySelection(_) => {
                ServiceError::InvalidEdit(e.to_string())
            }
            EditError::Query(q) => q.into(),
            // The scene's own files: not the request's fault.
            EditError::Scene(s) => ServiceError::Internal(format!("writing the PLY: {s}")),
            // Only its own client could see this answer, and it is gone; or the request ran
            // past --request-timeout, or the server is stopping.
            EditError::Canceled(_) => ServiceError::Canceled(
                "the request was called off before it finished (its client went away, it ran \
                 past --request-timeout, or the server is shutting down)"
                    .into(),
            ),
        }
    }
}

impl From<lightsplat_core::query::QueryError> for ServiceError {
    fn from(e: lightsplat_core::query::QueryError) -> Self {
        use lightsplat_core::query::QueryError as Q;
        match e {
            Q::Dimension { .. } | Q::ClassDimension { .. } => {
                ServiceError::DimensionMismatch(e.to_string())
            }
            Q::BadEmbedding(_) | Q::BadDelta(_) | Q::BadNegative { .. } | Q::EmptyText => {
                ServiceError::InvalidInput(e.to_string())
            }
            Q::EmptyField => ServiceError::EmptyField(e.to_string()),
            // The query's encoder does not speak the scene's space: as a strict mismatch.
            Q::TestEncoder { .. } => ServiceError::EncoderMismatch(e.to_string()),
            // Reading a file or rendering on the server's side: not the request's fault.
            Q::File { .. } | Q::Render(_) => ServiceError::Internal(e.to_string()),
        }
    }
}

impl From<lightsplat_core::query::AnswerError<lightsplat_text::TextError>> for ServiceError {
    fn from(e: lightsplat_core::query::AnswerError<lightsplat_text::TextError>) -> Self {
        use lightsplat_core::query::AnswerError as A;
        match e {
            A::Query(e) => e.into(),
            A::Encoder(e) => e.into(),
            A::NoEncoder => ServiceError::Internal(e.to_string()),
        }
    }
}

impl From<lightsplat_text::TextError> for ServiceError {
    fn from(e: lightsplat_text::TextError) -> Self {
        use lightsplat_text::TextError as T;
        match e {
            T::Dimension { .. } => ServiceError::DimensionMismatch(e.to_string()),
            T::RuntimeMissing { .. }
            | T::RuntimeLoad { .. }
            | T::RuntimeVersion { .. }
            | T::ModelMissing { .. }
            | T::ModelRead { .. }
            | T::UnexpectedInputs { .. }
            | T::UnexpectedOutputs { .. } => ServiceError::EncoderUnavailable(e.to_string()),
            T::Ort(_) => ServiceError::Internal(format!("text encoder: {e}")),
        }
    }
}
