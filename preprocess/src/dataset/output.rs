//! One output file: written under a temporary name, hashed and counted as
//! it goes, synced, then renamed into place; its manifest entry comes back.
//!
//! A large file (a shard: hundreds of MB) is written back to disk while it
//! is being written: every [`WRITEBACK_EVERY`] bytes a helper thread of the
//! file calls `sync_data` on a clone of its handle, so the final `sync_all`
//! on the unit's worker finds little left to write and the worker goes on
//! computing instead of waiting for the disk (on the 2-core VM a shard's
//! final sync held its worker for a large part of a second). An error of a
//! helper's sync is kept and returned by [`OutputWriter::finish`]: the two
//! handles share one open file, so the kernel reports a writeback error to
//! only one of them.

use crate::error::PreprocessError;
use donkit_format::layout::temporary;
use donkit_format::manifest::OutputFile;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};

/// Bytes written between two requests for writeback ahead of the final sync.
pub const WRITEBACK_EVERY: u64 = 32 << 20;

/// A file's writeback helper: a thread that syncs the file's data when
/// asked, and stops at the first error, which it returns.
struct Writeback {
    /// A request (capacity 1: a request while one is waiting is dropped,
    /// the waiting one covers its bytes too).
    ask: SyncSender<()>,
    thread: std::thread::JoinHandle<std::io::Result<()>>,
}

impl Writeback {
    fn start(file: &std::fs::File) -> std::io::Result<Self> {
        let clone = file.try_clone()?;
        let (ask, requests) = sync_channel::<()>(1);
        let thread = std::thread::Builder::new().name("writeback".into()).spawn(move || {
            while requests.recv().is_ok() {
                clone.sync_data()?;
            }
            Ok(())
        })?;
        Ok(Self { ask, thread })
    }

    fn request(&self) {
        // Full: a request is still waiting. Disconnected: the helper stopped
        // at an error, which `finish` returns.
        match self.ask.try_send(()) {
            Ok(()) | Err(TrySendError::Full(()) | TrySendError::Disconnected(())) => {}
        }
    }

    /// Stop the helper (after its sync in progress) and return its error.
    fn finish(self) -> std::io::Result<()> {
        drop(self.ask);
        self.thread.join().map_err(|_| std::io::Error::other("the writeback thread panicked"))?
    }
}

/// An output file being written: `Write` hashes (blake3) and counts every
/// byte; [`finish`](Self::finish) makes it appear under its name.
pub struct OutputWriter {
    rel: String,
    tmp: PathBuf,
    path: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    hasher: blake3::Hasher,
    size: u64,
    /// `size` at the last writeback request.
    requested_at: u64,
    writeback: Option<Writeback>,
}

impl OutputWriter {
    /// Start `out/rel` (under its temporary name; directories made).
    pub fn create(out: &Path, rel: &str) -> Result<Self, PreprocessError> {
        let path = out.join(rel);
        let tmp = temporary(&path);
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        let f = std::fs::File::create(&tmp).map_err(err)?;
        Ok(Self {
            rel: rel.to_owned(),
            tmp,
            path,
            // Writes of at least this size bypass the buffer (no copy of
            // the large members); small ones are gathered.
            w: std::io::BufWriter::with_capacity(128 << 10, f),
            hasher: blake3::Hasher::new(),
            size: 0,
            requested_at: 0,
            writeback: None,
        })
    }

    /// The final path (for errors).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flush, sync and rename into place; the manifest entry.
    pub fn finish(self) -> Result<OutputFile, PreprocessError> {
        let err = |source| PreprocessError::Output { path: self.path.clone(), source };
        let f = self.w.into_inner().map_err(|e| err(e.into_error()))?;
        if let Some(wb) = self.writeback {
            wb.finish().map_err(err)?;
        }
        f.sync_all().map_err(err)?;
        drop(f);
        std::fs::rename(&self.tmp, &self.path).map_err(err)?;
        Ok(OutputFile { path: self.rel, size: self.size, blake3: self.hasher.finalize().to_hex().to_string() })
    }
}

impl Write for OutputWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.w.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.size += n as u64;
        if self.size - self.requested_at >= WRITEBACK_EVERY {
            self.requested_at = self.size;
            if self.writeback.is_none() {
                self.writeback = Some(Writeback::start(self.w.get_ref())?);
            }
            if let Some(wb) = &self.writeback {
                wb.request();
            }
        }
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.w.flush()
    }
}

/// Write `out/rel` with `fill` via a temporary name; the manifest entry.
pub fn write_output_with(
    out: &Path,
    rel: &str,
    fill: impl FnOnce(&mut OutputWriter) -> std::io::Result<()>,
) -> Result<OutputFile, PreprocessError> {
    let mut w = OutputWriter::create(out, rel)?;
    fill(&mut w).map_err(|source| PreprocessError::Output { path: w.path().to_owned(), source })?;
    w.finish()
}

/// Write `bytes` to `dir/rel` via a temporary name; returns the manifest entry.
pub fn write_atomic(dir: &Path, rel: &str, bytes: &[u8]) -> Result<OutputFile, PreprocessError> {
    use std::io::Write as _;
    write_output_with(dir, rel, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_past_the_writeback_size_appears_whole_and_hashed_and_nothing_before() {
        let dir = tempfile::tempdir().expect("temporary directory");
        // Two and a half writeback intervals, in uneven writes.
        let total = usize::try_from(WRITEBACK_EVERY * 5 / 2).expect("a test size");
        let block: Vec<u8> = (0..1_000_003u32).map(|i| i.wrapping_mul(2_654_435_761).to_be_bytes()[0]).collect();
        let mut w = OutputWriter::create(dir.path(), "shards/a.tar").expect("create");
        let mut expect = blake3::Hasher::new();
        let mut written = 0;
        while written < total {
            let n = block.len().min(total - written);
            w.write_all(&block[..n]).expect("write");
            expect.update(&block[..n]);
            written += n;
            assert!(!dir.path().join("shards/a.tar").exists(), "not under its name before `finish`");
        }
        assert!(w.writeback.is_some(), "the writeback helper started");
        let entry = w.finish().expect("finish");
        assert_eq!(entry.path, "shards/a.tar");
        assert_eq!(entry.size, total as u64);
        assert_eq!(entry.blake3, expect.finalize().to_hex().to_string());
        let back = std::fs::read(dir.path().join("shards/a.tar")).expect("read back");
        assert_eq!(blake3::hash(&back).to_hex().to_string(), entry.blake3);
        assert!(!temporary(&dir.path().join("shards/a.tar")).exists(), "no temporary left");
    }

    #[test]
    fn a_small_file_starts_no_helper() {
        let dir = tempfile::tempdir().expect("temporary directory");
        let mut w = OutputWriter::create(dir.path(), "folds.json").expect("create");
        w.write_all(b"{}").expect("write");
        assert!(w.writeback.is_none());
        assert_eq!(w.finish().expect("finish").size, 2);
    }
}
