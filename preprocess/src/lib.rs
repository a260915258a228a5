//! Recordings to everything training needs: WebDataset shards with
//! precomputed synthetic correspondence pairs, frame tables, the wids
//! index, the manifest, and (with `--folds`) geometric correspondences,
//! ground-truth match tables and the k-fold splits: the batch pipeline.
//!
//! It owns streaming MCAP and ROS 1 bag reading ([`mcapread`], [`bag1`],
//! one type for both: [`recording`]), the two payload
//! families, Foxglove protobuf and ROS 2 CDR ([`msgs`]), the topic roles of
//! our conventions and the ROS 2 drivers ([`streams`]), scene grouping of
//! recordings and rosbag2 bags ([`scene`]), the calibrations it records
//! ([`calib`]), the frame scan ([`scan`],
//! [`scanned`]), depth units and registration into the colour camera
//! ([`depthstream`], [`register`]), the transform tree ([`tf`]), the plan ([`plan`]), the
//! tables ([`tables`], [`geometric`], [`support`]) and the pipeline
//! ([`dataset`]). The format it writes is `donkit-format`'s; the views it
//! renders and the pairs it samples are `donkit-views`'. It must never link
//! zenoh or tokio (it runs on training machines and batch nodes), and
//! nothing on the training side links it (both checked by `cargo tree` in
//! `.ci/invariants`).
//!
//! ```
//! use donkit_preprocess::folds::make_folds;
//!
//! // geometry.md's k-fold split over scenes: scene i (sorted) is in group
//! // i mod K; fold f tests on group f and validates on group f + 1.
//! let scenes: Vec<String> = (0..8).map(|i| format!("scene-{i}")).collect();
//! let folds = make_folds(&scenes, 8).unwrap();
//! assert_eq!(folds[0].test, ["scene-0"]);
//! assert_eq!(folds[0].val, ["scene-1"]);
//! assert_eq!(folds[0].train.len(), 6);
//! assert!(make_folds(&scenes[..2], 8).is_err());
//! ```

pub mod bag1;
pub mod calib;
pub mod dataset;
pub mod depthstream;
pub mod doctor;
pub mod error;
pub mod folds;
pub mod geometric;
pub mod mcapread;
pub mod msgs;
pub mod plan;
pub mod progress;
pub mod recording;
pub mod register;
pub mod scan;
pub mod scanned;
pub mod scene;
pub mod settings;
pub mod source;
pub mod streams;
pub mod support;
pub mod tables;
pub mod tf;
