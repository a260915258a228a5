//! `[upload]`: where finished files go, and how hard to try.

use serde::{Deserialize, Serialize};

/// The upload of finished files to object storage.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UploadSettings {
    /// The bucket prefix (`s3://bucket/recordings/cell-1`, `gs://…`,
    /// `az://…`); empty = no upload. Credentials, region and endpoint come
    /// from the standard environment and files (`AWS_*`, `~/.aws`), never
    /// from this file.
    pub url: String,
    /// Keep each file on disk after its upload is verified (false: delete
    /// it then, and only then).
    pub keep_local: bool,
    /// First wait after a failed upload, milliseconds (doubled per failure).
    pub retry_initial_ms: u64,
    /// Longest wait between attempts, milliseconds.
    pub retry_max_ms: u64,
    /// Bytes of files waiting for upload that the disk is meant to hold
    /// (0 = no budget): a warning at 80 %, and in the status, before it
    /// is reached. Recording never stops for it.
    pub pending_budget_bytes: u64,
    /// At shutdown, wait this long for pending uploads, seconds; what is
    /// left is uploaded at the next start.
    pub drain_timeout_s: u64,
}

impl Default for UploadSettings {
    fn default() -> Self {
        Self {
            url: String::new(),
            keep_local: true,
            retry_initial_ms: 500,
            retry_max_ms: 30_000,
            pending_budget_bytes: 0,
            drain_timeout_s: 30,
        }
    }
}

impl UploadSettings {
    /// True when an upload URL is set.
    #[must_use]
    pub fn enabled(&self) -> bool {
        !self.url.is_empty()
    }

    /// Check the values (the key and the reason on error).
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !self.enabled() {
            return Ok(());
        }
        match donkit_storage::Location::parse(&self.url) {
            Ok(donkit_storage::Location::Remote(_)) => {}
            Ok(donkit_storage::Location::Local(_)) => {
                return Err(("upload.url", format!("`{}` is not an object-store URL (s3://, gs://, az://)", self.url)))
            }
            Err(e) => return Err(("upload.url", e.to_string())),
        }
        if self.retry_initial_ms == 0 || self.retry_max_ms < self.retry_initial_ms {
            return Err(("upload.retry_initial_ms", "want 0 < retry_initial_ms <= retry_max_ms".into()));
        }
        Ok(())
    }
}
