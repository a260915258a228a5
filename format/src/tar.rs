//! Plain ustar, as the WebDataset shards use it.
//!
//! Writing is deterministic: ustar headers (names ≤ 100 bytes, no PAX),
//! mode 0644, uid/gid 0, empty user and group names, a fixed mtime,
//! members padded to 512 bytes, two zero blocks at the end. The same
//! members give the same bytes on every machine.
//!
//! Reading is strict and bounded: every header's checksum is checked (the
//! unsigned sum of POSIX), only regular files are accepted, a member's size
//! is checked against the bytes left in the file before it is read, and the
//! end-of-archive marker is required. Errors give the byte offset.

use std::io::{Read, Seek, SeekFrom, Write};
use thiserror::Error;

/// Fixed member mtime (2000-01-01T00:00:00Z): reproducible, and not 0 so
/// that tools that treat 0 as "unknown" do not warn.
pub const MTIME: u64 = 946_684_800;

/// Block size.
const BLOCK: u64 = 512;

/// A member that cannot be written as plain ustar.
#[derive(Debug, Error)]
pub enum TarError {
    /// Name longer than 100 bytes, empty or not ASCII.
    #[error("tar member name `{name}` is not ASCII of 1 to 100 bytes")]
    Name {
        /// The name.
        name: String,
    },
    /// A member larger than the 11 octal digits of its size field.
    #[error("tar member `{name}` of {size} bytes is larger than ustar's 8 GiB")]
    TooLarge {
        /// The name.
        name: String,
        /// Its size.
        size: u64,
    },
    /// Writing failed.
    #[error("writing tar member `{name}`: {source}")]
    Io {
        /// The member (empty for the end marker).
        name: String,
        /// The error.
        source: std::io::Error,
    },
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
    if size >= 1 << 33 {
        return Err(TarError::TooLarge { name: name.to_owned(), size });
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

/// Padding after `size` bytes of data.
fn padding(size: u64) -> u64 {
    (BLOCK - size % BLOCK) % BLOCK
}

/// Append one member to `w`; returns the bytes written.
pub fn append<W: Write>(w: &mut W, name: &str, data: &[u8]) -> Result<u64, TarError> {
    append_parts(w, name, &[data])
}

/// [`append`] of a member whose bytes are the concatenation of `parts`
/// (the same bytes, without joining them first).
pub fn append_parts<W: Write>(w: &mut W, name: &str, parts: &[&[u8]]) -> Result<u64, TarError> {
    let size = parts.iter().map(|p| p.len() as u64).sum();
    let io = |source| TarError::Io { name: name.to_owned(), source };
    w.write_all(&header(name, size)?).map_err(io)?;
    for p in parts {
        w.write_all(p).map_err(io)?;
    }
    let pad = padding(size);
    w.write_all(&[0u8; 512][..usize::try_from(pad).unwrap_or(0)]).map_err(io)?;
    Ok(BLOCK + size + pad)
}

/// The end-of-archive marker (two zero blocks).
pub fn finish<W: Write>(w: &mut W) -> Result<u64, TarError> {
    w.write_all(&[0u8; 1024]).map_err(|source| TarError::Io { name: String::new(), source })?;
    Ok(1024)
}

/// A tar stream that is not plain ustar as the dataset writes it.
#[derive(Debug, Error)]
pub enum TarReadError {
    /// Read error.
    #[error("byte {offset}: read error: {source}")]
    Io {
        /// Offset of the header or data being read.
        offset: u64,
        /// The error.
        source: std::io::Error,
    },
    /// A header whose checksum does not match its bytes.
    #[error("byte {offset}: header checksum {stored:?} does not match the header bytes ({computed:o})")]
    Checksum {
        /// Header offset.
        offset: u64,
        /// Stored checksum field.
        stored: String,
        /// Computed checksum.
        computed: u32,
    },
    /// A header field that does not parse, or a member type other than a file.
    #[error("byte {offset}: bad header: {reason}")]
    Header {
        /// Header offset.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// The stream ends inside a header or member, or without the end marker.
    #[error("byte {offset}: truncated: {reason}")]
    Truncated {
        /// Where the stream ended (or would have to go on).
        offset: u64,
        /// What was being read.
        reason: String,
    },
}

/// A parsed, checked header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemberHeader {
    /// Member name (with the ustar prefix, if any).
    pub name: String,
    /// Data size.
    pub size: u64,
}

fn parse_octal(field: &[u8]) -> Option<u64> {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    let s = std::str::from_utf8(&field[..end]).ok()?.trim_matches(' ');
    if s.is_empty() || !s.bytes().all(|b| (b'0'..=b'7').contains(&b)) {
        return None;
    }
    u64::from_str_radix(s, 8).ok()
}

fn cstr(field: &[u8]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// Check one 512-byte header at `offset`: None for a zero block.
pub fn parse_header(h: &[u8; 512], offset: u64) -> Result<Option<MemberHeader>, TarReadError> {
    if h.iter().all(|&b| b == 0) {
        return Ok(None);
    }
    let computed: u32 =
        h.iter().enumerate().map(|(i, &b)| if (148..156).contains(&i) { 32 } else { u32::from(b) }).sum();
    if parse_octal(&h[148..156]) != Some(u64::from(computed)) {
        return Err(TarReadError::Checksum { offset, stored: cstr(&h[148..156]), computed });
    }
    if &h[257..262] != b"ustar" {
        return Err(TarReadError::Header { offset, reason: "no ustar magic (old-style tar)".into() });
    }
    let typeflag = h[156];
    if typeflag != b'0' && typeflag != 0 {
        return Err(TarReadError::Header {
            offset,
            reason: format!("member type `{}` is not a regular file (plain ustar only)", char::from(typeflag)),
        });
    }
    let mut name = cstr(&h[..100]);
    let prefix = cstr(&h[345..500]);
    if !prefix.is_empty() {
        name = format!("{prefix}/{name}");
    }
    if name.is_empty() {
        return Err(TarReadError::Header { offset, reason: "empty member name".into() });
    }
    let size = parse_octal(&h[124..136]).ok_or_else(|| TarReadError::Header {
        offset,
        reason: format!("size field {:?} is not octal", cstr(&h[124..136])),
    })?;
    Ok(Some(MemberHeader { name, size }))
}

/// One tar member.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TarMember {
    /// Member name.
    pub name: String,
    /// Offset of its header in the stream.
    pub offset: u64,
    /// Contents.
    pub data: Vec<u8>,
}

fn read_full<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// Reads a ustar stream one member at a time.
pub struct TarReader<R: Read> {
    r: R,
    offset: u64,
    /// Length of the stream, when known: member sizes are checked against it.
    len: Option<u64>,
    done: bool,
}

impl<R: Read> TarReader<R> {
    /// Read members from `r`, whose length is not known: a member's data is
    /// read as it comes (no allocation beyond what is there).
    pub fn new(r: R) -> Self {
        Self { r, offset: 0, len: None, done: false }
    }

    /// Read members from `r` of `len` bytes (a file): a member larger than
    /// what is left is an error before anything is read.
    pub fn with_len(r: R, len: u64) -> Self {
        Self { r, offset: 0, len: Some(len), done: false }
    }

    /// The underlying reader (e.g. to drain it after an error).
    pub fn into_inner(self) -> R {
        self.r
    }

    fn next_member(&mut self) -> Result<Option<TarMember>, TarReadError> {
        let mut h = [0u8; 512];
        let at = self.offset;
        let n = read_full(&mut self.r, &mut h).map_err(|source| TarReadError::Io { offset: at, source })?;
        if n == 0 {
            return Err(TarReadError::Truncated { offset: at, reason: "no end-of-archive marker".into() });
        }
        if n < 512 {
            return Err(TarReadError::Truncated { offset: at + n as u64, reason: "inside a header".into() });
        }
        self.offset += BLOCK;
        let Some(MemberHeader { name, size }) = parse_header(&h, at)? else {
            let mut h2 = [0u8; 512];
            let n2 = read_full(&mut self.r, &mut h2).map_err(|source| TarReadError::Io { offset: at, source })?;
            if n2 < 512 || h2.iter().any(|&b| b != 0) {
                return Err(TarReadError::Truncated {
                    offset: at,
                    reason: "one zero block instead of the two of the end-of-archive marker".into(),
                });
            }
            self.offset += BLOCK;
            return Ok(None);
        };
        let pad = padding(size);
        if let Some(len) = self.len {
            let left = len.saturating_sub(self.offset);
            if size.saturating_add(pad) > left {
                return Err(TarReadError::Truncated {
                    offset: self.offset,
                    reason: format!("member `{name}` says {size} bytes but {left} are left in the file"),
                });
            }
        }
        let mut data = Vec::new();
        let got = (&mut self.r)
            .take(size)
            .read_to_end(&mut data)
            .map_err(|source| TarReadError::Io { offset: self.offset, source })? as u64;
        if got < size {
            return Err(TarReadError::Truncated {
                offset: self.offset + got,
                reason: format!("member `{name}` has {got} of {size} bytes"),
            });
        }
        self.offset += size;
        let mut padding_buf = [0u8; 512];
        let pad_buf = &mut padding_buf[..usize::try_from(pad).unwrap_or(0)];
        let n = read_full(&mut self.r, pad_buf).map_err(|source| TarReadError::Io { offset: self.offset, source })?;
        if n < pad_buf.len() {
            return Err(TarReadError::Truncated {
                offset: self.offset + n as u64,
                reason: format!("padding of member `{name}`"),
            });
        }
        self.offset += pad;
        Ok(Some(TarMember { name, offset: at, data }))
    }
}

impl<R: Read> Iterator for TarReader<R> {
    type Item = Result<TarMember, TarReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.next_member() {
            Ok(Some(m)) => Some(Ok(m)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// Where one member's data lies in a seekable ustar stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemberAt {
    /// Member name.
    pub name: String,
    /// Offset of its header.
    pub header_offset: u64,
    /// Offset of its data.
    pub data_offset: u64,
    /// Data size.
    pub size: u64,
}

/// The member whose header is at `at`, its size checked against `len`;
/// None at the end-of-archive marker.
fn member_at<R: Read + Seek>(r: &mut R, len: u64, at: u64) -> Result<Option<MemberAt>, TarReadError> {
    let mut h = [0u8; 512];
    r.seek(SeekFrom::Start(at)).map_err(|source| TarReadError::Io { offset: at, source })?;
    let n = read_full(r, &mut h).map_err(|source| TarReadError::Io { offset: at, source })?;
    if n < 512 {
        return Err(TarReadError::Truncated { offset: at + n as u64, reason: "inside a header".into() });
    }
    let Some(m) = parse_header(&h, at)? else { return Ok(None) };
    let data_at = at + BLOCK;
    if data_at.checked_add(m.size).is_none_or(|e| e > len) {
        return Err(TarReadError::Truncated {
            offset: data_at,
            reason: format!(
                "member `{}` says {} bytes but {} are left in the file",
                m.name,
                m.size,
                len - data_at.min(len)
            ),
        });
    }
    Ok(Some(MemberAt { name: m.name, header_offset: at, data_offset: data_at, size: m.size }))
}

/// Read the data of `m` (found by [`members`] or [`find_member`]'s walk).
pub fn read_member<R: Read + Seek>(r: &mut R, m: &MemberAt) -> Result<Vec<u8>, TarReadError> {
    let io = |source| TarReadError::Io { offset: m.data_offset, source };
    r.seek(SeekFrom::Start(m.data_offset)).map_err(io)?;
    let mut data = Vec::new();
    let got = r.take(m.size).read_to_end(&mut data).map_err(io)? as u64;
    if got < m.size {
        return Err(TarReadError::Truncated { offset: m.data_offset + got, reason: format!("member `{}`", m.name) });
    }
    Ok(data)
}

/// Every member of a seekable ustar stream of `len` bytes, in order, by
/// reading only the headers (each checked; sizes bounded by `len`).
pub fn members<R: Read + Seek>(r: &mut R, len: u64) -> Result<Vec<MemberAt>, TarReadError> {
    let mut out = Vec::new();
    let mut at = 0u64;
    while let Some(m) = member_at(r, len, at)? {
        at = m.data_offset + m.size + padding(m.size);
        out.push(m);
    }
    Ok(out)
}

/// Find member `name` in a seekable ustar stream of `len` bytes, seeking
/// over the others (headers checked as they pass). None when the archive
/// ends without it.
pub fn find_member<R: Read + Seek>(r: &mut R, len: u64, name: &str) -> Result<Option<Vec<u8>>, TarReadError> {
    let mut at = 0u64;
    while let Some(m) = member_at(r, len, at)? {
        if m.name == name {
            return read_member(r, &m).map(Some);
        }
        at = m.data_offset + m.size + padding(m.size);
    }
    Ok(None)
}

/// Split a WebDataset member name into (key, suffix) at the first dot of
/// its base name.
#[must_use]
pub fn split_member(name: &str) -> Option<(&str, &str)> {
    let base = name.rsplit('/').next().unwrap_or(name);
    let i = base.find('.')?;
    Some((&base[..i], &base[i + 1..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn archive() -> Vec<u8> {
        let mut v = Vec::new();
        append(&mut v, "s-000000.meta.json", br#"{"width": 4}"#).unwrap();
        append(&mut v, "s-000001.meta.json", &[b'x'; 700]).unwrap();
        append(&mut v, "s-000001.depth.npy", b"abc").unwrap();
        finish(&mut v).unwrap();
        v
    }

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
        assert!(header("big", 1 << 33).is_err());
    }

    #[test]
    fn padded_members() {
        let mut v = Vec::new();
        assert_eq!(append(&mut v, "a.txt", b"hello").unwrap(), 1024);
        finish(&mut v).unwrap();
        assert_eq!(v.len(), 2048);
    }

    #[test]
    fn reader_reads_what_the_writer_wrote() {
        let v = archive();
        let m: Vec<TarMember> = TarReader::with_len(&v[..], v.len() as u64).collect::<Result<_, _>>().unwrap();
        assert_eq!(m.len(), 3);
        assert_eq!((m[2].name.as_str(), m[2].data.as_slice(), m[2].offset), ("s-000001.depth.npy", &b"abc"[..], 2560));
        let mut c = std::io::Cursor::new(&v);
        assert_eq!(find_member(&mut c, v.len() as u64, "s-000001.depth.npy").unwrap().unwrap(), b"abc");
        assert!(find_member(&mut c, v.len() as u64, "nope").unwrap().is_none());
        assert_eq!(split_member("shards/s-000001.depth.npy"), Some(("s-000001", "depth.npy")));
        let all = members(&mut c, v.len() as u64).unwrap();
        let names: Vec<&str> = all.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["s-000000.meta.json", "s-000001.meta.json", "s-000001.depth.npy"]);
        assert_eq!((all[2].header_offset, all[2].data_offset, all[2].size), (2560, 3072, 3));
        assert_eq!(read_member(&mut c, &all[1]).unwrap(), vec![b'x'; 700]);
        // A member that claims more bytes than the file has is refused by the walk.
        assert!(members(&mut std::io::Cursor::new(&v[..3000]), 3000).is_err());
    }

    #[test]
    fn damage_is_an_error_with_its_offset() {
        let v = archive();
        for cut in (0..v.len()).step_by(97) {
            let r: Result<Vec<_>, _> = TarReader::new(&v[..cut]).collect();
            assert!(r.is_err(), "prefix of {cut}");
            let r: Result<Vec<_>, _> = TarReader::with_len(&v[..cut], cut as u64).collect();
            assert!(r.is_err(), "prefix of {cut}");
        }
        let mut bad = v.clone();
        bad[10] ^= 1;
        let e = TarReader::new(&bad[..]).next().unwrap().unwrap_err();
        assert!(matches!(e, TarReadError::Checksum { offset: 0, .. }), "{e}");
        // A size that lies (header checksum fixed up): bounded by the file length.
        let mut lying = v.clone();
        lying[124..136].copy_from_slice(b"77777777777\0");
        let sum: u32 = lying[..512]
            .iter()
            .enumerate()
            .map(|(i, &b)| if (148..156).contains(&i) { 32 } else { u32::from(b) })
            .sum();
        lying[148..156].copy_from_slice(format!("{sum:06o}\0 ").as_bytes());
        let e = TarReader::with_len(&lying[..], lying.len() as u64).next().unwrap().unwrap_err();
        assert!(e.to_string().contains("left in the file"), "{e}");
        let mut c = std::io::Cursor::new(&lying);
        assert!(find_member(&mut c, lying.len() as u64, "s-000001.depth.npy").is_err());
    }
}
