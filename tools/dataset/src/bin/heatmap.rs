//! `heatmap`: grasp preference heatmaps from descriptor images and a
//! keypoint database of clicked pixels.

use anyhow::Context;
use clap::Parser;
use donkit_dataset_tools::heatmap;
use donkit_eval::{data, desc};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    version,
    about = "Grasp preference heatmaps from descriptor images and clicked keypoints",
    long_about = "Grasp preference heatmaps: the descriptors d_j at the clicked pixels of the keypoint \
database, and for each descriptor image I_d the map h(u, v) = (1/J) sum_j exp(-dist(I_d(u, v), d_j) / eta), \
dist = 1 - cosine similarity, so h lies in [0, 1]. Writes OUT/<name>.heat.npy (float32 H x W) and \
OUT/<name>.heat.png (colour map, blended over the RGB frame when --dataset is given and the image is a \
sample key).\n\n\
The database is a JSON list of {\"image\": KEY or PATH.npy, \"u\": column, \"v\": row}; a KEY is looked up \
as DESC/<key>.npy, a relative PATH.npy against the database's directory."
)]
struct Cli {
    /// The keypoint database (JSON list of {image, u, v}).
    #[arg(long)]
    db: PathBuf,
    /// Directory of descriptor images `<key>.npy` (H×W×D, float16/float32),
    /// or its bucket URL.
    #[arg(long, value_name = "DIR")]
    desc: PathBuf,
    /// Images to map: sample keys or `.npy` paths (default: every image of the database).
    #[arg(long)]
    image: Vec<String>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Temperature η of exp(−dist/η).
    #[arg(long, default_value_t = 0.1)]
    eta: f64,
    /// Dataset root (or its bucket URL): blend the PNG over the sample's RGB frame.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Opacity of the colour map over the RGB frame where h = 1 (a pixel's opacity is alpha·h).
    #[arg(long, default_value_t = 0.8)]
    alpha: f32,
    /// Stretch each image's [min h, max h] over the colour ramp (the `.npy` keeps the raw h).
    #[arg(long)]
    stretch: bool,
}

fn main() -> ExitCode {
    match run() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("heatmap: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}

/// The RGB frame of sample `key` (`<scene>-NNNNNN`) in `dataset`.
fn rgb_of(dataset: &Path, key: &str) -> anyhow::Result<image::RgbImage> {
    let (scene, index) = key.rsplit_once('-').with_context(|| format!("`{key}` is not a sample key <scene>-NNNNNN"))?;
    let i: i32 = index.parse().with_context(|| format!("`{key}` is not a sample key <scene>-NNNNNN"))?;
    let frames = data::FrameTable::read(dataset, scene)?;
    Ok(data::read_rgb(dataset, frames.row(i, dataset)?)?)
}

fn run() -> anyhow::Result<ExitCode> {
    let mut cli = Cli::parse();
    // The descriptor images and the dataset may be in a bucket.
    let cache = donkit_fetch::CacheOptions::default();
    let (desc, note) = donkit_dataset_tools::remote::local_dir(&cli.desc, &cache)?;
    cli.desc = desc;
    let mut notes = vec![note];
    if let Some(ds) = &cli.dataset {
        let (local, note) =
            donkit_dataset_tools::remote::local_dataset(ds, donkit_dataset_tools::remote::Need::Listed, &cache)?;
        cli.dataset = Some(local);
        notes.push(note);
    }
    for n in notes.into_iter().flatten() {
        eprintln!("{n}");
    }
    anyhow::ensure!(cli.eta > 0.0 && cli.eta.is_finite(), "--eta {}: must be positive", cli.eta);
    anyhow::ensure!((0.0..=1.0).contains(&cli.alpha), "--alpha {}: must lie in [0, 1]", cli.alpha);
    let look = heatmap::RenderSettings { alpha: cli.alpha, stretch: cli.stretch };
    let clicks = heatmap::read_clicks(&cli.db)?;
    let base = cli.db.parent().unwrap_or(Path::new(".")).to_owned();
    let path_of = |i: &str| heatmap::resolve(i, &cli.desc, &base);
    let keys = heatmap::keypoint_descriptors(&clicks, &path_of)?;
    let mut images = cli.image.clone();
    if images.is_empty() {
        images = clicks.iter().map(|c| c.image.clone()).collect();
        images.sort();
        images.dedup();
    }
    for image in &images {
        let path = path_of(image);
        let img = desc::read_desc(&path)?;
        anyhow::ensure!(
            img.dim == keys[0].len(),
            "{}: descriptor dimension {}, the keypoint database has {}",
            path.display(),
            img.dim,
            keys[0].len()
        );
        let h = heatmap::heatmap(&img, &keys, cli.eta);
        let is_key = Path::new(image).extension().is_none_or(|e| e != "npy");
        let rgb = match (&cli.dataset, is_key) {
            (Some(ds), true) => Some(rgb_of(ds, image)?),
            _ => None,
        };
        let name = if is_key {
            image.clone()
        } else {
            Path::new(image).file_stem().map_or_else(|| image.clone(), |s| s.to_string_lossy().into_owned())
        };
        let (npy, png) = heatmap::write_outputs(&cli.out, &name, &h, img.width, img.height, rgb.as_ref(), look)?;
        let (lo, hi) = h.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        println!("{}: h in [{lo:.4}, {hi:.4}] -> {}, {}", image, npy.display(), png.display());
    }
    Ok(ExitCode::SUCCESS)
}
