//! Errors of the preprocessing, naming the file and where in it.

use std::path::PathBuf;
use thiserror::Error;

/// A problem with an input recording.
#[derive(Debug, Error)]
pub enum InputError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not a readable MCAP at `offset`.
    #[error("{path}: at byte {offset}: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Byte offset.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A message that does not decode or is inconsistent.
    #[error("{path}: topic {topic}, message at log_time {log_time_ns} ns: {reason}")]
    BadMessage {
        /// The file.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// log_time of the message.
        log_time_ns: u64,
        /// What is wrong.
        reason: String,
    },
    /// A scene in which no topic is a colour image.
    #[error("{path}: scene `{scene}`: no colour image topic matches our conventions, the realsense-ros or zivid-ros defaults, or --color-topic; the recording has: {topics}")]
    NoStreams {
        /// The (first) file of the scene.
        path: PathBuf,
        /// The scene.
        scene: String,
        /// Its topics and their types.
        topics: String,
    },
    /// A rosbag2 bag directory that cannot be read.
    #[error("{path}: {reason}")]
    Bag {
        /// The bag's metadata file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A bad `scene` record.
    #[error("{path}: scene record: {reason}")]
    Scene {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// A failure of the preprocessing run.
#[derive(Debug, Error)]
pub enum PreprocessError {
    /// An input problem.
    #[error(transparent)]
    Input(#[from] InputError),
    /// Writing an output failed.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Bad settings.
    #[error("settings: {reason}")]
    Settings {
        /// What is wrong.
        reason: String,
    },
    /// A shard member could not be written.
    #[error("writing {path}: {source}")]
    Shard {
        /// The shard (its final name).
        path: PathBuf,
        /// What failed.
        source: donkit_format::tar::TarError,
    },
    /// Settings out of range.
    #[error("settings: {0}")]
    InvalidSettings(#[from] donkit_format::settings::SettingsError),
    /// Merging partitions failed.
    #[error("merge: {path}: {reason}")]
    Merge {
        /// The partition file or directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Nothing to do.
    #[error("no finished recordings (*.mcap, rosbag2 bag directories, ROS 1 *.bag) under {inputs:?}")]
    NoInput {
        /// The input paths.
        inputs: Vec<PathBuf>,
    },
}
