//! Finding recordings and grouping them into scenes (recording.md: every
//! file whose `scene` record has the same id; a file without the record is
//! a scene of its own, named after the file).

use crate::error::{InputError, PreprocessError};
use crate::mcapread::{hash_file, McapFile};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, MCAP_EXTENSION, PARTIAL_SUFFIX, SCENE_RECORD};
use donkit_schemas::topics::StreamRole;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One input recording.
#[derive(Debug, Clone)]
pub struct InputFile {
    /// Path on disk.
    pub path: PathBuf,
    /// Portable name: relative to its input root (prefixed by the root's
    /// index when several roots are given).
    pub rel: String,
    /// Size in bytes.
    pub size: u64,
    /// blake3 of the bytes, hex.
    pub blake3: String,
    /// The scene record (or the one implied by the file name).
    pub record: SceneRecord,
    /// Whether the file carried a `scene` record.
    pub has_record: bool,
}

/// A scene: its id and files in part order.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Id.
    pub id: SceneId,
    /// Kind.
    pub kind: SceneKind,
    /// Record of part 0 (or the first part).
    pub record: SceneRecord,
    /// Files in (part, name) order.
    pub files: Vec<InputFile>,
}

/// Something worth telling the user that does not stop the run.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Warning {
    /// The file.
    pub file: String,
    /// What.
    pub message: String,
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(std::fs::DirEntry::file_name);
    for e in entries {
        let p = e.path();
        if e.file_type()?.is_dir() {
            walk(&p, out)?;
        } else {
            out.push(p);
        }
    }
    Ok(())
}

/// Find recordings under `inputs` (files or directories, recursively), read
/// their scene records and group them.
pub fn discover(inputs: &[PathBuf]) -> Result<(Vec<Scene>, Vec<Warning>), PreprocessError> {
    let mut warnings = Vec::new();
    let mut files = Vec::new();
    for (ri, root) in inputs.iter().enumerate() {
        let mut paths = Vec::new();
        if root.is_dir() {
            walk(root, &mut paths).map_err(|source| InputError::Io { path: root.clone(), source })?;
        } else {
            paths.push(root.clone());
        }
        for p in paths {
            let name = p.to_string_lossy().into_owned();
            let rel_base = if root.is_dir() {
                p.strip_prefix(root).unwrap_or(&p).to_string_lossy().into_owned()
            } else {
                p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
            };
            let rel = if inputs.len() > 1 { format!("{ri}/{rel_base}") } else { rel_base };
            if name.ends_with(PARTIAL_SUFFIX) {
                warnings.push(Warning {
                    file: rel,
                    message: "unfinished recording skipped (run `recorder recover` on it)".into(),
                });
                continue;
            }
            if p.extension().and_then(|e| e.to_str()) != Some(MCAP_EXTENSION) {
                continue;
            }
            files.push((p, rel));
        }
    }
    if files.is_empty() {
        return Err(PreprocessError::NoInput { inputs: inputs.to_vec() });
    }
    let mut by_scene: BTreeMap<SceneId, Vec<InputFile>> = BTreeMap::new();
    for (path, rel) in files {
        let f = McapFile::open(&path)?;
        let (size, blake3) = hash_file(&path)?;
        let (record, has_record) = if let Some(m) = f.metadata.get(SCENE_RECORD) {
            (
                SceneRecord::from_map(m)
                    .map_err(|e| InputError::Scene { path: path.clone(), reason: e.to_string() })?,
                true,
            )
        } else {
            let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let id = SceneId::sanitize(&stem)
                .map_err(|e| InputError::Scene { path: path.clone(), reason: e.to_string() })?;
            let has_depth =
                f.channels.values().any(|c| matches!(StreamRole::of_topic(&c.topic), StreamRole::DepthImage { .. }));
            let kind = if has_depth { SceneKind::Sequence } else { SceneKind::Stills };
            warnings.push(Warning {
                file: rel.clone(),
                message: format!("no scene record: scene `{id}` ({})", kind.as_str()),
            });
            (SceneRecord::new(id, kind), false)
        };
        by_scene.entry(record.id.clone()).or_default().push(InputFile { path, rel, size, blake3, record, has_record });
    }
    let mut scenes = Vec::new();
    for (id, mut files) in by_scene {
        files.sort_by(|a, b| (a.record.part, &a.rel).cmp(&(b.record.part, &b.rel)));
        let kind = files[0].record.kind;
        if let Some(f) = files.iter().find(|f| f.record.kind != kind) {
            return Err(InputError::Scene {
                path: f.path.clone(),
                reason: format!(
                    "scene `{id}` is `{}` here but `{}` in {}",
                    f.record.kind.as_str(),
                    kind.as_str(),
                    files[0].rel
                ),
            }
            .into());
        }
        let record = files[0].record.clone();
        scenes.push(Scene { id, kind, record, files });
    }
    Ok((scenes, warnings))
}
