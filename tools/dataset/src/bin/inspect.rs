//! `inspect DATASET`: what training gets, made visible — an MCAP for
//! Foxglove (originals, views and tables with their correspondences as
//! image annotations) and a PNG contact sheet, from the dataset's own files.

use anyhow::Context;
use clap::Parser;
use donkit_dataset_tools::inspect::{inspect, InspectOptions};
use donkit_dataset_tools::remote::{local_dataset, Need};
use donkit_fetch::CacheOptions;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(version, about = "Show a dataset's pairs and tables in Foxglove (MCAP) and as a PNG contact sheet")]
struct Cli {
    /// The dataset directory (the one holding manifest.json), or its URL
    /// (`s3://bucket/prefix`, …: fetched into the cache, `$DONKIT_CACHE`).
    dataset: PathBuf,
    /// Scene id (default: the first scene of the manifest).
    #[arg(long)]
    scene: Option<String>,
    /// Frame indices, comma-separated, ranges allowed (`0,3,5-7`; default 0).
    #[arg(long, value_parser = parse_list)]
    frames: Option<List>,
    /// Pair indices per frame, same syntax (default 0).
    #[arg(long, value_parser = parse_list)]
    pairs: Option<List>,
    /// Correspondences drawn per pair.
    #[arg(long, default_value_t = 200)]
    points: usize,
    /// Of those, how many are linked by lines.
    #[arg(long, default_value_t = 40)]
    lines: usize,
    /// Rows shown of each geometric and match table of the scene (0: none).
    #[arg(long, default_value_t = 2)]
    table_rows: usize,
    /// Write the MCAP here.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Write the PNG contact sheet here.
    #[arg(long)]
    sheet: Option<PathBuf>,
    /// Picture height in the contact sheet, px.
    #[arg(long, default_value_t = 200)]
    tile_height: u32,
}

/// A list of indices (`0,3,5-7`).
#[derive(Debug, Clone)]
struct List(Vec<usize>);

fn parse_list(s: &str) -> Result<List, String> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |x: &str| x.trim().parse::<usize>().map_err(|e| format!("`{x}` in `{s}`: {e}"));
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if b < a {
                    return Err(format!("range `{part}` runs backwards"));
                }
                out.extend(a..=b);
            }
            None => out.push(num(part)?),
        }
    }
    Ok(List(out))
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    anyhow::ensure!(cli.mcap.is_some() || cli.sheet.is_some(), "nothing to do: give --mcap FILE and/or --sheet FILE");
    let (dataset, note) = local_dataset(&cli.dataset, Need::Listed, &CacheOptions::default())?;
    if let Some(note) = note {
        eprintln!("{note}");
    }
    let opts = InspectOptions {
        dataset,
        scene: cli.scene,
        frames: cli.frames.map(|l| l.0).unwrap_or_default(),
        pairs: cli.pairs.map(|l| l.0).unwrap_or_default(),
        points: cli.points,
        lines: cli.lines,
        table_rows: cli.table_rows,
        mcap: cli.mcap.clone(),
        sheet: cli.sheet.clone(),
        tile_height: cli.tile_height,
        ..InspectOptions::default()
    };
    let s = inspect(&opts).with_context(|| format!("inspecting {}", cli.dataset.display()))?;
    for st in &s.steps {
        println!(
            "{:<9} {:<32} #{:<3} {:>4} points {:>3} lines{}",
            st.kind,
            st.keys.join(" -> "),
            st.index,
            st.points,
            st.lines,
            if st.kind == "pair" && !st.stored_views { " (views rendered from aug.json)" } else { "" }
        );
    }
    if let Some(p) = &cli.mcap {
        println!("{}: {} messages (open in Foxglove: File > Open local file)", p.display(), s.mcap_messages);
    }
    if let (Some(p), Some((w, h))) = (&cli.sheet, s.sheet_size) {
        println!("{}: {w}x{h}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("inspect: error: {}", donkit_storage::error_chain(e.as_ref()));
            ExitCode::from(1)
        }
    }
}
