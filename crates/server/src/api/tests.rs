//! The router against openapi.yaml.

use super::common::*;
use super::*;
use crate::service::Service;
use crate::work::WorkGate;
use axum::body::Body;
use std::sync::Arc;
use tokio::sync::Semaphore;

/// `(METHOD, path)` of every operation in openapi.yaml.
fn documented_routes() -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut in_paths = false;
    let mut path = None;
    for line in OPENAPI_YAML.lines() {
        if line.starts_with("paths:") {
            in_paths = true;
            continue;
        }
        if in_paths && !line.starts_with(' ') && !line.is_empty() {
            in_paths = false;
        }
        if !in_paths {
            continue;
        }
        if let Some(p) = line.strip_prefix("  /") {
            path = Some(format!("/{}", p.trim_end_matches(':')));
        } else if let (Some(p), Some(m)) = (&path, line.strip_prefix("    ")) {
            let m = m.trim_end_matches(':');
            if ["get", "post", "delete", "put", "patch"].contains(&m) {
                out.push((m.to_uppercase(), p.clone()));
            }
        }
    }
    out.sort();
    out
}

/// An api state over an empty data directory (no encoder, the CPU backend).
fn state(dir: &std::path::Path) -> Arc<AppState> {
    use crate::service::{RequestLimits, ServiceConfig};
    use std::time::Duration;
    let service = Service::open(
        ServiceConfig {
            data: dir.join("data"),
            queue_capacity: 4,
            max_view_pixels: 1 << 24,
            archive_limits: crate::archive::ArchiveLimits {
                max_entries: 1000,
                max_unpacked_bytes: 1 << 30,
            },
            max_staging: 1 << 30,
            job_delay: Duration::ZERO,
            job_save_delay: Duration::ZERO,
            field_load_delay: Duration::ZERO,
            resident_budget: 0,
            max_attempts: 3,
            heartbeat: Duration::from_secs(5),
            limits: RequestLimits::default(),
        },
        Err("no encoder in this test".into()),
        Arc::new(lightsplat_core::render::CpuBackend),
    )
    .unwrap();
    Arc::new(AppState {
        service,
        api_key: None,
        max_upload: 1 << 30,
        work: WorkGate::new(crate::work::WORK_AT_ONCE, crate::work::WORK_PENDING_MAX),
        unpacking: Arc::new(Semaphore::new(UNPACK_AT_ONCE)),
    })
}

/// A documented path with its `{params}` filled in.
fn concrete(path: &str) -> String {
    path.replace("{id}", "0123456789abcdef")
        .replace("{eid}", "fedcba9876543210")
}

/// The router's answer to `method path`, asked directly (no server, no key).
fn answer(method: &str, path: &str) -> (u16, String) {
    use tower::ServiceExt;
    let tmp = tempfile::tempdir().unwrap();
    let state = state(tmp.path());
    let request = axum::http::Request::builder()
        .method(method)
        .uri(path)
        .body(Body::empty())
        .unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async move {
        let r = router(state).oneshot(request).await.unwrap();
        let status = r.status().as_u16();
        let bytes = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap_or_default();
        (
            status,
            v["error"]["code"].as_str().unwrap_or_default().to_string(),
        )
    })
}

/// Every documented operation is routed (its answer is not `no_route` or 405), and every
/// method a documented path does not list is a 405: the router and openapi.yaml agree,
/// asked of the router itself rather than of its source. (A route on a path openapi.yaml
/// does not name at all is not seen here; scripts/dev/api-conformance.sh probes the server.)
#[test]
fn every_documented_route_is_served_and_no_undocumented_method_is() {
    let documented = documented_routes();
    assert!(documented.len() >= 12, "{documented:?}");
    assert!(OPENAPI_YAML.starts_with("openapi: 3.1"), "OpenAPI 3.1");
    let mut paths: Vec<&String> = documented.iter().map(|(_, p)| p).collect();
    paths.dedup();
    for path in paths {
        for method in ["GET", "POST", "DELETE", "PUT", "PATCH"] {
            let listed = documented.iter().any(|(m, p)| m == method && p == path);
            let (status, code) = answer(method, &concrete(path));
            if listed {
                assert!(
                    status != 405 && code != "no_route",
                    "{method} {path} is documented but the router answers {status} {code}"
                );
            } else {
                assert_eq!(status, 405, "{method} {path} is not documented: {code}");
            }
        }
    }
}

/// `(status, content type, body)` of `method path` with `body`, asked of `state`'s router.
async fn ask(state: &Arc<AppState>, method: &str, path: &str, body: &str) -> (u16, String, String) {
    use tower::ServiceExt;
    let request = axum::http::Request::builder()
        .method(method)
        .uri(path)
        .body(Body::from(body.to_string()))
        .unwrap();
    let r = router(state.clone()).oneshot(request).await.unwrap();
    let status = r.status().as_u16();
    let content_type = r
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let bytes = axum::body::to_bytes(r.into_body(), 1 << 24).await.unwrap();
    (
        status,
        content_type,
        String::from_utf8(bytes.to_vec()).unwrap(),
    )
}

/// A metric family of an exposition text: its type and its samples.
#[derive(Debug, Default)]
struct Family {
    kind: String,
    samples: Vec<Sample>,
}

/// `name{labels} value`.
#[derive(Debug)]
struct Sample {
    name: String,
    labels: Vec<(String, String)>,
    value: f64,
}

/// Parses Prometheus text format 0.0.4 strictly: every family a `# HELP` then a `# TYPE` line,
/// then its samples, each `name{label="value",..} value` with the family's name (a histogram's
/// with `_bucket`, `_sum` or `_count`); no other lines (no `# EOF`, no blank lines).
fn parse_exposition(text: &str) -> std::collections::BTreeMap<String, Family> {
    let is_name = |s: &str| {
        !s.is_empty()
            && !s.starts_with(|c: char| c.is_ascii_digit())
            && s.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':')
    };
    let mut families = std::collections::BTreeMap::<String, Family>::new();
    let mut current: Option<String> = None;
    let mut helped: Option<String> = None;
    assert!(text.ends_with('\n'), "the text ends with a newline");
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# HELP ") {
            let (name, help) = rest.split_once(' ').expect("HELP name text");
            assert!(is_name(name) && !help.is_empty(), "{line}");
            assert!(!families.contains_key(name), "{name} twice");
            helped = Some(name.to_string());
            continue;
        }
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').expect("TYPE name type");
            assert_eq!(
                helped.take().as_deref(),
                Some(name),
                "HELP before TYPE: {line}"
            );
            assert!(["counter", "gauge", "histogram"].contains(&kind), "{line}");
            families.insert(
                name.to_string(),
                Family {
                    kind: kind.to_string(),
                    samples: Vec::new(),
                },
            );
            current = Some(name.to_string());
            continue;
        }
        assert!(
            !line.starts_with('#') && !line.is_empty(),
            "stray line {line:?}"
        );
        let (series, value) = line.rsplit_once(' ').expect("name value");
        let value: f64 = match value {
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("value of {line}")),
        };
        let (name, labels) = match series.split_once('{') {
            None => (series, Vec::new()),
            Some((name, rest)) => {
                let inner = rest.strip_suffix('}').expect("labels end with }");
                let labels = inner
                    .split(',')
                    .map(|pair| {
                        let (k, v) = pair.split_once('=').expect("label=\"value\"");
                        assert!(is_name(k), "{line}");
                        let v = v.strip_prefix('"').and_then(|v| v.strip_suffix('"'));
                        (k.to_string(), v.expect("quoted value").to_string())
                    })
                    .collect();
                (name, labels)
            }
        };
        let family = current.as_deref().expect("a sample after a TYPE");
        let kind = &families[family].kind;
        let belongs = if kind == "histogram" {
            ["_bucket", "_sum", "_count"]
                .iter()
                .any(|s| name.strip_suffix(s) == Some(family))
        } else {
            name == family
        };
        assert!(belongs, "{name} is no sample of the {kind} {family}");
        let entry = families.get_mut(family).unwrap();
        entry.samples.push(Sample {
            name: name.to_string(),
            labels,
            value,
        });
    }
    families
}

/// The value of the sample `name` with exactly `labels`.
fn sample(
    families: &std::collections::BTreeMap<String, Family>,
    name: &str,
    labels: &[(&str, &str)],
) -> Option<f64> {
    families.values().flat_map(|f| &f.samples).find_map(|s| {
        let same = s.labels.len() == labels.len()
            && s.labels
                .iter()
                .zip(labels)
                .all(|((k, v), (k2, v2))| k == k2 && v == v2);
        (s.name == name && same).then_some(s.value)
    })
}

/// The real `/metrics` route, scraped from the router: the content type is the one
/// openapi.yaml documents, the text parses as Prometheus text format 0.0.4, every family the
/// document lists is there (and none it does not), with the label sets the docs and the tests
/// grep for, and a counter goes up after the request that counts.
#[test]
fn metrics_route_serves_the_documented_families_in_the_text_format() {
    let tmp = tempfile::tempdir().unwrap();
    let state = state(tmp.path());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (status, content_type, text) = rt.block_on(ask(&state, "GET", "/metrics", ""));
    assert_eq!(status, 200);
    assert_eq!(content_type, "text/plain; version=0.0.4; charset=utf-8");

    // What openapi.yaml says of /metrics: its media type, the format, the family names.
    let doc = OPENAPI_YAML
        .split("\n  /metrics:\n")
        .nth(1)
        .and_then(|rest| rest.split("\n  /").next())
        .expect("openapi.yaml documents /metrics");
    assert!(doc.contains("text/plain:"), "{doc}");
    assert!(doc.contains("format 0.0.4"), "{doc}");
    let mut documented: Vec<&str> = doc
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .filter(|w| w.starts_with("lightsplat_"))
        .collect();
    documented.sort();
    documented.dedup();

    // A family without a sample yet is not written at all: the jobs' outcomes appear once a
    // job ended (checked below).
    let families = parse_exposition(&text);
    let served: Vec<&str> = families.keys().map(String::as_str).collect();
    let mut expected = documented.clone();
    expected.retain(|n| *n != "lightsplat_jobs_finished_total");
    assert_eq!(
        served, expected,
        "the served families are the documented ones\n{text}"
    );
    for (name, f) in &families {
        let counter = name.ends_with("_total");
        assert_eq!(f.kind == "counter", counter, "{name} is a {}", f.kind);
        let histogram = name.ends_with("_seconds");
        assert_eq!(f.kind == "histogram", histogram, "{name} is a {}", f.kind);
    }
    for state in ["queued", "running", "ready", "failed", "canceled"] {
        assert_eq!(
            sample(&families, "lightsplat_scenes", &[("state", state)]),
            Some(0.0)
        );
    }
    for kind in ["object", "chunk", "job_message"] {
        let v = sample(
            &families,
            "lightsplat_orphans_removed_total",
            &[("kind", kind)],
        );
        assert_eq!(v, Some(0.0), "{kind}");
    }
    assert!(text.contains("\nlightsplat_orphans_removed_total{kind=\"job_message\"} 0\n"));
    assert_eq!(
        sample(&families, "lightsplat_queue_capacity", &[]),
        Some(4.0)
    );
    for kind in ["select", "segment"] {
        let count = "lightsplat_query_seconds_count";
        assert_eq!(sample(&families, count, &[("kind", kind)]), Some(0.0));
        for le in ["0.0005", "1", "5", "+Inf"] {
            let bucket = "lightsplat_query_seconds_bucket";
            assert_eq!(
                sample(&families, bucket, &[("kind", kind), ("le", le)]),
                Some(0.0)
            );
        }
    }
    for le in ["0.5", "1", "3600", "+Inf"] {
        let bucket = "lightsplat_job_seconds_bucket";
        assert_eq!(
            sample(&families, bucket, &[("le", le)]),
            Some(0.0),
            "le {le}"
        );
    }

    // An upload without a body is refused, and counted; a job that ends is counted by outcome
    // and timed.
    let refused = "lightsplat_uploads_total";
    assert_eq!(
        sample(&families, refused, &[("result", "refused")]),
        Some(0.0)
    );
    let (status, _, _) = rt.block_on(ask(&state, "POST", "/scenes", ""));
    assert!((400..500).contains(&status), "{status}");
    state.service.metrics.job_finished("ready", Some(12.5));
    let (_, _, text) = rt.block_on(ask(&state, "GET", "/metrics", ""));
    let families = parse_exposition(&text);
    let served: Vec<&str> = families.keys().map(String::as_str).collect();
    assert_eq!(
        served, documented,
        "the served families are the documented ones\n{text}"
    );
    let ready = sample(
        &families,
        "lightsplat_jobs_finished_total",
        &[("outcome", "ready")],
    );
    assert_eq!(ready, Some(1.0));
    assert_eq!(families["lightsplat_jobs_finished_total"].samples.len(), 1);
    assert_eq!(
        sample(&families, "lightsplat_job_seconds_sum", &[]),
        Some(12.5)
    );
    for (le, n) in [("10", 0.0), ("30", 1.0), ("+Inf", 1.0)] {
        let bucket = "lightsplat_job_seconds_bucket";
        assert_eq!(sample(&families, bucket, &[("le", le)]), Some(n), "le {le}");
    }
    assert_eq!(
        sample(&families, refused, &[("result", "refused")]),
        Some(1.0)
    );
    assert_eq!(
        sample(&families, refused, &[("result", "accepted")]),
        Some(0.0)
    );
    assert!(
        text.contains("\nlightsplat_uploads_total{result=\"refused\"} 1\n"),
        "{text}"
    );
}
