//! `bench_png` (`cargo bench -p donkit-tests --bench bench_png -- [IMAGE ...]`):
//! the bytes against the time of lossless PNG encodings of raw colour
//! frames (what `preprocess shard` writes as `rgb.png` for frames that
//! arrive as raw `rgb8`). Every filter of the PNG standard with each of the
//! `image` crate's compression levels, on the given images (default: three
//! frames of the simulated wrist camera); each variant is decoded again and
//! compared with the input, and the pipeline's own encoder
//! ([`encode_view_png`], timed in the first row) must give the bytes of the
//! `png` crate's fast/sub row. Prints a Markdown
//! table: the best of `--runs` encodes per image, the mean over the images.

use anyhow::{bail, Context};
use clap::Parser;
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use donkit_views::render::encode_view_png;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::ImageEncoder;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Bytes against time of lossless PNG encodings of raw colour frames")]
struct Args {
    /// rgb images to encode (PNG or JPEG; default: three simulated wrist frames).
    images: Vec<std::path::PathBuf>,
    /// Encodes per image and variant (the best is reported).
    #[arg(long, default_value_t = 7)]
    runs: usize,
    /// Only the pipeline's encoder and the `png` crate's encoding of the same bytes.
    #[arg(long)]
    pipeline_only: bool,
}

const FILTERS: [(&str, FilterType); 6] = [
    ("none", FilterType::NoFilter),
    ("sub", FilterType::Sub),
    ("up", FilterType::Up),
    ("avg", FilterType::Avg),
    ("paeth", FilterType::Paeth),
    ("adaptive", FilterType::Adaptive),
];

const LEVELS: [(&str, CompressionType); 3] =
    [("fast", CompressionType::Fast), ("default", CompressionType::Default), ("stored", CompressionType::Uncompressed)];

struct Frame {
    width: u32,
    height: u32,
    rgb: Vec<u8>,
}

fn encode(f: &Frame, c: CompressionType, filter: FilterType) -> Vec<u8> {
    let mut out = Vec::with_capacity(f.rgb.len() / 2);
    PngEncoder::new_with_quality(&mut out, c, filter)
        .write_image(&f.rgb, f.width, f.height, image::ExtendedColorType::Rgb8)
        .expect("PNG encoding into memory");
    out
}

/// The best time (s) of `runs` calls of `encode` (at least one), and its output.
fn best_of(runs: usize, mut encode: impl FnMut() -> Vec<u8>) -> (f64, Vec<u8>) {
    let mut best = f64::INFINITY;
    let mut png = Vec::new();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        png = encode();
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best, png)
}

fn inputs(a: &Args) -> anyhow::Result<(String, Vec<Frame>)> {
    if a.images.is_empty() {
        let sim = SimScene::new(&CellSettings::default(), &SceneSpec::sequence("bench", PathKind::Orbit, 24, 3));
        let frames = [0, 8, 16]
            .into_iter()
            .map(|i| {
                let t = sim.truth(i);
                Frame { width: t.frame.width, height: t.frame.height, rgb: t.frame.rgb.clone() }
            })
            .collect();
        return Ok(("3 simulated wrist frames".into(), frames));
    }
    let frames = a
        .images
        .iter()
        .map(|p| {
            let i = image::open(p).with_context(|| format!("reading {}", p.display()))?.to_rgb8();
            Ok(Frame { width: i.width(), height: i.height(), rgb: i.into_raw() })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((format!("{} images ({})", frames.len(), a.images[0].display()), frames))
}

fn run() -> anyhow::Result<ExitCode> {
    let a = Args::parse_from(std::env::args().filter(|a| a != "--bench")); // `cargo bench` adds --bench
    let (what, frames) = inputs(&a)?;
    let raw: usize = frames.iter().map(|f| f.rgb.len()).sum();
    println!("{what}, {}×{} rgb8, best of {} encodes each\n", frames[0].width, frames[0].height, a.runs.max(1));
    println!("| compression | filter | ms per frame | bytes per frame | of raw |");
    println!("|---|---|---|---|---|");
    // The pipeline's encoder first: the `png` crate's fast/sub bytes (checked below), its own code.
    let (mut seconds, mut bytes) = (0.0, 0usize);
    for f in &frames {
        let (best, png) = best_of(a.runs, || encode_view_png(f.width, f.height, &f.rgb));
        if png != encode(f, CompressionType::Fast, FilterType::Sub) {
            bail!("encode_view_png no longer gives the png crate's fast/sub bytes");
        }
        seconds += best;
        bytes += png.len();
    }
    let n = frames.len() as f64;
    println!(
        "| fast, `donkit_views::png` (**the pipeline's**) | sub | {:.2} | {:.0} | {:.3} |",
        seconds / n * 1e3,
        bytes as f64 / n,
        bytes as f64 / raw as f64
    );
    for (level_name, level) in LEVELS {
        for (filter_name, filter) in FILTERS {
            if a.pipeline_only && (level_name, filter_name) != ("fast", "sub") {
                continue;
            }
            let (mut seconds, mut bytes) = (0.0, 0usize);
            for f in &frames {
                let (best, png) = best_of(a.runs, || encode(f, level, filter));
                let back = image::load_from_memory(&png).context("decoding the encoded frame")?.to_rgb8();
                if back.as_raw() != &f.rgb {
                    bail!("{level_name}/{filter_name}: the decoded frame differs from the input");
                }
                seconds += best;
                bytes += png.len();
            }
            let n = frames.len() as f64;
            let mark = if level_name == "fast" && filter_name == "sub" { " (the pipeline's bytes)" } else { "" };
            println!(
                "| {level_name} | {filter_name}{mark} | {:.2} | {:.0} | {:.3} |",
                seconds / n * 1e3,
                bytes as f64 / n,
                bytes as f64 / raw as f64
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("bench_png: {e:#}");
            ExitCode::FAILURE
        }
    }
}
