//! `verify DATASET`: check a `preprocess shard` output against its manifest
//! and the dataset contract; prints every problem (file, member or array,
//! what is wrong) and a summary, or the report as JSON with `--json`.
//! Exit status 0 when clean, 1 when anything is wrong, 2 when verification
//! could not run.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "Verify a dataset written by `preprocess shard`")]
struct Cli {
    /// The dataset directory (the one holding manifest.json).
    dataset: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cli.threads.unwrap_or(0)).build()?;
    let report = pool.install(|| donkit_dataset_tools::verify::verify(&cli.dataset))?;
    if cli.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        for p in &report.problems {
            println!("{p}");
        }
        for s in &report.checked.skipped {
            println!("skipped: {s}");
        }
        println!("{}", report.summary());
    }
    Ok(ExitCode::from(report.exit_status()))
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("verify: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
