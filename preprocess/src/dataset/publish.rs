//! A dataset in an object store (`--output s3://…`): the run writes into a
//! local work directory exactly as it writes a local dataset (the same
//! code, so the same bytes), then the files go to the bucket, multipart,
//! each checked against the manifest's size and blake3, and the manifest
//! last, so a reader never finds a manifest whose files are not all there.
//!
//! Before anything of a changed dataset is written, the old manifest is
//! removed: a reader then sees no dataset rather than a mix of two.
//! Files the bucket already holds with the manifest's size and blake3 are
//! not sent again, and files the new manifest no longer lists are removed
//! after it is written.
//!
//! Reuse against the bucket: a work directory without a dataset is first
//! filled from the bucket's (every file checked against its manifest), so
//! that a run after a change of a few scenes computes only those.

use crate::error::PreprocessError;
use donkit_format::layout;
use donkit_format::manifest::{Manifest, OutputFile};
use donkit_storage::{Remote, StorageError};
use rayon::prelude::*;
use std::collections::BTreeSet;
use std::path::Path;

/// What a publication did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PublishReport {
    /// Files sent.
    pub uploaded: usize,
    /// Bytes sent.
    pub uploaded_bytes: u64,
    /// Files the bucket already held (same size and blake3).
    pub unchanged: usize,
    /// Files of the previous dataset removed.
    pub removed: usize,
}

fn storage(e: StorageError) -> PreprocessError {
    PreprocessError::Storage(e)
}

/// The dataset manifest in the bucket, if there is one that parses.
pub fn remote_manifest(remote: &Remote) -> Result<Option<Manifest>, PreprocessError> {
    Ok(remote.get_opt(layout::MANIFEST).map_err(storage)?.and_then(|b| Manifest::from_json(&b).ok()))
}

/// Send `files` from `work` to `remote` (those the bucket does not hold
/// already as `previous` lists them), in parallel; each upload is checked
/// against the file's size and blake3. A file not in `work` must already
/// be in the bucket with its size (a partition worker sent it).
pub fn publish_files(
    work: &Path,
    remote: &Remote,
    files: &[OutputFile],
    previous: Option<&Manifest>,
) -> Result<PublishReport, PreprocessError> {
    let held: BTreeSet<(&str, u64, &str)> = previous
        .map(|m| m.outputs.iter().map(|o| (o.path.as_str(), o.size, o.blake3.as_str())).collect())
        .unwrap_or_default();
    let results: Vec<Result<Option<u64>, PreprocessError>> = files
        .par_iter()
        .map(|f| {
            let local = work.join(&f.path);
            let in_bucket = || remote.head(&f.path).map(|h| h.size);
            if held.contains(&(f.path.as_str(), f.size, f.blake3.as_str())) && in_bucket().is_ok_and(|s| s == f.size) {
                return Ok(None);
            }
            if !local.is_file() {
                let size = in_bucket().map_err(storage)?;
                if size != f.size {
                    return Err(storage(StorageError::Mismatch {
                        url: remote.url(&f.path),
                        what: format!("{size} bytes in the store, the manifest says {}", f.size),
                    }));
                }
                return Ok(None);
            }
            let t = remote.upload_file(&local, &f.path).map_err(storage)?;
            if t.size != f.size || t.blake3 != f.blake3 {
                return Err(storage(StorageError::Mismatch {
                    url: remote.url(&f.path),
                    what: format!(
                        "sent {} bytes with blake3 {}, the manifest says {} bytes with {}",
                        t.size, t.blake3, f.size, f.blake3
                    ),
                }));
            }
            Ok(Some(t.size))
        })
        .collect();
    let mut report = PublishReport::default();
    for r in results {
        match r? {
            Some(bytes) => {
                report.uploaded += 1;
                report.uploaded_bytes += bytes;
            }
            None => report.unchanged += 1,
        }
    }
    Ok(report)
}

/// Publish the dataset of `work` (its manifest `m`) to `remote`: the old
/// manifest removed if anything changes, the files, the manifest last
/// (its exact bytes from `work`), then the files no longer listed removed.
pub fn publish(work: &Path, remote: &Remote, m: &Manifest) -> Result<PublishReport, PreprocessError> {
    let manifest_path = work.join(layout::MANIFEST);
    let bytes =
        std::fs::read(&manifest_path).map_err(|source| PreprocessError::Output { path: manifest_path, source })?;
    let previous_bytes = remote.get_opt(layout::MANIFEST).map_err(storage)?;
    let previous = previous_bytes.as_ref().and_then(|b| Manifest::from_json(b).ok());
    if previous_bytes.as_deref() == Some(&bytes[..]) {
        // The same dataset: check that its files are all there, send none.
        let report = publish_files(work, remote, &m.outputs, previous.as_ref())?;
        if report.uploaded == 0 {
            return Ok(report);
        }
    }
    if previous_bytes.is_some() {
        remote.delete(layout::MANIFEST).map_err(storage)?;
    }
    let mut report = publish_files(work, remote, &m.outputs, previous.as_ref())?;
    remote.put(layout::MANIFEST, bytes.into()).map_err(storage)?;
    if let Some(prev) = &previous {
        let now: BTreeSet<&str> = m.outputs.iter().map(|o| o.path.as_str()).collect();
        for o in prev.outputs.iter().filter(|o| !now.contains(o.path.as_str())) {
            remote.delete(&o.path).map_err(storage)?;
            report.removed += 1;
        }
    }
    Ok(report)
}

/// Fill an empty work directory from the bucket's dataset, for reuse: its
/// files (each checked against the manifest's size and blake3), then its
/// manifest. Returns the number of files fetched (0: nothing to reuse, or
/// the work directory has a dataset already).
pub fn hydrate(work: &Path, remote: &Remote) -> Result<usize, PreprocessError> {
    if work.join(layout::MANIFEST).is_file() {
        return Ok(0);
    }
    let Some(bytes) = remote.get_opt(layout::MANIFEST).map_err(storage)? else { return Ok(0) };
    let Ok(m) = Manifest::from_json(&bytes) else { return Ok(0) };
    let fetched: Result<Vec<()>, PreprocessError> = m
        .outputs
        .par_iter()
        .map(|f| {
            let local = work.join(&f.path);
            let t = remote.download(&f.path, &local).map_err(storage)?;
            if t.size != f.size || t.blake3 != f.blake3 {
                let _ = std::fs::remove_file(&local);
                return Err(storage(StorageError::Mismatch {
                    url: remote.url(&f.path),
                    what: format!(
                        "{} bytes with blake3 {}, the manifest says {} bytes with {}",
                        t.size, t.blake3, f.size, f.blake3
                    ),
                }));
            }
            Ok(())
        })
        .collect();
    fetched?;
    super::output::write_atomic(work, layout::MANIFEST, &bytes)?;
    Ok(m.outputs.len())
}

/// A run of `preprocess shard` into a bucket: the work directory filled
/// from the bucket's dataset (for reuse), the run into it, then the
/// publication. `opts.output` is the work directory.
pub fn run_to_bucket(opts: &super::RunOptions, remote: &Remote) -> Result<(Manifest, PublishReport), PreprocessError> {
    hydrate(&opts.output, remote)?;
    let m = super::run(opts)?;
    let report = publish(&opts.output, remote, &m)?;
    Ok((m, report))
}

/// A partition of a run into a bucket: its units computed in the work
/// directory (`opts.output`), their files sent, then its partition file
/// (last: `merge` takes a partition as done when its file is there).
pub fn partition_to_bucket(
    opts: &super::RunOptions,
    part: super::Partition,
    remote: &Remote,
) -> Result<(super::PartitionReport, PublishReport), PreprocessError> {
    hydrate(&opts.output, remote)?;
    let r = super::run_partition(opts, part)?;
    let files = super::partition::partition_outputs(&opts.output, part)?;
    let previous = remote_manifest(remote)?;
    let report = publish_files(&opts.output, remote, &files, previous.as_ref())?;
    let rel = super::partition_file(part);
    remote.upload_file(&opts.output.join(&rel), &rel).map_err(storage)?;
    Ok((r, report))
}

/// `merge` on a bucket: the partition files fetched into `work`, merged
/// there exactly as on a shared directory, the index, folds and manifest
/// published (the shards are in the bucket already, each checked by
/// size), then the partition files removed from the bucket.
pub fn merge_in_bucket(work: &Path, remote: &Remote) -> Result<(Manifest, PublishReport), PreprocessError> {
    let parts = remote.list("partitions").map_err(storage)?;
    for p in &parts {
        remote.download(&p.rel, &work.join(&p.rel)).map_err(storage)?;
    }
    if let Some(bytes) = remote.get_opt(layout::MANIFEST).map_err(storage)? {
        super::output::write_atomic(work, layout::MANIFEST, &bytes)?;
    }
    let m = super::merge(work)?;
    let report = publish(work, remote, &m)?;
    for p in &parts {
        remote.delete(&p.rel).map_err(storage)?;
    }
    Ok((m, report))
}

/// A local work directory for a run into a bucket: the one given (kept,
/// so the next run reuses it without fetching), or a fresh one under the
/// system's temporary directory, removed when dropped.
#[derive(Debug)]
pub struct WorkDir {
    path: std::path::PathBuf,
    remove: bool,
}

impl WorkDir {
    /// `given`, or a new temporary directory.
    pub fn new(given: Option<&Path>) -> Result<Self, PreprocessError> {
        let (path, remove) = given.map_or_else(
            || {
                let nanos =
                    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
                (std::env::temp_dir().join(format!("donkit-work-{}-{nanos}", std::process::id())), true)
            },
            |p| (p.to_owned(), false),
        );
        std::fs::create_dir_all(&path).map_err(|source| PreprocessError::Output { path: path.clone(), source })?;
        Ok(Self { path, remove })
    }

    /// The directory.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if self.remove {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}
