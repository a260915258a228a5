//! `verify DATASET`: check a `preprocess shard` output against its manifest
//! and the dataset contract; prints every problem (file, member or array,
//! what is wrong) and a summary, or the report as JSON with `--json`.
//! Exit status 0 when clean, 1 when anything is wrong, 2 when verification
//! could not run.

use clap::Parser;
use donkit_dataset_tools::remote::{local_dataset, Need};
use donkit_fetch::CacheOptions;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "Verify a dataset written by `preprocess shard`")]
struct Cli {
    /// The dataset directory (the one holding manifest.json), or its URL
    /// (`s3://bucket/prefix`, `gs://…`, `az://…`): every object under the
    /// prefix is fetched into the cache (`$DONKIT_CACHE`) and checked.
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
    let (dir, note) = local_dataset(&cli.dataset, Need::Everything, &CacheOptions::default())?;
    if let Some(note) = &note {
        eprintln!("{note}");
    }
    let report = pool.install(|| donkit_dataset_tools::verify::verify(&dir))?;
    // A bucket's objects are checked in the cache: name them by their URLs.
    let named = |line: String| match note {
        Some(_) => line.replace(&dir.display().to_string(), &cli.dataset.display().to_string()),
        None => line,
    };
    if cli.json {
        println!("{}", named(serde_json::to_string_pretty(&report)?));
    } else {
        for p in &report.problems {
            println!("{}", named(p.to_string()));
        }
        for s in &report.checked.skipped {
            println!("skipped: {s}");
        }
        println!("{}", named(report.summary()));
    }
    Ok(ExitCode::from(report.exit_status()))
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("verify: error: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::from(2)
        }
    }
}
