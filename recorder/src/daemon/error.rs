//! How the recorder fails to start or act.

use thiserror::Error;

/// The recorder could not start or act.
#[derive(Debug, Error)]
pub enum RecorderError {
    /// Zenoh session or declaration failed.
    #[error("zenoh: {what}: {reason}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's message.
        reason: String,
    },
    /// Recovering a file left by a crash failed.
    #[error("recovering {path}: {source}")]
    Recover {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: crate::recover::RecoverError,
    },
    /// A bad scene request.
    #[error("scene request: {reason}")]
    BadRequest {
        /// What is wrong.
        reason: String,
    },
    /// The writer thread is gone.
    #[error("the writer thread stopped: {reason}")]
    WriterGone {
        /// Why.
        reason: String,
    },
    /// The upload (`[upload]`) cannot start.
    #[error(transparent)]
    Upload(#[from] crate::upload::UploadError),
    /// The live view is on in the settings, but this build has no server.
    #[error("the live view (`--live` / `[live] enabled`) needs a recorder built with the `live` feature: cargo install --path recorder --features live")]
    LiveUnavailable,
    /// The live view did not start.
    #[cfg(feature = "live")]
    #[error(transparent)]
    Live(#[from] crate::live::server::LiveError),
}
