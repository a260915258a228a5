//! A simulated bin-picking cell with exact ground truth.
//!
//! This crate owns the procedural scene (a table, a bin, a heap of textured
//! boxes and cylinders), the ray-cast renderer (colour, registered depth,
//! per-pixel world point and object id), the wrist camera's paths through
//! the robot's transform tree, the fixed bin camera's re-shuffled stills, and
//! the writing of scenes as MCAP files in the recording conventions.
//!
//! It does not depend on zenoh: publishing the cell over Zenoh lives in
//! `donkit-cell-tools`, which drives the same [`cell::SimScene::messages`] stream.
//!
//! ```
//! use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
//! use donkit_sim::motion::PathKind;
//! use donkit_schemas::calib::Intrinsics;
//!
//! let mut settings = CellSettings::default();
//! settings.wrist.intrinsics = Intrinsics::new(64, 48, 60.0, 60.0, 31.5, 23.5);
//! let sim = SimScene::new(&settings, &SceneSpec::sequence("demo", PathKind::Orbit, 2, 1));
//! let truth = sim.truth(0);
//! assert_eq!(truth.frame.rgb.len(), 64 * 48 * 3);
//! assert!(sim.messages().any(|m| m.topic == "/wrist_camera/depth/image"));
//! ```

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "the simulator converts between pixel positions, frame indices and float coordinates and times throughout"
)]

pub mod cell;
pub mod mcap_out;
pub mod motion;
pub mod render;
pub mod rng;
pub mod scene;
pub mod texture;
