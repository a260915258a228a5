//! Deterministic ustar writing for WebDataset shards: plain ustar headers
//! (names ≤ 100 bytes, no PAX), mode 0644, uid/gid 0, empty user and group
//! names, a fixed mtime, members padded to 512 bytes, two zero blocks at the
//! end. The same members give the same bytes on every machine.

use std::io::Write;
use thiserror::Error;

/// Fixed member mtime (2000-01-01T00:00:00Z): reproducible, and not 0 so
/// that tools that treat 0 as "unknown" do not warn.
pub const MTIME: u64 = 946_684_800;

/// A member that cannot be written as plain ustar.
#[derive(Debug, Error)]
pub enum TarError {
    /// Name longer than 100 bytes or not ASCII.
    #[error("tar member name `{name}` is not ASCII of at most 100 bytes")]
    Name {
        /// The name.
        name: String,
    },
    /// I/O.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

fn octal(field: &mut [u8], v: u64) {
    let s = format!("{v:0width$o}", width = field.len() - 1);
    field[..s.len()].copy_from_slice(s.as_bytes());
    field[s.len()] = 0;
}

/// The 512-byte ustar header of a regular file.
pub fn header(name: &str, size: u64) -> Result<[u8; 512], TarError> {
    if name.len() > 100 || !name.is_ascii() || name.is_empty() {
        return Err(TarError::Name { name: name.to_owned() });
    }
    let mut h = [0u8; 512];
    h[..name.len()].copy_from_slice(name.as_bytes());
    octal(&mut h[100..108], 0o644);
    octal(&mut h[108..116], 0);
    octal(&mut h[116..124], 0);
    octal(&mut h[124..136], size);
    octal(&mut h[136..148], MTIME);
    h[148..156].copy_from_slice(b"        ");
    h[156] = b'0';
    h[257..263].copy_from_slice(b"ustar\0");
    h[263..265].copy_from_slice(b"00");
    let sum: u32 = h.iter().map(|&b| u32::from(b)).sum();
    let s = format!("{sum:06o}\0 ");
    h[148..156].copy_from_slice(s.as_bytes());
    Ok(h)
}

/// Append one member to `w`; returns the bytes written.
pub fn append<W: Write>(w: &mut W, name: &str, data: &[u8]) -> Result<u64, TarError> {
    w.write_all(&header(name, data.len() as u64)?)?;
    w.write_all(data)?;
    let pad = (512 - data.len() % 512) % 512;
    w.write_all(&vec![0u8; pad])?;
    Ok(512 + data.len() as u64 + pad as u64)
}

/// The end-of-archive marker (two zero blocks).
pub fn finish<W: Write>(w: &mut W) -> Result<u64, TarError> {
    w.write_all(&[0u8; 1024])?;
    Ok(1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_header() {
        let h = header("s-000001.meta.json", 42).unwrap();
        assert_eq!(&h[..18], b"s-000001.meta.json");
        assert_eq!(&h[100..108], b"0000644\0");
        assert_eq!(&h[124..136], b"00000000052\0");
        assert_eq!(&h[136..148], b"07033241600\0");
        assert_eq!(&h[257..265], b"ustar\x0000");
        assert_eq!(&h[148..156], b"010574\0 ", "checksum as Python tarfile computes it");
        assert!(header(&"x".repeat(101), 1).is_err());
    }

    #[test]
    fn padded_members() {
        let mut v = Vec::new();
        assert_eq!(append(&mut v, "a.txt", b"hello").unwrap(), 1024);
        finish(&mut v).unwrap();
        assert_eq!(v.len(), 2048);
    }
}
