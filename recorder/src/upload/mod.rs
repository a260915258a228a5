//! The upload of finished files to object storage (`[upload]`): a thread
//! of its own that never touches the recording path. After a scene file
//! is renamed from `.part`, the writer only wakes this thread; the thread
//! uploads the oldest pending file (multipart), reads it back from the
//! store to check size and blake3, records it in the [`journal`] (synced),
//! and only then, with `keep_local = false`, deletes the local file. A
//! failure is retried with backoff, without end: the store may be away for
//! hours while the cell records. Pending means: a finished file in the
//! output directory that the journal does not list (or lists with other
//! bytes: a scene id recorded again), so a crash, a power cut or a
//! restart loses nothing and the uploads resume at start.

pub mod journal;
pub mod settings;

use crate::status::UploadStatus;
use donkit_schemas::meta::MCAP_EXTENSION;
use donkit_storage::{hash_local, Remote};
use journal::{Done, Journal};
use settings::UploadSettings;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

/// An upload that cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    /// The URL or the store's settings.
    #[error(transparent)]
    Storage(#[from] donkit_storage::StorageError),
    /// The journal cannot be read.
    #[error("{}: cannot read the upload journal", path.display())]
    Journal {
        /// The journal.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The thread cannot be started.
    #[error("cannot start the upload thread")]
    Thread(#[source] std::io::Error),
}

struct State {
    stop: Option<Instant>,
    kicked: bool,
    status: UploadStatus,
}

struct Inner {
    dir: PathBuf,
    settings: UploadSettings,
    remote: Remote,
    state: Mutex<State>,
    wake: Condvar,
}

impl Inner {
    fn state(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Sleep until woken, stopped, or `d` has passed; true when stopping is due.
    fn wait(&self, d: Duration) -> bool {
        let st = self.state();
        let d = st.stop.map_or(d, |deadline| d.min(deadline.saturating_duration_since(Instant::now())));
        let (mut st, _) =
            self.wake.wait_timeout_while(st, d, |s| !s.kicked).unwrap_or_else(std::sync::PoisonError::into_inner);
        st.kicked = false;
        st.stop.is_some_and(|deadline| Instant::now() >= deadline)
    }
}

/// The upload thread of one output directory.
pub struct Uploader {
    inner: Arc<Inner>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

/// A file waiting for upload.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Pending {
    path: PathBuf,
    name: String,
    size: u64,
    modified: SystemTime,
}

impl Uploader {
    /// Start uploading the finished files of `dir` to `settings.url`: those
    /// already there and not in the journal first (oldest first), then
    /// each new one.
    pub fn start(dir: &Path, settings: &UploadSettings) -> Result<Self, UploadError> {
        let remote = match donkit_storage::Location::parse(&settings.url)? {
            donkit_storage::Location::Remote(r) => r,
            donkit_storage::Location::Local(_) => {
                return Err(donkit_storage::StorageError::BadUrl {
                    url: settings.url.clone(),
                    reason: "an upload needs an object-store URL (s3://, gs://, az://)".into(),
                }
                .into())
            }
        };
        let journal =
            Journal::open(dir).map_err(|source| UploadError::Journal { path: dir.join(journal::JOURNAL), source })?;
        let status = UploadStatus {
            url: remote.url(""),
            keep_local: settings.keep_local,
            budget_bytes: settings.pending_budget_bytes,
            ..UploadStatus::default()
        };
        let inner = Arc::new(Inner {
            dir: dir.to_owned(),
            settings: settings.clone(),
            remote,
            state: Mutex::new(State { stop: None, kicked: false, status }),
            wake: Condvar::new(),
        });
        let me = Arc::clone(&inner);
        let thread = std::thread::Builder::new()
            .name("recorder-upload".into())
            .spawn(move || upload_loop(&me, journal))
            .map_err(UploadError::Thread)?;
        Ok(Self { inner, thread: Mutex::new(Some(thread)) })
    }

    /// A file was finished: look for work now (never blocks on the upload).
    pub fn kick(&self) {
        self.inner.state().kicked = true;
        self.inner.wake.notify_all();
    }

    /// The status: pending files and bytes, the oldest pending file, what
    /// was uploaded, the last failure.
    #[must_use]
    pub fn status(&self) -> UploadStatus {
        self.inner.state().status.clone()
    }

    /// Stop: wait up to `drain_timeout_s` for the pending uploads (an
    /// upload under way finishes first), then end the thread. What is left
    /// stays pending for the next start.
    pub fn stop(&self) -> UploadStatus {
        let deadline = Instant::now() + Duration::from_secs(self.inner.settings.drain_timeout_s);
        {
            let mut st = self.inner.state();
            st.stop = Some(deadline);
            st.kicked = true;
        }
        self.inner.wake.notify_all();
        let handle = self.thread.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take();
        if let Some(t) = handle {
            let _ = t.join();
        }
        self.status()
    }
}

impl Drop for Uploader {
    fn drop(&mut self) {
        let running = self.thread.lock().is_ok_and(|t| t.is_some());
        if running {
            // No drain: the process is going away; pending files stay pending.
            let mut st = self.inner.state();
            st.stop = Some(Instant::now());
            st.kicked = true;
            drop(st);
            self.inner.wake.notify_all();
        }
    }
}

/// The finished files of `dir` that the journal does not list (or lists
/// with another size), oldest first; with `keep_local = false`, files the
/// journal lists as verified are deleted here (a crash came between the
/// journal and the delete).
fn pending(inner: &Inner, journal: &Journal, confirmed: &mut HashMap<String, u64>) -> Vec<Pending> {
    let Ok(rd) = std::fs::read_dir(&inner.dir) else { return Vec::new() };
    let mut out = Vec::new();
    for e in rd.flatten() {
        let path = e.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()).map(str::to_owned) else { continue };
        if path.extension().is_none_or(|x| x != MCAP_EXTENSION) {
            continue;
        }
        let Ok(md) = e.metadata() else { continue };
        if !md.is_file() {
            continue;
        }
        let modified = md.modified().unwrap_or(SystemTime::UNIX_EPOCH);
        if journal.done(&name).is_some_and(|d| is_uploaded(d, &path, &name, md.len(), modified, confirmed)) {
            if !inner.settings.keep_local {
                remove_uploaded(&path);
            }
            continue;
        }
        out.push(Pending { path, name, size: md.len(), modified });
    }
    out.sort_by(|a, b| a.modified.cmp(&b.modified).then_with(|| a.name.cmp(&b.name)));
    out
}

fn remove_uploaded(path: &Path) {
    match std::fs::remove_file(path) {
        Ok(()) => tracing::info!(file = %path.display(), "uploaded and verified; deleted locally"),
        Err(e) => tracing::warn!(file = %path.display(), error = %e, "uploaded and verified, but cannot delete"),
    }
}

/// Upload one file and read it back: its size and blake3 in the store.
fn unix_ns(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Whether the file is the one the journal lists: the same size and
/// modification time, or else the same bytes (hashed once per file and
/// time, remembered in `confirmed`). A file recorded again under the name
/// of an uploaded one is pending.
fn is_uploaded(
    d: &Done,
    path: &Path,
    name: &str,
    size: u64,
    modified: SystemTime,
    confirmed: &mut HashMap<String, u64>,
) -> bool {
    let modified_ns = unix_ns(modified);
    if d.size != size {
        return false;
    }
    if d.modified_ns == Some(modified_ns) || confirmed.get(name) == Some(&modified_ns) {
        return true;
    }
    match hash_local(path) {
        Ok((_, blake3)) if blake3 == d.blake3 => {
            confirmed.insert(name.to_owned(), modified_ns);
            true
        }
        Ok(_) => {
            tracing::info!(file = %name, "a file under the name of an uploaded one, with other bytes: pending");
            false
        }
        // Unreadable now: pending (the upload reports the error).
        Err(_) => false,
    }
}

fn upload_one(remote: &Remote, p: &Pending) -> Result<Done, donkit_storage::StorageError> {
    let t = remote.upload_file(&p.path, &p.name)?;
    remote.verify(&p.name, &t)?;
    Ok(Done { size: t.size, blake3: t.blake3, modified_ns: Some(unix_ns(p.modified)) })
}

fn note_pending(inner: &Inner, list: &[Pending], warned: &mut bool) {
    let bytes: u64 = list.iter().map(|p| p.size).sum();
    let budget = inner.settings.pending_budget_bytes;
    let warn = budget > 0 && bytes.saturating_mul(5) >= budget.saturating_mul(4);
    if warn && !*warned {
        tracing::warn!(
            pending_bytes = bytes,
            budget_bytes = budget,
            url = %inner.remote.url(""),
            "files waiting for upload near the disk budget (80 %): is the store reachable?"
        );
    }
    *warned = warn;
    let mut st = inner.state();
    let s = &mut st.status;
    s.pending_files = list.len();
    s.pending_bytes = bytes;
    s.oldest_pending = list.first().map(|p| p.name.clone());
    s.oldest_pending_age_s = list.first().and_then(|p| p.modified.elapsed().ok()).map_or(0.0, |d| d.as_secs_f64());
    s.budget_warning = warn;
}

fn upload_loop(inner: &Inner, mut journal: Journal) {
    let mut backoff = Duration::from_millis(inner.settings.retry_initial_ms);
    let max = Duration::from_millis(inner.settings.retry_max_ms);
    let mut warned = false;
    let mut confirmed = HashMap::new();
    loop {
        let list = pending(inner, &journal, &mut confirmed);
        note_pending(inner, &list, &mut warned);
        let Some(next) = list.first() else {
            if inner.state().stop.is_some() || inner.wait(Duration::from_secs(1)) {
                return;
            }
            continue;
        };
        let began = Instant::now();
        inner.state().status.uploading = Some(next.name.clone());
        let result = upload_one(&inner.remote, next);
        {
            let mut st = inner.state();
            st.status.uploading = None;
            st.status.busy_s += began.elapsed().as_secs_f64();
        }
        match result {
            Ok(done) => {
                if let Err(e) = journal.record(&next.name, done.clone()) {
                    // Not recorded: the file stays and is uploaded again later.
                    tracing::error!(error = %e, file = %next.name, "cannot write the upload journal");
                    let mut st = inner.state();
                    st.status.failures += 1;
                    st.status.last_error = Some(format!("{}: writing the upload journal: {e}", next.name));
                    drop(st);
                    if inner.wait(backoff) {
                        return;
                    }
                    continue;
                }
                let secs = began.elapsed().as_secs_f64();
                tracing::info!(file = %next.name, bytes = done.size, secs, url = %inner.remote.url(&next.name), "uploaded and verified");
                if !inner.settings.keep_local {
                    remove_uploaded(&next.path);
                }
                let mut st = inner.state();
                st.status.uploaded_files += 1;
                st.status.uploaded_bytes += done.size;
                st.status.uploaded.push(next.name.clone());
                if st.status.uploaded.len() > 32 {
                    st.status.uploaded.remove(0);
                }
                backoff = Duration::from_millis(inner.settings.retry_initial_ms);
            }
            Err(e) => {
                tracing::warn!(file = %next.name, error = %donkit_storage::error_chain(&e), retry_in_ms = backoff.as_millis(), "upload failed; the file stays and is retried");
                {
                    let mut st = inner.state();
                    st.status.failures += 1;
                    st.status.last_error = Some(donkit_storage::error_chain(&e));
                }
                if inner.wait(backoff) {
                    return;
                }
                backoff = (backoff * 2).min(max);
            }
        }
        if inner.state().stop.is_some_and(|d| Instant::now() >= d) {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file recorded again under an uploaded one's name, with the same
    /// size, is pending; the same bytes are taken as uploaded (hashed once).
    #[test]
    fn a_name_recorded_again_with_other_bytes_is_pending() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("seq-a_000.mcap");
        std::fs::write(&path, b"first recording").unwrap();
        let (size, blake3) = hash_local(&path).unwrap();
        let modified = std::fs::metadata(&path).unwrap().modified().unwrap();
        let mut confirmed = HashMap::new();
        // A journal line of its own time: no hashing needed.
        let listed = Done { size, blake3: blake3.clone(), modified_ns: Some(unix_ns(modified)) };
        assert!(is_uploaded(&listed, &path, "seq-a_000.mcap", size, modified, &mut confirmed));
        assert!(confirmed.is_empty());
        // An old journal line (no time): hashed once, then remembered.
        let old = Done { size, blake3, modified_ns: None };
        assert!(is_uploaded(&old, &path, "seq-a_000.mcap", size, modified, &mut confirmed));
        assert_eq!(confirmed.get("seq-a_000.mcap"), Some(&unix_ns(modified)));
        // The same name, the same size, other bytes, a later time.
        std::fs::write(&path, b"again recording").unwrap();
        let later = modified + Duration::from_secs(2);
        std::fs::File::options().write(true).open(&path).unwrap().set_modified(later).unwrap();
        assert!(!is_uploaded(&listed, &path, "seq-a_000.mcap", size, later, &mut confirmed));
        assert!(!is_uploaded(&old, &path, "seq-a_000.mcap", size, later, &mut confirmed));
        // Another size: pending without a look at the bytes.
        assert!(!is_uploaded(&listed, &path, "seq-a_000.mcap", size + 1, modified, &mut confirmed));
    }
}
