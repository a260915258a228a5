//! `bench_bucket` (`cargo bench -p donkit-tests --bench bench_bucket -- ARGS`):
//! `preprocess shard` with its recordings in a bucket (Garage on loopback,
//! `.ci/garage`'s) against the same run from local disk, alternating, best
//! of `--runs`, on all cores: recordings read from the bucket by range
//! (the dataset written locally), and bucket to bucket (the dataset
//! written in a work directory, then uploaded, verified, manifest last).
//! Also the upload of the recordings (`Remote::upload_file`: hash, multipart
//! put, size check) against copying them on the local disk (`std::fs::copy`
//! and fsync), and reading them back from the bucket (`Remote::hash`).
//!
//! Prints a Markdown table and a JSON line.

use clap::Parser;
use donkit_cell_tools::s3server::{garage_binary, S3Server};
use donkit_preprocess::dataset::publish::run_to_bucket;
use donkit_preprocess::dataset::{run as shard, RunOptions};
use donkit_preprocess::settings::ShardSettings;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "preprocess shard from and to a bucket against local disk")]
struct Cli {
    /// A directory of recordings (e.g. `simcell write`'s or the demo's).
    #[arg(long)]
    input: PathBuf,
    /// Timed runs of each (the best is reported).
    #[arg(long, default_value_t = 2)]
    runs: u32,
    /// Folds.
    #[arg(long, default_value_t = 8)]
    folds: u32,
}

fn files(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    v.sort();
    anyhow::ensure!(!v.is_empty(), "{}: no .mcap recordings", dir.display());
    Ok(v)
}

#[allow(clippy::too_many_lines, reason = "one measurement, start to end")]
fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let dir = tempfile::tempdir()?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace").to_owned();
    let server = S3Server::start(&garage_binary(&root), &dir.path().join("garage"))?;
    server.create_bucket("bench")?;
    let key = server.create_key("bench")?;
    server.allow("bench", &key, true)?;
    donkit_storage::configure_bucket("s3://bench", server.options(&key));
    let remote = |rel: &str| -> anyhow::Result<donkit_storage::Remote> {
        match donkit_storage::Location::parse(&format!("s3://bench/{rel}"))? {
            donkit_storage::Location::Remote(r) => Ok(r),
            donkit_storage::Location::Local(_) => anyhow::bail!("s3:// is remote"),
        }
    };
    let inputs = files(&cli.input)?;
    let bytes: u64 = inputs.iter().map(|p| p.metadata().map_or(0, |m| m.len())).sum();
    let mb = bytes as f64 / 1e6;

    // The recordings into the bucket, against a local copy of them.
    let rec = remote("recordings")?;
    let copy_dir = dir.path().join("copy");
    std::fs::create_dir_all(&copy_dir)?;
    let (mut best_up, mut best_copy, mut best_read) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    for _ in 0..cli.runs {
        let t = Instant::now();
        for p in &inputs {
            let dst = copy_dir.join(p.file_name().expect("name"));
            std::fs::copy(p, &dst)?;
            std::fs::File::open(&dst)?.sync_all()?;
        }
        best_copy = best_copy.min(t.elapsed().as_secs_f64());
        std::fs::remove_dir_all(&copy_dir)?;
        std::fs::create_dir_all(&copy_dir)?;
        let t = Instant::now();
        for p in &inputs {
            rec.upload_file(p, &p.file_name().expect("name").to_string_lossy())?;
        }
        best_up = best_up.min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        for p in &inputs {
            rec.hash(&p.file_name().expect("name").to_string_lossy())?;
        }
        best_read = best_read.min(t.elapsed().as_secs_f64());
    }

    let settings = ShardSettings { folds: Some(cli.folds), ..ShardSettings::default() };
    let opts = |input: PathBuf, output: PathBuf| RunOptions {
        inputs: vec![input],
        output,
        settings: settings.clone(),
        progress: false,
    };
    let (mut best_local, mut best_in, mut best_both) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut dataset_mb = 0.0;
    for r in 0..cli.runs {
        let out = dir.path().join(format!("local-{r}"));
        let t = Instant::now();
        let m = shard(&opts(cli.input.clone(), out.clone()))?;
        let local_s = t.elapsed().as_secs_f64();
        best_local = best_local.min(local_s);
        dataset_mb = m.outputs.iter().map(|o| o.size).sum::<u64>() as f64 / 1e6;
        let local_manifest = std::fs::read(out.join("manifest.json"))?;
        std::fs::remove_dir_all(&out)?;

        let out = dir.path().join(format!("from-bucket-{r}"));
        let t = Instant::now();
        shard(&opts(PathBuf::from("s3://bench/recordings"), out.clone()))?;
        let in_s = t.elapsed().as_secs_f64();
        best_in = best_in.min(in_s);
        // Each run's pair, for the run-to-run spread of the ratio.
        eprintln!("run {r}: local {local_s:.1} s, recordings from the bucket {in_s:.1} s ({:.3})", in_s / local_s);
        anyhow::ensure!(std::fs::read(out.join("manifest.json"))? == local_manifest, "the bucket's run differs");
        std::fs::remove_dir_all(&out)?;

        let work = dir.path().join(format!("work-{r}"));
        let ds = remote(&format!("datasets/run-{r}"))?;
        let t = Instant::now();
        run_to_bucket(&opts(PathBuf::from("s3://bench/recordings"), work.clone()), &ds)?;
        best_both = best_both.min(t.elapsed().as_secs_f64());
        anyhow::ensure!(ds.get("manifest.json")?.as_ref() == local_manifest.as_slice(), "the bucket's dataset differs");
        std::fs::remove_dir_all(&work)?;
        for o in ds.list("")? {
            ds.delete(&o.rel)?;
        }
    }
    println!("recordings: {} files, {mb:.0} MB; dataset {dataset_mb:.0} MB; best of {}", inputs.len(), cli.runs);
    println!("| measurement | s | MB/s | reference (same run) | ratio |");
    println!("|---|---|---|---|---|");
    println!(
        "| upload the recordings (upload_file) | {best_up:.2} | {:.0} | local copy + fsync, {best_copy:.2} s | {:.2} |",
        mb / best_up,
        best_up / best_copy
    );
    println!("| read them back (Remote::hash) | {best_read:.2} | {:.0} | | |", mb / best_read);
    println!(
        "| shard, recordings from the bucket | {best_in:.1} | | shard from local disk, {best_local:.1} s | {:.3} |",
        best_in / best_local
    );
    println!(
        "| shard, bucket to bucket (work dir, upload, verify) | {best_both:.1} | | shard from local disk, {best_local:.1} s | {:.3} |",
        best_both / best_local
    );
    println!(
        "{}",
        serde_json::json!({"recordings_mb": mb, "dataset_mb": dataset_mb, "upload_s": best_up, "copy_s": best_copy,
            "read_s": best_read, "local_s": best_local, "from_bucket_s": best_in, "bucket_to_bucket_s": best_both})
    );
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench_bucket: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
