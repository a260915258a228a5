//! `donkit-demo`: the main job on the embedded default — the simulated cell
//! publishing over Zenoh (loopback peers, multicast scouting off), the
//! recorder writing one MCAP file per scene, driven by a cell controller
//! over the recorder's Zenoh control queryable.

use anyhow::Context;
use clap::Parser;
use donkit_cell_tools::cell::{CellPublisher, PublishOptions};
use donkit_cell_tools::simcli;
use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::Recorder;
use donkit_recorder::ros2::{Ros2Settings, Ros2Style};
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_sim::cell::{CellSettings, SimScene};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(version, about = "Run the pipeline end to end on the simulated cell")]
struct Cli {
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Wrist-camera orbit scenes (role `fold`).
    #[arg(long, default_value_t = 8)]
    sequences: u32,
    /// Frames per wrist scene.
    #[arg(long, default_value_t = 40)]
    frames: u32,
    /// Wrist camera frame rate, Hz.
    #[arg(long, default_value_t = 5.0)]
    wrist_rate: f64,
    /// Bin configurations of the stills scene.
    #[arg(long, default_value_t = 12)]
    stills: u32,
    #[command(flatten)]
    faults: simcli::FaultArgs,
    /// Playback speed of the cell (0 = as fast as possible).
    #[arg(long, default_value_t = 0.0)]
    speed: f64,
    /// Pairs per frame of the dataset.
    #[arg(long, default_value_t = 8)]
    pairs: u32,
    /// k-fold splits over the wrist scenes.
    #[arg(long, default_value_t = 8)]
    folds: u32,
    /// Run the cell as ROS 2 drivers would publish it (realsense-ros, zivid-ros, a robot driver)
    /// through `rmw-zenoh` or `bridge` (zenoh-bridge-ros2dds), and the recorder as a ROS 2 recorder.
    #[arg(long, value_name = "STYLE")]
    ros2: Option<simcli::Ros2Arg>,
    /// Serve the recorder's live view on this address (open it in Foxglove:
    /// Open connection → Foxglove WebSocket → ws://ADDR); use `--speed 1` to
    /// watch the cell in real time.
    #[arg(long, value_name = "ADDR")]
    live: Option<String>,
}

fn control(session: &zenoh::Session, body: &serde_json::Value) -> anyhow::Result<serde_json::Value> {
    simcli::control(session, "cell", "demo", body)
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let t0 = Instant::now();
    let mut settings = CellSettings::default();
    settings.wrist.rate_hz = cli.wrist_rate;
    cli.faults.apply(&mut settings)?;
    let scenes = simcli::scenes_from_counts(cli.sequences, cli.frames, cli.stills);
    let rec_dir = cli.out.join("recordings");
    std::fs::create_dir_all(&rec_dir).with_context(|| format!("creating {}", rec_dir.display()))?;

    // The recorder listens on a free loopback port; the cell connects to it.
    let port = free_port();
    let style = cli.ros2.map(Ros2Style::from);
    let ros2 = Ros2Settings::all_topics(style);
    let cfg = RecorderConfig {
        name: "demo".into(),
        output_dir: rec_dir.clone(),
        status_interval_ms: 0,
        ros2,
        live: donkit_recorder::live::settings::LiveSettings {
            enabled: cli.live.is_some(),
            addr: cli.live.clone().unwrap_or_else(|| donkit_recorder::live::settings::LiveSettings::default().addr),
            ..Default::default()
        },
        ..RecorderConfig::default()
    };
    let recorder = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None)?)?;
    if let Some(addr) = recorder.live_addr() {
        println!("live view: open ws://{addr} in Foxglove (Open connection → Foxglove WebSocket)");
    }
    let cell_config = SessionSpec::loopback_peer(None, &[port]).build(None)?;
    let mut cell = match style {
        Some(s) => CellPublisher::open_ros2(cell_config, "cell", s)?,
        None => CellPublisher::open(cell_config, "cell")?,
    };
    if let Some(s) = style {
        println!("publishing as ROS 2 drivers through {s:?} (realsense-ros, zivid-ros and robot driver topics, CDR)");
    }
    let opts = PublishOptions { speed: cli.speed, ..PublishOptions::default() };
    println!("simulated cell -> zenoh (tcp/127.0.0.1:{port}) -> recorder -> {}", rec_dir.display());
    let mut published = 0u64;
    for spec in &scenes {
        let sim = SimScene::new(&settings, spec);
        control(
            cell.session(),
            &serde_json::json!({"cmd": "start", "id": spec.id.as_str(), "kind": spec.kind, "role": spec.role.as_str()}),
        )?;
        let p = cell.publish_scene(&sim, opts)?;
        published += p.messages.len() as u64;
        // Wait until the recorder has handled everything published so far.
        let t = Instant::now();
        while {
            let s = recorder.status();
            s.total(|t| t.recorded + t.duplicates + t.dropped) < published
        } {
            anyhow::ensure!(t.elapsed() < Duration::from_mins(1), "recorder fell behind: {:?}", recorder.status());
            std::thread::sleep(Duration::from_millis(20));
        }
        control(cell.session(), &serde_json::json!({"cmd": "stop"}))?;
        println!("  {:<12} {:>6} messages published", spec.id.as_str(), p.messages.len());
    }
    recorder.flush()?;
    cell.close();
    let status = recorder.shutdown();
    anyhow::ensure!(status.errors == 0, "recorder errors: {:?}", status.last_error);
    println!(
        "recorded {} messages in {} files ({} duplicate stills skipped, {} dropped) in {:.1} s",
        status.total(|t| t.recorded),
        status.files.len(),
        status.total(|t| t.duplicates),
        status.total(|t| t.dropped),
        t0.elapsed().as_secs_f64()
    );
    for f in &status.files {
        let len = std::fs::metadata(f).map_or(0, |m| m.len());
        #[allow(clippy::cast_precision_loss, reason = "megabytes for display")]
        let mb = len as f64 / 1e6;
        println!("  {f} ({mb:.1} MB)");
    }
    println!("open any of them in Foxglove (File > Open local file): no plugin needed");

    // preprocess shard --folds K on what was recorded.
    let ds_dir = cli.out.join("dataset");
    let t1 = Instant::now();
    let settings = donkit_preprocess::settings::ShardSettings {
        seed: 7,
        pairs: donkit_preprocess::settings::Pairs::Fixed(cli.pairs),
        folds: Some(cli.folds),
        samples_per_shard: 64,
        ..Default::default()
    };
    let m = donkit_preprocess::dataset::run(&donkit_preprocess::dataset::RunOptions {
        inputs: vec![rec_dir],
        output: ds_dir.clone(),
        settings,
        progress: false,
    })?;
    println!(
        "preprocess shard --folds {} -> {}: {} scenes, {} frames, {} pairs ({} per frame), {} shards, {} frames without pose, in {:.1} s",
        cli.folds,
        ds_dir.display(),
        m.counts["scenes"],
        m.counts["frames"],
        m.counts["pairs"],
        m.pairs_per_frame,
        m.counts["shards"],
        m.counts["frames_without_pose"],
        t1.elapsed().as_secs_f64()
    );
    println!(
        "  geometric tables: {} training pairs, {} ground-truth match pairs ({} short) in {}/geometric and {}/matches",
        m.counts["geometric_pairs"],
        m.counts["match_pairs"],
        m.counts["match_shortfall"],
        ds_dir.display(),
        ds_dir.display()
    );
    if let Ok(b) = std::fs::read(ds_dir.join("folds.json")) {
        let doc: serde_json::Value = serde_json::from_slice(&b)?;
        for f in doc["folds"].as_array().into_iter().flatten() {
            let names = |role: &str| -> String {
                f[role].as_array().into_iter().flatten().filter_map(|x| x.as_str()).collect::<Vec<_>>().join(",")
            };
            println!("  fold {}: test {} | val {} | train {}", f["fold"], names("test"), names("val"), names("train"));
        }
    }
    println!("  folds: {}", ds_dir.join("folds.json").display());
    println!("  manifest: {}", ds_dir.join("manifest.json").display());
    println!("total {:.1} s", t0.elapsed().as_secs_f64());
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("donkit-demo: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
