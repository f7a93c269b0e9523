//! # lightsplat-testkit
//!
//! Test-only helpers shared by every crate of the workspace (a dev-dependency — or, for
//! `lightsplat-text`, a dependency only behind its `test-support` feature — and depending on
//! nothing itself so any crate's unit tests can use it). Tests that need something optional —
//! the shared test data, ONNX Runtime, a GPU adapter, Chromium, a NATS server, strace, a Python
//! with plyfile or safetensors — skip with a `SKIP:` line when it is absent, unless the matching
//! switch (`REQUIRE_TESTDATA`, `REQUIRE_ORT`, `REQUIRE_GPU`, `REQUIRE_BROWSER`, `REQUIRE_NATS`,
//! `REQUIRE_STRACE`, `REQUIRE_PLYFILE`, `REQUIRE_SAFETENSORS`) is set, as CI sets them: then the
//! absence fails the test instead of hiding it. A switch is set when its value is anything but
//! empty or `0` ([`required`]); every test asks through [`required`] or [`skip_or_fail`].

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

#[cfg(test)]
mod tests {
    use super::*;

    /// Unset, empty and `0` are off; anything else is on. (A name of its own, so no other test
    /// reads or writes it while this one runs.)
    #[test]
    fn a_switch_is_on_unless_unset_empty_or_zero() {
        const NAME: &str = "LIGHTSPLAT_TESTKIT_SELF_TEST_SWITCH";
        std::env::remove_var(NAME);
        assert!(!required(NAME), "unset");
        for (value, on) in [
            ("", false),
            ("0", false),
            ("1", true),
            ("yes", true),
            ("00", true),
        ] {
            std::env::set_var(NAME, value);
            assert_eq!(required(NAME), on, "{NAME}={value:?}");
        }
        std::env::remove_var(NAME);
    }

    #[test]
    fn skip_or_fail_skips_when_the_switch_is_off_and_panics_when_it_is_on() {
        const NAME: &str = "LIGHTSPLAT_TESTKIT_SELF_TEST_SKIP";
        std::env::set_var(NAME, "0");
        assert_eq!(skip_or_fail::<u8>(NAME, "self test", "absent"), None);
        std::env::set_var(NAME, "1");
        let panic = std::panic::catch_unwind(|| skip_or_fail::<u8>(NAME, "self test", "absent"))
            .expect_err("a set switch fails the test");
        std::env::remove_var(NAME);
        let msg = panic.downcast_ref::<String>().cloned().unwrap_or_default();
        assert_eq!(
            msg,
            format!("{NAME} is set but self test cannot run: absent")
        );
    }
}
