//! `bench_check` (`cargo bench -p donkit-tests --bench bench_check -- ARGS`):
//! the cost of the geometry check (issue 34) inside `preprocess shard`, on
//! given recordings (the demo's: `--input out/demo/recordings`): the shard
//! run with the check (the default) against the same run with
//! `check.enabled = false`, alternating, best of `--runs`, each into a
//! fresh directory (removed after it), on all cores; and `preprocess doctor` alone on the same
//! recordings (its scan included, one scene at a time); and the check as
//! `shard` runs it (`doctor::gate`, every scene in parallel on all cores)
//! timed alone on the scanned recordings, against the same shard time.
//!
//! Prints a Markdown table and a JSON line.

use clap::Parser;
use donkit_preprocess::dataset::{run as shard, RunOptions};
use donkit_preprocess::doctor::{check, offset::OffsetSearch};
use donkit_preprocess::settings::ShardSettings;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "The geometry check's cost against the shard run it is part of")]
struct Cli {
    /// Recordings (a directory or files), e.g. out/demo/recordings.
    #[arg(long, required = true)]
    input: Vec<PathBuf>,
    /// Timed runs of each (the best is reported).
    #[arg(long, default_value_t = 3)]
    runs: u32,
    /// Folds, as the demo's dataset has them.
    #[arg(long, default_value_t = 8)]
    folds: u32,
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let dir = tempfile::tempdir()?;
    let with = ShardSettings { folds: Some(cli.folds), ..ShardSettings::default() };
    let mut without = with.clone();
    without.check.enabled = false;
    let time = |s: &ShardSettings, name: String| -> anyhow::Result<f64> {
        let out = dir.path().join(name);
        let t = Instant::now();
        shard(&RunOptions { inputs: cli.input.clone(), output: out.clone(), settings: s.clone(), progress: false })?;
        let secs = t.elapsed().as_secs_f64();
        // The demo's dataset is about 8.5 GB: one on disk at a time.
        std::fs::remove_dir_all(&out)?;
        Ok(secs)
    };
    let (mut best_with, mut best_without, mut best_doctor) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut best_gate = f64::INFINITY;
    let (mut scanned, _) = donkit_preprocess::scanned::scan_all(&cli.input, &with, false)?;
    let plan = donkit_preprocess::plan::make_plan(&scanned, &with)?;
    let work = dir.path().join("gate");
    std::fs::create_dir_all(&work)?;
    for r in 0..cli.runs {
        best_without = best_without.min(time(&without, format!("without-{r}"))?);
        best_with = best_with.min(time(&with, format!("with-{r}"))?);
        let t = Instant::now();
        let checks = check(&cli.input, &with, &dir.path().join("doctor"), &OffsetSearch::default())?;
        best_doctor = best_doctor.min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let gate = donkit_preprocess::doctor::gate::gate(&mut scanned, &plan, &with, &work)?;
        best_gate = best_gate.min(t.elapsed().as_secs_f64());
        anyhow::ensure!(gate.records.iter().any(Option::is_some), "no scene checked");
        anyhow::ensure!(!checks.is_empty(), "no scenes checked");
    }
    println!("| measurement | value | reference (same run) | ratio |");
    println!("|---|---|---|---|");
    println!(
        "| shard with the geometry check, s | {best_with:.1} | shard without it, {best_without:.1} s | {:.3} |",
        best_with / best_without
    );
    println!(
        "| the check as shard runs it (doctor::gate, all cores), s | {best_gate:.2} | shard without the check, {best_without:.1} s | {:.3} |",
        best_gate / best_without
    );
    println!(
        "| preprocess doctor alone (scan and checks), s | {best_doctor:.1} | shard without the check, {best_without:.1} s | {:.3} |",
        best_doctor / best_without
    );
    println!(
        "{{\"shard_with_check_s\":{best_with:.2},\"shard_without_check_s\":{best_without:.2},\"doctor_s\":{best_doctor:.2},\"gate_s\":{best_gate:.2},\"runs\":{}}}",
        cli.runs
    );
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench-check: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
