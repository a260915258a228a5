//! The one error type of the crate: what failed, on which URL or path.

use std::path::PathBuf;
use thiserror::Error;

/// A storage operation that failed, with the URL (or local path) it was on.
#[derive(Debug, Error)]
pub enum StorageError {
    /// The string is neither a local path nor a URL this crate serves.
    #[error("{url}: not a storage location: {reason}")]
    BadUrl {
        /// The string given.
        url: String,
        /// Why it was refused.
        reason: String,
    },
    /// The store could not be set up from the URL and the environment.
    #[error("{url}: cannot set up the object store")]
    Config {
        /// The URL.
        url: String,
        /// What the client said.
        #[source]
        source: Box<object_store::Error>,
    },
    /// No object under this name.
    #[error("{url}: no such object")]
    NotFound {
        /// The object's URL.
        url: String,
    },
    /// The store refused the credentials or the operation (wrong keys, a
    /// bucket that refuses writes, a policy).
    #[error("{url}: {op} refused by the store (check the credentials and the bucket's permissions)")]
    Denied {
        /// The object's URL.
        url: String,
        /// The operation (get, put, list, delete).
        op: &'static str,
        /// What the store said.
        #[source]
        source: Box<object_store::Error>,
    },
    /// The object changed (or was deleted and written again) while it was
    /// being read: its ETag is not the one the read started with.
    #[error("{url}: the object changed while it was read (ETag was {etag})")]
    Changed {
        /// The object's URL.
        url: String,
        /// The ETag the read started with.
        etag: String,
    },
    /// Any other failure of a request, after the client's retries.
    #[error("{url}: {op} failed")]
    Request {
        /// The object's (or prefix's) URL.
        url: String,
        /// The operation.
        op: &'static str,
        /// What the client said.
        #[source]
        source: Box<object_store::Error>,
    },
    /// The object's bytes are not what was sent or expected.
    #[error("{url}: {what}")]
    Mismatch {
        /// The object's URL.
        url: String,
        /// What differs.
        what: String,
    },
    /// A range outside the object.
    #[error("{url}: {len} bytes asked at {offset}, past the end of the {size}-byte object")]
    OutOfRange {
        /// The object's URL.
        url: String,
        /// First byte asked.
        offset: u64,
        /// Bytes asked.
        len: u64,
        /// The object's size.
        size: u64,
    },
    /// A local file of a transfer.
    #[error("{path}: {op}")]
    Local {
        /// The local path.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// Whether an error the client did not classify (a listing's, say) carries
/// an HTTP 401 or 403 somewhere in its chain. The client's status type is
/// not public, so its message is read: `non-2xx status code: 403 Forbidden`.
fn refused_status(e: &object_store::Error) -> bool {
    let mut cur: Option<&dyn std::error::Error> = Some(e);
    while let Some(err) = cur {
        let text = err.to_string();
        if text.contains("status code: 403") || text.contains("status code: 401") {
            return true;
        }
        cur = err.source();
    }
    false
}

impl StorageError {
    /// Map a client error of `op` on `url` to its kind.
    pub(crate) fn from_store(url: String, op: &'static str, source: object_store::Error) -> Self {
        match source {
            object_store::Error::NotFound { .. } => Self::NotFound { url },
            object_store::Error::PermissionDenied { .. } | object_store::Error::Unauthenticated { .. } => {
                Self::Denied { url, op, source: Box::new(source) }
            }
            source if refused_status(&source) => Self::Denied { url, op, source: Box::new(source) },
            source => Self::Request { url, op, source: Box::new(source) },
        }
    }

    /// True for a missing object.
    #[must_use]
    pub fn is_not_found(&self) -> bool {
        matches!(self, Self::NotFound { .. })
    }
}

/// An error and its causes on one line (`a: b: c`), for a binary's last
/// word, a status field or a Python exception. A cause whose text the line
/// already holds is not repeated: many errors print their source in their
/// own message (`{path}: {source}`) and keep it as their source too, which
/// anyhow's `{:#}` would print twice. The storage errors keep the store's
/// reason as their source.
#[must_use]
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let text = c.to_string();
        if !s.contains(&text) {
            s.push_str(": ");
            s.push_str(&text);
        }
        cur = c.source();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[derive(Debug, thiserror::Error)]
    #[error("reading {path}: {source}")]
    struct Prints {
        path: String,
        source: std::io::Error,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("scene {id}")]
    struct Chains {
        id: String,
        #[source]
        source: Prints,
    }

    #[test]
    fn each_cause_once_whether_printed_or_chained() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let printed = Prints { path: "a.mcap".into(), source: io() };
        assert_eq!(error_chain(&printed), "reading a.mcap: no such file");
        // anyhow's `{:#}` repeats it.
        let any = anyhow::Error::new(Prints { path: "a.mcap".into(), source: io() });
        assert_eq!(format!("{any:#}"), "reading a.mcap: no such file: no such file");
        assert_eq!(error_chain(any.as_ref()), "reading a.mcap: no such file");
        let chained = Chains { id: "seq-a".into(), source: printed };
        assert_eq!(error_chain(&chained), "scene seq-a: reading a.mcap: no such file");
        let context = anyhow::Error::new(chained).context("preprocess shard");
        assert_eq!(error_chain(context.as_ref()), "preprocess shard: scene seq-a: reading a.mcap: no such file");
    }
}
