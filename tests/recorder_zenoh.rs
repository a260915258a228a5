//! The recorder against the simulated cell over real Zenoh sessions on
//! loopback (multicast scouting off, free ports): peer to peer, and through
//! a router with both sides as clients. Files are read back with the mcap
//! crate and the Python readers; every published message is there exactly
//! once, byte for byte (exact duplicate stills excepted: skipped and counted).

use donkit_cell_tools::cell::{CellPublisher, PublishOptions, Published};
use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::{Recorder, SceneRequest};
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::meta::SceneKind;
use donkit_schemas::msg::{self, MessageKind, RawImage};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use donkit_tests::{check_exactly_once, read_mcap, run_python};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn settings() -> CellSettings {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
    s.bin.intrinsics = Intrinsics::new(162, 100, 148.0, 148.0, 80.6, 50.1);
    s
}

fn recorder_cfg(dir: &Path) -> RecorderConfig {
    RecorderConfig {
        output_dir: dir.to_owned(),
        flush_interval_ms: 200,
        status_interval_ms: 0,
        ..RecorderConfig::default()
    }
}

fn fast() -> PublishOptions {
    PublishOptions { speed: 0.0, latch_period: Duration::from_hours(1), ..PublishOptions::default() }
}

/// Wait until the recorder has handled `n` messages (recorded + duplicates).
fn wait_for(rec: &Recorder, n: u64) {
    let t0 = Instant::now();
    loop {
        let s = rec.status();
        let done = s.total(|t| t.recorded + t.duplicates);
        if done >= n {
            return;
        }
        assert!(t0.elapsed() < Duration::from_mins(1), "only {done} of {n} messages arrived: {s:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    v.sort();
    v
}

fn run_scenes(rec: &Recorder, cell: &mut CellPublisher, dir: &Path) -> Vec<(Published, PathBuf)> {
    let s = settings();
    let seq = SimScene::new(&s, &SceneSpec::sequence("seq-z", PathKind::Orbit, 12, 11));
    let mut st_spec = SceneSpec::stills("stills-z", 5, 12);
    st_spec.repeat_every = 2;
    let stills = SimScene::new(&s, &st_spec);
    let mut out = Vec::new();
    let mut expected = 0;
    for (sim, kind) in [(&seq, SceneKind::Sequence), (&stills, SceneKind::Stills)] {
        rec.start_scene(&SceneRequest::new(sim.spec.id.as_str(), kind)).unwrap();
        let p = cell.publish_scene(sim, fast()).unwrap();
        expected += p.messages.len() as u64;
        wait_for(rec, expected);
        rec.stop_scene().unwrap();
        rec.flush().unwrap();
        out.push((p, dir.join(format!("{}_000.mcap", sim.spec.id))));
    }
    assert_eq!(files(dir), out.iter().map(|x| x.1.clone()).collect::<Vec<_>>());
    out
}

#[test]
fn peer_to_peer_both_scene_kinds() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let rec =
        Recorder::start(recorder_cfg(dir.path()), SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap())
            .unwrap();
    let mut cell = CellPublisher::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap(), "cell").unwrap();
    let scenes = run_scenes(&rec, &mut cell, dir.path());
    cell.close();
    let status = rec.shutdown();
    assert_eq!(status.errors, 0, "{status:?}");
    assert_eq!(check_exactly_once(&scenes[0].0, &scenes[0].1), 0);
    // Configurations 0, 2 and 4 were triggered twice: colour and depth skipped each time.
    assert_eq!(check_exactly_once(&scenes[1].0, &scenes[1].1), 6);
    let paths: Vec<PathBuf> = scenes.iter().map(|s| s.1.clone()).collect();
    assert_eq!(status.topics["/bin_camera/color/image"].duplicates, 3);
    assert_eq!(status.topics["/bin_camera/depth/image"].duplicates, 3);
    assert_eq!(status.total(|t| t.dropped), 0);
    assert_eq!(status.total(|t| t.upstream_missed), 0);

    // Images are byte-identical to what the simulator rendered.
    let (msgs, meta) = read_mcap(&paths[0]);
    assert_eq!(meta["scene"]["id"], "seq-z");
    assert_eq!(meta["scene"]["kind"], "sequence");
    let sim = SimScene::new(&settings(), &SceneSpec::sequence("seq-z", PathKind::Orbit, 12, 11));
    let colors: Vec<_> = msgs.iter().filter(|m| m.topic == "/wrist_camera/color/image").collect();
    assert_eq!(colors.len(), 12);
    for (i, m) in colors.iter().enumerate() {
        let img: RawImage = msg::decode(MessageKind::RawImage, &m.data).unwrap();
        assert_eq!(img.data.as_ref(), sim.truth(i as u32).frame.rgb.as_slice());
        assert!(m.log_time >= m.publish_time, "log_time is the (later) receive time");
    }

    // The independent readers agree.
    let refs: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
    let report = run_python("check_mcap.py", &refs);
    for p in &paths {
        let (msgs, _) = read_mcap(p);
        assert_eq!(report[p.to_str().unwrap()]["messages"].as_u64().unwrap(), msgs.len() as u64);
    }
    let st = &report[paths[1].to_str().unwrap()];
    assert_eq!(st["topics"]["/bin_camera/color/image"]["count"], 5);
    assert_eq!(st["compression"], serde_json::json!(["lz4"]));
}

#[test]
fn through_a_router_with_clients() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let router = zenoh::open(SessionSpec::loopback_router(port).build(None).unwrap()).wait().unwrap();
    let rec =
        Recorder::start(recorder_cfg(dir.path()), SessionSpec::loopback_client(port).build(None).unwrap()).unwrap();
    let mut cell = CellPublisher::open(SessionSpec::loopback_client(port).build(None).unwrap(), "cell").unwrap();
    let scenes = run_scenes(&rec, &mut cell, dir.path());
    cell.close();
    let status = rec.shutdown();
    router.close().wait().unwrap();
    assert_eq!(status.errors, 0);
    assert_eq!(check_exactly_once(&scenes[0].0, &scenes[0].1), 0);
    assert_eq!(check_exactly_once(&scenes[1].0, &scenes[1].1), 6);
}

#[test]
fn control_and_status_over_zenoh() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut cfg = recorder_cfg(dir.path());
    cfg.name = "rec-ctl".into();
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap()).unwrap();
    let client = zenoh::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap()).wait().unwrap();
    let ask = |body: serde_json::Value| -> serde_json::Value {
        let t0 = Instant::now();
        loop {
            let replies = client
                .get("cell/@recorder/rec-ctl/control")
                .payload(body.to_string())
                .timeout(Duration::from_secs(2))
                .wait()
                .unwrap();
            if let Ok(r) = replies.recv() {
                let s = r.result().unwrap();
                return serde_json::from_slice(&s.payload().to_bytes()).unwrap();
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "no reply from the recorder");
        }
    };
    let r = ask(serde_json::json!({"cmd": "start", "id": "ctl/../scene 1", "kind": "stills"}));
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["scene"], "ctl____scene_1", "ids are sanitised before they become file names");
    let r = ask(serde_json::json!({"cmd": "status"}));
    assert_eq!(r["status"]["name"], "rec-ctl");
    let r = ask(serde_json::json!({"cmd": "start", "id": "x", "kind": "stills", "role": "bogus"}));
    assert_eq!(r["ok"], false);
    assert!(r["error"].as_str().unwrap().contains("bogus"));
    let r = ask(serde_json::json!({"cmd": "dance"}));
    assert_eq!(r["ok"], false);
    // Ids, kinds and roles become file names and metadata: each checked, with a clear error.
    let r = ask(serde_json::json!({"cmd": "start", "id": "", "kind": "stills"}));
    assert_eq!(r["ok"], false, "{r}");
    assert!(r["error"].as_str().unwrap().contains("id"), "{r}");
    let r = ask(serde_json::json!({"cmd": "start", "id": "x", "kind": "movie"}));
    assert_eq!(r["ok"], false, "{r}");
    assert!(r["error"].as_str().unwrap().contains("movie"), "{r}");
    let r = ask(serde_json::json!({"cmd": "start", "id": "x", "kind": "stills", "role": "invariance:spin"}));
    assert!(r["error"].as_str().unwrap().contains("invariance:spin"), "{r}");
    let r = ask(serde_json::json!({"cmd": "stop"}));
    assert_eq!(r["ok"], true);
    rec.flush().unwrap();
    let status = rec.shutdown();
    client.close().wait().unwrap();
    assert_eq!(status.files.len(), 1);
    assert!(status.files[0].ends_with("ctl____scene_1_000.mcap"));
    let (_, meta) = read_mcap(Path::new(&status.files[0]));
    assert_eq!(meta["scene"]["requested_id"], "ctl/../scene 1");
}

#[test]
fn bad_input_is_counted_and_never_stops_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let rec =
        Recorder::start(recorder_cfg(dir.path()), SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap())
            .unwrap();
    rec.start_scene(&SceneRequest::new("bad", SceneKind::Sequence)).unwrap();
    let s = zenoh::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap()).wait().unwrap();
    let raw_enc = MessageKind::RawImage.zenoh_encoding();
    let img = |w: u32, h: u32, step: u32, enc: &str, len: usize, stamp_ns: u64| -> Vec<u8> {
        msg::encode(&RawImage {
            timestamp: Some(donkit_schemas::timestamp_from_ns(stamp_ns)),
            frame_id: "cam".into(),
            width: w,
            height: h,
            step,
            encoding: enc.into(),
            data: vec![7; len].into(),
        })
    };
    let now = donkit_recorder::daemon::now_ns();
    let p = s
        .declare_publisher("cell/cam/color/image")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .encoding(raw_enc.as_str())
        .wait()
        .unwrap();
    let t0 = Instant::now();
    while !p.matching_status().wait().unwrap().matching() {
        assert!(t0.elapsed() < Duration::from_mins(1));
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut good = 0;
    for i in 0..10u64 {
        p.put(img(4, 2, 12, "rgb8", 24, now - 1_000_000 * (20 - i))).wait().unwrap();
        good += 1;
        match i % 5 {
            0 => p.put(vec![0xffu8; 37]).wait().unwrap(),               // garbage
            1 => p.put(img(4, 2, 12, "rgb8", 23, now)).wait().unwrap(), // wrong length
            2 => p.put(img(4, 2, 12, "yuv9", 24, now)).wait().unwrap(), // unknown encoding
            3 => p.put(img(4, 2, 12, "rgb8", 24, 0)).wait().unwrap(),   // no timestamp
            _ => p.put(img(4, 2, 12, "rgb8", 24, now + 86_400_000_000_000)).wait().unwrap(), // a day ahead
        }
    }
    let j = s
        .declare_publisher("cell/cam/notes")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .encoding("application/json")
        .wait()
        .unwrap();
    j.put("{not json").wait().unwrap();
    j.put(r#"{"ok": 1}"#).wait().unwrap();
    good += 1;
    let t0 = Instant::now();
    while rec.status().total(|t| t.received) < 22 {
        assert!(t0.elapsed() < Duration::from_mins(1), "{:?}", rec.status());
        std::thread::sleep(Duration::from_millis(10));
    }
    rec.stop_scene().unwrap();
    rec.flush().unwrap();
    let status = rec.shutdown();
    s.close().wait().unwrap();
    let t = &status.topics["/cam/color/image"];
    assert_eq!(t.recorded, 10);
    assert_eq!(t.rejected["undecodable"], 2);
    assert_eq!(t.rejected["invalid"], 4, "wrong length and unknown encoding");
    assert_eq!(t.rejected["timestamp"], 4, "zero and far-future stamps");
    assert_eq!(status.topics["/cam/notes"].rejected["undecodable"], 1);
    let (msgs, _) = read_mcap(Path::new(&status.files[0]));
    assert_eq!(msgs.len(), good);
    assert!(msgs.iter().filter(|m| m.topic == "/cam/color/image").all(|m| m.data.len() > 24));
    let notes: Vec<_> = msgs.iter().filter(|m| m.topic == "/cam/notes").collect();
    assert_eq!(notes.len(), 1);
    assert_eq!(notes[0].encoding, "json");
}
