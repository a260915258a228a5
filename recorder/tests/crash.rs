//! Crash safety with the real binary: `kill -9` mid-recording, then
//! `recorder recover`, keeps every message received up to at least
//! (kill time − flush interval); a restarted daemon recovers leftovers by
//! itself; a full disk stops the scene with a clear error and leaves a
//! file that ends on a whole chunk.

use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::{now_ns, Recorder, SceneRequest};
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_schemas::meta::SceneKind;
use donkit_schemas::msg::{self, MessageKind, RawImage};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

const FLUSH_MS: u64 = 200;

fn image(i: u64, stamp_ns: u64, w: u32, h: u32) -> Vec<u8> {
    let mut data = vec![0u8; (w * h * 3) as usize];
    for (k, b) in data.iter_mut().enumerate() {
        *b = (k as u64 ^ i.wrapping_mul(2_654_435_761)).to_le_bytes()[0];
    }
    msg::encode(&RawImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(stamp_ns)),
        frame_id: "cam".into(),
        width: w,
        height: h,
        step: w * 3,
        encoding: "rgb8".into(),
        data: data.into(),
    })
}

fn spawn_recorder(dir: &Path, port: u16, scene: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_recorder"))
        .args(["record", "--scene", scene, "--kind", "sequence", "--output"])
        .arg(dir)
        .args(["--flush-interval-ms", &FLUSH_MS.to_string(), "--mode", "peer", "--no-multicast", "--listen"])
        .arg(format!("tcp/127.0.0.1:{port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawning the recorder binary")
}

/// A publisher of `kind` on `key` that blocks rather than drops (the
/// tests count what arrives), once the recorder has subscribed to it:
/// within `within` (a liveness bound on a loaded 2-core CI machine, not a
/// speed test).
fn blocking_publisher(
    s: &zenoh::Session,
    key: &'static str,
    kind: MessageKind,
    within: Duration,
) -> zenoh::pubsub::Publisher<'static> {
    let p = s
        .declare_publisher(key)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .encoding(kind.zenoh_encoding())
        .wait()
        .unwrap();
    let t0 = Instant::now();
    while !p.matching_status().wait().unwrap().matching() {
        assert!(t0.elapsed() < within, "the recorder never subscribed to {key}");
        std::thread::sleep(Duration::from_millis(10));
    }
    p
}

/// Publish images at ~50 Hz until `stop_after`, returning (wall ns at put, stamp ns) per message.
fn publish_for(port: u16, stop_after: Duration) -> (zenoh::Session, Vec<(u64, u64)>) {
    let s = zenoh::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap()).wait().unwrap();
    // The recorder binary starts beside the other tests of this file (once seen > 20 s).
    let p = blocking_publisher(&s, "cell/cam/color/image", MessageKind::RawImage, Duration::from_secs(90));
    let t0 = Instant::now();
    let mut sent = Vec::new();
    let mut i = 0;
    while t0.elapsed() < stop_after {
        let stamp = now_ns();
        p.put(image(i, stamp, 64, 48)).wait().unwrap();
        sent.push((now_ns(), stamp));
        i += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    (s, sent)
}

fn stamps_in(path: &Path) -> Vec<u64> {
    let buf = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&buf).unwrap().map(|m| m.unwrap().publish_time).collect()
}

#[test]
fn kill_9_then_recover_keeps_everything_older_than_the_flush_interval() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut child = spawn_recorder(dir.path(), port, "crash");
    let (session, sent) = publish_for(port, Duration::from_millis(2500));
    let kill_ns = now_ns();
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    session.close().wait().unwrap();

    let part = dir.path().join("crash_000.mcap.part");
    assert!(part.exists(), "the unfinished file keeps its temporary name");
    let out = Command::new(env!("CARGO_BIN_EXE_recorder")).arg("recover").arg(&part).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let fixed = dir.path().join("crash_000.mcap");
    assert!(fixed.exists() && !part.exists());
    let got: std::collections::HashSet<u64> = stamps_in(&fixed).into_iter().collect();
    // Received by t is on disk by t + queue latency + flush interval; allow
    // 300 ms of transport and queue latency (tests run in parallel on 2 cores).
    let horizon = kill_ns - (FLUSH_MS + 300) * 1_000_000;
    let must: Vec<u64> = sent.iter().filter(|(put, _)| *put < horizon).map(|x| x.1).collect();
    assert!(must.len() > 50, "published {} before the horizon", must.len());
    let missing: Vec<&u64> = must.iter().filter(|s| !got.contains(s)).collect();
    assert!(missing.is_empty(), "{} of {} messages lost: {missing:?}", missing.len(), must.len());
    // And the recovered file is a proper MCAP with summary and the scene record.
    let buf = std::fs::read(&fixed).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("summary rebuilt");
    assert!(summary.metadata_indexes.iter().any(|m| m.name == "scene"));
    assert_eq!(usize::try_from(summary.stats.unwrap().message_count).unwrap(), got.len());
}

#[test]
fn a_restarted_daemon_recovers_leftovers_before_recording() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut child = spawn_recorder(dir.path(), port, "again");
    let (session, sent) = publish_for(port, Duration::from_millis(1200));
    child.kill().unwrap();
    child.wait().unwrap();
    session.close().wait().unwrap();
    let cfg = RecorderConfig { output_dir: dir.path().to_owned(), status_interval_ms: 0, ..RecorderConfig::default() };
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(free_port()), &[]).build(None).unwrap()).unwrap();
    let st = rec.status();
    assert_eq!(st.recovered.len(), 1, "{st:?}");
    // A new recording of the same scene continues the part numbering.
    rec.start_scene(&SceneRequest::new("again", SceneKind::Sequence)).unwrap();
    rec.flush().unwrap();
    let st = rec.shutdown();
    assert!(st.files[0].ends_with("again_001.mcap"), "{:?}", st.files);
    let n = stamps_in(&dir.path().join("again_000.mcap")).len();
    assert!(n > 0 && n <= sent.len());
}

fn tmpfs(dir: &Path, bytes: u64) -> Option<TmpfsGuard> {
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
        .arg(dir)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    ok.then(|| TmpfsGuard(dir.to_owned()))
}

struct TmpfsGuard(PathBuf);

impl Drop for TmpfsGuard {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn disk_full_stops_the_scene_with_a_clear_error_and_a_readable_file() {
    let dir = tempfile::tempdir().unwrap();
    let Some(_mount) = tmpfs(dir.path(), 3 << 20) else {
        // Mounting needs root; CI runs as root, so there this test always runs.
        assert!(std::env::var_os("CI").is_none(), "CI must be able to mount a tmpfs for the disk-full test");
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    };
    let port = free_port();
    let cfg = RecorderConfig {
        output_dir: dir.path().to_owned(),
        status_interval_ms: 0,
        flush_interval_ms: 50,
        compression: donkit_recorder::config::Compression::None,
        ..RecorderConfig::default()
    };
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap()).unwrap();
    rec.start_scene(&SceneRequest::new("full", SceneKind::Sequence)).unwrap();
    let s = zenoh::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap()).wait().unwrap();
    let p = blocking_publisher(&s, "cell/cam/color/image", MessageKind::RawImage, Duration::from_mins(1));
    let mut i = 0;
    let t0 = Instant::now();
    while rec.status().state != "error" {
        assert!(t0.elapsed() < Duration::from_mins(1), "the disk never filled: {:?}", rec.status());
        p.put(image(i, now_ns(), 160, 120)).wait().unwrap();
        i += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    let st = rec.shutdown();
    s.close().wait().unwrap();
    let err = st.last_error.clone().unwrap();
    assert!(err.starts_with("disk full:") && err.contains("full_000.mcap.part"), "{err}");
    let t = &st.topics["/cam/color/image"];
    assert!(t.recorded > 5, "{t:?}");
    // The file ends on a whole chunk: copy it off the full disk and recover it.
    let part = dir.path().join("full_000.mcap.part");
    let elsewhere = tempfile::tempdir().unwrap();
    let copy = elsewhere.path().join("full_000.mcap.part");
    std::fs::copy(&part, &copy).unwrap();
    let r = donkit_recorder::recover::recover(&copy, None).unwrap();
    assert!(r.tail.is_none(), "no torn chunk after truncation: {:?}", r.tail);
    assert!(r.messages > 0 && r.messages <= t.recorded, "{r:?} vs {t:?}");
}

#[test]
fn files_split_by_size_with_part_numbers_and_latched_statics() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let cfg = RecorderConfig {
        output_dir: dir.path().to_owned(),
        status_interval_ms: 0,
        split_size_bytes: 200_000,
        ..RecorderConfig::default()
    };
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap()).unwrap();
    let s = zenoh::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap()).wait().unwrap();
    let stat = blocking_publisher(&s, "cell/tf_static", MessageKind::FrameTransforms, Duration::from_mins(1));
    let p = blocking_publisher(&s, "cell/cam/color/image", MessageKind::RawImage, Duration::from_mins(1));
    let static_tf = msg::FrameTransforms {
        transforms: vec![donkit_schemas::geom::Pose::IDENTITY.to_frame_transform("world", "cam", 0)],
    };
    stat.put(msg::encode(&static_tf)).wait().unwrap();
    // Latched only once received: wait for it rather than for a fixed time.
    let t0 = Instant::now();
    while rec.status().topics.get("/tf_static").map_or(0, |t| t.received) < 1 {
        assert!(t0.elapsed() < Duration::from_mins(1), "{:?}", rec.status());
        std::thread::sleep(Duration::from_millis(10));
    }
    rec.start_scene(&SceneRequest::new("split", SceneKind::Sequence)).unwrap();
    for i in 0..20 {
        p.put(image(i, now_ns(), 64, 48)).wait().unwrap(); // 9 KB each: ~22 per 200 KB
    }
    let t0 = Instant::now();
    while rec.status().total(|t| t.recorded) < 20 {
        assert!(t0.elapsed() < Duration::from_mins(1), "{:?}", rec.status());
        std::thread::sleep(Duration::from_millis(10));
    }
    for i in 20..60 {
        p.put(image(i, now_ns(), 64, 48)).wait().unwrap();
    }
    let t0 = Instant::now();
    while rec.status().topics.get("/cam/color/image").map_or(0, |t| t.recorded) < 60 {
        assert!(t0.elapsed() < Duration::from_mins(1), "{:?}", rec.status());
        std::thread::sleep(Duration::from_millis(10));
    }
    rec.stop_scene().unwrap();
    rec.flush().unwrap();
    let st = rec.shutdown();
    s.close().wait().unwrap();
    assert!(st.files.len() >= 2, "{:?}", st.files);
    let mut images = 0;
    for (k, f) in st.files.iter().enumerate() {
        assert!(f.ends_with(&format!("split_{k:03}.mcap")), "{f}");
        let buf = std::fs::read(f).unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().unwrap();
        let scene = summary.metadata_indexes.iter().find(|m| m.name == "scene").unwrap();
        let meta = mcap::read::metadata(&buf, scene).unwrap();
        assert_eq!(meta.metadata["part"], k.to_string());
        let msgs: Vec<_> = mcap::MessageStream::new(&buf).unwrap().map(Result::unwrap).collect();
        assert_eq!(msgs[0].channel.topic, "/tf_static", "latched static transforms open every part");
        images += msgs.iter().filter(|m| m.channel.topic == "/cam/color/image").count();
    }
    assert_eq!(images, 60, "every image in exactly one part");
}
