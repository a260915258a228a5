//! `recorder`: the capture daemon (Zenoh in, MCAP out).

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::{Recorder, SceneRequest};
use donkit_recorder::recover;
use donkit_recorder::zconf::{SessionSpec, TlsFiles};
use donkit_schemas::meta::SceneKind;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Parser)]
#[command(version, about = "Record the cell's Zenoh streams into Foxglove-ready MCAP files")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Args, Clone, Default)]
struct ZenohArgs {
    /// A standard zenoh json5 config file (router, peers, TLS, access control).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Zenoh mode: peer, client or router (overrides the file).
    #[arg(long)]
    mode: Option<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Endpoint to connect to (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Turn multicast scouting off.
    #[arg(long)]
    no_multicast: bool,
    /// Mutual TLS: the cell's CA certificate (PEM); with --tls-cert and --tls-key.
    #[arg(long, requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// Mutual TLS: this node's certificate (PEM); its common name is its identity in the access-control policy.
    #[arg(long, requires = "tls_ca")]
    tls_cert: Option<PathBuf>,
    /// Mutual TLS: this node's private key (PEM).
    #[arg(long, requires = "tls_ca")]
    tls_key: Option<PathBuf>,
}

impl ZenohArgs {
    fn build(&self, file: Option<&std::path::Path>) -> anyhow::Result<zenoh::Config> {
        let spec = SessionSpec {
            mode: self.mode.clone(),
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            no_multicast: self.no_multicast,
            tls: match (&self.tls_ca, &self.tls_cert, &self.tls_key) {
                (Some(ca), Some(cert), Some(key)) => {
                    Some(TlsFiles { ca: ca.clone(), cert: cert.clone(), key: key.clone() })
                }
                _ => None,
            },
        };
        Ok(spec.build(self.zenoh_config.as_deref().or(file))?)
    }
}

#[derive(Args, Clone)]
struct CommonArgs {
    /// Recorder settings (TOML).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output directory (overrides the settings).
    #[arg(long)]
    output: Option<PathBuf>,
    /// Recorder name (overrides the settings).
    #[arg(long)]
    name: Option<String>,
    /// Flush interval in ms (overrides the settings).
    #[arg(long)]
    flush_interval_ms: Option<u64>,
    /// Serve the live view in Foxglove on this address, e.g. 127.0.0.1:8765
    /// (needs a recorder built with `--features live`).
    #[arg(long, value_name = "ADDR")]
    live: Option<String>,
    /// Serve the live view as wss:// with this certificate chain (PEM); with --live-tls-key.
    #[arg(long, value_name = "PEM", requires = "live_tls_key")]
    live_tls_cert: Option<PathBuf>,
    /// The private key of --live-tls-cert (PEM).
    #[arg(long, value_name = "PEM", requires = "live_tls_cert")]
    live_tls_key: Option<PathBuf>,
    /// A file with the token live-view clients must present (`?token=…` in the URL).
    #[arg(long, value_name = "FILE")]
    live_token_file: Option<PathBuf>,
    /// Serve a live view beyond loopback without TLS and a token.
    #[arg(long)]
    insecure_live: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

impl CommonArgs {
    fn load(&self) -> anyhow::Result<RecorderConfig> {
        let mut cfg = match &self.config {
            Some(p) => RecorderConfig::from_file(p)?,
            None => RecorderConfig::default(),
        };
        if let Some(o) = &self.output {
            cfg.output_dir.clone_from(o);
        }
        if let Some(n) = &self.name {
            cfg.name.clone_from(n);
        }
        if let Some(f) = self.flush_interval_ms {
            cfg.flush_interval_ms = f;
        }
        if let Some(a) = &self.live {
            cfg.live.enabled = true;
            cfg.live.addr.clone_from(a);
        }
        if self.live_tls_cert.is_some() {
            cfg.live.tls_cert.clone_from(&self.live_tls_cert);
            cfg.live.tls_key.clone_from(&self.live_tls_key);
        }
        if self.live_token_file.is_some() {
            cfg.live.token_file.clone_from(&self.live_token_file);
        }
        cfg.live.insecure |= self.insecure_live;
        cfg.validate()?;
        Ok(cfg)
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Run as a daemon: record scenes started over Zenoh (or with --scene) until SIGINT/SIGTERM.
    Run {
        #[command(flatten)]
        common: CommonArgs,
        /// Start recording this scene right away.
        #[arg(long)]
        scene: Option<String>,
        /// Kind of that scene.
        #[arg(long, default_value = "sequence")]
        kind: String,
        /// Role of that scene.
        #[arg(long)]
        role: Option<String>,
    },
    /// One-shot: record one scene for a duration (or until SIGINT/SIGTERM), then exit.
    Record {
        #[command(flatten)]
        common: CommonArgs,
        /// Scene id.
        #[arg(long)]
        scene: String,
        /// sequence or stills.
        #[arg(long, default_value = "sequence")]
        kind: String,
        /// fold, invariance:<twist|zoom|tilt>, novel, holdout.
        #[arg(long)]
        role: Option<String>,
        /// Seconds to record (0 = until a signal).
        #[arg(long, default_value_t = 0.0)]
        duration: f64,
    },
    /// Make unfinished files whole again (summary rebuilt, complete chunks kept).
    Recover {
        /// Files (`*.mcap.part`, or an MCAP without summary).
        files: Vec<PathBuf>,
    },
    /// Control a running recorder over Zenoh.
    Ctl {
        /// start, stop or status.
        action: String,
        /// Recorder name.
        #[arg(long, default_value = "recorder")]
        name: String,
        /// Key-expression prefix.
        #[arg(long, default_value = "cell")]
        prefix: String,
        /// Scene id (start).
        #[arg(long)]
        scene: Option<String>,
        /// Scene kind (start).
        #[arg(long, default_value = "sequence")]
        kind: String,
        /// Scene role (start).
        #[arg(long)]
        role: Option<String>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
}

fn parse_kind(s: &str) -> anyhow::Result<SceneKind> {
    SceneKind::parse(s).with_context(|| format!("--kind `{s}`: expected sequence or stills"))
}

fn signals() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&flag))?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&flag))?;
    Ok(flag)
}

/// Settings, zenoh config, signal handlers, and a started recorder.
fn start(common: &CommonArgs) -> anyhow::Result<(Recorder, Arc<AtomicBool>)> {
    let cfg = common.load()?;
    let zc = common.zenoh.build(cfg.zenoh_config.as_deref())?;
    let stop = signals()?;
    Ok((Recorder::start(cfg, zc)?, stop))
}

fn wait(stop: &AtomicBool, duration: Option<Duration>) {
    let t0 = Instant::now();
    while !stop.load(Ordering::SeqCst) && duration.is_none_or(|d| t0.elapsed() < d) {
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn finish(rec: Recorder) -> ExitCode {
    let status = rec.shutdown();
    println!("{}", serde_json::to_string_pretty(&status).unwrap_or_default());
    if status.errors > 0 {
        eprintln!("recorder: {} error(s); last: {}", status.errors, status.last_error.unwrap_or_default());
        ExitCode::from(2)
    } else {
        ExitCode::SUCCESS
    }
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run { common, scene, kind, role } => {
            let (rec, stop) = start(&common)?;
            if let Some(id) = scene {
                rec.start_scene(&SceneRequest { role, ..SceneRequest::new(&id, parse_kind(&kind)?) })?;
            }
            wait(&stop, None);
            Ok(finish(rec))
        }
        Cmd::Record { common, scene, kind, role, duration } => {
            let (rec, stop) = start(&common)?;
            rec.start_scene(&SceneRequest { role, ..SceneRequest::new(&scene, parse_kind(&kind)?) })?;
            wait(&stop, (duration > 0.0).then(|| Duration::from_secs_f64(duration)));
            rec.stop_scene()?;
            Ok(finish(rec))
        }
        Cmd::Recover { files } => {
            anyhow::ensure!(!files.is_empty(), "recover: no files given");
            for f in files {
                let r = recover::recover(&f, Some(mcap::Compression::Lz4))?;
                println!(
                    "{} -> {}: {} messages, {} metadata records{}",
                    f.display(),
                    r.path.display(),
                    r.messages,
                    r.metadata,
                    r.tail.map(|t| format!(" (dropped an incomplete tail: {t})")).unwrap_or_default()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Ctl { action, name, prefix, scene, kind, role, zenoh } => {
            let body = match action.as_str() {
                "start" => {
                    let id = scene.context("ctl start needs --scene")?;
                    serde_json::json!({"cmd": "start", "id": id, "kind": parse_kind(&kind)?, "role": role})
                }
                "stop" => serde_json::json!({"cmd": "stop"}),
                "status" => serde_json::json!({"cmd": "status"}),
                other => anyhow::bail!("ctl: unknown action `{other}` (start, stop, status)"),
            };
            let session = zenoh::open(zenoh.build(None)?).wait().map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
            let key = donkit_schemas::topics::recorder_control_key(&prefix, &name);
            let replies = session
                .get(&key)
                .payload(body.to_string())
                .timeout(Duration::from_secs(5))
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh get {key}: {e}"))?;
            let mut got = false;
            while let Ok(reply) = replies.recv() {
                match reply.result() {
                    Ok(s) => {
                        println!("{}", String::from_utf8_lossy(&s.payload().to_bytes()));
                        got = true;
                    }
                    Err(e) => eprintln!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes())),
                }
            }
            let _ = session.close().wait();
            anyhow::ensure!(
                got,
                "no recorder named `{name}` answered on {key} within 5 s: it is not running, not reachable from \
                 this node, or the cell's access-control policy does not let this node's identity use the control key"
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("DONKIT_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        // Never block a Zenoh callback on stderr (a pipe nobody reads fills at 64 KiB).
        .with_writer(donkit_recorder::logging::NonBlockingStderr::start(4096))
        .init();
    match run() {
        Ok(code) => code,
        Err(e) => {
            // Straight to stderr: the log writer's thread may not get to run
            // again before the process exits.
            eprintln!("recorder: error: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::from(1)
        }
    }
}
