//! The outermost layer: request-head limits answered in JSON, and a JSON envelope for the error
//! answers that do not come from [`ApiError`].
//!
//! axum's extractor rejections (an id that is not UTF-8, a body past the limit), tower-http's
//! timeout (408, empty) and the web routes answer in plain text or with no body at all. Clients
//! of this API parse `{"error": {"code", "message"}}` on every failure, so any error answer that
//! is not already JSON is rewritten here into that shape, its status kept and its text (short,
//! never a server path: these are the frameworks' own fixed messages) kept as the message.
//!
//! hyper itself answers requests whose head it cannot buffer or parse (a URI over 64 KiB, a head
//! over ~400 KiB, more headers than its table holds, a request line that is not HTTP) with a
//! bodiless 414/431/400 before any layer runs. The limits checked here are well below those, so a
//! client that sends a long URI or large headers gets a JSON 414/431 naming the limit; only heads
//! past hyper's own buffers still get its bare answer (see [`HYPER_MAX_HEADERS`]).

use axum::body::Body;
use axum::extract::Request;
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::error::ApiError;

/// Longest request target (path and query) answered; longer ones get a JSON 414.
pub const MAX_URI_BYTES: usize = 16 << 10;
/// Most header fields in a request; more get a JSON 431.
pub const MAX_HEADER_COUNT: usize = 100;
/// Most bytes of header names and values together; more get a JSON 431.
pub const MAX_HEADER_BYTES: usize = 64 << 10;
/// hyper's header table, set above [`MAX_HEADER_COUNT`] so the JSON answer is the one clients
/// meet (hyper's default of 100 would answer a bare 431 first).
pub const HYPER_MAX_HEADERS: usize = 4 * MAX_HEADER_COUNT;
/// How much of a plain-text error body is kept as the message.
const MAX_MESSAGE_BYTES: usize = 1024;

/// Checks the request head against the limits, runs the request, and wraps a non-JSON error
/// answer in the API's error shape.
pub async fn json_errors(req: Request, next: Next) -> Response {
    if let Err(e) = check_head(&req) {
        return e.into_response();
    }
    let response = next.run(req).await;
    if !(response.status().is_client_error() || response.status().is_server_error())
        || is_json(&response)
    {
        return response;
    }
    wrap(response).await
}

fn check_head(req: &Request) -> Result<(), ApiError> {
    let target = req.uri().path_and_query().map_or(0, |pq| pq.as_str().len());
    if target > MAX_URI_BYTES {
        return Err(ApiError::UriTooLong(format!(
            "the request target is {target} bytes; the limit is {MAX_URI_BYTES} (long selections go in a POST body)"
        )));
    }
    let headers = req.headers();
    if headers.len() > MAX_HEADER_COUNT {
        return Err(ApiError::HeadersTooLarge(format!(
            "{} header fields; the limit is {MAX_HEADER_COUNT}",
            headers.len()
        )));
    }
    let bytes: usize = headers
        .iter()
        .map(|(name, value)| name.as_str().len() + value.len())
        .sum();
    if bytes > MAX_HEADER_BYTES {
        return Err(ApiError::HeadersTooLarge(format!(
            "the header fields are {bytes} bytes; the limit is {MAX_HEADER_BYTES}"
        )));
    }
    Ok(())
}

fn is_json(response: &Response) -> bool {
    response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"))
}

async fn wrap(response: Response) -> Response {
    let (mut parts, body) = response.into_parts();
    let text = match axum::body::to_bytes(body, MAX_MESSAGE_BYTES).await {
        Ok(bytes) => String::from_utf8_lossy(&bytes).trim().to_string(),
        // Longer than a framework's message: not one to echo.
        Err(_) => String::new(),
    };
    let message = if text.is_empty() {
        parts
            .status
            .canonical_reason()
            .unwrap_or("error")
            .to_ascii_lowercase()
    } else {
        text
    };
    let error = ApiError::from_status(parts.status, message);
    let mut wrapped = error.into_response();
    // The framework's own headers (Allow on a 405, Connection: close) stay; the body's go.
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.remove(header::CONTENT_ENCODING);
    parts.headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    for (name, value) in wrapped.headers() {
        parts.headers.insert(name.clone(), value.clone());
    }
    let body = std::mem::replace(wrapped.body_mut(), Body::empty());
    Response::from_parts(parts, body)
}

impl ApiError {
    /// The API error for an answer a framework layer gave with this status and text.
    pub fn from_status(status: StatusCode, message: String) -> Self {
        match status {
            StatusCode::BAD_REQUEST => ApiError::BadRequest(message),
            StatusCode::UNAUTHORIZED => ApiError::Unauthorized,
            StatusCode::NOT_FOUND => ApiError::NoRoute(message),
            StatusCode::REQUEST_TIMEOUT => ApiError::Timeout(format!(
                "the request did not finish within the server's --request-timeout ({message})"
            )),
            StatusCode::PAYLOAD_TOO_LARGE => ApiError::TooLarge(message),
            StatusCode::URI_TOO_LONG => ApiError::UriTooLong(message),
            StatusCode::UNSUPPORTED_MEDIA_TYPE => ApiError::UnsupportedMediaType(message),
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE => ApiError::HeadersTooLarge(message),
            s if s.is_server_error() => ApiError::Internal(message),
            status => ApiError::Http { status, message },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::routing::get;
    use axum::Router;
    use tower::ServiceExt;

    async fn answer(app: Router, req: Request) -> (StatusCode, serde_json::Value) {
        let response = app.oneshot(req).await.expect("infallible");
        let status = response.status();
        assert_eq!(
            response
                .headers()
                .get(header::CONTENT_TYPE)
                .map(|v| v.as_bytes()),
            Some(&b"application/json"[..])
        );
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .expect("body");
        (status, serde_json::from_slice(&bytes).expect("JSON body"))
    }

    fn app() -> Router {
        Router::new()
            .route(
                "/text",
                get(|| async { (StatusCode::BAD_REQUEST, "plain words") }),
            )
            .route("/empty", get(|| async { StatusCode::REQUEST_TIMEOUT }))
            .route("/teapot", get(|| async { StatusCode::IM_A_TEAPOT }))
            .route("/ok", get(|| async { "fine" }))
            .layer(axum::middleware::from_fn(json_errors))
    }

    fn get_req(uri: &str) -> Request {
        Request::builder()
            .uri(uri)
            .body(Body::empty())
            .expect("request")
    }

    #[tokio::test]
    async fn plain_and_empty_error_answers_become_json_with_their_status() {
        let (s, v) = answer(app(), get_req("/text")).await;
        assert_eq!(s, StatusCode::BAD_REQUEST);
        assert_eq!(v["error"]["code"], "bad_request");
        assert_eq!(v["error"]["message"], "plain words");
        let (s, v) = answer(app(), get_req("/empty")).await;
        assert_eq!(s, StatusCode::REQUEST_TIMEOUT);
        assert_eq!(v["error"]["code"], "timeout");
        let (s, v) = answer(app(), get_req("/teapot")).await;
        assert_eq!(s, StatusCode::IM_A_TEAPOT);
        assert_eq!(v["error"]["code"], "http_error");
        // Successes pass untouched.
        let response = app().oneshot(get_req("/ok")).await.expect("infallible");
        assert_eq!(response.status(), StatusCode::OK);
    }

    /// Every code a client can meet is in openapi.yaml's Error enum.
    #[test]
    fn every_error_code_is_documented() {
        let enum_line = crate::api::OPENAPI_YAML
            .lines()
            .find(|l| l.trim_start().starts_with("enum: [bad_request"))
            .expect("the Error code enum in openapi.yaml");
        let errors = [
            ApiError::BadRequest(String::new()),
            ApiError::BadArchive(String::new()),
            ApiError::Unauthorized,
            ApiError::NotFound(String::new()),
            ApiError::NoRoute(String::new()),
            ApiError::MethodNotAllowed {
                method: String::new(),
                path: String::new(),
            },
            ApiError::NotReady {
                id: String::new(),
                status: String::new(),
            },
            ApiError::Conflict(String::new()),
            ApiError::EmptyField(String::new()),
            ApiError::TooLarge(String::new()),
            ApiError::UriTooLong(String::new()),
            ApiError::HeadersTooLarge(String::new()),
            ApiError::Timeout(String::new()),
            ApiError::UnsupportedMediaType(String::new()),
            ApiError::DimensionMismatch(String::new()),
            ApiError::EncoderMismatch(String::new()),
            ApiError::InvalidEdit(String::new()),
            ApiError::StagingFull {
                message: String::new(),
                retry_after_s: 1,
            },
            ApiError::QueueFull {
                capacity: 1,
                retry_after_s: 1,
            },
            ApiError::Busy {
                waiting: 1,
                retry_after_s: 1,
            },
            ApiError::EncoderUnavailable(String::new()),
            ApiError::ShuttingDown,
            ApiError::Internal(String::new()),
            ApiError::Http {
                status: StatusCode::IM_A_TEAPOT,
                message: String::new(),
            },
        ];
        let documented: Vec<&str> = enum_line
            .split_once('[')
            .and_then(|(_, rest)| rest.split_once(']'))
            .map(|(list, _)| list.split(',').map(str::trim).collect())
            .unwrap_or_default();
        for e in &errors {
            let code = e.code();
            assert!(
                documented.contains(&code),
                "{code} is not in openapi.yaml's Error enum"
            );
        }
    }

    #[tokio::test]
    async fn long_targets_and_large_heads_are_refused_in_json() {
        let long = format!("/ok?{}", "a".repeat(MAX_URI_BYTES));
        let (s, v) = answer(app(), get_req(&long)).await;
        assert_eq!(s, StatusCode::URI_TOO_LONG);
        assert_eq!(v["error"]["code"], "uri_too_long");
        let mut req = get_req("/ok");
        for i in 0..=MAX_HEADER_COUNT {
            req.headers_mut().insert(
                header::HeaderName::from_bytes(format!("x-h{i}").as_bytes()).expect("name"),
                HeaderValue::from_static("1"),
            );
        }
        let (s, v) = answer(app(), req).await;
        assert_eq!(s, StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE);
        assert_eq!(v["error"]["code"], "headers_too_large");
        let mut req = get_req("/ok");
        req.headers_mut().insert(
            "x-big",
            HeaderValue::from_str(&"b".repeat(MAX_HEADER_BYTES)).expect("value"),
        );
        let (s, _) = answer(app(), req).await;
        assert_eq!(s, StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE);
        // Just under the limits: served.
        let ok = format!("/ok?{}", "a".repeat(MAX_URI_BYTES - 4));
        let response = app().oneshot(get_req(&ok)).await.expect("infallible");
        assert_eq!(response.status(), StatusCode::OK);
    }
}
