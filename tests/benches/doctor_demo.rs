//! `doctor_demo` (`cargo bench -p donkit-tests --bench doctor_demo -- ARGS`):
//! issue 34's figures on the demo's own wrist scenes (`donkit-demo`'s
//! cell: 640×480 at 5 Hz, 40 frames of the orbit, `default_scenes`'
//! `wrist-NN`), not a timing. For each injected camera clock offset
//! (`--offsets`, ms), every wrist scene is written as the demo writes it
//! and checked (`preprocess::doctor::check_scene` through `check`): the
//! estimate against the truth. For the offsets in `--tables-at`, the first
//! scene's match tables are built by `shard` with `--auto-time-offset`
//! and held to the exact truth (median and p99 px), beside the same
//! tables built with the check off.
//!
//! Prints Markdown tables and a JSON line; exits 1 when a figure misses
//! issue 34's target (±2 ms, ±1 ms clean; tables ≤ 0.25 px median and
//! ≤ 1 px p99 with the estimate applied).

use clap::Parser;
use donkit_preprocess::dataset::{run as shard, RunOptions};
use donkit_preprocess::doctor::{check, offset::OffsetSearch};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_sim::cell::{default_scenes, CellSettings, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_tests::truth::{score_row, tables, Score};
use rayon::prelude::*;
use std::path::Path;
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "The geometry check on the demo's wrist scenes with injected clock offsets")]
struct Cli {
    /// Injected offsets, ms.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "-60,-50,-40,-30,-20,-10,0,10,20,30,40,50,60"
    )]
    offsets: Vec<i64>,
    /// Wrist scenes per offset (the demo has 8).
    #[arg(long, default_value_t = 8)]
    scenes: usize,
    /// Offsets at which the first scene's tables are built and scored.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, default_value = "-60,0,40")]
    tables_at: Vec<i64>,
    /// Depth noise σ = K·Z² (0.004: a D435-class sensor).
    #[arg(long, default_value_t = 0.0)]
    depth_noise: f64,
}

/// The demo's cell (`donkit-demo`'s defaults) with `offset_ms` on the camera clock.
fn cell(offset_ms: i64, noise: f64) -> CellSettings {
    let mut c = CellSettings::default();
    c.wrist.rate_hz = 5.0;
    c.depth_noise_per_m = noise;
    c.clock_offset_ns = offset_ms * 1_000_000;
    c
}

/// The match tables' truth errors (median, p99 px) of the scene under `out`.
fn score(sim: &SimScene, out: &Path, scene: &str, keypoints: usize) -> (f64, f64) {
    let t = tables(&out.join(format!("matches/{scene}.npz")));
    let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
    let mut sc = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
    let w = 2 * keypoints;
    for p in 0..fa.len() {
        let r = p * w..p * w + w;
        score_row(sim, fa[p] as u32, fb[p] as u32, &uva[r.clone()], &uvb[r], &mut sc, true);
    }
    (sc.q(0.5), sc.q(0.99))
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let wrist: Vec<SceneSpec> = default_scenes(8, 40, 12)
        .into_iter()
        .filter(|s| s.id.as_str().starts_with("wrist-"))
        .take(cli.scenes)
        .collect();
    println!("| injected | estimates (scene: ms ± σ) | worst error |");
    println!("|---|---|---|");
    let mut worst_all: f64 = 0.0;
    let mut worst_clean: f64 = 0.0;
    for &offset in &cli.offsets {
        let c = cell(offset, cli.depth_noise);
        let mut cells = Vec::new();
        let mut worst: f64 = 0.0;
        // The scenes in parallel (each written, checked and removed on its own).
        let results: Vec<anyhow::Result<_>> = wrist
            .par_iter()
            .map(|spec| {
                let dir = tempfile::tempdir()?;
                let rec = dir.path().join("rec");
                std::fs::create_dir_all(&rec)?;
                let sim = SimScene::new(&c, spec);
                write_scene(&sim, &rec.join(format!("{}.mcap", spec.id)), McapOptions::default())?;
                let work = dir.path().join("work");
                Ok(check(&[rec], &ShardSettings::default(), &work, &OffsetSearch::default())?.remove(0).time_offset)
            })
            .collect();
        for r in results {
            match &r? {
                Ok(e) => {
                    worst = worst.max((e.offset_ms - offset as f64).abs());
                    cells.push(format!("{:+.2} ± {:.2}", e.offset_ms, e.sigma_ms));
                }
                Err(why) => {
                    worst = f64::INFINITY;
                    cells.push(format!("not measurable: {why}"));
                }
            }
        }
        println!("| {offset:+} ms | {} | {worst:.2} ms |", cells.join(", "));
        worst_all = worst_all.max(worst);
        if offset == 0 {
            worst_clean = worst;
        }
    }
    println!();
    println!("| injected | tables, check off: median / p99 | tables, --auto-time-offset: median / p99 |");
    println!("|---|---|---|");
    let (mut worst_p99, mut worst_median): (f64, f64) = (0.0, 0.0);
    for &offset in &cli.tables_at {
        let c = cell(offset, cli.depth_noise);
        let spec = &wrist[0];
        let dir = tempfile::tempdir()?;
        let rec = dir.path().join("rec");
        std::fs::create_dir_all(&rec)?;
        let sim = SimScene::new(&c, spec);
        write_scene(&sim, &rec.join(format!("{}.mcap", spec.id)), McapOptions::default())?;
        let mut s = ShardSettings { seed: 3, pairs: Pairs::Fixed(1), correspondences: 32, ..ShardSettings::default() };
        s.tables.match_pairs = 100;
        let keypoints = s.tables.match_keypoints;
        let mut off = s.clone();
        off.check.enabled = false;
        s.check.auto_time_offset = true;
        let go = |s: &ShardSettings, name: &str| -> anyhow::Result<(f64, f64)> {
            let out = dir.path().join(name);
            shard(&RunOptions {
                inputs: vec![rec.clone()],
                output: out.clone(),
                settings: s.clone(),
                progress: false,
            })?;
            Ok(score(&sim, &out, spec.id.as_str(), keypoints))
        };
        let (m0, p0) = go(&off, "off")?;
        let (m1, p1) = go(&s, "auto")?;
        worst_p99 = worst_p99.max(p1);
        worst_median = worst_median.max(m1);
        println!("| {offset:+} ms | {m0:.3} / {p0:.3} px | {m1:.3} / {p1:.3} px |");
    }
    // The targets: ±2 ms (±1 ms clean); tables back at ≤ 0.25 px median, ≤ 1 px p99.
    let met = worst_all <= 2.0 && worst_clean <= 1.0 && worst_p99 <= 1.0 && worst_median <= 0.25;
    println!(
        "{{\"worst_error_ms\":{worst_all:.3},\"worst_clean_ms\":{worst_clean:.3},\"worst_p99_auto_px\":{worst_p99:.3},\"scenes\":{},\"depth_noise\":{}}}",
        wrist.len(),
        cli.depth_noise
    );
    if !met {
        eprintln!("doctor-demo: a figure misses its target (see above)");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("doctor-demo: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
