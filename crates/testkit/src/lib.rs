//! # lightsplat-testkit
//!
//! Test-only helpers shared by every crate of the workspace (a dev-dependency, never a
//! dependency, and depending on nothing itself so any crate's unit tests can use it). Tests
//! that need something optional — the shared test data, ONNX Runtime, a GPU adapter, Chromium,
//! a NATS server — skip with a `SKIP:` line when it is absent, unless the matching switch
//! (`REQUIRE_TESTDATA`, `REQUIRE_ORT`, `REQUIRE_GPU`, `REQUIRE_BROWSER`, `REQUIRE_NATS`) is set,
//! as CI sets them: then the absence fails the test instead of hiding it.

use std::path::PathBuf;

/// Whether the switch `name` (e.g. `REQUIRE_GPU`) is set to anything but empty or `0`.
pub fn required(name: &str) -> bool {
    std::env::var_os(name).is_some_and(|v| !v.is_empty() && v != "0")
}

/// Skips (prints `SKIP: test: why`, returns `None`) or, when `switch` is set, panics with `why`.
pub fn skip_or_fail<T>(switch: &str, test: &str, why: impl std::fmt::Display) -> Option<T> {
    if required(switch) {
        panic!("{switch} is set but {test} cannot run: {why}");
    }
    println!("SKIP: {test}: {why}");
    None
}

/// The independent test data (`../shared/testdata` beside the clone, or `LIGHTSPLAT_TESTDATA`),
/// or `None` after a `SKIP:` line — a failure when `REQUIRE_TESTDATA` is set.
pub fn shared_testdata(test: &str) -> Option<PathBuf> {
    let dir = match std::env::var_os("LIGHTSPLAT_TESTDATA") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/testdata"
        )),
    };
    if dir.is_dir() {
        Some(dir)
    } else {
        skip_or_fail(
            "REQUIRE_TESTDATA",
            test,
            format!("the shared test data {} is absent", dir.display()),
        )
    }
}

/// `scene_tiny` of the shared test data (see [`shared_testdata`]).
pub fn scene_tiny(test: &str) -> Option<PathBuf> {
    let dir = shared_testdata(test)?.join("scene_tiny");
    if dir.is_dir() {
        Some(dir)
    } else {
        skip_or_fail(
            "REQUIRE_TESTDATA",
            test,
            format!("{} is absent", dir.display()),
        )
    }
}

/// The workspace root (where `models/`, `openapi.yaml` and `README.md` are).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}
