//! The dataset tools of a training machine: [`verify`] (a dataset against
//! its manifest and the format), [`eval`] (the method's metrics over the
//! match tables), [`inspect`] (recordings and datasets at a glance, as
//! text and pictures) and [`heatmap`] (descriptor heatmaps), with the
//! [`plot`]s they draw.
//!
//! Every dataset file is read through `donkit-format`, the one typed
//! definition of the format, and never re-parsed here. This crate must not
//! link zenoh or tokio (`cargo install --path tools/dataset` on a training
//! workstation builds without the cell's network stack; checked by
//! `cargo tree` in CI). Its readers report damage as errors naming the
//! file and the place in it; they do not panic.
//!
//! ```
//! use donkit_dataset_tools::eval::metrics::pck_sorted;
//! // PCK@3: the fraction of (sorted) pixel errors below 3 px.
//! assert_eq!(pck_sorted(&[1.0, 2.0, 4.0, 10.0], 3.0), 0.5);
//! ```

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "the dataset tools convert between pixel coordinates, pixel indices, counts and statistics throughout"
)]

pub mod eval;
pub mod heatmap;
pub mod inspect;
pub mod plot;
pub mod verify;
