//! The bytes of one input recording, wherever it is: a local file (read
//! with positioned reads) or an object of a store (`s3://…`: ranged
//! requests pinned to the object's ETag, so a recording replaced or
//! deleted while it is read is an error, not a mix of two files). The
//! readers of MCAP files and ROS 1 bags ask for the ranges they need
//! (summary and indexes first, then one chunk at a time): an object is
//! never downloaded whole.

use crate::error::InputError;
use donkit_storage::{Location, ObjectReader};
use std::fs::File;
use std::path::Path;

/// An open input: its bytes by range.
#[derive(Debug)]
pub enum Source {
    /// A local file.
    File(File),
    /// An object of a store.
    Object(ObjectReader),
}

impl Source {
    /// Open `path`: a local path, or an object's URL.
    pub fn open(path: &Path) -> Result<(Self, u64), InputError> {
        let local = match Location::from_path(path)? {
            Location::Remote(remote) => {
                let r = remote.reader("")?;
                let len = r.len();
                return Ok((Self::Object(r), len));
            }
            Location::Local(p) => p,
        };
        let io = |source| InputError::Io { path: path.to_owned(), source };
        let f = File::open(&local).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        Ok((Self::File(f), len))
    }

    /// The smallest read worth a request when reading straight through
    /// (an object's requests cost a round trip each).
    #[must_use]
    pub fn stream_block(&self) -> usize {
        match self {
            Self::File(_) => 1 << 16,
            Self::Object(_) => 8 << 20,
        }
    }

    /// Fill `buf` from `offset` (the caller checks the range against the
    /// length); `path` names the input in errors.
    pub fn read_exact_at(&self, path: &Path, offset: u64, buf: &mut [u8]) -> Result<(), InputError> {
        match self {
            Self::File(f) => std::os::unix::fs::FileExt::read_exact_at(f, buf, offset).map_err(|e| {
                if e.kind() == std::io::ErrorKind::UnexpectedEof {
                    InputError::Corrupt {
                        path: path.to_owned(),
                        offset,
                        reason: format!("truncated: {} bytes expected here", buf.len()),
                    }
                } else {
                    InputError::Io { path: path.to_owned(), source: e }
                }
            }),
            Self::Object(r) => {
                let got = r.read_at(offset, buf.len() as u64)?;
                buf.copy_from_slice(&got);
                Ok(())
            }
        }
    }
}

/// blake3 and size of an input, read through: a local file, or an object
/// (streamed, never held whole).
pub fn hash_input(path: &Path) -> Result<(u64, String), InputError> {
    let local = match Location::from_path(path)? {
        Location::Remote(remote) => {
            let t = remote.hash("")?;
            return Ok((t.size, t.blake3));
        }
        Location::Local(p) => p,
    };
    let (size, blake3) = donkit_storage::hash_local(&local).map_err(|e| match e {
        donkit_storage::StorageError::Local { source, .. } => InputError::Io { path: path.to_owned(), source },
        other => other.into(),
    })?;
    Ok((size, blake3))
}
