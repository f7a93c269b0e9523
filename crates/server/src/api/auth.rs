//! The API key: which routes need it and how a request carries it; the fallbacks for no route and a wrong method.

use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, HeaderValue, Method, Uri};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::ConstantTimeEq;

use crate::error::ApiError;

use super::common::*;

/// Whether `headers` carry the server's key (always true on a server without one).
pub(super) fn has_key(st: &AppState, headers: &HeaderMap) -> bool {
    carries_key(st.api_key.as_deref(), headers)
}

/// Whether `headers` carry `key` as a bearer token (always true without a key).
pub(super) fn carries_key(key: Option<&[u8]>, headers: &HeaderMap) -> bool {
    let Some(key) = key else {
        return true;
    };
    // RFC 7235: the scheme is case-insensitive ("bearer", "BEARER").
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim_start().split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, token)| token.trim())
        .unwrap_or("");
    bool::from(given.as_bytes().ct_eq(key))
}

pub(super) async fn require_key(State(st): St, req: Request, next: Next) -> Response {
    if has_key(&st, req.headers()) {
        return next.run(req).await;
    }
    // The body is not read: the connection is closed after the answer, so a refused client's
    // unread body cannot be taken for its next request.
    let mut r = ApiError::Unauthorized.into_response();
    r.headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    r
}

pub(super) async fn no_route(uri: Uri) -> ApiError {
    ApiError::NoRoute(format!("no route {}", uri.path()))
}

pub(super) async fn method_not_allowed(method: Method, uri: Uri) -> ApiError {
    ApiError::MethodNotAllowed {
        method: method.to_string(),
        path: uri.path().to_string(),
    }
}
