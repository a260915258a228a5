//! A dataset in a bucket read as a local directory: the manifest read
//! fresh from the store, every other file fetched once into a bounded
//! local cache and checked against the manifest's size and blake3.
//!
//! This crate owns the cache (its layout, atomic fetches shared by
//! processes, least-recently-used eviction under a byte budget) and the
//! two ways the training side reads a bucket: [`RemoteDataset`] (the
//! manifest and small files now, shards on demand: what the Python
//! package's streams use) and [`mirror`] (every object as the bucket holds
//! it: what `verify` checks). Readers then open the cache's `data/`
//! directory with `donkit-format` as they would any dataset.
//!
//! It must not depend on the batch pipeline, the simulator, the recorder
//! or zenoh: it runs on training machines, inside DataLoader workers (make
//! one per process; the store client is created after a fork).
//!
//! ```
//! use donkit_fetch::{is_shard, Cache, Expect};
//! use donkit_storage::Location;
//! // Shards are fetched on demand; everything else when the dataset opens.
//! assert!(is_shard("shards/scene_a-000000.tar"));
//! assert!(!is_shard("matches/scene_a.npz"));
//! // Two prefixes never share a cache directory.
//! let root = std::env::temp_dir();
//! let a = Location::parse("s3://lab/datasets/a")?;
//! let b = Location::parse("s3://lab/datasets/b")?;
//! let (a, b) = (a.remote().expect("a URL"), b.remote().expect("a URL"));
//! assert_ne!(Cache::new(&root, a, 1 << 30).data_dir(), Cache::new(&root, b, 1 << 30).data_dir());
//! # let _ = Expect::Object { size: 0, etag: String::new() };
//! # Ok::<(), donkit_storage::StorageError>(())
//! ```

mod cache;
mod dataset;
mod error;

pub use cache::{default_root, Cache, Expect};
pub use dataset::{is_shard, mirror, CacheOptions, RemoteDataset, DEFAULT_BUDGET_BYTES};
pub use error::FetchError;
