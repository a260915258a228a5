//! The commands of a training machine over a dataset: [`verify`] (a
//! dataset against its manifest and the format), [`inspect`] (recordings
//! and datasets at a glance, as Foxglove MCAP and PNG contact sheets) and
//! [`heatmap`] (descriptor heatmaps); the `evaluate` binary runs
//! `donkit-eval`, the library the Python package shares.
//!
//! Every dataset file is read through `donkit-format`, the one typed
//! definition of the format, and never re-parsed here; views are rendered
//! by `donkit-views`, the pipeline's own renderer. This crate must not link
//! the batch pipeline, the simulator, the cell tools, the recorder or
//! zenoh, and tokio only inside the object-store client
//! (`cargo install --path tools/dataset` on a training workstation;
//! checked by `cargo tree` in `.ci/invariants`). A dataset argument may be
//! a bucket URL ([`remote`]). Its readers
//! report damage as errors naming the file and the place in it; they do
//! not panic.
//!
//! ```
//! use donkit_dataset_tools::verify::verify;
//!
//! // `verify` checks every file of a dataset against its manifest and the
//! // format; what is not a dataset directory is an error that names it.
//! let err = verify(std::path::Path::new("no/such/dataset")).unwrap_err();
//! assert_eq!(err.to_string(), "no/such/dataset: not a dataset directory");
//! ```

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "the dataset tools convert between pixel coordinates, pixel indices, counts and statistics throughout"
)]

pub mod heatmap;
pub mod inspect;
pub mod remote;
pub mod verify;
