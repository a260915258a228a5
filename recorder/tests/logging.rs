//! The recorder's stderr is a pipe that nobody reads (a systemd unit or a
//! supervisor that forgot to drain it): 10 000 bad messages must neither
//! stall ingest nor flood the log. The good messages after them are all
//! recorded, the process ends on time, and the log has a handful of lines
//! with counts.

use donkit_recorder::daemon::now_ns;
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_schemas::msg::{self, MessageKind, RawImage};
use std::io::Read as _;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn image(stamp_ns: u64, len: usize) -> Vec<u8> {
    msg::encode(&RawImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(stamp_ns)),
        frame_id: "cam".into(),
        width: 8,
        height: 4,
        step: 24,
        encoding: "rgb8".into(),
        data: vec![7u8; len].into(),
    })
}

#[test]
fn an_unread_stderr_never_stalls_ingest_and_rejections_are_rate_limited() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_recorder"))
        .args(["record", "--scene", "logs", "--kind", "sequence", "--duration", "8", "--output"])
        .arg(dir.path())
        .args(["--mode", "peer", "--no-multicast", "--listen"])
        .arg(format!("tcp/127.0.0.1:{port}"))
        .env("DONKIT_LOG", "info,zenoh=warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped()) // never read until the process has ended
        .spawn()
        .unwrap();
    let s = zenoh::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap()).wait().unwrap();
    let p = s
        .declare_publisher("cell/cam/color/image")
        .encoding(MessageKind::RawImage.zenoh_encoding())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    let t0 = Instant::now();
    while !p.matching_status().wait().unwrap().matching() {
        assert!(t0.elapsed() < Duration::from_secs(90), "recorder never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }
    // 10 000 images whose data is shorter than step × height: each is
    // rejected with a warning of ~200 bytes, 2 MB in all, 30× a pipe's buffer.
    for _ in 0..10_000 {
        p.put(image(now_ns(), 20)).wait().unwrap();
    }
    for _ in 0..20 {
        p.put(image(now_ns(), 96)).wait().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(40) {
            let _ = child.kill();
            panic!("the recorder did not end: ingest or shutdown is stalled on stderr");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut log = String::new();
    child.stderr.take().unwrap().read_to_string(&mut log).unwrap();
    assert!(status.success(), "{status}\n{log}");
    let file = dir.path().join("logs_000.mcap");
    let buf = std::fs::read(&file).unwrap_or_else(|e| panic!("{}: {e}\n{log}", file.display()));
    let images = mcap::MessageStream::new(&buf)
        .unwrap()
        .filter(|m| m.as_ref().unwrap().channel.topic == "/cam/color/image")
        .count();
    assert_eq!(images, 20, "every good message after the flood is recorded");
    let rejected = log.lines().filter(|l| l.contains("message rejected")).count();
    assert!((1..=6).contains(&rejected), "{rejected} rejection lines:\n{log}");
    assert!(log.contains("suppressed"), "{log}");
}
