//! A bounded local cache of one remote prefix's files.
//!
//! Layout under the cache's directory: `data/<rel>` holds the bytes (so
//! `data/` is the dataset's directory as a reader sees it), `meta/<rel>`
//! the size, blake3 and ETag they were fetched as. A file is fetched to a
//! temporary name and renamed, so processes sharing the cache (DataLoader
//! workers, ranks on one node) never see a partial file; the one that
//! renames last wins with the same bytes. Over the budget the least
//! recently used files go first; a file another process still has open
//! stays readable through its handle (POSIX unlink).

use crate::error::FetchError;
use donkit_storage::{Remote, Transfer};
use std::fs::File;
use std::path::{Path, PathBuf};

/// What a cached file must be to be served without fetching it again.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Expect {
    /// These bytes (a manifest's size and blake3): checked after the fetch.
    Content(Transfer),
    /// The object as the store holds it now (its size and ETag): for files
    /// no manifest vouches for, checked later by whoever reads them.
    Object {
        /// Size in bytes.
        size: u64,
        /// The store's ETag.
        etag: String,
    },
}

/// One remote prefix's cache directory.
#[derive(Debug, Clone)]
pub struct Cache {
    dir: PathBuf,
    budget_bytes: u64,
    /// The files the budget is for (the others are always kept).
    evictable: fn(&str) -> bool,
}

/// What a file's `meta/` record says.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Record {
    size: u64,
    blake3: String,
    etag: String,
}

impl Record {
    fn parse(text: &str) -> Option<Self> {
        let mut it = text.split_whitespace();
        let r = Self { size: it.next()?.parse().ok()?, blake3: it.next()?.to_owned(), etag: it.next()?.to_owned() };
        it.next().is_none().then_some(r)
    }

    fn satisfies(&self, expect: &Expect) -> bool {
        match expect {
            Expect::Content(t) => self.size == t.size && self.blake3 == t.blake3,
            Expect::Object { size, etag } => self.size == *size && self.etag == *etag,
        }
    }
}

/// The cache root when none is given: `$DONKIT_CACHE`, else
/// `$XDG_CACHE_HOME/donkit`, else `~/.cache/donkit`, else the system's
/// temporary directory's `donkit-cache`.
#[must_use]
pub fn default_root() -> PathBuf {
    let env = |k| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    env("DONKIT_CACHE")
        .or_else(|| env("XDG_CACHE_HOME").map(|d| d.join("donkit")))
        .or_else(|| env("HOME").map(|d| d.join(".cache").join("donkit")))
        .unwrap_or_else(|| std::env::temp_dir().join("donkit-cache"))
}

impl Cache {
    /// The cache of `remote` under `root` (a directory named by the
    /// prefix's URL, so two datasets never share files), holding at most
    /// `budget_bytes` of files not in use.
    #[must_use]
    pub fn new(root: &Path, remote: &Remote, budget_bytes: u64) -> Self {
        let url = remote.url("");
        let key = blake3::hash(url.as_bytes()).to_hex();
        Self { dir: root.join(&key.as_str()[..16]), budget_bytes, evictable: |_| true }
    }

    /// The budget applies only to the files `evictable` says yes to; the
    /// others are always kept (a dataset's manifest, index and tables).
    #[must_use]
    pub fn with_evictable(self, evictable: fn(&str) -> bool) -> Self {
        Self { evictable, ..self }
    }

    /// `data/`: the fetched files at their relative paths.
    #[must_use]
    pub fn data_dir(&self) -> PathBuf {
        self.dir.join("data")
    }

    fn meta_path(&self, rel: &str) -> PathBuf {
        self.dir.join("meta").join(rel)
    }

    fn cerr<'a>(path: &'a Path, op: &'static str) -> impl FnOnce(std::io::Error) -> FetchError + 'a {
        move |source| FetchError::Cache { path: path.to_owned(), op, source }
    }

    fn record(&self, rel: &str) -> Option<Record> {
        Record::parse(&std::fs::read_to_string(self.meta_path(rel)).ok()?)
    }

    /// `rel` of `remote` as an open local file: served from the cache when
    /// its record satisfies `expect`, else fetched (and, for
    /// [`Expect::Content`], its bytes checked). Returns the path too.
    pub fn fetch(&self, remote: &Remote, rel: &str, expect: &Expect) -> Result<(PathBuf, File), FetchError> {
        let path = self.data_dir().join(rel);
        let meta = self.meta_path(rel);
        // A file evicted by another process between the check and the open is
        // fetched again (twice at most: the second fetch opens what it wrote).
        for _ in 0..2 {
            if self.record(rel).is_some_and(|r| r.satisfies(expect)) {
                match File::open(&path) {
                    Ok(f) if f.metadata().is_ok_and(|m| m.len() == self.record(rel).map_or(u64::MAX, |r| r.size)) => {
                        touch(&meta);
                        return Ok((path, f));
                    }
                    Ok(_) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => return Err(Self::cerr(&path, "opening the cached file")(e)),
                }
            }
            let etag = remote.head(rel)?.etag.unwrap_or_default();
            let got = remote.download(rel, &path)?;
            if let Expect::Content(want) = expect {
                if got != *want {
                    let _ = std::fs::remove_file(&path);
                    return Err(donkit_storage::StorageError::Mismatch {
                        url: remote.url(rel),
                        what: format!(
                            "{} bytes with blake3 {} fetched, the manifest says {} bytes with blake3 {}",
                            got.size, got.blake3, want.size, want.blake3
                        ),
                    }
                    .into());
                }
            }
            let rec = format!("{} {} {}\n", got.size, got.blake3, if etag.is_empty() { "-" } else { &etag });
            write_atomic(&meta, rec.as_bytes())?;
            self.evict(rel)?;
            match File::open(&path) {
                Ok(f) => return Ok((path, f)),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(Self::cerr(&path, "opening the fetched file")(e)),
            }
        }
        Err(FetchError::Cache {
            path,
            op: "keeping the fetched file (another process evicts it: raise the cache budget)",
            source: std::io::ErrorKind::NotFound.into(),
        })
    }

    /// Write `bytes` as `rel`'s cached content (a file fetched by the caller,
    /// e.g. the manifest), recorded as `etag`.
    pub fn store(&self, rel: &str, bytes: &[u8], etag: &str) -> Result<PathBuf, FetchError> {
        let path = self.data_dir().join(rel);
        write_atomic(&path, bytes)?;
        let rec =
            format!("{} {} {}\n", bytes.len(), blake3::hash(bytes).to_hex(), if etag.is_empty() { "-" } else { etag });
        write_atomic(&self.meta_path(rel), rec.as_bytes())?;
        Ok(path)
    }

    /// Remove cached files not in `keep` (files the dataset no longer lists).
    pub fn retain(&self, keep: &std::collections::BTreeSet<String>) -> Result<(), FetchError> {
        for (rel, _, _) in self.entries()? {
            if !keep.contains(&rel) {
                self.remove(&rel);
            }
        }
        Ok(())
    }

    fn remove(&self, rel: &str) {
        let _ = std::fs::remove_file(self.meta_path(rel));
        let _ = std::fs::remove_file(self.data_dir().join(rel));
    }

    /// Every recorded file: (rel, size, last use).
    fn entries(&self) -> Result<Vec<(String, u64, std::time::SystemTime)>, FetchError> {
        let root = self.dir.join("meta");
        let mut out = Vec::new();
        let mut stack = vec![root.clone()];
        while let Some(dir) = stack.pop() {
            let rd = match std::fs::read_dir(&dir) {
                Ok(rd) => rd,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Err(Self::cerr(&dir, "listing the cache")(e)),
            };
            for entry in rd.flatten() {
                let p = entry.path();
                let Ok(md) = entry.metadata() else { continue };
                if md.is_dir() {
                    stack.push(p);
                    continue;
                }
                let Some(rel) = p.strip_prefix(&root).ok().and_then(|r| r.to_str()).map(|r| r.replace('\\', "/"))
                else {
                    continue;
                };
                if is_temporary(&rel) {
                    continue;
                }
                let Some(rec) = std::fs::read_to_string(&p).ok().as_deref().and_then(Record::parse) else { continue };
                out.push((rel, rec.size, md.modified().unwrap_or(std::time::UNIX_EPOCH)));
            }
        }
        Ok(out)
    }

    /// Bytes the cache holds now.
    pub fn held_bytes(&self) -> Result<u64, FetchError> {
        Ok(self.entries()?.iter().map(|e| e.1).sum())
    }

    /// Over the budget: drop the least recently used evictable files but
    /// `current`.
    fn evict(&self, current: &str) -> Result<(), FetchError> {
        let mut entries = self.entries()?;
        entries.retain(|e| (self.evictable)(&e.0));
        let mut held: u64 = entries.iter().map(|e| e.1).sum();
        if held <= self.budget_bytes {
            return Ok(());
        }
        entries.sort_by(|a, b| a.2.cmp(&b.2).then_with(|| a.0.cmp(&b.0)));
        for (rel, size, _) in entries {
            if held <= self.budget_bytes {
                break;
            }
            if rel != current {
                self.remove(&rel);
                held -= size;
            }
        }
        Ok(())
    }
}

/// A temporary file of a fetch in progress (`<name>.<pid>-<n>.part`).
pub(crate) fn is_temporary(name: &str) -> bool {
    name.rsplit_once('.').is_some_and(|(_, ext)| ext == "part")
}

/// Mark a record as used now (its mtime orders eviction).
fn touch(path: &Path) {
    if let Ok(f) = File::options().append(true).open(path) {
        let _ = f.set_modified(std::time::SystemTime::now());
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FetchError> {
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(Cache::cerr(dir, "creating the cache directory"))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}-{call}.part", std::process::id()));
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(Cache::cerr(&tmp, "writing the cache"))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Cache::cerr(path, "renaming into the cache")(e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_parse_and_match_what_they_recorded() {
        let r = Record::parse("12 abcd \"etag-1\"\n").expect("a record");
        assert_eq!(r, Record { size: 12, blake3: "abcd".into(), etag: "\"etag-1\"".into() });
        assert!(r.satisfies(&Expect::Content(Transfer { size: 12, blake3: "abcd".into() })));
        assert!(!r.satisfies(&Expect::Content(Transfer { size: 12, blake3: "abce".into() })));
        assert!(!r.satisfies(&Expect::Content(Transfer { size: 13, blake3: "abcd".into() })));
        assert!(r.satisfies(&Expect::Object { size: 12, etag: "\"etag-1\"".into() }));
        assert!(!r.satisfies(&Expect::Object { size: 12, etag: "\"etag-2\"".into() }));
        for bad in ["", "12 abcd", "x abcd e", "12 abcd e extra"] {
            assert_eq!(Record::parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn eviction_drops_the_least_recently_used_evictable_files_only() {
        let dir = tempfile::tempdir().unwrap();
        let remote = match donkit_storage::Location::parse("s3://lab/ds").unwrap() {
            donkit_storage::Location::Remote(r) => r,
            donkit_storage::Location::Local(_) => unreachable!(),
        };
        let cache = Cache::new(dir.path(), &remote, 250).with_evictable(|r| r.starts_with("shards/"));
        let t0 = std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000);
        for (i, rel) in ["manifest.json", "shards/a.tar", "shards/b.tar", "shards/c.tar"].iter().enumerate() {
            cache.store(rel, &[7u8; 100], "etag").unwrap();
            let f = File::options().append(true).open(cache.meta_path(rel)).unwrap();
            f.set_modified(t0 + std::time::Duration::from_secs(i as u64)).unwrap();
        }
        // b was used after c: a, then c, are the least recently used.
        touch(&cache.meta_path("shards/b.tar"));
        cache.evict("shards/b.tar").unwrap();
        let held: Vec<String> = {
            let mut v: Vec<String> = cache.entries().unwrap().into_iter().map(|e| e.0).collect();
            v.sort();
            v
        };
        assert_eq!(held, ["manifest.json", "shards/b.tar", "shards/c.tar"], "a went first; the manifest is kept");
        assert!(!cache.data_dir().join("shards/a.tar").exists());
        cache.evict("shards/b.tar").unwrap();
        assert!(cache.data_dir().join("manifest.json").exists() && cache.data_dir().join("shards/c.tar").exists());
        let cache = cache.with_evictable(|_| true);
        cache.evict("shards/b.tar").unwrap();
        assert!(!cache.data_dir().join("manifest.json").exists(), "everything counts when everything is evictable");
    }

    #[test]
    fn temporaries_are_told_from_files() {
        assert!(is_temporary("shards/a-000000.tar.123-4.part"));
        assert!(!is_temporary("shards/a-000000.tar"));
        assert!(!is_temporary("part"));
    }
}
