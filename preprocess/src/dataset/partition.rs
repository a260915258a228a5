//! Partitions of a run for batch schedulers (`--partition I/N`): the
//! draft every partition shares, what each leaves behind, and `merge`.

use super::draft::Draft;
use super::manifest::finalize;
use super::output::write_atomic;
use super::reuse::{fresh_units, read_manifest, reused_scenes};
use super::run::{prepare, RunOptions};
use super::schedule::execute;
use crate::error::PreprocessError;
use donkit_format::manifest::{Manifest, UnitRecord};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A `--partition` argument that is not `I/N` with `0 <= I < N`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{arg}`: {reason}")]
pub struct PartitionArgError {
    /// The argument.
    pub arg: String,
    /// What is wrong.
    pub reason: String,
}

/// A share of the work for a batch scheduler: partition `index` of `count`
/// (unit `i` of the plan belongs to partition `i mod count`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Partition {
    /// This partition, 0-based.
    pub index: u32,
    /// Number of partitions.
    pub count: u32,
}

impl std::str::FromStr for Partition {
    type Err = PartitionArgError;
    fn from_str(s: &str) -> Result<Self, PartitionArgError> {
        let bad = |reason: String| PartitionArgError { arg: s.to_owned(), reason };
        let (i, n) = s.split_once('/').ok_or_else(|| bad("expected I/N, e.g. 0/4".into()))?;
        let index: u32 = i.trim().parse().map_err(|e| bad(format!("partition index: {e}")))?;
        let count: u32 = n.trim().parse().map_err(|e| bad(format!("partition count: {e}")))?;
        if count == 0 || index >= count {
            return Err(bad("need 0 <= I < N".into()));
        }
        Ok(Self { index, count })
    }
}

/// The file a partition leaves for `merge`.
#[must_use]
pub fn partition_file(p: Partition) -> String {
    format!("partitions/part-{:04}-of-{:04}.json", p.index, p.count)
}

/// What a partition wrote (`partitions/part-IIII-of-NNNN.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PartitionDoc {
    format: String,
    partition: Partition,
    draft: Draft,
    /// The units this partition owns, per scene: (scene index, record).
    done: Vec<(usize, UnitRecord)>,
}

/// The result of `run`: the manifest, or for a partition what it did.
#[derive(Debug, Clone)]
pub struct PartitionReport {
    /// Units of the plan.
    pub units_total: usize,
    /// Units this partition owned.
    pub units_owned: usize,
    /// Of those, reused from the previous run.
    pub units_reused: usize,
    /// Frames written by this partition.
    pub frames: u64,
}

/// Run partition `part` of `preprocess shard`: the units it owns, into the
/// shared output directory, plus `partitions/part-IIII-of-NNNN.json` for
/// `merge`. No index, folds or manifest: `merge` writes those.
pub fn run_partition(opts: &RunOptions, part: Partition) -> Result<PartitionReport, PreprocessError> {
    let (scanned, plan, draft) = prepare(opts)?;
    let out = &opts.output;
    let previous = read_manifest(out);
    let owned = |i: usize| i % part.count as usize == part.index as usize;
    let (done, reused) =
        execute(out, &scanned, &plan, &draft, &opts.settings, previous.as_ref(), &owned, opts.progress)?;
    let units_total = plan.units().len();
    let frames = done
        .iter()
        .filter(|(_, r)| r.unit.starts_with("shard-"))
        .map(|(si, r)| {
            let n: Option<usize> = r.unit.strip_prefix("shard-").and_then(|n| n.parse().ok());
            n.and_then(|n| plan.scenes[*si].shards.get(n)).map_or(0, |f| f.len() as u64)
        })
        .sum();
    let report = PartitionReport { units_total, units_owned: done.len(), units_reused: reused, frames };
    let doc = PartitionDoc { format: "donkit-partition".into(), partition: part, draft, done };
    write_atomic(out, &partition_file(part), &donkit_format::json::to_vec_pretty(&doc))?;
    Ok(report)
}

/// The output files of the units partition `part` wrote (from its
/// partition file under `out`).
pub fn partition_outputs(
    out: &Path,
    part: Partition,
) -> Result<Vec<donkit_format::manifest::OutputFile>, PreprocessError> {
    let p = out.join(partition_file(part));
    let err = |reason: String| PreprocessError::Merge { path: p.clone(), reason };
    let b = std::fs::read(&p).map_err(|e| err(e.to_string()))?;
    let d: PartitionDoc = serde_json::from_slice(&b).map_err(|e| err(format!("not a partition file: {e}")))?;
    Ok(d.done.into_iter().flat_map(|(_, r)| r.outputs).collect())
}

/// Merge the partitions of a run in `out`: check that all N are there and
/// agree, then write the index, folds and manifest exactly as a single run
/// would, and remove the partition files.
pub fn merge(out: &Path) -> Result<Manifest, PreprocessError> {
    let dir = out.join("partitions");
    let err = |path: &Path, reason: String| PreprocessError::Merge { path: path.to_owned(), reason };
    let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| err(&dir, e.to_string()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(err(&dir, "no partition files (part-IIII-of-NNNN.json)".into()));
    }
    let mut docs = Vec::new();
    for p in &names {
        let b = std::fs::read(p).map_err(|e| err(p, e.to_string()))?;
        let d: PartitionDoc = serde_json::from_slice(&b).map_err(|e| err(p, format!("not a partition file: {e}")))?;
        docs.push((p.clone(), d));
    }
    let n = docs[0].1.partition.count;
    let mut seen = vec![false; n as usize];
    for (p, d) in &docs {
        if d.partition.count != n {
            return Err(err(p, format!("partition of {} but another file is of {n}", d.partition.count)));
        }
        if d.draft != docs[0].1.draft {
            return Err(err(p, format!("its plan differs from {} (other inputs or settings)", docs[0].0.display())));
        }
        seen[d.partition.index as usize] = true;
    }
    if let Some(missing) = seen.iter().position(|x| !x) {
        return Err(err(
            &dir,
            format!(
                "partition {missing} of {n} has not finished (no {})",
                partition_file(Partition { index: u32::try_from(missing).unwrap_or(u32::MAX), count: n })
            ),
        ));
    }
    let draft = docs[0].1.draft.clone();
    let done: Vec<(usize, UnitRecord)> = docs.into_iter().flat_map(|(_, d)| d.done).collect();
    let previous = read_manifest(out);
    let fresh = fresh_units(previous.as_ref(), &draft, &done);
    let reused = reused_scenes(&draft, &done, &fresh);
    let m = finalize(out, &draft, done, &reused, previous.as_ref())?;
    for p in &names {
        let _ = std::fs::remove_file(p);
    }
    let _ = std::fs::remove_dir(&dir);
    Ok(m)
}
