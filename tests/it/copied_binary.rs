//! A copied or installed `lightsplat` needs nothing from the source tree it was built from: its
//! default text tower when nothing is installed, the bundled test encoder, is compiled into the
//! binary. A build that still opened `models/test-encoder/model.onnx` by its source-tree path
//! would pass here as long as that tree is there, so to see this test catch one, run it against
//! such a build with the folder hidden, e.g. (as root, in a private mount namespace, so nothing
//! else running in the tree is disturbed):
//!
//! ```text
//! unshare -m sh -c 'mount --bind "$(mktemp -d)" models/test-encoder &&
//!   LIGHTSPLAT_TEST_BIN=/path/to/old/lightsplat REQUIRE_ORT=1 target/debug/deps/it-HASH copied_binary'
//! ```

use std::path::PathBuf;
use std::process::Command;

/// The binary under test: `LIGHTSPLAT_TEST_BIN` (another build, e.g. one without the fix) or
/// this workspace's.
fn binary() -> PathBuf {
    std::env::var_os("LIGHTSPLAT_TEST_BIN")
        .filter(|b| !b.is_empty())
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_lightsplat").into())
        .into()
}

#[test]
fn a_copy_in_an_empty_directory_embeds_with_the_bundled_test_encoder() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("copied binary embeds") else {
        return;
    };
    // test_encoder_or_skip found it; the copy gets it explicitly, as an installation would.
    let runtime = lightsplat_text::find_runtime_library().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (bin, cwd, cache) = (
        dir.path().join("bin"),
        dir.path().join("cwd"),
        dir.path().join("cache"),
    );
    for d in [&bin, &cwd, &cache] {
        std::fs::create_dir(d).unwrap();
    }
    let copy = bin.join("lightsplat");
    std::fs::copy(binary(), &copy).expect("copy the lightsplat binary");

    let text = "a red chair";
    // An empty cache (so no installed CLIP is the default) and no LIGHTSPLAT_MODEL: the default
    // is the bundled test encoder, and the copy's working directory is empty.
    let out = Command::new(&copy)
        .args(["embed", text])
        .current_dir(&cwd)
        .env_remove("LIGHTSPLAT_MODEL")
        .env_remove("RUST_LOG")
        .env("LIGHTSPLAT_CACHE", &cache)
        .env("ORT_DYLIB_PATH", &runtime)
        .output()
        .expect("run the copied lightsplat");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the copied binary failed: {stderr}");
    assert!(stderr.contains("the bundled test encoder"), "{stderr}");
    let got: Vec<f32> = serde_json::from_slice(&out.stdout).unwrap();
    let want = encoder.encode(text).unwrap();
    assert_eq!(got.len(), want.len());
    let worst = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "differs from the test encoder by {worst}");
}
