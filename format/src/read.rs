//! Reading a dataset directory: every file through its typed definition,
//! every error naming the file (and, inside it, the line or byte offset).

use crate::folds::FoldsDoc;
use crate::frames::FramesTable;
use crate::index::ShardIndex;
use crate::json::JsonError;
use crate::manifest::{Manifest, ManifestError};
use crate::npy::NpyError;
use crate::tables::{AugmentedGeometricTable, GeometricTable, MatchTable};
use crate::tar::TarReadError;
use crate::{layout, tar};
use std::io::Read;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A dataset file that is missing, unreadable or not what the format says.
#[derive(Debug, Error)]
pub enum ReadError {
    /// The file cannot be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The manifest is not a manifest of this format version.
    #[error("{}: {source}", path.display())]
    Manifest {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: ManifestError,
    },
    /// A JSON document that does not parse as its type.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file (a shard for a member, see `member`).
        path: PathBuf,
        /// The member of a shard, if it is one.
        member: Option<String>,
        /// What is wrong, where.
        source: JsonError,
    },
    /// An `.npy`/`.npz` that does not parse, or lacks an array.
    #[error("{}: {source}", path.display())]
    Npy {
        /// The file.
        path: PathBuf,
        /// What is wrong, where.
        source: NpyError,
    },
    /// A shard that is not plain ustar.
    #[error("{}: {source}", path.display())]
    Tar {
        /// The shard.
        path: PathBuf,
        /// What is wrong, where.
        source: TarReadError,
    },
    /// Content that parses but contradicts the format (named field).
    #[error("{}: {reason}", path.display())]
    Content {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl ReadError {
    /// The file the error is about.
    #[must_use]
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Manifest { path, .. }
            | Self::Json { path, .. }
            | Self::Npy { path, .. }
            | Self::Tar { path, .. }
            | Self::Content { path, .. } => path,
        }
    }
}

/// Read a whole file.
pub fn read_file(path: &Path) -> Result<Vec<u8>, ReadError> {
    std::fs::read(path).map_err(|source| ReadError::Io { path: path.to_owned(), source })
}

/// Size and blake3 (hex) of a file, read in one streaming pass.
pub fn hash_file(path: &Path) -> Result<(u64, String), ReadError> {
    let io = |source| ReadError::Io { path: path.to_owned(), source };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = match f.read(&mut buf) {
            Ok(0) => break,
            Ok(k) => k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(io(e)),
        };
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((n, h.finalize().to_hex().to_string()))
}

/// A dataset directory.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
}

impl Dataset {
    /// The dataset at `root` (a directory).
    pub fn open(root: &Path) -> Result<Self, ReadError> {
        if !root.is_dir() {
            return Err(ReadError::Content { path: root.to_owned(), reason: "not a dataset directory".into() });
        }
        Ok(Self { root: root.to_owned() })
    }

    /// The root.
    #[must_use]
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// A path inside the dataset.
    #[must_use]
    pub fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    /// `manifest.json`, version checked.
    pub fn manifest(&self) -> Result<Manifest, ReadError> {
        let path = self.path(layout::MANIFEST);
        Manifest::from_json(&read_file(&path)?).map_err(|source| ReadError::Manifest { path, source })
    }

    /// `frames/<scene>.json`, checked to be of that scene.
    pub fn frames(&self, scene: &str) -> Result<FramesTable, ReadError> {
        let path = self.path(&layout::frames_table(scene));
        let t = FramesTable::from_json(&read_file(&path)?).map_err(|source| ReadError::Json {
            path: path.clone(),
            member: None,
            source,
        })?;
        if t.scene != scene {
            return Err(ReadError::Content { path, reason: format!("says scene `{}`, expected `{scene}`", t.scene) });
        }
        Ok(t)
    }

    /// `folds.json`; None when the dataset has none.
    pub fn folds(&self) -> Result<Option<FoldsDoc>, ReadError> {
        let path = self.path(layout::FOLDS);
        if !path.exists() {
            return Ok(None);
        }
        FoldsDoc::from_json(&read_file(&path)?).map(Some).map_err(|source| ReadError::Json {
            path,
            member: None,
            source,
        })
    }

    /// `shards/index.json`.
    pub fn shard_index(&self) -> Result<ShardIndex, ReadError> {
        let path = self.path(layout::SHARD_INDEX);
        ShardIndex::from_json(&read_file(&path)?).map_err(|source| ReadError::Json { path, member: None, source })
    }

    /// A match table (path relative to the root).
    pub fn match_table(&self, rel: &str) -> Result<MatchTable, ReadError> {
        read_match_table(&self.path(rel))
    }

    /// Geometric pairs (path relative to the root).
    pub fn geometric_table(&self, rel: &str) -> Result<GeometricTable, ReadError> {
        let path = self.path(rel);
        GeometricTable::from_npz(&read_file(&path)?).map_err(|source| ReadError::Npy { path, source })
    }

    /// Augmented geometric pairs (path relative to the root).
    pub fn geometric_aug_table(&self, rel: &str) -> Result<AugmentedGeometricTable, ReadError> {
        let path = self.path(rel);
        AugmentedGeometricTable::from_npz(&read_file(&path)?).map_err(|source| ReadError::Npy { path, source })
    }

    /// Member `name` of shard `rel`, found by seeking over the others.
    pub fn shard_member(&self, rel: &str, name: &str) -> Result<Option<Vec<u8>>, ReadError> {
        shard_member(&self.path(rel), name)
    }
}

/// A shard opened for reading members in any order: its headers walked
/// once (checked), each member then read by seeking to it.
#[derive(Debug)]
pub struct Shard {
    path: PathBuf,
    file: std::fs::File,
    members: Vec<tar::MemberAt>,
}

impl Shard {
    /// Open the ustar file `path` and index its members.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let file = std::fs::File::open(path).map_err(|source| ReadError::Io { path: path.to_owned(), source })?;
        Self::from_file(path, file)
    }

    /// Index the members of `file`, already open (`path` names it in errors).
    pub fn from_file(path: &Path, mut file: std::fs::File) -> Result<Self, ReadError> {
        let io = |source| ReadError::Io { path: path.to_owned(), source };
        let len = file.metadata().map_err(io)?.len();
        let members =
            tar::members(&mut file, len).map_err(|source| ReadError::Tar { path: path.to_owned(), source })?;
        Ok(Self { path: path.to_owned(), file, members })
    }

    /// The shard's path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every member, in file order.
    #[must_use]
    pub fn members(&self) -> &[tar::MemberAt] {
        &self.members
    }

    /// The sample keys, in file order, each once.
    #[must_use]
    pub fn keys(&self) -> Vec<String> {
        let mut keys: Vec<String> = Vec::new();
        for m in &self.members {
            if let Some((k, _)) = tar::split_member(&m.name) {
                if keys.last().is_none_or(|l| l != k) {
                    keys.push(k.to_owned());
                }
            }
        }
        keys
    }

    /// Member `name`'s bytes; None when the shard has no such member.
    pub fn read(&mut self, name: &str) -> Result<Option<Vec<u8>>, ReadError> {
        let Some(m) = self.members.iter().find(|m| m.name == name) else { return Ok(None) };
        tar::read_member(&mut self.file, m)
            .map(Some)
            .map_err(|source| ReadError::Tar { path: self.path.clone(), source })
    }

    /// Member `name`'s bytes, or a [`ReadError::Content`] naming it.
    pub fn require(&mut self, name: &str) -> Result<Vec<u8>, ReadError> {
        self.read(name)?
            .ok_or_else(|| ReadError::Content { path: self.path.clone(), reason: format!("no member `{name}`") })
    }
}

/// Read a match table file.
pub fn read_match_table(path: &Path) -> Result<MatchTable, ReadError> {
    MatchTable::from_npz(&read_file(path)?).map_err(|source| ReadError::Npy { path: path.to_owned(), source })
}

/// Member `name` of the ustar file `path`, seeking over the others.
pub fn shard_member(path: &Path, name: &str) -> Result<Option<Vec<u8>>, ReadError> {
    let io = |source| ReadError::Io { path: path.to_owned(), source };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    tar::find_member(&mut f, len, name).map_err(|source| ReadError::Tar { path: path.to_owned(), source })
}
