//! A dataset argument that may be a bucket URL: the tools read a local
//! directory, so a URL is fetched into the cache first (`donkit-fetch`),
//! every file checked, and the tools then run on the cached copy.

use donkit_fetch::{CacheOptions, FetchError, RemoteDataset};
use std::path::{Path, PathBuf};

/// How much of a bucket's dataset a tool needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Every file the manifest lists, each checked against its blake3.
    Listed,
    /// Every object under the prefix as the bucket holds it, listed or not,
    /// unchecked: `verify` then checks them, and reports what is wrong.
    Everything,
}

/// `dataset` as a local directory: a path as given; a URL (`s3://…`,
/// `gs://…`, `az://…`, `file://…`) fetched into the cache (the binaries
/// pass `CacheOptions::default()`: `$DONKIT_CACHE`, see
/// `donkit_fetch::default_root`). The note says what was fetched, for the
/// tool to print.
pub fn local_dataset(dataset: &Path, need: Need, opts: &CacheOptions) -> Result<(PathBuf, Option<String>), FetchError> {
    let Some(s) = dataset.to_str().filter(|s| donkit_storage::is_url(s)) else {
        return Ok((dataset.to_owned(), None));
    };
    let loc = donkit_storage::Location::parse(s)?;
    let remote = match &loc {
        donkit_storage::Location::Local(p) => return Ok((p.clone(), None)),
        donkit_storage::Location::Remote(r) => r,
    };
    let dir = match need {
        Need::Listed => RemoteDataset::open(remote, opts)?.fetch_all()?,
        Need::Everything => donkit_fetch::mirror(remote, &opts.root)?,
    };
    let note = format!("{s}: read from the cache at {}", dir.display());
    Ok((dir, Some(note)))
}
