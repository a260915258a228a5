//! The recorder in a ROS 2 cell: a publisher written independently of the
//! recorder (`tests/python/ros2_publisher.py`: `rosbags` serializes the CDR,
//! `eclipse-zenoh` publishes with rmw_zenoh's keys, attachment and
//! liveliness tokens, or zenoh-bridge-ros2dds's) and a recorder on real Zenoh
//! sessions on loopback. Every good message is recorded once, byte for
//! byte; `/tf_static`, published before the recorder existed, still arrives;
//! the camera topics, published only once the recorder's subscriber token
//! is seen, arrive; bad input is counted with its reason; the file decodes
//! with `mcap-ros2-support` and `rosbags`.

use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::{Recorder, SceneRequest};
use donkit_recorder::ros2::{Ros2Settings, Ros2Source, Ros2Style};
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_schemas::meta::SceneKind;
use std::io::{BufRead as _, BufReader};
use std::process::{Command, Stdio};

const COLOR: &str = "/camera/camera/color/image_raw";

fn record(style: &str, ros2_style: Ros2Style, custom_msg: bool) {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    // A ROS install's share/ with one message package of the cell's own.
    let share = dir.path().join("share");
    if custom_msg {
        std::fs::create_dir_all(share.join("my_msgs/msg")).unwrap();
        std::fs::write(share.join("my_msgs/msg/Custom.msg"), "uint32 value\n").unwrap();
    }
    let mut py = Command::new(donkit_tests::python())
        .arg(donkit_tests::workspace_root().join("tests/python/ros2_publisher.py"))
        .args(["--style", style, "--listen", &format!("tcp/127.0.0.1:{port}"), "--frames", "20"])
        .args(custom_msg.then_some("--custom-known"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(py.stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    // /tf_static is out; the recorder joins late.
    std::thread::sleep(std::time::Duration::from_millis(300));
    let cfg = RecorderConfig {
        output_dir: dir.path().to_owned(),
        status_interval_ms: 0,
        ros2: Ros2Settings {
            msg_path: if custom_msg { vec![share.clone()] } else { Vec::new() },
            source: vec![Ros2Source {
                style: ros2_style,
                domain: 0,
                namespace: String::new(),
                topics: vec!["**".into()],
            }],
        },
        ..RecorderConfig::default()
    };
    let z = SessionSpec::loopback_peer(None, &[port]).build(None).unwrap();
    let rec = Recorder::start(cfg, z).unwrap();
    rec.start_scene(&SceneRequest::new("ros2-cell", SceneKind::Sequence)).unwrap();
    let summary: serde_json::Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    assert!(summary.get("error").is_none(), "{summary}");
    rec.flush().unwrap();
    rec.stop_scene().unwrap();
    let status = rec.shutdown();
    drop(py.stdin.take());
    let _ = py.wait();

    let file = dir.path().join("ros2-cell_000.mcap");
    let check = donkit_tests::run_python("check_ros2_mcap.py", &[&file]);
    assert_eq!(check["profile"], "ros2");
    let sent = summary["sent"].as_object().unwrap();
    for (topic, hashes) in sent {
        let t = &check["topics"][topic];
        assert_eq!(&t["sha256"], hashes, "{topic}: every message once, byte-identical, in order");
        assert_eq!(t["encoding"], "cdr");
        assert_eq!(t["schema_encoding"], "ros2msg");
        assert!(t["metadata"].as_array().unwrap().iter().any(|k| k == "offered_qos_profiles"), "{t}");
        assert!(t["type_hash"].as_str().unwrap().starts_with("RIHS01_"), "{t}");
        assert_eq!(t["mcap_ros2_decoded"], t["count"], "{topic}");
        assert_eq!(t["rosbags_decoded"], t["count"], "{topic}");
    }
    assert_eq!(sent["/tf_static"].as_array().unwrap().len(), 1);
    assert_eq!(sent[COLOR].as_array().unwrap().len(), 21, "20 frames and the big-endian one");
    assert_eq!(check["topics"][COLOR]["schema"], "sensor_msgs/msg/Image");
    let rej =
        |topic: &str, label: &str| status.topics.get(topic).and_then(|t| t.rejected.get(label)).copied().unwrap_or(0);
    assert_eq!(rej(COLOR, "undecodable"), 2, "wrong encapsulation and truncated: {:?}", status.topics.get(COLOR));
    assert_eq!(rej(COLOR, "invalid"), 1, "step × height");
    let extrinsics = "/camera/camera/extrinsics";
    if custom_msg {
        assert_eq!(check["topics"][extrinsics]["schema"], "my_msgs/msg/Custom");
        assert_eq!(rej(extrinsics, "no_definition"), 0);
    } else {
        assert!(rej(extrinsics, "no_definition") >= 1, "{:?}", status.topics.get(extrinsics));
        assert!(check["topics"].get(extrinsics).is_none());
        let why = status.not_recorded.get(extrinsics).map(String::as_str).unwrap_or_default();
        assert!(why.contains("my_msgs/Custom") && why.contains("msg_path"), "{:?}", status.not_recorded);
        assert_eq!(status.errors, 0, "a topic without a definition is not an error of the recording");
    }
    eprintln!(
        "{style}: {} topics recorded, status rejections on {COLOR}: {:?}",
        sent.len(),
        status.topics[COLOR].rejected
    );
}

#[test]
fn rmw_zenoh_cell_is_recorded_like_rosbag2() {
    record("rmw", Ros2Style::RmwZenoh, false);
}

#[test]
fn types_beyond_the_built_in_ones_are_recorded_from_msg_path() {
    record("rmw", Ros2Style::RmwZenoh, true);
}

#[test]
fn bridge_cell_is_recorded_like_rosbag2() {
    record("bridge", Ros2Style::Bridge, false);
}

/// One simulated orbit scene through the whole pipeline: cell → Zenoh →
/// recorder → preprocess, in our conventions and as ROS 2 drivers publish it.
fn pipeline(style: Option<Ros2Style>, out: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    use donkit_cell_tools::cell::{CellPublisher, PublishOptions};
    use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
    let mut c = CellSettings::default();
    c.wrist.intrinsics = donkit_schemas::calib::Intrinsics::new(160, 120, 154.0, 154.0, 80.2, 59.6);
    c.wrist.rate_hz = 2.0;
    let spec = SceneSpec::sequence("orbit", donkit_sim::motion::PathKind::Orbit, 10, 21);
    let port = free_port();
    let rec_dir = out.join("rec");
    let cfg = RecorderConfig {
        name: "pipe".into(),
        output_dir: rec_dir.clone(),
        status_interval_ms: 0,
        ros2: Ros2Settings::all_topics(style),
        ..RecorderConfig::default()
    };
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap()).unwrap();
    let z = SessionSpec::loopback_peer(None, &[port]).build(None).unwrap();
    let mut cell = match style {
        Some(s) => CellPublisher::open_ros2(z, "cell", s).unwrap(),
        None => CellPublisher::open(z, "cell").unwrap(),
    };
    rec.start_scene(&SceneRequest::new("orbit", SceneKind::Sequence)).unwrap();
    let sim = SimScene::new(&c, &spec);
    let published = cell.publish_scene(&sim, PublishOptions { speed: 0.0, ..PublishOptions::default() }).unwrap();
    let t0 = std::time::Instant::now();
    while rec.status().total(|t| t.recorded) < published.messages.len() as u64 {
        assert!(t0.elapsed() < std::time::Duration::from_secs(30), "{:?}", rec.status());
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    rec.flush().unwrap();
    rec.stop_scene().unwrap();
    cell.close();
    let status = rec.shutdown();
    assert_eq!(status.errors, 0, "{:?}", status.last_error);
    let mut s = donkit_preprocess::settings::ShardSettings {
        pairs: donkit_preprocess::settings::Pairs::Fixed(1),
        correspondences: 32,
        ..Default::default()
    };
    s.tables.match_pairs = 20;
    s.tables.geometric_pairs = 10;
    let ds = out.join("ds");
    donkit_preprocess::dataset::run(&donkit_preprocess::dataset::RunOptions {
        inputs: vec![rec_dir],
        output: ds.clone(),
        settings: s,
        progress: false,
    })
    .unwrap();
    ["matches/orbit.npz", "geometric/orbit.npz", "frames/orbit.json"]
        .iter()
        .map(|p| ((*p).to_owned(), std::fs::read(ds.join(p)).unwrap()))
        .collect()
}

#[test]
fn a_ros2_cell_gives_the_same_tables_as_our_conventions() {
    let dir = tempfile::tempdir().unwrap();
    let ours = pipeline(None, &dir.path().join("foxglove"));
    for style in [Ros2Style::RmwZenoh, Ros2Style::Bridge] {
        let theirs = pipeline(Some(style), &dir.path().join(format!("{style:?}")));
        for name in ["matches/orbit.npz", "geometric/orbit.npz"] {
            assert!(ours[name] == theirs[name], "{style:?}: {name} differs from the Foxglove-payload run");
        }
        let m: std::collections::BTreeMap<String, donkit_format::npy::Array> =
            donkit_format::npy::parse_npz(&theirs["matches/orbit.npz"]).unwrap().into_iter().collect();
        assert_eq!(m["uv_a"].shape, [20, 200, 2], "{style:?}: a full match table");
        let frames: serde_json::Value = serde_json::from_slice(&theirs["frames/orbit.json"]).unwrap();
        assert_eq!(frames["frames"].as_array().unwrap().len(), 10);
    }
}
