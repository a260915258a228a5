//! The upload journal: one line per file whose upload was verified,
//! appended and synced before the local file may be deleted. A file in the
//! output directory that the journal does not list is pending, whatever
//! happened before (a crash, a power cut, a journal lost: uploads are
//! idempotent, the same bytes to the same name).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The journal's file name in the output directory.
pub const JOURNAL: &str = ".donkit-upload.journal";

/// One verified upload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Done {
    /// Size in bytes.
    pub size: u64,
    /// blake3 of the bytes, hex.
    pub blake3: String,
}

/// The journal of one output directory.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    done: BTreeMap<String, Done>,
}

impl Journal {
    /// Read the journal of `dir` (none yet: empty). A torn last line (a
    /// crash during an append) is ignored: that file is pending again.
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        let path = dir.join(JOURNAL);
        let text = match std::fs::read(&path) {
            Ok(b) => String::from_utf8_lossy(&b).into_owned(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(e),
        };
        let mut done = BTreeMap::new();
        for line in text.lines() {
            let f: Vec<&str> = line.split(' ').collect();
            if let ["done", name, size, blake3] = f[..] {
                if let Ok(size) = size.parse() {
                    if blake3.len() == 64 {
                        done.insert(name.to_owned(), Done { size, blake3: blake3.to_owned() });
                    }
                }
            }
        }
        Ok(Self { path, done })
    }

    /// The file's verified upload, if the journal has one.
    #[must_use]
    pub fn done(&self, name: &str) -> Option<&Done> {
        self.done.get(name)
    }

    /// Record a verified upload: appended and synced before this returns.
    pub fn record(&mut self, name: &str, d: Done) -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&self.path)?;
        writeln!(f, "done {name} {} {}", d.size, d.blake3)?;
        f.sync_all()?;
        self.done.insert(name.to_owned(), d);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_was_recorded_reads_back_and_a_torn_line_is_pending() {
        let dir = tempfile::tempdir().unwrap();
        let mut j = Journal::open(dir.path()).unwrap();
        let h = "a".repeat(64);
        j.record("scene_a_000.mcap", Done { size: 10, blake3: h.clone() }).unwrap();
        let mut f = std::fs::OpenOptions::new().append(true).open(dir.path().join(JOURNAL)).unwrap();
        write!(f, "done scene_b_000.mcap 12 {}", &h[..30]).unwrap();
        let j = Journal::open(dir.path()).unwrap();
        assert_eq!(j.done("scene_a_000.mcap"), Some(&Done { size: 10, blake3: h }));
        assert_eq!(j.done("scene_b_000.mcap"), None, "a torn line: pending again");
    }
}
