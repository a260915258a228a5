//! `donkit-demo`: the main job on the embedded default — the simulated cell
//! publishing over Zenoh (loopback peers, multicast scouting off), the
//! recorder writing one MCAP file per scene, driven by a cell controller
//! over the recorder's Zenoh control queryable. With `--bucket`, the same
//! path through object storage: the recorder uploads, preprocess reads the
//! bucket and writes the dataset to it, verify checks it there.

use anyhow::Context;
use clap::Parser;
use donkit_cell_tools::cell::{CellPublisher, PublishOptions};
use donkit_cell_tools::s3server::{find_garage, AccessKey, S3Server};
use donkit_cell_tools::simcli;
use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::Recorder;
use donkit_recorder::ros2::{Ros2Settings, Ros2Style};
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_sim::cell::{CellSettings, SimScene};
use std::path::{Path, PathBuf};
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
    /// Run through object storage (`s3://bucket/prefix`, `gs://…`, `az://…`;
    /// credentials and endpoint from `AWS_*` and `~/.aws`, as the AWS CLI
    /// takes them): the recorder uploads each finished file to
    /// URL/recordings, preprocess reads them there and writes the dataset to
    /// URL/dataset, and verify checks it in the bucket.
    #[arg(long, value_name = "URL")]
    bucket: Option<String>,
    /// With `--bucket s3://NAME/…`: start a Garage node (an S3-compatible
    /// store) on loopback under OUT/store with the bucket NAME and a key of
    /// its own, instead of a store of yours. `$DONKIT_GARAGE`, or the binary
    /// `.ci/garage` builds from crates.io once (about 13 min on 2 cores).
    #[arg(long, requires = "bucket")]
    local_store: bool,
    /// With `--local-store`: keep the store serving after the run, until
    /// Enter is pressed, and print the environment that reaches it (to train
    /// from the bucket: `examples/train_don.py s3://…/dataset`).
    #[arg(long, requires = "local_store")]
    serve: bool,
}

/// `url` and `rel` joined with one slash.
fn join_url(url: &str, rel: &str) -> String {
    format!("{}/{rel}", url.trim_end_matches('/'))
}

/// The store's client for `url` under `--bucket`, or why it is no bucket's URL.
fn bucket_remote(url: &str) -> anyhow::Result<donkit_storage::Remote> {
    donkit_storage::Location::parse(url)?
        .remote()
        .cloned()
        .with_context(|| format!("--bucket takes a bucket's URL (s3://, gs://, az://), not {url}"))
}

/// A Garage node on loopback serving the bucket of `url`, its key set for
/// every later URL of that bucket in this process. Stopped when dropped.
fn local_store(url: &str, dir: &Path) -> anyhow::Result<(S3Server, AccessKey)> {
    let name = url
        .strip_prefix("s3://")
        .and_then(|r| r.split('/').next())
        .filter(|n| !n.is_empty())
        .with_context(|| format!("--local-store serves an s3://NAME/… bucket, not {url}"))?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    eprintln!("starting Garage for s3://{name} (the first use builds it from crates.io: about 13 min)");
    let bin = find_garage(&root)?;
    // A fresh store each run: the dataset in it is this run's.
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    let server = S3Server::start(&bin, dir)?;
    server.create_bucket(name)?;
    let key = server.create_key("donkit-demo")?;
    server.allow(name, &key, true)?;
    donkit_storage::configure_bucket(url, server.options(&key));
    println!(
        "object store: Garage at {} (bucket {name}, data in {}; it stops with the demo)",
        server.endpoint,
        dir.display()
    );
    Ok((server, key))
}

/// Wait until the recorder has uploaded `files` files and has none pending.
fn wait_uploads(recorder: &Recorder, files: usize) -> anyhow::Result<()> {
    let t = Instant::now();
    loop {
        let s = recorder.status().upload.context("the upload is on")?;
        if s.pending_files == 0 && s.uploading.is_none() && s.uploaded_files >= files as u64 {
            #[allow(clippy::cast_precision_loss, reason = "megabytes for display")]
            let mb = s.uploaded_bytes as f64 / 1e6;
            println!("uploaded {} files ({mb:.1} MB) and read each back (size, blake3)", s.uploaded_files);
            return Ok(());
        }
        anyhow::ensure!(
            t.elapsed() < Duration::from_mins(10),
            "uploads unfinished after 10 min: {} pending, last error: {}",
            s.pending_files,
            s.last_error.as_deref().unwrap_or("none")
        );
        std::thread::sleep(Duration::from_millis(50));
    }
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
    // The dataset's settings, checked before anything is recorded.
    let shard_settings = donkit_preprocess::settings::ShardSettings {
        seed: 7,
        pairs: donkit_preprocess::settings::Pairs::Fixed(cli.pairs),
        folds: Some(cli.folds),
        samples_per_shard: 64,
        ..Default::default()
    };
    shard_settings.validate()?;
    let scenes = simcli::scenes_from_counts(cli.sequences, cli.frames, cli.stills);
    let rec_dir = cli.out.join("recordings");
    // Each run records afresh: an earlier run's files would be the same
    // scenes again (the next part numbers) in this run's dataset.
    if rec_dir.exists() {
        println!("removing the previous run's recordings in {}", rec_dir.display());
        std::fs::remove_dir_all(&rec_dir).with_context(|| format!("removing {}", rec_dir.display()))?;
    }
    std::fs::create_dir_all(&rec_dir).with_context(|| format!("creating {}", rec_dir.display()))?;
    let server = match &cli.bucket {
        Some(url) if cli.local_store => Some(local_store(url, &cli.out.join("store"))?),
        _ => None,
    };
    let upload = match &cli.bucket {
        Some(url) => {
            // This run's recordings alone: an earlier run's under the
            // prefix would enter the dataset. Nothing in a bucket is deleted.
            let rec_url = join_url(url, "recordings");
            let held = bucket_remote(&rec_url)?.list("")?;
            anyhow::ensure!(
                held.is_empty(),
                "{rec_url} already holds {} objects (an earlier run's?): give --bucket a fresh prefix",
                held.len()
            );
            donkit_recorder::upload::settings::UploadSettings { url: rec_url, ..Default::default() }
        }
        None => donkit_recorder::upload::settings::UploadSettings::default(),
    };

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
        upload,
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
    if cli.bucket.is_some() {
        wait_uploads(&recorder, scenes.len())?;
    }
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

    // preprocess shard --folds K on what was recorded (with --bucket: from
    // the bucket to the bucket, computed in OUT/work).
    let ds_dir = cli.out.join(if cli.bucket.is_some() { "work" } else { "dataset" });
    let t1 = Instant::now();
    let opts = |input: PathBuf| donkit_preprocess::dataset::RunOptions {
        inputs: vec![input],
        output: ds_dir.clone(),
        settings: shard_settings,
        progress: false,
    };
    let (m, ds_name) = match &cli.bucket {
        Some(url) => {
            let ds_url = join_url(url, "dataset");
            let (m, sent) = donkit_preprocess::dataset::publish::run_to_bucket(
                &opts(PathBuf::from(join_url(url, "recordings"))),
                &bucket_remote(&ds_url)?,
            )?;
            #[allow(clippy::cast_precision_loss, reason = "megabytes for display")]
            let mb = sent.uploaded_bytes as f64 / 1e6;
            println!("dataset written to {ds_url}: {} files sent ({mb:.1} MB), the manifest last", sent.uploaded);
            (m, ds_url)
        }
        None => (donkit_preprocess::dataset::run(&opts(rec_dir))?, ds_dir.display().to_string()),
    };
    println!(
        "preprocess shard --folds {} -> {}: {} scenes, {} frames, {} pairs ({} per frame), {} shards, {} frames without pose, in {:.1} s",
        cli.folds,
        ds_name,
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
        m.counts["geometric_pairs"], m.counts["match_pairs"], m.counts["match_shortfall"], ds_name, ds_name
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
    println!("  folds: {}", join_url(&ds_name, "folds.json"));
    println!("  manifest: {}", join_url(&ds_name, "manifest.json"));
    if cli.bucket.is_some() {
        let cache = donkit_fetch::CacheOptions { root: cli.out.join("cache"), ..Default::default() };
        let (mirror, _) = donkit_dataset_tools::remote::local_dataset(
            Path::new(&ds_name),
            donkit_dataset_tools::remote::Need::Everything,
            &cache,
        )?;
        let report = donkit_dataset_tools::verify::verify(&mirror)?;
        anyhow::ensure!(report.problems.is_empty(), "verify {ds_name}: {:?}", report.problems);
        println!("verify {ds_name}: 0 problems (every object fetched and checked)");
        println!("  train from it: donkit.SyntheticPairs(\"{ds_name}\", fold=0, split=\"train\")");
    }
    println!("total {:.1} s", t0.elapsed().as_secs_f64());
    if let (Some((server, key)), true) = (&server, cli.serve) {
        println!("the store serves until Enter (or the end of input, or Ctrl-C); from another shell:");
        for (k, v) in server.env(key) {
            println!("  export {k}={v}");
        }
        let mut line = String::new();
        std::io::stdin().read_line(&mut line).context("reading standard input")?;
        println!("stopping the store (its data stays in {})", cli.out.join("store").display());
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("donkit-demo: error: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::from(1)
        }
    }
}
