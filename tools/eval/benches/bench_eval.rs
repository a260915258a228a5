//! `bench_eval` (`cargo bench -p donkit-eval --bench bench_eval -- ARGS`):
//! speed of the descriptor-based prediction of the evaluation
//! (exact nearest descriptor, grouped by frame B) at the method's scale —
//! by default 1000 pairs × 200 keypoints at 640×480×64 float32 — on 1 and
//! 2 threads, next to two references in the same run: a straightforward
//! numpy implementation (the venv's Python, `$DONKIT_PYTHON` or `.venv`)
//! and the naive scalar Rust loop, each on a subset and compared by
//! keypoints per second.
//!
//! Descriptors are random (uniform in [−1, 1]); each query is B's
//! descriptor at a random pixel plus small noise, so the right answer is
//! known and checked.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    reason = "the benchmark's synthetic descriptor images and rates"
)]

use anyhow::Context;
use clap::Parser;
use donkit_eval::desc::{nearest, nearest_naive, DescImage};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Benchmark of the evaluation's exact nearest-descriptor prediction")]
struct Cli {
    /// Image pairs.
    #[arg(long, default_value_t = 1000)]
    pairs: usize,
    /// Keypoints per pair.
    #[arg(long, default_value_t = 200)]
    keypoints: usize,
    /// Descriptor image width.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Descriptor image height.
    #[arg(long, default_value_t = 480)]
    height: usize,
    /// Descriptor dimension D.
    #[arg(long, default_value_t = 64)]
    dim: usize,
    /// Distinct frames B the pairs are spread over (each searched once for its pairs).
    #[arg(long, default_value_t = 50)]
    frames: usize,
    /// Thread counts to time, comma-separated.
    #[arg(long, default_value = "1,2", value_delimiter = ',')]
    threads: Vec<usize>,
    /// Frames B the numpy reference runs on (0 = skip it).
    #[arg(long, default_value_t = 2)]
    reference_frames: usize,
    /// Queries the naive scalar loop runs on (0 = skip it).
    #[arg(long, default_value_t = 100)]
    naive_queries: usize,
    /// Scratch directory for the numpy reference's inputs.
    #[arg(long, default_value = "/tmp/donkit-bench-eval")]
    dir: PathBuf,
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench-eval: {e:#}");
            ExitCode::FAILURE
        }
    }
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*.
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Frame `f`'s random descriptor image.
fn frame(cli: &Cli, f: usize) -> DescImage {
    let mut r = Rng(0x9e37_79b9_7f4a_7c15 ^ (f as u64 + 1).wrapping_mul(0xd1b5_4a32_d192_ed03));
    let data = (0..cli.width * cli.height * cli.dim).map(|_| r.unit() * 2.0 - 1.0).collect();
    DescImage { width: cli.width, height: cli.height, dim: cli.dim, data }
}

/// Queries of frame `f` (its pairs × keypoints): descriptors at random pixels plus noise, with the pixels.
fn queries(cli: &Cli, img: &DescImage, f: usize) -> (Vec<f32>, Vec<u32>) {
    let pairs = cli.pairs / cli.frames + usize::from(f < cli.pairs % cli.frames);
    let mut r = Rng(0x51_7cc1_b727_220a ^ (f as u64 + 7).wrapping_mul(0x94d0_49bb_1331_11eb));
    let n = pairs * cli.keypoints;
    let mut q = Vec::with_capacity(n * cli.dim);
    let mut truth = Vec::with_capacity(n);
    for _ in 0..n {
        let p = (r.next() % img.pixels() as u64) as usize;
        truth.push(p as u32);
        q.extend(img.at(p % img.width, p / img.width).iter().map(|&v| v + (r.unit() - 0.5) * 0.02));
    }
    (q, truth)
}

fn python() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("DONKIT_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    venv.exists().then_some(venv)
}

const NUMPY_REFERENCE: &str = r#"
import json, sys, time, numpy as np
d = sys.argv[1]; frames = int(sys.argv[2])
total_s = 0.0; nq = 0; out = []
for f in range(frames):
    img = np.load(f"{d}/img{f}.npy"); q = np.load(f"{d}/q{f}.npy")
    h, w, dim = img.shape
    t0 = time.perf_counter()
    p = img.reshape(-1, dim)
    pn = (p * p).sum(1)
    idx = np.empty(len(q), dtype=np.int64)
    for s in range(0, len(q), 256):
        qb = q[s:s + 256]
        d2 = (qb * qb).sum(1)[:, None] - 2.0 * (qb @ p.T) + pn[None, :]
        idx[s:s + 256] = d2.argmin(1)
    total_s += time.perf_counter() - t0
    nq += len(q)
    np.save(f"{d}/idx{f}.npy", idx.astype(np.int32))
print(json.dumps({"seconds": total_s, "queries": nq}))
"#;

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    anyhow::ensure!(cli.frames > 0 && cli.frames <= cli.pairs, "--frames must lie in 1..=--pairs");
    let total = cli.pairs * cli.keypoints;
    println!(
        "bench-eval: {} pairs x {} keypoints = {total} queries over {} frames B of {}x{}x{} float32",
        cli.pairs, cli.keypoints, cli.frames, cli.width, cli.height, cli.dim
    );
    let mut results = Vec::new();
    let mut reference_answers: Vec<Vec<u32>> = Vec::new();
    for &threads in &cli.threads {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
        let (mut seconds, mut correct, mut answers0) = (0.0f64, 0usize, Vec::new());
        for f in 0..cli.frames {
            let img = frame(&cli, f);
            let (q, truth) = queries(&cli, &img, f);
            let t0 = Instant::now();
            let hits = pool.install(|| nearest(&img, &q));
            seconds += t0.elapsed().as_secs_f64();
            correct += hits.iter().zip(&truth).filter(|(a, b)| a == b).count();
            if f < cli.reference_frames {
                answers0.push(hits);
            }
        }
        let kps = total as f64 / seconds;
        println!(
            "  blocked exact search, {threads} thread(s): {seconds:.2} s, {kps:.0} keypoints/s, {correct}/{total} at the planted pixel"
        );
        if reference_answers.is_empty() {
            reference_answers = answers0;
        } else {
            anyhow::ensure!(reference_answers == answers0, "answers differ between thread counts");
        }
        results.push(
            serde_json::json!({"threads": threads, "seconds": seconds, "keypoints_per_s": kps, "correct": correct}),
        );
    }
    let mut refs = Vec::new();
    if cli.naive_queries > 0 {
        let img = frame(&cli, 0);
        let (q, _) = queries(&cli, &img, 0);
        let n = cli.naive_queries.min(q.len() / cli.dim);
        let t0 = Instant::now();
        let hits = nearest_naive(&img, &q[..n * cli.dim]);
        let s = t0.elapsed().as_secs_f64();
        let agree = reference_answers.first().map_or(0, |a| a.iter().zip(&hits).filter(|(x, y)| x == y).count());
        println!("  naive scalar loop (1 thread, f64 distances): {n} queries in {s:.2} s, {:.0} keypoints/s; {agree}/{n} agree", n as f64 / s);
        refs.push(serde_json::json!({"reference": "naive_scalar", "queries": n, "seconds": s, "keypoints_per_s": n as f64 / s, "agree": agree}));
    }
    match (cli.reference_frames.min(cli.frames), python()) {
        (0, _) => {}
        (_, None) => println!("  numpy reference: skipped (no $DONKIT_PYTHON and no .venv; run .ci/python-env)"),
        (nf, Some(py)) => {
            std::fs::create_dir_all(&cli.dir).with_context(|| format!("creating {}", cli.dir.display()))?;
            for f in 0..nf {
                let img = frame(&cli, f);
                let (q, _) = queries(&cli, &img, f);
                std::fs::write(cli.dir.join(format!("img{f}.npy")), img.to_npy())?;
                let qa = donkit_format::npy::Array::f32(&[q.len() / cli.dim, cli.dim], &q);
                std::fs::write(cli.dir.join(format!("q{f}.npy")), qa.to_npy())?;
            }
            for &threads in &cli.threads {
                let out = Command::new(&py)
                    .arg("-c")
                    .arg(NUMPY_REFERENCE)
                    .arg(&cli.dir)
                    .arg(nf.to_string())
                    .env("OPENBLAS_NUM_THREADS", threads.to_string())
                    .env("OMP_NUM_THREADS", threads.to_string())
                    .env("MKL_NUM_THREADS", threads.to_string())
                    .output()
                    .with_context(|| format!("running {}", py.display()))?;
                anyhow::ensure!(
                    out.status.success(),
                    "numpy reference failed: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
                let (s, n) = (v["seconds"].as_f64().unwrap_or(f64::NAN), v["queries"].as_u64().unwrap_or(0));
                let mut agree = 0;
                for (f, ours) in reference_answers.iter().enumerate().take(nf) {
                    let b = std::fs::read(cli.dir.join(format!("idx{f}.npy")))?;
                    let a = donkit_format::npy::parse_npy(&b).map_err(|e| anyhow::anyhow!("idx{f}.npy: {e}"))?;
                    let theirs: Vec<f64> = a.to_f64();
                    agree += ours.iter().zip(&theirs).filter(|(x, y)| f64::from(**x) == **y).count();
                }
                let kps = n as f64 / s;
                let ours = results.iter().find(|r| r["threads"] == threads).and_then(|r| r["keypoints_per_s"].as_f64());
                println!(
                    "  numpy reference ({threads} BLAS thread(s)): {n} queries in {s:.2} s, {kps:.0} keypoints/s; {agree}/{n} agree; ours/numpy = {:.2}",
                    ours.map_or(f64::NAN, |o| o / kps)
                );
                refs.push(serde_json::json!({"reference": "numpy", "threads": threads, "queries": n, "seconds": s, "keypoints_per_s": kps, "agree": agree}));
            }
            let _ = std::fs::remove_dir_all(&cli.dir);
        }
    }
    println!("{}", serde_json::json!({"runs": results, "references": refs}));
    Ok(ExitCode::SUCCESS)
}
