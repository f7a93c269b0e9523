//! The web viewer in a real browser: the real `serve --demo` on a free port, driven by
//! `web/test/e2e.mjs` (puppeteer-core and the system's Chromium, WebGL2 on SwiftShader). The
//! script checks each step (the list, the 3D view, a query's highlight against the server's own
//! mask, picking, segmentation, edits, uploads, a failed scene's error, the 2D fallback, the API
//! key) and writes a screenshot of each to `web/test/screenshots/`.
//!
//! It needs node, Chromium and `web/node_modules` (`scripts/setup.sh --test` installs all three); without
//! them it skips with a message, and under `REQUIRE_BROWSER=1` (`scripts/test.sh`, CI) it fails.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::server::{broken_toy, client, small_toy, tar_gz, Server};

fn chromium() -> PathBuf {
    std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"))
}

/// Why the browser test cannot run here, if it cannot.
fn missing(web: &Path) -> Option<String> {
    let node = Command::new("node").arg("--version").output();
    if !matches!(node, Ok(ref o) if o.status.success()) {
        return Some("node is not installed (scripts/setup.sh installs it)".into());
    }
    if !chromium().is_file() {
        return Some(format!(
            "no Chromium at {} (scripts/setup.sh --test installs Debian's chromium; CHROMIUM=path for another)",
            chromium().display()
        ));
    }
    if !web.join("node_modules/puppeteer-core").is_dir() {
        return Some("web/node_modules is missing (scripts/setup.sh runs npm ci in web/)".into());
    }
    None
}

#[test]
fn viewer_in_headless_chromium() {
    let root = lightsplat_testkit::workspace_root();
    let web = root.join("web");
    if let Some(why) = missing(&web) {
        lightsplat_testkit::skip_or_fail::<()>("REQUIRE_BROWSER", "browser test", why);
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let s = Server::start(&data, &["--demo"], &[]);
    let c = client();
    let page = c.get(s.url("/")).send().unwrap().text().unwrap();
    if !page.contains("/assets/app-") {
        lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_BROWSER",
            "browser test",
            "the viewer was not built into this binary (scripts/setup/build-web.sh, then cargo build)",
        );
        return;
    }
    // A second server that wants an API key.
    let key = "browser-test-key-0123456789";
    let key_file = tmp.path().join("key");
    std::fs::write(&key_file, key).unwrap();
    let keyed = Server::start(
        &tmp.path().join("keyed"),
        &["--demo", "--api-key-file", key_file.to_str().unwrap()],
        &[],
    );

    let good_dir = tmp.path().join("good-toy");
    small_toy(&good_dir);
    let good = tmp.path().join("good-toy.tar.gz");
    std::fs::write(&good, tar_gz(&good_dir)).unwrap();
    let bad_dir = tmp.path().join("broken-toy");
    broken_toy(&bad_dir);
    let bad = tmp.path().join("broken-toy.tar.gz");
    std::fs::write(&bad, tar_gz(&bad_dir)).unwrap();

    let shots = web.join("test/screenshots");
    let started = Instant::now();
    let status = Command::new("node")
        .arg(web.join("test/e2e.mjs"))
        .args(["--base", &s.base])
        .arg("--out")
        .arg(&shots)
        .arg("--good")
        .arg(&good)
        .arg("--bad")
        .arg(&bad)
        .args(["--keyed-base", &keyed.base, "--key", key])
        .env("CHROMIUM", chromium())
        .status()
        .expect("run node web/test/e2e.mjs");
    let took = started.elapsed();
    assert!(
        status.success(),
        "{} browser step(s) failed (see the lines above and the screenshots in {})",
        status.code().unwrap_or(-1),
        shots.display()
    );
    println!(
        "browser steps passed in {:.0} s; screenshots in {}",
        took.as_secs_f64(),
        shots.display()
    );
    keyed.stop();
    s.stop();
}
