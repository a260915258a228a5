//! The project's tools: the simulated cell's command line, and (as the
//! issues land) the end-to-end demo, evaluation, inspection, verification
//! and grasp heatmaps.
//!
//! This crate may link everything (zenoh included); the libraries it drives
//! keep their own boundaries (`preprocess` and `schemas` never link zenoh).
//!
//! ```
//! use donkit_tools::simcli::scenes_from_counts;
//! let scenes = scenes_from_counts(8, 30, 10);
//! assert_eq!(scenes.iter().filter(|s| s.role == donkit_schemas::meta::SceneRole::Fold).count(), 8);
//! ```

pub mod cell;
pub mod eval;
pub mod heatmap;
pub mod inspect;
pub mod plot;
pub mod ros2cell;
pub mod simcli;
pub mod verify;
