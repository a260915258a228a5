//! The cell network that lets no one in: the recorder with the shipped
//! mutual-TLS and access-control config (`recorder/dist/security/`), the
//! nodes with the shipped node config, each with its own certificate made
//! by the test (`donkit_cell_tools::pki`). Real Zenoh sessions on loopback.
//!
//! Tried: a node without a certificate, one whose certificate another CA
//! signed, a plain TCP node, and an intruder with a valid certificate whose
//! name the policy does not know (it tries to stop and start recordings, to
//! read the status and to publish into the recorded camera keys), a camera
//! and a monitor that try to control the recorder. None gets anything; the
//! recording is what the camera published, exactly once, the same as a run
//! without attackers; the cell controller's identity controls the recorder.

use donkit_cell_tools::cell::{CellPublisher, PublishOptions, Published};
use donkit_cell_tools::pki::CellCa;
use donkit_recorder::config::RecorderConfig;
use donkit_recorder::zconf::{free_port, SessionSpec, TlsFiles};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::msg::{self, MessageKind, RawImage};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use donkit_tests::{check_exactly_once, read_mcap, workspace_root};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use zenoh::Wait;

const NAME: &str = "rec-sec";

fn security_file(name: &str) -> PathBuf {
    workspace_root().join("recorder/dist/security").join(name)
}

/// The recorder's session: the shipped `recorder.json5` with the test's files and port.
fn recorder_config(port: u16, id: &TlsFiles) -> zenoh::Config {
    SessionSpec { listen: vec![format!("tls/127.0.0.1:{port}")], no_multicast: true, ..SessionSpec::default() }
        .with_tls(id.clone())
        .build(Some(&security_file("recorder.json5")))
        .unwrap()
}

/// A node's session: the shipped `node.json5`, connecting to the recorder as `id`.
fn node_config(port: u16, id: &TlsFiles) -> zenoh::Config {
    SessionSpec {
        mode: Some("client".into()),
        connect: vec![format!("tls/127.0.0.1:{port}")],
        no_multicast: true,
        ..SessionSpec::default()
    }
    .with_tls(id.clone())
    .build(Some(&security_file("node.json5")))
    .unwrap()
}

fn cell_settings() -> CellSettings {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
    s.bin.intrinsics = Intrinsics::new(162, 100, 148.0, 148.0, 80.6, 50.1);
    s
}

/// Ask the recorder's control key; `None` when no reply came within `wait`.
fn ask(session: &zenoh::Session, body: &serde_json::Value, wait: Duration) -> Option<serde_json::Value> {
    let replies =
        session.get(format!("cell/@recorder/{NAME}/control")).payload(body.to_string()).timeout(wait).wait().ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// The controller's request, retried until the recorder answers (links come up asynchronously).
fn control(session: &zenoh::Session, body: &serde_json::Value) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        if let Some(r) = ask(session, body, Duration::from_secs(2)) {
            return r;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "the controller got no reply to {body}");
    }
}

fn wait_recorded(rec: &donkit_recorder::daemon::Recorder, n: u64) {
    let t0 = Instant::now();
    while rec.status().total(|t| t.recorded + t.duplicates) < n {
        assert!(t0.elapsed() < Duration::from_mins(1), "only {:?} recorded", rec.status().total(|t| t.recorded));
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// What a file holds, message by message: (topic, publish time, BLAKE3 of the bytes).
fn content(path: &Path) -> Vec<(String, u64, [u8; 32])> {
    let (msgs, _) = read_mcap(path);
    let mut v: Vec<_> =
        msgs.iter().map(|m| (m.topic.clone(), m.publish_time, *blake3::hash(&m.data).as_bytes())).collect();
    v.sort();
    v
}

/// The cell's identities, made by the test's CA, and one from another CA.
struct Identities {
    recorder: TlsFiles,
    camera: TlsFiles,
    controller: TlsFiles,
    monitor: TlsFiles,
    intruder: TlsFiles,
    rogue: TlsFiles,
}

impl Identities {
    fn new(dir: &Path) -> Self {
        let ca = CellCa::new(&dir.join("certs"), "test cell CA").unwrap();
        let id = |n: &str| ca.issue(n).unwrap();
        let rogue = CellCa::new(&dir.join("rogue"), "rogue CA").unwrap().issue("cell-controller").unwrap();
        Self {
            recorder: id("recorder"),
            camera: id("wrist-camera"),
            controller: id("cell-controller"),
            monitor: id("monitor"),
            intruder: id("intruder"),
            rogue,
        }
    }
}

/// A fresh recorder on the mutual-TLS network records one scene that the
/// controller starts and stops; with `attack`, every attack is tried while
/// it records. Returns what was published and the file.
fn run(ids: &Identities, out: &Path, attack: bool) -> (Published, PathBuf) {
    let port = free_port();
    let cfg = RecorderConfig {
        name: NAME.into(),
        output_dir: out.to_owned(),
        flush_interval_ms: 200,
        status_interval_ms: 100,
        ..RecorderConfig::default()
    };
    let rec = donkit_recorder::daemon::Recorder::start(cfg, recorder_config(port, &ids.recorder)).unwrap();
    let controller = zenoh::open(node_config(port, &ids.controller)).wait().unwrap();
    let mut cell = CellPublisher::open(node_config(port, &ids.camera), "cell").unwrap();
    let scene = if attack { "attacked" } else { "clean" };
    let r = control(&controller, &serde_json::json!({"cmd": "start", "id": scene, "kind": "sequence"}));
    assert_eq!(r["ok"], true, "{r}");
    let sim = SimScene::new(&cell_settings(), &SceneSpec::sequence("sec", PathKind::Orbit, 10, 5));
    let opts = PublishOptions { speed: 0.0, latch_period: Duration::from_hours(1), ..PublishOptions::default() };
    let published = cell.publish_scene(&sim, opts).unwrap();
    if attack {
        attack_all(ids, port);
    }
    wait_recorded(&rec, published.messages.len() as u64);
    let r = control(&controller, &serde_json::json!({"cmd": "stop"}));
    assert_eq!(r["ok"], true, "{r}");
    rec.flush().unwrap();
    let status = rec.shutdown();
    assert!(status.access_control);
    // What the policy refused, by identity and kind: the attacks, counted exactly.
    let counts =
        |v: &[(&str, &[(&str, u64)])]| -> std::collections::BTreeMap<String, std::collections::BTreeMap<String, u64>> {
            v.iter()
                .map(|(who, m)| ((*who).to_owned(), m.iter().map(|(k, n)| ((*k).to_owned(), *n)).collect()))
                .collect()
        };
    let expected = if attack {
        counts(&[
            ("intruder", &[("put", 40), ("query", 3)]),
            ("monitor", &[("query", 2)]),
            ("wrist-camera", &[("query", 2)]),
        ])
    } else {
        counts(&[])
    };
    assert_eq!(status.access_denied, expected);
    cell.close();
    controller.close().wait().unwrap();
    assert_eq!(status.errors, 0, "{status:?}");
    assert_eq!(status.files.len(), 1, "only the controller's scene was recorded: {:?}", status.files);
    assert!(!status.topics.keys().any(|t| t.starts_with("/tf/")), "an intruder's keys were recorded: {status:?}");
    let path = out.join(format!("{scene}_000.mcap"));
    assert_eq!(PathBuf::from(&status.files[0]), path);
    (published, path)
}

fn attack_all(ids: &Identities, port: u16) {
    // Refused at the link: no certificate, another CA's, plain TCP.
    let no_cert = {
        let mut c = SessionSpec {
            mode: Some("client".into()),
            connect: vec![format!("tls/127.0.0.1:{port}")],
            no_multicast: true,
            ..SessionSpec::default()
        }
        .build(None)
        .unwrap();
        let ca_path = serde_json::to_string(&ids.camera.ca).unwrap();
        c.insert_json5("transport/link/tls/root_ca_certificate", &ca_path).unwrap();
        c
    };
    let refused = |what: &str, c: zenoh::Config| {
        let r = zenoh::open(c).wait();
        assert!(r.is_err(), "{what}: the session opened");
    };
    refused("no certificate", no_cert);
    refused("another CA's certificate", node_config(port, &ids.rogue));
    let mut plain = SessionSpec::loopback_client(port).build(None).unwrap();
    plain.insert_json5("transport/link/protocols", r#"["tcp"]"#).unwrap();
    refused("plain tcp", plain);

    let monitor = zenoh::open(node_config(port, &ids.monitor)).wait().unwrap();
    let intruder = zenoh::open(node_config(port, &ids.intruder)).wait().unwrap();
    // The camera's identity on a session of its own, trying the recorder's control.
    let camera = zenoh::open(node_config(port, &ids.camera)).wait().unwrap();

    // Monitoring reads the published status.
    let statuses = monitor.declare_subscriber(format!("cell/@recorder/{NAME}/status")).wait().unwrap();
    let s = statuses.recv_timeout(Duration::from_secs(10)).unwrap().expect("the monitor gets the status");
    let status: serde_json::Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
    assert_eq!(status["name"], NAME);

    let short = Duration::from_millis(1500);
    let stop = serde_json::json!({"cmd": "stop"});
    let start = serde_json::json!({"cmd": "start", "id": "evil", "kind": "stills"});
    for (who, session) in [("intruder", &intruder), ("monitor", &monitor), ("camera", &camera)] {
        for body in [&stop, &start] {
            assert_eq!(ask(session, body, short), None, "{who} was answered on the control key: {body}");
        }
    }
    let status_q = intruder.get(format!("cell/@recorder/{NAME}/status")).timeout(short).wait().unwrap();
    assert!(status_q.recv().is_err(), "the intruder read the status");
    // Images into the recorded camera key, with stamps inside the scene, and keys of its own.
    let img = RawImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(donkit_recorder::daemon::now_ns() - 1_000_000)),
        frame_id: "wrist_camera_color_optical_frame".into(),
        width: 2,
        height: 1,
        encoding: "rgb8".into(),
        step: 6,
        data: vec![255; 6].into(),
    };
    let bytes = msg::encode(&img);
    for i in 0..20u64 {
        intruder
            .put("cell/wrist_camera/color/image", bytes.clone())
            .encoding(MessageKind::RawImage.zenoh_encoding().as_str())
            .wait()
            .unwrap();
        intruder.put(format!("cell/tf/{i}"), bytes.clone()).wait().unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    for s in [monitor, intruder, camera] {
        s.close().wait().unwrap();
    }
}

#[test]
fn only_the_cells_identities_get_in_and_each_only_to_its_own_keys() {
    let dir = tempfile::tempdir().unwrap();
    let ids = Identities::new(dir.path());
    let clean = run(&ids, &dir.path().join("clean"), false);
    let attacked = run(&ids, &dir.path().join("attacked"), true);
    for (published, path) in [&clean, &attacked] {
        assert_eq!(check_exactly_once(published, path), 0);
    }
    assert_eq!(content(&clean.1), content(&attacked.1), "the attacks changed the recording");
}

#[test]
fn the_shipped_certificate_script_makes_identities_the_policy_knows() {
    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("certs");
    let script = security_file("make-certs.sh");
    let make = |args: &[&str]| {
        let out = std::process::Command::new("bash").arg(&script).arg(&certs).args(args).output().unwrap();
        assert!(out.status.success(), "make-certs.sh {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    make(&["ca", "script CA"]);
    make(&["recorder", "DNS:localhost", "IP:127.0.0.1"]);
    make(&["cell-controller"]);
    make(&["intruder"]);
    // A second CA over the first is refused (it would orphan every identity).
    let again = std::process::Command::new("bash").arg(&script).arg(&certs).arg("ca").output().unwrap();
    assert!(!again.status.success());
    let port = free_port();
    let cfg = RecorderConfig {
        name: NAME.into(),
        output_dir: dir.path().join("rec"),
        status_interval_ms: 0,
        ..RecorderConfig::default()
    };
    let rec =
        donkit_recorder::daemon::Recorder::start(cfg, recorder_config(port, &TlsFiles::in_dir(&certs, "recorder")))
            .unwrap();
    let controller = zenoh::open(node_config(port, &TlsFiles::in_dir(&certs, "cell-controller"))).wait().unwrap();
    let r = control(&controller, &serde_json::json!({"cmd": "status"}));
    assert_eq!(r["status"]["name"], NAME, "{r}");
    let intruder = zenoh::open(node_config(port, &TlsFiles::in_dir(&certs, "intruder"))).wait().unwrap();
    assert_eq!(ask(&intruder, &serde_json::json!({"cmd": "status"}), Duration::from_secs(1)), None);
    controller.close().wait().unwrap();
    intruder.close().wait().unwrap();
    let status = rec.shutdown();
    assert_eq!(status.access_denied["intruder"]["query"], 1, "{:?}", status.access_denied);
}
