//! The recorder's live view against real clients: the independent Python
//! `websockets` client subscribes over the Foxglove WebSocket protocol to a
//! recorder fed by the simulated cell over Zenoh, and decodes images,
//! transforms, calibrations and the status with the schemas the server
//! advertised (the files' schemas, byte for byte). A client that never
//! reads, one that never finishes its handshake, one over the client limit
//! and one that floods are refused or cut off, and none of them changes
//! what is recorded: every published message is in the file exactly once,
//! none dropped.

use donkit_cell_tools::cell::{CellPublisher, PublishOptions, Published};
use donkit_cell_tools::live_client::{Event, LiveClient};
use donkit_recorder::config::{OverflowPolicy, RecorderConfig};
use donkit_recorder::daemon::{Recorder, SceneRequest};
use donkit_recorder::live::settings::LiveSettings;
use donkit_recorder::ros2::{Ros2Settings, Ros2Style};
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::meta::SceneKind;
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use donkit_tests::{check_exactly_once, python, workspace_root};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn cell_settings(w: u32, h: u32) -> CellSettings {
    let mut s = CellSettings::default();
    let (fw, fh) = (f64::from(w), f64::from(h));
    s.wrist.intrinsics = Intrinsics::new(w, h, 0.94 * fw, 0.94 * fw, fw / 2.0 + 0.3, fh / 2.0 - 0.1);
    s
}

fn recorder(dir: &Path, live: LiveSettings) -> (Recorder, u16, SocketAddr) {
    recorder_with(dir, live, Ros2Settings::default())
}

fn recorder_with(dir: &Path, live: LiveSettings, ros2: Ros2Settings) -> (Recorder, u16, SocketAddr) {
    let port = free_port();
    let cfg = RecorderConfig {
        ros2,
        output_dir: dir.to_owned(),
        flush_interval_ms: 200,
        status_interval_ms: 0,
        overflow: OverflowPolicy::Drop,
        live: LiveSettings { enabled: true, addr: "127.0.0.1:0".into(), ..live },
        ..RecorderConfig::default()
    };
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).unwrap()).unwrap();
    let addr = rec.live_addr().expect("the live view is on");
    (rec, port, addr)
}

/// Read until every topic of `topics` is advertised (subscribing to all), then return.
fn subscribed(addr: SocketAddr, topics: &[&str]) -> LiveClient {
    let mut c = LiveClient::connect(addr, Duration::from_secs(5)).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let t0 = Instant::now();
    loop {
        if topics.iter().all(|t| c.channels().values().any(|x| x == t)) && !c.channels().is_empty() {
            return c;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{topics:?} not advertised in 30 s; advertised: {:?}",
            c.channels()
        );
        c.next_event().unwrap();
    }
}

fn wait_until(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The tests run one after the other: one floods the machine, the others
/// measure latency.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The simulated cell publishing `sim` in real time on a thread of its own
/// (static transforms and calibrations once only: a later client gets them
/// from the live view's latch).
fn publish_live(port: u16, sim: SimScene, style: Option<Ros2Style>) -> std::thread::JoinHandle<Published> {
    std::thread::spawn(move || {
        let z = SessionSpec::loopback_peer(None, &[port]).build(None).unwrap();
        let mut cell = match style {
            Some(s) => CellPublisher::open_ros2(z, "cell", s).unwrap(),
            None => CellPublisher::open(z, "cell").unwrap(),
        };
        let opts = PublishOptions {
            speed: 1.0,
            live_clock: true,
            latch_period: Duration::from_hours(1),
            ..PublishOptions::default()
        };
        let p = cell.publish_scene(&sim, opts).unwrap();
        cell.close();
        p
    })
}

/// The independent Python client on `url` for `seconds` (trusting `ca` for
/// `wss://`), started; [`python_report`] reads what it saw.
fn python_live(url: &str, seconds: f64, ca: Option<&Path>) -> std::process::Child {
    Command::new(python())
        .arg(workspace_root().join("tests/python/live_client.py"))
        .args([url.to_owned(), seconds.to_string()])
        .args(ca)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Wait for the Python client's `ready`, then its report.
fn python_report(mut client: std::process::Child) -> serde_json::Value {
    let mut out = BufReader::new(client.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "ready");
    line.clear();
    out.read_line(&mut line).unwrap();
    assert!(client.wait().unwrap().success());
    serde_json::from_str(&line).unwrap()
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// The topics of the wrist camera as the cell publishes them.
struct Topics {
    colour: &'static str,
    depth: &'static str,
    calibration: &'static str,
}

const OURS: Topics = Topics {
    colour: "/wrist_camera/color/image",
    depth: "/wrist_camera/depth/image",
    calibration: "/wrist_camera/color/camera_info",
};

/// realsense-ros under rmw_zenoh (`tools/cell/src/ros2cell.rs`).
const REALSENSE: Topics = Topics {
    colour: "/camera/camera/color/image_raw",
    depth: "/camera/camera/aligned_depth_to_color/image_raw",
    calibration: "/camera/camera/color/camera_info",
};

#[test]
fn an_independent_client_sees_the_cell_live_and_a_stalled_one_changes_nothing() {
    live_run(None, &OURS);
}

#[test]
fn a_ros2_cell_is_shown_live_with_the_bags_schemas() {
    live_run(Some(Ros2Style::RmwZenoh), &REALSENSE);
}

fn live_run(style: Option<Ros2Style>, topics: &Topics) {
    let _serial = SERIAL.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().unwrap();
    let live =
        LiveSettings { image_max_width: 80, image_rate_hz: 5.0, status_interval_ms: 200, ..LiveSettings::default() };
    let ros2 = Ros2Settings::all_topics(style);
    let (rec, port, addr) = recorder_with(dir.path(), live, ros2);

    let settings = cell_settings(160, 120);
    let sim = SimScene::new(&settings, &SceneSpec::sequence("live-seq", PathKind::Orbit, 90, 5));
    rec.start_scene(&SceneRequest::new("live-seq", SceneKind::Sequence)).unwrap();
    let publisher = publish_live(port, sim, style);
    // This client subscribes to everything and never reads again.
    let stalled = subscribed(addr, &[topics.colour, topics.depth, "/tf"]);
    std::thread::sleep(Duration::from_millis(300));
    let report = python_report(python_live(&addr.to_string(), 2.0, None));
    let published = publisher.join().unwrap();

    let expected = published.messages.len() as u64;
    wait_until("the recording", Duration::from_secs(30), || rec.status().total(|t| t.received) >= expected);
    rec.stop_scene().unwrap();
    rec.flush().unwrap();
    drop(stalled);
    let status = rec.shutdown();

    // What the client saw, decoded with the advertised schemas.
    assert_eq!(report["errors"], serde_json::json!([]), "{report}");
    let t = &report["topics"];
    for topic in [topics.colour, topics.depth, "/tf"] {
        let n = t[topic]["count"].as_u64().unwrap_or(0);
        assert!(n > 0 && t[topic]["decoded"] == n, "{topic}: {}", t[topic]);
        let late = t[topic]["max_latency_ms"].as_f64().unwrap();
        assert!(late < 1000.0, "{topic}: {late} ms after publication");
    }
    // 30 Hz thinned to 5 Hz over 2 s, and subsampled 160 → 80 pixels.
    let colour = &t[topics.colour];
    let n = colour["count"].as_u64().unwrap();
    assert!((6..=14).contains(&n), "{n} colour images in 2 s at 5 Hz");
    assert_eq!(colour["sizes"], serde_json::json!([[80, 60, "rgb8", 240, 14400]]));
    let depth = &t[topics.depth]["sizes"][0];
    assert_eq!((&depth[0], &depth[1]), (&serde_json::json!(80), &serde_json::json!(60)), "{depth}");
    assert!(t["/tf"]["count"].as_u64().unwrap() >= 100, "transforms go at full rate (100 Hz): {}", t["/tf"]);
    // Latched before the client came; scaled with its image.
    let cal = &t[topics.calibration];
    assert_eq!(cal["calib_size"], serde_json::json!([80, 60]), "{cal}");
    assert!((cal["k"][0].as_f64().unwrap() - 0.94 * 160.0 / 2.0).abs() < 1e-9);
    assert!(t["/tf_static"]["count"].as_u64().unwrap() >= 1, "static transforms come from the latch");
    let st = &t["/@recorder/recorder/status"];
    assert!(st["count"].as_u64().unwrap() >= 5, "{st}");
    assert!(st["max_log_latency_ms"].as_f64().unwrap() < 1000.0, "{st}");
    assert_eq!(st["last"]["state"], "recording");
    assert_eq!(st["scene"], "live-seq");
    assert!(st["last"]["live"]["clients"].as_u64().unwrap() >= 2);

    // The advertised schemas are the file's, byte for byte.
    let file = dir.path().join("live-seq_000.mcap");
    let buf = std::fs::read(&file).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().unwrap();
    let mut checked = 0;
    for ch in summary.channels.values() {
        let Some(s) = &ch.schema else { continue };
        let adv = &report["schemas"][&ch.topic];
        assert_eq!(adv["name"], s.name.as_str(), "{}", ch.topic);
        assert_eq!(adv["encoding"], s.encoding.as_str(), "{}", ch.topic);
        assert_eq!(hex(adv["hex"].as_str().unwrap()), s.data.as_ref(), "{}", ch.topic);
        checked += 1;
    }
    assert!(checked >= 5, "{checked} schemas compared");

    // The stalled client changed nothing: every message once, none dropped.
    if style.is_none() {
        assert_eq!(check_exactly_once(&published, &file), 0);
    } else {
        // The publisher notes the protobuf form of what it sends as CDR:
        // count per topic (latched statics and calibrations may repeat).
        let (msgs, _) = donkit_tests::read_mcap(&file);
        for (topic, n) in &published.per_topic {
            let ros_topic = match topic.as_str() {
                "/wrist_camera/color/image" => topics.colour,
                "/wrist_camera/depth/image" => topics.depth,
                t => t,
            };
            let in_file = msgs.iter().filter(|m| m.topic == ros_topic).count() as u64;
            if ros_topic == topics.colour || ros_topic == topics.depth || ros_topic == "/tf" {
                assert_eq!(in_file, *n, "{ros_topic}");
            }
        }
    }
    assert_eq!(status.total(|t| t.dropped), 0, "{status:?}");
    assert_eq!(status.errors, 0);
}

#[test]
fn clients_over_the_limit_silent_flooding_or_stalled_are_refused_or_cut_off() {
    let _serial = SERIAL.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().unwrap();
    let live = LiveSettings {
        image_max_width: 0,
        image_rate_hz: 0.0,
        max_clients: 3,
        stall_timeout_ms: 500,
        handshake_timeout_ms: 300,
        client_backlog: 64,
        ..LiveSettings::default()
    };
    let (rec, port, addr) = recorder(dir.path(), live);
    let live = |rec: &Recorder| rec.status().live.unwrap();

    // A client that reads, in its own thread, and answers garbage with an error status.
    let mut reader = subscribed(addr, &[]);
    reader.send_text("this is not JSON").unwrap();
    let got_error = loop {
        if let Event::Control(v) = reader.next_event().unwrap() {
            if v["op"] == "status" {
                break v;
            }
        }
    };
    assert_eq!(got_error["level"], 2, "garbage gets an error status: {got_error}");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reading = {
        let stop = std::sync::Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut n = 0u64;
            reader.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                match reader.next_event() {
                    Ok(Event::Message { .. }) => n += 1,
                    Ok(Event::Closed) => break,
                    _ => {}
                }
            }
            n
        })
    };
    let mut stalled = None;
    // Never speaks: cut off after the handshake timeout.
    let mut silent = TcpStream::connect(addr).unwrap();
    let flood = LiveClient::connect(addr, Duration::from_secs(5)).unwrap();
    wait_until("three clients", Duration::from_secs(5), || live(&rec).clients == 3);
    // One too many.
    let refused = LiveClient::connect(addr, Duration::from_secs(5)).err().expect("over the limit");
    assert!(refused.to_string().contains("503"), "{refused}");
    assert_eq!(live(&rec).refused, 1);
    silent.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    assert_eq!(silent.read(&mut [0u8; 16]).unwrap_or(0), 0, "the silent client is closed");
    wait_until("the silent client cut off", Duration::from_secs(5), || live(&rec).cut_off == 1);

    // Floods past the inbound limit (1 MiB burst): cut off.
    let mut flood = flood;
    let junk = vec![b'x'; 64 << 10];
    let mut sent = 0usize;
    while sent < 8 << 20 && flood.send_text(std::str::from_utf8(&junk).unwrap()).is_ok() {
        sent += junk.len();
    }
    wait_until("the flooding client cut off", Duration::from_secs(5), || live(&rec).cut_off == 2);

    // Full-size frames at full rate until the stalled client is cut off.
    let settings = cell_settings(320, 240);
    let mut cell = CellPublisher::open(SessionSpec::loopback_peer(None, &[port]).build(None).unwrap(), "cell").unwrap();
    let mut published = Vec::new();
    for i in 0..20 {
        if live(&rec).cut_off >= 3 {
            break;
        }
        let id = format!("flood-{i}");
        let sim = SimScene::new(&settings, &SceneSpec::sequence(&id, PathKind::Orbit, 30, i));
        rec.start_scene(&SceneRequest::new(&id, SceneKind::Sequence)).unwrap();
        let opts = PublishOptions {
            speed: 0.0,
            live_clock: true,
            latch_period: Duration::from_hours(1),
            ..PublishOptions::default()
        };
        let p = cell.publish_scene(&sim, opts).unwrap();
        let expected: u64 = published
            .iter()
            .map(|(p, _): &(donkit_cell_tools::cell::Published, _)| p.messages.len() as u64)
            .sum::<u64>()
            + p.messages.len() as u64;
        wait_until("the recording", Duration::from_secs(30), || rec.status().total(|t| t.received) >= expected);
        rec.stop_scene().unwrap();
        rec.flush().unwrap();
        published.push((p, dir.path().join(format!("{id}_000.mcap"))));
        // Subscribed to the cameras once they exist, then never reads.
        stalled.get_or_insert_with(|| subscribed(addr, &["/wrist_camera/color/image", "/wrist_camera/depth/image"]));
    }
    cell.close();
    assert_eq!(live(&rec).cut_off, 3, "the stalled client is cut off: {:?}", live(&rec));
    drop(stalled);
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let read = reading.join().unwrap();
    assert!(read > 0, "the reading client kept receiving");
    let _ = flood.send_text("bye");
    let _ = silent.write_all(b"x");
    let status = rec.shutdown();

    // Nothing reached the writer: every message in its file once, none dropped.
    for (p, file) in &published {
        assert_eq!(check_exactly_once(p, file), 0);
    }
    assert_eq!(status.total(|t| t.dropped), 0, "{status:?}");
    assert_eq!(status.errors, 0);
}

#[test]
fn a_live_view_with_tls_and_a_token_lets_only_the_token_in() {
    use donkit_cell_tools::live_client::Target;
    let _serial = SERIAL.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().unwrap();
    let ca = donkit_cell_tools::pki::CellCa::new(&dir.path().join("certs"), "test cell CA").unwrap();
    let server_id = ca.issue("recorder").unwrap();
    let token = "3b1c5e0f9a7d42e6b8c1d0f2a4e6c8b0";
    let token_file = dir.path().join("live-token");
    std::fs::write(&token_file, format!("{token}\n")).unwrap();
    let live = LiveSettings {
        image_max_width: 80,
        tls_cert: Some(server_id.cert.clone()),
        tls_key: Some(server_id.key.clone()),
        token_file: Some(token_file),
        ..LiveSettings::default()
    };
    let out = dir.path().join("rec");
    let (rec, port, addr) = recorder(&out, live);
    let live = |rec: &Recorder| rec.status().live.unwrap();
    let tls = Some((donkit_recorder::live::tls::client_config(&server_id.ca).unwrap(), "localhost".to_owned()));
    let wss = |path: &str| Target { path: path.into(), tls: tls.clone() };
    let t = Duration::from_secs(5);

    // No token, a wrong one, the right one in plain ws:// to the TLS server.
    let e = LiveClient::connect_to(addr, t, &wss("/")).err().expect("no token");
    assert!(e.to_string().contains("401 Unauthorized"), "{e}");
    let e = LiveClient::connect_to(addr, t, &wss("/?token=0000000000000000000000000000000")).err().expect("wrong");
    assert!(e.to_string().contains("403 Forbidden"), "{e}");
    let plain = Target { path: format!("/?token={token}"), tls: None };
    let e = LiveClient::connect_to(addr, t, &plain).err().expect("plain ws:// to a wss:// server");
    assert!(!e.to_string().contains("101"), "{e}");
    wait_until("the refusals counted", t, || {
        let l = live(&rec);
        (l.unauthorized, l.tls_failed) == (2, 1)
    });
    // Another CA's server name check: a client that trusts another CA refuses the server.
    let other = donkit_cell_tools::pki::CellCa::new(&dir.path().join("other"), "other CA").unwrap();
    let other_tls = donkit_recorder::live::tls::client_config(&other.dir().join("ca.pem")).unwrap();
    let mistrust = Target { path: format!("/?token={token}"), tls: Some((other_tls, "localhost".into())) };
    assert!(LiveClient::connect_to(addr, t, &mistrust).is_err(), "a client of another CA trusted the server");
    assert_eq!(live(&rec).connections, 0, "nobody reached the Foxglove server yet");

    // The right token over wss://: images, with our client and with Python's `websockets`.
    let sim = SimScene::new(&cell_settings(160, 120), &SceneSpec::sequence("tls-seq", PathKind::Orbit, 60, 5));
    rec.start_scene(&SceneRequest::new("tls-seq", SceneKind::Sequence)).unwrap();
    let publisher = publish_live(port, sim, None);
    let mut client = LiveClient::connect_to(addr, t, &wss(&format!("/?token={token}"))).unwrap();
    client.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let python_client =
        python_live(&format!("wss://localhost:{}/?token={token}", addr.port()), 1.5, Some(&server_id.ca));
    let mut images = 0;
    let t0 = Instant::now();
    while images < 3 {
        assert!(t0.elapsed() < Duration::from_secs(30), "no images over wss://");
        if let Event::Message { channel, .. } = client.next_event().unwrap() {
            if client.topic(channel) == Some("/wrist_camera/color/image") {
                images += 1;
            }
        }
    }
    let report = python_report(python_client);
    assert_eq!(report["errors"], serde_json::json!([]), "{report}");
    let colour = &report["topics"]["/wrist_camera/color/image"];
    assert!(colour["decoded"].as_u64().unwrap_or(0) > 0, "Python got no images over wss://: {report}");
    assert_eq!(colour["sizes"], serde_json::json!([[80, 60, "rgb8", 240, 14400]]));
    let published = publisher.join().unwrap();
    drop(client);
    wait_until("the recording", Duration::from_secs(30), || {
        rec.status().total(|t| t.received) >= published.messages.len() as u64
    });
    rec.stop_scene().unwrap();
    rec.flush().unwrap();
    let status = rec.shutdown();
    let l = status.live.clone().unwrap();
    assert!(l.tls && l.token && l.connections == 2, "{l:?}");
    assert_eq!(check_exactly_once(&published, &out.join("tls-seq_000.mcap")), 0);
}
