//! The dataset files the evaluation reads (dataset.md): the ground-truth
//! match tables `matches/<scene>.npz`, the frame tables `frames/<scene>.json`,
//! `folds.json`, and single members of the WebDataset shards (the RGB frame
//! and `meta.json` of one sample), read by seeking over the tar headers
//! without loading the shard.

use donkit_preprocess::npy::{parse_npz, Array, Dtype};
use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// A dataset file that is missing or malformed.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file cannot be read.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The file's content is not what dataset.md says.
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

fn read(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|cause| DataError::Io { path: path.to_owned(), cause })
}

fn format_err(path: &Path, reason: impl Into<String>) -> DataError {
    DataError::Format { path: path.to_owned(), reason: reason.into() }
}

/// One scene's ground-truth match table (`matches/<scene>.npz`).
#[derive(Debug, Clone, PartialEq)]
pub struct MatchTable {
    /// Frame index of A per pair, (M,).
    pub frame_a: Vec<i32>,
    /// Frame index of B per pair, (M,).
    pub frame_b: Vec<i32>,
    /// Keypoints per pair, K.
    pub keypoints: usize,
    /// (M, K, 2) keypoints in A, idx convention (integer-valued).
    pub uv_a: Vec<f32>,
    /// (M, K, 2) matches in B, idx convention.
    pub uv_b: Vec<f32>,
    /// (M, K) depth in A, metres.
    pub z_a: Vec<f32>,
    /// (M, K) depth in B, metres.
    pub z_b: Vec<f32>,
    /// (M, K) validity.
    pub valid: Vec<bool>,
    /// (M, 3) twist_deg, tilt_deg, zoom.
    pub motion: Vec<[f64; 3]>,
}

impl MatchTable {
    /// Number of pairs M.
    #[must_use]
    pub fn pairs(&self) -> usize {
        self.frame_a.len()
    }

    /// The `.npz` bytes of this table (arrays in dataset.md order).
    #[must_use]
    pub fn to_npz(&self) -> Vec<u8> {
        let (m, k) = (self.pairs(), self.keypoints);
        let motion: Vec<f64> = self.motion.iter().flatten().copied().collect();
        donkit_preprocess::npy::to_npz(&[
            ("frame_a", &Array::i32(&[m], &self.frame_a)),
            ("frame_b", &Array::i32(&[m], &self.frame_b)),
            ("uv_a", &Array::f32(&[m, k, 2], &self.uv_a)),
            ("uv_b", &Array::f32(&[m, k, 2], &self.uv_b)),
            ("z_a", &Array::f32(&[m, k], &self.z_a)),
            ("z_b", &Array::f32(&[m, k], &self.z_b)),
            ("valid", &Array::bool(&[m, k], &self.valid)),
            ("motion", &Array::f64(&[m, 3], &motion)),
        ])
    }

    /// Parse `.npz` bytes (`path` names the file in errors).
    pub fn parse(b: &[u8], path: &Path) -> Result<Self, DataError> {
        let members = parse_npz(b).map_err(|e| format_err(path, e.reason))?;
        let map: BTreeMap<&str, &Array> = members.iter().map(|(n, a)| (n.as_str(), a)).collect();
        let get = |name: &str, dtype: Dtype| -> Result<&Array, DataError> {
            let a = map.get(name).ok_or_else(|| format_err(path, format!("no array `{name}`")))?;
            if a.dtype != dtype {
                return Err(format_err(path, format!("`{name}` is {}, want {}", a.dtype.descr(), dtype.descr())));
            }
            Ok(a)
        };
        let frame_a = get("frame_a", Dtype::I32)?;
        let m = frame_a.shape.first().copied().unwrap_or(0);
        if frame_a.shape.len() != 1 {
            return Err(format_err(path, format!("`frame_a` has shape {:?}, want (M,)", frame_a.shape)));
        }
        let uv_a = get("uv_a", Dtype::F32)?;
        let k = if uv_a.shape.len() == 3 { uv_a.shape[1] } else { 0 };
        let want: [(&str, Dtype, Vec<usize>); 7] = [
            ("frame_b", Dtype::I32, vec![m]),
            ("uv_a", Dtype::F32, vec![m, k, 2]),
            ("uv_b", Dtype::F32, vec![m, k, 2]),
            ("z_a", Dtype::F32, vec![m, k]),
            ("z_b", Dtype::F32, vec![m, k]),
            ("valid", Dtype::Bool, vec![m, k]),
            ("motion", Dtype::F64, vec![m, 3]),
        ];
        for (name, dtype, shape) in &want {
            let a = get(name, *dtype)?;
            if &a.shape != shape {
                return Err(format_err(
                    path,
                    format!("`{name}` has shape {:?}, want {shape:?} (M={m}, K={k})", a.shape),
                ));
            }
        }
        let ints = |a: &Array| a.data.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let floats = |a: &Array| a.data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let motion = get("motion", Dtype::F64)?.to_f64();
        Ok(Self {
            frame_a: ints(frame_a),
            frame_b: ints(get("frame_b", Dtype::I32)?),
            keypoints: k,
            uv_a: floats(uv_a),
            uv_b: floats(get("uv_b", Dtype::F32)?),
            z_a: floats(get("z_a", Dtype::F32)?),
            z_b: floats(get("z_b", Dtype::F32)?),
            valid: get("valid", Dtype::Bool)?.data.iter().map(|&v| v != 0).collect(),
            motion: motion.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        })
    }

    /// Read `matches/<scene>.npz` (or any table file).
    pub fn read(path: &Path) -> Result<Self, DataError> {
        Self::parse(&read(path)?, path)
    }
}

/// One frame of `frames/<scene>.json`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
pub struct FrameRow {
    /// Frame index within the scene.
    pub frame_index: u32,
    /// Sample key `<scene>-NNNNNN`.
    pub key: String,
    /// Shard path relative to the dataset root.
    pub shard: String,
}

/// `frames/<scene>.json`: frame index → key and shard.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameTable {
    /// The scene id.
    pub scene: String,
    /// Rows by frame index.
    pub frames: BTreeMap<u32, FrameRow>,
}

impl FrameTable {
    /// Read `DATASET/frames/<scene>.json`.
    pub fn read(dataset: &Path, scene: &str) -> Result<Self, DataError> {
        #[derive(serde::Deserialize)]
        struct Doc {
            scene: String,
            frames: Vec<FrameRow>,
        }
        let path = dataset.join("frames").join(format!("{scene}.json"));
        let doc: Doc = serde_json::from_slice(&read(&path)?).map_err(|e| format_err(&path, e.to_string()))?;
        if doc.scene != scene {
            return Err(format_err(&path, format!("says scene `{}`, expected `{scene}`", doc.scene)));
        }
        Ok(Self { scene: doc.scene, frames: doc.frames.into_iter().map(|r| (r.frame_index, r)).collect() })
    }

    /// The row of frame `i`; `table` names the match table in the error.
    pub fn row(&self, i: i32, dataset: &Path) -> Result<&FrameRow, DataError> {
        u32::try_from(i).ok().and_then(|i| self.frames.get(&i)).ok_or_else(|| {
            format_err(
                &dataset.join("frames").join(format!("{}.json", self.scene)),
                format!("no frame {i} (the match table refers to it)"),
            )
        })
    }
}

/// One fold of `folds.json`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
pub struct FoldEntry {
    /// Fold number.
    pub fold: u32,
    /// Training scenes.
    #[serde(default)]
    pub train: Vec<String>,
    /// Validation scenes.
    #[serde(default)]
    pub val: Vec<String>,
    /// Test scenes.
    #[serde(default)]
    pub test: Vec<String>,
    /// Table files per role (`{"train": [...], "val": [...], "test": [...]}`), when present.
    #[serde(default)]
    pub matches: BTreeMap<String, Vec<String>>,
}

/// `folds.json`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
pub struct Folds {
    /// K.
    pub k: u32,
    /// The folds.
    pub folds: Vec<FoldEntry>,
}

impl Folds {
    /// Read `DATASET/folds.json`; None when the dataset has no folds.
    pub fn read(dataset: &Path) -> Result<Option<Self>, DataError> {
        let path = dataset.join("folds.json");
        if !path.exists() {
            return Ok(None);
        }
        serde_json::from_slice(&read(&path)?).map(Some).map_err(|e| format_err(&path, e.to_string()))
    }
}

/// The table file of `scene` for a fold role: the entry of `folds.json`'s
/// `matches` list whose file stem is the scene, else `matches/<scene>.npz`.
#[must_use]
pub fn table_path(dataset: &Path, fold: Option<&FoldEntry>, role: &str, scene: &str) -> PathBuf {
    let listed = fold
        .and_then(|f| f.matches.get(role))
        .and_then(|l| l.iter().find(|p| Path::new(p).file_stem().and_then(|s| s.to_str()) == Some(scene)).cloned());
    dataset.join(listed.unwrap_or_else(|| format!("matches/{scene}.npz")))
}

/// Read member `name` of the ustar file `path`, seeking over the others.
pub fn shard_member(path: &Path, name: &str) -> Result<Option<Vec<u8>>, DataError> {
    let io = |cause| DataError::Io { path: path.to_owned(), cause };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut header = [0u8; 512];
    loop {
        match f.read_exact(&mut header) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(io(e)),
        }
        if header[0] == 0 {
            return Ok(None);
        }
        let end = header[..100].iter().position(|&b| b == 0).unwrap_or(100);
        let member = &header[..end];
        let size_s = String::from_utf8_lossy(&header[124..136]);
        let size_s = size_s.trim_matches(|c: char| c == '\0' || c == ' ');
        let size = u64::from_str_radix(size_s, 8).map_err(|_| {
            format_err(path, format!("bad tar size field `{size_s}` of member `{}`", String::from_utf8_lossy(member)))
        })?;
        if member == name.as_bytes() {
            let mut data = vec![0u8; size as usize];
            f.read_exact(&mut data).map_err(io)?;
            return Ok(Some(data));
        }
        f.seek(SeekFrom::Current(size.div_ceil(512) as i64 * 512)).map_err(io)?;
    }
}

/// The RGB frame of sample `key` in `DATASET/<shard>` (`<key>.rgb.png` or `.rgb.jpg`), decoded.
pub fn read_rgb(dataset: &Path, row: &FrameRow) -> Result<image::RgbImage, DataError> {
    let path = dataset.join(&row.shard);
    for ext in ["png", "jpg"] {
        let name = format!("{}.rgb.{ext}", row.key);
        if let Some(b) = shard_member(&path, &name)? {
            return image::load_from_memory(&b)
                .map(|i| i.to_rgb8())
                .map_err(|e| format_err(&path, format!("member `{name}`: {e}")));
        }
    }
    Err(DataError::NoMember { path, member: format!("{}.rgb.png", row.key) })
}

/// Width and height of sample `key` from its `meta.json` in the shard.
pub fn read_size(dataset: &Path, row: &FrameRow) -> Result<(u32, u32), DataError> {
    let path = dataset.join(&row.shard);
    let name = format!("{}.meta.json", row.key);
    let b =
        shard_member(&path, &name)?.ok_or_else(|| DataError::NoMember { path: path.clone(), member: name.clone() })?;
    let v: serde_json::Value =
        serde_json::from_slice(&b).map_err(|e| format_err(&path, format!("member `{name}`: {e}")))?;
    let dim = |f: &str| {
        v.get(f)
            .and_then(serde_json::Value::as_u64)
            .and_then(|x| u32::try_from(x).ok())
            .ok_or_else(|| format_err(&path, format!("member `{name}`: no `{f}`")))
    };
    Ok((dim("width")?, dim("height")?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> MatchTable {
        MatchTable {
            frame_a: vec![0, 2],
            frame_b: vec![1, 0],
            keypoints: 2,
            uv_a: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
            uv_b: vec![1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5],
            z_a: vec![0.5; 4],
            z_b: vec![0.6; 4],
            valid: vec![true, false, true, true],
            motion: vec![[10.0, 5.0, 1.1], [-30.0, 12.0, 0.9]],
        }
    }

    #[test]
    fn match_tables_roundtrip_and_bad_shapes_are_named() {
        let t = table();
        let p = Path::new("matches/s.npz");
        assert_eq!(MatchTable::parse(&t.to_npz(), p).unwrap(), t);
        // `valid` with the wrong shape.
        let m = 2;
        let bad = donkit_preprocess::npy::to_npz(&[
            ("frame_a", &Array::i32(&[m], &t.frame_a)),
            ("frame_b", &Array::i32(&[m], &t.frame_b)),
            ("uv_a", &Array::f32(&[m, 2, 2], &t.uv_a)),
            ("uv_b", &Array::f32(&[m, 2, 2], &t.uv_b)),
            ("z_a", &Array::f32(&[m, 2], &t.z_a)),
            ("z_b", &Array::f32(&[m, 2], &t.z_b)),
            ("valid", &Array::bool(&[4], &t.valid)),
            ("motion", &Array::f64(&[m, 3], &[0.0; 6])),
        ]);
        let e = MatchTable::parse(&bad, p).unwrap_err().to_string();
        assert!(e.contains("matches/s.npz") && e.contains("`valid`"), "{e}");
    }

    #[test]
    fn shard_members_are_found_by_seeking() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.tar");
        let mut b = Vec::new();
        donkit_preprocess::tar::append(&mut b, "s-000000.meta.json", br#"{"width": 4, "height": 3}"#).unwrap();
        donkit_preprocess::tar::append(&mut b, "s-000001.meta.json", &[b'x'; 700]).unwrap();
        donkit_preprocess::tar::append(&mut b, "s-000001.depth.npy", b"abc").unwrap();
        donkit_preprocess::tar::finish(&mut b).unwrap();
        std::fs::write(&path, &b).unwrap();
        assert_eq!(shard_member(&path, "s-000001.depth.npy").unwrap().unwrap(), b"abc");
        assert!(shard_member(&path, "nope").unwrap().is_none());
        let row = FrameRow { frame_index: 0, key: "s-000000".into(), shard: "s.tar".into() };
        assert_eq!(read_size(dir.path(), &row).unwrap(), (4, 3));
        let e = read_rgb(dir.path(), &row).unwrap_err().to_string();
        assert!(e.contains("s.tar") && e.contains("s-000000.rgb.png"), "{e}");
    }

    #[test]
    fn table_paths_prefer_the_folds_listing() {
        let mut f = FoldEntry { fold: 0, train: vec![], val: vec![], test: vec!["a".into()], matches: BTreeMap::new() };
        assert_eq!(table_path(Path::new("D"), Some(&f), "test", "a"), Path::new("D/matches/a.npz"));
        f.matches.insert("test".into(), vec!["tables/a.npz".into()]);
        assert_eq!(table_path(Path::new("D"), Some(&f), "test", "a"), Path::new("D/tables/a.npz"));
    }
}
