//! The one error type of the HTTP API, and the one mapping of the service's errors onto it. Every failure becomes `{"error": {"code", "message"}}`
//! with a status chosen by the exhaustive match in [`ApiError::status`]: adding a variant does
//! not compile until it has a status.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::service::ServiceError;

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// Malformed request: query string, JSON body, parameter values.
    #[error("{0}")]
    BadRequest(String),
    /// The uploaded archive or the scene inside it is unusable.
    #[error("{0}")]
    BadArchive(String),
    #[error("missing or wrong API key")]
    Unauthorized,
    #[error("{0}")]
    NotFound(String),
    /// No such route (as opposed to no such scene).
    #[error("{0}")]
    NoRoute(String),
    #[error("{method} is not allowed on {path}")]
    MethodNotAllowed { method: String, path: String },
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
    #[error("{0}")]
    UriTooLong(String),
    #[error("{0}")]
    HeadersTooLarge(String),
    /// The request ran past `--request-timeout`.
    #[error("{0}")]
    Timeout(String),
    #[error("{0}")]
    UnsupportedMediaType(String),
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
    /// The uploads in flight together hold the server's whole staging budget.
    #[error("{message}")]
    StagingFull { message: String, retry_after_s: u64 },
    #[error("the job queue is full ({capacity} jobs waiting); retry in {retry_after_s} s")]
    QueueFull { capacity: usize, retry_after_s: u64 },
    /// Too many whole-scene requests (edits, exports, renders) running or waiting.
    #[error(
        "{waiting} whole-scene requests (edits, exports, renders) are running or waiting; retry in {retry_after_s} s"
    )]
    Busy { waiting: usize, retry_after_s: u64 },
    /// Text queries need the ONNX text encoder, which did not load.
    #[error("text queries are unavailable: {0}")]
    EncoderUnavailable(String),
    /// An upload of photos to a server that cannot preprocess them.
    #[error("{0}")]
    PreprocessUnavailable(String),
    #[error("the server is shutting down")]
    ShuttingDown,
    /// The shared store (NATS, in the distributed mode) cannot be reached: writes are refused,
    /// resident scenes keep answering.
    #[error("{0}; retry later")]
    StoreUnavailable(String),
    /// A write was sent to the shared store, whose connection was lost before it answered:
    /// it may or may not be applied (read the resource again).
    #[error("{0}")]
    StoreOutcomeUnknown(String),
    /// A bug or an unexpected I/O failure on the server's side.
    #[error("internal error: {0}")]
    Internal(String),
    /// Any other status a framework layer answered with (see `envelope`).
    #[error("{message}")]
    Http { status: StatusCode, message: String },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_paths_are_scrubbed_and_nothing_else() {
        assert_eq!(
            scrub_paths("writing the PLY /tmp/x/data/scenes/ab/scene.ply: No such file"),
            "writing the PLY <server path>: No such file"
        );
        assert_eq!(
            scrub_paths("opening \"/srv/ls data/f\" failed (/a/b)"),
            "opening \"<server path> data/f\" failed (<server path>)"
        );
        for kept in [
            "nats://host:4222 is down",
            "a/b relative",
            "ratio 3/4",
            "/ alone",
            "GET /scenes",
        ] {
            assert_eq!(scrub_paths(kept), kept);
        }
    }
}

#[derive(Serialize)]
struct Body<'a> {
    error: Inner<'a>,
}

#[derive(Serialize)]
struct Inner<'a> {
    code: &'a str,
    message: String,
}

impl ApiError {
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::BadRequest(_) | ApiError::BadArchive(_) => StatusCode::BAD_REQUEST,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::NotFound(_) | ApiError::NoRoute(_) => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::NotReady { .. } | ApiError::Conflict(_) | ApiError::EmptyField(_) => {
                StatusCode::CONFLICT
            }
            ApiError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UriTooLong(_) => StatusCode::URI_TOO_LONG,
            ApiError::HeadersTooLarge(_) => StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            ApiError::Timeout(_) => StatusCode::REQUEST_TIMEOUT,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::DimensionMismatch(_)
            | ApiError::EncoderMismatch(_)
            | ApiError::InvalidEdit(_)
            | ApiError::TooManyEdits(_)
            | ApiError::PreprocessUnavailable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::QueueFull { .. } | ApiError::Busy { .. } | ApiError::StagingFull { .. } => {
                StatusCode::TOO_MANY_REQUESTS
            }
            ApiError::EncoderUnavailable(_)
            | ApiError::ShuttingDown
            | ApiError::StoreUnavailable(_)
            | ApiError::StoreOutcomeUnknown(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            ApiError::Http { status, .. } => *status,
        }
    }

    /// Stable machine-readable code.
    pub fn code(&self) -> &'static str {
        match self {
            ApiError::BadRequest(_) => "bad_request",
            ApiError::BadArchive(_) => "bad_archive",
            ApiError::Unauthorized => "unauthorized",
            ApiError::NotFound(_) => "not_found",
            ApiError::NoRoute(_) => "no_route",
            ApiError::MethodNotAllowed { .. } => "method_not_allowed",
            ApiError::NotReady { .. } => "not_ready",
            ApiError::Conflict(_) => "conflict",
            ApiError::EmptyField(_) => "empty_field",
            ApiError::TooLarge(_) => "too_large",
            ApiError::UriTooLong(_) => "uri_too_long",
            ApiError::HeadersTooLarge(_) => "headers_too_large",
            ApiError::Timeout(_) => "timeout",
            ApiError::UnsupportedMediaType(_) => "unsupported_media_type",
            ApiError::DimensionMismatch(_) => "dimension_mismatch",
            ApiError::EncoderMismatch(_) => "encoder_mismatch",
            ApiError::InvalidEdit(_) => "invalid_edit",
            ApiError::TooManyEdits(_) => "too_many_edits",
            ApiError::QueueFull { .. } => "queue_full",
            ApiError::Busy { .. } => "busy",
            ApiError::StagingFull { .. } => "staging_full",
            ApiError::EncoderUnavailable(_) => "encoder_unavailable",
            ApiError::PreprocessUnavailable(_) => "preprocess_unavailable",
            ApiError::ShuttingDown => "shutting_down",
            ApiError::StoreUnavailable(_) => "store_unavailable",
            ApiError::StoreOutcomeUnknown(_) => "store_outcome_unknown",
            ApiError::Internal(_) => "internal",
            ApiError::Http { .. } => "http_error",
        }
    }
}

/// A server-side error's message as a client may see it: absolute paths (where this server
/// keeps its data, its libraries) replaced by `<server path>`. The log keeps them.
pub fn scrub_paths(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    let mut boundary = true; // at the start, or after a separator
    while let Some(c) = rest.chars().next() {
        if c == '/' && boundary {
            let end = rest
                .find(|c: char| c.is_whitespace() || matches!(c, '"' | '\'' | '`' | ')' | ','))
                .unwrap_or(rest.len());
            // "{path}: {error}": the punctuation after a path is not part of it.
            let end = rest[..end].trim_end_matches([':', ';', '.']).len();
            let token = &rest[..end];
            // A path has a second component; a lone "/" or "/x" says nothing about the server.
            if token[1..].contains('/') {
                out.push_str("<server path>");
                rest = &rest[end..];
                boundary = false;
                continue;
            }
        }
        boundary = c.is_whitespace() || matches!(c, '"' | '\'' | '`' | '(' | '=' | '[');
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    out
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!("{self}");
        }
        let message = if status.is_server_error() {
            scrub_paths(&self.to_string())
        } else {
            self.to_string()
        };
        let body = Body {
            error: Inner {
                code: self.code(),
                message,
            },
        };
        let mut response = (status, axum::Json(body)).into_response();
        match &self {
            ApiError::QueueFull { retry_after_s, .. }
            | ApiError::Busy { retry_after_s, .. }
            | ApiError::StagingFull { retry_after_s, .. } => {
                if let Ok(v) = HeaderValue::from_str(&retry_after_s.to_string()) {
                    response.headers_mut().insert(header::RETRY_AFTER, v);
                }
            }
            ApiError::StoreUnavailable(_) | ApiError::StoreOutcomeUnknown(_) => {
                response
                    .headers_mut()
                    .insert(header::RETRY_AFTER, HeaderValue::from_static("5"));
            }
            ApiError::Unauthorized => {
                response
                    .headers_mut()
                    .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            _ => {}
        }
        response
    }
}

// ---- The service's errors → API errors, in one place (the service knows no HTTP).

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        use ServiceError as S;
        match e {
            S::InvalidInput(m) => ApiError::BadRequest(m),
            S::BadArchive(m) => ApiError::BadArchive(m),
            S::NotFound(m) => ApiError::NotFound(m),
            S::NotReady { id, status } => ApiError::NotReady { id, status },
            S::Conflict(m) => ApiError::Conflict(m),
            S::EmptyField(m) => ApiError::EmptyField(m),
            S::TooLarge(m) => ApiError::TooLarge(m),
            S::DimensionMismatch(m) => ApiError::DimensionMismatch(m),
            S::EncoderMismatch(m) => ApiError::EncoderMismatch(m),
            S::InvalidEdit(m) => ApiError::InvalidEdit(m),
            S::TooManyEdits(m) => ApiError::TooManyEdits(m),
            S::StagingFull {
                message,
                retry_after_s,
            } => ApiError::StagingFull {
                message,
                retry_after_s,
            },
            S::QueueFull {
                capacity,
                retry_after_s,
            } => ApiError::QueueFull {
                capacity,
                retry_after_s,
            },
            S::EncoderUnavailable(m) => ApiError::EncoderUnavailable(m),
            S::PreprocessUnavailable(m) => ApiError::PreprocessUnavailable(m),
            S::ShuttingDown => ApiError::ShuttingDown,
            S::StoreUnavailable(m) => ApiError::StoreUnavailable(m),
            S::StoreOutcomeUnknown(m) => ApiError::StoreOutcomeUnknown(m),
            // Only its own client could see this answer, and it is gone; or the request ran
            // past --request-timeout, or the server is stopping.
            S::Canceled(m) => ApiError::Timeout(m),
            S::Internal(m) => ApiError::Internal(m),
        }
    }
}

/// The domain errors a handler meets directly take the same road.
macro_rules! through_service_error {
    ($($t:ty),*) => {$(
        impl From<$t> for ApiError {
            fn from(e: $t) -> Self {
                ServiceError::from(e).into()
            }
        }
    )*};
}
through_service_error!(
    crate::backing::BackingError,
    crate::archive::ArchiveError,
    lightsplat_core::edit::EditError,
    lightsplat_core::query::QueryError,
    lightsplat_text::TextError
);
