//! Arguments that may be bucket URLs: the tools read local files, so a URL
//! is fetched into the cache first (`donkit-fetch`) and the tools run on
//! the cached copy. A dataset's files are checked against its manifest;
//! other directories (predictions, descriptor images) are fetched as the
//! bucket holds them.

use donkit_fetch::{CacheOptions, FetchError, RemoteDataset};
use donkit_storage::{Location, Remote};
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

/// The remote of `arg` when it is an object-store URL; a `file://` URL as
/// its local path.
fn remote_of(arg: &Path) -> Result<Result<Remote, PathBuf>, FetchError> {
    Ok(match Location::from_path(arg)? {
        Location::Local(p) => Err(p),
        Location::Remote(r) => Ok(r),
    })
}

fn note(arg: &Path, dir: &Path) -> String {
    format!("{}: read from the cache at {}", arg.display(), dir.display())
}

/// `dataset` as a local directory: a path as given; a URL (`s3://…`,
/// `gs://…`, `az://…`, `file://…`) fetched into the cache (the binaries
/// pass `CacheOptions::default()`: `$DONKIT_CACHE`, see
/// `donkit_fetch::default_root`). The note says what was fetched, for the
/// tool to print.
pub fn local_dataset(dataset: &Path, need: Need, opts: &CacheOptions) -> Result<(PathBuf, Option<String>), FetchError> {
    let remote = match remote_of(dataset)? {
        Ok(r) => r,
        Err(local) => return Ok((local, None)),
    };
    let dir = match need {
        Need::Listed => RemoteDataset::open(&remote, opts)?.fetch_all()?,
        Need::Everything => donkit_fetch::mirror(&remote, &opts.root)?,
    };
    Ok((dir.clone(), Some(note(dataset, &dir))))
}

/// A directory argument that is not a dataset (predictions, descriptor
/// images): a path as given; a URL's every object fetched into the cache.
pub fn local_dir(dir: &Path, opts: &CacheOptions) -> Result<(PathBuf, Option<String>), FetchError> {
    match remote_of(dir)? {
        Ok(r) => {
            let local = donkit_fetch::mirror(&r, &opts.root)?;
            let note = note(dir, &local);
            Ok((local, Some(note)))
        }
        Err(local) => Ok((local, None)),
    }
}
