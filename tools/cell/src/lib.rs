//! The simulated cell as the recorder sees it: the publisher of the
//! simulated scenes on Zenoh, in our conventions ([`cell`]) and in the two
//! ROS 2 styles ([`ros2cell`]), the `simcell` command line ([`simcli`]),
//! a Foxglove WebSocket client for the recorder's live view
//! ([`live_client`]), a real S3-compatible server for tests and benchmarks
//! ([`s3server`]: Garage on loopback), and the end-to-end demo and recorder
//! benchmark built on them.
//!
//! This crate links zenoh and belongs to the cell and to development
//! machines. What runs on a training machine lives in
//! `donkit-dataset-tools`, which must not depend on this crate (checked
//! by `cargo tree` in CI).
//!
//! ```
//! use donkit_cell_tools::simcli::scenes_from_counts;
//! let scenes = scenes_from_counts(8, 30, 10);
//! assert_eq!(scenes.iter().filter(|s| s.role == donkit_schemas::meta::SceneRole::Fold).count(), 8);
//! ```

pub mod cell;
pub mod live_client;
pub mod pki;
pub mod ros2cell;
pub mod s3server;
pub mod simcli;
