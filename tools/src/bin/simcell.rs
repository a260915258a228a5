//! `simcell`: the simulated bin-picking cell.

use anyhow::Context;
use clap::{Parser, Subcommand};
use donkit_sim::cell::CellSettings;
use donkit_sim::mcap_out::McapOptions;
use donkit_tools::simcli;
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

fn settings(a: &SceneArgs) -> CellSettings {
    CellSettings {
        seed: a.seed,
        bin: donkit_sim::cell::CameraSpec::bin_default(a.downscale),
        compress_stills: a.compress_stills,
        ..CellSettings::default()
    }
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Write { out, compression, scenes } => {
            let opts = McapOptions { compression: simcli::parse_compression(&compression)?, ..McapOptions::default() };
            let specs = simcli::scenes_from_counts(scenes.sequences, scenes.frames, scenes.stills);
            for (id, n, bytes) in simcli::write_all(&settings(&scenes), &specs, &out, opts)? {
                println!("{id}: {n} messages, {bytes} bytes");
            }
        }
        Cmd::Sheet { out, per_scene, scenes } => {
            let specs = simcli::scenes_from_counts(scenes.sequences, scenes.frames, scenes.stills);
            let img = simcli::sheet(&settings(&scenes), &specs, per_scene);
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
            eprintln!("simcell: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
