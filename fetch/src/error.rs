//! Why a dataset cannot be fetched: the URL or the cache path in every message.

use std::path::PathBuf;

/// A dataset that cannot be fetched from its bucket into the cache.
#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    /// The store refused or failed (the URL is in the message).
    #[error(transparent)]
    Storage(#[from] donkit_storage::StorageError),
    /// The bucket's manifest is not a manifest this reader reads.
    #[error("{url}: {reason}")]
    Manifest {
        /// The manifest's URL.
        url: String,
        /// What is wrong with it (told in the message, not a source).
        reason: donkit_format::manifest::ManifestError,
    },
    /// The dataset names a file this reader will not place in the cache.
    #[error("{url}: the manifest lists `{rel}`, which is not a plain relative path")]
    BadPath {
        /// The manifest's URL.
        url: String,
        /// The listed path.
        rel: String,
    },
    /// A file of the dataset that the manifest does not list.
    #[error("{url}: `{rel}` is not listed in the dataset's manifest")]
    NotListed {
        /// The manifest's URL.
        url: String,
        /// The path asked for.
        rel: String,
    },
    /// The local cache cannot be written or read.
    #[error("{}: {op}", path.display())]
    Cache {
        /// The cache path.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}
