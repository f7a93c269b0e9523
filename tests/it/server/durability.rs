//! An acknowledged scene is on disk before its 202 (checked on the system calls).

use super::*;

/// docs/server.md's claim (Persistence) that an acknowledged scene survives a power cut, checked on the system calls
/// the server makes (`strace`): before the 202 the unpacked files are flushed (syncfs), the
/// staged folder renamed into the scene and both directories fsynced, the new scene directory
/// fsynced into `scenes/`, and scene.json fsynced before its rename; after the job, the field's
/// files are fsynced before they are renamed, its folder fsynced into the scene, and only then
/// is the record marked ready.
#[test]
fn an_acknowledged_scene_reaches_the_disk_before_its_202() {
    let strace = Command::new("strace").arg("-V").output();
    if !strace.is_ok_and(|o| o.status.success()) {
        lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_STRACE",
            "durability trace",
            "strace is not installed (scripts/setup.sh --test installs it)",
        );
        return;
    }
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("durability trace") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(&tmp.path().join("room"), &encoder, 5_000, 4, 5);
    let data = tmp.path().join("data");
    let log = tmp.path().join("strace.log");
    let mut traced = Command::new("strace");
    traced
        .args(["-f", "-y", "-s", "40", "-o"])
        .arg(&log)
        .args([
            "-e",
            "trace=fsync,fdatasync,syncfs,rename,renameat,renameat2,mkdir,mkdirat,write,writev,sendto,sendmsg",
            env!("CARGO_BIN_EXE_lightsplat"),
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--data",
        ])
        .arg(&data);
    let s = Server::spawn(traced);
    let c = client();
    let id = accepted_id(upload(&c, &s, tar_gz(&scene), "?noise=5"));
    wait_status(&c, &s, &id, "ready");
    // strace's own SIGKILL does not reach the traced server, and a signal to strace can leave
    // it running untraced (holding the test runner's output pipe open): signal the server
    // alone (its command line starts with the binary; strace's with `strace`), wait until it
    // is gone, and only then stop strace.
    let server_line = format!(
        "^{} serve --addr 127.0.0.1:0 --data {}$",
        regex_escape(env!("CARGO_BIN_EXE_lightsplat")),
        regex_escape(data.to_str().unwrap())
    );
    let alive = || {
        Command::new("pgrep")
            .arg("-f")
            .arg(&server_line)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    assert!(alive(), "the traced server is running");
    let _ = Command::new("pkill")
        .args(["-TERM", "-f", &server_line])
        .status();
    let deadline = Instant::now() + Duration::from_secs(30);
    while alive() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let stopped = !alive();
    if !stopped {
        let _ = Command::new("pkill")
            .args(["-KILL", "-f", &server_line])
            .status();
    }
    drop(s);
    assert!(
        stopped,
        "the traced server did not stop within 30 s of SIGTERM"
    );

    let text = std::fs::read_to_string(&log).unwrap();
    let t = Trace(text.lines().map(str::to_string).collect());
    let d = data.to_str().unwrap();
    let staging = format!("{d}/staging/{id}");
    let scene_dir = format!("{d}/scenes/{id}");
    let scenes_fd = format!("<{d}/scenes>");
    let scene_fd = format!("<{scene_dir}>");
    let accepted = t.must(0, &["HTTP/1.1 202"], "the 202");

    let flushed = t.must(
        0,
        &["syncfs(", &format!("<{staging}>")],
        "unpacked files flushed",
    );
    let moved = t.must(
        flushed,
        &[
            "rename",
            &format!("\"{staging}\""),
            &format!("\"{scene_dir}/input\""),
        ],
        "staged folder moved into the scene",
    );
    let input_synced = t.must(moved, &["fsync(", &scene_fd], "scene directory fsynced");
    let made_synced = t.must(
        0,
        &["fsync(", &scenes_fd],
        "scene directory fsynced into scenes/",
    );
    let record_tmp = t.must(
        moved,
        &["fsync(", &format!("{scene_dir}/.scene.json.tmp")],
        "record fsynced",
    );
    let record = t.must(
        record_tmp,
        &["rename", &format!("\"{scene_dir}/scene.json\"")],
        "record renamed",
    );
    let record_synced = t.must(record, &["fsync(", &scene_fd], "record's directory fsynced");
    for (line, what) in [
        (flushed, "syncfs"),
        (moved, "rename of the staged folder"),
        (input_synced, "fsync of the scene directory"),
        (made_synced, "fsync of scenes/"),
        (record_synced, "fsync after scene.json"),
    ] {
        assert!(
            line < accepted,
            "{what} (line {line}) after the 202 (line {accepted})"
        );
    }

    // The field: each file fsynced before its rename, the folder fsynced into the scene, and
    // the ready record written after both files.
    let field = format!("{scene_dir}/field");
    let made = t.must(
        accepted,
        &["mkdir", &format!("\"{field}\"")],
        "field folder made",
    );
    t.must(
        made,
        &["fsync(", &scene_fd],
        "field folder fsynced into the scene",
    );
    let mut last = made;
    for file in ["field.safetensors", "meta.json"] {
        let synced = t.must(made, &["fsync(", &format!("{field}/.{file}.tmp")], file);
        let renamed = t.must(synced, &["rename", &format!("\"{field}/{file}\"")], file);
        t.must(renamed, &["fsync(", &format!("<{field}>")], file);
        last = last.max(renamed);
    }
    t.must(
        last,
        &["rename", &format!("\"{scene_dir}/scene.json\"")],
        "ready record after the field",
    );
}
