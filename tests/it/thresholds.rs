//! `thresholds=auto`: τ_contrib and τ_noise derived from the scene. The same synthetic room at
//! two densities gets τ_noise in proportion to the memberships its views gather, keeps clusters
//! at both, and records how; `auto` with an explicit τ is refused by the CLI and the server.

use std::process::Command;

use lightsplat_bench::synth::{self, SynthPreset, SynthSpec};
use lightsplat_core::distill::{self, DistillParams, Silent, Thresholds};
use lightsplat_core::render::CpuBackend;
use lightsplat_core::scene::SceneSource;
use serde_json::Value;

use crate::server::{accepted_id, client, small_toy, tar_gz, upload, wait_status, Server};

/// The tiny room re-densified to `gaussians`, distilled with `thresholds`.
fn distill_room(
    dir: &std::path::Path,
    gaussians: usize,
    thresholds: Thresholds,
    encoder: &lightsplat_text::TextEncoder,
) -> distill::DistillReport {
    let spec = SynthSpec {
        gaussians,
        views: 8,
        width: 160,
        height: 120,
        images: false,
        ..SynthSpec::preset(SynthPreset::Tiny, 3)
    };
    if !dir.join("gt/synth.json").exists() {
        synth::generate(dir, &spec, encoder, &|_, _, _| {}).unwrap();
    }
    let source = SceneSource::open(dir).unwrap();
    let g = source.load_gaussians(false).unwrap();
    let params = DistillParams {
        noise: 50,
        thresholds,
        ..DistillParams::default()
    };
    distill::distill(&source, &g, &CpuBackend, &params, &Silent)
        .unwrap()
        .1
}

#[test]
fn auto_scales_tau_noise_with_the_density_and_records_how() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("thresholds=auto on two densities")
    else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let sparse_dir = tmp.path().join("30k");
    let dense_dir = tmp.path().join("120k");
    let sparse = distill_room(&sparse_dir, 30_000, Thresholds::Auto, &encoder);
    let dense = distill_room(&dense_dir, 120_000, Thresholds::Auto, &encoder);
    let preset_dense = distill_room(&dense_dir, 120_000, Thresholds::Preset, &encoder);

    for r in [&sparse, &dense] {
        let c = r
            .calibration
            .as_ref()
            .expect("auto records its calibration");
        assert_eq!(c.views.len(), 3, "{c:?}");
        assert_eq!((c.contrib, c.noise), (r.params.contrib, r.params.noise));
        assert_eq!((c.preset_contrib, c.preset_noise), (0.04, 50));
        assert!(c.contrib >= 0.04 / 16.0 && c.contrib <= 0.16, "{c:?}");
        assert!(r.counts.clusters_nonempty > 3, "{:?}", r.counts);
        assert!(r.timings.calibrate > 0.0);
    }
    assert!(preset_dense.calibration.is_none());
    assert_eq!(
        preset_dense.params.noise, 50,
        "preset thresholds are left as they are"
    );

    // Four times the Gaussians: the views gather more memberships, and τ_noise follows them.
    let (cs, cd) = (
        sparse.calibration.as_ref().unwrap(),
        dense.calibration.as_ref().unwrap(),
    );
    let members = cd.members_per_view / cs.members_per_view;
    let noise = dense.params.noise as f64 / sparse.params.noise as f64;
    assert!(
        members > 1.8,
        "memberships grew only {members}×: {cs:?} {cd:?}"
    );
    assert!(
        (noise / members - 1.0).abs() < 0.1,
        "τ_noise grew {noise}×, the memberships {members}×"
    );
}

#[test]
fn auto_with_an_explicit_threshold_is_refused_by_the_cli_and_the_server() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("toy");
    small_toy(&scene);
    let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(["distill", "--backend", "cpu", "-q", "--thresholds", "auto"])
        .args(["--noise", "20", "--out"])
        .arg(tmp.path().join("field"))
        .arg(&scene)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains("thresholds=auto derives τ_contrib and τ_noise"),
        "{stderr}"
    );
    assert!(!tmp.path().join("field").exists());

    let s = Server::start(&tmp.path().join("data"), &[], &[]);
    let c = client();
    let body = tar_gz(&scene);
    let r = upload(&c, &s, body.clone(), "?thresholds=auto&contrib=0.02");
    assert_eq!(r.status().as_u16(), 400);
    let v: Value = r.json().unwrap();
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("contrib cannot be given with it"),
        "{v}"
    );
    let r = upload(&c, &s, body.clone(), "?thresholds=bogus");
    assert_eq!(r.status().as_u16(), 400);

    // auto alone: the scene becomes ready and says what was derived.
    let r = upload(&c, &s, body, "?thresholds=auto");
    let id = accepted_id(r);
    let v = wait_status(&c, &s, &id, "ready");
    assert_eq!(v["params"]["thresholds"], "auto", "{v}");
    let cal = &v["calibration"];
    assert_eq!(cal["preset_noise"], 200, "{v}");
    assert!(cal["noise"].as_u64().unwrap() >= 1, "{v}");
    assert!(cal["contrib"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(cal["views"].as_array().unwrap().len(), 3, "{v}");
    s.stop();
}
