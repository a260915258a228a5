//! Where recordings and datasets live: local paths, and prefixes of object
//! stores named by URL (`s3://bucket/prefix`, `gs://…`, `az://…`,
//! `file:///abs/path`), through the `object_store` crate.
//!
//! This crate owns the URL forms, the store's configuration (credentials,
//! region and endpoint from the AWS shared files `~/.aws/credentials` and
//! `~/.aws/config` with `AWS_PROFILE`, then the `AWS_*` environment, which
//! wins: `AWS_ENDPOINT_URL` for a self-hosted store; GCS and Azure from
//! theirs), and the transfers every part uses: ranged reads pinned to an
//! object's ETag ([`ObjectReader`]), multipart writes that appear whole or
//! not at all ([`ObjectWriter`]), verified uploads and downloads (size and
//! blake3). Its API is synchronous (its own small runtime runs the
//! requests), for rayon workers and threads.
//!
//! It must not depend on any donkit crate, nor on zenoh, mcap or foxglove:
//! the recorder, the batch pipeline and the training side all take it. Its
//! TLS is rustls with ring, the workspace's one stack (no OpenSSL, no
//! aws-lc).
//!
//! ```
//! use donkit_storage::Location;
//! // A plain path stays a path; a URL names a store.
//! assert!(matches!(Location::parse("recordings/scene_a.mcap")?, Location::Local(_)));
//! assert!(donkit_storage::is_url("s3://lab-datasets/bin-picking"));
//! let err = Location::parse("ftp://host/x").unwrap_err();
//! assert!(err.to_string().contains("not served"));
//! # Ok::<(), donkit_storage::StorageError>(())
//! ```

mod config;
mod error;
mod location;
mod remote;
mod runtime;

pub use config::MAX_ATTEMPTS;
pub use error::{error_chain, StorageError};
pub use location::{configure_bucket, is_url, Location};
pub use remote::{
    hash_local, ObjectInfo, ObjectReader, ObjectWriter, Remote, Scheme, Transfer, BLAKE3_METADATA, PART_BYTES,
};
