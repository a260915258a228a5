//! `donkit-demo`: the main job on the embedded default — the simulated cell
//! writing a set of recordings (grows into cell → Zenoh → recorder →
//! preprocess as the pipeline lands).

use clap::Parser;
use donkit_sim::cell::CellSettings;
use donkit_sim::mcap_out::McapOptions;
use donkit_tools::simcli;
use std::path::PathBuf;
use std::process::ExitCode;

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
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let mut settings = CellSettings::default();
    settings.wrist.rate_hz = cli.wrist_rate;
    let scenes = simcli::scenes_from_counts(cli.sequences, cli.frames, cli.stills);
    let rec = cli.out.join("recordings");
    let t0 = std::time::Instant::now();
    let rows = simcli::write_all(&settings, &scenes, &rec, McapOptions::default())?;
    println!("simulated cell -> {} ({:.1} s)", rec.display(), t0.elapsed().as_secs_f64());
    for (id, n, bytes) in &rows {
        println!("  {id:<12} {n:>6} messages {:>8.1} MB", *bytes as f64 / 1e6);
    }
    println!("open any of them in Foxglove (File > Open local file): no plugin needed");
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
