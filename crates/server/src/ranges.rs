//! Range requests as RFC 9110 (§13.1.5, §14) has them, in front of tower-http's `ServeFile`
//! (which serves single ranges and `Last-Modified` but knows no `If-Range`, answers a suffix
//! longer than the file 416, and a request for several ranges 416). The request's headers are
//! normalised first, so that:
//!
//! - `If-Range` with the file's `Last-Modified` date keeps the range; with any other
//!   validator (an entity tag — these files have none —, another date, or garbage) the
//!   range is ignored and the whole file is answered, 200;
//! - a suffix longer than the file (`bytes=-N`, N > size) is the whole file, 206;
//! - several ranges at once are answered with the whole file, 200 (a server may ignore
//!   `Range`; this one does not write multipart bodies).

use std::time::SystemTime;

use axum::http::{header, HeaderMap, HeaderValue};

/// Rewrites `headers` (a GET of a file of `len` bytes last modified at `modified`) so that
/// `ServeFile` answers as RFC 9110 says.
pub fn normalize(headers: &mut HeaderMap, len: u64, modified: Option<SystemTime>) {
    if let Some(validator) = headers.remove(header::IF_RANGE) {
        if !date_matches(&validator, modified) {
            headers.remove(header::RANGE);
        }
    }
    let Some(range) = headers.get(header::RANGE) else {
        return;
    };
    let Some(specs) = range
        .to_str()
        .ok()
        .and_then(|r| r.trim().strip_prefix("bytes="))
        .map(|s| s.split(',').map(str::trim).collect::<Vec<_>>())
    else {
        return; // not a bytes range: ServeFile answers it (416)
    };
    if specs.len() > 1 {
        headers.remove(header::RANGE);
        return;
    }
    // A suffix longer than the file selects the whole file.
    if let Some(n) = specs[0]
        .strip_prefix('-')
        .and_then(|n| n.parse::<u64>().ok())
    {
        if n > len && len > 0 {
            headers.insert(header::RANGE, HeaderValue::from_static("bytes=0-"));
        }
    }
}

/// Whether an `If-Range` value is an HTTP date equal to the file's modification time (to the
/// second, as `Last-Modified` carries it).
fn date_matches(validator: &HeaderValue, modified: Option<SystemTime>) -> bool {
    let (Some(modified), Ok(text)) = (modified, validator.to_str()) else {
        return false;
    };
    let Ok(date) = httpdate::parse_http_date(text.trim()) else {
        return false;
    };
    let secs = |t: SystemTime| {
        t.duration_since(SystemTime::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .ok()
    };
    secs(date).is_some() && secs(date) == secs(modified)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn with(pairs: &[(header::HeaderName, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(k.clone(), HeaderValue::from_str(v).unwrap());
        }
        h
    }

    fn range(h: &HeaderMap) -> Option<&str> {
        h.get(header::RANGE).map(|v| v.to_str().unwrap())
    }

    #[test]
    fn if_range_keeps_the_range_only_for_the_files_own_date() {
        let modified = SystemTime::UNIX_EPOCH + Duration::from_secs(1_700_000_000);
        let date = httpdate::fmt_http_date(modified);
        let mut h = with(&[(header::RANGE, "bytes=0-9"), (header::IF_RANGE, &date)]);
        normalize(&mut h, 100, Some(modified));
        assert_eq!(range(&h), Some("bytes=0-9"));
        assert!(h.get(header::IF_RANGE).is_none());
        for other in [
            "garbage",
            "\"an-etag\"",
            &httpdate::fmt_http_date(modified + Duration::from_secs(1)),
        ] {
            let mut h = with(&[(header::RANGE, "bytes=0-9"), (header::IF_RANGE, other)]);
            normalize(&mut h, 100, Some(modified));
            assert_eq!(range(&h), None, "If-Range {other:?}");
        }
    }

    #[test]
    fn a_long_suffix_is_the_whole_file_and_several_ranges_none() {
        let mut h = with(&[(header::RANGE, "bytes=-1000")]);
        normalize(&mut h, 100, None);
        assert_eq!(range(&h), Some("bytes=0-"));
        let mut h = with(&[(header::RANGE, "bytes=-10")]);
        normalize(&mut h, 100, None);
        assert_eq!(range(&h), Some("bytes=-10"));
        let mut h = with(&[(header::RANGE, "bytes=0-1, 5-6")]);
        normalize(&mut h, 100, None);
        assert_eq!(range(&h), None);
        let mut h = with(&[(header::RANGE, "items=0-1")]);
        normalize(&mut h, 100, None);
        assert_eq!(range(&h), Some("items=0-1"));
    }
}
