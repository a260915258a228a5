//! One output file: written under a temporary name, hashed and counted as
//! it goes, synced, then renamed into place; its manifest entry comes back.

use crate::error::PreprocessError;
use donkit_format::layout::temporary;
use donkit_format::manifest::OutputFile;
use std::io::Write;
use std::path::{Path, PathBuf};

/// An output file being written: `Write` hashes (blake3) and counts every
/// byte; [`finish`](Self::finish) makes it appear under its name.
pub struct OutputWriter {
    rel: String,
    tmp: PathBuf,
    path: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    hasher: blake3::Hasher,
    size: u64,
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
