//! Hashes against the manifest: a reader that hashes and counts what
//! passes through, and the comparison of a file's size and blake3 with its
//! manifest entry.

use super::problems::Problems;
use donkit_format::manifest::OutputFile;
use std::io::Read;

/// A reader that hashes (blake3) and counts what passes through.
pub struct HashingReader<R: Read> {
    inner: R,
    hasher: blake3::Hasher,
    bytes: u64,
}

impl<R: Read> HashingReader<R> {
    /// Wrap `inner`.
    pub fn new(inner: R) -> Self {
        Self { inner, hasher: blake3::Hasher::new(), bytes: 0 }
    }

    /// Read the rest, then return (bytes, blake3 hex) of everything read.
    pub fn finish(mut self) -> std::io::Result<(u64, String)> {
        std::io::copy(&mut self, &mut std::io::sink())?;
        Ok((self.bytes, self.hasher.finalize().to_hex().to_string()))
    }
}

impl<R: Read> Read for HashingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
}

/// Compare a file's size and hash with its manifest entry.
pub fn compare_hash(rel: &str, size: u64, hash: &str, o: &OutputFile, pr: &mut Problems) {
    if size != o.size {
        pr.add(rel, "", format!("size {size} bytes, the manifest says {}", o.size));
    }
    if hash != o.blake3 {
        pr.add(rel, "", format!("blake3 {hash} does not match the manifest's {}", o.blake3));
    }
}
