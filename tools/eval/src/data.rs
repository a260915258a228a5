//! The dataset files the evaluation reads, through `donkit-format`: the
//! ground-truth match tables, the frame tables, `folds.json`, and single
//! members of the WebDataset shards (the RGB frame and `meta.json` of one
//! sample), read by seeking over the tar headers without loading the shard.

pub use donkit_format::folds::{FoldEntry, FoldsDoc as Folds};
pub use donkit_format::frames::FrameRow;
pub use donkit_format::tables::MatchTable;

use donkit_format::layout::{self, member, member_name};
use donkit_format::read::{Dataset, ReadError};
use donkit_format::sample::SampleMeta;
use std::path::{Path, PathBuf};

/// A dataset file that is missing or malformed.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file that cannot be read or is not what the format says.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// A directory or output that cannot be read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The file's content contradicts what the evaluation needs.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A shard has no member of that name.
    #[error("{path}: no member `{member}`")]
    NoMember {
        /// The shard.
        path: PathBuf,
        /// The member looked for.
        member: String,
    },
}

fn format_err(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::Format { path: path.to_owned(), reason: reason.into() }
}

fn dataset(root: &Path) -> Result<Dataset, DataError> {
    Ok(Dataset::open(root)?)
}

/// Read a match table file (`matches/<scene>.npz` or any table file).
pub fn read_table(path: &Path) -> Result<MatchTable, DataError> {
    Ok(donkit_format::read::read_match_table(path)?)
}

/// `frames/<scene>.json`: frame index → key and shard.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameTable {
    /// The scene id.
    pub scene: String,
    /// Rows in frame-index order.
    pub frames: Vec<FrameRow>,
}

impl FrameTable {
    /// Read `DATASET/frames/<scene>.json`.
    pub fn read(root: &Path, scene: &str) -> Result<Self, DataError> {
        let t = dataset(root)?.frames(scene)?;
        Ok(Self { scene: t.scene, frames: t.frames })
    }

    /// The row of frame `i`; the error names the frame table.
    pub fn row(&self, i: i32, root: &Path) -> Result<&FrameRow, DataError> {
        usize::try_from(i).ok().and_then(|i| self.frames.get(i).filter(|r| r.frame_index == i)).ok_or_else(|| {
            format_err(
                &root.join(layout::frames_table(&self.scene)),
                format!("no frame {i} (the match table refers to it)"),
            )
        })
    }
}

/// Read `DATASET/folds.json`; None when the dataset has no folds.
pub fn read_folds(root: &Path) -> Result<Option<Folds>, DataError> {
    Ok(dataset(root)?.folds()?)
}

/// The table file of `scene` for a fold role: the entry of `folds.json`'s
/// `matches` list whose file stem is the scene, else `matches/<scene>.npz`.
#[must_use]
pub fn table_path(root: &Path, fold: Option<&FoldEntry>, role: &str, scene: &str) -> PathBuf {
    let listed = fold
        .and_then(|f| f.matches.role(role))
        .and_then(|l| l.iter().find(|p| Path::new(p).file_stem().and_then(|s| s.to_str()) == Some(scene)).cloned());
    root.join(listed.unwrap_or_else(|| layout::match_table(scene)))
}

/// Member `name` of the ustar file `path`, seeking over the others.
pub fn shard_member(path: &Path, name: &str) -> Result<Option<Vec<u8>>, DataError> {
    Ok(donkit_format::read::shard_member(path, name)?)
}

/// The RGB frame of sample `key` in `DATASET/<shard>` (`<key>.rgb.png` or `.rgb.jpg`), decoded.
pub fn read_rgb(root: &Path, row: &FrameRow) -> Result<image::RgbImage, DataError> {
    let path = root.join(&row.shard);
    for suffix in [member::RGB_PNG, member::RGB_JPG] {
        let name = member_name(&row.key, suffix);
        if let Some(b) = shard_member(&path, &name)? {
            return image::load_from_memory(&b)
                .map(|i| i.to_rgb8())
                .map_err(|e| format_err(&path, format!("member `{name}`: {e}")));
        }
    }
    Err(DataError::NoMember { path, member: member_name(&row.key, member::RGB_PNG) })
}

/// Width and height of sample `key` from its `meta.json` in the shard.
pub fn read_size(root: &Path, row: &FrameRow) -> Result<(u32, u32), DataError> {
    let path = root.join(&row.shard);
    let name = member_name(&row.key, member::META);
    let b =
        shard_member(&path, &name)?.ok_or_else(|| DataError::NoMember { path: path.clone(), member: name.clone() })?;
    let m = SampleMeta::from_json(&b).map_err(|source| ReadError::Json {
        path: path.clone(),
        member: Some(name),
        source,
    })?;
    Ok((m.width, m.height))
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_format::folds::RoleFiles;

    #[test]
    fn shard_members_are_found_by_seeking() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.tar");
        let meta = SampleMeta {
            scene: "s".into(),
            frame_index: 0,
            key: "s-000000".into(),
            hash: "0".repeat(64),
            stamp_ns: 1,
            source_file: "a.mcap".into(),
            log_time_ns: 1,
            topic: "/c".into(),
            camera: "c".into(),
            frame_id: "c".into(),
            width: 4,
            height: 3,
            k: None,
            d: None,
            world_from_camera: None,
            depth_unit: None,
            config: None,
        };
        let mut b = Vec::new();
        donkit_format::tar::append(&mut b, "s-000000.meta.json", &meta.to_json()).unwrap();
        donkit_format::tar::append(&mut b, "s-000001.meta.json", &[b'x'; 700]).unwrap();
        donkit_format::tar::append(&mut b, "s-000001.depth.npy", b"abc").unwrap();
        donkit_format::tar::finish(&mut b).unwrap();
        std::fs::write(&path, &b).unwrap();
        assert_eq!(shard_member(&path, "s-000001.depth.npy").unwrap().unwrap(), b"abc");
        assert!(shard_member(&path, "nope").unwrap().is_none());
        let row = FrameRow {
            frame_index: 0,
            key: "s-000000".into(),
            shard: "s.tar".into(),
            hash: String::new(),
            stamp_ns: 0,
            source_file: String::new(),
            log_time_ns: 0,
        };
        assert_eq!(read_size(dir.path(), &row).unwrap(), (4, 3));
        let e = read_rgb(dir.path(), &row).unwrap_err().to_string();
        assert!(e.contains("s.tar") && e.contains("s-000000.rgb.png"), "{e}");
        // A cut shard is an error naming the shard, not a panic or a huge allocation.
        std::fs::write(&path, &b[..600]).unwrap();
        let e = shard_member(&path, "s-000001.depth.npy").unwrap_err().to_string();
        assert!(e.contains("s.tar"), "{e}");
    }

    #[test]
    fn table_paths_prefer_the_folds_listing() {
        let mut f = FoldEntry {
            fold: 0,
            train: vec![],
            val: vec![],
            test: vec!["a".into()],
            shards: RoleFiles::default(),
            matches: RoleFiles::default(),
            geometric: RoleFiles::default(),
            geometric_aug: RoleFiles::default(),
        };
        assert_eq!(table_path(Path::new("D"), Some(&f), "test", "a"), Path::new("D/matches/a.npz"));
        f.matches.test.push("tables/a.npz".into());
        assert_eq!(table_path(Path::new("D"), Some(&f), "test", "a"), Path::new("D/tables/a.npz"));
    }
}
