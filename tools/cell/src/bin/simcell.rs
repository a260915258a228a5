//! `simcell`: the simulated bin-picking cell.

use anyhow::Context;
use clap::{Parser, Subcommand};
use donkit_cell_tools::simcli;
use donkit_sim::cell::CellSettings;
use donkit_sim::mcap_out::McapOptions;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "A simulated bin-picking cell with exact ground truth")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Args, Clone)]
struct SceneArgs {
    /// Number of wrist-camera orbit scenes (role `fold`).
    #[arg(long, default_value_t = 8)]
    sequences: u32,
    /// Frames per wrist scene (30 Hz).
    #[arg(long, default_value_t = 60)]
    frames: u32,
    /// Bin configurations of the stills scene.
    #[arg(long, default_value_t = 12)]
    stills: u32,
    /// Master seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Bin camera downscale of 1944x1200.
    #[arg(long, default_value_t = 3)]
    downscale: u32,
    /// Publish stills as PNG CompressedImage.
    #[arg(long)]
    compress_stills: bool,
    #[command(flatten)]
    faults: simcli::FaultArgs,
}

#[derive(Subcommand)]
enum Cmd {
    /// Write every scene as an MCAP file in the recording conventions.
    Write {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Chunk compression: zstd, lz4 or none.
        #[arg(long, default_value = "zstd")]
        compression: String,
        #[command(flatten)]
        scenes: SceneArgs,
    },
    /// Publish every scene over Zenoh (the cell as the recorder sees it),
    /// starting and stopping a recorder's scenes over its control key if
    /// `--recorder` is given.
    Publish {
        /// A standard zenoh json5 config file.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// Endpoint to connect to (default: listen on tcp/127.0.0.1:7447 as a peer).
        #[arg(long)]
        connect: Vec<String>,
        /// Endpoint to listen on.
        #[arg(long)]
        listen: Vec<String>,
        /// Key-expression prefix.
        #[arg(long, default_value = "cell")]
        prefix: String,
        /// Playback speed (1 = real time, 0 = as fast as possible).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Stamp messages with the wall clock instead of the simulator's clock.
        #[arg(long)]
        live_clock: bool,
        /// Name of a recorder to drive (start/stop one scene per simulated scene).
        #[arg(long)]
        recorder: Option<String>,
        /// Publish as the cell's ROS 2 drivers do (realsense-ros, zivid-ros, a robot driver)
        /// through rmw_zenoh or zenoh-bridge-ros2dds, with that style's keys and liveliness tokens.
        #[arg(long, value_name = "STYLE")]
        ros2: Option<simcli::Ros2Arg>,
        #[command(flatten)]
        scenes: SceneArgs,
    },
    /// Draw a PNG contact sheet of wrist frames, depth and bin stills.
    Sheet {
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Frames per scene.
        #[arg(long, default_value_t = 4)]
        per_scene: u32,
        #[command(flatten)]
        scenes: SceneArgs,
    },
}

fn settings(a: &SceneArgs) -> anyhow::Result<CellSettings> {
    let mut s = CellSettings {
        seed: a.seed,
        bin: donkit_sim::cell::CameraSpec::bin_default(a.downscale),
        compress_stills: a.compress_stills,
        ..CellSettings::default()
    };
    a.faults.apply(&mut s)?;
    Ok(s)
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Write { out, compression, scenes } => {
            let opts = McapOptions { compression: simcli::parse_compression(&compression)?, ..McapOptions::default() };
            let specs = simcli::scenes_from_counts(scenes.sequences, scenes.frames, scenes.stills);
            for (id, n, bytes) in simcli::write_all(&settings(&scenes)?, &specs, &out, opts)? {
                println!("{id}: {n} messages, {bytes} bytes");
            }
        }
        Cmd::Publish { zenoh_config, connect, listen, prefix, speed, live_clock, recorder, ros2, scenes } => {
            use donkit_recorder::zconf::SessionSpec;
            let listen = if listen.is_empty() && connect.is_empty() && zenoh_config.is_none() {
                vec!["tcp/127.0.0.1:7447".to_owned()]
            } else {
                listen
            };
            let spec = SessionSpec {
                mode: Some("peer".into()),
                listen,
                connect,
                no_multicast: zenoh_config.is_none(),
                tls: None,
            };
            let config = spec.build(zenoh_config.as_deref())?;
            let mut cell = match ros2 {
                Some(style) => donkit_cell_tools::cell::CellPublisher::open_ros2(config, &prefix, style.into())?,
                None => donkit_cell_tools::cell::CellPublisher::open(config, &prefix)?,
            };
            let opts = donkit_cell_tools::cell::PublishOptions { speed, live_clock, ..Default::default() };
            let specs = simcli::scenes_from_counts(scenes.sequences, scenes.frames, scenes.stills);
            let settings = settings(&scenes)?;
            for spec in &specs {
                if let Some(name) = &recorder {
                    simcli::control(
                        cell.session(),
                        &prefix,
                        name,
                        &serde_json::json!({
                            "cmd": "start", "id": spec.id.as_str(), "kind": spec.kind, "role": spec.role.as_str()
                        }),
                    )?;
                }
                let sim = donkit_sim::cell::SimScene::new(&settings, spec);
                let p = cell.publish_scene(&sim, opts)?;
                #[allow(clippy::cast_precision_loss, reason = "megabytes for display")]
                let mb = p.bytes as f64 / 1e6;
                println!("{}: {} messages, {mb:.1} MB", spec.id, p.messages.len());
                if let Some(name) = &recorder {
                    // Give the recorder a moment to drain before the scene ends.
                    std::thread::sleep(std::time::Duration::from_millis(500));
                    simcli::control(cell.session(), &prefix, name, &serde_json::json!({"cmd": "stop"}))?;
                }
            }
            cell.close();
        }
        Cmd::Sheet { out, per_scene, scenes } => {
            let specs = simcli::scenes_from_counts(scenes.sequences, scenes.frames, scenes.stills);
            let img = simcli::sheet(&settings(&scenes)?, &specs, per_scene);
            simcli::save_png(&img, &out).context("saving the contact sheet")?;
            println!("{}: {}x{}", out.display(), img.width, img.height);
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("simcell: error: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::from(1)
        }
    }
}
