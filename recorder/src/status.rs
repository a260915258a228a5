//! The recorder's status: counts per topic, queue depth, the open file,
//! errors. Published as JSON on `<prefix>/@recorder/<name>/status` and
//! answered to queries there and on the control key.

use serde::Serialize;
use std::collections::BTreeMap;

/// Counters of one topic.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct TopicStats {
    /// Samples received.
    pub received: u64,
    /// Messages written to a file.
    pub recorded: u64,
    /// Rejected, by reason label (`invalid`, `undecodable`, `timestamp`, …).
    pub rejected: BTreeMap<String, u64>,
    /// Dropped because the queue was full (drop policy or small reserve exhausted).
    pub dropped: u64,
    /// Exact duplicate stills skipped.
    pub duplicates: u64,
    /// Received while no scene was recording.
    pub idle: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// Samples lost upstream (gaps in the attachment sequence numbers).
    pub upstream_missed: u64,
    /// Messages whose timestamp went backwards on this stream.
    pub backwards: u64,
    /// Lost to a write error (disk full).
    pub write_failed: u64,
}

/// The scene being recorded.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SceneStatus {
    /// Scene id.
    pub id: String,
    /// `sequence` or `stills`.
    pub kind: String,
    /// Current part.
    pub part: u32,
    /// The file being written (`.part`).
    pub file: String,
    /// Messages in the current file.
    pub messages: u64,
}

/// The queue between subscriber and writer.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct QueueStatus {
    /// Items queued.
    pub items: usize,
    /// Bytes queued.
    pub bytes: u64,
    /// Highest bytes queued so far.
    pub peak_bytes: u64,
    /// Capacity in bytes (without the small-message reserve).
    pub capacity_bytes: u64,
}

/// The upload of finished files (`[upload]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct UploadStatus {
    /// The bucket prefix.
    pub url: String,
    /// Files stay on disk after their upload is verified.
    pub keep_local: bool,
    /// Finished files not yet uploaded and verified.
    pub pending_files: usize,
    /// Their bytes.
    pub pending_bytes: u64,
    /// The oldest of them (the next to go).
    pub oldest_pending: Option<String>,
    /// The file being uploaded now.
    pub uploading: Option<String>,
    /// Its age, seconds since it was finished.
    pub oldest_pending_age_s: f64,
    /// Files uploaded and verified since start.
    pub uploaded_files: u64,
    /// Their bytes.
    pub uploaded_bytes: u64,
    /// The last of them (at most 32).
    pub uploaded: Vec<String>,
    /// Seconds spent uploading and reading back (the uploader's rate is
    /// `uploaded_bytes / busy_s`).
    pub busy_s: f64,
    /// Failed attempts since start (each retried).
    pub failures: u64,
    /// The last failure, with the store's reason.
    pub last_error: Option<String>,
    /// The disk budget for pending files (0: none).
    pub budget_bytes: u64,
    /// Pending bytes are at 80 % of the budget or more.
    pub budget_warning: bool,
}

/// Everything the recorder reports.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Status {
    /// Recorder name.
    pub name: String,
    /// `idle`, `recording` or `error`.
    pub state: String,
    /// The scene being recorded.
    pub scene: Option<SceneStatus>,
    /// Per-topic counters.
    pub topics: BTreeMap<String, TopicStats>,
    /// Queue depth.
    pub queue: QueueStatus,
    /// Files finished since start.
    pub files: Vec<String>,
    /// Files recovered at start-up.
    pub recovered: Vec<String>,
    /// The last error, if any.
    pub last_error: Option<String>,
    /// Discovered ROS 2 topics that are not recorded, with the reason (a
    /// type without a message definition, typically `/rosout` without
    /// `msg_path`). Not errors: the rest of the cell records.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub not_recorded: BTreeMap<String, String>,
    /// Number of errors.
    pub errors: u64,
    /// Messages per second written over the last status interval.
    pub messages_per_s: f64,
    /// Payload megabytes per second written over the last status interval.
    pub mb_per_s: f64,
    /// The live view, when it is on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<crate::live::LiveStatus>,
    /// The upload of finished files, when `[upload]` is on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub upload: Option<UploadStatus>,
    /// The zenoh config's access control is on.
    pub access_control: bool,
    /// Messages the access-control policy dropped on their way in since
    /// start: by the sender's certificate common name (`zid:<id>` without
    /// one), then by kind (`put`, `query`, `declare`, …).
    pub access_denied: BTreeMap<String, BTreeMap<String, u64>>,
}

impl Status {
    /// Counters of `topic`, created on first use.
    pub fn topic(&mut self, topic: &str) -> &mut TopicStats {
        if !self.topics.contains_key(topic) {
            self.topics.insert(topic.to_owned(), TopicStats::default());
        }
        self.topics.get_mut(topic).expect("inserted above")
    }

    /// Sum of a counter over topics.
    #[must_use]
    pub fn total(&self, f: impl Fn(&TopicStats) -> u64) -> u64 {
        self.topics.values().map(f).sum()
    }
}
