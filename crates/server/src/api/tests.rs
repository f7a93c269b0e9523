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
