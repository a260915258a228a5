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

fn record(style: &str, ros2_style: Ros2Style) {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut py = Command::new(donkit_tests::python())
        .arg(donkit_tests::workspace_root().join("tests/python/ros2_publisher.py"))
        .args(["--style", style, "--listen", &format!("tcp/127.0.0.1:{port}"), "--frames", "20"])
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
            msg_path: Vec::new(),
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
    assert!(rej("/camera/camera/extrinsics", "no_definition") >= 1, "{:?}", status.topics.keys().collect::<Vec<_>>());
    assert!(check["topics"].get("/camera/camera/extrinsics").is_none());
    eprintln!(
        "{style}: {} topics recorded, status rejections on {COLOR}: {:?}",
        sent.len(),
        status.topics[COLOR].rejected
    );
}

#[test]
fn rmw_zenoh_cell_is_recorded_like_rosbag2() {
    record("rmw", Ros2Style::RmwZenoh);
}

#[test]
fn bridge_cell_is_recorded_like_rosbag2() {
    record("bridge", Ros2Style::Bridge);
}
