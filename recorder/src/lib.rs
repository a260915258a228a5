//! The capture daemon of the cell: subscribes over Zenoh to the cameras and
//! the robot's transforms and writes one Foxglove-ready MCAP file per scene.
//!
//! This crate owns the recorder's settings ([`config`]), the validation of
//! incoming samples ([`ingest`]), the byte-bounded queue between the Zenoh
//! callbacks and the writer ([`queue`]), the scene files with their chunk
//! and fsync timers ([`writer`]), crash recovery ([`recover`]), ROS 2
//! sources over rmw_zenoh and zenoh-bridge-ros2dds ([`ros2`]), the status
//! ([`status`]), logging that never stalls ingest ([`logging`]), the live
//! view in Foxglove over its WebSocket protocol ([`live`]; the server needs
//! the `live` cargo feature), the upload of finished files to object
//! storage ([`upload`]) and the daemon that ties them together
//! ([`daemon`]). It
//! depends on `donkit-schemas` for every convention and must not depend on
//! `donkit-preprocess` (recording and preprocessing run on different
//! machines).
//!
//! ```no_run
//! use donkit_recorder::{config::RecorderConfig, daemon::{Recorder, SceneRequest}, zconf::SessionSpec};
//! use donkit_schemas::meta::SceneKind;
//!
//! let cfg = RecorderConfig { output_dir: "recordings".into(), ..RecorderConfig::default() };
//! let zenoh = SessionSpec::loopback_peer(Some(7447), &[]).build(None)?;
//! let rec = Recorder::start(cfg, zenoh)?;
//! rec.start_scene(&SceneRequest::new("bin-01", SceneKind::Stills))?;
//! std::thread::sleep(std::time::Duration::from_secs(10));
//! let status = rec.shutdown();
//! println!("{} files", status.files.len());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod config;
pub mod daemon;
pub mod ingest;
pub mod live;
pub mod logging;
pub mod mcapw;
pub mod queue;
pub mod recover;
pub mod ros2;
pub mod status;
pub mod upload;
pub mod writer;
pub mod zconf;
