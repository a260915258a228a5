//! The live view beyond loopback, as an operator starts it: the recorder
//! refuses a non-loopback live address without TLS and a token, and with
//! `--insecure-live` serves it with one warning, however many clients come.
#![cfg(feature = "live")]

use donkit_recorder::zconf::free_port;
use std::io::{Read as _, Write as _};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

fn recorder(dir: &std::path::Path, live: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_recorder"));
    c.args(["record", "--scene", "live", "--kind", "sequence", "--output"])
        .arg(dir)
        .args(["--mode", "peer", "--no-multicast", "--listen"])
        .arg(format!("tcp/127.0.0.1:{}", free_port()))
        .args(["--live", live])
        .args(extra)
        .env("DONKIT_LOG", "warn,zenoh=error")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

#[test]
fn beyond_loopback_without_tls_and_a_token_is_refused_unless_insecure_and_then_warned_once() {
    let dir = tempfile::tempdir().unwrap();
    let out = recorder(dir.path(), "0.0.0.0:0", &["--duration", "1"]).output().unwrap();
    assert!(!out.status.success(), "started a live view beyond loopback without TLS or a token");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("live.addr") && err.contains("--insecure-live") && err.contains("--live-token-file"), "{err}");
    assert!(std::fs::read_dir(dir.path()).map_or(0, Iterator::count) == 0, "nothing recorded: {err}");

    // A token alone is not enough.
    let token = dir.path().join("token");
    std::fs::write(&token, "0123456789abcdef0123").unwrap();
    let out = recorder(dir.path(), "0.0.0.0:0", &["--duration", "1", "--live-token-file", token.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());

    let port = free_port();
    let child =
        recorder(dir.path(), &format!("0.0.0.0:{port}"), &["--duration", "4", "--insecure-live"]).spawn().unwrap();
    // Three clients that each send a request: still one warning.
    let mut connected = 0;
    for _ in 0..100 {
        if let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) {
            let _ = s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n");
            s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
            let _ = s.read(&mut [0u8; 64]);
            connected += 1;
            if connected == 3 {
                break;
            }
        } else {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    assert_eq!(connected, 3, "the insecure live view did not listen");
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("without TLS and a token").count(), 1, "{err}");
}
