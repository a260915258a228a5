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
    /// An input in an object store that could not be listed or read (the
    /// error names its URL).
    #[error(transparent)]
    Storage(#[from] donkit_storage::StorageError),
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
    /// The object store of `--output` (or of a reuse) failed.
    #[error(transparent)]
    Storage(donkit_storage::StorageError),
    /// Merging partitions failed.
    #[error("merge: {path}: {reason}")]
    Merge {
        /// The partition file or directory.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The geometry check measured a time offset that, left unapplied,
    /// would misplace a scene's geometric pairs and match tables.
    #[error(transparent)]
    GeometryCheck(Box<OffsetRefusal>),
    /// The geometry check measured a hand-eye error that would misplace a
    /// scene's geometric pairs and match tables.
    #[error(transparent)]
    GeometryCheckHandEye(Box<HandEyeRefusal>),
    /// Nothing to do.
    #[error("no finished recordings (*.mcap, rosbag2 bag directories, ROS 1 *.bag) under {inputs:?}")]
    NoInput {
        /// The input paths.
        inputs: Vec<PathBuf>,
    },
}

/// Why `shard` refuses a scene's tables: its measured time offset.
#[derive(Debug, Clone, PartialEq, Error)]
#[error(
    "scene `{scene}` ({path}): the camera–robot time offset measured from the data is {measured_ms:+.1} ± \
     {sigma_ms:.1} ms, and {applied_ms:+.1} ms is applied to camera `{camera}`; the {residual_ms:+.1} ms left would \
     misplace its geometric pairs and match tables by about {error_px:.1} px, more than \
     check.max_offset_error_px = {max_px} px: they are not built. Apply the measured offset with \
     --auto-time-offset, or set it with --time-offset-ms {camera}={measured_ms:.1}; --max-offset-error-px raises \
     the limit and --no-geometry-check skips the check (preprocess doctor reports it){note}"
)]
pub struct OffsetRefusal {
    /// What the estimate rests on, when the motion leaves something unchecked ("" or "; note: …").
    pub note: String,
    /// The scene.
    pub scene: String,
    /// Its first file.
    pub path: PathBuf,
    /// The camera.
    pub camera: String,
    /// The measured offset, ms.
    pub measured_ms: f64,
    /// Its uncertainty, ms.
    pub sigma_ms: f64,
    /// The offset applied, ms.
    pub applied_ms: f64,
    /// Measured minus applied, ms.
    pub residual_ms: f64,
    /// The image error of the residual, px.
    pub error_px: f64,
    /// The limit, px.
    pub max_px: f64,
}

/// Why `shard` refuses a scene's tables: its measured hand-eye error.
#[derive(Debug, Clone, PartialEq, Error)]
#[error(
    "scene `{scene}` ({path}): the hand-eye calibration (flange → camera) is off by {mm:.2} ± {sigma_mm:.2} mm and \
     {deg:.3} ± {sigma_deg:.3}° as measured from the data, which would misplace its geometric pairs and match \
     tables by about {error_px:.1} px, more than check.max_hand_eye_error_px = {max_px} px: they are not built. \
     Calibrate the camera again (preprocess doctor reports the correction); --max-hand-eye-error-px raises the \
     limit and --no-geometry-check skips the check"
)]
pub struct HandEyeRefusal {
    /// The scene.
    pub scene: String,
    /// Its first file.
    pub path: PathBuf,
    /// The correction's size, mm.
    pub mm: f64,
    /// Its uncertainty, mm.
    pub sigma_mm: f64,
    /// The correction's angle, degrees.
    pub deg: f64,
    /// Its uncertainty, degrees.
    pub sigma_deg: f64,
    /// The image error, px.
    pub error_px: f64,
    /// The limit, px.
    pub max_px: f64,
}
