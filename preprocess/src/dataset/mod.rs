//! `preprocess shard`: recordings → WebDataset shards with synthetic
//! correspondence pairs, frame tables, geometric pairs and match tables,
//! the wids index, folds and the manifest (written last, atomically).
//! Deterministic for any thread count, incremental per scene, bounded
//! in-flight work.
//!
//! One job per module, in the order of a run: `run` (options, pass 1 and
//! the plan, then the rest), `draft` (what every partition shares: the
//! scene entries and their fingerprints), `reuse` (what the previous
//! manifest lets a run keep), `schedule` (the units on two workers),
//! `shard` and `sample` (a shard unit, one sample), `frames` (the frame
//! table unit), `spill` and `tables` (the tables unit), `output` (every
//! file: temporary name, hash, sync, rename), `manifest` (index, folds and
//! manifest, last), `partition` (`--partition I/N` and `merge`) and
//! `publish` (a dataset in an object store, through a work directory). The
//! imports between them form no cycle (`.ci/import-cycles`). Pass 1 (the
//! scan of every scene) is `crate::scanned`, the plan `crate::plan`.

mod draft;
mod frames;
mod manifest;
mod output;
mod partition;
pub mod publish;
mod reuse;
mod run;
mod sample;
mod schedule;
mod shard;
pub(crate) mod spill;
mod tables;

pub use crate::scanned::{scan_all, ScannedScene};
pub use donkit_format::layout::{sample_key, shard_name};
pub use donkit_format::manifest::{InputEntry, Manifest, OutputFile, SceneEntry, UnitRecord};
pub use output::write_atomic;
pub use partition::{merge, partition_file, run_partition, Partition, PartitionReport};
pub use run::{run, RunOptions};
