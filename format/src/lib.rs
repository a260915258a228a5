//! The dataset format of `preprocess shard`, in one place: what every
//! file of a dataset directory is called and holds (dataset.md and
//! `docs/DATASET_FORMAT.md`), as typed definitions that the writer
//! (`donkit-preprocess`) and every reader (verify, evaluate, inspect,
//! heatmap, the Python package) share.
//!
//! - JSON documents: [`manifest`] (with the format version check),
//!   [`frames`], [`index`], [`folds`], the sample members in [`sample`],
//!   view parameters in [`params`] and every setting in [`settings`];
//!   [`json`] says how they are written and read.
//! - Arrays: [`npy`] (`.npy`/`.npz`, zip64 included) and the tables built
//!   on them in [`tables`].
//! - Shards: [`tar`] (deterministic ustar writing, strict bounded reading).
//! - Names: [`layout`]. Reading a directory: [`read`].
//!
//! It must not depend on zenoh, tokio or rayon, and holds no `unsafe`: it
//! runs on training machines and inside the Python package, where threads
//! belong to the caller. Its readers never panic on damaged input: every
//! length is checked before it is used, and every error names the file and
//! the place in it (checked by `cargo tree` in CI and by the mutation tests
//! in `tests/fuzz.rs`).
//!
//! ```
//! use donkit_format::npy::{parse_npz, to_npz, Array};
//! use donkit_format::layout::{sample_key, shard_name};
//!
//! assert_eq!(sample_key("wrist-00", 12), "wrist-00-000012");
//! assert_eq!(shard_name("wrist-00", 0), "shards/wrist-00-000000.tar");
//! let count = Array::i32(&[2], &[5, 0]);
//! let z = to_npz(&[("count", &count)]);
//! assert_eq!(parse_npz(&z).unwrap()[0].1.as_i32(), Some(vec![5, 0]));
//! assert!(parse_npz(&z[..z.len() - 1]).is_err());
//! ```

#![forbid(unsafe_code)]

pub mod folds;
pub mod frames;
pub mod index;
pub mod json;
pub mod layout;
pub mod manifest;
pub mod npy;
pub mod params;
pub mod read;
pub mod sample;
pub mod settings;
pub mod tables;
pub mod tar;

pub use manifest::{FORMAT, FORMAT_VERSION};
