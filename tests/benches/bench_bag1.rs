//! `bench_bag1` (`cargo bench -p donkit-tests --bench bench_bag1 -- ARGS`):
//! the costs of real-sensor input (issue 33), each against a reference
//! measured in the same run:
//! - the ROS 1 bag reader (`preprocess::bag1`, lz4 chunks) against the MCAP
//!   reader on the same simulated wrist recording at 640×480 (the bag
//!   written from it by `tests/python/make_ros_bags.py --ros1`): payload
//!   MB/s of a full pass (open, every message), best of `--runs`, the two
//!   alternating;
//! - depth registration (`preprocess::register`) of a D435-like depth
//!   stream (848×480, a 90° lens, 15 mm beside the colour camera) into the
//!   640×480 colour camera, in ms per frame, against `preprocess shard`'s
//!   time per frame on the same recording (1 thread, the default settings),
//!   and of the same frames with 5 % of their depth pixels missing at
//!   random against the whole frames;
//! - `preprocess shard` on the same orbit published as realsense-ros
//!   without alignment does (the depth sensor 848×480 beside the colour
//!   camera, so every frame is registered), against the shard of the
//!   registered recording: ms per frame, 1 thread, best of 3.
//!
//! Prints a Markdown table and a JSON line.

use anyhow::Context;
use clap::Parser;
use donkit_preprocess::dataset::{run as shard, RunOptions};
use donkit_preprocess::geometric::{Depth, DepthValues};
use donkit_preprocess::recording::Recording;
use donkit_preprocess::register::{register, Registration};
use donkit_preprocess::settings::ShardSettings;
use donkit_sim::cell::{CellSettings, DepthSensor, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_sim::render::render;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "ROS 1 bag reading and depth registration, against the MCAP reader and the shard time")]
struct Cli {
    /// Frames of the simulated orbit.
    #[arg(long, default_value_t = 40)]
    frames: u32,
    /// Timed runs of each measurement (the best is reported).
    #[arg(long, default_value_t = 5)]
    runs: u32,
    /// Python with rosbags (default: $DONKIT_PYTHON, then .venv/bin/python).
    #[arg(long)]
    python: Option<String>,
}

/// Seconds and payload bytes of a full pass over `path`.
fn pass(path: &Path) -> anyhow::Result<(f64, u64)> {
    let t = Instant::now();
    let mut f = Recording::open(path)?;
    let mut bytes = 0u64;
    f.for_each_message(|_, m| {
        bytes += m.data.len() as u64;
        Ok(())
    })?;
    Ok((t.elapsed().as_secs_f64(), bytes))
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let dir = tempfile::tempdir()?;
    let mut cell = CellSettings::default();
    cell.wrist.rate_hz = f64::from(cli.frames) / donkit_sim::cell::PATH_SECONDS;
    let sim = SimScene::new(&cell, &SceneSpec::sequence("bench", PathKind::Orbit, cli.frames, 3));
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec)?;
    let mcap = rec.join("bench.mcap");
    write_scene(&sim, &mcap, McapOptions::default())?;
    let python = cli
        .python
        .or_else(|| std::env::var("DONKIT_PYTHON").ok())
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python").to_owned());
    let bags = dir.path().join("bags");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/make_ros_bags.py");
    let st = std::process::Command::new(&python)
        .arg(script)
        .arg("--ros1")
        .arg(&bags)
        .arg(&mcap)
        .stdout(std::process::Stdio::null())
        .status()
        .with_context(|| format!("running {python} {script}"))?;
    anyhow::ensure!(st.success(), "{script} failed");
    let bag = bags.join("bench.bag");

    // Readers, alternating, best of the runs.
    let (mut best_mcap, mut best_bag, mut bytes) = (f64::INFINITY, f64::INFINITY, (0, 0));
    for _ in 0..cli.runs {
        let (t, b) = pass(&mcap)?;
        best_mcap = best_mcap.min(t);
        let (tb, bb) = pass(&bag)?;
        best_bag = best_bag.min(tb);
        bytes = (b, bb);
    }
    let mbps = |b: u64, t: f64| b as f64 / t / 1e6;

    // Registration of a D435-like depth stream into the colour camera.
    let sensor = DepthSensor::d435_like(cell.wrist.intrinsics.width, "wrist_camera");
    let (depth_k, color_from_depth) = (sensor.intrinsics.clone(), sensor.color_from_depth);
    let rig = Registration { depth: depth_k.clone(), color: cell.wrist.intrinsics.clone(), color_from_depth };
    let frames: Vec<Depth> = (0..cli.frames.min(8))
        .map(|i| {
            let t = sim.truth(i);
            let d = render(&sim.scene, &depth_k, &(t.world_from_camera * color_from_depth));
            Depth::millimetres(d.width, d.height, d.depth_mm())
        })
        .collect();
    // The same frames with 5 % of their depth pixels missing, each alone
    // (real stereo depth has holes; scattered ones cost the most per pixel).
    let mut state = 0x2026_1224_u64;
    let holed: Vec<Depth> = frames
        .iter()
        .map(|d| {
            let mut d = d.clone();
            let DepthValues::Millimetres(mm) = &mut d.values else { unreachable!("rendered in millimetres") };
            for z in mm.iter_mut() {
                state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                if (state >> 33) % 100 < 5 {
                    *z = 0;
                }
            }
            d
        })
        .collect();
    let (mut best_reg, mut best_holed) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..cli.runs {
        for (set, best) in [(&frames, &mut best_reg), (&holed, &mut best_holed)] {
            let t = Instant::now();
            for d in set {
                std::hint::black_box(register(d, &rig));
            }
            *best = best.min(t.elapsed().as_secs_f64() / set.len() as f64);
        }
    }

    // The reference: `preprocess shard` on the same recording, one thread;
    // and on the same orbit with its depth unaligned, which the shard
    // registers frame by frame. The two alternate.
    let mut unaligned_cell = cell.clone();
    unaligned_cell.wrist.depth_sensor = Some(sensor);
    let unaligned = dir.path().join("unaligned");
    std::fs::create_dir_all(&unaligned)?;
    let sim_unaligned = SimScene::new(&unaligned_cell, &SceneSpec::sequence("bench", PathKind::Orbit, cli.frames, 3));
    write_scene(&sim_unaligned, &unaligned.join("bench.mcap"), McapOptions::default())?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let shard_s = |input: &Path, out: &Path| -> anyhow::Result<f64> {
        let t = Instant::now();
        pool.install(|| {
            shard(&RunOptions {
                inputs: vec![input.to_owned()],
                output: out.to_owned(),
                settings: ShardSettings::default(),
                progress: false,
            })
        })?;
        Ok(t.elapsed().as_secs_f64() / f64::from(cli.frames))
    };
    let (mut best_shard, mut best_unaligned) = (f64::INFINITY, f64::INFINITY);
    for r in 0..cli.runs.min(3) {
        best_shard = best_shard.min(shard_s(&rec, &dir.path().join(format!("ds-{r}")))?);
        best_unaligned = best_unaligned.min(shard_s(&unaligned, &dir.path().join(format!("ds-unaligned-{r}")))?);
    }

    println!("| measurement | value | reference (same run) | ratio |");
    println!("|---|---|---|---|");
    println!(
        "| ROS 1 bag reader (lz4), payload MB/s | {:.0} | MCAP reader {:.0} | {:.2}× |",
        mbps(bytes.1, best_bag),
        mbps(bytes.0, best_mcap),
        mbps(bytes.1, best_bag) / mbps(bytes.0, best_mcap)
    );
    println!(
        "| registration 848×480 → 640×480, ms per frame | {:.1} | shard, 1 thread, {:.1} ms per frame | {:.2} |",
        best_reg * 1e3,
        best_shard * 1e3,
        best_reg / best_shard
    );
    println!(
        "| registration, 5 % of the depth missing, ms per frame | {:.1} | the same frames whole, {:.1} ms | {:.2}× |",
        best_holed * 1e3,
        best_reg * 1e3,
        best_holed / best_reg
    );
    println!(
        "| shard, the orbit with unaligned depth (registered per frame), ms per frame | {:.1} | shard, the same orbit registered, {:.1} ms per frame | {:.2}× |",
        best_unaligned * 1e3,
        best_shard * 1e3,
        best_unaligned / best_shard
    );
    println!(
        "{{\"bag_mb_s\":{:.1},\"mcap_mb_s\":{:.1},\"register_ms\":{:.2},\"register_holed_ms\":{:.2},\"shard_ms_per_frame\":{:.2},\"shard_unaligned_ms_per_frame\":{:.2},\"frames\":{},\"runs\":{}}}",
        mbps(bytes.1, best_bag),
        mbps(bytes.0, best_mcap),
        best_reg * 1e3,
        best_holed * 1e3,
        best_shard * 1e3,
        best_unaligned * 1e3,
        cli.frames,
        cli.runs
    );
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench-bag1: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
