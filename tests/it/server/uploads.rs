//! What uploads accept and refuse: bad archives, metadata bombs, timeouts, names and keys, broken PLYs, the staging budget, the pixel budget, the two-folder layout.

use super::*;

/// Bad archives (paths that climb out or are absolute, links, devices, a gzip bomb, missing
/// files, garbage, empty, too large, the wrong type) get a 4xx naming only the upload's files;
/// the server stays healthy after each, registers nothing, leaves nothing staged and writes
/// nothing outside.
#[test]
fn bad_archives_get_4xx_and_the_server_stays_healthy() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(
        &data,
        &["--max-unpacked", "3000000", "--max-upload", "2000000"],
        &[],
    );
    let mut bomb = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    bomb.write_all(&raw_tar(
        "scene/big.npy",
        tar::EntryType::Regular,
        &vec![0u8; 8 << 20],
    ))
    .unwrap();
    let bomb = bomb.finish().unwrap();
    assert!(bomb.len() < 100_000);
    let missing = {
        let mut b = tar::Builder::new(Vec::new());
        let mut h = tar::Header::new_gnu();
        h.set_size(5);
        h.set_mode(0o644);
        h.set_cksum();
        b.append_data(&mut h, "scene/README.txt", &b"hello"[..])
            .unwrap();
        b.into_inner().unwrap()
    };
    let cases: Vec<(&str, Vec<u8>, &str, u16, &str)> = vec![
        (
            "traversal",
            raw_tar("../../evil.txt", tar::EntryType::Regular, b"x"),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "absolute",
            raw_tar("/tmp/evil.txt", tar::EntryType::Regular, b"x"),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "symlink",
            raw_tar("scene/link", tar::EntryType::Symlink, b""),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "device",
            raw_tar("scene/dev", tar::EntryType::Char, b""),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        ("bomb", bomb, "application/gzip", 413, "too_large"),
        (
            "missing files",
            missing,
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "garbage",
            b"this is not an archive at all".to_vec(),
            "application/octet-stream",
            400,
            "bad_archive",
        ),
        ("empty", Vec::new(), "application/gzip", 400, "bad_archive"),
        (
            "too large",
            vec![0u8; 2_500_000],
            "application/gzip",
            413,
            "too_large",
        ),
        (
            "wrong type",
            b"{}".to_vec(),
            "application/json",
            415,
            "unsupported_media_type",
        ),
    ];
    for (what, body, ct, want_status, want_code) in cases {
        let r = c
            .post(s.url("/scenes"))
            .header("content-type", ct)
            .body(body)
            .send()
            .unwrap();
        let (status, code, msg) = error_code(r);
        assert_eq!(
            (status, code.as_str()),
            (want_status, want_code),
            "{what}: {msg}"
        );
        assert!(!msg.is_empty(), "{what}");
        // Messages name the upload's files, never the server's own directories.
        let data_dir = tmp.path().display().to_string();
        assert!(
            !msg.contains(&data_dir) && !msg.contains("staging"),
            "{what}: {msg}"
        );
        let h = c.get(s.url("/healthz")).send().unwrap();
        assert_eq!(h.status().as_u16(), 200, "after {what}");
    }
    assert!(
        entries(&data.join("scenes")).is_empty(),
        "nothing was registered"
    );
    assert!(
        entries(&data.join("staging")).is_empty(),
        "staging cleaned up"
    );
    assert!(!tmp.path().join("evil.txt").exists() && !Path::new("/tmp/evil.txt").exists());
    s.stop();
}

/// Bad upload parameters (a negative noise, an unknown one, a refinement the method does not
/// have) are a 400 naming what is wrong; nothing is registered or left staged.
#[test]
fn bad_upload_parameters_are_400_naming_them() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data, &[], &[]);
    let (status, code, msg) = error_code(
        c.post(s.url("/scenes?noise=-3"))
            .body(vec![1])
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"), "{msg}");
    let (status, code, msg) = error_code(
        c.post(s.url("/scenes?bogus=1"))
            .body(vec![1])
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"), "{msg}");
    for (query, names) in [
        ("method=fast", "fast"),
        ("method=refined&without=speed", "speed"),
        ("without=merge", "method=refined"),
    ] {
        let (status, code, msg) = error_code(
            c.post(s.url(&format!("/scenes?{query}")))
                .body(vec![1])
                .send()
                .unwrap(),
        );
        assert_eq!(
            (status, code.as_str()),
            (400, "bad_request"),
            "{query}: {msg}"
        );
        assert!(msg.contains(names), "{query}: {msg}");
    }
    assert!(
        entries(&data.join("scenes")).is_empty(),
        "nothing was registered"
    );
    assert!(
        entries(&data.join("staging")).is_empty(),
        "staging cleaned up"
    );
    s.stop();
}

#[test]
fn archive_metadata_bombs_are_refused_without_allocating_them() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &["--max-entries", "1000"], &[]);
    let c = client();
    // A GNU long-name entry declaring 1 GiB, 1 KiB of it present, gzipped to ~1 KB.
    let mut h = tar::Header::new_gnu();
    h.as_old_mut().name[..13].copy_from_slice(b"././@LongLink");
    h.set_entry_type(tar::EntryType::GNULongName);
    h.set_size(1 << 30);
    h.set_cksum();
    let mut t = h.as_bytes().to_vec();
    t.extend_from_slice(&[b'a'; 1024]);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&t).unwrap();
    let r = upload(&c, &s, gz.finish().unwrap(), "");
    let (status, code, message) = error_code(r);
    assert_eq!((status, code.as_str()), (400, "bad_archive"), "{message}");
    assert!(message.contains("declares 1073741824 bytes"), "{message}");

    // A zip whose directory record claims 60 000 entries: refused before it is parsed.
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    w.start_file("scene/a.txt", zip::write::SimpleFileOptions::default())
        .unwrap();
    w.write_all(b"hello").unwrap();
    let mut z = w.finish().unwrap().into_inner();
    let at = z.len() - 22;
    z[at + 8..at + 10].copy_from_slice(&60000u16.to_le_bytes());
    z[at + 10..at + 12].copy_from_slice(&60000u16.to_le_bytes());
    let r = c
        .post(s.url("/scenes"))
        .header("content-type", "application/zip")
        .body(z)
        .send()
        .unwrap();
    let (status, code, message) = error_code(r);
    assert_eq!((status, code.as_str()), (400, "bad_archive"), "{message}");
    assert!(message.contains("more than 1000 entries"), "{message}");
    // Nothing was left in staging.
    assert!(entries(&tmp.path().join("data/staging")).is_empty());
    s.stop();
}

#[test]
fn an_upload_stopped_by_the_request_timeout_leaves_nothing_in_staging() {
    use std::io::Read;
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let s = Server::start(&data, &["--request-timeout", "2"], &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    // Promise 10 MB, send 1 MB of a gzip stream, then stall.
    let mut sock = stalled_upload(&addr, 10_000_000, 1 << 20);
    let staging = data.join("staging");
    let deadline = Instant::now() + Duration::from_secs(10);
    while entries(&staging).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!entries(&staging).is_empty(), "the upload was never staged");
    // The timeout answers (408) and the partial file goes with it.
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut answer = [0u8; 64];
    let n = sock.read(&mut answer).unwrap_or(0);
    let head = String::from_utf8_lossy(&answer[..n]).to_string();
    assert!(head.starts_with("HTTP/1.1 408"), "{head:?}");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !entries(&staging).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        entries(&staging).is_empty(),
        "left behind: {:?}",
        entries(&staging)
    );
    drop(sock);
    s.stop();
}

#[test]
fn bearer_scheme_is_case_insensitive_and_scene_names_are_bounded_printable_text() {
    let tmp = tempfile::tempdir().unwrap();
    let key_file = tmp.path().join("key");
    std::fs::write(&key_file, "k3y-for-the-scheme-test\n").unwrap();
    let s = Server::start(
        &tmp.path().join("data"),
        &["--api-key-file", key_file.to_str().unwrap()],
        &[],
    );
    let c = client();
    for scheme in ["Bearer", "bearer", "BEARER", "BeArEr"] {
        let r = c
            .get(s.url("/scenes"))
            .header("authorization", format!("{scheme} k3y-for-the-scheme-test"))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200, "{scheme}");
    }
    for wrong in [
        "Basic k3y-for-the-scheme-test",
        "Bearerk3y-for-the-scheme-test",
        "k3y-for-the-scheme-test",
    ] {
        let r = c
            .get(s.url("/scenes"))
            .header("authorization", wrong)
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 401, "{wrong}");
    }
    let auth = "bearer k3y-for-the-scheme-test";
    small_toy(&tmp.path().join("toy"));
    let body = tar_gz(&tmp.path().join("toy"));
    for (name, why) in [
        ("room%0Aforged%20log%20line", "control character"),
        (&"n".repeat(300)[..], "longer than 256"),
    ] {
        let r = c
            .post(s.url(&format!("/scenes?name={name}")))
            .header("authorization", auth)
            .header("content-type", "application/gzip")
            .body(body.clone())
            .send()
            .unwrap();
        let (status, code, message) = error_code(r);
        assert_eq!((status, code.as_str()), (400, "bad_request"), "{message}");
        assert!(message.contains(why), "{message}");
    }
    let r = c
        .post(s.url("/scenes?name=a%20room%20%C3%A9t%C3%A9"))
        .header("authorization", auth)
        .header("content-type", "application/gzip")
        .body(body)
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    assert_eq!(r.json::<Value>().unwrap()["name"], "a room été");
    s.stop();
}

#[test]
fn a_broken_or_empty_ply_is_refused_at_upload_not_failed_later() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &[], &[]);
    let c = client();
    let good = tmp.path().join("good");
    small_toy(&good);
    let ply = std::fs::read(good.join("point_cloud.ply")).unwrap();
    let header_end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&ply[..header_end]).to_string();
    let count_line = header
        .lines()
        .find(|l| l.starts_with("element vertex"))
        .unwrap()
        .to_string();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", ply[..ply.len() - 100].to_vec(), "truncated"),
        (
            "ascii",
            header.replace("binary_little_endian", "ascii").into_bytes(),
            "only binary_little_endian",
        ),
        (
            "empty",
            header.replace(&count_line, "element vertex 0").into_bytes(),
            "holds no Gaussians",
        ),
        (
            "huge count",
            [
                header
                    .replace(&count_line, "element vertex 4000000000")
                    .as_bytes(),
                &ply[header_end..],
            ]
            .concat(),
            "truncated",
        ),
    ];
    for (what, bytes, words) in cases {
        let dir = tmp.path().join(what.replace(' ', "-"));
        small_toy(&dir);
        std::fs::write(dir.join("point_cloud.ply"), bytes).unwrap();
        let (status, code, message) = error_code(upload(&c, &s, tar_gz(&dir), ""));
        assert_eq!(
            (status, code.as_str()),
            (400, "bad_archive"),
            "{what}: {message}"
        );
        assert!(message.contains(words), "{what}: {message}");
        assert!(
            !message.contains(&tmp.path().display().to_string()),
            "{message}"
        );
    }
    let v: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(v["scenes"].as_array().unwrap().len(), 0, "{v}");
    s.stop();
}

#[test]
fn concurrent_uploads_share_one_staging_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("toy");
    small_toy(&scene);
    let body = tar_gz(&scene);
    // Room for the toy alone (its body and what it unpacks to) and 256 KiB more.
    let limit = body.len() as u64 + tree_bytes(&scene) + (256 << 10);
    let data = tmp.path().join("data");
    let s = Server::start(&data, &["--max-staging", &limit.to_string()], &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    // Upload A stalls holding 1 MiB of body.
    let stalled = stalled_upload(&addr, 10_000_000, 1 << 20);
    let staging = data.join("staging");
    let deadline = Instant::now() + Duration::from_secs(10);
    while tree_bytes(&staging) < (1 << 20) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(tree_bytes(&staging) >= 1 << 20, "upload A was never staged");
    // Upload B fits alone but not beside A: 429 staging_full with Retry-After, nothing recorded.
    let c = client();
    let send = || upload(&c, &s, body.clone(), "?name=b&noise=20");
    let r = send();
    assert_eq!(r.status().as_u16(), 429);
    assert!(r.headers().get("retry-after").is_some());
    let v: Value = r.json().unwrap();
    assert_eq!(v["error"]["code"], "staging_full", "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("--max-staging"),
        "{v}"
    );
    let list: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(list["scenes"].as_array().map(Vec::len), Some(0), "{list}");
    // A goes away; its bytes are given back and B is accepted.
    drop(stalled);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = 0;
    while Instant::now() < deadline {
        let r = send();
        last = r.status().as_u16();
        if last == 202 {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(last, 202, "B was not accepted once A was gone");
    s.stop();
}

/// A job's memory follows its views' mask pixels, not the upload's bytes (a few MB of constant
/// 4000×3000 maps compress to nothing): views past --max-view-pixels are refused at upload.
#[test]
fn views_past_the_pixel_budget_are_refused_at_upload() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("view pixel budget") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(&tmp.path().join("room"), &encoder, 2_000, 2, 6);
    let s = Server::start(
        &tmp.path().join("data"),
        &["--max-view-pixels", "3071"],
        &[],
    );
    let c = client();
    let (status, code, message) = error_code(upload(&c, &s, tar_gz(&scene), ""));
    assert_eq!((status, code.as_str()), (413, "too_large"), "{message}");
    assert!(
        message.contains("64×48") && message.contains("--max-view-pixels"),
        "{message}"
    );
    // Nothing staged or stored.
    assert!(entries(&tmp.path().join("data/scenes")).is_empty());
    s.stop();
    // At the budget: accepted.
    let s = Server::start(
        &tmp.path().join("data"),
        &["--max-view-pixels", "3072"],
        &[],
    );
    accepted_id(upload(&c, &s, tar_gz(&scene), ""));
    s.stop();
}

/// LangSplat's two folders, as the upstream tools write them (a data folder with sparse/0 and
/// language_features/, a model folder with cameras.json and point_cloud/iteration_N/ for two
/// iterations): distilled with `-s/-m` on the command line and uploaded as an archive of the
/// two folders, they give the same field, byte for byte; the highest iteration is taken.
#[test]
fn two_folder_layout_gives_the_same_field_from_the_cli_and_an_upload() {
    let tmp = tempfile::tempdir().unwrap();
    let synth_dir = tmp.path().join("synth");
    let encoder = match lightsplat_text::test_encoder_or_skip("two-folder layout") {
        Some(e) => e,
        None => return,
    };
    let spec = SynthSpec {
        images: false,
        dim: encoder.dim(),
        ..SynthSpec::preset(SynthPreset::Tiny, 6)
    };
    synth::generate(&synth_dir, &spec, &encoder, &|_, _, _| {}).unwrap();
    let room = tmp.path().join("room");
    let (data, model) = (room.join("room"), room.join("room-output"));
    let mv = |from: &str, to: &Path| {
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::rename(synth_dir.join(from), to).unwrap();
    };
    mv("sparse", &data.join("sparse"));
    mv("language_features", &data.join("language_features"));
    mv("gt", &data.join("gt"));
    mv("cameras.json", &model.join("cameras.json"));
    mv(
        "point_cloud.ply",
        &model.join("point_cloud/iteration_30000/point_cloud.ply"),
    );
    // An earlier iteration with other Gaussians: must not be the one taken.
    let early = tmp.path().join("early");
    small_toy(&early);
    std::fs::create_dir_all(model.join("point_cloud/iteration_7000")).unwrap();
    std::fs::rename(
        early.join("point_cloud.ply"),
        model.join("point_cloud/iteration_7000/point_cloud.ply"),
    )
    .unwrap();

    let field = tmp.path().join("field");
    let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(["distill", "-s"])
        .arg(&data)
        .arg("-m")
        .arg(&model)
        .args(["--noise", "50", "--backend", "cpu", "--out"])
        .arg(&field)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("iteration 30000, the highest of 7000, 30000") && err.contains("cameras.json"),
        "{err}"
    );
    let meta: Value =
        serde_json::from_slice(&std::fs::read(field.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["scene"]["ply_iteration"], 30000, "{meta}");
    assert_eq!(
        meta["scene"]["ply"],
        "point_cloud/iteration_30000/point_cloud.ply"
    );
    assert_eq!(meta["scene"]["camera_source"], "cameras.json");

    // Either folder alone: told which one is missing.
    for (dir, want) in [(&data, "-m MODEL"), (&model, "-s DATA")] {
        let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
            .arg("distill")
            .arg(dir)
            .args(["--out"])
            .arg(tmp.path().join("nope"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(want),
            "{}: {err}",
            dir.display()
        );
    }

    // The same two folders uploaded as one archive.
    let data_dir = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data_dir, &["--backend", "cpu"], &[]);
    let gz = {
        let gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        let mut b = tar::Builder::new(gz);
        b.append_dir_all("upload", &room).unwrap();
        b.into_inner().unwrap().finish().unwrap()
    };
    let served = distilled_field(&c, &s, gz, "?noise=50");
    let local = std::fs::read(field.join("field.safetensors")).unwrap();
    assert!(served == local, "the fields differ");

    // scripts/pack-scene.sh packs only what is needed of the two folders; the same field again.
    let packed = tmp.path().join("packed.tar.gz");
    let script = lightsplat_testkit::workspace_root().join("scripts/pack-scene.sh");
    let o = Command::new("bash")
        .arg(&script)
        .arg(&data)
        .arg(&model)
        .arg(&packed)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let served = distilled_field(&c, &s, std::fs::read(&packed).unwrap(), "?noise=50");
    assert!(served == local, "the packed upload's field differs");
    s.stop();
}
