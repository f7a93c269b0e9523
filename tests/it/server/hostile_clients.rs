//! Slow and abusive clients, shutdown under them, and the frameworks' own answers as JSON errors.

use super::*;

#[test]
fn slow_headers_are_closed_and_cannot_starve_the_health_check() {
    use std::io::Read;
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(
        &tmp.path().join("data"),
        &["--header-timeout", "1", "--max-connections", "8"],
        &[],
    );
    let addr = s.base.trim_start_matches("http://").to_string();
    // Twice the connection cap of unfinished heads.
    let mut slow: Vec<_> = (0..16).map(|_| unfinished_head(&addr)).collect();
    // The health check still answers: the heads time out after 1 s and free their slots.
    let started = Instant::now();
    let r = client().get(s.url("/healthz")).send().unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "/healthz took {:?}",
        started.elapsed()
    );
    // Every slow socket was closed by the server (end of stream or a reset), none answered 200.
    for sock in &mut slow {
        sock.set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let mut buf = [0u8; 256];
        let n = sock.read(&mut buf).unwrap_or(0);
        let head = String::from_utf8_lossy(&buf[..n]).to_string();
        assert!(!head.contains(" 200 "), "a slow head was served: {head:?}");
        if n > 0 {
            // hyper may say 408 before closing; after it the stream must end.
            let rest = sock.read(&mut buf).unwrap_or(0);
            assert_eq!(rest, 0, "the connection stayed open after {head:?}");
        }
    }
    // An idle keep-alive connection is closed too, 1 s after its response.
    let mut idle = std::net::TcpStream::connect(&addr).unwrap();
    write!(idle, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    idle.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut buf = [0u8; 1024];
    let n = idle.read(&mut buf).unwrap();
    assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"));
    let started = Instant::now();
    let rest = idle.read(&mut buf).unwrap_or(0);
    assert_eq!(rest, 0);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "idle connection held {:?}",
        started.elapsed()
    );
    s.stop();
}

#[test]
fn sigterm_with_a_slow_client_exits_within_the_shutdown_grace() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = Server::start(
        &tmp.path().join("data"),
        &["--shutdown-grace", "1", "--header-timeout", "60"],
        &[],
    );
    let addr = s.base.trim_start_matches("http://").to_string();
    // An upload whose body trickles in: a request in flight that would never end by itself.
    let mut sock = stalled_upload(&addr, 10_000_000, 2);
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let _ = Command::new("kill")
        .args(["-TERM", &s.child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut exited = false;
    while Instant::now() < deadline {
        if let Ok(Some(_)) = s.child.try_wait() {
            exited = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
        // Keep the client alive and slow.
        let _ = sock.write_all(&[0]);
    }
    assert!(
        exited,
        "still running 15 s after SIGTERM with a slow client"
    );
    assert!(
        started.elapsed() < Duration::from_secs(6),
        "exited {:?} after SIGTERM (grace 1 s)",
        started.elapsed()
    );
    // Nothing of the unfinished upload is left in staging.
    assert!(entries(&tmp.path().join("data/staging")).is_empty());
}

#[test]
fn readyz_hides_the_model_path_without_the_key_and_a_refused_upload_gets_a_json_401_and_close() {
    use std::io::Read;
    let tmp = tempfile::tempdir().unwrap();
    let key_file = tmp.path().join("key");
    std::fs::write(&key_file, "k3y-for-the-readyz-test\n").unwrap();
    let model = tmp.path().join("secret-models/missing.onnx");
    let s = Server::start(
        &tmp.path().join("data"),
        &[
            "--api-key-file",
            key_file.to_str().unwrap(),
            "--encoder",
            model.to_str().unwrap(),
        ],
        &[],
    );
    let c = client();
    let open: Value = c.get(s.url("/readyz")).send().unwrap().json().unwrap();
    assert_eq!(open["text_encoder"]["available"], false, "{open}");
    let shown = open["text_encoder"]["error"].as_str().unwrap();
    assert!(
        !shown.contains("secret-models") && !shown.contains(".onnx"),
        "{open}"
    );
    let keyed: Value = c
        .get(s.url("/readyz"))
        .bearer_auth("k3y-for-the-readyz-test")
        .send()
        .unwrap()
        .json()
        .unwrap();
    let detail = keyed["text_encoder"]["error"].as_str().unwrap();
    assert!(detail.contains("missing.onnx"), "{keyed}");

    // An upload without the key: a JSON 401, and the connection is closed after it (its body
    // was not read, so the connection cannot carry another request).
    let addr = s.base.trim_start_matches("http://").to_string();
    let mut sock = std::net::TcpStream::connect(&addr).unwrap();
    write!(
        sock,
        "POST /scenes HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/gzip\r\nContent-Length: 4096\r\n\r\n"
    )
    .unwrap();
    sock.write_all(&[0u8; 4096]).unwrap();
    sock.flush().unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut answer = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match sock.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => answer.extend_from_slice(&buf[..n]),
            Err(e) => panic!(
                "reading the answer: {e} after {:?}",
                String::from_utf8_lossy(&answer)
            ),
        }
    }
    let text = String::from_utf8_lossy(&answer).to_string();
    assert!(text.starts_with("HTTP/1.1 401"), "{text:?}");
    assert!(text.contains("\"unauthorized\""), "{text:?}");
    assert!(
        text.to_ascii_lowercase().contains("connection: close"),
        "{text:?}"
    );
    s.stop();
}

/// The answers the frameworks give themselves (an id that is not UTF-8, a body past the JSON
/// limit, a long URI, many or large headers, the request timeout) are JSON errors too.
#[test]
fn framework_errors_are_json_with_their_status() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &["--request-timeout", "1"], &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    let c = client();

    let r = c.get(s.url("/scenes/%FF/select?q=a")).send().unwrap();
    let (status, code, message) = error_code(r);
    assert_eq!((status, code.as_str()), (400, "bad_request"), "{message}");
    assert!(message.contains("UTF-8"), "{message}");

    // Past the JSON body limit: 413 in JSON, not axum's text.
    let body = vec![b' '; lightsplat_server::api::MAX_JSON_BODY + 1];
    let r = c
        .post(s.url("/scenes/abc/select"))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .unwrap();
    let (status, code, _) = error_code(r);
    assert_eq!((status, code.as_str()), (413, "too_large"));

    let long = format!(
        "GET /scenes?{} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
        "a".repeat(lightsplat_server::envelope::MAX_URI_BYTES + 1)
    );
    let (status, v) = raw_request(&addr, long.as_bytes());
    assert_eq!(
        (status, &v["error"]["code"]),
        (414, &json!("uri_too_long")),
        "{v}"
    );

    let many: String = (0..150).map(|i| format!("X-H{i}: 1\r\n")).collect();
    let head = format!("GET /healthz HTTP/1.1\r\nHost: x\r\n{many}Connection: close\r\n\r\n");
    let (status, v) = raw_request(&addr, head.as_bytes());
    assert_eq!(
        (status, &v["error"]["code"]),
        (431, &json!("headers_too_large")),
        "{v}"
    );

    let big = "b".repeat(lightsplat_server::envelope::MAX_HEADER_BYTES + 1);
    let head =
        format!("GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: {big}\r\nConnection: close\r\n\r\n");
    let (status, v) = raw_request(&addr, head.as_bytes());
    assert_eq!(
        (status, &v["error"]["code"]),
        (431, &json!("headers_too_large")),
        "{v}"
    );

    // A body that stops arriving runs into --request-timeout: 408 in JSON.
    let mut sock = stalled_upload(&addr, 1 << 20, 1000);
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut answer = String::new();
    {
        use std::io::Read;
        let _ = sock.read_to_string(&mut answer);
    }
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(answer.contains("\"code\":\"timeout\""), "{answer}");

    // Still healthy.
    assert_eq!(
        c.get(s.url("/healthz")).send().unwrap().status().as_u16(),
        200
    );
    s.stop();
}
