//! Recordings to everything training needs: WebDataset shards with
//! precomputed synthetic correspondence pairs, frame tables, the wids
//! index, the manifest — and (with `--folds`) geometric correspondences,
//! ground-truth match tables and the k-fold splits.
//!
//! This crate writes the dataset format; the format itself (names, JSON
//! documents, `.npy`/`.npz`, tar, every setting) is defined once in
//! `donkit-format`, which the readers share. Here live the augmentation
//! geometry ([`aug`], [`geom`], [`render`]), the PNG encoder of frames
//! and views ([`png`]), its portable generator
//! ([`rng`]), streaming MCAP reading ([`mcapread`]), the two payload
//! families, Foxglove protobuf and ROS 2 CDR ([`msgs`]), the topic roles of
//! our conventions and the ROS 2 drivers ([`streams`]), scene grouping of
//! recordings and rosbag2 bags ([`scene`]), the frame scan ([`scan`],
//! [`scanned`]), the transform tree ([`tf`]), the plan ([`plan`]), the
//! tables ([`tables`], [`geometric`], [`geoaug`], [`support`]) and the pipeline
//! ([`dataset`]). It must never link zenoh (it runs on training machines
//! and batch nodes; checked by `cargo tree` in CI).
//!
//! ```
//! use donkit_preprocess::aug::{sample_pair, AugSettings};
//! use donkit_preprocess::rng::PairRng;
//!
//! // One pair of views of a 640x480 frame with 256 correspondences.
//! let mut rng = PairRng::new(7, "scene-a", &[0u8; 32], 0);
//! let pair = sample_pair(&mut rng, &AugSettings::default(), 640, 480, 256, 3);
//! assert_eq!(pair.corr.rows.len(), 256);
//! let m = pair.geom2.view_from_orig_idx(); // 3x3, idx convention
//! assert!((m[2][2] - 1.0).abs() < 1e-12);
//! ```

pub mod aug;
pub mod dataset;
pub mod error;
pub mod folds;
pub mod geoaug;
pub mod geom;
pub mod geometric;
pub mod mcapread;
pub mod msgs;
pub mod plan;
pub mod png;
pub mod progress;
pub mod render;
pub mod rng;
pub mod scan;
pub mod scanned;
pub mod scene;
pub mod settings;
pub mod streams;
pub mod support;
pub mod tables;
pub mod tf;
