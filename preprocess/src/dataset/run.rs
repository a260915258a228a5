//! A run on one machine: its options, pass 1 and the plan (everything
//! checked before anything is written), the units, and the manifest.

use super::draft::{make_draft, Draft};
use super::manifest::finalize;
use super::reuse::{fresh_units, read_manifest, reused_scenes};
use super::schedule::execute;
use crate::error::PreprocessError;
use crate::plan::Plan;
use crate::scanned::{scan_all, ScannedScene};
use crate::settings::ShardSettings;
use donkit_format::manifest::Manifest;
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
pub(super) fn prepare(opts: &RunOptions) -> Result<(Vec<ScannedScene>, Plan, Draft), PreprocessError> {
    let s = &opts.settings;
    s.validate()?;
    let out = &opts.output;
    std::fs::create_dir_all(out).map_err(|source| PreprocessError::Output { path: out.clone(), source })?;
    let (mut scanned, warnings) = scan_all(&opts.inputs, s, opts.progress)?;
    let total_frames: u64 = scanned.iter().map(|x| x.scan.frames.len() as u64).sum();
    // The plan (folds, calibrations, sizes) is checked before anything is written.
    let mut plan = crate::plan::make_plan(&scanned, s)?;
    // The geometry check: offsets measured, applied or refused, before any
    // table is built (poses looked up again at measured offsets, so the
    // plan is made again).
    let gate = crate::doctor::gate::gate(&mut scanned, &plan, s, out)?;
    if gate.re_resolved {
        plan = crate::plan::make_plan(&scanned, s)?;
    }
    let p = s.pairs_per_frame(total_frames);
    let mut draft = make_draft(&scanned, &plan, s, p, warnings);
    for (entry, record) in draft.scenes.iter_mut().zip(gate.records) {
        entry.geometry_check = record;
    }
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
