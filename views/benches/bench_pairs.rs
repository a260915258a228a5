//! `bench_pairs` (`cargo bench -p donkit-views --bench bench_pairs -- ARGS`):
//! synthetic pairs per second at 640×480 (2048
//! correspondences per pair), with and without rendered views, on 1 and 2
//! threads; prints Markdown tables (rates and scaling, then the cost of each
//! stage on one thread). "With views" is the pipeline's work per pair: both
//! views rendered by [`ViewRenderer`] (prepared once per frame and shared by
//! the frame's `--pairs-per-frame` pairs, as `build_sample` does) and
//! PNG-encoded with [`encode_view_png`]. The reference pipeline
//! (`tests/python/bench_reference.py`, numpy) does the same work and is run
//! in the same session for the ratio.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_lossless,
    reason = "the benchmark's rates and statistics over run counts and sizes"
)]

use anyhow::Context;
use clap::Parser;
use donkit_views::aug::{sample_pair, AugSettings, Pair};
use donkit_views::render::{
    encode_view_png, encode_view_png_with, render_view_reference, Kernel, ViewPng, ViewRenderer,
};
use donkit_views::rng::PairRng;
use rayon::prelude::*;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Synthetic pairs per second, with and without rendered views")]
struct Args {
    /// Pairs per measurement without views.
    #[arg(long, default_value_t = 30_000)]
    pairs: usize,
    /// Pairs per measurement with views.
    #[arg(long, default_value_t = 1_000)]
    render_pairs: usize,
    /// Pairs per frame (they share one prepared renderer).
    #[arg(long, default_value_t = 10)]
    pairs_per_frame: usize,
    /// An rgb image to render instead of the built-in textured 640×480 frame.
    #[arg(long)]
    image: Option<std::path::PathBuf>,
    /// Runs per measured rate (the best is reported).
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Also measure the literal reference renderer (slow) on this many pairs.
    #[arg(long, default_value_t = 0)]
    reference_pairs: usize,
}

const CORR: usize = 2048;

fn frame() -> (u32, u32, Vec<u8>) {
    // A textured 640×480 frame (smooth gradients plus fine detail).
    let (w, h) = (640usize, 480usize);
    let mut v = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            v[i] = ((x as f64 * 0.07).sin() * 90.0 + 128.0) as u8;
            v[i + 1] = ((y as f64 * 0.05).cos() * 90.0 + 128.0) as u8;
            v[i + 2] = (((x ^ y) & 63) * 4) as u8;
        }
    }
    (w as u32, h as u32, v)
}

fn pair(i: usize, w: u32, h: u32) -> Pair {
    let mut rng = PairRng::new(1, "bench", &[0u8; 32], i as u32);
    sample_pair(&mut rng, &AugSettings::default(), w, h, CORR, 3)
}

#[derive(Clone, Copy, PartialEq)]
enum Work {
    Correspondences,
    Views,
    ViewsStored,
    Reference,
}

/// Pairs per second of `work` on `threads` threads: the best of `runs`
/// runs (wall time; the machine's other load only ever slows a run down).
fn rate(threads: usize, pairs: usize, per_frame: usize, work: Work, img: &(u32, u32, Vec<u8>), runs: usize) -> f64 {
    (0..runs.max(1)).map(|_| rate_once(threads, pairs, per_frame, work, img)).fold(0.0, f64::max)
}

fn rate_once(threads: usize, pairs: usize, per_frame: usize, work: Work, img: &(u32, u32, Vec<u8>)) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    let (w, h, px) = img;
    let frames = pairs.div_ceil(per_frame);
    let t = Instant::now();
    let bytes: usize = pool.install(|| {
        (0..frames)
            .into_par_iter()
            .map_init(
                || None::<ViewRenderer>,
                |spare, f| {
                    // One renderer per thread, reset for each frame, as `build_sample` does.
                    let renderer = matches!(work, Work::Views | Work::ViewsStored)
                        .then(|| ViewRenderer::reuse(spare.take(), *w, *h, px));
                    let mut view = Vec::new();
                    let mut bytes = 0;
                    for i in f * per_frame..((f + 1) * per_frame).min(pairs) {
                        let p = pair(i, *w, *h);
                        bytes += p.corr.rows.len();
                        for (v, g) in [(&p.view1, &p.geom1), (&p.view2, &p.geom2)] {
                            match work {
                                Work::Correspondences => continue,
                                Work::Views | Work::ViewsStored => {
                                    renderer.as_ref().expect("renderer").render_into(&v.jitter, g, &mut view);
                                }
                                Work::Reference => view = render_view_reference(*w, *h, px, &v.jitter, g),
                            }
                            let how = if work == Work::ViewsStored { ViewPng::Stored } else { ViewPng::Fast };
                            bytes += encode_view_png_with(g.output[0], g.output[1], &view, how).len();
                        }
                    }
                    *spare = renderer;
                    bytes
                },
            )
            .sum()
    });
    std::hint::black_box(bytes);
    pairs as f64 / t.elapsed().as_secs_f64()
}

/// CPU time of this thread (s), from the scheduler's accounting where the
/// system has it (timings on a busy machine then count only our own work),
/// else wall time.
fn cpu_s(origin: Instant) -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse::<f64>().ok())
        .map_or_else(|| origin.elapsed().as_secs_f64(), |ns| ns * 1e-9)
}

fn stages(img: &(u32, u32, Vec<u8>), n: usize, per_frame: usize) -> Vec<(String, String)> {
    let (w, h, px) = img;
    let origin = Instant::now();
    let time = |f: &mut dyn FnMut()| {
        let t = cpu_s(origin);
        f();
        cpu_s(origin) - t
    };
    let mut pairs = Vec::with_capacity(n);
    let t_pairs = time(&mut || pairs.extend((0..n).map(|i| pair(i, *w, *h))));
    let reps = 10;
    let t_new = time(&mut || {
        for _ in 0..reps {
            std::hint::black_box(ViewRenderer::new(*w, *h, px));
        }
    }) / reps as f64;
    let mut r = ViewRenderer::new(*w, *h, px);
    let t_prep = time(&mut || {
        for _ in 0..reps {
            r.reset(*w, *h, px);
        }
    }) / reps as f64;
    let views: Vec<_> = pairs.iter().flat_map(|p| [(&p.view1, &p.geom1), (&p.view2, &p.geom2)]).collect();
    // Into one reused buffer, as the pipeline renders (then copied out for the PNG rows).
    let mut buf = Vec::new();
    let t_render = time(&mut || {
        for (v, g) in &views {
            r.render_into(&v.jitter, g, &mut buf);
            std::hint::black_box(&buf);
        }
    });
    let out: Vec<Vec<u8>> = views.iter().map(|(v, g)| r.render(&v.jitter, g)).collect();
    let t_base = time(&mut || {
        for (v, g) in &views {
            r.render_into_with(&v.jitter, g, Kernel::Baseline, &mut buf);
            std::hint::black_box(&buf);
        }
    });
    let mut png_bytes = 0;
    let t_png = time(&mut || {
        for (img, (_, g)) in out.iter().zip(&views) {
            png_bytes += encode_view_png(g.output[0], g.output[1], img).len();
        }
    });
    // The same bytes by the `png` crate (the encoder before `donkit_views::png`), for the ratio.
    let mut crate_bytes = 0;
    let t_crate = time(&mut || {
        for (img, (_, g)) in out.iter().zip(&views) {
            let mut png = Vec::new();
            donkit_views::png::encode_with_png_crate(g.output[0], g.output[1], img, &mut png);
            crate_bytes += png.len();
        }
    });
    assert_eq!(crate_bytes, png_bytes, "the png crate's bytes");
    let mut raw_bytes = 0;
    let t_stored = time(&mut || {
        for (img, (_, g)) in out.iter().zip(&views) {
            raw_bytes += encode_view_png_with(g.output[0], g.output[1], img, ViewPng::Stored).len();
        }
    });
    let valid: usize = out.iter().map(|v| v.chunks_exact(3).filter(|p| p != &[0, 0, 0]).count()).sum();
    let nv = views.len() as f64;
    let ms = |t: f64, k: f64| format!("{:.3}", t * 1e3 / k);
    let per_pair = t_pairs / n as f64 + 2.0 * (t_render + t_png) / nv + t_prep / per_frame as f64;
    vec![
        ("sample a pair + 2048 correspondences, ms/pair".into(), ms(t_pairs, n as f64)),
        ("prepare a frame's renderer (pyramid atlas; `reset`, buffers reused), ms/frame".into(), ms(t_prep, 1.0)),
        ("prepare a frame's renderer (`new`, fresh buffers), ms/frame".into(), ms(t_new, 1.0)),
        (format!("render one view ({:?} kernel), ms/view", Kernel::best()), ms(t_render, nv)),
        ("render one view (baseline kernel), ms/view".into(), ms(t_base, nv)),
        ("valid pixels per view".into(), format!("{:.0}", valid as f64 / nv)),
        (
            format!("PNG-encode one view (Fast, Sub filter; {:.0} KB), ms/view", png_bytes as f64 / nv / 1e3),
            ms(t_png, nv),
        ),
        ("PNG-encode one view, the same bytes by the `png` crate, ms/view".into(), ms(t_crate, nv)),
        (
            format!("PNG-encode one view, stored (no compression; {:.0} KB), ms/view", raw_bytes as f64 / nv / 1e3),
            ms(t_stored, nv),
        ),
        (format!("sum per pair ({per_frame} pairs per frame), ms/pair"), format!("{:.3}", per_pair * 1e3)),
        ("that is, pairs/s on one core".into(), format!("{:.0}", 1.0 / per_pair)),
    ]
}

fn run() -> anyhow::Result<ExitCode> {
    let a = Args::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let img = match &a.image {
        Some(p) => {
            let i = image::open(p).with_context(|| format!("reading {}", p.display()))?.to_rgb8();
            (i.width(), i.height(), i.into_raw())
        }
        None => frame(),
    };
    let per_frame = a.pairs_per_frame.max(1);
    let mut rows =
        vec![(Work::Correspondences, a.pairs), (Work::Views, a.render_pairs), (Work::ViewsStored, a.render_pairs)];
    if a.reference_pairs > 0 {
        rows.push((Work::Reference, a.reference_pairs));
    }
    let rates: Vec<_> = rows
        .iter()
        .map(|&(work, n)| (work, rate(1, n, per_frame, work, &img, a.runs), rate(2, n, per_frame, work, &img, a.runs)))
        .collect();
    println!(
        "| work ({}x{}, {CORR} correspondences, {per_frame} pairs per frame) | pairs/s, 1 thread | pairs/s, 2 threads | scaling |",
        img.0, img.1
    );
    println!("|---|---|---|---|");
    for (work, r1, r2) in rates {
        let name = match work {
            Work::Correspondences => "correspondences only",
            Work::Views => {
                "+ both views rendered (jitter, one warp, antialias) and PNG-encoded (`--view-png fast`, default)"
            }
            Work::ViewsStored => "+ both views rendered, PNG stored uncompressed (`--view-png stored`)",
            Work::Reference => "+ both views by the literal reference renderer, PNG-encoded",
        };
        println!("| {name} | {r1:.0} | {r2:.0} | {:.2}x |", r2 / r1);
    }
    println!();
    println!("| stage (1 thread, CPU time) | value |");
    println!("|---|---|");
    for (k, v) in stages(&img, (a.render_pairs / 4).clamp(20, 200), per_frame) {
        println!("| {k} | {v} |");
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("bench-pairs: {e:#}");
            ExitCode::FAILURE
        }
    }
}
