//! `preprocess shard`: recordings → WebDataset shards with synthetic
//! correspondence pairs, frame tables, geometric pairs and match tables,
//! the wids index, folds and the manifest (written last, atomically).
//! Deterministic for any thread count, incremental per scene, bounded
//! in-flight work.
//!
//! One job per module: `sample` builds a sample, `shard` writes a shard
//! unit, `frames` the frame table unit, `spill` and `tables` the tables
//! unit, `schedule` runs the units, `manifest` writes the index, folds and
//! manifest, and `partition` splits and merges runs. Pass 1 (the scan of
//! every scene) is `crate::scanned`, the plan `crate::plan`.

mod frames;
mod manifest;
mod output;
mod partition;
mod sample;
mod schedule;
mod shard;
mod spill;
mod tables;

pub use crate::scanned::{scan_all, ScannedScene};
pub use donkit_format::layout::{sample_key, shard_name};
pub use donkit_format::manifest::{InputEntry, Manifest, OutputFile, SceneEntry, UnitRecord};
pub use manifest::write_atomic;
pub use partition::{merge, partition_file, run_partition, Partition, PartitionReport};

use crate::error::PreprocessError;
use crate::plan::Plan;
use crate::settings::ShardSettings;
use manifest::{finalize, fresh_units, read_manifest, reused_scenes};
use partition::{make_draft, Draft};
use schedule::execute;
use std::path::PathBuf;

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Recordings (files or directories).
    pub inputs: Vec<PathBuf>,
    /// Output directory.
    pub output: PathBuf,
    /// Settings.
    pub settings: ShardSettings,
    /// Show progress bars.
    pub progress: bool,
}

/// Pass 1 and the plan: everything is checked before anything is written.
fn prepare(opts: &RunOptions) -> Result<(Vec<ScannedScene>, Plan, Draft), PreprocessError> {
    let s = &opts.settings;
    s.validate()?;
    let out = &opts.output;
    std::fs::create_dir_all(out).map_err(|source| PreprocessError::Output { path: out.clone(), source })?;
    let (scanned, warnings) = scan_all(&opts.inputs, s, opts.progress)?;
    let total_frames: u64 = scanned.iter().map(|x| x.scan.frames.len() as u64).sum();
    // The plan (folds, calibrations, sizes) is checked before anything is written.
    let plan = crate::plan::make_plan(&scanned, s)?;
    let p = s.pairs_per_frame(total_frames);
    let draft = make_draft(&scanned, &plan, s, p, warnings);
    Ok((scanned, plan, draft))
}

/// Run `preprocess shard` on one machine.
pub fn run(opts: &RunOptions) -> Result<Manifest, PreprocessError> {
    let (scanned, plan, draft) = prepare(opts)?;
    let out = &opts.output;
    let previous = read_manifest(out);
    let (done, _) = execute(out, &scanned, &plan, &draft, &opts.settings, previous.as_ref(), &|_| true, opts.progress)?;
    let fresh = fresh_units(previous.as_ref(), &draft, &done);
    let reused = reused_scenes(&draft, &done, &fresh);
    finalize(out, &draft, done, &reused, previous.as_ref())
}
