//! `bench-pairs`: synthetic pairs per second at 640×480 (2048
//! correspondences per pair), with and without rendered views, on 1 and 2
//! threads; prints a Markdown table. The reference pipeline
//! (`tests/python/bench_reference.py`, numpy) is run by `.ci/bench` in the
//! same session for the ratio.

use donkit_preprocess::aug::{sample_pair, AugSettings};
use donkit_preprocess::rng::PairRng;
use rayon::prelude::*;
use std::process::ExitCode;
use std::time::Instant;

fn frame() -> Vec<u8> {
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
    v
}

fn rate(threads: usize, pairs: usize, render: bool, img: &[u8]) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
    let s = AugSettings::default();
    let t = Instant::now();
    let done: usize = pool.install(|| {
        (0..pairs)
            .into_par_iter()
            .map(|i| {
                let mut rng = PairRng::new(1, "bench", &[0u8; 32], i as u32);
                let p = sample_pair(&mut rng, &s, 640, 480, 2048, 3);
                if render {
                    // As the pipeline renders a jittered view: jitter the original,
                    // build its pyramid, one warp.
                    let a = donkit_preprocess::render::render_view_reference(640, 480, img, &p.view1.jitter, &p.geom1);
                    let b = donkit_preprocess::render::render_view_reference(640, 480, img, &p.view2.jitter, &p.geom2);
                    std::hint::black_box((a, b));
                }
                p.corr.rows.len()
            })
            .sum()
    });
    std::hint::black_box(done);
    pairs as f64 / t.elapsed().as_secs_f64()
}

fn main() -> ExitCode {
    let img = frame();
    let mut rows = Vec::new();
    for (render, n) in [(false, 30_000usize), (true, 300)] {
        let r1 = rate(1, n, render, &img);
        let r2 = rate(2, n, render, &img);
        rows.push((render, r1, r2));
    }
    println!("| work (640x480, 2048 correspondences) | pairs/s, 1 thread | pairs/s, 2 threads | scaling |");
    println!("|---|---|---|---|");
    for (render, r1, r2) in rows {
        println!(
            "| {} | {r1:.0} | {r2:.0} | {:.2}x |",
            if render {
                "correspondences + both views rendered (jitter, warp, antialias)"
            } else {
                "correspondences only"
            },
            r2 / r1
        );
    }
    ExitCode::SUCCESS
}
