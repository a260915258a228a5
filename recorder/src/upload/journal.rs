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

/// The file names the journal of `dir` lists (none when it has no journal
/// or cannot be read).
#[must_use]
pub fn listed_names(dir: &Path) -> Vec<String> {
    Journal::open(dir).map(|j| j.done.into_keys().collect()).unwrap_or_default()
}

/// One verified upload.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Done {
    /// Size in bytes.
    pub size: u64,
    /// blake3 of the bytes, hex.
    pub blake3: String,
    /// The file's modification time when it was read for the upload (ns
    /// since the Unix epoch); a file of that name with another time is
    /// hashed again before it is taken as uploaded (a scene id recorded
    /// again writes a new file under the old name). None in the lines of
    /// journals written before it was kept.
    pub modified_ns: Option<u64>,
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
            let (name, size, blake3, modified) = match f[..] {
                ["done", name, size, blake3] => (name, size, blake3, None),
                ["done", name, size, blake3, modified] => match modified.parse() {
                    Ok(m) => (name, size, blake3, Some(m)),
                    Err(_) => continue,
                },
                _ => continue,
            };
            if let Ok(size) = size.parse() {
                if blake3.len() == 64 {
                    done.insert(name.to_owned(), Done { size, blake3: blake3.to_owned(), modified_ns: modified });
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
        match d.modified_ns {
            Some(m) => writeln!(f, "done {name} {} {} {m}", d.size, d.blake3)?,
            None => writeln!(f, "done {name} {} {}", d.size, d.blake3)?,
        }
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
        let a = Done { size: 10, blake3: h.clone(), modified_ns: Some(1_766_000_000_123_456_789) };
        j.record("scene_a_000.mcap", a.clone()).unwrap();
        let mut f = std::fs::OpenOptions::new().append(true).open(dir.path().join(JOURNAL)).unwrap();
        // A line of a journal from before the modification time was kept.
        writeln!(f, "done scene_c_000.mcap 11 {h}").unwrap();
        write!(f, "done scene_b_000.mcap 12 {}", &h[..30]).unwrap();
        let j = Journal::open(dir.path()).unwrap();
        assert_eq!(j.done("scene_a_000.mcap"), Some(&a));
        assert_eq!(j.done("scene_c_000.mcap"), Some(&Done { size: 11, blake3: h.clone(), modified_ns: None }));
        assert_eq!(j.done("scene_b_000.mcap"), None, "a torn line: pending again");
    }
}
