//! Recorder settings (a TOML file; every key has a default).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// What to do when the disk cannot keep up and the queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OverflowPolicy {
    /// Block the Zenoh callback (back-pressure to the publishers that use
    /// congestion control *block*). Small messages never block: they use a
    /// reserve and are dropped with counts only if that is full too.
    Block,
    /// Drop the message and count it per topic.
    Drop,
}

/// MCAP chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// LZ4 frame (fast; the default).
    Lz4,
    /// Zstandard.
    Zstd,
    /// None.
    None,
}

impl Compression {
    /// The mcap crate's value.
    #[must_use]
    pub fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Self::Lz4 => Some(mcap::Compression::Lz4),
            Self::Zstd => Some(mcap::Compression::Zstd),
            Self::None => None,
        }
    }
}

/// All settings of a recorder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Name of this recorder (its control keys are `<prefix>/@recorder/<name>/…`).
    pub name: String,
    /// Key-expression prefix of the cell.
    pub prefix: String,
    /// Key expressions to record; empty = everything under the prefix (`<prefix>/**`).
    pub subscribe: Vec<String>,
    /// Directory for recordings.
    pub output_dir: PathBuf,
    /// A standard zenoh json5 config file (router, peers, TLS, access control).
    pub zenoh_config: Option<PathBuf>,
    /// Chunk compression.
    pub compression: Compression,
    /// Threads that compress chunks (in parallel with the writer).
    pub compression_threads: usize,
    /// LZ4 fast acceleration (1 = LZ4's default; higher trades ratio for speed).
    pub lz4_acceleration: u32,
    /// Close and write out the open chunk at least this often (bounds the
    /// loss of a crash of the process), milliseconds.
    pub flush_interval_ms: u64,
    /// fsync the file at least this often (bounds the loss of a power cut), milliseconds.
    pub fsync_interval_ms: u64,
    /// Largest uncompressed chunk, bytes (bounds memory).
    pub chunk_size_bytes: u64,
    /// Start a new part when a file reaches this size, bytes (0 = never).
    pub split_size_bytes: u64,
    /// Start a new part after this long, seconds (0 = never).
    pub split_duration_s: u64,
    /// Queue between the subscriber and the writer, bytes.
    pub queue_bytes: u64,
    /// Extra queue for small messages (≤ `small_message_bytes`) so that a
    /// slow disk never blocks high-rate streams such as the robot pose, bytes.
    pub small_reserve_bytes: u64,
    /// Messages at most this large count as small, bytes.
    pub small_message_bytes: u64,
    /// Behaviour when the queue is full.
    pub overflow: OverflowPolicy,
    /// Per-topic clock offset added to the message's own timestamp
    /// (sensor and robot clocks may differ), nanoseconds.
    pub clock_offset_ns: BTreeMap<String, i64>,
    /// A message stamped further than this ahead of the receive time is
    /// rejected as an impossible timestamp, seconds.
    pub max_future_s: u64,
    /// In `stills` scenes, skip images whose pixels exactly repeat an
    /// earlier image of the same topic.
    pub dedupe_stills: bool,
    /// Publish the status on `<prefix>/@recorder/<name>/status` this often, milliseconds (0 = never).
    pub status_interval_ms: u64,
    /// ROS 2 sources (rmw_zenoh, zenoh-bridge-ros2dds) and message definitions.
    pub ros2: crate::ros2::Ros2Settings,
    /// The live view in Foxglove (`--live ADDR`; needs the `live` cargo feature).
    pub live: crate::live::settings::LiveSettings,
    /// Upload of finished files to object storage.
    pub upload: crate::upload::settings::UploadSettings,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            name: "recorder".into(),
            prefix: donkit_schemas::topics::DEFAULT_PREFIX.into(),
            subscribe: Vec::new(),
            output_dir: PathBuf::from("recordings"),
            zenoh_config: None,
            compression: Compression::Lz4,
            lz4_acceleration: 1,
            compression_threads: 2,
            flush_interval_ms: 1000,
            fsync_interval_ms: 10_000,
            chunk_size_bytes: 8 << 20,
            split_size_bytes: 4 << 30,
            split_duration_s: 3600,
            queue_bytes: 100 << 20,
            small_reserve_bytes: 8 << 20,
            small_message_bytes: 64 << 10,
            overflow: OverflowPolicy::Block,
            clock_offset_ns: BTreeMap::new(),
            max_future_s: 600,
            dedupe_stills: true,
            status_interval_ms: 1000,
            ros2: crate::ros2::Ros2Settings::default(),
            live: crate::live::settings::LiveSettings::default(),
            upload: crate::upload::settings::UploadSettings::default(),
        }
    }
}

/// A config file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not valid TOML for these settings.
    #[error("{path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The error (with line and column).
        source: toml::de::Error,
    },
    /// A value out of range.
    #[error("setting `{key}`: {reason}")]
    Invalid {
        /// The key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
}

impl RecorderConfig {
    /// Read a TOML file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.into(), source })?;
        let cfg: Self = toml::from_str(&text).map_err(|source| ConfigError::Parse { path: path.into(), source })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Check ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, reason: &str| Err(ConfigError::Invalid { key, reason: reason.into() });
        if self.flush_interval_ms == 0 {
            return bad("flush_interval_ms", "must be > 0");
        }
        if self.queue_bytes < self.small_message_bytes {
            return bad("queue_bytes", "must be at least small_message_bytes");
        }
        if self.chunk_size_bytes == 0 {
            return bad("chunk_size_bytes", "must be > 0");
        }
        if donkit_schemas::meta::SceneId::parse(&self.name).is_err() {
            return bad("name", "must be [A-Za-z0-9_-]{1,64}");
        }
        self.live.validate().map_err(|(key, reason)| ConfigError::Invalid { key, reason })?;
        self.upload.validate().map_err(|(key, reason)| ConfigError::Invalid { key, reason })?;
        for s in &self.ros2.source {
            for t in &s.topics {
                if t != "**" && !t.starts_with('/') {
                    return Err(ConfigError::Invalid {
                        key: "ros2.source.topics",
                        reason: format!("`{t}`: a ROS topic starts with `/` (or use `**` for all)"),
                    });
                }
            }
        }
        Ok(())
    }

    /// The key expressions to subscribe to.
    #[must_use]
    pub fn subscriptions(&self) -> Vec<String> {
        if self.subscribe.is_empty() {
            vec![donkit_schemas::topics::subscribe_all(&self.prefix)]
        } else {
            self.subscribe.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_toml() {
        let c: RecorderConfig = toml::from_str("name = \"r1\"\noverflow = \"drop\"\ncompression = \"zstd\"\n").unwrap();
        assert_eq!(c.name, "r1");
        assert_eq!(c.overflow, OverflowPolicy::Drop);
        assert_eq!(c.flush_interval_ms, 1000);
        assert_eq!(c.subscriptions(), vec!["cell/**".to_string()]);
        assert!(toml::from_str::<RecorderConfig>("nmae = 1").is_err(), "unknown keys are errors");
    }
}

#[cfg(test)]
mod example_tests {
    #[test]
    fn the_shipped_example_parses() {
        let text = include_str!("../dist/recorder.toml");
        let cfg: super::RecorderConfig = toml::from_str(text).unwrap();
        cfg.validate().unwrap();
        assert_eq!(cfg.output_dir, std::path::PathBuf::from("/var/lib/donkit/recordings"));
    }
}
