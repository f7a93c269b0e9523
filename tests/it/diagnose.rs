//! Distillations whose thresholds do not fit the scene: a constructed scene whose masks are all
//! below τ_noise warns with the cause, and its zero-cluster result is an error through the CLI
//! (nothing written) and a failed job on the server (never "ready").

use std::path::Path;
use std::process::Command;

use serde_json::Value;

use crate::server::{accepted_id, client, small_toy, tar_gz, upload, wait_status, Server};

/// Far above any mask of the small toy (its masks reach a few hundred Gaussians at most).
const NOISE_ABOVE_EVERY_MASK: &str = "100000";

/// `lightsplat distill --backend cpu -q --noise NOISE --out OUT SCENE`.
fn distill(scene: &Path, out: &Path, noise: &str) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args([
            "distill",
            "--backend",
            "cpu",
            "-q",
            "--noise",
            noise,
            "--out",
        ])
        .arg(out)
        .arg(scene)
        .output()
        .unwrap()
}

#[test]
fn cli_refuses_a_field_without_clusters_and_says_why() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("toy");
    small_toy(&scene);
    let out = tmp.path().join("field");
    let o = distill(&scene, &out, NOISE_ABOVE_EVERY_MASK);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning: ") && stderr.contains("masks had fewer than τ_noise = 100000"),
        "{stderr}"
    );
    assert!(
        stderr.contains("the distillation produced no clusters"),
        "{stderr}"
    );
    assert!(stderr.contains("try --noise "), "{stderr}");
    assert!(
        !out.join("field.safetensors").exists(),
        "a field was written"
    );

    // The same scene at a τ_noise that fits it (20) distills with clusters and no warning.
    let o = distill(&scene, &out, "20");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(!stderr.contains("warning"), "{stderr}");
    let meta: Value =
        serde_json::from_slice(&std::fs::read(out.join("meta.json")).unwrap()).unwrap();
    assert!(
        meta["distill"].get("warnings").is_none(),
        "{}",
        meta["distill"]
    );
}

#[test]
fn server_fails_the_job_of_a_field_without_clusters_with_the_cause() {
    let tmp = tempfile::tempdir().unwrap();
    small_toy(&tmp.path().join("toy"));
    let s = Server::start(&tmp.path().join("data"), &[], &[]);
    let c = client();
    let r = upload(
        &c,
        &s,
        tar_gz(&tmp.path().join("toy")),
        &format!("?name=sparse&noise={NOISE_ABOVE_EVERY_MASK}"),
    );
    let id = accepted_id(r);
    // Waits for "failed"; a "ready" scene never gets there and fails the wait.
    let v = wait_status(&c, &s, &id, "failed");
    assert_eq!(v["error"]["code"], "invalid_parameters", "{v}");
    let message = v["error"]["message"].as_str().unwrap();
    assert!(message.contains("produced no clusters"), "{message}");
    assert!(
        message.contains("masks had fewer than τ_noise = 100000"),
        "{message}"
    );
    s.stop();
}
