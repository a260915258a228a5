//! A dataset in a bucket as a local directory a reader opens.

use crate::cache::{Cache, Expect};
use crate::error::FetchError;
use donkit_format::layout;
use donkit_format::manifest::Manifest;
use donkit_storage::{Remote, Transfer};
use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

/// Cache settings of a dataset read from a URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CacheOptions {
    /// The cache root (see [`crate::default_root`]).
    pub root: PathBuf,
    /// Bytes of shards kept when not in use; the small files (manifest,
    /// tables, index) are always kept.
    pub budget_bytes: u64,
}

impl Default for CacheOptions {
    fn default() -> Self {
        Self { root: crate::cache::default_root(), budget_bytes: DEFAULT_BUDGET_BYTES }
    }
}

/// The default cache budget: 20 GiB.
pub const DEFAULT_BUDGET_BYTES: u64 = 20 << 30;

/// A dataset in a bucket: its manifest read fresh from the store, its
/// files fetched into the cache's `data/` directory, each checked against
/// the manifest's size and blake3.
#[derive(Debug, Clone)]
pub struct RemoteDataset {
    remote: Remote,
    cache: Cache,
    outputs: BTreeMap<String, Transfer>,
}

fn plain(rel: &str) -> bool {
    !rel.is_empty()
        && !rel.starts_with('/')
        && !rel.contains('\\')
        && rel.split('/').all(|c| !c.is_empty() && c != "." && c != ".." && !crate::cache::is_temporary(c))
}

impl RemoteDataset {
    /// Open the dataset at `remote`: read its manifest, place it and every
    /// file but the shards in the cache (fetching those not already there
    /// with the manifest's hash), and drop cached files it no longer lists.
    pub fn open(remote: &Remote, opts: &CacheOptions) -> Result<Self, FetchError> {
        let url = remote.url(layout::MANIFEST);
        let info = remote.head(layout::MANIFEST)?;
        let bytes = remote.get(layout::MANIFEST)?;
        let manifest =
            Manifest::from_json(&bytes).map_err(|reason| FetchError::Manifest { url: url.clone(), reason })?;
        let mut outputs = BTreeMap::new();
        for o in &manifest.outputs {
            if !plain(&o.path) || o.path == layout::MANIFEST {
                return Err(FetchError::BadPath { url, rel: o.path.clone() });
            }
            outputs.insert(o.path.clone(), Transfer { size: o.size, blake3: o.blake3.clone() });
        }
        let cache = Cache::new(&opts.root, remote, opts.budget_bytes).with_evictable(is_shard);
        let mut keep: BTreeSet<String> = outputs.keys().cloned().collect();
        keep.insert(layout::MANIFEST.to_owned());
        cache.retain(&keep)?;
        let ds = Self { remote: remote.clone(), cache, outputs };
        for rel in ds.outputs.keys().filter(|r| !is_shard(r)) {
            ds.file(rel)?;
        }
        // The manifest last: the directory reads as a dataset only when all
        // it lists but the shards is in place.
        ds.cache.store(layout::MANIFEST, &bytes, info.etag.as_deref().unwrap_or(""))?;
        Ok(ds)
    }

    /// The local directory a reader opens (`donkit_format::read::Dataset`).
    #[must_use]
    pub fn root(&self) -> PathBuf {
        self.cache.data_dir()
    }

    /// The bucket prefix.
    #[must_use]
    pub fn remote(&self) -> &Remote {
        &self.remote
    }

    /// The files the manifest lists, with their sizes and hashes.
    #[must_use]
    pub fn outputs(&self) -> &BTreeMap<String, Transfer> {
        &self.outputs
    }

    /// `rel` (a file the manifest lists) as an open local file, fetched and
    /// checked if the cache does not hold those bytes.
    pub fn file(&self, rel: &str) -> Result<(PathBuf, File), FetchError> {
        let want = self
            .outputs
            .get(rel)
            .ok_or_else(|| FetchError::NotListed { url: self.remote.url(layout::MANIFEST), rel: rel.to_owned() })?;
        self.cache.fetch(&self.remote, rel, &Expect::Content(want.clone()))
    }

    /// Fetch every listed file (the shards too): the whole dataset local.
    pub fn fetch_all(&self) -> Result<PathBuf, FetchError> {
        for rel in self.outputs.keys() {
            self.file(rel)?;
        }
        Ok(self.root())
    }
}

/// True for the files fetched on demand (`shards/*.tar`).
#[must_use]
pub fn is_shard(rel: &str) -> bool {
    rel.starts_with("shards/") && Path::new(rel).extension().is_some_and(|e| e == "tar")
}

/// Every object under `remote` as the bucket holds it now, listed or not,
/// fetched into a cache of its own: what `verify` checks, so that files
/// missing from the manifest, stray files and bytes that differ from the
/// manifest are all seen. Returns the local directory.
pub fn mirror(remote: &Remote, root: &Path) -> Result<PathBuf, FetchError> {
    let cache = Cache::new(&root.join("mirror"), remote, u64::MAX);
    let listing = remote.list("")?;
    let mut keep = BTreeSet::new();
    for o in &listing {
        if !plain(&o.rel) {
            return Err(FetchError::BadPath { url: remote.url(&o.rel), rel: o.rel.clone() });
        }
        keep.insert(o.rel.clone());
    }
    cache.retain(&keep)?;
    for o in &listing {
        cache.fetch(remote, &o.rel, &Expect::Object { size: o.size, etag: o.etag.clone().unwrap_or_default() })?;
    }
    Ok(cache.data_dir())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_relative_paths_enter_the_cache() {
        for ok in ["manifest.json", "shards/a-000000.tar", "matches/seq-a.npz"] {
            assert!(plain(ok), "{ok}");
        }
        for bad in ["", "/etc/passwd", "../x", "a/../../x", "a//b", "./a", "a\\b", "shards/a.tar.1-2.part"] {
            assert!(!plain(bad), "{bad}");
        }
    }
}
