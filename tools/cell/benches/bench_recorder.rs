//! `bench_recorder` (`cargo build --release -p donkit-recorder && cargo bench
//! -p donkit-cell-tools --bench bench_recorder -- ARGS`): sustained throughput of the recorder binary at
//! increasing offered load (simulated RGB-D cameras at 30 Hz over Zenoh on
//! loopback), with drops, queue peak and peak RSS, next to `dd` writing the
//! same bytes with the same sync cadence in the same run.
//!
//! A level "holds" when, over the whole window, the recorder wrote every
//! offered message and dropped none. `--payload rmw-zenoh|bridge` offers the
//! same images as ROS 2 CDR the way those middlewares publish them.
//! `--live-clients 0,2` runs every level without and with two clients of
//! the live view reading everything, in turn. `--transport tcp,mtls` runs
//! every level over plain TCP and over mutual TLS with the shipped access-
//! control policy (`recorder/dist/security/`, certificates made by the
//! bench), in turn.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "the benchmark's rates, sizes and frame geometry"
)]

use anyhow::Context;
use clap::Parser;
use donkit_cell_tools::live_client::{Event, LiveClient};
use donkit_recorder::zconf::{free_port, SessionSpec, TlsFiles};
use donkit_schemas::msg::{self, MessageKind, RawImage};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Parser)]
#[command(about = "Recorder throughput benchmark")]
struct Cli {
    /// The recorder binary (default: `recorder` in the profile directory of this bench).
    #[arg(long)]
    recorder: Option<PathBuf>,
    /// Seconds per load level.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Load levels: `CAMERASxWIDTH[@FPS]` (640 → 640x480, 1280 → 1280x720;
    /// 30 Hz unless given), comma-separated.
    #[arg(long, default_value = "1x640,4x640,1x1280,2x1280,2x1280@36,3x1280")]
    levels: String,
    /// Chunk compression of the recorder: lz4, zstd or none.
    #[arg(long, default_value = "lz4")]
    compression: String,
    /// LZ4 fast acceleration of the recorder (1 = LZ4's default).
    #[arg(long, default_value_t = 1)]
    lz4_acceleration: u32,
    /// Extra recorder settings (TOML lines), e.g. `queue_bytes = 100663296`.
    #[arg(long)]
    extra: Vec<String>,
    /// Overflow policy of the recorder: drop (counts drops) or block.
    #[arg(long, default_value = "drop")]
    overflow: String,
    /// Directory for the recordings (removed afterwards).
    #[arg(long, default_value = "/tmp/donkit-bench")]
    dir: PathBuf,
    /// Payloads: `foxglove` (protobuf under `cell/…`), `rmw-zenoh` or `bridge`
    /// (ROS 2 CDR with that style's keys, liveliness tokens and, for rmw_zenoh, attachments).
    #[arg(long, default_value = "foxglove")]
    payload: String,
    /// Live-view clients connected during each level, comma-separated: each
    /// level runs once per value, in turn (e.g. `0,2,0,2`). With a value
    /// above 0 the recorder serves its live view (it must be built with
    /// `--features live`) and that many Foxglove WebSocket clients
    /// subscribe to every channel and read all the time.
    #[arg(long, default_value = "0")]
    live_clients: String,
    /// Zenoh transports, comma-separated, each level run once per value in
    /// turn: `tcp`, or `mtls` (the recorder with `recorder/dist/security/recorder.json5`,
    /// the cameras as `wrist-camera` with `node.json5`, the status read as `monitor`).
    #[arg(long, default_value = "tcp")]
    transport: String,
    /// Uploads, comma-separated, each level run once per value in turn:
    /// `off`, or `on` (a Garage server on loopback, `.ci/garage`'s, and the
    /// recorder's `[upload]` to it with `keep_local = false`, files split
    /// every `--upload-split-mb` so that uploads run while it records).
    #[arg(long, default_value = "off")]
    upload: String,
    /// With uploads on, the file size at which the recorder starts a new
    /// part, MB.
    #[arg(long, default_value_t = 256)]
    upload_split_mb: u64,
}

/// The S3 server of `--upload on` and the recorder's settings for it.
struct UploadTarget {
    server: donkit_cell_tools::s3server::S3Server,
    key: donkit_cell_tools::s3server::AccessKey,
}

impl UploadTarget {
    fn start(dir: &Path) -> anyhow::Result<Self> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let bin = donkit_cell_tools::s3server::garage_binary(&root);
        let server = donkit_cell_tools::s3server::S3Server::start(&bin, &dir.join("garage"))?;
        server.create_bucket("bench")?;
        let key = server.create_key("bench")?;
        server.allow("bench", &key, true)?;
        Ok(Self { server, key })
    }
}

/// How the benchmark's cameras publish.
#[derive(Clone, Copy, PartialEq, Eq)]
enum PayloadKind {
    Foxglove,
    Ros2(donkit_recorder::ros2::Ros2Style),
}

fn parse_payload(s: &str) -> anyhow::Result<PayloadKind> {
    use donkit_recorder::ros2::Ros2Style;
    Ok(match s {
        "foxglove" => PayloadKind::Foxglove,
        "rmw-zenoh" => PayloadKind::Ros2(Ros2Style::RmwZenoh),
        "bridge" => PayloadKind::Ros2(Ros2Style::Bridge),
        _ => anyhow::bail!("--payload `{s}`: expected foxglove, rmw-zenoh or bridge"),
    })
}

/// One camera stream's publisher and what it needs to look like its driver.
struct CamPub {
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: Option<zenoh::liveliness::LivelinessToken>,
    seq: i64,
}

impl CamPub {
    fn declare(session: &zenoh::Session, kind: PayloadKind, cam: u32, stream: &str) -> anyhow::Result<Self> {
        use donkit_recorder::ros2::Ros2Style;
        use donkit_schemas::ros2::rmw::{BridgeToken, EntityKind, RmwKey, RmwToken};
        let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
        let ty = donkit_schemas::ros2::Ros2Type::Image.name();
        let hash = donkit_schemas::ros2::msgdef::type_hash(ty).unwrap_or_default().to_owned();
        let topic = format!("/cam{cam}/{stream}/image_raw");
        let zid = session.zid().to_string();
        let (key, token) = match kind {
            PayloadKind::Foxglove => (format!("cell/cam{cam}/{stream}/image"), None),
            PayloadKind::Ros2(Ros2Style::RmwZenoh) => {
                let t = RmwToken {
                    kind: EntityKind::Publisher,
                    domain: 0,
                    topic: topic.clone(),
                    ty: ty.into(),
                    hash: hash.clone(),
                    qos: "1:2:1,10:,:,:,,".into(),
                };
                (
                    RmwKey { domain: 0, topic: topic.clone(), ty: ty.into(), hash }.to_key(),
                    Some(t.to_key(&zid, "camera", u64::from(cam) * 2 + u64::from(stream == "depth"))),
                )
            }
            PayloadKind::Ros2(Ros2Style::Bridge) => {
                let key = topic.trim_start_matches('/').to_owned();
                let t = BridgeToken { key: key.clone(), ty: ty.into(), qos: String::new() };
                (key, Some(t.to_key(&zid)))
            }
        };
        let mut b = session.declare_publisher(key).congestion_control(zenoh::qos::CongestionControl::Block);
        if kind == PayloadKind::Foxglove {
            b = b.encoding(MessageKind::RawImage.zenoh_encoding());
        }
        let publisher = b.wait().map_err(zerr)?;
        let token = match token {
            Some(t) => Some(session.liveliness().declare_token(t).wait().map_err(zerr)?),
            None => None,
        };
        Ok(Self { publisher, _token: token, seq: 0 })
    }

    fn put(&mut self, kind: PayloadKind, img: &RawImage, gid: u8) -> anyhow::Result<usize> {
        use donkit_recorder::ros2::Ros2Style;
        let bytes = match kind {
            PayloadKind::Foxglove => msg::encode(img),
            PayloadKind::Ros2(_) => donkit_schemas::ros2::encode_image(img),
        };
        let n = bytes.len();
        self.seq += 1;
        let put = self.publisher.put(bytes);
        let put = if kind == PayloadKind::Ros2(Ros2Style::RmwZenoh) {
            let a = donkit_schemas::ros2::rmw::Attachment {
                sequence: self.seq,
                source_timestamp_ns: i64::try_from(donkit_recorder::daemon::now_ns()).unwrap_or(0),
                gid: [gid; 16],
            };
            put.attachment(a.to_bytes())
        } else {
            // Our convention's sequence numbers, as the simulated cell sends
            // them: a message lost on the way shows as `upstream_missed`.
            put.attachment(msg::seq_attachment(u64::try_from(self.seq).unwrap_or(0)).to_vec())
        };
        put.wait().map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(n)
    }
}

struct Level {
    cameras: u32,
    width: u32,
    height: u32,
    fps: f64,
}

fn parse_levels(s: &str) -> anyhow::Result<Vec<Level>> {
    s.split(',')
        .map(|l| {
            let (l, fps) = match l.split_once('@') {
                Some((a, f)) => (a, f.parse::<f64>().with_context(|| format!("level `{a}@{f}`: bad rate"))?),
                None => (l, 30.0),
            };
            let (c, w) = l.split_once('x').with_context(|| format!("level `{l}`: expected CAMERASxWIDTH[@FPS]"))?;
            let width: u32 = w.parse()?;
            let height = match width {
                640 | 848 => 480,
                1280 => 720,
                1920 => 1080,
                _ => anyhow::bail!("level `{l}`: width must be 640, 848, 1280 or 1920"),
            };
            Ok(Level { cameras: c.parse()?, width, height, fps })
        })
        .collect()
}

fn rss_peak_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM:")).map(str::to_owned))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

/// CPU seconds (user + system) the process has used, from `/proc/<pid>/stat`
/// (clock ticks of 1/100 s, the Linux default).
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<u64> = rest.split_whitespace().filter_map(|v| v.parse().ok()).collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the state.
    f.get(10).zip(f.get(11)).map_or(0.0, |(u, s)| (u + s) as f64 / 100.0)
}

/// Frames to cycle through per camera: (colour, depth) payload templates.
fn frames(width: u32, height: u32, cam: u32) -> Vec<(RawImage, RawImage)> {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = donkit_schemas::calib::Intrinsics::new(
        width,
        height,
        f64::from(width) * 0.96,
        f64::from(width) * 0.96,
        f64::from(width) / 2.0,
        f64::from(height) / 2.0,
    );
    let sim = SimScene::new(&s, &SceneSpec::sequence("bench", PathKind::Orbit, 400, 40 + u64::from(cam)));
    (0..4)
        .map(|i| {
            let t = sim.truth(i * 97);
            let f = &t.frame;
            let color = RawImage {
                timestamp: None,
                frame_id: format!("cam{cam}"),
                width,
                height,
                encoding: "rgb8".into(),
                step: width * 3,
                data: f.rgb.clone().into(),
            };
            let depth = RawImage {
                encoding: "16UC1".into(),
                step: width * 2,
                data: f.depth_mm().iter().flat_map(|d| d.to_le_bytes()).collect::<Vec<u8>>().into(),
                ..color.clone()
            };
            (color, depth)
        })
        .collect()
}

struct Outcome {
    transport: &'static str,
    live_clients: usize,
    /// Messages and bytes the live clients received, in all.
    live_received: (u64, u64),
    /// The recorder's live counters: sent, dropped from the live queue, cut off clients.
    live_sent: u64,
    live_dropped: u64,
    live_cut_off: u64,
    offered_mb_s: f64,
    written_mb_s: f64,
    offered: u64,
    recorded: u64,
    dropped: u64,
    /// Gaps in the publishers' sequence numbers the recorder saw (lost before it).
    missed: u64,
    peak_queue_mb: f64,
    rss_mb: f64,
    /// The recorder's CPU seconds over the window (offering and draining).
    cpu_s: f64,
    /// MB uploaded and verified while the level ran.
    uploaded_during_mb: f64,
    /// MB in the bucket after the recorder stopped.
    uploaded_mb: f64,
    /// The uploader's own rate while it ran (upload and read-back), MB/s.
    upload_mb_s: f64,
    /// Files still on disk after the recorder stopped (pending uploads).
    upload_left: usize,
}

/// Messages recorded or dropped, over every topic of a status.
fn done_of(st: &serde_json::Value) -> u64 {
    st["topics"].as_object().map_or(0, |m| {
        m.values().map(|t| t["recorded"].as_u64().unwrap_or(0) + t["dropped"].as_u64().unwrap_or(0)).sum()
    })
}

fn status_of(session: &zenoh::Session, name: &str) -> anyhow::Result<serde_json::Value> {
    let replies = session
        .get(format!("cell/@recorder/{name}/status"))
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let r = replies.recv().map_err(|e| anyhow::anyhow!("no status reply: {e}"))?;
    let s = r.result().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(serde_json::from_slice(&s.payload().to_bytes())?)
}

/// Clients of the live view that subscribe to everything and read until told to stop.
struct LiveReaders {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<(u64, u64)>>,
}

impl LiveReaders {
    fn start(addr: std::net::SocketAddr, n: usize) -> anyhow::Result<Self> {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut threads = Vec::new();
        for _ in 0..n {
            let t0 = Instant::now();
            let mut c = loop {
                match LiveClient::connect(addr, Duration::from_secs(2)) {
                    Ok(c) => break c,
                    Err(e) if t0.elapsed() > Duration::from_secs(20) => {
                        anyhow::bail!("live view at {addr}: {e} (is the recorder built with --features live?)")
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(50)),
                }
            };
            c.set_read_timeout(Some(Duration::from_millis(200)))?;
            let stop = std::sync::Arc::clone(&stop);
            threads.push(std::thread::spawn(move || {
                let (mut msgs, mut bytes) = (0u64, 0u64);
                while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    match c.next_event() {
                        Ok(Event::Message { payload, .. }) => {
                            msgs += 1;
                            bytes += payload.len() as u64;
                        }
                        Ok(Event::Control(_)) => {}
                        Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                        }
                        Ok(Event::Closed) | Err(_) => break,
                    }
                }
                (msgs, bytes)
            }));
        }
        Ok(Self { stop, threads })
    }

    fn finish(self) -> (u64, u64) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        self.threads.into_iter().filter_map(|t| t.join().ok()).fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
    }
}

/// How the cameras reach the recorder.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Transport {
    /// Peers over plain TCP.
    Tcp,
    /// The cameras as clients of the recorder over plain TCP (the topology of `mtls`).
    TcpClient,
    /// Clients over mutual TLS with the shipped access-control policy.
    Mtls,
}

impl Transport {
    fn name(self) -> &'static str {
        match self {
            Self::Tcp => "tcp",
            Self::TcpClient => "tcp-client",
            Self::Mtls => "mtls",
        }
    }
}

/// The mutual-TLS identities of a run: the recorder's, the cameras', the monitor's.
struct Mtls {
    recorder: TlsFiles,
    camera: TlsFiles,
    monitor: TlsFiles,
}

impl Mtls {
    fn new(dir: &Path) -> anyhow::Result<Self> {
        let ca = donkit_cell_tools::pki::CellCa::new(&dir.join("certs"), "bench cell CA")?;
        Ok(Self { recorder: ca.issue("recorder")?, camera: ca.issue("wrist-camera")?, monitor: ca.issue("monitor")? })
    }
}

fn security_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recorder/dist/security").join(name)
}

fn node_session(port: u16, mtls: Option<&TlsFiles>, client: bool) -> anyhow::Result<zenoh::Session> {
    let config = match mtls {
        None if client => SessionSpec::loopback_client(port).build(None)?,
        None => SessionSpec::loopback_peer(None, &[port]).build(None)?,
        Some(id) => SessionSpec {
            mode: Some("client".into()),
            connect: vec![format!("tls/127.0.0.1:{port}")],
            no_multicast: true,
            ..SessionSpec::default()
        }
        .with_tls(id.clone())
        .build(Some(&security_file("node.json5")))?,
    };
    zenoh::open(config).wait().map_err(|e| anyhow::anyhow!("{e}"))
}

#[allow(clippy::too_many_lines, reason = "one level's run, start to end, in order")]
fn run_level(
    cli: &Cli,
    level: &Level,
    recorder: &Path,
    live_clients: usize,
    transport: Transport,
    ids: Option<&Mtls>,
    upload: Option<&UploadTarget>,
) -> anyhow::Result<Outcome> {
    let mtls = ids.filter(|_| transport == Transport::Mtls);
    let client = transport == Transport::TcpClient;
    let port = free_port();
    let live_port = free_port();
    let out_dir = cli.dir.join(format!("{}x{}", level.cameras, level.width));
    let _ = std::fs::remove_dir_all(&out_dir);
    let cfg_path = cli.dir.join("bench.toml");
    std::fs::create_dir_all(&cli.dir)?;
    std::fs::write(
        &cfg_path,
        format!(
            "name = \"bench\"\ncompression = \"{}\"\noverflow = \"{}\"\nlz4_acceleration = {}\nstatus_interval_ms = 0\n",
            cli.compression, cli.overflow, cli.lz4_acceleration
        ) + &cli.extra.join("\n")
            + "\n"
            + &upload.map_or(String::new(), |_| format!("split_size_bytes = {}\n", cli.upload_split_mb * 1_000_000))
            + &ros2_section(parse_payload(&cli.payload)?)
            + &upload.map_or(String::new(), |_| {
                "[upload]\nurl = \"s3://bench/recordings\"\nkeep_local = false\nretry_initial_ms = 200\n".to_owned()
            }),
    )?;
    let mut cmd = Command::new(recorder);
    if let Some(u) = upload {
        cmd.env_remove("AWS_PROFILE").envs(u.server.env(&u.key));
    }
    let mut child = cmd
        .args(["run", "--scene", "bench", "--config"])
        .arg(&cfg_path)
        .arg("--output")
        .arg(&out_dir)
        .args(match mtls {
            None => vec![
                "--mode".into(),
                "peer".into(),
                "--no-multicast".into(),
                "--listen".into(),
                format!("tcp/127.0.0.1:{port}"),
            ],
            Some(m) => vec![
                "--zenoh-config".into(),
                security_file("recorder.json5").display().to_string(),
                "--listen".into(),
                format!("tls/127.0.0.1:{port}"),
                "--tls-ca".into(),
                m.recorder.ca.display().to_string(),
                "--tls-cert".into(),
                m.recorder.cert.display().to_string(),
                "--tls-key".into(),
                m.recorder.key.display().to_string(),
            ],
        })
        .args(if live_clients > 0 { vec!["--live".to_owned(), format!("127.0.0.1:{live_port}")] } else { vec![] })
        .stdout(Stdio::null())
        // Kept for a run that does not hold: the recorder's own account (links, refusals).
        .stderr(std::fs::File::create(cli.dir.join("recorder.log"))?)
        .spawn()
        .with_context(|| format!("starting {}", recorder.display()))?;
    let pid = child.id();
    // The recorder's TLS listener comes up after its process starts: retry for a while.
    let t0 = Instant::now();
    let session = loop {
        match node_session(port, mtls.map(|m| &m.camera), client) {
            Ok(s) => break s,
            Err(e) if t0.elapsed() > Duration::from_secs(20) => return Err(e.context("connecting to the recorder")),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    };
    // The status is read by the monitor's identity under mutual TLS (the cameras may not).
    let monitor = match mtls {
        Some(m) => Some(node_session(port, Some(&m.monitor), true)?),
        None => None,
    };
    let kind = parse_payload(&cli.payload)?;
    let mut pubs = Vec::new();
    for c in 0..level.cameras {
        pubs.push((
            CamPub::declare(&session, kind, c, "color")?,
            CamPub::declare(&session, kind, c, "depth")?,
            frames(level.width, level.height, c),
        ));
    }
    let t0 = Instant::now();
    while !pubs
        .iter()
        .all(|p| [&p.0, &p.1].iter().all(|q| q.publisher.matching_status().wait().is_ok_and(|s| s.matching())))
    {
        anyhow::ensure!(t0.elapsed() < Duration::from_secs(20), "recorder did not subscribe");
        std::thread::sleep(Duration::from_millis(20));
    }
    let live = if live_clients > 0 {
        Some(LiveReaders::start(std::net::SocketAddr::from(([127, 0, 0, 1], live_port)), live_clients)?)
    } else {
        None
    };
    // Payload templates are made ahead of time; each put encodes one message
    // (protobuf or CDR) with its own stamp, as a driver does.
    let period = Duration::from_secs_f64(1.0 / level.fps);
    let cpu0 = cpu_s(pid);
    let mut offered_bytes = 0u64;
    let mut offered = 0u64;
    let t0 = Instant::now();
    let mut k = 0u64;
    while t0.elapsed().as_secs_f64() < cli.seconds {
        let due = period * u32::try_from(k).unwrap_or(u32::MAX);
        if let Some(rest) = due.checked_sub(t0.elapsed()) {
            std::thread::sleep(rest);
        }
        let stamp = donkit_recorder::daemon::now_ns();
        for (i, (pc, pd, fr)) in pubs.iter_mut().enumerate() {
            let (c, d) = &fr[(k % fr.len() as u64) as usize];
            let ts = Some(donkit_schemas::timestamp_from_ns(stamp));
            let gid = u8::try_from(i).unwrap_or(u8::MAX);
            offered_bytes += pc.put(kind, &RawImage { timestamp: ts, ..c.clone() }, gid * 2)? as u64;
            offered_bytes += pd.put(kind, &RawImage { timestamp: ts, ..d.clone() }, gid * 2 + 1)? as u64;
            offered += 2;
        }
        k += 1;
    }
    let elapsed = t0.elapsed().as_secs_f64();
    // Let the recorder drain, then read its counters and memory.
    let t1 = Instant::now();
    let mut st;
    loop {
        st = status_of(monitor.as_ref().unwrap_or(&session), "bench")?;
        if done_of(&st) >= offered || t1.elapsed() > Duration::from_secs(30) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let drain = t1.elapsed().as_secs_f64();
    // The uploads: what went up while recording, then the rest (the level's
    // last file is finished when the recorder stops: waited for here, up to
    // its drain timeout).
    let uploaded_during_mb = st["upload"]["uploaded_bytes"].as_u64().unwrap_or(0) as f64 / 1e6;
    let upload_mb_s = uploaded_during_mb / st["upload"]["busy_s"].as_f64().unwrap_or(f64::NAN);
    if done_of(&st) < offered {
        eprintln!("not every offered message was counted; the recorder's topics: {}", st["topics"]);
    }
    let live_received = live.map_or((0, 0), LiveReaders::finish);
    let live_count = |f: &str| st["live"][f].as_u64().unwrap_or(0);
    let rss_mb = rss_peak_kb(pid) as f64 / 1024.0;
    let cpu = cpu_s(pid) - cpu0;
    let sum = |f: &str| -> u64 {
        st["topics"].as_object().map_or(0, |m| m.values().map(|t| t[f].as_u64().unwrap_or(0)).sum())
    };
    let (recorded, dropped, missed) = (sum("recorded"), sum("dropped"), sum("upstream_missed"));
    let written: u64 = sum("bytes");
    let peak_queue_mb = st["queue"]["peak_bytes"].as_u64().unwrap_or(0) as f64 / 1e6;
    unsafe_free_sigterm(pid);
    let _ = child.wait();
    let (uploaded_mb, left) = match upload {
        Some(u) => {
            let remote = bench_remote(u)?;
            let objects = remote.list("")?;
            for o in &objects {
                remote.delete(&o.rel)?;
            }
            let left = std::fs::read_dir(&out_dir)
                .map_or(0, |rd| rd.flatten().filter(|e| e.path().extension().is_some_and(|x| x == "mcap")).count());
            (objects.iter().map(|o| o.size).sum::<u64>() as f64 / 1e6, left)
        }
        None => (0.0, 0),
    };
    drop(pubs);
    let _ = session.close().wait();
    if let Some(m) = monitor {
        let _ = m.close().wait();
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    Ok(Outcome {
        transport: transport.name(),
        live_clients,
        live_received,
        live_sent: live_count("sent"),
        live_dropped: live_count("dropped"),
        live_cut_off: live_count("cut_off"),
        offered_mb_s: offered_bytes as f64 / elapsed / 1e6,
        written_mb_s: written as f64 / (elapsed + drain) / 1e6,
        offered,
        recorded,
        dropped,
        missed,
        peak_queue_mb,
        rss_mb,
        cpu_s: cpu,
        uploaded_during_mb,
        uploaded_mb,
        upload_mb_s,
        upload_left: left,
    })
}

/// The bench bucket, reached with the server's key.
fn bench_remote(u: &UploadTarget) -> anyhow::Result<donkit_storage::Remote> {
    match donkit_storage::Location::parse_with("s3://bench/recordings", &u.server.options(&u.key))? {
        donkit_storage::Location::Remote(r) => Ok(r),
        donkit_storage::Location::Local(_) => anyhow::bail!("s3:// is a remote"),
    }
}

/// The recorder's `[[ros2.source]]` for a ROS 2 payload.
fn ros2_section(kind: PayloadKind) -> String {
    match kind {
        PayloadKind::Foxglove => String::new(),
        PayloadKind::Ros2(donkit_recorder::ros2::Ros2Style::RmwZenoh) => {
            "[[ros2.source]]\nstyle = \"rmw_zenoh\"\n".into()
        }
        PayloadKind::Ros2(donkit_recorder::ros2::Ros2Style::Bridge) => "[[ros2.source]]\nstyle = \"bridge\"\n".into(),
    }
}

fn unsafe_free_sigterm(pid: u32) {
    let _ = Command::new("kill").args(["-TERM", &pid.to_string()]).status();
}

/// `dd` writing `mb` MB with one fsync at the end per 10 s of data (the
/// recorder's fsync cadence), in MB/s.
fn dd_rate(dir: &Path, mb: u64) -> anyhow::Result<f64> {
    std::fs::create_dir_all(dir)?;
    let f = dir.join("dd.bin");
    let t = Instant::now();
    let st = Command::new("dd")
        .arg("if=/dev/zero")
        .arg(format!("of={}", f.display()))
        .args(["bs=1M", &format!("count={mb}"), "conv=fsync", "status=none"])
        .status()?;
    anyhow::ensure!(st.success(), "dd failed");
    let rate = mb as f64 * 1.048_576 / t.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(f);
    Ok(rate)
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
                                                                            // A bench target lives in target/<profile>/deps; the recorder binary one level up.
    let exe = std::env::current_exe()?;
    let mut dir = exe.parent().context("exe dir")?;
    if dir.ends_with("deps") {
        dir = dir.parent().context("profile dir")?;
    }
    let recorder = cli.recorder.clone().unwrap_or_else(|| dir.join("recorder"));
    anyhow::ensure!(
        recorder.exists(),
        "{} not found: build it first (cargo build --release -p donkit-recorder) or pass --recorder PATH",
        recorder.display()
    );
    anyhow::ensure!(recorder.exists(), "{} not built (cargo build -p donkit-recorder)", recorder.display());
    let levels = parse_levels(&cli.levels)?;
    let clients: Vec<usize> = cli
        .live_clients
        .split(',')
        .map(|c| c.trim().parse().with_context(|| format!("--live-clients `{c}`: expected a count")))
        .collect::<anyhow::Result<_>>()?;
    println!(
        "| load | transport | live clients | upload | offered MB/s | written MB/s | offered msgs | recorded | dropped | lost upstream | peak queue MB | peak RSS MB | recorder CPU s | dd MB/s | recorder/dd | live msgs received (all clients) | live MB received | live sent / dropped / cut off | MB uploaded while recording / in all | uploader MB/s | files left |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let transports: Vec<Transport> = cli
        .transport
        .split(',')
        .map(|t| match t.trim() {
            "tcp" => Ok(Transport::Tcp),
            "tcp-client" => Ok(Transport::TcpClient),
            "mtls" => Ok(Transport::Mtls),
            other => anyhow::bail!("--transport `{other}`: expected tcp, tcp-client or mtls"),
        })
        .collect::<anyhow::Result<_>>()?;
    let ids = if transports.contains(&Transport::Mtls) { Some(Mtls::new(&cli.dir)?) } else { None };
    let uploads: Vec<bool> = cli
        .upload
        .split(',')
        .map(|u| match u.trim() {
            "off" => Ok(false),
            "on" => Ok(true),
            other => anyhow::bail!("--upload `{other}`: expected off or on"),
        })
        .collect::<anyhow::Result<_>>()?;
    let target = if uploads.contains(&true) { Some(UploadTarget::start(&cli.dir)?) } else { None };
    let mut best = 0.0f64;
    let mut runs = Vec::new();
    for l in &levels {
        for n in &clients {
            for t in &transports {
                for u in &uploads {
                    runs.push((l, *n, *t, *u));
                }
            }
        }
    }
    for (l, n, t, u) in runs {
        let o = run_level(&cli, l, &recorder, n, t, ids.as_ref(), target.as_ref().filter(|_| u))?;
        let dd = dd_rate(&cli.dir, (o.offered_mb_s * cli.seconds).max(64.0) as u64)?;
        let holds = o.dropped == 0 && o.recorded == o.offered;
        if holds {
            best = best.max(o.offered_mb_s);
        }
        println!(
            "| {}x {}x{} @{} Hz | {} | {} | {} | {:.0} | {:.0} | {} | {} | {} | {} | {:.1} | {:.0} | {:.1} | {:.0} | {:.2} | {} | {:.1} | {} / {} / {} | {:.0} / {:.0} | {:.0} | {} |{}",
            l.cameras,
            l.width,
            l.height,
            l.fps,
            o.transport,
            o.live_clients,
            if u { "on" } else { "off" },
            o.offered_mb_s,
            o.written_mb_s,
            o.offered,
            o.recorded,
            o.dropped,
            o.missed,
            o.peak_queue_mb,
            o.rss_mb,
            o.cpu_s,
            dd,
            o.written_mb_s / dd,
            o.live_received.0,
            o.live_received.1 as f64 / 1e6,
            o.live_sent,
            o.live_dropped,
            o.live_cut_off,
            o.uploaded_during_mb,
            o.uploaded_mb,
            o.upload_mb_s,
            o.upload_left,
            if holds { "" } else { " (does not hold)" }
        );
    }
    println!("highest load that held for {} s with zero drops: {best:.0} MB/s", cli.seconds);
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench-recorder: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
