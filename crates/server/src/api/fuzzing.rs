//! The request parsers of the routes, for the fuzz targets in `fuzz/` (not an API: no
//! stability, no semantics beyond "bad input is an error, never a panic").

use super::common::*;
use super::{auth::*, edits::*, export::*, files::*, scenes::*, select::*};
use axum::body::Bytes;
use axum::http::{header, HeaderMap, HeaderValue};
use std::collections::HashMap;

/// Parses `raw` as each route's query string (upload, select, render, export).
pub fn parse_query_strings(raw: &str) {
    let raw = || Some(raw.to_string());
    let _ = parse_upload_query(raw());
    if let Ok(q) = parse_query::<SelectGet>(raw()) {
        let _ = q.q.map(text_input);
        let _ = mode_of(q.mode, q.delta);
    }
    let _ = parse_query::<RenderQuery>(raw());
    if let Ok(q) = parse_query::<ExportQuery>(raw()) {
        let _ = q.clusters.as_deref().map(comma_list);
        let _ = q.classes.as_deref().map(comma_list);
    }
}

/// The key check on an arbitrary `Authorization` value, against a fixed key: what it
/// accepts must carry the bearer scheme and the key; a server without a key accepts all.
pub fn check_authorization(raw: &[u8]) {
    const KEY: &[u8] = b"fuzz-key-0123";
    let mut headers = HeaderMap::new();
    // What hyper would refuse never reaches the check.
    let Ok(value) = HeaderValue::from_bytes(raw) else {
        return;
    };
    headers.insert(header::AUTHORIZATION, value);
    assert!(carries_key(None, &headers));
    if carries_key(Some(KEY), &headers) {
        let text = std::str::from_utf8(raw).expect("an accepted value is text");
        let (scheme, token) = text
            .trim_start()
            .split_once(' ')
            .expect("an accepted value has a scheme");
        assert!(scheme.eq_ignore_ascii_case("bearer"), "scheme {scheme:?}");
        assert_eq!(token.trim().as_bytes(), KEY);
    }
    // Duplicated headers: the first one decides, and none of this panics.
    if let Ok(v) = HeaderValue::from_bytes(raw) {
        headers.append(header::AUTHORIZATION, v);
    }
    let _ = carries_key(Some(KEY), &headers);
}

/// A route's `{id}` and `{eid}` path parameters (split at the first `/`): whatever is
/// accepted names a file inside the store, never a path out of it.
pub fn check_path_ids(raw: &str) {
    let (id, eid) = match raw.split_once('/') {
        Some((id, eid)) => (id, Some(eid)),
        None => (raw, None),
    };
    let mut params = HashMap::new();
    params.insert("id".to_string(), id.to_string());
    if let Some(e) = eid {
        params.insert("eid".to_string(), e.to_string());
    }
    let safe = |s: &str| {
        !s.is_empty() && s.len() <= 64 && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
    };
    if let Ok(t) = Target::from_path(params) {
        assert!(safe(&t.id), "accepted id {:?}", t.id);
        assert!(
            t.eid.as_deref().is_none_or(safe),
            "accepted eid {:?}",
            t.eid
        );
        assert!(!t.stem().contains(['/', '\\', '.']), "stem {:?}", t.stem());
    }
    if let Ok(id) = scene_id(id) {
        assert!(safe(id), "accepted id {id:?}");
    }
}

/// Parses `body` as each route's JSON body (select, segment, edit, export).
pub fn parse_json_bodies(body: &[u8]) {
    let body = Bytes::copy_from_slice(body);
    let _ = parse_json::<SelectPost>(&body);
    let _ = parse_json::<SegmentBody>(&body);
    if let Ok(e) = parse_json::<EditBody>(&body) {
        for op in &e.ops {
            let _ = op.check();
        }
        let _ = e.selection.resolve();
    }
    if let Ok(e) = parse_json::<ExportBody>(&body) {
        let _ = e.selection.map(SelectionBody::resolve);
    }
}
