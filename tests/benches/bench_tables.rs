//! `bench_tables` (`cargo bench -p donkit-tests --bench bench_tables -- ARGS`):
//! the geometric tables at 640×480 on simulated wrist
//! frames (depth as the camera delivers it, in millimetres): match tables
//! (1000 pairs × 200 object keypoints) and geometric pairs (1000 × 2048)
//! per second on 1 and 2 threads, and the raw projection with every check
//! (plane-fit discontinuity, frustum, 4-tap occlusion) in points per second
//! against a vectorised numpy implementation of the same projection
//! (`tests/python/bench_tables_reference.py`) run in the same session on
//! the same frames, which also cross-checks the visible counts. Prints a
//! Markdown table and a JSON line.

use anyhow::Context;
use clap::Parser;
use donkit_format::npy::Array;
use donkit_preprocess::geometric::{b_from_a, project, Depth, Projection, View};
use donkit_preprocess::tables::{
    fixed_base_table, geometric_pairs, match_table, scene_support, GeoFrame, TableSettings,
};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use rayon::prelude::*;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Geometric tables per second at 640x480, against a numpy reference")]
struct Cli {
    /// Frames of the simulated orbit.
    #[arg(long, default_value_t = 24)]
    frames: u32,
    /// Pairs of the match table and of the geometric pairs.
    #[arg(long, default_value_t = 1000)]
    pairs: usize,
    /// Frame pairs for the raw projection comparison.
    #[arg(long, default_value_t = 6)]
    projection_pairs: usize,
    /// Python with numpy for the reference (default: $DONKIT_PYTHON, then .venv/bin/python).
    #[arg(long)]
    python: Option<String>,
}

fn frames(n: u32) -> (Vec<GeoFrame>, Vec<Arc<Depth>>) {
    let mut s = CellSettings::default();
    s.wrist.rate_hz = f64::from(n) / donkit_sim::cell::PATH_SECONDS;
    let sim = SimScene::new(&s, &SceneSpec::sequence("bench", PathKind::Orbit, n, 3));
    let truths: Vec<_> = (0..n).into_par_iter().map(|i| sim.truth(i)).collect();
    let geo = truths
        .iter()
        .enumerate()
        .map(|(i, t)| GeoFrame { frame_index: i, k: t.intrinsics.clone(), world_from_camera: t.world_from_camera })
        .collect();
    let depths = truths
        .iter()
        .map(|t| Arc::new(Depth::millimetres(t.frame.width, t.frame.height, t.frame.depth_mm())))
        .collect();
    (geo, depths)
}

fn timed<T>(threads: usize, f: impl FnOnce() -> T + Send) -> (T, f64)
where
    T: Send,
{
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
    let t = Instant::now();
    let r = pool.install(f);
    (r, t.elapsed().as_secs_f64())
}

/// Project every pixel of A into B for the first `n` pairs (i, i + 3).
fn all_pixels(
    geo: &[GeoFrame],
    depths: &[Arc<Depth>],
    n: usize,
    tol: &donkit_preprocess::geometric::Tolerance,
) -> (u64, u64) {
    (0..n)
        .into_par_iter()
        .map(|p| {
            let (a, b) = (p, p + 3);
            let va = View { k: &geo[a].k, world_from_camera: geo[a].world_from_camera, depth: &depths[a] };
            let vb = View { k: &geo[b].k, world_from_camera: geo[b].world_from_camera, depth: &depths[b] };
            let rel = b_from_a(&va, &vb);
            let mut vis = 0u64;
            for v in 0..depths[a].height {
                for u in 0..depths[a].width {
                    vis += u64::from(matches!(project(&va, &vb, &rel, u, v, tol), Projection::Visible { .. }));
                }
            }
            (u64::from(depths[a].width * depths[a].height), vis)
        })
        .reduce(|| (0, 0), |x, y| (x.0 + y.0, x.1 + y.1))
}

/// A scratch directory removed when dropped.
struct ScratchDir(std::path::PathBuf);

impl ScratchDir {
    fn path(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let t0 = Instant::now();
    let (geo, depths) = frames(cli.frames);
    eprintln!("rendered {} frames in {:.1} s", geo.len(), t0.elapsed().as_secs_f64());
    let s = TableSettings { match_pairs: cli.pairs, geometric_pairs: cli.pairs, ..TableSettings::default() };
    let mut load = |pos: &[usize]| -> Result<Vec<Arc<Depth>>, std::convert::Infallible> {
        Ok(pos.iter().map(|&i| depths[i].clone()).collect())
    };
    let support = scene_support(1, "bench", &geo, &mut load, &s.support)?.context("no support plane")?;
    let mut rows = Vec::new();
    let mut json = serde_json::Map::new();
    for threads in [1usize, 2] {
        let mut load = |pos: &[usize]| -> Result<Vec<Arc<Depth>>, std::convert::Infallible> {
            Ok(pos.iter().map(|&i| depths[i].clone()).collect())
        };
        let (m, tm) = timed(threads, || match_table(1, "bench", &geo, &support, &mut load, &s));
        let m = m?;
        let (g, tg) = timed(threads, || geometric_pairs(1, "bench", &geo, &mut load, &s));
        let g = g?;
        let (f, tf) = timed(threads, || fixed_base_table(1, "bench", &geo, &support, &mut load, &s));
        let f = f?;
        let ((pts, vis), tp) = timed(threads, || all_pixels(&geo, &depths, cli.projection_pairs, &s.tolerance));
        rows.push(format!(
            "| {threads} | {:.1} ({} pairs in {tm:.2} s) | {:.0} ({} pairs in {tg:.2} s) | {:.0} B frames/s | {:.2} M |",
            m.counts.pairs as f64 / tm,
            m.counts.pairs,
            g.counts.pairs as f64 / tg,
            g.counts.pairs,
            f.counts.pairs as f64 / tf,
            pts as f64 / tp / 1e6,
        ));
        json.insert(
            format!("threads_{threads}"),
            serde_json::json!({
                "match_tables_per_s": 1.0 / tm * m.counts.pairs as f64 / cli.pairs as f64,
                "match_pairs_per_s": m.counts.pairs as f64 / tm,
                "geometric_pairs_per_s": g.counts.pairs as f64 / tg,
                "fixed_base_b_frames_per_s": f.counts.pairs as f64 / tf,
                "projected_points_per_s": pts as f64 / tp,
                "visible": vis,
            }),
        );
    }
    // The numpy reference on the same frames.
    let dir = ScratchDir(std::env::temp_dir().join(format!("donkit-bench-tables-{}", std::process::id())));
    std::fs::create_dir_all(dir.path())?;
    for i in 0..cli.projection_pairs + 3 {
        let d = &depths[i];
        std::fs::write(
            dir.path().join(format!("depth{i}.npy")),
            Array::f32(&[d.height as usize, d.width as usize], &d.to_metres()).to_npy(),
        )?;
        let pose = geo[i].world_from_camera.to_matrix();
        std::fs::write(
            dir.path().join(format!("pose{i}.npy")),
            Array::f64(&[4, 4], &pose.iter().flatten().copied().collect::<Vec<_>>()).to_npy(),
        )?;
    }
    std::fs::write(dir.path().join("k.npy"), Array::f64(&[3, 3], &geo[0].k.k()).to_npy())?;
    let python = cli
        .python
        .or_else(|| std::env::var("DONKIT_PYTHON").ok())
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python").to_owned());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/python/bench_tables_reference.py");
    let out = std::process::Command::new(&python)
        .args([script, &dir.path().display().to_string(), &cli.projection_pairs.to_string()])
        .arg(format!("{}", s.tolerance.t0_m))
        .arg(format!("{}", s.tolerance.k_per_m))
        .output()
        .with_context(|| format!("running {python} {script}"))?;
    anyhow::ensure!(out.status.success(), "reference failed: {}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).context("reference output")?;
    let np_pts = r["points_per_s"].as_f64().context("points_per_s")?;
    let np_vis = r["visible"].as_u64().context("visible")?;
    let ours = json["threads_1"]["projected_points_per_s"].as_f64().expect("set");
    let our_vis = json["threads_1"]["visible"].as_u64().expect("set");
    println!("| threads | match pairs/s (1000 × 200 table) | geometric pairs/s (× 2048) | fixed base | projection, points/s |");
    println!("|---|---|---|---|---|");
    for r in &rows {
        println!("{r}");
    }
    println!(
        "\nnumpy reference, same projection and checks, 1 thread: {:.2} M points/s; ours {:.2} M points/s: {:.1}x; visible {our_vis} (ours) vs {np_vis} (numpy)",
        np_pts / 1e6,
        ours / 1e6,
        ours / np_pts
    );
    json.insert("numpy_points_per_s".into(), serde_json::json!(np_pts));
    json.insert("numpy_visible".into(), serde_json::json!(np_vis));
    json.insert("ratio_vs_numpy".into(), serde_json::json!(ours / np_pts));
    println!("{}", serde_json::Value::Object(json));
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench-tables: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
