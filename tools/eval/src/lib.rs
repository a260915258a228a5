//! The evaluation library: the method's metrics as geometry.md defines
//! them ("Metrics": the pixel error of each predicted keypoint, PCK@k and
//! its AUC, the camera-motion bins, the per-fold tables), the exact
//! nearest-descriptor search that turns descriptor images into predictions
//! ([`desc`]), the patch baseline ([`baseline`]), the evaluation sets and
//! their comparison ([`sets`]), and the report ([`Report`]) with its plots
//! ([`write_plots`], drawn by [`plot`]). It runs on training machines and
//! inside the Python package, so it must not depend on `donkit-preprocess`,
//! the simulator, mcap, zenoh, tokio, clap or indicatif: it reads the
//! dataset through `donkit-format`, and reports its progress through
//! [`Progress`] without drawing anything itself.
//!
//! ```
//! use donkit_eval::metrics::pck_sorted;
//! // PCK@3: the fraction of (sorted) pixel errors below 3 px.
//! assert_eq!(pck_sorted(&[1.0, 2.0, 4.0, 10.0], 3.0), 0.5);
//! ```
//!
//! The method's evaluation (geometry.md, "Metrics"): ground-truth match
//! tables of a dataset's fold scenes against predicted keypoint locations,
//! as the method's table (mean, median, q75/q90/q95, PCK@3/5/10/25/50, AUC)
//! overall, per fold, per scene and per camera-motion bin; as a terminal
//! table, JSON and PNG plots.
//!
//! Where predictions come from ([`Source`]):
//! - **Predicted locations** (the primary input): `PRED/<scene>.npy`, float32
//!   (M, K, 2) in the idx convention, aligned with `matches/<scene>.npz`
//!   (entries where `valid` is false are ignored, NaN allowed there). A
//!   per-fold model writes `PRED/fold<f>/<scene>.npy`, which wins over
//!   `PRED/<scene>.npy` when the scene is evaluated as part of fold f.
//! - **Descriptor images**: `DESC/<key>.npy` (or `DESC/fold<f>/<key>.npy`),
//!   H×W×D float16 or float32 per frame, `<key>` the sample key of
//!   `frames/<scene>.json`. The prediction of a keypoint is the pixel of B
//!   with the nearest descriptor to A's at (u_a, v_a), exactly
//!   ([`desc::nearest`]). Each A image is read once to collect the queries,
//!   then each B image once for all the pairs that have it as B, a few
//!   frames at a time (memory: about two images per thread plus the queries).
//! - The **patch baseline** ([`baseline`]): descriptors computed in memory
//!   from the shards' RGB frames, through the same path.
//! - **Random** pixels of B and the **ground truth** itself, as the two ends
//!   of the scale.
//!
//! [`evaluate`] reports its progress nowhere; [`evaluate_with`] reports the
//! work (B frames searched, or tables) to a [`Progress`], as
//! [`sets::compare_with`] does for a comparison.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "the evaluation converts between pixel coordinates, pixel indices, counts and error statistics throughout"
)]

pub mod baseline;
pub mod data;
pub mod desc;
pub mod metrics;
pub mod plot;
pub mod sets;

mod error;
mod options;
mod plots;
mod predict;
mod progress;
mod report;
mod roles;
mod run;
mod units;

pub use error::EvalError;
pub use options::{EvalOptions, Role, Selection, Source};
pub use plots::write_plots;
pub use predict::write_patch_descriptors;
pub use progress::{NoProgress, Progress};
pub use report::{BinSummary, Evaluation, FoldSummary, MotionSummary, PairRecord, Report, SceneSummary};
pub use run::{evaluate, evaluate_with, keypoint_errors};
